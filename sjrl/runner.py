"""Headless runs of a scenario: one simulation per seed, figures per seed and over seeds.

:func:`prepare` turns a scenario into a map, a guidance graph and a heuristic table (and
is where input problems surface); :func:`run_seed` runs one seed; :func:`run_scenario`
runs every seed (in parallel processes when ``jobs > 1``) and returns the summary that
``sjrl run --json`` writes (fields documented in docs/cli.md), :func:`format_summary` the
table ``sjrl run`` prints. The throughput gate that compares a summary with a stored one
is sjrl.gate.
"""

from __future__ import annotations

import functools
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import sjrl
from sjrl.episode import Episode
from sjrl.errors import CheckpointError, GuidanceError
from sjrl.grid import Map, load_map
from sjrl.guidance import HeuristicTable, cost_digest, resolve
from sjrl.kinematics import get_model
from sjrl.metrics import pairwise_distance, seed_stats
from sjrl.pool import Backend, map_units
from sjrl.registry import GUIDANCE_NAMED, VERDICTS
from sjrl.results import ResultsFile, already_done
from sjrl.scenario import PLACEMENT_KEYS, Scenario, check_agents_fit
from sjrl.timecourse import StallWatch, time_course, world_record

CACHE_ENV = "SJRL_CACHE_DIR"
"""Environment variable naming the heuristic cache folder; empty disables the cache."""

# Per-seed figures that the summary reports as {mean, std, per_seed}, in table order.
SEED_FIGURES = (
    "throughput", "steady_throughput", "decay_ratio", "stuck_agents", "finished",
    "planner_ms_per_step", "wait_fraction", "mpd", "wall_s",
)  # fmt: skip


def cache_dir() -> Path | None:
    """Where heuristic tables are cached between runs, or None when caching is off.

    ``$SJRL_CACHE_DIR`` if set (an empty value disables the cache), else
    ``$XDG_CACHE_HOME/sjrl``, else ``~/.cache/sjrl``.
    """
    if CACHE_ENV in os.environ:
        value = os.environ[CACHE_ENV]
        return Path(value).expanduser() if value else None
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "sjrl"


@dataclass(frozen=True)
class Setup:
    """What every seed of a scenario shares: the map, guidance and heuristic table.

    ``heuristic_s`` is the time spent computing heuristic rows before the first seed: at
    construction (0 when the table was read from the cache, then ``heuristic_cached`` is
    True) and for the goals of the warm-up timestep (with many agents on a large map, the
    bulk: one row per agent's goal). ``prepare_s`` is the whole preparation.
    ``guidance_source`` names where ``guidance`` came from: ``[planner] guidance``, or the
    checkpoint whose trained graph replaced it.
    """

    map: Map
    guidance: np.ndarray
    guidance_source: str
    heuristic: HeuristicTable
    heuristic_s: float
    heuristic_cached: bool
    prepare_s: float = 0.0
    policy: Any = None  # the trained agent policy of a learned planner, if it has one
    problem: Any = None  # the LoRR problem of [agents] problem (sjrl.lorr.Problem), if any


def prepare(scenario: Scenario, warm_up: bool = True) -> Setup:
    """Load the map, check that the agents fit, resolve the guidance, build the heuristic.

    With ``warm_up`` one throwaway timestep is planned, so that the first seed's planner
    time does not include loading the compiled planners. Raises ScenarioError, MapError
    or GuidanceError (all ValueError) for bad inputs.
    """
    start = time.perf_counter()
    grid_map = load_map(scenario.map.spec())
    check_agents_fit(scenario, grid_map.num_vertices)
    problem = _problem(scenario, grid_map)
    guidance = resolve_guidance(scenario.planner.guidance, grid_map, scenario.model)
    guidance_source = str(scenario.planner.guidance)
    policy = None
    if scenario.planner.checkpoint is not None:
        from sjrl.learn.policy import load_trained  # torch only for learned planners

        trained_guidance, policy = load_trained(
            scenario.planner.checkpoint, grid_map, scenario.model
        )
        if trained_guidance is not None and scenario.planner.checkpoint_graph:
            guidance, guidance_source = trained_guidance, str(scenario.planner.checkpoint)
    rotations = get_model(scenario.model).rotates
    heuristic = HeuristicTable(grid_map, guidance, rotations, cache_dir=cache_dir())
    if warm_up:
        _warm_up(scenario, grid_map, guidance, heuristic, policy, problem)
    heuristic_s = heuristic.build_seconds
    return Setup(
        map=grid_map,
        guidance=guidance,
        guidance_source=guidance_source,
        heuristic=heuristic,
        heuristic_s=heuristic_s,
        heuristic_cached=heuristic.from_cache,
        prepare_s=time.perf_counter() - start,
        policy=policy,
        problem=problem,
    )


def _problem(scenario: Scenario, grid_map: Map):
    """The LoRR problem of ``[agents] problem`` on the scenario's map, its starts checked
    for ``[agents] count`` agents; None without one. ProblemError for a bad problem."""
    if scenario.agents.problem is None:
        return None
    from sjrl.lorr import load_problem

    problem = load_problem(scenario.agents.problem, grid_map)
    problem.start_states(scenario.agents.count)
    return problem


def resolve_guidance(spec: str | Path, grid_map: Map, model: str) -> np.ndarray:
    """The graph ``[planner] guidance`` names: "uniform", "expert", a .npy file, or a
    checkpoint's trained graph (anything else; read with torch). Paths are taken as they
    are: a scenario's are resolved already. GuidanceError for a checkpoint that does not
    fit or holds no graph."""
    if spec in GUIDANCE_NAMED or str(spec).endswith(".npy"):
        return resolve(str(spec), grid_map)
    from sjrl.learn.checkpoint import load

    try:
        graph = load(spec, grid_map, model).guidance
    except CheckpointError as err:
        raise GuidanceError(str(err)) from None
    if graph is None:
        raise GuidanceError(f"checkpoint {spec} holds no guidance graph, only an agent policy")
    return graph


def _warm_up(
    scenario: Scenario, grid_map: Map, guidance: np.ndarray, heuristic, policy, problem=None
) -> None:
    """Plan one throwaway timestep so that loading numba's compiled planners (~0.3 s)
    is not billed to the first seed's planner time. Touches no state a run uses."""
    _episode(scenario, grid_map, heuristic, guidance, policy, seed=0, problem=problem).step()


def _episode(
    scenario: Scenario, grid_map: Map, heuristic, guidance, policy, seed: int, problem=None,
    keep_history: bool = False,
) -> Episode:
    """The scenario's world and planner for one seed (``problem``: a LoRR problem's
    starts and task assignment; ``keep_history``: the world keeps every timestep's
    states, for a trace)."""
    agents, planner = scenario.agents, scenario.planner
    tasks, starts = agents.tasks, None
    if problem is not None:
        tasks, starts = problem.goal_factory(agents.count), problem.start_states(agents.count)
    return Episode.start(grid_map, scenario.model, agents.count, seed, planner.name, heuristic,
                         guidance, policy, tasks, planner.online, planner.restart_after,
                         starts, keep_history)  # fmt: skip


def run_seed(
    scenario: Scenario,
    seed: int,
    *,
    setup: Setup | None = None,
    keep_trace: bool = False,
    on_step: Callable[[], None] | None = None,
    write_outputs: bool | None = None,
) -> dict[str, Any]:
    """Run one seed of a scenario for ``scenario.run.steps`` timesteps.

    ``setup`` shares a map and heuristic table between seeds (built here when None).
    ``on_step`` is called after every timestep (progress bars). Returns a dict with
    ``seed``, ``throughput``, ``finished`` (goals), ``planner_ms_per_step`` (mean time in
    ``plan()``), ``planner_ms_max`` (slowest step), ``heuristic_s`` (seconds spent
    computing heuristic tables for this seed: construction when this call built the table,
    plus goals computed on demand during the run), ``heuristic_cached``, ``wall_s`` (the
    whole call), ``wait_fraction``, ``mpd``, ``wait_count`` (``[V]`` list), the time
    course (sjrl.timecourse: ``steady_throughput``, ``decay_ratio``, ``stuck_agents``,
    ``verdict``, ``verdict_t`` and ``windows``) and ``stopped_at`` (the timestep at which
    ``[run] stop_on_gridlock`` ended the seed, else None); with ``keep_trace`` also
    ``trace``, the lmapf-trace/1 document. ``write_outputs`` (default: ``keep_trace``)
    writes the physical run's pose log and recording (``[output] poses``, ``record``);
    they do not need the grid history, so a seed that writes them but keeps no trace
    still runs in flat memory.
    """
    start = time.perf_counter()
    if setup is None:
        setup = prepare(scenario)
        heuristic_before, cached = 0.0, setup.heuristic_cached
    else:
        heuristic_before, cached = setup.heuristic.build_seconds, True
    # Only a seed whose trace is kept holds its history: a long run's memory stays flat.
    episode = _episode(scenario, setup.map, setup.heuristic, setup.guidance, setup.policy, seed,
                       setup.problem, keep_history=keep_trace)  # fmt: skip
    world, run = episode.world, scenario.run
    spread = [pairwise_distance(setup.map.cells[world.pos])]  # per timestep, for the MPD

    def step_done() -> None:
        spread.append(pairwise_distance(setup.map.cells[world.pos]))
        if on_step is not None:
            on_step()

    def plan_step() -> np.ndarray:
        """Plan and commit one timestep; the agents that finished a goal."""
        arrived = episode.step()
        step_done()
        return arrived

    physical = None
    if scenario.execution.mode == "physics":
        out = scenario.output
        write = keep_trace if write_outputs is None else write_outputs
        physical = execute_physically(scenario, world, plan_step, seed,
                                      poses_path=out.poses if write else None,
                                      record_path=out.record if write else None)  # fmt: skip
    else:
        episode.run(scenario.run.steps, after=_after_step(scenario.run, step_done))
    step_s = np.array(episode.plan_s)
    result: dict[str, Any] = {
        "seed": seed,
        "throughput": world.throughput,
        "finished": world.finished,
        "planner_ms_per_step": float(step_s.mean() * 1e3),
        "planner_ms_max": float(step_s.max() * 1e3),
        "heuristic_s": setup.heuristic.build_seconds - heuristic_before,
        "heuristic_cached": cached,
        "wait_fraction": world.wait_fraction(),
        "mpd": float(np.mean(spread)),
        "wait_count": world.wait_count.tolist(),
        **time_course(*world_record(world), run.window, run.warmup_steps).figures(),
        "stopped_at": world.t if world.t < run.steps else None,
    }
    if physical is not None:
        result["physical"] = physical
    if keep_trace:
        result["trace"] = world.to_trace()
    if keep_trace and scenario.output.lorr is not None:
        result["lorr"] = _lorr_document(scenario, setup, episode, physical)
    result["wall_s"] = time.perf_counter() - start
    return result


def _lorr_document(scenario: Scenario, setup: Setup, episode: Episode, physical) -> dict:
    """The seed as a LoRR output document (sjrl.lorr): a 2026 file counts
    ``[robot] ticks_per_action`` ticks per action (a v3 problem's agentCounter), the clock
    of a physical run's LoRR delays (``delay_intervals``); a 2023 file one per timestep."""
    from sjrl.lorr import V2023, default_version, output_document

    delays = None if physical is None else physical.get("delay_intervals")
    version = default_version(setup.problem, delays)
    ticks = 1 if version == V2023 else scenario.robot.params().ticks_per_action
    return output_document(episode.world, setup.problem, planner_times=episode.plan_s,
                           delay_intervals=delays, version=version,
                           ticks_per_action=ticks)  # fmt: skip


def execute_physically(
    scenario: Scenario,
    world,
    plan_step: Callable[[], np.ndarray],
    seed: int,
    poses_path: Path | None = None,
    record_path: Path | None = None,
) -> dict[str, Any]:
    """The ``physical`` part of a result: ``world``'s timesteps, each committed by
    ``plan_step()``, executed under the scenario's execution, robot and disturbance
    settings (seed ``seed`` for the disturbances). The one place where sjrl reaches the
    physics package, and only when asked to (``sjrl run`` and ``sjrl execute``)."""
    from sjrl.physics.executor import execute

    execution, run = scenario.execution, scenario.run
    return execute(
        world,
        plan_step,
        scenario.robot.params(),
        scenario.disturbance.params(),
        dispatch=execution.dispatch,
        lead=execution.lead,
        steps=run.steps,
        window=run.window,
        seed=seed,
        poses_path=poses_path,
        record_path=record_path,
    )


def _after_step(run, on_step: Callable[[], None] | None):
    """The episode's ``after`` hook: the progress bar, and with ``stop_on_gridlock`` the
    stall watch that ends the seed at its first verdict."""
    watch = StallWatch(run.window) if run.stop_on_gridlock else None

    def after(episode: Episode, arrived: np.ndarray) -> bool:
        if on_step is not None:
            on_step()
        world = episode.world
        return watch is not None and watch.update(world.just_moved, int(arrived.sum())) is not None

    return after


def _run_seed_job(scenario: Scenario, unit: tuple[int, bool, bool]) -> dict[str, Any]:
    """Worker entry point (module level so that a process pool can pickle it)."""
    seed, keep_trace, write_outputs = unit
    return run_seed(scenario, seed, keep_trace=keep_trace, write_outputs=write_outputs)


def run_scenario(
    scenario: Scenario,
    jobs: int | None = None,
    progress: bool = False,
    keep_trace_of_first_seed: bool = False,
    setup: Setup | None = None,
    results: ResultsFile | None = None,
    backend: Backend | None = None,
    outputs_of_first_seed: bool | None = None,
) -> dict[str, Any]:
    """Run every seed of ``scenario`` and return the run summary (docs/cli.md).

    ``jobs`` processes run seeds in parallel (default: the scenario's ``[run] jobs``;
    never more processes than seeds). ``progress`` shows a tqdm bar on stderr when it is
    a terminal: over timesteps in one process, over seeds in parallel. Per-seed results
    keep the scenario's seed order whatever the number of jobs, and are the same with any
    number of jobs. The summary holds ``"first_seed"`` (the first seed's full result,
    with ``wait_count`` and, if ``keep_trace_of_first_seed``, ``trace``); it is not part
    of the JSON summary, see :func:`summary_json`. The first seed writes the pose log and
    recording when ``outputs_of_first_seed`` (default: ``keep_trace_of_first_seed``).

    With ``results`` (a results file of :func:`results_config`) each seed's result is
    appended as it finishes, and seeds already in it are read back instead of run; the
    first seed runs again when its trace is kept (traces are not stored in the file).

    ``backend`` (default: the scenario's ``[run] backend``, sjrl.pool) says where the
    seeds run; on Ray every seed is a Ray task, even with one job.
    """
    start = time.perf_counter()
    backend = scenario.run.pool if backend is None else backend
    seeds = list(scenario.run.seeds)
    jobs = min(scenario.run.jobs if jobs is None else jobs, len(seeds))
    if jobs < 1:
        raise ValueError(f"jobs must be a positive integer, got {jobs}")
    given = setup is not None
    if setup is None:
        setup = prepare(scenario)
    show = progress and sys.stderr.isatty()
    if outputs_of_first_seed is None:
        outputs_of_first_seed = keep_trace_of_first_seed
    keep = [(keep_trace_of_first_seed and i == 0, outputs_of_first_seed and i == 0)
            for i in range(len(seeds))]  # fmt: skip
    # A seed that keeps its trace or writes files runs again (neither is in the file).
    done = {i: r for i, r in already_done(results, seeds).items() if not any(keep[i])}
    todo = [i for i in range(len(seeds)) if i not in done]
    todo_seeds, todo_keep = [seeds[i] for i in todo], [keep[i] for i in todo]
    on_result = None if results is None else functools.partial(_append_seed, results)
    if jobs == 1 and backend.kind == "local":
        ran = _run_sequential(scenario, todo_seeds, todo_keep, setup, show, on_result)
    else:
        ran = _run_parallel(scenario, todo_seeds, todo_keep, jobs, show, on_result, backend)
    done.update(zip(todo, ran, strict=True))
    per_seed = [done[i] for i in range(len(seeds))]
    summary = _summarize(scenario, setup, per_seed, jobs)
    # With a setup passed in, its preparation belongs to this run's wall time too.
    summary["total_wall_s"] = time.perf_counter() - start + (setup.prepare_s if given else 0.0)
    summary["first_seed"] = per_seed[0]
    return summary


def results_config(scenario: Scenario, setup: Setup) -> dict[str, Any]:
    """What every seed's result depends on: the configuration of a run's results file
    (sjrl.results). Not the seeds (they are the units), the jobs and backend (results do
    not depend on them) or the output files."""
    tables = scenario.to_dict()
    del tables["output"]
    tables["run"] = {k: v for k, v in tables["run"].items()
                     if k not in ("seeds", *PLACEMENT_KEYS)}  # fmt: skip
    described = {k: v for k, v in describe(scenario, setup).items() if k != "seeds"}
    return {"run": described, "scenario": tables}


def _append_seed(results: ResultsFile, result: dict[str, Any]) -> None:
    """Append a finished seed to the results file, without its trace and LoRR output;
    not again when it is there already (the first seed, run again for its trace)."""
    if results.get(result["seed"]) is None:
        kept = {k: v for k, v in result.items() if k not in ("trace", "lorr")}
        results.append(result["seed"], kept)


def _run_sequential(scenario, seeds, keep, setup, show, on_result=None) -> list[dict[str, Any]]:
    bar = None
    if show:
        from tqdm import tqdm

        bar = tqdm(total=len(seeds) * scenario.run.steps, unit="step", file=sys.stderr)
    results = []
    try:
        for seed, (keep_trace, write_outputs) in zip(seeds, keep, strict=True):
            if bar is not None:
                bar.set_description(f"seed {seed}")
            on_step = None if bar is None else bar.update
            results.append(run_seed(scenario, seed, setup=setup, keep_trace=keep_trace,
                                    on_step=on_step, write_outputs=write_outputs))  # fmt: skip
            if on_result is not None:
                on_result(results[-1])
    finally:
        if bar is not None:
            bar.close()
    return results


def _run_parallel(scenario, seeds, keep, jobs, show, on_result=None,
                  backend: Backend | None = None) -> list[dict[str, Any]]:  # fmt: skip
    job = functools.partial(_run_seed_job, scenario)
    each = None if on_result is None else (lambda i, result: on_result(result))
    where = "Ray" if backend is not None and backend.kind == "ray" else f"{jobs} processes"
    units = [(seed, *kept) for seed, kept in zip(seeds, keep, strict=True)]
    return map_units(job, units, jobs, progress=show, unit="seed",
                     desc=f"{len(seeds)} seeds on {where}", on_result=each,
                     backend=backend or Backend())  # fmt: skip


# The [planner] keys that make a planner hold over long runs (sjrl.planners.online and
# the random restarts of sjrl.planners.base), recorded with every summary.
PLANNER_OPTIONS = ("online_guidance", "online_guidance_weight", "flow_guidance",
                   "flow_guidance_weight", "online_guidance_memory", "restart_after")  # fmt: skip


def describe(scenario: Scenario, setup: Setup) -> dict[str, Any]:
    """The configuration part of a run summary (everything but the measured figures)."""
    m = setup.map
    return {
        "sjrl_version": sjrl.__version__,
        "scenario": scenario.name,
        "scenario_file": None if scenario.path is None else str(scenario.path),
        "map": m.name,
        "map_source": scenario.map.spec(),
        "map_digest": m.digest(),
        "height": m.height,
        "width": m.width,
        "free_cells": m.num_vertices,
        "model": scenario.model,
        "planner": scenario.planner.name,
        "planner_options": {key: getattr(scenario.planner, key) for key in PLANNER_OPTIONS},
        "guidance": setup.guidance_source,
        "guidance_digest": cost_digest(setup.guidance),
        "tasks": str(scenario.agents.problem or scenario.agents.tasks),
        "agents": scenario.agents.count,
        "steps": scenario.run.steps,
        "seeds": list(scenario.run.seeds),
        "window": scenario.run.window,
        "warmup": scenario.run.warmup_steps,
    }


def _summarize(
    scenario: Scenario, setup: Setup, results: list[dict[str, Any]], jobs: int
) -> dict[str, Any]:
    summary = describe(scenario, setup)
    summary["jobs"] = jobs
    for key in SEED_FIGURES:
        summary[key] = seed_stats([r[key] for r in results])
    summary["planner_ms_max"] = max(r["planner_ms_max"] for r in results)
    summary["heuristic_s"] = setup.heuristic_s + sum(r["heuristic_s"] for r in results)
    summary["heuristic_cached"] = setup.heuristic_cached
    summary["heuristic_mode"] = "all-goals" if setup.heuristic.all_goals else "on-demand"
    summary["prepare_s"] = setup.prepare_s
    summary["time_course"] = _course_summary(scenario, results)
    if "physical" in results[0]:
        summary["execution"] = scenario.to_dict()["execution"]
        summary["robot"] = scenario.to_dict()["robot"]
        summary["disturbance"] = scenario.to_dict()["disturbance"]
        physical = [r["physical"] for r in results]
        summary["physical"] = {
            key: over_seeds([p[key] for p in physical])
            for key in physical[0]
            if key not in PER_SEED_ONLY
        }
        if "groups" in physical[0]:  # a mixed fleet: each fidelity group's figures
            summary["physical"]["groups"] = {
                name: {k: over_seeds([p["groups"][name][k] for p in physical]) for k in figures}
                for name, figures in physical[0]["groups"].items()
            }
    return summary


# Physical results that stay in each seed's result (``first_seed``: what a LoRR output
# writes), not in the summary: per-robot lists, no figures to average.
PER_SEED_ONLY = ("delay_intervals",)


def over_seeds(values: list[Any]) -> Any:
    """Per-seed values of a physical figure over seeds: numbers as mean/std/per_seed,
    lists (windows) as their mean per index and per seed, anything else the first seed's."""
    first = values[0]
    if isinstance(first, int | float) and not isinstance(first, bool):
        return seed_stats(values)
    if isinstance(first, list):
        longest = max(len(v) for v in values)
        mean = [float(np.mean([v[k] for v in values if k < len(v)])) for k in range(longest)]
        return {"mean": mean, "per_seed": values}
    return first


def _course_summary(scenario: Scenario, results: list[dict[str, Any]]) -> dict[str, Any]:
    """The time course over seeds: windows (mean and per seed), the worst verdict, and per
    seed the verdicts, their first timesteps and where a seed was stopped."""
    verdicts = [r["verdict"] for r in results]
    return {
        "window": scenario.run.window,
        "windows": over_seeds([r["windows"] for r in results]),
        "verdict": max(verdicts, key=VERDICTS.index),
        "verdicts": verdicts,
        "verdict_t": [r["verdict_t"] for r in results],
        "stopped_at": [r["stopped_at"] for r in results],
    }


def summary_json(summary: dict[str, Any]) -> dict[str, Any]:
    """The summary without the in-memory extras (``first_seed``), ready for json.dump."""
    return {k: v for k, v in summary.items() if k != "first_seed"}


# Tables -----------------------------------------------------------------------------


def format_summary(summary: dict[str, Any]) -> str:
    """The table `sjrl run` prints: one row per seed and a mean ± std row."""
    head = (
        f"{summary['scenario']}: {summary['map']} ({summary['height']}x{summary['width']}, "
        f"{summary['free_cells']} free), model {summary['model']}, planner "
        f"{summary['planner']}, guidance {Path(summary['guidance']).name}, "
        f"{summary['agents']} agents, {summary['steps']} steps"
    )
    columns = [
        ("throughput", "throughput", "{:.4f}"),
        ("steady_throughput", "steady", "{:.4f}"),
        ("decay_ratio", "decay", "{:.2f}"),
        ("finished", "finished", "{:.0f}"),
        ("planner_ms_per_step", "planner ms/step", "{:.3f}"),
        ("wait_fraction", "wait frac", "{:.4f}"),
        ("mpd", "MPD", "{:.2f}"),
    ]
    course = summary["time_course"]
    rows = [["seed", *(title for _, title, _ in columns), "verdict"]]
    for i, seed in enumerate(summary["seeds"]):
        cells = [fmt.format(summary[k]["per_seed"][i]) for k, _, fmt in columns]
        rows.append([str(seed), *cells, _verdict_text(course, i)])
    if len(summary["seeds"]) > 1:
        rows.append(
            [
                "mean ± std",
                *(
                    f"{fmt.format(summary[k]['mean'])} ± {fmt.format(summary[k]['std'])}"
                    if k != "finished"
                    else f"{summary[k]['mean']:.1f} ± {summary[k]['std']:.1f}"
                    for k, _, fmt in columns
                ),
                course["verdict"],
            ]
        )
    widths = [max(len(r[c]) for r in rows) for c in range(len(rows[0]))]
    lines = [head]
    for k, row in enumerate(rows):
        lines.append("  ".join(cell.rjust(w) for cell, w in zip(row, widths, strict=True)))
        if k == 0 or (k == len(rows) - 2 and len(summary["seeds"]) > 1):
            lines.append("  ".join("-" * w for w in widths))
    windows = " ".join(f"{w:.2f}" for w in course["windows"]["mean"])
    lines.append(f"throughput per {course['window']} timesteps (mean over seeds): {windows}")
    if "physical" in summary:
        lines.append(format_physical(summary))
    cache = "cached" if summary["heuristic_cached"] else f"{summary['heuristic_s']:.2f} s"
    lines.append(
        f"heuristic: {cache}; preparation {summary['prepare_s']:.2f} s (map, heuristic, "
        f"warm-up timestep); wall {summary['total_wall_s']:.2f} s on "
        f"{summary['jobs']} process{'es' if summary['jobs'] > 1 else ''}"
    )
    return "\n".join(lines)


def _verdict_text(course: dict[str, Any], seed: int) -> str:
    """``ok``, or ``gridlock at 301`` (``, stopped`` where --stop-on-gridlock ended it)."""
    verdict, t = course["verdicts"][seed], course["verdict_t"][seed]
    stopped = ", stopped" if course["stopped_at"][seed] is not None else ""
    return verdict if t is None else f"{verdict} at {t}{stopped}"


PHYSICAL_COLUMNS = (
    ("goals_per_min", "goals/min", "{:.2f}"),
    ("steady_goals_per_min", "steady goals/min", "{:.2f}"),
    ("physical_decay_ratio", "decay", "{:.2f}"),
    ("throughput_per_nominal_step", "goals/nominal step", "{:.3f}"),
    ("executed_over_planned", "executed/planned", "{:.3f}"),
    ("min_clearance_m", "min clearance m", "{:.3f}"),
    ("contacts", "contacts", "{:.0f}"),
    ("near_misses", "near misses", "{:.0f}"),
    ("realtime_factor", "x real time", "{:.1f}"),
)


# A mixed fleet's per-group figures in the table: key, title, format.
GROUP_COLUMNS = (
    ("min_clearance_m", "min clearance (m)", "{:.3f}"),
    ("contacts", "contacts", "{:.1f}"),
    ("time_below_clearance_s", "below 0.1 m (s)", "{:.2f}"),
    ("tracking_error_mean_m", "tracking mean (m)", "{:.4f}"),
    ("tracking_error_max_m", "max (m)", "{:.3f}"),
)


def format_physical(summary: dict[str, Any]) -> str:
    """The physical-execution part of the `sjrl run` table (mean ± std over seeds)."""
    phys = summary["physical"]
    ex, robot, dist = summary["execution"], summary["robot"], summary["disturbance"]
    lorr = ""
    if dist.get("lorr_event", "none") != "none":
        lorr = (f" + LoRR delays ({dist['lorr_event']}, p {dist['lorr_p']}, "
                f"{dist['lorr_min']:g}-{dist['lorr_max']:g} ticks)")  # fmt: skip
    lines = [
        f"physics: {robot['fidelity']} robots ({robot['preset']}), dispatch {ex['dispatch']}, "
        f"lead {ex['lead']}, disturbance {dist['level']}{lorr}"
    ]
    for key, title, fmt in PHYSICAL_COLUMNS:
        value = phys[key]
        if value is None:  # a figure the fidelity cannot measure (ticks: no geometry)
            lines.append(f"  {title:>20}: n/a")
            continue
        lines.append(f"  {title:>20}: {fmt.format(value['mean'])} ± {fmt.format(value['std'])}")
    for name, figures in phys.get("groups", {}).items():  # a mixed fleet's groups
        cells = [f"{figures['robots']['mean']:.0f} robots"]
        for key, title, fmt in GROUP_COLUMNS:
            value = figures[key]
            if value is None:
                cells.append(f"{title} n/a")
            else:
                cells.append(f"{title} {fmt.format(value['mean'])} ± {fmt.format(value['std'])}")
        lines.append(f"  {name + ' robots':>20}: " + ", ".join(cells))
    windows = " ".join(f"{w:.1f}" for w in phys["goals_per_min_windows"]["mean"])
    window = summary["time_course"]["window"]
    lines.append(f"  goals/min per {window} nominal timesteps of physical time: {windows}")
    return "\n".join(lines)
