"""The physical executor end to end: planner -> ADG -> MuJoCo robots, on tiny maps.

Every run is small (1-12 robots, 4-32 timesteps on generated maps of a few hundred cells)
so that the whole file takes well under a minute on two cores. Runs that several tests
share are module-scoped fixtures.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import sjrl.physics.adg as adg_module
from sjrl.physics.executor import CLEARANCE_THRESHOLD, TRACKING_FIGURES, Executor
from sjrl.physics.params import DisturbanceParams, RobotParams
from sjrl.planners import make_planner
from sjrl.runner import prepare, run_scenario, run_seed
from sjrl.scenario import Scenario, parse_scenario
from sjrl.world import World

WAREHOUSE = "warehouse:rows=1,cols=2"  # 18x25, 320 free cells
PAIRS = [("r2", "causal_pibt"), ("standard", "pibt"), ("rotation", "pibt"),
         ("robust", "causal_pibt")]  # fmt: skip
# Figures that measure the machine, not the run.
WALL_CLOCK = ("wall_s", "realtime_factor")


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("SJRL_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


def scenario(
    model: str = "r2",
    planner: str = "causal_pibt",
    *,
    map: str = WAREHOUSE,
    agents: int = 8,
    steps: int = 32,
    seed: int = 0,
    dispatch: str = "adg",
    level: str = "none",
    lead: int | None = None,
    mode: str = "physics",
    base: Path = Path("."),
    **tables: dict[str, Any],
) -> Scenario:
    """A physics scenario from keyword arguments; extra tables ([robot], [output]) as dicts."""
    execution: dict[str, Any] = {"mode": mode, "dispatch": dispatch}
    if lead is not None:
        execution["lead"] = lead
    data: dict[str, dict[str, Any]] = {
        "map": {"generator": map},
        "agents": {"count": agents},
        "model": {"name": model},
        "planner": {"name": planner},
        "run": {"steps": steps, "seeds": [seed]},
        "execution": execution,
        "disturbance": {"level": level},
    }
    data.update(tables)
    return parse_scenario(data, None, base)


def physical(s: Scenario, seed: int = 0) -> tuple[dict[str, Any], dict[str, Any]]:
    """(the seed's result, its physical figures)."""
    result = run_seed(s, seed)
    return result, result["physical"]


def violates(p: dict[str, Any]) -> bool:
    """Any clearance violation: contact, clearance below the threshold, time below it."""
    clearance = p["min_clearance_m"]
    return (
        p["contacts"] > 0
        or (clearance is not None and clearance < CLEARANCE_THRESHOLD)
        or p["time_below_clearance_s"] > 0
    )


def wrapped(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def grid_poses(states: np.ndarray, cell: float) -> np.ndarray:
    """[N, 3] physical poses of trace states [N, 3] (row, col, o): architecture.md section 2."""
    states = np.asarray(states, dtype=float)
    return np.stack([states[:, 1] * cell, -states[:, 0] * cell, -states[:, 2] * math.pi / 2], 1)


# 1. ADG dispatch, every model --------------------------------------------------------------


@pytest.mark.parametrize(("model", "planner"), PAIRS)
def test_adg_run_completes_safely_for_every_model(model, planner):
    result, p = physical(scenario(model, planner, agents=8, steps=32))
    assert p["dispatch"] == "adg" and p["fidelity"] == "planar"
    assert p["incomplete"] is False
    assert p["contacts"] == 0 and p["obstacle_contacts"] == 0
    assert p["min_clearance_m"] is not None and p["min_clearance_m"] > 0
    assert not violates(p), p
    # The run waits for every committed node, so every goal of the plan is executed.
    assert result["finished"] > 0
    assert p["goals"] == result["finished"]
    assert p["grid_throughput"] == result["throughput"]
    assert p["executed_over_planned"] > 0
    assert p["sim_time_s"] > 0
    assert p["planned_time_s"] == pytest.approx(32 * p["nominal_step_s"])
    assert p["executed_over_planned"] == pytest.approx(p["sim_time_s"] / p["planned_time_s"])
    assert p["goals_per_min"] == pytest.approx(60 * p["goals"] / p["sim_time_s"])
    assert p["adg_wait_s"] >= 0


@pytest.mark.parametrize("fidelity", ["planar", "wheels"])
def test_tracking_error_is_measured_and_small(fidelity):
    robot = {"fidelity": fidelity}
    _, p = physical(scenario(map="empty:4x6", agents=4, steps=12, robot=robot))
    mean, largest = p["tracking_error_mean_m"], p["tracking_error_max_m"]
    # The robots do follow their references: within the completion tolerance (5 cm).
    assert 0.0 < mean < largest < RobotParams().pos_tol


def test_ticks_have_no_tracking_error():
    _, p = physical(scenario(map="empty:4x6", agents=4, steps=4, robot={"fidelity": "ticks"}))
    assert all(p[key] is None for key in TRACKING_FIGURES)


# 2. + 5. The strongest disturbance level, and determinism ----------------------------------


@pytest.fixture(scope="module")
def high_runs(tmp_path_factory) -> list[dict[str, Any]]:
    """Two identical r2 + ADG runs under the strongest level: delays, slow robots, stops,
    wheel noise."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SJRL_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))
        s = scenario(agents=8, steps=24, level="high", seed=1)
        return [run_seed(s, 1)["physical"] for _ in range(2)]


def test_r2_adg_is_safe_under_the_strongest_disturbance(high_runs):
    p = high_runs[0]
    assert p["incomplete"] is False
    assert p["contacts"] == 0
    assert p["min_clearance_m"] is not None and p["min_clearance_m"] > 0
    # The disturbances really slowed the run down (the test is not vacuous).
    assert p["executed_over_planned"] > 1.2


def test_same_seed_and_level_give_identical_physical_figures(high_runs):
    a, b = ({k: v for k, v in p.items() if k not in WALL_CLOCK} for p in high_runs)
    assert a == b


def test_other_seed_gives_other_figures(high_runs):
    other = run_seed(scenario(agents=8, steps=24, level="high", seed=2), 2)["physical"]
    assert other["sim_time_s"] != high_runs[0]["sim_time_s"]


@pytest.mark.parametrize("robot", [{}, {"preset": "smart"}, {"fidelity": "ticks"}])
def test_compacting_the_adg_changes_no_figure(monkeypatch, robot):
    # A lifelong run drops the ADG's finished nodes from time to time; here after every
    # few nodes, merged drives (smart) included: the run must not notice.
    s = scenario(agents=8, steps=24, level="delay30", robot=robot)
    plain = run_seed(s, 0)["physical"]
    monkeypatch.setattr(adg_module, "COMPACT_NODES", 4)
    compacted = run_seed(s, 0)["physical"]
    a, b = ({k: v for k, v in p.items() if k not in WALL_CLOCK} for p in (plain, compacted))
    assert a == b


# 3. Timed dispatch under delays is unsafe, ADG on the same scenario is not -----------------


def test_timed_standard_under_delays_violates_clearance_and_adg_r2_does_not():
    dense = {"agents": 12, "steps": 32, "level": "delay30"}
    _, timed = physical(scenario("standard", "pibt", dispatch="timed", **dense))
    assert timed["dispatch"] == "timed"
    assert violates(timed), timed
    if timed["contacts"] > 0:  # MuJoCo and the clearance measure agree
        assert timed["min_clearance_m"] < 0.01
    _, adg = physical(scenario("r2", "causal_pibt", dispatch="adg", **dense))
    assert not violates(adg), adg
    assert adg["incomplete"] is False


# 4. lead ---------------------------------------------------------------------------------


def run_instrumented(s: Scenario, seed: int = 0) -> tuple[dict, list[int], World]:
    """Run ``s`` through an Executor built here; per committed timestep, how far the
    planner is ahead of the slowest robot just before it plans that timestep."""
    setup = prepare(s, warm_up=False)
    world = World(setup.map, s.model, s.agents.count, seed, s.agents.tasks)
    planner = make_planner(s.planner.name, world, setup.heuristic, setup.guidance, seed)
    ahead: list[int] = []
    executor: Executor | None = None

    def plan_step() -> np.ndarray:
        assert executor is not None
        ahead.append(int(world.t - executor.adg.done_timesteps().min()))
        return world.step(planner.plan(world))

    executor = Executor(
        world,
        plan_step,
        s.robot.params(),
        s.disturbance.params(),
        dispatch=s.execution.dispatch,
        lead=s.execution.lead,
        steps=s.run.steps,
        seed=seed,
    )
    return executor.run(), ahead, world


def test_lead_bounds_the_planner_and_leaves_the_plan_unchanged():
    # delay30 desynchronises the robots, so that the lead limit has something to bound.
    common = {"agents": 8, "steps": 32, "level": "delay30"}
    grid = run_seed(scenario(mode="grid", **common), 0, keep_trace=True)["trace"]
    traces = {}
    for lead in (1, 20):
        figures, ahead, world = run_instrumented(scenario(lead=lead, **common))
        assert figures["incomplete"] is False
        assert figures["goals"] == world.finished
        assert len(ahead) == 32
        # Committing timestep t -> t+1 needs t < slowest + lead: the plan reaches at
        # most `lead` timesteps beyond the slowest robot.
        assert max(ahead) < lead
        traces[lead] = world.to_trace()
        if lead == 1:
            assert set(ahead) == {0}  # lock step
        else:
            assert max(ahead) >= 2  # the planner did run ahead
    assert traces[1] == traces[20]
    # Physical execution never feeds back into the plan: the grid run plans the same.
    assert traces[1]["states"] == grid["states"]
    assert traces[1]["tasks"] == grid["tasks"]


def test_lead_from_the_scenario_reaches_the_executor():
    s = scenario(agents=4, steps=8, lead=3)
    _, ahead, _ = run_instrumented(s)
    assert max(ahead) < 3


# 6. + 7. Pose log and rerun recording ------------------------------------------------------

CELL = 1.25  # not 1, so that the pose log's scaling by the cell size shows


@pytest.fixture(scope="module")
def logged(tmp_path_factory) -> dict[str, Any]:
    """One r2 run that writes a pose log and a rerun recording."""
    out = tmp_path_factory.mktemp("logged")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SJRL_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))
        s = scenario(
            agents=6,
            steps=24,
            base=out,
            robot={"cell": CELL},
            output={"poses": "poses/p.npz", "record": "run.rrd"},
        )
        result = run_seed(s, 0, keep_trace=True)
    return {"result": result, "poses": out / "poses" / "p.npz", "record": out / "run.rrd",
            "params": s.robot.params()}  # fmt: skip


def test_pose_log_arrays(logged):
    with np.load(logged["poses"]) as z:
        assert set(z.files) == {"t", "pose", "radius", "cell"}
        t, pose = z["t"], z["pose"]
        assert float(z["radius"]) == 0.3
        assert float(z["cell"]) == CELL
    k = t.size
    assert k > 10
    assert pose.shape == (k, 6, 3)
    assert np.all(np.diff(t) > 0)
    assert t[-1] <= logged["result"]["physical"]["sim_time_s"] + 1e-9
    assert np.isfinite(pose).all()


def test_pose_log_starts_at_the_grid_start_and_ends_at_the_final_grid_poses(logged):
    states = np.array(logged["result"]["trace"]["states"])  # [T+1, N, 3] (row, col, o)
    params = logged["params"]
    with np.load(logged["poses"]) as z:
        t, pose = z["t"], z["pose"].astype(float)
    assert t[0] <= params.control_dt + 1e-9  # the first sample is the first control tick
    start = grid_poses(states[0], CELL)
    assert np.abs(pose[0, :, :2] - start[:, :2]).max() < 1e-3
    assert np.abs(wrapped(pose[0, :, 2] - start[:, 2])).max() < 1e-3
    end = grid_poses(states[-1], CELL)
    assert np.linalg.norm(pose[-1, :, :2] - end[:, :2], axis=1).max() <= params.pos_tol
    assert np.abs(wrapped(pose[-1, :, 2] - end[:, 2])).max() <= params.yaw_tol


def test_pose_log_first_sample_is_at_time_zero(logged):
    with np.load(logged["poses"]) as z:
        assert float(z["t"][0]) == 0.0


def test_pose_log_samples_are_evenly_spaced(logged):
    with np.load(logged["poses"]) as z:
        t = z["t"]
    np.testing.assert_allclose(np.diff(t), 0.1, atol=1e-6)


def test_rerun_recording_is_written(logged):
    data = logged["record"].read_bytes()
    assert len(data) > 1000
    assert data[:3] == b"RRF"  # rerun's file magic


def test_outputs_need_keep_trace(tmp_path):
    # Like the trace, pose log and recording belong to the first seed only: run_seed
    # writes them only when asked to keep its trace.
    s = scenario(agents=3, steps=4, base=tmp_path, output={"poses": "p.npz", "record": "r.rrd"})
    run_seed(s, 0)
    assert not (tmp_path / "p.npz").exists() and not (tmp_path / "r.rrd").exists()
    run_scenario(s, jobs=1, keep_trace_of_first_seed=True)
    assert (tmp_path / "p.npz").is_file() and (tmp_path / "r.rrd").is_file()


def test_outputs_without_a_trace_keep_no_grid_history(tmp_path, monkeypatch):
    # A pose log alone does not need the grid's past states: memory stays flat.
    from sjrl import runner

    kept = []
    episode = runner._episode

    def recording(*args, keep_history=False, **kwargs):
        kept.append(keep_history)
        return episode(*args, keep_history=keep_history, **kwargs)

    monkeypatch.setattr(runner, "_episode", recording)
    s = scenario(agents=3, steps=4, base=tmp_path, output={"poses": "p.npz"})
    summary = run_scenario(s, jobs=1, outputs_of_first_seed=True)
    assert (tmp_path / "p.npz").is_file()
    assert kept and not any(kept) and "trace" not in summary["first_seed"]


# 8. Merged forward motion ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("map_", "agents", "model", "planner"),
    [("empty:1x12", 1, "standard", "pibt"), (WAREHOUSE, 8, "r2", "causal_pibt")],
)
def test_merged_forward_motion_is_safe_and_not_slower(map_, agents, model, planner):
    runs = {}
    for merge in (False, True):
        s = scenario(model, planner, map=map_, agents=agents, steps=32,
                     robot={"merge_forward": merge})  # fmt: skip
        runs[merge] = physical(s)
    (plain_result, plain), (merged_result, merged) = runs[False], runs[True]
    assert merged["incomplete"] is False and plain["incomplete"] is False
    assert merged["contacts"] == 0 and merged["obstacle_contacts"] == 0
    if agents > 1:
        assert merged["min_clearance_m"] > 0
    # The same plan, executed faster: every goal still counts, in less simulated time.
    assert merged_result["finished"] == plain_result["finished"]
    assert merged["goals"] == plain["goals"] == plain_result["finished"]
    assert merged["sim_time_s"] <= plain["sim_time_s"]
    assert merged["sim_time_s"] < 0.95 * plain["sim_time_s"]  # long straight runs gain


# 9. Wheels fidelity ------------------------------------------------------------------------


def test_wheels_fidelity_tiny_run():
    result, p = physical(scenario(map="empty:3x4", agents=4, steps=8, robot={"fidelity": "wheels"}))
    assert p["fidelity"] == "wheels"
    assert p["incomplete"] is False
    assert p["contacts"] == 0 and p["obstacle_contacts"] == 0
    assert p["min_clearance_m"] > 0
    assert p["goals"] == result["finished"]


# Timed dispatch without disturbances --------------------------------------------------------


def test_timed_dispatch_without_disturbances_keeps_its_schedule():
    result, p = physical(scenario(agents=6, steps=16, dispatch="timed"))
    assert p["dispatch"] == "timed"
    assert p["incomplete"] is False
    # r2 plans execute open loop as planned when nothing disturbs them.
    assert p["contacts"] == 0
    assert p["goals"] == result["finished"]
    assert p["executed_over_planned"] == pytest.approx(1.0, abs=0.05)


def test_a_rotation_cycle_that_must_turn_first_drives_off_together():
    # Four robots on a 2x2 block rotate one place clockwise (legal under standard), each
    # facing East: two must turn before they move. Without the cycle barrier the ones
    # that need no turn drive into the ones still turning.
    from sjrl.grid import Map
    from sjrl.kinematics import MOVE_E, MOVE_N, MOVE_S, MOVE_W
    from sjrl.world import World

    m = Map.from_text("....\n....\n....\n....")
    world = World(m, "standard", 4, seed=0)
    world.pos = np.array([m.vertex(1, 1), m.vertex(1, 2), m.vertex(2, 2), m.vertex(2, 1)])
    world._history_pos = [world.pos.copy()]
    clockwise = {(1, 1): MOVE_E, (1, 2): MOVE_S, (2, 2): MOVE_W, (2, 1): MOVE_N}

    def plan_step():
        return world.step(np.array([clockwise[tuple(m.cells[v])] for v in world.pos]))

    result = Executor(world, plan_step, RobotParams(), DisturbanceParams(), steps=4).run()
    assert not result["incomplete"]
    assert result["contacts"] == 0 and result["min_clearance_m"] > 0
