"""Scenario files: round trip, defaults, and one test per error path."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from sjrl.registry import CHECKPOINT_PLANNERS, MODELS, PLANNERS
from sjrl.scenario import (
    AgentsSpec,
    ExecutionSpec,
    MapSpec,
    OutputSpec,
    PlannerSpec,
    RunSpec,
    Scenario,
    ScenarioError,
    check_agents_fit,
    load_scenario,
    parse_scenario,
)

TINY_MAP = """type octile
height 3
width 4
map
....
.@@.
....
"""

FULL = """
[map]
file = "maps/tiny.map"

[agents]
count = 4
tasks = "tasks/stream.txt"

[model]
name = "robust"

[planner]
name = "nvcs"
guidance = "guidance/w.npy"
checkpoint = "ckpt/p.pt"

[run]
steps = 100
seeds = [3, 1, 2]
jobs = 2

[execution]
mode = "grid"

[output]
trace = "out/trace.json.gz"
json = "out/summary.json"
heatmap = "out/waits.png"
"""


@pytest.fixture
def project(tmp_path: Path) -> Path:
    """A scenario directory with every file FULL refers to."""
    for rel in ("maps", "tasks", "guidance", "ckpt"):
        (tmp_path / rel).mkdir()
    (tmp_path / "maps" / "tiny.map").write_text(TINY_MAP)
    (tmp_path / "tasks" / "stream.txt").write_text("0 0\n0 3\n")
    np.save(tmp_path / "guidance" / "w.npy", np.full((10, 5), 5.5, np.float32))
    (tmp_path / "ckpt" / "p.pt").write_bytes(b"")
    return tmp_path


def write(directory: Path, text: str, name: str = "x.toml") -> Path:
    path = directory / name
    path.write_text(text)
    return path


def minimal(**tables: dict) -> dict:
    data: dict = {"map": {"generator": "warehouse"}, "agents": {"count": 8}}
    data.update(tables)
    return data


def error_of(path: Path) -> str:
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "\n" not in message
    return message


# Valid files ---------------------------------------------------------------------------
def test_full_file_round_trip(project: Path) -> None:
    path = write(project, FULL, "full.toml")
    s = load_scenario(path)
    assert s.path == path
    assert s.name == "full"
    assert s.map == MapSpec(file=project / "maps" / "tiny.map")
    assert s.map.spec() == str(project / "maps" / "tiny.map")
    assert s.agents == AgentsSpec(count=4, tasks=project / "tasks" / "stream.txt")
    assert s.model == "robust"
    assert s.planner == PlannerSpec(
        name="nvcs", guidance=project / "guidance" / "w.npy", checkpoint=project / "ckpt" / "p.pt"
    )
    assert s.run == RunSpec(steps=100, seeds=(3, 1, 2), jobs=2)
    assert s.execution == ExecutionSpec(mode="grid")
    assert s.output == OutputSpec(
        trace=project / "out" / "trace.json.gz",
        json=project / "out" / "summary.json",
        heatmap=project / "out" / "waits.png",
    )
    # to_dict carries resolved paths, so it parses back to the same scenario anywhere.
    assert parse_scenario(s.to_dict(), s.path, Path("/elsewhere")) == s


def test_relative_scenario_path_resolves_against_its_directory(
    project: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    write(project, FULL, "full.toml")
    monkeypatch.chdir(project.parent)
    s = load_scenario(Path(project.name) / "full.toml")
    assert s.map.file == Path(project.name) / "maps" / "tiny.map"
    assert s.map.file.is_file()


def test_defaults(tmp_path: Path) -> None:
    path = write(tmp_path, '[map]\ngenerator = "warehouse"\n[agents]\ncount = 256\n')
    s = load_scenario(path)
    assert s.map == MapSpec(generator="warehouse")
    assert s.map.spec() == "warehouse"
    assert s.agents == AgentsSpec(count=256, tasks="uniform")
    assert s.model == "r2"
    assert s.planner == PlannerSpec(name="causal_pibt", guidance="uniform", checkpoint=None)
    assert s.run == RunSpec(steps=512, seeds=(0,), jobs=1)
    assert s.execution.mode == "grid"
    assert s.output == OutputSpec(None, None, None)
    assert s.name == "x"


def test_dict_scenario_has_no_file() -> None:
    s = parse_scenario(minimal(), None, Path("."))
    assert s.path is None and s.name == "inline"
    with pytest.raises(ScenarioError) as info:
        parse_scenario(minimal(agents={"count": 0}), None, Path("."))
    assert str(info.value) == "[agents] count: must be a positive integer, got 0"


def test_seeds_as_count() -> None:
    s = parse_scenario(minimal(run={"seeds": 4}), None, Path("."))
    assert s.run.seeds == (0, 1, 2, 3)


@pytest.mark.parametrize(
    ("model", "planner"),
    [("r2", "causal_pibt"), ("robust", "causal_pibt"), ("standard", "pibt"), ("rotation", "pibt")],
)
def test_default_planner_follows_the_model(model: str, planner: str) -> None:
    s = parse_scenario(minimal(model={"name": model}), None, Path("."))
    assert s.planner.name == planner


def test_every_planner_with_every_allowed_model(tmp_path: Path) -> None:
    (tmp_path / "p.json").write_text("{}")
    for planner, models in PLANNERS.items():
        assert set(models) <= set(MODELS)
        for model in models:
            spec = {"name": planner}
            if planner in CHECKPOINT_PLANNERS:
                spec["checkpoint"] = str(tmp_path / "p")
            data = minimal(model={"name": model}, planner=spec)
            assert parse_scenario(data, None, Path(".")).planner.name == planner
    data = minimal(planner={"name": "causal_pibt", "checkpoint": str(tmp_path / "p")})
    with pytest.raises(ScenarioError, match="planner causal_pibt takes no checkpoint"):
        parse_scenario(data, None, Path("."))


def test_planner_flag_drops_the_learned_planners_checkpoint(tmp_path: Path) -> None:
    (tmp_path / "p.json").write_text("{}")
    data = minimal(planner={"name": "serl", "checkpoint": str(tmp_path / "p")})
    scenario = parse_scenario(data, None, Path("."))
    assert scenario.with_overrides(steps=5).planner.checkpoint == tmp_path / "p"
    assert scenario.with_overrides(planner="causal_pibt").planner.checkpoint is None


def test_train_shield(tmp_path: Path) -> None:
    data = minimal(train={"method": "sarl", "shield": "nacs"})
    assert parse_scenario(data, None, Path(".")).train.shield == "nacs"
    with pytest.raises(ScenarioError, match="only sarl trains within another shield"):
        parse_scenario(minimal(train={"method": "serl", "shield": "nvcs"}), None, Path("."))
    with pytest.raises(ScenarioError, match="must be one of causal_pibt, nvcs, nacs"):
        parse_scenario(minimal(train={"shield": "pibt"}), None, Path("."))


def test_train_reward(tmp_path: Path) -> None:
    assert parse_scenario(minimal(train={}), None, Path(".")).train.reward == "shared"
    scenario = parse_scenario(minimal(train={"reward": "own"}), None, Path("."))
    assert scenario.train.reward == "own" and scenario.to_dict()["train"]["reward"] == "own"
    with pytest.raises(ScenarioError, match="must be one of shared, own"):
        parse_scenario(minimal(train={"reward": "team"}), None, Path("."))


def test_generator_with_parameters() -> None:
    spec = "random:height=32,width=32,obstacle_ratio=0.2,seed=1"
    s = parse_scenario(minimal(map={"generator": spec}), None, Path("."))
    assert s.map.spec() == spec and s.map.file is None


def test_empty_strings_mean_absent() -> None:
    data = minimal(planner={"checkpoint": ""}, output={"trace": "", "json": "", "heatmap": ""})
    s = parse_scenario(data, None, Path("."))
    assert s.planner.checkpoint is None
    assert s.output == OutputSpec()


def test_direct_construction_is_validated() -> None:
    with pytest.raises(ScenarioError, match=r"^\[planner\] name: causal_pibt needs model"):
        Scenario(map=MapSpec(generator="warehouse"), agents=AgentsSpec(4), model="standard")
    with pytest.raises(ScenarioError, match=r"^\[run\] seeds: must not be empty"):
        RunSpec(seeds=())
    with pytest.raises(ScenarioError, match=r"^\[map\] file/generator: .* got neither"):
        MapSpec()


def test_frozen() -> None:
    s = parse_scenario(minimal(), None, Path("."))
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.model = "standard"  # type: ignore[misc]


# Errors: file level --------------------------------------------------------------------
def test_missing_file(tmp_path: Path) -> None:
    assert error_of(tmp_path / "nope.toml") == f"scenario file not found: {tmp_path / 'nope.toml'}"


def test_bad_toml(tmp_path: Path) -> None:
    path = write(tmp_path, "[map]\ngenerator = \n")
    message = error_of(path)
    assert message.startswith(f"{path}: invalid TOML: ")
    assert "line 2" in message


def test_duplicate_table_is_bad_toml(tmp_path: Path) -> None:
    path = write(tmp_path, "[run]\nsteps = 1\n[run]\njobs = 2\n")
    assert error_of(path).startswith(f"{path}: invalid TOML: ")


def test_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "x.toml"
    path.write_bytes(b"[map]\ngenerator = '\xff'\n")
    assert error_of(path).startswith(f"{path}: ")


# Errors: tables and keys ---------------------------------------------------------------
def test_unknown_table(tmp_path: Path) -> None:
    path = write(tmp_path, '[map]\ngenerator = "warehouse"\n[agents]\ncount = 1\n[foo]\na = 1\n')
    message = error_of(path)
    assert message.startswith(f"{path}: unknown table [foo] (valid tables: map, agents")


def test_learned_planner_needs_a_checkpoint(tmp_path: Path) -> None:
    path = write(
        tmp_path, '[map]\ngenerator = "warehouse"\n[agents]\ncount = 1\n[planner]\nname = "sarl"\n'
    )
    assert error_of(path).startswith(f"{path}: [planner] checkpoint: planner sarl needs")


def test_train_table(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        '[map]\ngenerator = "warehouse"\n[agents]\ncount = 8\n'
        '[train]\nmethod = "cmaes"\niterations = 3\npopsize = 4\nout = "m/x"\n',
    )
    t = load_scenario(path).train
    assert (t.method, t.iterations, t.popsize, t.out) == ("cmaes", 3, 4, tmp_path / "m/x")
    bad = write(
        tmp_path, '[map]\ngenerator = "warehouse"\n[agents]\ncount = 8\n[train]\nmethod = "dqn"\n'
    )
    assert error_of(bad).startswith(f"{bad}: [train] method: must be one of sarl, serl, sjrl,")
    assert t.warmup is None
    warm = write(
        tmp_path, '[map]\ngenerator = "warehouse"\n[agents]\ncount = 8\n[train]\nwarmup = 0\n'
    )
    assert load_scenario(warm).train.warmup == 0
    negative = write(
        tmp_path, '[map]\ngenerator = "warehouse"\n[agents]\ncount = 8\n[train]\nwarmup = -1\n'
    )
    assert error_of(negative) == (
        f"{negative}: [train] warmup: must be a non-negative integer, got -1"
    )
    assert t.rollouts == 1 and t.workers == 1
    none = write(
        tmp_path, '[map]\ngenerator = "warehouse"\n[agents]\ncount = 8\n[train]\nrollouts = 0\n'
    )
    assert error_of(none).startswith(f"{none}: [train] rollouts: must be")
    assert t.scoring_seeds == 2
    no_seeds = write(
        tmp_path,
        '[map]\ngenerator = "warehouse"\n[agents]\ncount = 8\n[train]\nscoring_seeds = 0\n',
    )
    assert error_of(no_seeds).startswith(f"{no_seeds}: [train] scoring_seeds: must be")


def test_unknown_top_level_key(tmp_path: Path) -> None:
    path = write(tmp_path, 'steps = 3\n[map]\ngenerator = "warehouse"\n')
    assert error_of(path).startswith(f"{path}: unknown top-level key 'steps'")


def test_table_written_as_a_value(tmp_path: Path) -> None:
    path = write(tmp_path, 'model = "r2"\n[map]\ngenerator = "warehouse"\n')
    assert error_of(path) == f"{path}: 'model' must be a table [model], got \"r2\""


def test_unknown_key(tmp_path: Path) -> None:
    path = write(tmp_path, '[map]\ngenerator = "warehouse"\n[agents]\ncount = 1\n[run]\nx = 1\n')
    assert error_of(path) == (
        f"{path}: unknown key 'x' in [run] (valid: steps, seeds, jobs, backend, ray_address, "
        "window, warmup, stop_on_gridlock)"
    )


def test_physics_tables(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        '[map]\ngenerator = "warehouse"\n[agents]\ncount = 1\n'
        '[execution]\nmode = "physics"\ndispatch = "timed"\nlead = 4\n'
        '[robot]\npreset = "smart"\nfidelity = "wheels"\nv_max = 1.5\nmerge_forward = false\n'
        '[disturbance]\nlevel = "delay10"\ndelay_prob = 0.2\n'
        '[output]\nposes = "p.npz"\nrecord = "r.rrd"\n',
    )
    s = load_scenario(path)
    assert (s.execution.mode, s.execution.dispatch, s.execution.lead) == ("physics", "timed", 4)
    assert (s.robot.preset, s.robot.fidelity, s.robot.merge_forward) == ("smart", "wheels", False)
    assert dict(s.robot.overrides) == {"v_max": 1.5}
    assert s.disturbance.level == "delay10" and dict(s.disturbance.overrides) == {"delay_prob": 0.2}
    assert s.output.poses == tmp_path / "p.npz" and s.output.record == tmp_path / "r.rrd"


def test_missing_agent_count(tmp_path: Path) -> None:
    path = write(tmp_path, '[map]\ngenerator = "warehouse"\n')
    assert error_of(path) == f"{path}: [agents] count: required key is missing"


@pytest.mark.parametrize(
    ("map_table", "found"),
    [('file = "maps/tiny.map"\ngenerator = "warehouse"', "both"), ("", "neither")],
)
def test_map_needs_exactly_one_source(project: Path, map_table: str, found: str) -> None:
    path = write(project, f"[map]\n{map_table}\n[agents]\ncount = 1\n")
    assert error_of(path) == (
        f"{path}: [map] file/generator: give exactly one of 'file' or 'generator', got {found}"
    )


def test_no_map_table(tmp_path: Path) -> None:
    path = write(tmp_path, "[agents]\ncount = 1\n")
    assert "[map] file/generator: give exactly one" in error_of(path)


# Errors: values ------------------------------------------------------------------------
def scenario_with(directory: Path, table: str, body: str) -> Path:
    """A valid scenario with one line added to (or, for agents count, replacing in) a table."""
    tables = {"map": 'generator = "warehouse"', "agents": "count = 4"}
    if body.startswith("count"):
        tables["agents"] = body
    else:
        tables[table] = f"{tables.get(table, '')}\n{body}"
    text = "".join(f"[{name}]\n{content}\n" for name, content in tables.items())
    return write(directory, text)


@pytest.mark.parametrize(
    ("table", "body", "expected"),
    [
        ("agents", "count = -3", "[agents] count: must be a positive integer, got -3"),
        ("agents", "count = 0", "[agents] count: must be a positive integer, got 0"),
        ("agents", "count = true", "[agents] count: must be a positive integer, got true"),
        ("agents", "count = 2.0", "[agents] count: must be a positive integer, got 2.0"),
        ("agents", 'count = "8"', '[agents] count: must be a positive integer, got "8"'),
        ("agents", "tasks = 3", "[agents] tasks: must be a string, got 3"),
        ("agents", 'tasks = ""', '[agents] tasks: must be "uniform" or a path to a task file'),
        ("model", 'name = "fast"', "[model] name: must be one of r2, rotation, robust, standard"),
        ("model", "name = 1", "[model] name: must be a string, got 1"),
        ("planner", 'name = "astar"', "[planner] name: must be one of causal_pibt, nvcs, nacs, "),
        ("planner", 'guidance = ""', '[planner] guidance: must be "uniform", "expert", a .npy'),
        ("planner", 'guidance = "w.txt"', "[planner] guidance: not found: "),
        ("planner", 'checkpoint_graph = "no"', "[planner] checkpoint_graph: must be true or false"),
        ("planner", "checkpoint = false", "[planner] checkpoint: must be a string, got false"),
        (
            "planner",
            "online_guidance_memory = 1.0",
            "[planner] online_guidance_memory: must be in [0, 1), got 1.0",
        ),
        (
            "planner",
            "online_guidance_memory = -0.5",
            "[planner] online_guidance_memory: must be a finite number >= 0",
        ),
        ("run", "steps = 0", "[run] steps: must be a positive integer, got 0"),
        ("run", "steps = false", "[run] steps: must be a positive integer, got false"),
        ("run", "jobs = 0", "[run] jobs: must be a positive integer, got 0"),
        ("run", "seeds = []", "[run] seeds: must not be empty"),
        ("run", "seeds = 0", "[run] seeds: a number of seeds must be positive, got 0"),
        ("run", "seeds = [1, -1]", "[run] seeds: every seed must be a non-negative int"),
        ("run", "seeds = [1, true]", "[run] seeds: every seed must be a non-negative int"),
        ("run", "seeds = [1, 2, 1]", "[run] seeds: seeds must be distinct, 1 repeated"),
        ("run", 'seeds = "0"', "[run] seeds: must be a list of non-negative integers or a"),
        ("run", "seeds = true", "[run] seeds: must be a list of non-negative integers or a"),
        ("execution", 'mode = "timed"', "[execution] mode: must be one of grid, physics, got"),
        ("execution", 'mode = "sim"', '[execution] mode: must be one of grid, physics, got "sim"'),
        ("execution", 'dispatch = "x"', "[execution] dispatch: must be one of adg, timed, got"),
        ("execution", "lead = 0", "[execution] lead: must be a positive integer, got 0"),
        ("robot", 'preset = "fast"', '[robot] preset: must be one of default, smart, got "fast"'),
        ("robot", 'fidelity = "x"', "[robot] fidelity: must be one of planar, wheels, ticks"),
        ("robot", "v_max = 0", "[robot] v_max: must be positive, got 0"),
        ("robot", 'v_max = "1"', '[robot] v_max: must be a number, got "1"'),
        ("robot", "merge_forward = 1", "[robot] merge_forward: must be true or false, got 1"),
        ("disturbance", 'level = "x"', "[disturbance] level: must be one of none, delay10,"),
        ("disturbance", "delay_prob = 1.5", "[disturbance] delay_prob: must be in [0, 1], got"),
        ("disturbance", "stop_rate = -1", "[disturbance] stop_rate: must be a finite number >= 0"),
        ("output", "trace = 1", "[output] trace: must be a string, got 1"),
    ],
)
def test_bad_values(tmp_path: Path, table: str, body: str, expected: str) -> None:
    path = scenario_with(tmp_path, table, body)
    assert error_of(path).startswith(f"{path}: {expected}")


@pytest.mark.parametrize(
    "spec",
    [
        "warehouse",
        "random:height=32,width=32,obstacle_ratio=0.2,seed=1",
        "random:32x32,0.2,seed=3",
        "empty:4x4",
    ],
)
def test_generator_specs_accepted(spec: str) -> None:
    data = minimal(map={"generator": spec})
    assert parse_scenario(data, Path("g.toml"), Path(".")).map.generator == spec


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("", "must not be empty"),
        ("maps/foo", 'unknown generator "maps/foo" in "maps/foo"; valid generators: empty, '),
        ("mall:3x3", 'unknown generator "mall" in "mall:3x3"; valid generators: '),
        ("random:", 'malformed generator spec "random:": empty argument'),
        ("random:3x3,,seed=1", 'malformed generator spec "random:3x3,,seed=1": empty argument'),
    ],
)
def test_generator_spec_errors(spec: str, expected: str) -> None:
    data = minimal(map={"generator": spec})
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, Path("g.toml"), Path("."))
    assert str(info.value).startswith(f"g.toml: [map] generator: {expected}")


def test_map_file_wrong_type(tmp_path: Path) -> None:
    path = write(tmp_path, "[map]\nfile = 3\n[agents]\ncount = 1\n")
    assert error_of(path) == f"{path}: [map] file: must be a string, got 3"


@pytest.mark.parametrize(
    ("model", "planner", "allowed"),
    [
        ("standard", "causal_pibt", "r2 or robust"),
        ("rotation", "nvcs", "r2 or robust"),
        ("standard", "nacs", "r2 or robust"),
        ("r2", "pibt", "standard or rotation"),
        ("robust", "pibt", "standard or rotation"),
    ],
)
def test_incompatible_planner_and_model(
    tmp_path: Path, model: str, planner: str, allowed: str
) -> None:
    path = write(
        tmp_path,
        f'[map]\ngenerator = "warehouse"\n[agents]\ncount = 1\n'
        f'[model]\nname = "{model}"\n[planner]\nname = "{planner}"\n',
    )
    assert error_of(path) == (
        f'{path}: [planner] name: {planner} needs model {allowed}, got model "{model}"'
    )


# Errors: missing files -----------------------------------------------------------------
@pytest.mark.parametrize(
    ("table", "key", "what", "rel"),
    [
        ("map", "file", "map file", "maps/tiny.map"),
        ("agents", "tasks", "task file", "tasks/stream.txt"),
        ("planner", "guidance", "guidance file", "guidance/w.npy"),
        ("planner", "checkpoint", "checkpoint", "ckpt/p.pt"),
    ],
)
def test_missing_referenced_file(project: Path, table: str, key: str, what: str, rel: str) -> None:
    (project / rel).unlink()
    path = write(project, FULL)
    assert error_of(path) == f"{path}: [{table}] {key}: {what} not found: {project / rel}"


def test_referenced_path_is_a_directory(project: Path) -> None:
    path = write(project, '[map]\nfile = "maps"\n[agents]\ncount = 1\n')
    assert error_of(path) == f"{path}: [map] file: map file is a directory: {project / 'maps'}"


def test_outputs_need_not_exist(project: Path) -> None:
    s = load_scenario(write(project, FULL))
    assert not s.output.trace.exists()


# Agents on the map ---------------------------------------------------------------------
def test_agents_fit(tmp_path: Path) -> None:
    path = write(tmp_path, '[map]\ngenerator = "warehouse"\n[agents]\ncount = 300\n')
    s = load_scenario(path)
    check_agents_fit(s, 300)
    with pytest.raises(ScenarioError) as info:
        check_agents_fit(s, 120)
    assert str(info.value) == (
        f"{path}: [agents] count: 300 agents do not fit on a map with 120 free cells"
    )
    assert (info.value.table, info.value.key) == ("agents", "count")


def test_spec_feeds_the_map_loader(project: Path) -> None:
    from sjrl.grid import load_map

    s = load_scenario(write(project, FULL))
    tiny = load_map(s.map.spec())
    assert tiny.num_vertices == 10
    check_agents_fit(s, tiny.num_vertices)
    with pytest.raises(ScenarioError, match="11 agents do not fit on a map with 10 free cells"):
        check_agents_fit(s.with_overrides(agents=11), tiny.num_vertices)
    generated = s.with_overrides(map="empty:4x4")
    assert load_map(generated.map.spec()).num_vertices == 16


# Overrides -----------------------------------------------------------------------------
def test_no_overrides_is_identity(project: Path) -> None:
    s = load_scenario(write(project, FULL))
    assert s.with_overrides() is s


def test_overrides(project: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    s = load_scenario(write(project, FULL))
    monkeypatch.chdir(project)
    t = s.with_overrides(
        agents=2,
        seeds=3,
        steps=10,
        map="maps/tiny.map",
        model="r2",
        planner="causal_pibt",
        guidance="expert",
        jobs=4,
        trace="t.json",
        json="",
        heatmap=Path("h.png"),
    )
    assert t.agents == AgentsSpec(count=2, tasks=s.agents.tasks)
    assert t.run == RunSpec(steps=10, seeds=(0, 1, 2), jobs=4)
    assert t.map == MapSpec(file=Path("maps/tiny.map"))
    assert (t.model, t.planner.name, t.planner.guidance) == ("r2", "causal_pibt", "expert")
    assert t.planner.checkpoint is None  # it belonged to the nvcs planner
    assert t.output == OutputSpec(trace=Path("t.json"), json=None, heatmap=Path("h.png"))
    assert (t.path, t.name) == (s.path, s.name)
    assert s.run.steps == 100  # the original is untouched


def test_override_seed_list_and_generator() -> None:
    s = parse_scenario(minimal(), None, Path("."))
    t = s.with_overrides(seeds=[5, 7], map="random:height=8,width=8,obstacle_ratio=0.1,seed=2")
    assert t.run.seeds == (5, 7)
    assert t.map == MapSpec(generator="random:height=8,width=8,obstacle_ratio=0.1,seed=2")


def test_override_map_existing_file_without_suffix(tmp_path: Path) -> None:
    (tmp_path / "grid.txt").write_text(TINY_MAP)
    s = parse_scenario(minimal(), None, Path("."))
    assert s.with_overrides(map=str(tmp_path / "grid.txt")).map.file == tmp_path / "grid.txt"


@pytest.mark.parametrize(
    ("flags", "expected"),
    [
        ({"agents": -3}, "--agents: must be a positive integer, got -3"),
        ({"agents": True}, "--agents: must be a positive integer, got true"),
        ({"steps": 0}, "--steps: must be a positive integer, got 0"),
        ({"jobs": 0}, "--jobs: must be a positive integer, got 0"),
        ({"seeds": [1, 1]}, "--seeds: seeds must be distinct, 1 repeated"),
        ({"seeds": 0}, "--seeds: a number of seeds must be positive, got 0"),
        ({"model": "fast"}, '--model: must be one of r2, rotation, robust, standard, got "fast"'),
        ({"planner": "astar"}, "--planner: must be one of causal_pibt, nvcs, nacs, pibt"),
        ({"planner": "pibt"}, '--planner: pibt needs model standard or rotation, got model "r2"'),
        (
            {"model": "standard", "planner": "nvcs"},
            '--planner: nvcs needs model r2 or robust, got model "standard"',
        ),
        ({"guidance": "missing.npy"}, "--guidance: guidance file not found: missing.npy"),
        ({"map": "missing.map"}, "--map: map file not found: missing.map"),
        ({"map": "maps/missing"}, '--map: "maps/missing" is neither an existing file nor a'),
    ],
)
def test_override_errors_name_the_flag(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, flags: dict, expected: str
) -> None:
    monkeypatch.chdir(tmp_path)
    s = load_scenario(write(tmp_path, '[map]\ngenerator = "warehouse"\n[agents]\ncount = 4\n'))
    with pytest.raises(ScenarioError) as info:
        s.with_overrides(**flags)
    assert str(info.value).startswith(expected)


def test_override_model_switches_a_default_planner() -> None:
    s = parse_scenario(minimal(), None, Path("."))
    t = s.with_overrides(model="standard")
    assert (t.model, t.planner.name) == ("standard", "pibt")
    assert t.with_overrides(model="robust").planner.name == "causal_pibt"
    assert s.with_overrides(model="robust").planner.name == "causal_pibt"


def test_override_model_keeps_a_chosen_planner() -> None:
    s = parse_scenario(minimal(planner={"name": "nacs"}), None, Path("."))
    with pytest.raises(ScenarioError) as info:
        s.with_overrides(model="standard")
    assert str(info.value) == (
        '--model: nacs needs model r2 or robust, got model "standard"; pass --planner pibt too'
    )


def test_error_attributes(tmp_path: Path) -> None:
    path = scenario_with(tmp_path, "run", "steps = -1")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    err = info.value
    assert isinstance(err, ValueError)
    assert (err.source, err.table, err.key) == (str(path), "run", "steps")
    assert err.reason == "must be a positive integer, got -1"


def test_override_seeds_from_numpy() -> None:
    s = parse_scenario(minimal(), None, Path("."))
    assert s.with_overrides(seeds=np.arange(3)).run.seeds == (0, 1, 2)
    assert s.with_overrides(seeds=np.int64(2)).run.seeds == (0, 1)


def test_override_does_not_blame_a_flag_for_a_file_problem(project: Path) -> None:
    path = write(project, FULL)
    s = load_scenario(path)
    (project / "tasks" / "stream.txt").unlink()  # gone since the scenario was loaded
    with pytest.raises(ScenarioError) as info:
        s.with_overrides(agents=2, model="r2")
    assert str(info.value).startswith(f"{path}: [agents] tasks: task file not found")
