"""``sjrl execute``: a finished plan executed physically, from an lmapf-trace/1 or LoRR file.

A plan is a whole discrete history: start states, one joint move per timestep and the
tasks it served. :func:`load_plan` reads it (a trace, or a League of Robot Runners output
file through ``sjrl.lorr.read_output``), checks it under its model (or another one of
the same kind) with :func:`sjrl.validate.trace_violations`, and turns it into joint
actions. :func:`run_plan` then executes it with the physical executor once per seed:
a World starts from the plan's start states, replays the plan's tasks per agent in the
order they were assigned (:class:`PlanGoals`), and commits the plan's next joint action
whenever the executor asks for a timestep. Goals therefore count where the plan's tasks
are physically reached, and the seeds vary only the disturbances.

The physical settings come from a Scenario (:func:`plan_scenario`: a base scenario's
``[execution]``, ``[robot]`` and ``[disturbance]`` tables with ``TABLE.KEY=VALUE``
settings on top), so that they are checked exactly as a scenario file's are. The summary
holds the same ``physical`` figures as ``sjrl run`` (docs/cli.md) and the plan's own grid
figures.
"""

from __future__ import annotations

import gzip
import json
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import sjrl
from sjrl.errors import IllegalMove, ScenarioError
from sjrl.grid import Map, load_map
from sjrl.kinematics import MODELS, get_model, infer_actions
from sjrl.registry import default_planner
from sjrl.runner import PER_SEED_ONLY, execute_physically, format_physical, over_seeds
from sjrl.scenario import Scenario, parse_scenario, setting_at_fault
from sjrl.timecourse import time_course, world_record
from sjrl.trace import TRACE_FORMAT, read_trace
from sjrl.validate import trace_violations
from sjrl.world import World

# The scenario tables that `--set TABLE.KEY=VALUE` may change: the physical settings.
PHYSICS_TABLES = ("execution", "robot", "disturbance")
LORR_FORMAT = "lorr"


# Reading and checking ---------------------------------------------------------------


@dataclass(frozen=True)
class Plan:
    """A checked plan. ``vertices`` and ``orientations`` are ``[steps + 1, N]`` (every
    timestep's states), ``actions`` ``[steps, N]`` (the model's action codes), ``goals[i]``
    agent i's goal vertices in the order the plan assigned them."""

    source: str
    format: str  # TRACE_FORMAT or LORR_FORMAT
    map: Map
    model: str
    plan_model: str  # the model the file states (``model`` may override it)
    vertices: np.ndarray
    orientations: np.ndarray
    actions: np.ndarray
    goals: tuple[tuple[int, ...], ...]
    finished: int  # goals the plan finished

    @property
    def num_agents(self) -> int:
        return int(self.vertices.shape[1])

    @property
    def steps(self) -> int:
        return int(self.actions.shape[0])

    @property
    def throughput(self) -> float:
        return self.finished / self.steps


class PlanGoals:
    """A goal stream that replays a plan's tasks: agent i's k-th goal is the k-th task the
    plan assigned to it. An sjrl plan fits the world's rules exactly. A LoRR plan may not:
    a task on the agent's own cell (the kit finishes it on the spot) is skipped, and an
    agent whose tasks ran out (the kit leaves agents idle) gets ``unreached[i]``, a vertex
    its plan never visits, so that no goal counts that the plan did not serve."""

    def __init__(self, goals: Sequence[Sequence[int]], unreached: Sequence[int]) -> None:
        self.queues = [deque(agent_goals) for agent_goals in goals]
        self.unreached = unreached

    def next_goal(self, agent: int, current: int) -> int:
        queue = self.queues[agent]
        while queue and queue[0] == current:
            queue.popleft()
        if queue:
            return queue.popleft()
        if self.unreached[agent] < 0:
            raise RuntimeError(f"the plan holds no further task for agent {agent}")
        return self.unreached[agent]


def load_plan(
    path: str | Path,
    map_spec: str | None = None,
    model: str | None = None,
    *,
    default_map: str | None = None,
) -> Plan:
    """Read, check and convert the plan in ``path`` (docs/cli.md, ``sjrl execute``).

    ``map_spec`` (a .map file, a shipped map's name or a generator spec) is the map of a
    LoRR output file, which names none (``default_map`` stands in when it is None), and
    replaces a trace's embedded map. ``model`` checks and executes the plan under another
    model of the same kind (r2 or rotation for rotation plans, robust or standard for
    vertex plans). Raises ValueError (MapError, IllegalMove) with one line: an unreadable
    file, a LoRR file without a map, an invalid plan naming the rule, agents and timestep.
    """
    document = read_plan(path, map_spec, model, default_map=default_map)
    return check_plan(document, str(path))


def read_plan(
    path: str | Path,
    map_spec: str | None = None,
    model: str | None = None,
    *,
    default_map: str | None = None,
) -> dict[str, Any]:
    """The plan in ``path`` as an lmapf-trace/1 document, with ``map_spec`` and ``model``
    applied as :func:`load_plan` says; not yet checked. Two keys of its own say where it
    came from: ``plan_model`` (the file's model, where ``model`` replaced it) and
    ``source_format`` (``lorr`` for a LoRR output file)."""
    path = Path(path)
    if model is not None and model not in MODELS:
        raise ValueError(f"--model: unknown model {model!r} (models: {', '.join(MODELS)})")
    try:
        document = read_trace(path)
    except ValueError:
        if not _is_lorr_output(path):
            raise
        document = _read_lorr(path, map_spec or default_map, model)
    else:
        if map_spec is not None:
            grid_map = load_map(map_spec)
            document = {**document, "map": {
                "name": grid_map.name, "height": grid_map.height, "width": grid_map.width,
                "grid": grid_map.grid_lines(),
            }}  # fmt: skip
    stated = document.get("model")
    if model is not None and model != stated:
        if stated in MODELS and get_model(stated).rotates != get_model(model).rotates:
            kind = "rotation" if get_model(stated).rotates else "vertex"
            same = [m for m in MODELS if get_model(m).rotates == get_model(stated).rotates]
            raise ValueError(
                f"--model {model}: {path} is a {kind} plan (model {stated}); it can be "
                f"checked under {' or '.join(same)} only"
            )
        document = {**document, "model": model, "plan_model": stated}
    return document


def _is_lorr_output(path: Path) -> bool:
    """Whether ``path`` holds a JSON object with LoRR's ``actionModel`` and no ``format``."""
    try:
        raw = path.read_bytes()
        if raw[:2] == b"\x1f\x8b":
            raw = gzip.decompress(raw)
        document = json.loads(raw)
    except (OSError, EOFError, ValueError):
        return False
    return isinstance(document, dict) and "actionModel" in document and "format" not in document


def _read_lorr(path: Path, map_spec: str | None, model: str | None) -> dict[str, Any]:
    if map_spec is None:
        raise ValueError(
            f"{path}: a LoRR output file does not name its map; give it with --map NAME_OR_PATH"
        )
    try:
        from sjrl.lorr import read_output  # only for LoRR files
    except ImportError:
        raise ValueError(f"{path}: reading LoRR output files needs sjrl.lorr, which this "
                         "installation lacks") from None  # fmt: skip
    document = read_output(path, load_map(map_spec), model=model or "rotation")
    return {**document, "source_format": LORR_FORMAT}


def check_plan(document: dict[str, Any], source: str) -> Plan:
    """Check a plan document under its model and convert it; IllegalMove (one line naming
    the rule, the agents and the timestep) when it breaks a rule.

    A LoRR output file is checked for its motion only: the kit's scheduler may leave
    agents idle or reassign tasks, which sjrl's goal bookkeeping (each agent holds one
    goal, finished on first arrival) would count as errors; its tasks are replayed by
    sjrl's rule, so the goals counted may differ from the file's numTaskFinished."""
    model = document.get("model")
    motion_only = document.get("source_format") == LORR_FORMAT
    try:
        violations = trace_violations(document, limit=2, tasks=not motion_only)
    except (TypeError, KeyError, IndexError) as err:  # content the checker did not expect
        violations = [f"malformed plan: {type(err).__name__}: {err}"]
    if violations:
        more = "; more follow (sjrl validate lists them)" if len(violations) > 1 else ""
        raise IllegalMove(f"{source}: invalid under {model}: {violations[0]}{more}")
    if int(document["steps"]) < 1:
        raise IllegalMove(f"{source}: the plan has no timesteps to execute")
    grid = document["map"]["grid"]
    grid_map = Map.from_text("\n".join(grid), name=document["map"].get("name", "plan"))
    states = np.asarray(document["states"], dtype=np.int64)
    vertices = grid_map.index[states[..., 0], states[..., 1]].astype(np.int64)
    orientations = states[..., 2]
    # Every transition is one action (the check above says so): infer them all at once.
    actions = infer_actions(get_model(model), grid_map.nbr, vertices[:-1], orientations[:-1],
                            vertices[1:], orientations[1:])  # fmt: skip
    tasks = sorted(document["tasks"], key=lambda task: (task["agent"], task["assigned"]))
    goals: list[list[int]] = [[] for _ in range(vertices.shape[1])]
    for task in tasks:
        goals[task["agent"]].append(grid_map.vertex(*task["goal"]))
    return Plan(
        source=source,
        format=document.get("source_format", TRACE_FORMAT),
        map=grid_map,
        model=model,
        plan_model=document.get("plan_model", model),
        vertices=vertices,
        orientations=orientations,
        actions=actions,
        goals=tuple(tuple(agent_goals) for agent_goals in goals),
        finished=sum(task["finished"] is not None for task in tasks),
    )


# Physical settings ------------------------------------------------------------------


def plan_scenario(
    base: Scenario,
    plan: Plan,
    settings: Sequence[tuple[str, str, str, Any]] = (),
    seeds: Sequence[int] | None = None,
    steps: int | None = None,
    window: int | None = None,
    warmup: int | None = None,
) -> Scenario:
    """The scenario that executes ``plan``: ``base``'s physical tables with ``settings``
    ((flag, table, key, value), as :func:`sjrl.scenario.parse_setting` gives) on top, physical
    execution, the plan's model and agents, ``steps`` (default: the whole plan), and
    ``seeds``, ``window`` and ``warmup`` (default: the base's; a base warm-up that leaves
    no executed timestep after it falls back to half of them). Errors name the flag of the
    setting at fault."""
    data = base.to_dict()
    steps = plan.steps if steps is None else steps
    if isinstance(steps, int) and steps > plan.steps:
        raise ScenarioError(f"must be at most the plan's {plan.steps} timesteps, got {steps}",
                            table="run", key="steps")  # fmt: skip
    if base.run.warmup is not None and base.run.warmup < steps and warmup is None:
        warmup = base.run.warmup
    run = {"steps": steps, "seeds": list(base.run.seeds) if seeds is None else seeds,
           "window": base.run.window if window is None else window}  # fmt: skip
    if warmup is not None:
        run["warmup"] = warmup
    tables = {table: dict(data.get(table, {})) for table in PHYSICS_TABLES}
    for where, table, key, value in settings:
        if (table, key) == ("execution", "mode") and value != "physics":
            raise ScenarioError("a plan is always executed physically", where=where)
        tables[table][key] = value
    tables["execution"]["mode"] = "physics"
    scenario_data = {
        "map": data["map"],  # the plan brings its own map; this one is never loaded
        "agents": {"count": plan.num_agents},
        "model": {"name": plan.model},
        "planner": {"name": default_planner(plan.model)},
        "run": run,
        **tables,
    }
    try:
        return parse_scenario(scenario_data, base.path, Path("."))
    except ScenarioError as err:
        where = setting_at_fault(err, settings)
        if where is None:
            raise
        raise ScenarioError(err.reason, where=where) from None


# Execution --------------------------------------------------------------------------


def plan_world(plan: Plan) -> World:
    """A world in the plan's start states whose goal stream replays the plan's tasks."""
    goals = plan.goals
    unreached = [_unvisited(plan.map.num_vertices, plan.vertices[:, i])
                 for i in range(plan.num_agents)]  # fmt: skip
    starts = (plan.vertices[0], plan.orientations[0])
    return World(plan.map, plan.model, plan.num_agents,
                 tasks=lambda rng: PlanGoals(goals, unreached), starts=starts)  # fmt: skip


def _unvisited(num_vertices: int, path: np.ndarray) -> int:
    """The first vertex ``path`` never visits (-1 if it visits them all)."""
    free = np.ones(num_vertices, dtype=bool)
    free[path] = False
    found = np.flatnonzero(free)
    return int(found[0]) if found.size else -1


def execute_plan(
    plan: Plan,
    scenario: Scenario,
    seed: int,
    *,
    keep_trace: bool = False,
    poses_path: Path | None = None,
    record_path: Path | None = None,
    on_step: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """Execute the first ``scenario.run.steps`` timesteps of ``plan`` physically, with
    disturbances seeded by ``seed``. Returns ``seed``, ``physical`` (the executor's
    figures, as in ``sjrl run``), the replay's grid figures (``throughput``, ``finished``
    and the time course of sjrl.timecourse) and ``wall_s``; with ``keep_trace`` also
    ``trace``, the replay's lmapf-trace/1 document (the plan's states, as executed)."""
    start = time.perf_counter()
    world = plan_world(plan)

    def plan_step() -> np.ndarray:
        """Commit the plan's next joint action; the agents that finished a goal."""
        arrived = world.step(plan.actions[world.t])
        if on_step is not None:
            on_step()
        return arrived

    physical = execute_physically(scenario, world, plan_step, seed, poses_path, record_path)
    run = scenario.run
    result: dict[str, Any] = {
        "seed": seed,
        "physical": physical,
        "throughput": world.throughput,
        "finished": world.finished,
        **time_course(*world_record(world), run.window, run.warmup_steps).figures(),
    }
    if keep_trace:
        result["trace"] = world.to_trace()
    result["wall_s"] = time.perf_counter() - start
    return result


def run_plan(
    plan: Plan,
    scenario: Scenario,
    progress: bool = False,
    poses_path: Path | None = None,
    record_path: Path | None = None,
) -> dict[str, Any]:
    """Execute ``plan`` once per seed of ``scenario`` (from :func:`plan_scenario`) and
    return the summary that ``sjrl execute --json`` writes (docs/cli.md). The first seed
    writes the pose log and the recording. ``progress``: a tqdm bar over timesteps on
    stderr when it is a terminal."""
    start = time.perf_counter()
    seeds = list(scenario.run.seeds)
    bar = None
    if progress and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=len(seeds) * scenario.run.steps, unit="step", file=sys.stderr)
    results = []
    try:
        for k, seed in enumerate(seeds):
            if bar is not None:
                bar.set_description(f"seed {seed}")
            results.append(
                execute_plan(
                    plan, scenario, seed,
                    poses_path=poses_path if k == 0 else None,
                    record_path=record_path if k == 0 else None,
                    on_step=None if bar is None else bar.update,
                )
            )  # fmt: skip
    finally:
        if bar is not None:
            bar.close()
    summary = describe(plan, scenario)
    grid = results[0]  # the replay is the same for every seed
    for key in ("throughput", "finished", "steady_throughput", "decay_ratio", "stuck_agents"):
        summary[key] = grid[key]
    summary["time_course"] = {key: grid[key] for key in ("windows", "verdict", "verdict_t")} | {
        "window": scenario.run.window
    }
    settings = scenario.to_dict()
    for table in PHYSICS_TABLES:
        summary[table] = settings[table]
    physical = [r["physical"] for r in results]
    # The same reduction over seeds as sjrl run's summary.
    summary["physical"] = {
        key: over_seeds([p[key] for p in physical])
        for key in physical[0]
        if key not in PER_SEED_ONLY
    }
    summary["incomplete_seeds"] = [r["seed"] for r in results if r["physical"]["incomplete"]]
    summary["total_wall_s"] = time.perf_counter() - start
    return summary


def describe(plan: Plan, scenario: Scenario) -> dict[str, Any]:
    """The configuration part of an execution summary."""
    m = plan.map
    return {
        "sjrl_version": sjrl.__version__,
        "plan": plan.source,
        "plan_format": plan.format,
        "map": m.name,
        "map_digest": m.digest(),
        "height": m.height,
        "width": m.width,
        "free_cells": m.num_vertices,
        "model": plan.model,
        "plan_model": plan.plan_model,
        "agents": plan.num_agents,
        "plan_steps": plan.steps,
        "plan_throughput": plan.throughput,
        "steps": scenario.run.steps,
        "seeds": list(scenario.run.seeds),
        "window": scenario.run.window,
        "warmup": scenario.run.warmup_steps,
    }


def format_summary(summary: dict[str, Any]) -> str:
    """The table `sjrl execute` prints: the plan, its grid figures, the physical figures
    (mean ± std over seeds) as `sjrl run` prints them."""
    steps = summary["steps"]
    of = (
        "" if steps == summary["plan_steps"] else f" (the first {steps} of {summary['plan_steps']})"
    )
    model = summary["model"]
    if model != summary["plan_model"]:
        model = f"{model} (plan: {summary['plan_model']})"
    course = summary["time_course"]
    verdict = course["verdict"] if course["verdict_t"] is None else (
        f"{course['verdict']} at {course['verdict_t']}"
    )  # fmt: skip
    lines = [
        f"plan {summary['plan']}: {summary['map']} ({summary['height']}x{summary['width']}, "
        f"{summary['free_cells']} free), model {model}, {summary['agents']} agents, "
        f"{steps} steps{of}",
        f"grid: throughput {summary['throughput']:.4f}, {summary['finished']} goals, steady "
        f"{summary['steady_throughput']:.4f}, decay {summary['decay_ratio']:.2f}, verdict "
        f"{verdict}; seeds {' '.join(str(s) for s in summary['seeds'])}",
        format_physical(summary),
    ]
    if summary["incomplete_seeds"]:
        seeds = " ".join(str(s) for s in summary["incomplete_seeds"])
        lines.append(f"  incomplete (stopped at the time cap): seeds {seeds}")
    lines.append(f"wall {summary['total_wall_s']:.2f} s")
    return "\n".join(lines)
