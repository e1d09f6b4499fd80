"""Scenario files: TOML, one table per concern, turned into frozen, validated dataclasses.

A scenario says which map, how many agents, which model and planner, how long and with
which seeds to run, and where to write results. ``docs/scenarios.md`` documents every key.

Every problem is a :class:`ScenarioError` whose one-line message names the file, the
table and the key, e.g. ``scenarios/x.toml: [agents] count: must be a positive integer,
got -3``. Paths inside a scenario resolve relative to the scenario file; paths given as
command-line overrides resolve relative to the working directory.
"""

from __future__ import annotations

import contextlib
import dataclasses
import numbers
import tomllib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any

from sjrl.errors import ParamError, ProblemError, ScenarioError
from sjrl.grid import GENERATOR_NAMES, shipped_maps
from sjrl.lorr import read_header
from sjrl.physics.params import DisturbanceParams, RobotParams, level
from sjrl.planners.online import DEFAULT_FLOW_WEIGHT as FLOW_WEIGHT
from sjrl.planners.online import DEFAULT_WEIGHT as ONLINE_WEIGHT
from sjrl.planners.online import MEMORY as ONLINE_MEMORY
from sjrl.planners.online import OnlineGuidance
from sjrl.planners.plugin import is_known, is_plugin, planner_models, planner_names
from sjrl.pool import Backend
from sjrl.registry import (
    BACKENDS,
    CHECKPOINT_PLANNERS,
    DEFAULT_MODEL,
    DISPATCH_MODES,
    DISTURBANCE_LEVELS,
    DISTURBANCE_NUMBERS,
    EXECUTION_MODES,
    FIDELITIES,
    GUIDANCE_NAMED,
    LEARNED_PLANNERS,
    LORR_DURATIONS,
    LORR_EVENTS,
    MODELS,
    REWARDS,
    ROBOT_NUMBERS,
    ROBOT_PRESETS,
    SHIELDS,
    default_planner,
)
from sjrl.timecourse import DEFAULT_WINDOW

DEFAULT_STEPS = 512
DEFAULT_LEAD = 10
TASKS_UNIFORM = "uniform"
GUIDANCE_CHOICES = '"uniform", "expert", a .npy file or a checkpoint (its trained graph)'
CHECKPOINT_HINT = 'give one with [planner] checkpoint = "models/policies/NAME" or --checkpoint PATH'


# Value checks --------------------------------------------------------------------------
def _show(value: Any) -> str:
    """A value as the user wrote it in TOML, for 'got ...' in messages."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, Mapping):
        return "a table"
    return repr(value)


def _positive_int(value: Any, table: str, key: str) -> int:
    # bool is an int subclass in Python, but `count = true` is a mistake, not 1.
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise ScenarioError(f"must be a positive integer, got {_show(value)}", table=table, key=key)
    return value


def _non_negative_int(value: Any, table: str, key: str, note: str = "") -> int:
    """``note``, e.g. " (0: off)", follows "integer" in the message."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ScenarioError(
            f"must be a non-negative integer{note}, got {_show(value)}", table=table, key=key
        )
    return value


def _string(value: Any, table: str, key: str) -> str:
    if not isinstance(value, str):
        raise ScenarioError(f"must be a string, got {_show(value)}", table=table, key=key)
    return value


def _choice(value: Any, choices: Sequence[str], table: str, key: str) -> str:
    value = _string(value, table, key)
    if value not in choices:
        raise ScenarioError(
            f"must be one of {', '.join(choices)}, got {_show(value)}", table=table, key=key
        )
    return value


def _existing_file(path: Path, table: str, key: str, what: str = "file") -> None:
    if not path.is_file():
        state = "is a directory" if path.is_dir() else "not found"
        raise ScenarioError(f"{what} {state}: {path}", table=table, key=key)


def _backend(spec: Any, table: str) -> None:
    """A spec's ``backend`` and ``ray_address`` (the address is kept, and used, only under
    ``backend = "ray"``, so that a scenario can name its cluster and ``--ray`` use it)."""
    _choice(spec.backend, BACKENDS, table, "backend")
    if spec.ray_address is not None and not _string(spec.ray_address, table, "ray_address"):
        raise ScenarioError('must be an address such as "auto" or "HOST:6379", got ""',
                            table=table, key="ray_address")  # fmt: skip


def _seeds(value: Any, table: str = "run", key: str = "seeds") -> tuple[int, ...]:
    """An int n means seeds 0..n-1; a list gives the seeds themselves."""
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        value = int(value)
        if value <= 0:
            raise ScenarioError(
                f"a number of seeds must be positive, got {value}", table=table, key=key
            )
        return tuple(range(value))
    if isinstance(value, str | bytes | Mapping) or not isinstance(value, Iterable):
        raise ScenarioError(
            f"must be a list of non-negative integers or a positive integer, got {_show(value)}",
            table=table,
            key=key,
        )
    seeds = tuple(value)
    if not seeds:
        raise ScenarioError("must not be empty", table=table, key=key)
    for seed in seeds:
        # numbers.Integral lets numpy integers through from code; bool is never a seed.
        if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
            raise ScenarioError(
                f"every seed must be a non-negative integer, got {_show(seed)}",
                table=table,
                key=key,
            )
    seeds = tuple(int(seed) for seed in seeds)
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise ScenarioError(
            f"seeds must be distinct, {', '.join(map(str, repeated))} repeated",
            table=table,
            key=key,
        )
    return seeds


def _generator(value: Any, table: str = "map", key: str = "generator") -> str:
    value = _string(value, table, key)
    # The name and the argument list's shape are checked here, cheaply; sjrl.grid checks
    # each argument (and reports it) when it builds the map.
    name, colon, rest = value.partition(":")
    if not value.strip():
        raise ScenarioError("must not be empty", table=table, key=key)
    if name.strip() not in GENERATOR_NAMES:
        raise ScenarioError(
            f"unknown generator {_show(name.strip())} in {_show(value)}; "
            f"valid generators: {', '.join(GENERATOR_NAMES)}",
            table=table,
            key=key,
        )
    if colon and any(not arg.strip() for arg in rest.split(",")):
        raise ScenarioError(
            f"malformed generator spec {_show(value)}: empty argument; "
            "expected NAME or NAME:arg,arg,...",
            table=table,
            key=key,
        )
    return value


# Readers: TOML value -> field value, for the fields that need more than a type check -----
Reader = Callable[[Any, Path, str, str], Any]


def _reads(reader: Reader, default: Any = None) -> Any:
    """A dataclass field whose TOML value ``reader(value, base_dir, table, key)`` turns
    into the field's value (paths resolve against the scenario's folder)."""
    return field(default=default, metadata={"read": reader})


def _optional_path(value: Any, base_dir: Path, table: str, key: str) -> Path | None:
    value = _string(value, table, key)
    return base_dir / value if value else None


def _map_file(value: Any, base_dir: Path, table: str, key: str) -> Path:
    value = _string(value, table, key)
    if not value:
        raise ScenarioError("must not be empty", table=table, key=key)
    path = base_dir / value
    # The name of a shipped map (warehouse_small) where no such file exists.
    return path if path.exists() else shipped_maps().get(value, path)


def _tasks(value: Any, base_dir: Path, table: str, key: str) -> str | Path:
    value = _string(value, table, key)
    if value == TASKS_UNIFORM:
        return value
    if not value:
        raise ScenarioError('must be "uniform" or a path to a task file, got ""', table=table,
                            key=key)  # fmt: skip
    return base_dir / value


def _guidance(value: Any, base_dir: Path, table: str = "planner", key: str = "guidance"):
    value = _string(value, table, key)
    if value in GUIDANCE_NAMED:
        return value
    if not value:
        raise ScenarioError(f'must be {GUIDANCE_CHOICES}, got ""', table=table, key=key)
    return base_dir / value


# The tables ----------------------------------------------------------------------------
@dataclass(frozen=True)
class MapSpec:
    """Where the map comes from: exactly one of a Moving-AI ``.map`` file or a generator."""

    file: Path | None = _reads(_map_file)
    generator: str | None = _reads(lambda value, _, table, key: _generator(value, table, key))

    def __post_init__(self) -> None:
        if (self.file is None) == (self.generator is None):
            found = "both" if self.file is not None else "neither"
            raise ScenarioError(
                f"give exactly one of 'file' or 'generator', got {found}",
                table="map",
                key="file/generator",
            )
        if self.file is not None:
            if not isinstance(self.file, Path):
                raise ScenarioError(
                    f"must be a path, got {_show(self.file)}", table="map", key="file"
                )
            _existing_file(self.file, "map", "file", "map file")
        else:
            _generator(self.generator)

    def spec(self) -> str:
        """The string for the map loader: the resolved file path or the generator spec."""
        return str(self.file) if self.file is not None else str(self.generator)


@dataclass(frozen=True)
class AgentsSpec:
    """How many agents, and where their lifelong goals come from: the uniform stream, a
    task file, or a League of Robot Runners problem (``problem``: its starts and task
    assignment, sjrl.lorr; :func:`_with_problem` fills in its map, its teamSize as
    ``count`` and its v3 keys where the scenario leaves them out)."""

    count: int
    # "uniform" (the seeded uniform stream) or the resolved path of a task file.
    tasks: str | Path = _reads(_tasks, TASKS_UNIFORM)
    # The resolved path of a LoRR problem JSON (docs/lorr.md), or None.
    problem: Path | None = _reads(_optional_path)

    def __post_init__(self) -> None:
        _positive_int(self.count, "agents", "count")
        if isinstance(self.tasks, Path):
            _existing_file(self.tasks, "agents", "tasks", "task file")
        elif self.tasks != TASKS_UNIFORM:
            raise ScenarioError(
                f'must be "uniform" or a path to a task file, got {_show(self.tasks)}',
                table="agents",
                key="tasks",
            )
        if self.problem is not None:
            if not isinstance(self.problem, Path):
                raise ScenarioError(f"must be a path, got {_show(self.problem)}", table="agents",
                                    key="problem")  # fmt: skip
            _existing_file(self.problem, "agents", "problem", "LoRR problem file")
            if self.tasks != TASKS_UNIFORM:
                raise ScenarioError("a LoRR problem brings its own tasks; give tasks or "
                                    "problem, not both", table="agents", key="tasks")  # fmt: skip


def _with_problem(tables: dict[str, Mapping[str, Any]], base_dir: Path):
    """The tables with what ``[agents] problem`` (a LoRR problem JSON) says filled in where
    the scenario is silent: ``[map] file`` (its mapFile), ``[agents] count`` (teamSize)
    and, for a v3 problem, ``[robot] ticks_per_action`` (agentCounter) and the
    ``[disturbance] lorr_*`` keys (delayConfig)."""
    value = tables["agents"].get("problem")
    if value is None or not _string(value, "agents", "problem"):
        return tables
    try:
        header = read_header(base_dir / value)
    except ProblemError as err:
        raise ScenarioError(str(err), table="agents", key="problem") from None
    filled = {name: dict(table) for name, table in tables.items()}
    if not filled["map"]:
        filled["map"] = {"file": str(header.map_file.resolve())}
    filled["agents"].setdefault("count", header.team_size)
    for table, keys in header.scenario_keys().items():
        for key, given in keys.items():
            if key not in TABLES[table]:
                raise ScenarioError(f"the problem sets [{table}] {key}, which this sjrl does not "
                                    "know", table="agents", key="problem")  # fmt: skip
            filled[table].setdefault(key, given)
    return filled


def _planner_name(value: Any) -> None:
    """A built-in planner's name, or a plug-in that loads (sjrl.planners.plugin)."""
    value = _string(value, "planner", "name")
    if not is_known(value):
        raise ScenarioError(
            f"must be one of {', '.join(planner_names())} or a plug-in package.module:Class, "
            f"got {_show(value)}",
            table="planner",
            key="name",
        )
    try:
        planner_models(value)  # imports and checks a plug-in
    except ValueError as err:
        raise ScenarioError(str(err), table="planner", key="name") from None


@dataclass(frozen=True)
class PlannerSpec:
    """The planner (a built-in's name or a plug-in's ``package.module:Class``), its
    guidance graph and (for learned planners) its checkpoint."""

    name: str = "causal_pibt"
    # "uniform", "expert", the resolved path of a .npy array w[V, 5], or of a checkpoint
    # whose trained graph to use (models/policies/NAME).
    guidance: str | Path = _reads(_guidance, "uniform")
    checkpoint: Path | None = _reads(_optional_path)
    # Whether the checkpoint's trained graph (if it has one) replaces `guidance`; false
    # takes only its agent policy, e.g. to run one method's agent on another's graph.
    checkpoint_graph: bool = True
    # Online guidance (sjrl.planners.online): every this many timesteps the graph adapts
    # to the waits met (0: never, the seed's fixed graph), by this much per waiting agent;
    # and (flow) to the contraflow the agents' paths plan, by this much per agent; each
    # estimate keeps this share of the last at an update.
    online_guidance: int = 0
    online_guidance_weight: float = ONLINE_WEIGHT
    flow_guidance: int = 0
    flow_guidance_weight: float = FLOW_WEIGHT
    online_guidance_memory: float = ONLINE_MEMORY
    # Random restarts: an agent stuck on its vertex this many timesteps ranks its
    # candidates at random (0: never, the seed's algorithms).
    restart_after: int = 0

    def __post_init__(self) -> None:
        _planner_name(self.name)
        if isinstance(self.guidance, Path):
            if self.guidance.suffix == ".npy":
                _existing_file(self.guidance, "planner", "guidance", "guidance file")
            elif not self.guidance.with_suffix(".json").is_file():
                state = "not found" if not self.guidance.exists() else "not a checkpoint"
                raise ScenarioError(
                    f"{state}: {self.guidance} (a .npy array or a checkpoint models/policies/NAME)",
                    table="planner",
                    key="guidance",
                )
        elif self.guidance not in GUIDANCE_NAMED:
            raise ScenarioError(
                f"must be {GUIDANCE_CHOICES}, got {_show(self.guidance)}",
                table="planner",
                key="guidance",
            )
        if not isinstance(self.checkpoint_graph, bool):
            raise ScenarioError(
                f"must be true or false, got {_show(self.checkpoint_graph)}",
                table="planner",
                key="checkpoint_graph",
            )
        for key in ("online_guidance", "flow_guidance", "restart_after"):
            _non_negative_int(getattr(self, key), "planner", key, " (0: off)")
        _numbers({"online_guidance_weight": self.online_guidance_weight,
                  "flow_guidance_weight": self.flow_guidance_weight,
                  "online_guidance_memory": self.online_guidance_memory}, "planner")  # fmt: skip
        if not self.online_guidance_memory < 1:
            raise ScenarioError(f"must be in [0, 1), got {_show(self.online_guidance_memory)}",
                                table="planner", key="online_guidance_memory")  # fmt: skip
        for key in ("online_guidance", "flow_guidance", "restart_after"):
            if is_plugin(self.name) and getattr(self, key):
                raise ScenarioError(f"must be 0 for a plug-in planner, got {getattr(self, key)}",
                                    table="planner", key=key)  # fmt: skip
        if self.checkpoint is not None:
            if self.name not in CHECKPOINT_PLANNERS:
                raise ScenarioError(
                    f"planner {self.name} takes no checkpoint (only "
                    f"{', '.join(CHECKPOINT_PLANNERS)} do); name the planner that was "
                    "trained, e.g. --planner sarl",
                    table="planner",
                    key="checkpoint",
                )
            # NAME, NAME.pt or NAME.json all name the checkpoint pair NAME.pt + NAME.json.
            if not self.checkpoint.with_suffix(".json").is_file():
                _existing_file(self.checkpoint, "planner", "checkpoint", "checkpoint")
        elif self.name in LEARNED_PLANNERS:
            raise ScenarioError(
                f"planner {self.name} needs a trained checkpoint; {CHECKPOINT_HINT}",
                table="planner",
                key="checkpoint",
            )

    @property
    def online(self) -> OnlineGuidance | None:
        """The planner's online guidance settings, or None when it is off."""
        if not (self.online_guidance or self.flow_guidance):
            return None
        return OnlineGuidance(self.online_guidance, float(self.online_guidance_weight),
                              self.flow_guidance, float(self.flow_guidance_weight),
                              float(self.online_guidance_memory))  # fmt: skip


@dataclass(frozen=True)
class RunSpec:
    """How long to run, with which seeds (one run per seed), on how many processes and
    where (``backend``: this machine's process pool or Ray tasks, sjrl.pool; ``ray_address``
    the cluster, None: a local Ray instance), and how its time course is read
    (sjrl.timecourse): ``window`` timesteps per throughput window and stall verdict,
    ``warmup`` timesteps before the steady state (None: the first half of the run), and
    whether a seed ends at its first stall verdict."""

    steps: int = DEFAULT_STEPS
    seeds: tuple[int, ...] = (0,)  # __post_init__ reads an int n as seeds 0..n-1
    jobs: int = 1
    backend: str = "local"
    ray_address: str | None = None
    window: int = DEFAULT_WINDOW
    warmup: int | None = None
    stop_on_gridlock: bool = False

    def __post_init__(self) -> None:
        _positive_int(self.steps, "run", "steps")
        object.__setattr__(self, "seeds", _seeds(self.seeds))
        _positive_int(self.jobs, "run", "jobs")
        _backend(self, "run")
        _positive_int(self.window, "run", "window")
        if self.warmup is not None:
            _non_negative_int(self.warmup, "run", "warmup")
            if self.warmup >= self.steps:
                raise ScenarioError(
                    f"must be below [run] steps ({self.steps}) to leave a steady state, "
                    f"got {self.warmup}",
                    table="run",
                    key="warmup",
                )
        if not isinstance(self.stop_on_gridlock, bool):
            raise ScenarioError(f"must be true or false, got {_show(self.stop_on_gridlock)}",
                                table="run", key="stop_on_gridlock")  # fmt: skip

    @property
    def warmup_steps(self) -> int:
        """The warm-up in timesteps: ``warmup``, or half the run."""
        return self.steps // 2 if self.warmup is None else self.warmup

    @property
    def pool(self) -> Backend:
        """Where the seeds run (sjrl.pool)."""
        return Backend(self.backend, self.ray_address if self.backend == "ray" else None)


# The [run] keys that say where the seeds run, not what they compute: a results file's
# configuration (sjrl.results) leaves them out, so that a sweep resumes on any backend.
PLACEMENT_KEYS = ("jobs", "backend", "ray_address")


@dataclass(frozen=True)
class ExecutionSpec:
    """How plans are executed: on the grid, or by MuJoCo robots through the ADG.

    ``dispatch`` (physics only): ``adg`` starts an action when its dependencies have
    finished, ``timed`` at its nominal clock time whatever happened before. ``lead``: how
    many timesteps the planner may run ahead of the slowest robot.
    """

    mode: str = "grid"
    dispatch: str = "adg"
    lead: int = DEFAULT_LEAD

    def __post_init__(self) -> None:
        _choice(self.mode, EXECUTION_MODES, "execution", "mode")
        _choice(self.dispatch, DISPATCH_MODES, "execution", "dispatch")
        _positive_int(self.lead, "execution", "lead")


def _numbers(values: Mapping[str, Any], table: str) -> dict[str, float]:
    """Check that every override is a finite number >= 0 (probabilities also <= 1)."""
    out = {}
    for key, value in values.items():
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ScenarioError(f"must be a number, got {_show(value)}", table=table, key=key)
        if not 0 <= float(value) < float("inf"):
            raise ScenarioError(
                f"must be a finite number >= 0, got {_show(value)}", table=table, key=key
            )
        if key.endswith("_prob") and value > 1:
            raise ScenarioError(f"must be in [0, 1], got {_show(value)}", table=table, key=key)
        out[key] = float(value)
    return out


@dataclass(frozen=True)
class RobotSpec:
    """The robots of physical execution: a preset, a fidelity and per-field overrides."""

    preset: str = "default"
    fidelity: str = "planar"
    merge_forward: bool | None = None  # None: the preset's choice
    overrides: tuple[tuple[str, float], ...] = ()
    # Robots on the wheels fidelity in a mixed fleet: a count (the first ids) or a list of
    # ids (a TOML list, kept as a tuple); None: every robot on ``fidelity``.
    wheels_robots: int | tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        _choice(self.preset, ROBOT_PRESETS, "robot", "preset")
        _choice(self.fidelity, FIDELITIES, "robot", "fidelity")
        if isinstance(self.wheels_robots, list):  # a TOML list: hashable like the rest
            object.__setattr__(self, "wheels_robots", tuple(self.wheels_robots))
        if self.merge_forward is not None and not isinstance(self.merge_forward, bool):
            raise ScenarioError(
                f"must be true or false, got {_show(self.merge_forward)}",
                table="robot",
                key="merge_forward",
            )
        for key, value in self.overrides:
            if key not in ROBOT_NUMBERS:
                raise ScenarioError("unknown key", table="robot", key=key)
            if value <= 0:
                raise ScenarioError(f"must be positive, got {_show(value)}", table="robot", key=key)

    def params(self) -> RobotParams:
        """The robots' RobotParams; relations between keys (physics_dt dividing
        control_dt, the wheels inside the chassis, ...) fail here as ``[robot] key``."""
        overrides: dict[str, Any] = {**dict(self.overrides), "fidelity": self.fidelity}
        if self.merge_forward is not None:
            overrides["merge_forward"] = self.merge_forward
        if self.wheels_robots is not None:
            overrides["wheels_robots"] = self.wheels_robots
        with _as_scenario_error("robot"):
            return RobotParams.preset(self.preset, **overrides)


@dataclass(frozen=True)
class DisturbanceSpec:
    """Seeded disturbances of physical execution: a named level, the LoRR delay model's
    event and duration models (None: the defaults, off and uniform) and per-field number
    overrides."""

    level: str = "none"
    lorr_event: str | None = None
    lorr_duration: str | None = None
    overrides: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        _choice(self.level, DISTURBANCE_LEVELS, "disturbance", "level")
        if self.lorr_event is not None:
            _choice(self.lorr_event, LORR_EVENTS, "disturbance", "lorr_event")
        if self.lorr_duration is not None:
            _choice(self.lorr_duration, LORR_DURATIONS, "disturbance", "lorr_duration")
        _numbers(dict(self.overrides), "disturbance")

    def params(self) -> DisturbanceParams:
        """The level's DisturbanceParams with the overrides (relations fail here)."""
        models = {"lorr_event": self.lorr_event, "lorr_duration": self.lorr_duration}
        given = {key: value for key, value in models.items() if value is not None}
        with _as_scenario_error("disturbance"):
            return dataclasses.replace(level(self.level), **given, **dict(self.overrides))


@contextlib.contextmanager
def _as_scenario_error(table: str) -> Iterator[None]:
    """A ParamError of the physical settings as the ScenarioError of ``[table] field``."""
    try:
        yield
    except ParamError as err:
        raise ScenarioError(err.reason, table=table, key=err.field) from None


@dataclass(frozen=True)
class TrainSpec:
    """How ``sjrl train`` trains (docs/architecture.md section 8); see docs/learning.md."""

    method: str = "sarl"
    iterations: int = 20
    rollout_steps: int = 128  # timesteps per rollout and per scoring run
    rollouts: int = 1  # sarl, sjrl: rollouts (each its own seed) per agent PPO batch
    lr: float = 5e-5  # the agent policy's learning rate (the seed paper's)
    seed: int = 0
    popsize: int = 8  # guidance graphs per iteration (serl, sjrl) or generation (cmaes)
    scoring_seeds: int = 2  # serl, sjrl, cmaes: seeds that score each guidance graph
    warmup: int | None = None  # sjrl: agent warm-up iterations; None: a third of them
    shield: str = "causal_pibt"  # sarl: the planner the agent policy acts within
    skip: bool = True  # sarl, sjrl: the agent network's skip connections (off: ablation)
    reward: str = "shared"  # sarl, sjrl: "shared" (the seed's, + 5x5 mean) or "own"
    workers: int = 1  # processes for an iteration's rollouts and scoring runs
    backend: str = "local"  # where they run: "local" processes or "ray" tasks (sjrl.pool)
    ray_address: str | None = None  # the Ray cluster; None: a local Ray instance
    # The checkpoint's path stem; default models/policies/SCENARIO-METHOD.
    out: Path | None = _reads(_optional_path)

    def __post_init__(self) -> None:
        _choice(self.method, LEARNED_PLANNERS, "train", "method")
        _choice(self.shield, SHIELDS, "train", "shield")
        _choice(self.reward, REWARDS, "train", "reward")
        if self.shield != "causal_pibt" and self.method != "sarl":
            raise ScenarioError(
                f"only sarl trains within another shield than causal_pibt, not {self.method}",
                table="train",
                key="shield",
            )
        if not isinstance(self.skip, bool):
            raise ScenarioError(f"must be true or false, got {_show(self.skip)}",
                                table="train", key="skip")  # fmt: skip
        if not self.skip and self.method not in ("sarl", "sjrl"):
            raise ScenarioError(f"only sarl and sjrl train without skip connections, not "
                                f"{self.method}", table="train", key="skip")  # fmt: skip
        for key in ("iterations", "rollout_steps", "rollouts", "popsize", "scoring_seeds",
                    "workers"):  # fmt: skip
            _positive_int(getattr(self, key), "train", key)
        _backend(self, "train")
        _non_negative_int(self.seed, "train", "seed")
        if self.warmup is not None:
            _non_negative_int(self.warmup, "train", "warmup")
        _numbers({"lr": self.lr}, "train")
        if not self.lr > 0:
            raise ScenarioError(f"must be positive, got {_show(self.lr)}", table="train", key="lr")

    @property
    def pool(self) -> Backend:
        """Where the rollouts and scoring runs go (sjrl.pool)."""
        return Backend(self.backend, self.ray_address if self.backend == "ray" else None)


@dataclass(frozen=True)
class OutputSpec:
    """Files to write; None means do not write it. Paths are already resolved."""

    trace: Path | None = _reads(_optional_path)
    json: Path | None = _reads(_optional_path)
    heatmap: Path | None = _reads(_optional_path)
    poses: Path | None = _reads(_optional_path)  # physics: pose log .npz
    record: Path | None = _reads(_optional_path)  # physics: rerun recording .rrd
    timeline: Path | None = _reads(_optional_path)  # throughput per window, every seed (PNG)
    lorr: Path | None = _reads(_optional_path)  # the first seed as a LoRR output file (JSON)

    def __post_init__(self) -> None:
        for key in (f.name for f in fields(self)):
            value = getattr(self, key)
            if value is not None and not isinstance(value, Path):
                raise ScenarioError(f"must be a path, got {_show(value)}", table="output", key=key)


@dataclass(frozen=True)
class Scenario:
    """A whole scenario. Build it with :func:`load_scenario` or :func:`parse_scenario`."""

    map: MapSpec
    agents: AgentsSpec
    model: str = DEFAULT_MODEL
    planner: PlannerSpec = dataclasses.field(default_factory=PlannerSpec)
    run: RunSpec = dataclasses.field(default_factory=RunSpec)
    execution: ExecutionSpec = dataclasses.field(default_factory=ExecutionSpec)
    robot: RobotSpec = dataclasses.field(default_factory=RobotSpec)
    disturbance: DisturbanceSpec = dataclasses.field(default_factory=DisturbanceSpec)
    train: TrainSpec = dataclasses.field(default_factory=TrainSpec)
    output: OutputSpec = dataclasses.field(default_factory=OutputSpec)
    path: Path | None = None  # the scenario file, None for dict scenarios
    name: str = "inline"  # the file stem; names runs in outputs

    def __post_init__(self) -> None:
        _choice(self.model, MODELS, "model", "name")
        allowed = planner_models(self.planner.name)
        if self.model not in allowed:
            raise ScenarioError(
                f"{self.planner.name} needs model {' or '.join(allowed)}, got model "
                f"{_show(self.model)}",
                table="planner",
                key="name",
            )
        if not isinstance(self.name, str) or not self.name:
            raise ScenarioError("a scenario name must be a non-empty string")
        if self.execution.mode == "physics":
            # Settings that only make sense together fail when the scenario is read.
            robot = self.robot.params()
            self.disturbance.params()
            if robot.wheels_robots and (
                len(robot.wheels_robots) > self.agents.count
                or max(robot.wheels_robots) >= self.agents.count
            ):
                raise ScenarioError(
                    f"names robot ids up to {max(robot.wheels_robots)} but [agents] count is "
                    f"{self.agents.count} (ids 0..{self.agents.count - 1})",
                    table="robot",
                    key="wheels_robots",
                )
            if self.run.stop_on_gridlock:
                raise ScenarioError(
                    "ends grid runs only; a physical run stops by its ADG deadlock check",
                    table="run",
                    key="stop_on_gridlock",
                )

    def with_overrides(self, **flags: Any) -> Scenario:
        """A copy with command-line flags applied; a flag of None keeps the scenario's value.

        The flags are the keys of :data:`FLAG_KEYS`. Paths here resolve relative to the
        working directory, as a shell user expects. ``map`` is a file if it ends in
        ``.map`` or names an existing file, a shipped map's name, or else a generator
        spec. ``seeds`` is an int n (seeds 0..n-1) or a list of seeds. An empty string for
        an output disables that output. ``model`` without ``planner`` switches a planner
        that was the old model's default to the new model's default. Errors name the
        flag: ``--agents: must be a positive integer, got -3``.
        """
        unknown = sorted(set(flags) - set(FLAG_KEYS))
        if unknown:
            raise TypeError(f"with_overrides() got unknown flags {', '.join(unknown)}")
        flags = {flag: value for flag, value in flags.items() if value is not None}
        if not flags:
            return self
        try:
            return self._apply(flags)
        except ScenarioError as err:
            flag = _blame(err, flags)
            if flag is None:
                raise err.located(self.path) from None
            hint = ""
            if flag == "model" and err.table == "planner":
                hint = f"; pass --planner {default_planner(flags['model'])} too"
            raise ScenarioError(
                err.reason + hint, table=err.table, key=err.key, where=f"--{flag.replace('_', '-')}"
            ) from None

    def with_settings(self, settings: Sequence[Setting]) -> Scenario:
        """A copy with ``--set TABLE.KEY=VALUE`` settings (:func:`parse_setting`) applied,
        each checked as the same key in a scenario file; errors name the setting."""
        if not settings:
            return self
        data = self.to_dict()
        for _, table, key, value in settings:
            if table == "model":
                data["model"] = {"name": value}
            else:
                data.setdefault(table, {})[key] = value
        try:
            return parse_scenario(data, self.path, Path("."))
        except ScenarioError as err:
            where = setting_at_fault(err, settings)
            if where is None:
                raise err.located(self.path) from None
            raise ScenarioError(err.reason, table=err.table, key=err.key, where=where) from None

    def _apply(self, flags: dict[str, Any]) -> Scenario:
        changes: dict[str, dict[str, Any]] = {}
        for flag, value in flags.items():
            table, key = FLAG_KEYS[flag]
            if table in SPECS and table != "map":
                read = _field(SPECS[table], key).metadata.get("read")
                value = str(value) if isinstance(value, Path) else value
                changes.setdefault(table, {})[key] = (
                    read(value, Path("."), table, key) if read else value
                )
        model = flags.get("model", self.model)
        planner = changes.setdefault("planner", {})
        if (
            "planner" not in flags
            and model in MODELS
            and model not in planner_models(self.planner.name)
            and self.planner.name == default_planner(self.model)
        ):
            planner["name"] = default_planner(model)
        # A checkpoint belongs to the planner that named it: `--planner causal_pibt` on a
        # learned scenario is NORL, not the learned planner's guidance graph.
        if planner.get("name", self.planner.name) != self.planner.name:
            planner.setdefault("checkpoint", None)
        tables = {
            name: dataclasses.replace(getattr(self, name), **kv) for name, kv in changes.items()
        }
        if "map" in flags:
            tables["map"] = _map_from_flag(flags["map"])
        return dataclasses.replace(self, model=model, **tables)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The scenario as TOML-shaped data with resolved paths (for run summaries); keys
        whose value is None are left out.

        ``parse_scenario(s.to_dict(), s.path, Path("."))`` gives back an equal scenario.
        """
        return {
            table: {"name": self.model} if table == "model" else _to_table(getattr(self, table))
            for table in TABLES
        }


# Which table each spec fills; [model] is the one key Scenario.model.
SPECS: dict[str, type] = {
    "map": MapSpec,
    "agents": AgentsSpec,
    "planner": PlannerSpec,
    "run": RunSpec,
    "execution": ExecutionSpec,
    "robot": RobotSpec,
    "disturbance": DisturbanceSpec,
    "output": OutputSpec,
    "train": TrainSpec,
}
# The number keys that fill a spec's ``overrides``.
OVERRIDES = {"robot": ROBOT_NUMBERS, "disturbance": DISTURBANCE_NUMBERS}


def _table_keys(table: str) -> tuple[str, ...]:
    keys: list[str] = []
    for f in fields(SPECS[table]):
        keys.extend(OVERRIDES[table] if f.name == "overrides" else [f.name])
    return tuple(keys)


# Keys per table, in documentation order (also the order of "valid: ..." hints): the
# fields of each spec.
TABLES: dict[str, tuple[str, ...]] = {
    "map": _table_keys("map"),
    "agents": _table_keys("agents"),
    "model": ("name",),
    **{table: _table_keys(table) for table in SPECS if table not in ("map", "agents")},
}
# Command-line flag -> the [table] key it overrides (an error at that key names the flag).
FLAG_KEYS: dict[str, tuple[str, str]] = {
    "map": ("map", "file/generator"),
    "agents": ("agents", "count"),
    "model": ("model", "name"),
    "planner": ("planner", "name"),
    "guidance": ("planner", "guidance"),
    "checkpoint": ("planner", "checkpoint"),
    "online_guidance": ("planner", "online_guidance"),
    "online_guidance_weight": ("planner", "online_guidance_weight"),
    "flow_guidance": ("planner", "flow_guidance"),
    "flow_guidance_weight": ("planner", "flow_guidance_weight"),
    "online_guidance_memory": ("planner", "online_guidance_memory"),
    "restart_after": ("planner", "restart_after"),
    "steps": ("run", "steps"),
    "seeds": ("run", "seeds"),
    "jobs": ("run", "jobs"),
    "backend": ("run", "backend"),
    "ray_address": ("run", "ray_address"),
    "window": ("run", "window"),
    "warmup": ("run", "warmup"),
    "stop_on_gridlock": ("run", "stop_on_gridlock"),
    **{key: ("output", key) for key in TABLES["output"]},
}


def _field(spec: type, name: str) -> dataclasses.Field:
    return next(f for f in fields(spec) if f.name == name)


def _to_table(spec: Any) -> dict[str, Any]:
    """A spec as its TOML table: paths as strings, tuples as lists, None left out."""
    out: dict[str, Any] = {}
    for f in fields(spec):
        value = getattr(spec, f.name)
        if f.name == "overrides":
            out.update(value)
        elif value is not None:
            out[f.name] = (
                str(value)
                if isinstance(value, Path)
                else (list(value) if isinstance(value, tuple) else value)
            )
    return out


def _blame(err: ScenarioError, flags: Mapping[str, Any]) -> str | None:
    """The flag behind an error at ``[table] key``, or None when the scenario file is."""
    place = (err.table, err.key)
    flag = next((f for f, key in FLAG_KEYS.items() if key == place), None)
    if err.table == "map":
        flag = "map"
    if place == ("planner", "name") and flag not in flags:
        flag = "model"  # a planner/model clash that --model caused
    if err.table == "planner" and flag not in flags:
        flag = "planner"  # e.g. a learned planner without its checkpoint
    return flag if flag in flags else None


def _map_from_flag(value: Any) -> MapSpec:
    # The same rule as sjrl.grid.map_path: an existing file, a shipped map's name or a
    # name ending in .map is a file, anything else a generator spec.
    value = _string(value, "map", "file/generator")
    shipped = shipped_maps().get(value.strip())
    if shipped is not None and not Path(value).is_file():
        return MapSpec(file=shipped)
    if value.strip().lower().endswith(".map") or Path(value).is_file():
        return MapSpec(file=Path(value))
    if value.partition(":")[0].strip() not in GENERATOR_NAMES:
        raise ScenarioError(
            f"{_show(value)} is neither an existing file nor a generator spec nor a shipped "
            f"map (generators: {', '.join(GENERATOR_NAMES)}; maps: "
            f"{', '.join(shipped_maps())})",
            table="map",
            key="file/generator",
        )
    return MapSpec(generator=value)


# Reading -------------------------------------------------------------------------------
def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a TOML scenario file. Raises :class:`ScenarioError`."""
    path = Path(path)
    if not path.exists():
        raise ScenarioError(f"scenario file not found: {path}")
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as err:
        reason = " ".join(str(err).split())
        raise ScenarioError(f"invalid TOML: {reason}", source=str(path)) from None
    except UnicodeDecodeError as err:
        raise ScenarioError(
            f"not UTF-8 text (byte {err.start}): TOML files must be UTF-8", source=str(path)
        ) from None
    except OSError as err:
        raise ScenarioError(f"cannot read scenario file {path}: {err.strerror}") from None
    return parse_scenario(data, path, path.parent)


def parse_scenario(data: Mapping[str, Any], path: Path | None, base_dir: Path) -> Scenario:
    """Validate TOML-shaped data; relative paths resolve against ``base_dir``.

    ``path`` is the scenario file the data came from (named in errors; its stem names
    the scenario), or None for data built in code.
    """
    try:
        return _parse(data, path, Path(base_dir))
    except ScenarioError as err:
        raise err.located(path) from None


def _parse(data: Mapping[str, Any], path: Path | None, base_dir: Path) -> Scenario:
    tables = _with_problem(_tables(data), base_dir)
    m = tables["map"]
    if ("file" in m) == ("generator" in m):
        found = "both" if "file" in m else "neither"
        raise ScenarioError(
            f"give exactly one of 'file' or 'generator', got {found}",
            table="map",
            key="file/generator",
        )
    model = _choice(tables["model"].get("name", DEFAULT_MODEL), MODELS, "model", "name")
    defaults = {"planner": {"name": default_planner(model)}}
    specs = {
        table: _from_table(table, tables[table], base_dir, defaults.get(table, {}))
        for table in TABLES
        if table != "model"
    }
    name = path.stem if path is not None else "inline"
    return Scenario(model=model, path=path, name=name, **specs)


def _from_table(
    table: str, values: Mapping[str, Any], base_dir: Path, defaults: Mapping[str, Any]
) -> Any:
    """The spec of ``[table]``: each key through its field's reader (if any), the number
    keys into ``overrides``, the rest the fields' defaults."""
    kwargs = dict(defaults)
    for f in fields(SPECS[table]):
        if f.name == "overrides":
            numbers = {k: v for k, v in values.items() if k in OVERRIDES[table]}
            kwargs["overrides"] = tuple(_numbers(numbers, table).items())
        elif f.name in values:
            read = f.metadata.get("read")
            value = values[f.name]
            kwargs[f.name] = read(value, base_dir, table, f.name) if read else value
        elif f.default is MISSING and f.default_factory is MISSING:
            raise ScenarioError("required key is missing", table=table, key=f.name)
    return SPECS[table](**kwargs)


def _tables(data: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    """Check table and key names; every known table is present (empty if not given)."""
    if not isinstance(data, Mapping):
        raise ScenarioError(f"a scenario must be a table of tables, got {_show(data)}")
    tables: dict[str, Mapping[str, Any]] = {name: {} for name in TABLES}
    for name, table in data.items():
        if name not in TABLES:
            kind = "table" if isinstance(table, Mapping) else "top-level key"
            raise ScenarioError(
                f"unknown {kind} {f'[{name}]' if kind == 'table' else repr(name)} "
                f"(valid tables: {', '.join(TABLES)})",
                table=name,
                where="",
            )
        if not isinstance(table, Mapping):
            raise ScenarioError(
                f"'{name}' must be a table [{name}], got {_show(table)}", table=name, where=""
            )
        for key in table:
            if key not in TABLES[name]:
                raise ScenarioError(
                    f"unknown key '{key}' in [{name}] (valid: {', '.join(TABLES[name])})",
                    table=name,
                    key=key,
                    where="",
                )
        tables[name] = table
    return tables


def check_agents_fit(scenario: Scenario, num_vertices: int) -> None:
    """ScenarioError unless the map (with ``num_vertices`` free cells) holds every agent."""
    count = scenario.agents.count
    if count > num_vertices:
        raise ScenarioError(
            f"{count} agents do not fit on a map with {num_vertices} free cells",
            table="agents",
            key="count",
            source=None if scenario.path is None else str(scenario.path),
        )


# One ``--set TABLE.KEY=VALUE``: the flag text (for errors), the table, the key, the value.
Setting = tuple[str, str, str, Any]


def parse_setting(text: str, tables: Sequence[str] | None = None) -> Setting:
    """``TABLE.KEY=VALUE`` -> (flag text, table, key, value). The value is read as TOML
    (``0.5``, ``true``, ``"smart"``, ``[0, 1]``); anything TOML cannot read is a plain
    string (``preset=smart``). ``tables`` limits the tables that may be set (default:
    every table of :data:`TABLES`)."""
    tables = tuple(TABLES) if tables is None else tuple(tables)
    place, sep, raw = text.partition("=")
    table, dot, key = place.strip().partition(".")
    where = f"--set {text}"
    if not sep or not dot or not key:
        raise ScenarioError("expected TABLE.KEY=VALUE, e.g. robot.v_max=0.5", where=where)
    if table not in tables:
        raise ScenarioError(f"table {table!r} cannot be set here (tables: "
                            f"{', '.join(tables)})", where=where)  # fmt: skip
    try:
        value = tomllib.loads(f"value = {raw.strip()}")["value"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return where, table, key.strip(), value


def setting_at_fault(err: ScenarioError, settings: Sequence[Setting]) -> str | None:
    """The flag of the setting that an error at ``[table] key`` blames; for a relation
    between keys of a table (``[robot] radius`` against ``cell``), any setting of that
    table, naming the key too."""
    for where, table, key, _ in settings:
        if (table, key) == (err.table, err.key):
            return where
    for where, table, _, _ in settings:
        if table == err.table:
            return f"{where}: {err.where}" if err.where else where
    return None
