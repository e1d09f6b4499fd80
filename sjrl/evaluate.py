"""``sjrl eval``: the seed paper's throughput-versus-agents curve for NORL and learned planners.

For every method (``norl`` = causal_pibt, and the learned planners whose checkpoint for
this map and model is found) and every agent count, the scenario runs over its seeds; the
result is a table (mean ± std), a JSON document, a PNG of throughput against agents with
standard deviations, and per method the wait heatmap and mean pairwise distance (MPD) at
the scenario's own agent count. Every method runs the same seeds (the same starts and
tasks), so each learned method's gain over NORL is also given paired: the mean and
standard error of its per-seed differences, which say whether a gain is established.

Besides the methods, any checkpoint can join under a label of its own (``--checkpoint
LABEL=PATH``, e.g. the ablations' ``nvcs=models/policies/ablations/small_warehouse-nvcs``):
it runs in the planner it was trained for (:func:`checkpoint_planner`).

Under ``sjrl eval --graph G`` every method runs on one graph G (the scenario's
``[planner] guidance`` with ``checkpoint_graph = false``): NORL is then G alone and each
learned method its agent policy on G, which splits a method's gain into its graph's part
and its agent policy's.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import sjrl
from sjrl.errors import ScenarioError
from sjrl.grid import load_map
from sjrl.pool import LOCAL, Backend, map_units
from sjrl.registry import CHECKPOINT_PLANNERS, EVAL_METHODS, LEARNED_PLANNERS
from sjrl.results import ResultsFile, already_done, appender
from sjrl.scenario import PLACEMENT_KEYS, Scenario

DEFAULT_AGENTS = tuple(range(32, 321, 32))  # the paper's 32..320 in steps of 32
# The run-summary figures of every point of a curve (mean, std and per seed each).
POINT_FIGURES = ("throughput", "steady_throughput", "decay_ratio", "stuck_agents", "mpd",
                 "wait_fraction", "planner_ms_per_step")  # fmt: skip


def find_checkpoints(folder: Path, scenario: Scenario) -> dict[str, Path]:
    """Checkpoints in ``folder`` trained for the scenario's map (by content) and model."""
    return checkpoints_for(folder, load_map(scenario.map.spec()).digest(), scenario.model)


def checkpoints_for(folder: Path, digest: str, model: str) -> dict[str, Path]:
    """Per learned method, the first checkpoint (by name) in ``folder`` trained for the
    map of this digest and for ``model``."""
    found: dict[str, Path] = {}
    for meta_path in sorted(Path(folder).glob("*.json")):
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        method = meta.get("method")
        if (meta.get("map_digest"), meta.get("model")) == (digest, model) and (
            method in LEARNED_PLANNERS and method not in found
        ):
            found[method] = meta_path.with_suffix("")
    return found


def under_graph(scenario: Scenario) -> Scenario:
    """The scenario with every method on its ``[planner] guidance``: checkpoints give
    their agent policies only."""
    planner = dataclasses.replace(scenario.planner, checkpoint_graph=False)
    return dataclasses.replace(scenario, planner=planner)


def checkpoint_planner(checkpoint: Path) -> str:
    """The planner a checkpoint's policy runs in: the naive shield it was trained within
    (nvcs, nacs) for the shield ablation, else its method."""
    meta_path = Path(checkpoint).with_suffix(".json")  # NAME, NAME.pt or NAME.json
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ScenarioError(f"--checkpoint: cannot read {meta_path} ({err})") from None
    shield = meta.get("shield", "causal_pibt")
    return shield if shield in CHECKPOINT_PLANNERS else meta.get("method", "")


def planner_of(method: str, checkpoint: Path | None) -> str:
    """The planner of a curve: causal_pibt for norl, a learned method's own planner, the
    checkpoint's for any other label."""
    if method == "norl":
        return "causal_pibt"
    if method in EVAL_METHODS or checkpoint is None:
        return method
    return checkpoint_planner(checkpoint)


def variant(scenario: Scenario, method: str, agents: int, checkpoint: Path | None) -> Scenario:
    """The scenario for one method and agent count (grid execution, no output files)."""
    planner = dataclasses.replace(
        scenario.planner,
        name=planner_of(method, checkpoint),
        checkpoint=None if method == "norl" else checkpoint,
    )
    return dataclasses.replace(
        scenario,
        agents=dataclasses.replace(scenario.agents, count=agents),
        planner=planner,
        execution=dataclasses.replace(scenario.execution, mode="grid"),
        output=dataclasses.replace(
            scenario.output, trace=None, json=None, heatmap=None, poses=None, record=None
        ),  # fmt: skip
    )


def results_config(scenario: Scenario) -> dict[str, Any]:
    """What every point's result depends on besides its key (:func:`point_key`): the
    scenario without its output files and seeds (the configuration of a results file,
    sjrl.results)."""
    tables = scenario.to_dict()
    del tables["output"]
    tables["run"] = {k: v for k, v in tables["run"].items()
                     if k not in ("seeds", *PLACEMENT_KEYS)}  # fmt: skip
    return {"eval": sjrl.__version__, "scenario": tables}


def point_key(scenario: Scenario, method: str, agents: int, checkpoint: Path | None) -> dict:
    """One point of the curves: its key in a results file (sjrl.results)."""
    return {"method": method, "checkpoint": None if checkpoint is None else str(checkpoint),
            "agents": agents, "seeds": list(scenario.run.seeds)}  # fmt: skip


def _run_point(unit: tuple[Scenario, bool], progress: bool = False) -> dict[str, Any]:
    """One point ``(scenario, keep_waits)``: its figures, and with ``keep_waits`` the
    first seed's wait counts (for the heatmap)."""
    from sjrl.runner import run_scenario

    scenario, keep_waits = unit
    # The point is the unit: its seeds run in its own process, wherever that is.
    summary = run_scenario(scenario, jobs=1, progress=progress, backend=LOCAL)
    course = summary["time_course"]
    point = {
        "agents": scenario.agents.count,
        **{key: summary[key] for key in POINT_FIGURES},
        "windows": course["windows"]["mean"],
        "verdicts": course["verdicts"],
        "verdict": course["verdict"],
    }
    waits = summary["first_seed"]["wait_count"] if keep_waits else None
    return {"point": point, "wait_count": waits}


def run_eval(
    scenario: Scenario,
    methods: dict[str, Path | None],
    agent_counts: tuple[int, ...],
    heatmap_dir: Path | None = None,
    progress: bool = False,
    results: ResultsFile | None = None,
    backend: Backend | None = None,
) -> dict[str, Any]:
    """Run every method at every agent count; the evaluation document.

    The points run one after the other in this process, or in ``[run] jobs`` processes,
    or as Ray tasks (``backend``, default the scenario's ``[run] backend``). With
    ``results`` (a results file of :func:`results_config`) each point is appended as it
    finishes, and points already in it are read back instead of run."""
    from sjrl.metrics import wait_heatmap

    backend = scenario.run.pool if backend is None else backend
    free = load_map(scenario.map.spec()).num_vertices
    counts = tuple(n for n in agent_counts if n <= free)
    points = [(method, checkpoint, n) for method, checkpoint in methods.items() for n in counts]
    keys = [point_key(scenario, method, n, checkpoint) for method, checkpoint, n in points]
    done = already_done(results, keys)
    todo = [i for i in range(len(points)) if i not in done]

    # In this process, each point shows its own bar over timesteps; else one over points.
    here = scenario.run.jobs == 1 and backend.kind == "local"
    units = [(variant(scenario, method, n, checkpoint), n == scenario.agents.count)
             for method, checkpoint, n in (points[i] for i in todo)]  # fmt: skip
    ran = map_units(functools.partial(_run_point, progress=progress and here), units,
                    scenario.run.jobs, progress=progress and not here, desc="eval",
                    unit="point", on_result=appender(results, [keys[i] for i in todo]),
                    backend=backend)  # fmt: skip
    done.update(zip(todo, ran, strict=True))
    curves: dict[str, list[dict[str, Any]]] = {method: [] for method in methods}
    for i, (method, _, n) in enumerate(points):
        point = dict(done[i]["point"])
        curves[method].append(point)
        if heatmap_dir is not None and n == scenario.agents.count:
            path = wait_heatmap(
                load_map(scenario.map.spec()),
                done[i]["wait_count"],
                Path(heatmap_dir) / f"{scenario.name}-{method}-{n}.png",
                model=scenario.model,
                planner=method,
            )
            point["heatmap"] = str(path)
    if "norl" in curves:
        for method, curve in curves.items():
            if method != "norl":
                for point, base in zip(curve, curves["norl"], strict=True):
                    point["gain_over_norl"] = paired_gain(
                        point["throughput"]["per_seed"], base["throughput"]["per_seed"]
                    )
    return {
        "scenario": scenario.name,
        "map": scenario.map.spec(),
        "model": scenario.model,
        "steps": scenario.run.steps,
        "seeds": list(scenario.run.seeds),
        "window": scenario.run.window,
        "checkpoints": {m: None if c is None else str(c) for m, c in methods.items()},
        "planners": {m: planner_of(m, c) for m, c in methods.items()},
        # None: each method on its checkpoint's graph (NORL on the scenario's guidance).
        "graph": None if scenario.planner.checkpoint_graph else str(scenario.planner.guidance),
        "skipped_agents": [n for n in agent_counts if n > free],
        "curves": curves,
    }


def paired_gain(values: Sequence[float], base: Sequence[float]) -> dict[str, float | None]:
    """``{mean, sem}`` of the per-seed differences ``values - base`` (same seeds); ``sem``
    is None for a single seed."""
    diffs = [a - b for a, b in zip(values, base, strict=True)]
    sem = statistics.stdev(diffs) / math.sqrt(len(diffs)) if len(diffs) > 1 else None
    return {"mean": statistics.fmean(diffs), "sem": sem}


def format_table(document: dict[str, Any]) -> str:
    """Throughput and steady-state throughput per method and agent count (mean ± std),
    the verdict where a seed stalls, MPD, and the paired gains over NORL."""
    methods = list(document["curves"])
    counts = [p["agents"] for p in document["curves"][methods[0]]] if methods else []
    lines = []
    for key, what in (("throughput", "throughput"), ("steady_throughput", "steady state")):
        rows = [[f"agents ({what})", *methods]]
        for i, n in enumerate(counts):
            cells = [str(n)]
            for m in methods:
                point = document["curves"][m][i]
                stall = "" if point["verdict"] == "ok" else f" {point['verdict']}"
                cells.append(f"{point[key]['mean']:.3f} ± {point[key]['std']:.3f}{stall}")
            rows.append(cells)
        widths = [max(len(r[c]) for r in rows) for c in range(len(rows[0]))]
        table = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
        table.insert(1, "  ".join("-" * w for w in widths))
        lines += table
    if document.get("graph") is not None:
        lines.insert(0, f"every method under the graph {document['graph']}")
    mpd = ", ".join(
        f"{m} {document['curves'][m][-1]['mpd']['mean']:.2f}" for m in methods if counts
    )
    lines.append(f"MPD at {counts[-1] if counts else '-'} agents: {mpd}")
    learned = [m for m in methods if counts and "gain_over_norl" in document["curves"][m][0]]
    if learned:
        lines.append("paired gain over norl (mean ± s.e.m. of the per-seed differences):")
        for i, n in enumerate(counts):
            gains = (document["curves"][m][i]["gain_over_norl"] for m in learned)
            cells = ", ".join(
                f"{m} {g['mean']:+.3f}" + ("" if g["sem"] is None else f" ± {g['sem']:.3f}")
                for m, g in zip(learned, gains, strict=True)
            )
            lines.append(f"  {n} agents: {cells}")
    return "\n".join(lines)


def plot_timelines(document: dict[str, Any], agents: int, path: str | Path) -> Path:
    """Throughput per window against time at ``agents`` agents (mean over seeds), one line
    per method (PNG); at the largest count evaluated when ``agents`` was not."""
    from sjrl.timecourse import plot_timeline

    counts = [p["agents"] for points in document["curves"].values() for p in points]
    agents = agents if agents in counts else max(counts)
    series = {
        m.upper(): p["windows"]
        for m, points in document["curves"].items()
        for p in points
        if p["agents"] == agents
    }
    title = f"{document['scenario']}: {document['model']}, {agents} agents (mean over seeds)"
    return plot_timeline(series, document["window"], title, path)


def plot(document: dict[str, Any], path: str | Path) -> Path:
    """Throughput against agents, mean ± std over seeds, one line per method (PNG)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 4.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for method, points in document["curves"].items():
        x = [p["agents"] for p in points]
        y = [p["throughput"]["mean"] for p in points]
        err = [p["throughput"]["std"] for p in points]
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=method.upper())
    ax.set_xlabel("agents")
    ax.set_ylabel("throughput (goals per timestep)")
    graph = "" if document.get("graph") is None else f", graph {Path(document['graph']).name}"
    ax.set_title(f"{document['scenario']}: {document['model']}, {document['steps']} steps{graph}")
    ax.grid(alpha=0.3)
    ax.legend()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path


def choose_methods(
    scenario: Scenario,
    requested: tuple[str, ...] | None,
    folder: Path,
    explicit: dict[str, Path],
) -> tuple[dict[str, Path | None], list[str]]:
    """(method -> checkpoint or None for norl, methods skipped for want of a checkpoint).

    Without ``requested``, every method that has a checkpoint for this map and model (in
    ``folder`` or ``explicit``) joins NORL; a requested method without one is an error.
    An ``explicit`` label that is no method is a curve of its own, after the methods.
    """
    found = {**find_checkpoints(folder, scenario), **explicit}
    chosen: dict[str, Path | None] = {}
    skipped = []
    for method in requested or EVAL_METHODS:
        if method not in EVAL_METHODS:
            raise ScenarioError(f"--methods: unknown method {method!r} ({', '.join(EVAL_METHODS)})")
        if method == "norl":
            chosen[method] = None
        elif method in found:
            chosen[method] = found[method]
        elif requested:
            raise ScenarioError(
                f"--methods: no {method} checkpoint for map {scenario.map.spec()!r} and model "
                f"{scenario.model} in {folder} (train one with sjrl train, or pass --checkpoint)"
            )
        else:
            skipped.append(method)
    for label, checkpoint in explicit.items():
        if label not in EVAL_METHODS:
            planner = checkpoint_planner(checkpoint)
            if planner not in CHECKPOINT_PLANNERS:
                raise ScenarioError(f"--checkpoint {label}: {checkpoint} is no agent or guidance "
                                    f"checkpoint (method {planner!r})")  # fmt: skip
            chosen[label] = checkpoint
    return chosen, skipped
