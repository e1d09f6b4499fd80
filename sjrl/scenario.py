"""Scenario files: TOML, one table per concern, turned into frozen, validated dataclasses.

A scenario says which map, how many agents, which model and planner, how long and with
which seeds to run, and where to write results. ``docs/scenarios.md`` documents every key.

Every problem is a :class:`ScenarioError` whose one-line message names the file, the
table and the key, e.g. ``scenarios/x.toml: [agents] count: must be a positive integer,
got -3``. Paths inside a scenario resolve relative to the scenario file; paths given as
command-line overrides resolve relative to the working directory.
"""

from __future__ import annotations

import dataclasses
import numbers
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sjrl.grid import GENERATOR_NAMES

MODELS = ("r2", "rotation", "robust", "standard")

# Planner name -> the models it can plan for. The first planner listed for a model is
# that model's default planner.
PLANNERS: dict[str, tuple[str, ...]] = {
    "causal_pibt": ("r2", "robust"),
    "nvcs": ("r2", "robust"),
    "nacs": ("r2", "robust"),
    "pibt": ("standard", "rotation"),
    # Learned: Causal PIBT with a trained agent policy and/or guidance graph (checkpoint).
    "sarl": ("r2", "robust"),
    "serl": ("r2", "robust"),
    "sjrl": ("r2", "robust"),
    "cmaes": ("r2", "robust"),
}
LEARNED_PLANNERS = ("sarl", "serl", "sjrl", "cmaes")
TRAIN_METHODS = ("sarl", "serl", "sjrl", "cmaes")
# The planners an agent policy is trained within ([train] shield; the ablation's naive
# shields run such a policy with `[planner] name = "nvcs" | "nacs"` and a checkpoint).
SHIELDS = ("causal_pibt", "nvcs", "nacs")
# The agent policy's reward ([train] reward): the seed's own + mean of the 5x5 view, or own.
REWARDS = ("shared", "own")
CHECKPOINT_PLANNERS = (*LEARNED_PLANNERS, "nvcs", "nacs")

DEFAULT_MODEL = "r2"
DEFAULT_STEPS = 512
TASKS_UNIFORM = "uniform"
GUIDANCE_NAMED = ("uniform", "expert")
GUIDANCE_CHOICES = '"uniform", "expert", a .npy file or a checkpoint (its trained graph)'
EXECUTION_MODES = ("grid", "physics")
DISPATCH_MODES = ("adg", "timed")
DEFAULT_LEAD = 10
ROBOT_PRESETS = ("default", "smart")
FIDELITIES = ("planar", "wheels")
# [robot] keys that override a preset's numbers (metres, seconds, radians); the names are
# the fields of physics.robot.RobotParams.
ROBOT_NUMBERS = (
    "cell",
    "radius",
    "wheel_radius",
    "track",
    "v_max",
    "a_max",
    "jerk_max",
    "yaw_rate_max",
    "yaw_acc_max",
    "yaw_jerk_max",
    "physics_dt",
    "control_dt",
    "pos_tol",
    "yaw_tol",
)
DISTURBANCE_LEVELS = ("none", "delay10", "delay30", "low", "medium", "high")
# [disturbance] keys that override a level's numbers (fields of
# physics.disturbances.DisturbanceParams); probabilities in [0, 1], the rest >= 0.
DISTURBANCE_NUMBERS = (
    "delay_prob",
    "delay_min",
    "delay_max",
    "speed_min",
    "speed_max",
    "stop_rate",
    "stop_min",
    "stop_max",
    "wheel_noise",
)

# Keys per table, in documentation order (also the order of "valid: ..." hints).
TABLES: dict[str, tuple[str, ...]] = {
    "map": ("file", "generator"),
    "agents": ("count", "tasks"),
    "model": ("name",),
    "planner": ("name", "guidance", "checkpoint", "checkpoint_graph"),
    "run": ("steps", "seeds", "jobs"),
    "execution": ("mode", "dispatch", "lead"),
    "robot": ("preset", "fidelity", "merge_forward", *ROBOT_NUMBERS),
    "disturbance": ("level", *DISTURBANCE_NUMBERS),
    "output": ("trace", "json", "heatmap", "poses", "record"),
    "train": (
        "method", "iterations", "rollout_steps", "rollouts", "lr", "seed", "popsize",
        "scoring_seeds", "warmup", "shield", "reward", "workers", "out",
    ),  # fmt: skip
}
# Tables and keys that later issues will add; naming them gets "not supported yet"
# rather than "unknown", so a user knows the spelling is right.
RESERVED_TABLES: tuple[str, ...] = ()


class ScenarioError(ValueError):
    """A scenario that cannot be used. ``str()`` is one line naming file, table and key.

    ``source`` is the scenario file (None for dict scenarios), ``table`` and ``key`` the
    place (None where not applicable), ``reason`` the bare complaint without a location.
    """

    def __init__(
        self,
        reason: str,
        *,
        table: str | None = None,
        key: str | None = None,
        source: str | None = None,
        where: str | None = None,
    ) -> None:
        self.reason = reason
        self.table = table
        self.key = key
        self.source = source
        # `where` overrides the "[table] key" location (a command-line flag, or "" when
        # the reason already says where, as in "unknown key 'x' in [run]").
        if where is None:
            where = f"[{table}] {key}" if table and key else f"[{table}]" if table else ""
        self.where = where
        super().__init__(self._text())

    def _text(self) -> str:
        parts = [p for p in (self.source, self.where) if p]
        return ": ".join([*parts, self.reason])

    def __str__(self) -> str:
        return self._text()

    def located(self, source: str | Path | None) -> ScenarioError:
        """The same error, attributed to a scenario file."""
        return ScenarioError(
            self.reason,
            table=self.table,
            key=self.key,
            source=None if source is None else str(source),
            where=self.where,
        )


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


# The tables ----------------------------------------------------------------------------
@dataclass(frozen=True)
class MapSpec:
    """Where the map comes from: exactly one of a Moving-AI ``.map`` file or a generator."""

    file: Path | None = None
    generator: str | None = None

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
    """How many agents, and where their lifelong goals come from."""

    count: int
    # "uniform" (the seeded uniform stream) or the resolved path of a task file.
    tasks: str | Path = TASKS_UNIFORM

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


@dataclass(frozen=True)
class PlannerSpec:
    """The planner, its guidance graph and (for learned planners) its checkpoint."""

    name: str = "causal_pibt"
    # "uniform", "expert", the resolved path of a .npy array w[V, 5], or of a checkpoint
    # whose trained graph to use (models/policies/NAME).
    guidance: str | Path = "uniform"
    checkpoint: Path | None = None
    # Whether the checkpoint's trained graph (if it has one) replaces `guidance`; false
    # takes only its agent policy, e.g. to run one method's agent on another's graph.
    checkpoint_graph: bool = True

    def __post_init__(self) -> None:
        _choice(self.name, tuple(PLANNERS), "planner", "name")
        if isinstance(self.guidance, Path):
            if self.guidance.suffix == ".npy":
                _existing_file(self.guidance, "planner", "guidance", "guidance file")
            elif not self.guidance.with_suffix(".json").is_file():
                state = "not found" if not self.guidance.exists() else "not a checkpoint"
                raise ScenarioError(
                    f"{state}: {self.guidance} (a .npy array or a checkpoint "
                    "models/policies/NAME)",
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
        if self.checkpoint is not None:
            if self.name not in CHECKPOINT_PLANNERS:
                raise ScenarioError(
                    f"planner {self.name} takes no checkpoint (only "
                    f"{', '.join(CHECKPOINT_PLANNERS)} do)",
                    table="planner",
                    key="checkpoint",
                )
            # NAME, NAME.pt or NAME.json all name the checkpoint pair NAME.pt + NAME.json.
            if not self.checkpoint.with_suffix(".json").is_file():
                _existing_file(self.checkpoint, "planner", "checkpoint", "checkpoint")
        elif self.name in LEARNED_PLANNERS:
            raise ScenarioError(
                f"planner {self.name} needs a trained checkpoint (models/policies/NAME)",
                table="planner",
                key="checkpoint",
            )


@dataclass(frozen=True)
class RunSpec:
    """How long to run, with which seeds (one run per seed), on how many processes."""

    steps: int = DEFAULT_STEPS
    seeds: tuple[int, ...] = (0,)
    jobs: int = 1

    def __post_init__(self) -> None:
        _positive_int(self.steps, "run", "steps")
        object.__setattr__(self, "seeds", _seeds(self.seeds))
        _positive_int(self.jobs, "run", "jobs")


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

    def __post_init__(self) -> None:
        _choice(self.preset, ROBOT_PRESETS, "robot", "preset")
        _choice(self.fidelity, FIDELITIES, "robot", "fidelity")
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


@dataclass(frozen=True)
class DisturbanceSpec:
    """Seeded disturbances of physical execution: a named level and per-field overrides."""

    level: str = "none"
    overrides: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        _choice(self.level, DISTURBANCE_LEVELS, "disturbance", "level")
        _numbers(dict(self.overrides), "disturbance")


@dataclass(frozen=True)
class TrainSpec:
    """How ``sjrl train`` trains (DESIGN.md section 8); see docs/learning.md."""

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
    reward: str = "shared"  # sarl, sjrl: "shared" (the seed's, + 5x5 mean) or "own"
    workers: int = 1  # processes for an iteration's rollouts and scoring runs
    out: Path | None = None  # checkpoint path stem; default models/policies/SCENARIO-METHOD

    def __post_init__(self) -> None:
        _choice(self.method, TRAIN_METHODS, "train", "method")
        _choice(self.shield, SHIELDS, "train", "shield")
        _choice(self.reward, REWARDS, "train", "reward")
        if self.shield != "causal_pibt" and self.method != "sarl":
            raise ScenarioError(
                f"only sarl trains within another shield than causal_pibt, not {self.method}",
                table="train",
                key="shield",
            )
        for key in ("iterations", "rollout_steps", "rollouts", "popsize", "scoring_seeds",
                    "workers"):  # fmt: skip
            _positive_int(getattr(self, key), "train", key)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ScenarioError(
                f"must be a non-negative integer, got {_show(self.seed)}", table="train", key="seed"
            )
        if self.warmup is not None and (
            isinstance(self.warmup, bool) or not isinstance(self.warmup, int) or self.warmup < 0
        ):
            raise ScenarioError(
                f"must be a non-negative integer, got {_show(self.warmup)}",
                table="train", key="warmup",
            )  # fmt: skip
        _numbers({"lr": self.lr}, "train")
        if not self.lr > 0:
            raise ScenarioError(f"must be positive, got {_show(self.lr)}", table="train", key="lr")


@dataclass(frozen=True)
class OutputSpec:
    """Files to write; None means do not write it. Paths are already resolved."""

    trace: Path | None = None
    json: Path | None = None
    heatmap: Path | None = None
    poses: Path | None = None  # physics: pose log .npz
    record: Path | None = None  # physics: rerun recording .rrd

    def __post_init__(self) -> None:
        for key in TABLES["output"]:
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
        allowed = PLANNERS[self.planner.name]
        if self.model not in allowed:
            raise ScenarioError(
                f"{self.planner.name} needs model {' or '.join(allowed)}, got model "
                f"{_show(self.model)}",
                table="planner",
                key="name",
            )
        if not isinstance(self.name, str) or not self.name:
            raise ScenarioError("a scenario name must be a non-empty string")

    def with_overrides(
        self,
        agents: int | None = None,
        seeds: int | Sequence[int] | None = None,
        steps: int | None = None,
        map: str | None = None,  # the flag is called --map
        model: str | None = None,
        planner: str | None = None,
        guidance: str | None = None,
        jobs: int | None = None,
        trace: str | Path | None = None,
        json: str | Path | None = None,
        heatmap: str | Path | None = None,
        poses: str | Path | None = None,
        record: str | Path | None = None,
    ) -> Scenario:
        """A copy with command-line flags applied (None keeps the scenario's value).

        Paths here resolve relative to the working directory, as a shell user expects.
        ``map`` is a file if it ends in ``.map`` or names an existing file, else a
        generator spec. ``seeds`` is an int n (seeds 0..n-1) or a list of seeds. An empty
        string for an output disables that output. ``--model`` without ``--planner``
        switches a planner that was the old model's default to the new model's default.
        Errors name the flag: ``--agents: must be a positive integer, got -3``.
        """
        flags = {
            "agents": agents,
            "seeds": seeds,
            "steps": steps,
            "map": map,
            "model": model,
            "planner": planner,
            "guidance": guidance,
            "jobs": jobs,
            "trace": trace,
            "json": json,
            "heatmap": heatmap,
            "poses": poses,
            "record": record,
        }
        given = {flag for flag, value in flags.items() if value is not None}
        if not given:
            return self
        # Which flag to blame for an error raised at [table] key.
        blame = {
            ("agents", "count"): "agents",
            ("run", "seeds"): "seeds",
            ("run", "steps"): "steps",
            ("run", "jobs"): "jobs",
            ("model", "name"): "model",
            ("planner", "name"): "planner",
            ("planner", "guidance"): "guidance",
            ("output", "trace"): "trace",
            ("output", "json"): "json",
            ("output", "heatmap"): "heatmap",
            ("output", "poses"): "poses",
            ("output", "record"): "record",
        }
        try:
            return self._apply(flags)
        except ScenarioError as err:
            flag = blame.get((err.table, err.key), "map" if err.table == "map" else None)
            if (err.table, err.key) == ("planner", "name") and flag not in given:
                flag = "model"  # a planner/model clash that --model caused
            if flag not in given:
                raise err.located(self.path) from None
            hint = ""
            if flag == "model" and err.table == "planner":
                hint = f"; pass --planner {_default_planner(model)} too"
            raise ScenarioError(
                err.reason + hint, table=err.table, key=err.key, where=f"--{flag}"
            ) from None

    def _apply(self, flags: dict[str, Any]) -> Scenario:
        new_map = self.map if flags["map"] is None else _map_from_flag(flags["map"])
        new_agents = self.agents
        if flags["agents"] is not None:
            new_agents = dataclasses.replace(self.agents, count=flags["agents"])
        new_model = self.model if flags["model"] is None else flags["model"]
        planner_name = self.planner.name
        if flags["planner"] is not None:
            planner_name = flags["planner"]
        elif (
            flags["model"] is not None
            and new_model in MODELS
            and new_model not in PLANNERS[planner_name]
            and planner_name == _default_planner(self.model)
        ):
            planner_name = _default_planner(new_model)
        guidance: str | Path = self.planner.guidance
        if flags["guidance"] is not None:
            guidance = _guidance_value(flags["guidance"], Path("."))
        # A checkpoint belongs to the planner that named it: `--planner causal_pibt` on a
        # learned scenario is NORL, not the learned planner's guidance graph.
        checkpoint = self.planner.checkpoint if planner_name == self.planner.name else None
        new_planner = dataclasses.replace(
            self.planner, name=planner_name, guidance=guidance, checkpoint=checkpoint
        )
        run_changes = {k: flags[k] for k in ("steps", "seeds", "jobs") if flags[k] is not None}
        new_run = dataclasses.replace(self.run, **run_changes)
        out_changes = {
            k: (Path(flags[k]) if str(flags[k]) else None)
            for k in TABLES["output"]
            if flags[k] is not None
        }
        new_output = dataclasses.replace(self.output, **out_changes)
        return dataclasses.replace(
            self,
            map=new_map,
            agents=new_agents,
            model=new_model,
            planner=new_planner,
            run=new_run,
            output=new_output,
        )

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The scenario as TOML-shaped data with resolved paths (for run summaries).

        ``parse_scenario(s.to_dict(), s.path, Path("."))`` gives back an equal scenario.
        """

        def text(value: Path | str | None) -> str:
            return "" if value is None else str(value)

        map_table = (
            {"file": str(self.map.file)}
            if self.map.file is not None
            else {"generator": self.map.generator}
        )
        return {
            "map": map_table,
            "agents": {"count": self.agents.count, "tasks": text(self.agents.tasks)},
            "model": {"name": self.model},
            "planner": {
                "name": self.planner.name,
                "guidance": text(self.planner.guidance),
                "checkpoint": text(self.planner.checkpoint),
                "checkpoint_graph": self.planner.checkpoint_graph,
            },
            "run": {"steps": self.run.steps, "seeds": list(self.run.seeds), "jobs": self.run.jobs},
            "execution": {
                "mode": self.execution.mode,
                "dispatch": self.execution.dispatch,
                "lead": self.execution.lead,
            },
            "robot": {
                "preset": self.robot.preset,
                "fidelity": self.robot.fidelity,
                **(
                    {}
                    if self.robot.merge_forward is None
                    else {"merge_forward": self.robot.merge_forward}
                ),
                **dict(self.robot.overrides),
            },
            "disturbance": {"level": self.disturbance.level, **dict(self.disturbance.overrides)},
            "train": {
                "method": self.train.method,
                "iterations": self.train.iterations,
                "rollout_steps": self.train.rollout_steps,
                "rollouts": self.train.rollouts,
                "lr": self.train.lr,
                "seed": self.train.seed,
                "popsize": self.train.popsize,
                "scoring_seeds": self.train.scoring_seeds,
                **({} if self.train.warmup is None else {"warmup": self.train.warmup}),
                "shield": self.train.shield,
                "reward": self.train.reward,
                "workers": self.train.workers,
                "out": text(self.train.out),
            },
            "output": {k: text(getattr(self.output, k)) for k in TABLES["output"]},
        }


def _default_planner(model: str | None) -> str:
    return next((p for p, models in PLANNERS.items() if model in models), "causal_pibt")


def _guidance_value(value: Any, base_dir: Path) -> str | Path:
    value = _string(value, "planner", "guidance")
    if value in GUIDANCE_NAMED:
        return value
    if not value:
        raise ScenarioError(
            f'must be {GUIDANCE_CHOICES}, got ""', table="planner", key="guidance"
        )
    return base_dir / value


def _map_from_flag(value: Any) -> MapSpec:
    # The same rule as sjrl.grid.load_map: an existing file or a name ending in .map is
    # a file, anything else a generator spec.
    value = _string(value, "map", "file/generator")
    if value.strip().lower().endswith(".map") or Path(value).is_file():
        return MapSpec(file=Path(value))
    if value.partition(":")[0].strip() not in GENERATOR_NAMES:
        raise ScenarioError(
            f"{_show(value)} is neither an existing file nor a generator spec "
            f"(generators: {', '.join(GENERATOR_NAMES)})",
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
    tables = _tables(data)

    def get(table: str, key: str, default: Any) -> Any:
        return tables[table].get(key, default)

    def optional_path(table: str, key: str) -> Path | None:
        value = _string(get(table, key, ""), table, key)
        return base_dir / value if value else None

    m = tables["map"]
    if ("file" in m) == ("generator" in m):
        found = "both" if "file" in m else "neither"
        raise ScenarioError(
            f"give exactly one of 'file' or 'generator', got {found}",
            table="map",
            key="file/generator",
        )
    if "file" in m:
        file = _string(m["file"], "map", "file")
        if not file:
            raise ScenarioError("must not be empty", table="map", key="file")
        map_spec = MapSpec(file=base_dir / file)
    else:
        map_spec = MapSpec(generator=_generator(m["generator"]))

    if "count" not in tables["agents"]:
        raise ScenarioError("required key is missing", table="agents", key="count")
    tasks: str | Path = _string(get("agents", "tasks", TASKS_UNIFORM), "agents", "tasks")
    if tasks != TASKS_UNIFORM:
        if not tasks:
            raise ScenarioError(
                'must be "uniform" or a path to a task file, got ""', table="agents", key="tasks"
            )
        tasks = base_dir / tasks
    agents = AgentsSpec(count=get("agents", "count", None), tasks=tasks)

    model = _choice(get("model", "name", DEFAULT_MODEL), MODELS, "model", "name")
    planner = PlannerSpec(
        name=_string(get("planner", "name", _default_planner(model)), "planner", "name"),
        guidance=_guidance_value(get("planner", "guidance", "uniform"), base_dir),
        checkpoint=optional_path("planner", "checkpoint"),
        checkpoint_graph=get("planner", "checkpoint_graph", True),
    )
    run = RunSpec(
        steps=get("run", "steps", DEFAULT_STEPS),
        seeds=_seeds(get("run", "seeds", [0])),
        jobs=get("run", "jobs", 1),
    )
    execution = ExecutionSpec(
        mode=_string(get("execution", "mode", "grid"), "execution", "mode"),
        dispatch=_string(get("execution", "dispatch", "adg"), "execution", "dispatch"),
        lead=get("execution", "lead", DEFAULT_LEAD),
    )
    robot_numbers = {k: v for k, v in tables["robot"].items() if k in ROBOT_NUMBERS}
    robot = RobotSpec(
        preset=_string(get("robot", "preset", "default"), "robot", "preset"),
        fidelity=_string(get("robot", "fidelity", "planar"), "robot", "fidelity"),
        merge_forward=get("robot", "merge_forward", None),
        overrides=tuple(_numbers(robot_numbers, "robot").items()),
    )
    disturbance_numbers = {
        k: v for k, v in tables["disturbance"].items() if k in DISTURBANCE_NUMBERS
    }
    disturbance = DisturbanceSpec(
        level=_string(get("disturbance", "level", "none"), "disturbance", "level"),
        overrides=tuple(_numbers(disturbance_numbers, "disturbance").items()),
    )
    output = OutputSpec(**{k: optional_path("output", k) for k in TABLES["output"]})
    t = tables["train"]
    train = TrainSpec(
        method=_string(t.get("method", "sarl"), "train", "method"),
        iterations=t.get("iterations", 20),
        rollout_steps=t.get("rollout_steps", 128),
        rollouts=t.get("rollouts", 1),
        lr=t.get("lr", 5e-5),
        seed=t.get("seed", 0),
        popsize=t.get("popsize", 8),
        scoring_seeds=t.get("scoring_seeds", 2),
        warmup=t.get("warmup"),
        shield=_string(t.get("shield", "causal_pibt"), "train", "shield"),
        reward=_string(t.get("reward", "shared"), "train", "reward"),
        workers=t.get("workers", 1),
        out=optional_path("train", "out"),
    )
    return Scenario(
        map=map_spec,
        agents=agents,
        model=model,
        planner=planner,
        run=run,
        execution=execution,
        robot=robot,
        disturbance=disturbance,
        train=train,
        output=output,
        path=path,
        name=path.stem if path is not None else "inline",
    )


def _tables(data: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    """Check table and key names; every known table is present (empty if not given)."""
    if not isinstance(data, Mapping):
        raise ScenarioError(f"a scenario must be a table of tables, got {_show(data)}")
    tables: dict[str, Mapping[str, Any]] = {name: {} for name in TABLES}
    for name, table in data.items():
        if name in RESERVED_TABLES:
            raise ScenarioError(f"[{name}] is not supported yet", table=name, where="")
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
