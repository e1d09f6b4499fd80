"""Plug-in planners (sjrl.planners.plugin): loading and its one-line errors, runs on the
grid, in processes and under physics, illegal moves named after the plug-in, entry
points, `sjrl compare` pairs, and the worked example of docs/bring_your_own.md as written.

The example plug-in is docs/examples/greedy_planner.py; the broken and misbehaving ones are
written into a temporary folder put on sys.path.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_one_line_error, run_cli

from sjrl import compare, runner
from sjrl.episode import Episode
from sjrl.errors import IllegalMove, ScenarioError
from sjrl.grid import load_map
from sjrl.guidance import HeuristicTable, uniform
from sjrl.planners import PluginPlanner, make_planner, plugin
from sjrl.planners.pibt import PIBT
from sjrl.scenario import PlannerSpec, load_scenario, parse_scenario
from sjrl.validate import trace_violations
from sjrl.world import World

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "docs" / "examples"
GREEDY = "greedy_planner:Greedy"

PLUGINS = '''\
import numpy as np

class AlwaysForward:
    """Drives every agent forward, whatever is in the way."""
    models = ("r2", "rotation")
    def __init__(self, world, heuristic, guidance, seed):
        pass
    def plan(self, world, proposals):
        return np.zeros(world.num_agents, dtype=np.int64)

class FloatActions(AlwaysForward):
    def plan(self, world, proposals):
        return np.full(world.num_agents, 3.0)

class Waiter:
    models = ("r2", "rotation", "robust", "standard")
    def __init__(self, world, heuristic, guidance, seed=0):
        pass
    def plan(self, world, proposals):
        return np.full(world.num_agents, world.model.wait)

class NoModels:
    def __init__(self, world, heuristic, guidance, seed):
        pass
    def plan(self, world, proposals):
        return None

class NoPlan:
    models = ("r2",)
    def __init__(self, world, heuristic, guidance, seed):
        pass

class UnknownModel(Waiter):
    models = ("r2", "hover")

class StringModels(Waiter):
    models = "r2"

class NoArguments:
    models = ("r2",)
    def plan(self, world, proposals):
        return None

not_a_class = 3
'''


@pytest.fixture(scope="module")
def plugin_dir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("plugins")
    (folder / "sjrl_test_plugins.py").write_text(PLUGINS)
    (folder / "sjrl_test_broken.py").write_text("raise RuntimeError('boom')\n")
    (folder / "sjrl_test_needs_dep.py").write_text("import sjrl_no_such_dependency\n")
    return folder


@pytest.fixture(autouse=True)
def _paths(plugin_dir, monkeypatch, tmp_path_factory):
    monkeypatch.syspath_prepend(str(plugin_dir))
    monkeypatch.syspath_prepend(str(EXAMPLES))
    monkeypatch.setenv("SJRL_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


def scenario(planner: str, model: str = "rotation", steps: int = 30, **tables):
    data = {
        "map": {"generator": "random:10x10,0.1,seed=1"},
        "agents": {"count": 8},
        "model": {"name": model},
        "planner": {"name": planner},
        "run": {"steps": steps, "seeds": [0, 1]},
        **tables,
    }
    return parse_scenario(data, None, Path("."))


# Loading ----------------------------------------------------------------------------------


def test_the_example_loads_with_its_models():
    loaded = plugin.load(GREEDY)
    assert (loaded.name, loaded.label, loaded.models) == (GREEDY, GREEDY, ("r2", "rotation"))
    assert plugin.planner_models(GREEDY) == ("r2", "rotation")
    assert plugin.planner_models("pibt") == ("standard", "rotation")
    assert plugin.is_plugin(GREEDY) and not plugin.is_plugin("causal_pibt")


@pytest.mark.parametrize(
    ("name", "reason"),
    [
        ("sjrl_no_such_module:X", "module sjrl_no_such_module does not import "
         "(ModuleNotFoundError: No module named 'sjrl_no_such_module'); is it installed, or "
         "its folder on PYTHONPATH?"),
        ("sjrl_test_needs_dep:X", "module sjrl_test_needs_dep does not import "
         "(ModuleNotFoundError: No module named 'sjrl_no_such_dependency')"),
        ("sjrl_test_broken:X", "module sjrl_test_broken does not import (RuntimeError: boom)"),
        ("sjrl_test_plugins:Missing", "module sjrl_test_plugins has no class Missing"),
        ("sjrl_test_plugins:not_a_class", "sjrl_test_plugins.not_a_class is not a class"),
        ("sjrl_test_plugins:NoModels", "class NoModels declares no models; add a class "
         'attribute naming the models it plans for, e.g. models = ("r2", "rotation")'),
        ("sjrl_test_plugins:StringModels", "StringModels.models must be a non-empty tuple"),
        ("sjrl_test_plugins:UnknownModel", "UnknownModel.models names unknown model 'hover' "
         "(models: r2, rotation, robust, standard)"),
        ("sjrl_test_plugins:NoPlan", "class NoPlan has no method plan(world, proposals)"),
        ("sjrl_test_plugins:NoArguments", "NoArguments(world, heuristic, guidance, seed) does "
         "not take these four arguments"),
        ("sjrl_test_plugins:", "expected package.module:Class"),
        (":Greedy", "expected package.module:Class"),
        ("a:b:c", "expected package.module:Class"),
    ],
)  # fmt: skip
def test_load_errors_are_one_line_and_name_the_plugin(name, reason):
    with pytest.raises(ValueError) as info:
        plugin.load(name)
    message = str(info.value)
    assert message.startswith(f"plug-in {name}: ") and "\n" not in message
    assert reason in message


def test_a_scenario_file_names_a_plugin(tmp_path):
    path = tmp_path / "mine.toml"
    text = '[map]\ngenerator = "empty:6x6"\n[agents]\ncount = 3\n[model]\nname = "r2"\n'
    path.write_text(text + f'[planner]\nname = "{GREEDY}"\n')
    assert load_scenario(path).planner.name == GREEDY
    path.write_text(text + '[planner]\nname = "sjrl_test_plugins:Missing"\n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(info.value) == (
        f"{path}: [planner] name: plug-in sjrl_test_plugins:Missing: module sjrl_test_plugins "
        "has no class Missing"
    )


def test_a_scenario_reports_a_broken_plugin_at_planner_name():
    with pytest.raises(ScenarioError) as info:
        scenario("sjrl_test_plugins:NoPlan")
    assert str(info.value).startswith("[planner] name: plug-in sjrl_test_plugins:NoPlan: class")
    with pytest.raises(ScenarioError, match=r'^\[planner\] name: greedy_planner:Greedy needs '
                       r'model r2 or rotation, got model "standard"$'):  # fmt: skip
        scenario(GREEDY, model="standard")
    with pytest.raises(ScenarioError, match=r"^\[planner\] name: must be one of causal_pibt, "
                       r".* or a plug-in package.module:Class, got \"astar\"$"):  # fmt: skip
        scenario("astar")


@pytest.mark.parametrize("key", ["online_guidance", "restart_after"])
def test_plugins_take_no_online_guidance_or_restarts(key):
    with pytest.raises(ScenarioError, match=rf"^\[planner\] {key}: must be 0 for a plug-in"):
        PlannerSpec(name=GREEDY, **{key: 8})
    with pytest.raises(ScenarioError, match="takes no checkpoint"):
        PlannerSpec(name=GREEDY, checkpoint=Path("models/policies/x"))


def standard_world() -> tuple[World, HeuristicTable, np.ndarray]:
    m = load_map("empty:4x4")
    w = uniform(m)
    return World(m, "standard", 2), HeuristicTable(m, w, rotations=False), w


def test_make_planner_refuses_options_and_undeclared_models():
    world, table, w = standard_world()
    assert isinstance(make_planner("sjrl_test_plugins:Waiter", world, table, w), PluginPlanner)
    with pytest.raises(ValueError, match="takes no agent policy, online guidance or restarts"):
        make_planner("sjrl_test_plugins:Waiter", world, table, w, restart_after=3)
    with pytest.raises(ValueError, match="plans for r2 or rotation, not model standard"):
        make_planner(GREEDY, world, table, w)
    with pytest.raises(ValueError, match="unknown planner 'astar'"):
        make_planner("astar", world, table, w)


# Running --------------------------------------------------------------------------------


@pytest.mark.parametrize("model", ["r2", "rotation"])
def test_the_example_runs_legally_and_finishes_goals(model):
    summary = runner.run_scenario(scenario(GREEDY, model), keep_trace_of_first_seed=True)
    assert summary["planner"] == GREEDY
    assert summary["throughput"]["mean"] > 0
    trace = summary["first_seed"]["trace"]
    assert trace["steps"] == 30 and trace_violations(trace) == []


def test_runs_are_the_same_in_processes_and_reproducible():
    one = runner.run_scenario(scenario(GREEDY), jobs=1)
    two = runner.run_scenario(scenario(GREEDY), jobs=2)
    assert two["jobs"] == 2
    assert one["finished"]["per_seed"] == two["finished"]["per_seed"]


def corridor_episode(planner: str) -> Episode:
    """Two agents at the ends of a 1x7 corridor, facing each other."""
    m = load_map("empty:1x7")
    w = uniform(m)
    starts = (np.array([0, 6]), np.array([0, 2]))
    table = HeuristicTable(m, w, rotations=True)
    return Episode.start(m, "rotation", 2, 0, planner, table, w, starts=starts)


def test_an_illegal_move_names_the_plugin_the_timestep_and_the_agents():
    episode = corridor_episode("sjrl_test_plugins:AlwaysForward")
    episode.step()
    episode.step()
    with pytest.raises(IllegalMove) as info:
        episode.step()
    assert str(info.value) == (
        "plug-in sjrl_test_plugins:AlwaysForward made an illegal move at t=2: vertex "
        "collision: agents 0 and 1 both at (0, 3) at t=3"
    )
    assert episode.world.t == 2  # the world refused the move and kept its state


def test_sjrl_run_reports_a_plugins_illegal_move_in_one_line(capsys):
    # A 1x7 corridor with 2 agents: driving forward blindly runs into a wall or the other
    # agent within a few steps, and the command line says so in one line, exit code 4.
    code, _, err = run_cli(
        capsys, "run", "--map", "empty:1x7", "--agents", 2, "--model", "rotation", "--steps",
        20, "--num-seeds", 1, "--planner", "sjrl_test_plugins:AlwaysForward",
    )  # fmt: skip
    assert code == 4
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("sjrl: error: plug-in sjrl_test_plugins:AlwaysForward made an illegal")


def test_actions_must_be_integer_codes():
    episode = corridor_episode("sjrl_test_plugins:FloatActions")
    expected = (
        r"^plug-in sjrl_test_plugins:FloatActions returned float64 actions at t=0; "
        r"plan\(\) must return an int array \[2\] of rotation action codes"
    )
    with pytest.raises(IllegalMove, match=expected):
        episode.step()


def test_a_wrongly_shaped_joint_action_is_named_after_the_plugin():
    class Short:
        def plan(self, world, proposals):
            return np.zeros(1, dtype=np.int64)

    episode = corridor_episode("sjrl_test_plugins:Waiter")
    episode.planner.planner = Short()
    expected = (
        r"^plug-in sjrl_test_plugins:Waiter made an illegal move at t=0: joint action "
        r"has shape \(1,\), expected \(2,\)$"
    )
    with pytest.raises(IllegalMove, match=expected):
        episode.step()


def test_a_plugin_runs_under_physics_and_in_compare():
    base = scenario(GREEDY, steps=12)
    base = dataclasses.replace(base, run=dataclasses.replace(base.run, seeds=(0,)))
    pairs = (compare.parse_pair(f"rotation:{GREEDY}"),)
    assert pairs == (compare.Pair("rotation", GREEDY),)
    sweep = compare.variants(base, pairs, ("adg",), ("none",))
    document = compare.run_compare(base, sweep)
    (variant,) = document["variants"]
    assert (variant["model"], variant["planner"]) == ("rotation", GREEDY)
    assert variant["physical"]["goals_per_min"]["mean"] > 0
    assert variant["physical"]["contacts"]["mean"] == 0


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        (f"standard:{GREEDY}", "is not a MODEL:PLANNER pair a planner supports"),
        ("r2:sjrl_test_broken:X", "module sjrl_test_broken does not import"),
        ("r2:astar", "is not a MODEL:PLANNER pair"),
    ],
)
def test_compare_pairs_with_plugins_that_do_not_fit(text, fragment):
    with pytest.raises(ScenarioError, match="^--pairs: ") as info:
        compare.parse_pair(text)
    assert fragment in str(info.value)


# The command line -------------------------------------------------------------------------


def test_sjrl_run_with_a_plugin_flag_writes_its_name(capsys, tmp_path):
    out = tmp_path / "s.json"
    code, stdout, err = run_cli(
        capsys, "run", "--map", "random:10x10,0.1,seed=1", "--agents", 6, "--steps", 20,
        "--num-seeds", 1, "--model", "rotation", "--planner", GREEDY, "--json", out,
    )  # fmt: skip
    assert code == 0, err
    assert f"planner {GREEDY}" in stdout
    assert json.loads(out.read_text())["planner"] == GREEDY


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["--planner", "sjrl_test_broken:X"], ["--planner: plug-in sjrl_test_broken:X: module",
                                               "(RuntimeError: boom)"]),
        (["--model", "standard", "--planner", GREEDY], ["--planner", "needs model r2 or rotation"]),
        (["--planner", "sjrl_test_plugins:NoModels"], ["declares no models"]),
    ],
)  # fmt: skip
def test_sjrl_run_reports_plugin_problems_in_one_line(capsys, args, fragments):
    code, _, err = run_cli(capsys, "run", "--map", "empty:5x5", "--agents", 2, *args)
    assert_one_line_error(code, err, *fragments)


def fake_entry_points(monkeypatch, **points: str) -> None:
    eps = [importlib.metadata.EntryPoint(name, value, "sjrl.planners")
           for name, value in points.items()]  # fmt: skip

    real = importlib.metadata.entry_points

    def entry_points(**selection):
        if selection != {"group": "sjrl.planners"}:
            return real(**selection)  # another library's lookup (numba's, at its first compile)
        return eps

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)


def test_an_entry_point_names_a_plugin(capsys, monkeypatch, tmp_path):
    fake_entry_points(monkeypatch, greedy=GREEDY, pibt="sjrl_test_plugins:Waiter")
    assert plugin.entry_points() == {"greedy": GREEDY, "pibt": "sjrl_test_plugins:Waiter"}
    assert plugin.load("greedy").label == f"greedy ({GREEDY})"
    out = tmp_path / "s.json"
    code, _, err = run_cli(
        capsys, "run", "--map", "empty:6x6", "--agents", 4, "--steps", 10, "--num-seeds", 1,
        "--model", "r2", "--planner", "greedy", "--json", out,
    )  # fmt: skip
    assert code == 0, err
    assert json.loads(out.read_text())["planner"] == "greedy"
    # A built-in's name means the built-in; unknown names list the installed ones.
    world, table, w = standard_world()
    assert isinstance(make_planner("pibt", world, table, w), PIBT)
    code, _, err = run_cli(capsys, "run", "--map", "empty:5x5", "--planner", "astar")
    assert_one_line_error(code, err, "must be one of causal_pibt,", ", greedy or a plug-in")


def test_the_documented_command_runs_from_the_repository_root():
    page = (ROOT / "docs" / "bring_your_own.md").read_text()
    (command,) = [line for line in page.splitlines() if line.startswith("PYTHONPATH=")]
    assignment, *argv = shlex.split(command)
    variable, _, value = assignment.partition("=")
    env = {**os.environ, variable: value}
    script = Path(sys.executable).parent / argv[0]
    proc = subprocess.run([str(script), *argv[1:]], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert f"planner {GREEDY}" in proc.stdout and "mean ± std" in proc.stdout
