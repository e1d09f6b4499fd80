"""``sjrl compare``: the robust-versus-standard sweep under physical execution.

One scenario, run physically for every combination of (model, planner) x dispatch mode x
disturbance level; a table, a JSON document and a PNG with physical throughput and
minimum clearance against the disturbance level, one line per model and mode. The
question it answers: what do the robust constraint (r2, robust) and the ADG buy once
plans run on differential-drive robots that are delayed, slowed and stopped?

Finished plans (``--plan``: an lmapf-trace/1 or LoRR output file) join the sweep as
variants of their own: each is executed by sjrl.execute under the scenario's physical
settings at every dispatch mode and level, its seeds varying the disturbances only.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import sjrl
from sjrl.errors import ScenarioError
from sjrl.planners.plugin import is_known, planner_models
from sjrl.pool import LOCAL, Backend, map_units
from sjrl.registry import CHECKPOINT_PLANNERS, DISPATCH_MODES, DISTURBANCE_LEVELS, default_planner
from sjrl.results import ResultsFile, already_done, appender
from sjrl.scenario import PLACEMENT_KEYS, Scenario

if TYPE_CHECKING:  # sjrl.execute loads the runner: only when plans are compared
    from sjrl import execute

class Pair(NamedTuple):
    """A model and its planner in the sweep; a learned planner with its own ``checkpoint``
    (``MODEL:PLANNER@CHECKPOINT``) or, without one, the base scenario's."""

    model: str
    planner: str
    checkpoint: str | None = None

    def __str__(self) -> str:
        return f"{self.model}:{self.planner}" + (f"@{self.checkpoint}" if self.checkpoint else "")


# The seed paper's model with its planner, the standard model with PIBT, and the two
# ablation models that keep one of r2's two ingredients each.
DEFAULT_PAIRS = (Pair("r2", "causal_pibt"), Pair("standard", "pibt"), Pair("rotation", "pibt"),
                 Pair("robust", "causal_pibt"))  # fmt: skip
DEFAULT_LEVELS = ("none", "delay10", "delay30")
# The figures of each variant, in table order: (summary key, column title, format).
COLUMNS = (
    ("grid_throughput", "grid thr", "{:.3f}"),
    ("grid_steady_throughput", "grid steady", "{:.3f}"),
    ("steady_goals_per_min", "steady goals/min", "{:.1f}"),
    ("throughput_per_nominal_step", "phys thr", "{:.3f}"),
    ("goals_per_min", "goals/min", "{:.1f}"),
    ("executed_over_planned", "exec/plan", "{:.3f}"),
    ("min_clearance_m", "min clear m", "{:.3f}"),
    ("time_below_clearance_s", "below s", "{:.1f}"),
    ("contacts", "contacts", "{:.0f}"),
    ("near_misses", "near miss", "{:.0f}"),
    ("realtime_factor", "x realtime", "{:.1f}"),
)


def parse_pair(text: str) -> Pair:
    """``MODEL:PLANNER`` (or ``MODEL`` for its default planner), optionally
    ``@CHECKPOINT`` for a learned planner's own checkpoint; the planner may be a plug-in,
    ``MODEL:package.module:Class`` (split at the first colon)."""
    pair, _, checkpoint = text.partition("@")
    model, _, planner = pair.partition(":")
    if not planner:
        planner = default_planner(model)
    if checkpoint and planner not in CHECKPOINT_PLANNERS:
        raise ScenarioError(f"--pairs: {text!r}: planner {planner} takes no checkpoint")
    try:
        models = planner_models(planner) if is_known(planner) else ()
    except ValueError as err:  # a plug-in that does not load
        raise ScenarioError(f"--pairs: {text!r}: {err}") from None
    if model not in models:
        raise ScenarioError(f"--pairs: {text!r} is not a MODEL:PLANNER pair a planner supports")
    return Pair(model, planner, checkpoint or None)


def variants(
    scenario: Scenario,
    pairs: tuple[Pair, ...] = DEFAULT_PAIRS,
    modes: tuple[str, ...] = DISPATCH_MODES,
    levels: tuple[str, ...] = DEFAULT_LEVELS,
) -> list[Scenario]:
    """The physical scenarios of the sweep, in table order. A pair's checkpoint replaces
    the base scenario's; a planner that takes none runs without it."""
    _check_sweep(modes, levels)
    out = []
    for pair in pairs:
        checkpoint = pair.checkpoint if pair.planner in CHECKPOINT_PLANNERS else ""
        base = scenario.with_overrides(model=pair.model, planner=pair.planner,
                                       checkpoint=checkpoint)  # fmt: skip
        for mode in modes:
            for name in levels:
                out.append(
                    dataclasses.replace(
                        base,
                        execution=dataclasses.replace(
                            scenario.execution, mode="physics", dispatch=mode
                        ),
                        disturbance=dataclasses.replace(scenario.disturbance, level=name),
                        output=dataclasses.replace(
                            scenario.output,
                            trace=None,
                            poses=None,
                            record=None,
                            heatmap=None,
                            json=None,
                        ),
                    )
                )
    return out


def _check_sweep(modes: tuple[str, ...], levels: tuple[str, ...]) -> None:
    for name in levels:
        if name not in DISTURBANCE_LEVELS:
            raise ScenarioError(
                f"--levels: unknown level {name!r} ({', '.join(DISTURBANCE_LEVELS)})"
            )
    for mode in modes:
        if mode not in DISPATCH_MODES:
            raise ScenarioError(f"--modes: unknown mode {mode!r} ({', '.join(DISPATCH_MODES)})")


@dataclass(frozen=True)
class PlanVariant:
    """A finished plan, executed under ``scenario`` (from sjrl.execute.plan_scenario:
    the comparison's physical settings at one dispatch mode and disturbance level)."""

    plan: execute.Plan
    scenario: Scenario


def load_plan(path: str | Path, scenario: Scenario) -> execute.Plan:
    """A checked plan for the sweep; a LoRR output file is read on the scenario's map."""
    from sjrl import execute

    return execute.load_plan(path, default_map=scenario.map.spec())


def plan_variants(
    scenario: Scenario,
    plans: list[execute.Plan],
    modes: tuple[str, ...] = DISPATCH_MODES,
    levels: tuple[str, ...] = DEFAULT_LEVELS,
) -> list[PlanVariant]:
    """Every plan at every dispatch mode and level, in table order, under the scenario's
    robot, disturbance overrides, lead, seeds, window and warm-up."""
    from sjrl import execute

    _check_sweep(modes, levels)
    return [
        PlanVariant(plan, execute.plan_scenario(scenario, plan, [
            ("--modes", "execution", "dispatch", mode),
            ("--levels", "disturbance", "level", name),
        ]))
        for plan in plans
        for mode in modes
        for name in levels
    ]  # fmt: skip


def _run_variant(variant: Scenario | PlanVariant) -> dict[str, Any]:
    if isinstance(variant, PlanVariant):
        from sjrl import execute

        plan, scenario = variant.plan, variant.scenario
        summary = execute.run_plan(plan, scenario)
        row = {
            "model": plan.model,
            "planner": f"plan:{Path(plan.source).name}",
            "plan": plan.source,
            "agents": plan.num_agents,
            "steps": scenario.run.steps,
        }
    else:
        from sjrl import runner

        scenario = variant
        # The variant is the unit: its seeds run in its own process, wherever that is.
        summary = runner.summary_json(runner.run_scenario(scenario, jobs=1, backend=LOCAL))
        row = {"model": scenario.model, "planner": scenario.planner.name}
        if scenario.planner.checkpoint is not None:
            row["checkpoint"] = str(scenario.planner.checkpoint)
    return {
        **row,
        "dispatch": scenario.execution.dispatch,
        "level": scenario.disturbance.level,
        "physical": summary["physical"],
        "grid_throughput": summary["throughput"],
        "grid_steady_throughput": summary["steady_throughput"],
        "grid_time_course": summary["time_course"],
    }


def variant_key(variant: Scenario | PlanVariant) -> dict[str, str]:
    """What sets one variant apart in the sweep: its key in a results file (sjrl.results)."""
    scenario = variant.scenario if isinstance(variant, PlanVariant) else variant
    where = {"dispatch": scenario.execution.dispatch, "level": scenario.disturbance.level}
    if isinstance(variant, PlanVariant):
        return {"plan": str(variant.plan.source), **where}
    checkpoint = scenario.planner.checkpoint
    which = {} if checkpoint is None else {"checkpoint": str(checkpoint)}
    return {"model": scenario.model, "planner": scenario.planner.name, **which, **where}


def results_config(scenario: Scenario) -> dict[str, Any]:
    """What every variant's result depends on besides its key: the base scenario without
    its output files, jobs and backend (the configuration of a results file, sjrl.results)."""
    tables = scenario.to_dict()
    del tables["output"]
    tables["run"] = {k: v for k, v in tables["run"].items() if k not in PLACEMENT_KEYS}
    return {"compare": sjrl.__version__, "scenario": tables}


def run_compare(
    scenario: Scenario,
    sweep: list[Scenario | PlanVariant],
    jobs: int = 1,
    progress: bool = False,
    results: ResultsFile | None = None,
    backend: Backend | None = None,
) -> dict[str, Any]:
    """Run every variant (in ``jobs`` processes, or as Ray tasks: ``backend``, default
    the scenario's ``[run] backend``) and return the comparison document.

    With ``results`` (a results file of :func:`results_config`) each variant is appended
    as it finishes, and variants already in it are read back instead of run."""
    keys = [variant_key(v) for v in sweep]
    done = already_done(results, keys)
    todo = [i for i in range(len(sweep)) if i not in done]
    ran = map_units(_run_variant, [sweep[i] for i in todo], jobs, progress, desc="compare",
                    unit="run", on_result=appender(results, [keys[i] for i in todo]),
                    backend=scenario.run.pool if backend is None else backend)  # fmt: skip
    done.update(zip(todo, ran, strict=True))
    return {
        "scenario": scenario.name,
        "map": scenario.map.spec(),
        "agents": scenario.agents.count,
        "steps": scenario.run.steps,
        "seeds": list(scenario.run.seeds),
        "robot": scenario.to_dict()["robot"],
        "lead": scenario.execution.lead,
        "variants": [done[i] for i in range(len(sweep))],
    }


def _stat(variant: dict[str, Any], key: str, stat: str = "mean") -> float:
    """The variant's ``stat`` (mean or std over seeds) of ``key``; NaN for a figure its
    fidelity does not measure (the ticks fidelity has no geometry: clearance, contacts)."""
    value = variant["physical"][key] if key in variant["physical"] else variant[key]
    if isinstance(value, dict):
        value = value.get(stat)
    elif stat == "std":  # a figure summarised without a spread
        value = None
    return math.nan if value is None else float(value)


def _planner_label(variant: dict[str, Any]) -> str:
    """The planner, with the name of its checkpoint where the pair gave one."""
    checkpoint = variant.get("checkpoint")
    return variant["planner"] + (f"@{Path(checkpoint).name}" if checkpoint else "")


def _cell(variant: dict[str, Any], key: str, fmt: str, spread: bool) -> str:
    """``mean ± std`` over seeds with ``spread``, else (one seed) the mean alone."""
    mean, std = _stat(variant, key), _stat(variant, key, "std")
    if not spread or math.isnan(std):
        return fmt.format(mean)
    return f"{fmt.format(mean)} ± {fmt.format(std)}"


def format_table(document: dict[str, Any]) -> str:
    """One row per variant: mean ± std of each figure over seeds."""
    head = ["model", "planner", "dispatch", "level", *(title for _, title, _ in COLUMNS),
            "grid verdict"]  # fmt: skip
    rows = [head]
    spread = len(document["seeds"]) > 1
    for v in document["variants"]:
        cells = [v["model"], _planner_label(v), v["dispatch"], v["level"]]
        cells += [_cell(v, key, fmt, spread) for key, _, fmt in COLUMNS]
        rows.append([*cells, v["grid_time_course"]["verdict"]])
    widths = [max(len(r[c]) for r in rows) for c in range(len(head))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def plot(document: dict[str, Any], path: str | Path) -> Path:
    """Physical throughput and minimum clearance against disturbance level, with error
    bars of one standard deviation over seeds (PNG)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    lines: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for v in document["variants"]:
        lines.setdefault((f"{v['model']} + {_planner_label(v)}", v["dispatch"]), []).append(v)
    levels = list(dict.fromkeys(v["level"] for v in document["variants"]))
    for (label, mode), vs in lines.items():
        x = [levels.index(v["level"]) for v in vs]
        style = "-o" if mode == "adg" else "--s"
        for ax, key in zip(axes, ("throughput_per_nominal_step", "min_clearance_m"), strict=True):
            ax.errorbar(x, [_stat(v, key) for v in vs], yerr=[_stat(v, key, "std") for v in vs],
                        fmt=style, capsize=3, label=f"{label}, {mode}")  # fmt: skip
    for ax, title in zip(
        axes,
        ("physical throughput (goals per nominal timestep)", "minimum clearance (m)"),
        strict=True,
    ):
        ax.set_xticks(range(len(levels)), levels)
        ax.set_xlabel("disturbance level")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[1].axhline(0.0, color="black", linewidth=0.8)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{document['scenario']}: {document['agents']} robots, {document['steps']} steps")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path
