"""`sjrl execute`: finished plans checked under their model and executed physically, and
plans as variants of `sjrl compare`.

Tiny maps, plans of a few timesteps, the planar fidelity; the heuristic cache goes to a
temporary folder.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import PHYSICAL_KEYS, ScriptedGoals, assert_one_line_error, run_cli

from sjrl import cli, compare, execute
from sjrl.errors import IllegalMove
from sjrl.grid import Map
from sjrl.scenario import load_scenario
from sjrl.trace import read_trace, write_trace
from sjrl.world import World

GRID = """\
[map]
generator = "empty:4x5"

[agents]
count = 3

[run]
steps = 8
seeds = 1
"""


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("SJRL_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


def write_scenario(folder: Path, text: str, name: str = "c.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


def sjrl_trace(folder: Path, model: str = "r2", steps: int = 8) -> Path:
    """The trace of a short grid run of ``sjrl run`` under ``model``."""
    scenario = write_scenario(
        folder, GRID.replace("steps = 8", f"steps = {steps}"), f"{model}.toml"
    )
    path = folder / f"{model}.json"
    assert cli.main(["run", str(scenario), "--model", model, "--trace", str(path), "-q"]) == 0
    return path


@pytest.fixture(scope="module")
def r2_trace(tmp_path_factory) -> Path:
    return sjrl_trace(tmp_path_factory.mktemp("plans"))


def finished_tasks(trace: dict) -> int:
    return sum(task["finished"] is not None for task in trace["tasks"])


def hand_plan(model: str, starts, oris, actions, goals) -> dict:
    """A valid plan on a 1x4 corridor, made by stepping a World through ``actions``."""
    map_ = Map.from_text("....")
    pos = np.array([map_.vertex(r, c) for r, c in starts])
    world = World(map_, model, len(starts), tasks=lambda rng: ScriptedGoals(map_, goals),
                  starts=(pos, np.array(oris)))  # fmt: skip
    for joint in actions:
        world.step(np.array(joint))
    return world.to_trace()


# Replaying a plan ---------------------------------------------------------------------


@pytest.mark.parametrize("model", ["r2", "standard"])
def test_a_replay_performs_the_plans_actions_and_finishes_its_goals(tmp_path, r2_trace, model):
    path = r2_trace if model == "r2" else sjrl_trace(tmp_path, model, steps=6)
    trace = read_trace(path)
    plan = execute.load_plan(path)
    assert plan.actions.shape == (trace["steps"], trace["num_agents"])
    scenario = execute.plan_scenario(cli.default_scenario(), plan, seeds=[0])
    result = execute.execute_plan(plan, scenario, seed=0, keep_trace=True)
    replay = result["trace"]
    # The world of the replay went through exactly the plan's states and tasks.
    assert replay["states"] == trace["states"]
    assert replay["tasks"] == trace["tasks"]
    assert result["finished"] == finished_tasks(trace) > 0
    assert result["throughput"] == pytest.approx(trace["throughput"])
    # Without disturbances the ADG finishes every action: every goal is reached physically.
    physical = result["physical"]
    assert physical["incomplete"] is False
    assert physical["goals"] == finished_tasks(trace)


def test_plan_goals_replay_each_agents_tasks_in_order():
    goals = execute.PlanGoals([[5, 7], [3]], unreached=[9, -1])
    assert [goals.next_goal(0, 0), goals.next_goal(1, 0), goals.next_goal(0, 0)] == [5, 3, 7]
    assert goals.next_goal(0, 7) == 9  # ran out: a vertex the plan never visits
    with pytest.raises(RuntimeError, match="agent 1"):
        goals.next_goal(1, 0)


def test_plan_goals_skip_a_task_on_the_agents_own_cell():
    goals = execute.PlanGoals([[4, 4, 6]], unreached=[0])
    assert goals.next_goal(0, 4) == 6


def test_execute_writes_the_physical_figures_and_the_plans_grid_figures(capsys, tmp_path,
                                                                        r2_trace):  # fmt: skip
    summary_path = tmp_path / "out" / "e.json"
    code, out, err = run_cli(capsys, "execute", r2_trace, "--json", summary_path, "--steps", 6)
    assert code == 0, err
    assert "physics: planar robots" in out and "goals/min" in out
    assert f"wrote summary: {summary_path}" in out
    document = json.loads(summary_path.read_text())
    trace = read_trace(r2_trace)
    for key in PHYSICAL_KEYS:
        assert key in document["physical"], key
    assert (document["steps"], document["plan_steps"]) == (6, trace["steps"])
    assert document["plan_throughput"] == pytest.approx(trace["throughput"])
    finished_by_6 = sum(t["finished"] is not None and t["finished"] <= 6 for t in trace["tasks"])
    assert document["finished"] == finished_by_6
    assert document["physical"]["goals"]["per_seed"] == [finished_by_6]
    assert document["seeds"] == [0]
    assert document["execution"]["mode"] == "physics"


def test_settings_reach_the_robots(capsys, tmp_path, r2_trace):
    summary_path = tmp_path / "e.json"
    code, _, err = run_cli(capsys, "execute", r2_trace, "--set", "robot.v_max=0.4",
                           "--set", "robot.a_max=0.5", "--dispatch", "timed", "--steps", 2,
                           "--json", summary_path, "-q")  # fmt: skip
    assert code == 0, err
    document = json.loads(summary_path.read_text())
    assert document["robot"]["v_max"] == 0.4
    assert document["execution"]["dispatch"] == "timed"
    # A slower robot makes every nominal timestep longer than the default's (2.2 s).
    assert document["physical"]["nominal_step_s"]["mean"] > 3.0


def test_a_scenario_gives_the_settings_and_seeds(capsys, tmp_path, r2_trace):
    scenario = write_scenario(
        tmp_path,
        GRID.replace("seeds = 1", "seeds = [3, 4]")
        + '\n[robot]\nv_max = 0.4\n[disturbance]\nlevel = "delay30"\n',
    )
    summary_path, poses = tmp_path / "e.json", tmp_path / "p.npz"
    code, out, err = run_cli(capsys, "execute", r2_trace, "--scenario", scenario, "--steps", 2,
                             "--json", summary_path, "--poses", poses)  # fmt: skip
    assert code == 0, err
    assert f"wrote poses: {poses}" in out
    document = json.loads(summary_path.read_text())
    assert document["seeds"] == [3, 4]
    assert (document["robot"]["v_max"], document["disturbance"]["level"]) == (0.4, "delay30")
    assert len(document["physical"]["goals_per_min"]["per_seed"]) == 2
    with np.load(poses) as z:
        assert z["pose"].shape[1:] == (3, 3)


# Refusing plans and settings ----------------------------------------------------------


def test_a_vertex_collision_is_refused_with_one_line(capsys, tmp_path):
    # Agent 0 moves E, agent 1 waits; then agent 1 is made to move W into the same cell.
    trace = hand_plan("standard", [(0, 0), (0, 2)], [0, 0], [[0, 4]], [[(0, 3)], [(0, 3)]])
    trace["states"][1][1] = [0, 1, 0]
    path = write_trace(trace, tmp_path / "plan.json")
    code, out, err = run_cli(capsys, "execute", path)
    assert_one_line_error(code, err, "plan.json", "invalid under standard", "vertex collision",
                          "agents 0 and 1", "t=1")  # fmt: skip
    assert out == ""


def test_following_is_refused_under_r2_but_not_under_rotation(capsys, tmp_path):
    # Both agents face E and drive forward together: agent 0 follows agent 1.
    trace = hand_plan("rotation", [(0, 0), (0, 1)], [0, 0], [[0, 0]], [[(0, 3)], [(0, 3)]])
    path = write_trace(trace, tmp_path / "plan.json")
    assert execute.load_plan(path).model == "rotation"
    code, _, err = run_cli(capsys, "execute", path, "--model", "r2")
    assert_one_line_error(code, err, "plan.json", "invalid under r2", "following",
                          "agent 0", "agent 1", "t=0")  # fmt: skip
    with pytest.raises(IllegalMove, match="following"):
        execute.load_plan(path, model="r2")


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["--set", "robot.radius=1.5"], ("--set robot.radius=1.5", "radius")),
        (["--set", "robot.speed=1"], ("--set robot.speed=1", "speed")),
        (["--set", "planner.name=pibt"], ("--set planner.name=pibt", "execution")),
        (["--set", "v_max"], ("--set v_max", "TABLE.KEY=VALUE")),
        (["--fidelity", "rigid"], ("--fidelity rigid",)),
        (["--disturbance", "extreme"], ("--disturbance extreme",)),
        (["--dispatch", "asap"], ("--dispatch asap",)),
        (["--steps", "999"], ("--steps", "at most")),
        (["--model", "standard"], ("--model standard", "rotation plan")),
        (["--model", "turtle"], ("--model", "turtle")),
        (["--map", "empty:2x2"], ("invalid under r2",)),
    ],
)
def test_bad_settings_are_one_line_errors(capsys, tmp_path, r2_trace, args, fragments):
    summary_path = tmp_path / "e.json"
    code, out, err = run_cli(capsys, "execute", r2_trace, *args, "--json", summary_path)
    assert_one_line_error(code, err, *fragments)
    assert out == ""
    assert not summary_path.exists()


def test_bad_plan_files_are_one_line_errors(capsys, tmp_path):
    code, _, err = run_cli(capsys, "execute", tmp_path / "nope.json")
    assert_one_line_error(code, err, "nope.json", "not found")
    lorr = tmp_path / "lorr.json"
    lorr.write_text(json.dumps({"actionModel": "MAPF_T", "teamSize": 1, "actualPaths": ["F"]}))
    code, _, err = run_cli(capsys, "execute", lorr)
    assert_one_line_error(code, err, "lorr.json", "--map")


# LoRR output files --------------------------------------------------------------------


def lorr_output(folder: Path, trace_path: Path) -> Path:
    """The LoRR output file of the run in ``trace_path`` (sjrl.lorr.write_output)."""
    from sjrl import lorr

    plan = execute.load_plan(trace_path)
    world = execute.plan_world(plan)
    for joint in plan.actions:
        world.step(joint)
    return lorr.write_output(world, None, folder / "lorr.json")


def test_a_lorr_output_file_is_read_on_its_map_and_replayed(capsys, tmp_path, r2_trace):
    path = lorr_output(tmp_path, r2_trace)
    code, _, err = run_cli(capsys, "execute", path)
    assert_one_line_error(code, err, "lorr.json", "--map")
    plan, original = execute.load_plan(path, map_spec="empty:4x5"), execute.load_plan(r2_trace)
    assert (plan.format, plan.model) == ("lorr", "rotation")  # LoRR's rules
    assert (plan.vertices == original.vertices).all()
    assert (plan.orientations == original.orientations).all()
    assert plan.goals == original.goals
    # sjrl compare reads it on the comparison scenario's map.
    scenario = load_scenario(write_scenario(tmp_path, GRID))
    assert (compare.load_plan(path, scenario).vertices == original.vertices).all()
    summary_path = tmp_path / "e.json"
    code, _, err = run_cli(capsys, "execute", path, "--map", "empty:4x5", "--model", "r2",
                           "--steps", 3, "--json", summary_path, "-q")  # fmt: skip
    assert code == 0, err
    document = json.loads(summary_path.read_text())
    assert (document["plan_format"], document["model"], document["steps"]) == ("lorr", "r2", 3)


# Plans in sjrl compare ----------------------------------------------------------------


def test_compare_runs_plan_variants_beside_planner_pairs(capsys, tmp_path, r2_trace):
    scenario = write_scenario(tmp_path, GRID + '\n[execution]\nmode = "physics"\n')
    doc_path = tmp_path / "c.json"
    code, out, err = run_cli(capsys, "compare", scenario, "--pairs", "r2", "--plan", r2_trace,
                             "--modes", "adg", "--levels", "none", "--steps", 4,
                             "--json", doc_path)  # fmt: skip
    assert code == 0, err
    variants = json.loads(doc_path.read_text())["variants"]
    assert [(v["model"], v["planner"]) for v in variants] == [
        ("r2", "causal_pibt"), ("r2", "plan:r2.json")]  # fmt: skip
    trace = read_trace(r2_trace)
    plan_row = variants[1]
    assert plan_row["steps"] == trace["steps"]  # a plan runs whole, whatever --steps says
    assert plan_row["grid_throughput"] == pytest.approx(trace["throughput"])
    for key in PHYSICAL_KEYS:
        assert key in plan_row["physical"], key
    assert plan_row["physical"]["goals"]["per_seed"] == [finished_tasks(trace)]
    lines = out.strip().splitlines()
    assert len(lines) == 2 + 2 and "plan:r2.json" in lines[3]


def test_compare_with_plans_alone_runs_no_planner(capsys, tmp_path, r2_trace):
    scenario = write_scenario(tmp_path, GRID)
    doc_path = tmp_path / "c.json"
    code, _, err = run_cli(capsys, "compare", scenario, "--plan", r2_trace, "--plan", r2_trace,
                           "--modes", "timed", "--levels", "delay30", "--json", doc_path,
                           "-q")  # fmt: skip
    assert code == 0, err
    variants = json.loads(doc_path.read_text())["variants"]
    assert [(v["planner"], v["dispatch"], v["level"]) for v in variants] == [
        ("plan:r2.json", "timed", "delay30")] * 2  # fmt: skip


def test_compare_refuses_an_invalid_plan_before_running(capsys, tmp_path):
    trace = hand_plan("rotation", [(0, 0), (0, 1)], [0, 0], [[0, 0]], [[(0, 3)], [(0, 3)]])
    trace["model"] = "r2"
    path = write_trace(trace, tmp_path / "plan.json")
    scenario = write_scenario(tmp_path, GRID)
    code, out, err = run_cli(capsys, "compare", scenario, "--plan", path)
    assert_one_line_error(code, err, "plan.json", "invalid under r2", "following")
    assert out == ""
