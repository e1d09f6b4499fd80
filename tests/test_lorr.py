"""League of Robot Runners files (sjrl.lorr): problems written from the kits' format docs
run, their task assignment follows the kits' rules, output files read back to the same
states and validate, and bad files fail with one clear line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_one_line_error, run_cli

from sjrl import lorr
from sjrl.episode import Episode
from sjrl.errors import ProblemError
from sjrl.grid import Map
from sjrl.guidance import HeuristicTable, resolve
from sjrl.scenario import TABLES, load_scenario
from sjrl.tasks import TaskPool
from sjrl.trace import read_trace
from sjrl.validate import trace_violations
from sjrl.world import World

ROOT = Path(__file__).resolve().parents[1]

# 5 x 8 with the kits' E (emitter) and S (service) cells, which are free; cell = r * 8 + c.
MAP = """\
type octile
height 5
width 8
map
E......S
.@@..@@.
........
.@@..@@.
S......E
"""
STARTS = [1, 16, 23, 35]  # (0, 1), (2, 0), (2, 7), (4, 3)
TASKS_V3 = [[7, 32], [39, 0], [20, 19], [3, 36], [12, 28], [4, 31]]
TASKS_2023 = [7, 32, 39, 0, 20, 19, 3]


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("SJRL_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


def write_problem(folder: Path, kit: str = "2026", **keys) -> Path:
    """A problem as the format docs describe it: JSON, map, agent and task files, the
    paths relative to the JSON. ``keys`` replace the JSON's keys; ``starts``, ``tasks``
    and ``map_text`` the files' content."""
    starts = keys.pop("starts", STARTS)
    tasks = keys.pop("tasks", TASKS_V3 if kit == "2026" else [[t] for t in TASKS_2023])
    (folder / "maps").mkdir(parents=True, exist_ok=True)
    (folder / "maps" / "tiny.map").write_text(keys.pop("map_text", MAP))
    (folder / "tiny.agents").write_text("\n".join(map(str, [len(starts), *starts])) + "\n")
    lines = [",".join(map(str, task)) for task in tasks]
    (folder / "tiny.tasks").write_text("\n".join([f"# tasks\n{len(tasks)}", *lines]) + "\n")
    problem = {"mapFile": "maps/tiny.map", "agentFile": "tiny.agents", "teamSize": len(starts),
               "taskFile": "tiny.tasks", "numTasksReveal": 1}  # fmt: skip
    if kit == "2023":
        problem["taskAssignmentStrategy"] = "roundrobin"
    else:
        problem.update(version="2026 LoRR", agentCounter=4, agentSize=1.0)
    problem.update(keys)
    path = folder / "tiny.json"
    path.write_text(json.dumps({k: v for k, v in problem.items() if v is not None}))
    return path


def run_problem(problem: lorr.Problem, model: str, steps: int = 30) -> Episode:
    planner = "pibt" if model == "rotation" else "causal_pibt"
    graph = resolve("uniform", problem.map)
    heuristic = HeuristicTable(problem.map, graph, True)
    tasks, starts = problem.goal_factory(), problem.start_states()
    episode = Episode.start(problem.map, model, problem.team_size, 0, planner, heuristic, graph,
                            tasks=tasks, starts=starts)  # fmt: skip
    return episode.run(steps)


# Problems that run and read back ---------------------------------------------------------
@pytest.mark.parametrize("version", ["2023", "2026"])
def test_a_problem_from_the_format_docs_runs_and_its_output_reads_back(tmp_path, version):
    problem = lorr.load_problem(write_problem(tmp_path, version))
    assert problem.version == version and problem.team_size == 4
    assert problem.map.endpoints.size == 2 and problem.map.stations.size == 2  # E, S load
    episode = run_problem(problem, "rotation")
    world = episode.world
    assert world.finished > 0
    assert (world.history[1][0] == 0).all()  # every agent starts facing East, as the kits do
    out = lorr.write_output(world, problem, tmp_path / "out.json", planner_times=episode.plan_s)
    written = json.loads(out.read_text())
    assert written["version"] == f"{version} LoRR" and written["actionModel"] == "MAPF_T"
    assert written["errors"] == [] and len(written["plannerTimes"]) == 30
    back = lorr.read_output(out, problem.map)
    assert back["states"] == world.to_trace()["states"]
    assert back["tasks"] == world.to_trace()["tasks"]
    assert trace_violations(back) == []


@pytest.mark.parametrize("model", ["r2", "rotation"])
@pytest.mark.parametrize("version", ["2023", "2026"])
def test_r2_and_rotation_runs_exported_and_read_back_validate_under_rotation(
    tmp_path, model, version
):
    # LoRR's rules are sjrl's rotation model; r2 plans are stricter, so legal too.
    problem = lorr.load_problem(write_problem(tmp_path, "2026"))
    world = run_problem(problem, model).world
    ticks = 3 if version == "2026" else 1
    out = lorr.write_output(world, problem, tmp_path / "out.json", version=version,
                            ticks_per_action=ticks, segment=7)  # fmt: skip
    back = lorr.read_output(out, problem.map, model="rotation")
    assert back["model"] == "rotation"
    assert back["states"] == world.to_trace()["states"]
    assert trace_violations(back) == []


def test_a_uniform_run_is_writable_with_the_worlds_goals_as_tasks(tmp_path):
    map_ = Map.from_text(MAP.split("map\n", 1)[1])
    graph = resolve("uniform", map_)
    episode = Episode.start(map_, "rotation", 5, 3, "pibt", HeuristicTable(map_, graph, True),
                            graph).run(25)  # fmt: skip
    world = episode.world
    doc = lorr.output_document(world)
    assert doc["version"] == "2026 LoRR"  # without a problem: the current kit's format
    assert len(doc["tasks"]) == len(world.task_log)
    assert doc["numTaskFinished"] == world.finished
    out = lorr.write_output(world, None, tmp_path / "uniform.json", version="2023")
    back = lorr.read_output(out, map_)
    assert back["states"] == world.to_trace()["states"]
    assert back["tasks"] == world.to_trace()["tasks"]


def test_ticks_per_action_spell_segments_as_the_kit_does(tmp_path):
    corridor = Map.from_text("......")
    world = World(corridor, "rotation", 1, tasks=lambda rng: TaskPool([(5,), (0,)], 1,
                  corridor.cells, 1.0), starts=(np.array([0]), np.array([0])))  # fmt: skip
    for action in (0, 0, 3, 1):  # FW, FW, W, CR
        world.step(np.array([action]))
    doc = lorr.output_document(world, ticks_per_action=3, segment=5)
    # 12 ticks: F 6, W 3, R 3, cut every 5 ticks; each snapshot holds the state at its first
    # tick (row, col, orientation and the counter of an action under way).
    assert doc["actualPaths"] == [
        "[(0,0,0,0,0):(F 5)][(5,0,1,0,2):(F 1,W 3,R 1)][(10,0,2,0,1):(R 2)]"
    ]
    assert doc["agentMaxCounter"] == 3 and doc["makespan"] == 12
    out = lorr.write_document(doc, tmp_path / "ticks.json")
    back = lorr.read_output(out, corridor)
    assert back["steps"] == 4  # aligned to 3 ticks: one trace timestep per action
    assert back["states"] == world.to_trace()["states"]


def test_a_kit_file_with_paused_actions_reads_at_tick_resolution(tmp_path):
    # As the kit moves: an action ticks its counter, a wait pauses it, it takes effect when
    # the counter reaches agentMaxCounter (2 here), so the agent reaches (0, 1) at tick 3.
    kit = {"actionModel": "MAPF_T", "version": "2026 LoRR", "teamSize": 1, "makespan": 4,
           "agentMaxCounter": 2, "start": [[0, 0, "E"]],
           "actualPaths": ["[(0,0,0,0,0):(F 1,W 1)][(2,0,0,0,1):(F 1,T 1)]"],
           "events": [[3, 0, 0, 1]], "tasks": [[0, 0, [0, 1]], [1, 3, [0, 3]]],
           "actualSchedule": ["0:0,3:1"]}  # fmt: skip
    path = tmp_path / "kit.json"
    path.write_text(json.dumps(kit))
    back = lorr.read_output(path, Map.from_text("...."))
    assert back["steps"] == 4
    assert [s[0][:2] for s in back["states"]] == [[0, 0], [0, 0], [0, 0], [0, 1], [0, 1]]
    assert back["tasks"] == [
        {"agent": 0, "goal": [0, 1], "assigned": 0, "finished": 3},
        {"agent": 0, "goal": [0, 3], "assigned": 3, "finished": None},
    ]
    assert trace_violations(back) == []


# Task assignment -------------------------------------------------------------------------
def test_2023_round_robin_gives_agent_k_its_jth_task_at_j_times_n_plus_k(tmp_path):
    problem = lorr.load_problem(write_problem(tmp_path, "2023"))
    world = run_problem(problem, "rotation", steps=40).world
    n, goals = problem.team_size, [problem.map.vertex(*divmod(c, 8)) for c in TASKS_2023]
    for k in range(n):
        handed = [goal for agent, goal, _, _ in world.task_log if agent == k]
        assert handed == [goals[(j * n + k) % len(goals)] for j in range(len(handed))]
    assert sum(len([r for r in world.task_log if r[0] == k]) > 1 for k in range(n)) >= 2


def test_2023_revealed_tasks_are_released_when_the_one_reveal_before_finishes(tmp_path):
    problem = lorr.load_problem(write_problem(tmp_path, "2023", numTasksReveal=2))
    world = run_problem(problem, "rotation", steps=40).world
    records = lorr.task_records(world)
    assert [r.id for r in records] == list(range(len(records)))
    for k in range(problem.team_size):
        mine = [r for r in records if r.agent == k]
        assert [r.release for r in mine[:2]] == [0, 0]
        assert [r.release for r in mine[2:]] == [r.finished for r in mine[:-2]]


def test_v3_scheduler_takes_the_nearest_first_errand_ties_to_the_lowest_id():
    line = Map.from_text("..........")  # vertex v is cell (0, v)
    tasks = [(9, 0), (1, 9), (4,), (6, 2)]
    pool = TaskPool(tasks, 2, line.cells, reveal=2.0)  # all four revealed
    assert pool.next_goal(0, 5) == 4  # task 2 (4) and task 3 (6) are both 1 away: id 2
    assert pool.next_goal(1, 0) == 1  # task 1 starts 1 away from cell 0
    assert pool.current.tolist() == [2, 1]


def test_v3_task_finishes_with_its_last_errand_and_events_list_every_errand():
    corridor = Map.from_text("......")
    world = World(corridor, "rotation", 1, tasks=lambda rng: TaskPool([(2, 4), (5,), (0,)], 1,
                  corridor.cells, 1.0), starts=(np.array([0]), np.array([0])))  # fmt: skip
    for _ in range(5):
        world.step(np.array([0]))  # forward along the corridor
    records = lorr.task_records(world)
    assert [(r.id, r.release, r.started, r.done) for r in records] == [
        (0, 0, 0, [2, 4]),  # errand 0 done at t=2, the task at t=4 with its last errand
        (1, 4, 4, [5]),  # revealed when task 0 finished, taken at once
        (2, 5, 5, [-1]),
    ]
    doc = lorr.output_document(world)
    assert doc["events"] == [[2, 0, 0, 1], [4, 0, 0, 2], [5, 0, 1, 1]]
    assert doc["tasks"] == [[0, 0, [0, 2, 0, 4]], [1, 4, [0, 5]], [2, 5, [0, 0]]]
    assert doc["numTaskFinished"] == 2 and doc["actualSchedule"] == ["0:0,4:1,5:2"]
    old = lorr.output_document(world, version="2023")  # each errand one 2023 task
    assert old["tasks"] == [[0, 0, 2], [1, 0, 4], [2, 0, 5], [3, 0, 0]]
    assert old["events"][0][:4] == [[0, 0, "assigned"], [0, 2, "finished"],
                                    [1, 2, "assigned"], [1, 4, "finished"]]  # fmt: skip


def test_an_errand_on_the_agents_own_cell_is_done_on_the_spot(tmp_path):
    corridor = Map.from_text(".....")
    world = World(corridor, "rotation", 1, tasks=lambda rng: TaskPool([(0, 3), (1,)], 1,
                  corridor.cells, 1.0), starts=(np.array([0]), np.array([0])))  # fmt: skip
    assert world.goal[0] == 3  # errand 0 lies where the agent starts
    for _ in range(3):
        world.step(np.array([0]))
    assert lorr.task_records(world)[0].done == [0, 3]
    out = lorr.write_output(world, None, tmp_path / "spot.json")
    back = lorr.read_output(out, corridor)
    assert back["tasks"] == world.to_trace()["tasks"] and trace_violations(back) == []


# The command line and scenarios ---------------------------------------------------------
def test_sjrl_run_takes_a_problem_json_and_writes_lorr_output(capsys, tmp_path):
    path = write_problem(tmp_path, "2026")
    out, trace = tmp_path / "out" / "lorr.json", tmp_path / "trace.json"
    code, _, err = run_cli(capsys, "run", path, "--steps", 20, "--seeds", 1, "--model",
                           "rotation", "--lorr", out, "--trace", trace, "-q")  # fmt: skip
    assert code == 0, err
    doc = json.loads(out.read_text())
    assert doc["teamSize"] == 4 and doc["agentMaxCounter"] == 4  # agentCounter's ticks
    back = lorr.read_output(out, Map.from_file(tmp_path / "maps" / "tiny.map"))
    assert back["states"] == read_trace(trace)["states"]
    assert trace_violations(back) == []
    # sjrl validate checks a LoRR file's motion on the map given.
    code, stdout, err = run_cli(capsys, "validate", out, "--map", tmp_path / "maps" / "tiny.map")
    assert code == 0 and stdout.startswith("OK: 4 agents"), err
    code, _, err = run_cli(capsys, "validate", out)
    assert_one_line_error(code, err, "does not name its map", "--map")


def test_sjrl_run_refuses_lorr_output_of_a_vertex_model(capsys, tmp_path):
    path = write_problem(tmp_path, "2023")
    code, _, err = run_cli(capsys, "run", path, "--steps", 5, "--model", "standard",
                           "--lorr", tmp_path / "x.json")  # fmt: skip
    assert_one_line_error(code, err, "--lorr", "rotation or r2")


def test_sjrl_run_of_a_bad_problem_is_one_line(capsys, tmp_path):
    code, _, err = run_cli(capsys, "run", tmp_path / "missing.json")
    assert_one_line_error(code, err, "[agents] problem", "not found")
    path = write_problem(tmp_path, "2026", starts=[1, 9])  # cell 9 is an obstacle
    code, _, err = run_cli(capsys, "run", path, "--steps", 5)
    assert_one_line_error(code, err, "tiny.agents:3", "blocked")


def test_a_companion_toml_takes_map_agents_and_delay_keys_from_the_problem(tmp_path):
    for key in ("lorr_event", "lorr_p", "lorr_seed"):
        if key not in TABLES["disturbance"]:
            pytest.skip(f"[disturbance] {key} is missing (DisturbanceParams' LoRR delay fields)")
    if "ticks_per_action" not in TABLES["robot"]:
        pytest.skip("[robot] ticks_per_action is missing (RobotParams.ticks_per_action)")
    delay = {"seed": 7, "minDelay": 1, "maxDelay": 10, "eventModel": "poisson", "pDelay": 0.001,
             "durationModel": "gaussian", "gaussMeanRatio": 0.5, "gaussStdRatio": 0.2}  # fmt: skip
    write_problem(tmp_path, "2026", delayConfig=delay)
    toml = tmp_path / "companion.toml"
    toml.write_text('[agents]\nproblem = "tiny.json"\n\n[disturbance]\nlorr_p = 0.01\n')
    scenario = load_scenario(toml)
    assert scenario.map.file.resolve() == (tmp_path / "maps" / "tiny.map").resolve()
    assert scenario.agents.count == 4 and scenario.agents.problem == tmp_path / "tiny.json"
    assert scenario.robot.params().ticks_per_action == 4
    params = scenario.disturbance.params()
    assert (params.lorr_event, params.lorr_duration, params.lorr_seed) == ("poisson", "gaussian", 7)
    assert (params.lorr_min, params.lorr_max, params.lorr_std_ratio) == (1, 10, 0.2)
    assert params.lorr_p == 0.01  # the scenario's own key wins over the problem's


def test_the_shipped_examples_load():
    folder = ROOT / "examples" / "lorr"
    small_2023 = lorr.load_problem(folder / "warehouse_small_2023.json")
    small_v3 = lorr.load_problem(folder / "warehouse_small_v3.json")
    large = lorr.load_problem(folder / "warehouse_large_10000.json")
    assert (small_2023.version, small_v3.version, large.version) == ("2023", "2026", "2026")
    assert large.team_size == 10000 and large.map.name == "warehouse_large"
    assert large.header.delay["pDelay"] == 0.001
    assert (large.header.delay["minDelay"], large.header.delay["maxDelay"]) == (1, 10)
    assert all(len(task) == 2 for task in small_v3.tasks)


# Bad inputs ------------------------------------------------------------------------------
BAD_PROBLEMS = [
    ({"mapFile": "maps/none.map"}, "mapFile 'maps/none.map': file not found"),
    ({"teamSize": 9}, "teamSize 9 is larger than the 4 agents"),
    ({"teamSize": 0}, "teamSize must be a positive integer"),
    ({"starts": [1, 1, 23, 35]}, "agents 0 and 1 both start at cell 1"),
    ({"starts": [1, 16, 23, 40]}, "agent cell 40 is off the 5x8 map"),
    ({"starts": [1, 16, 23, 9]}, "agent cell 9 (1, 1) is blocked"),
    ({"tasks": [[7, 10], [3]]}, "tiny.tasks:3: task cell 10 (1, 2) is blocked"),
    ({"taskAssignmentStrategy": "roundrobin"}, "mixes the 2023 kit's taskAssignmentStrategy"),
    ({"numTasksReveal": 0.5}, "reveals fewer tasks than agents"),
    ({"agentCounter": 0}, "agentCounter must be a positive integer"),
    ({"delayConfig": {"seed": 0}}, "delayConfig.minDelay: missing"),
    ({"version": "2025 LoRR"}, "version '2025 LoRR'"),
]


@pytest.mark.parametrize(("change", "fragment"), BAD_PROBLEMS)
def test_bad_problems_fail_with_one_clear_line(tmp_path, change, fragment):
    path = write_problem(tmp_path, "2026", **change)
    with pytest.raises(ProblemError) as caught:
        lorr.load_problem(path)
    assert fragment in str(caught.value) and "\n" not in str(caught.value)


def test_bad_2023_problems_and_files(tmp_path):
    path = write_problem(tmp_path, "2023", taskAssignmentStrategy="roundrobin_fixed")
    with pytest.raises(ProblemError, match="finite assignment"):
        lorr.load_problem(path)
    path = write_problem(tmp_path, "2023", tasks=[[7, 32]])
    with pytest.raises(ProblemError, match="tiny.tasks:3: expected one cell"):
        lorr.load_problem(path)
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(ProblemError, match="broken.json: not valid JSON"):
        lorr.load_problem(tmp_path / "broken.json")
    with pytest.raises(ProblemError, match="LoRR problem file not found"):
        lorr.load_problem(tmp_path / "absent.json")


def test_bad_output_files_fail_with_one_clear_line(tmp_path):
    line = Map.from_text("....")
    base = {"actionModel": "MAPF_T", "teamSize": 1, "start": [[0, 0, "E"]],
            "actualPaths": ["F,F"], "events": [[]], "tasks": []}  # fmt: skip
    cases = [
        ({"actionModel": "MAPF"}, "actionModel 'MAPF', expected 'MAPF_T'"),
        (
            {"actualPaths": ["F,F,F,F"]},
            "agent 0 moves forward from (0, 3) facing E into a blocked cell at tick 3",
        ),  # fmt: skip
        ({"start": [[0, 9, "E"]]}, "start of agent 0 (0, 9) is not a free cell"),
        ({"actualPaths": ["F,X"]}, "unknown action 'X'"),
        ({"actualPaths": ["[(0,0,0,0,0):(F 1)][(5,0,0,0,0):(F 1)]"]}, "expected 1"),
        ({"start": []}, "teamSize 1 and 0 starts"),
    ]
    for change, fragment in cases:
        path = tmp_path / "bad.json"
        path.write_text(json.dumps({**base, **change}))
        with pytest.raises(ProblemError) as caught:
            lorr.read_output(path, line)
        assert fragment in str(caught.value) and "\n" not in str(caught.value)


def test_write_output_refuses_models_without_rotations():
    world = World(Map.from_text("...."), "standard", 1)
    with pytest.raises(ValueError, match="model standard cannot be written"):
        lorr.output_document(world)
