"""The ticks fidelity (sjrl.physics.ticks): exact tick counts of hand-made plans, the ADG
order, delays, dispatch, its figures, no MuJoCo on its path, and agreement with planar."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sjrl.errors import ScenarioError
from sjrl.grid import empty
from sjrl.kinematics import CCR, CR, FW, W
from sjrl.physics.delays import LorrDelays
from sjrl.physics.executor import nominal_step
from sjrl.physics.params import DisturbanceParams, RobotParams
from sjrl.physics.ticks import GEOMETRIC_FIGURES, TickExecutor
from sjrl.runner import format_physical, run_scenario, run_seed
from sjrl.scenario import parse_scenario
from sjrl.world import World

E, S, WEST, N, WAIT = 0, 1, 2, 3, 4  # vertex-model actions
MAP = empty(3, 4)  # vertex = 4 * row + col


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("SJRL_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


class FixedDelays:
    """A stand-in for LorrDelays with given intervals [[start, end], ...] per robot."""

    def __init__(self, intervals: list[list[list[int]]]) -> None:
        self._intervals = intervals

    def delayed_at(self, tick: int) -> np.ndarray:
        return np.array([any(s <= tick < e for s, e in robot) for robot in self._intervals])

    def intervals(self) -> list[list[list[int]]]:
        return self._intervals


def tick_run(
    model: str,
    starts: list[tuple[int, int, int]],
    plan: list[list[int]],
    *,
    per_action: int = 10,
    dispatch: str = "adg",
    disturbance: DisturbanceParams | None = None,
    delays: list[list[list[int]]] | None = None,
) -> dict[str, Any]:
    """Execute ``plan`` (one joint action per timestep) from ``starts`` [(row, col, o)]."""
    pos = np.array([4 * r + c for r, c, _ in starts])
    ori = np.array([o for _, _, o in starts])
    world = World(MAP, model, len(starts), seed=0, starts=(pos, ori))
    actions = [np.array(a) for a in plan]
    params = RobotParams(fidelity="ticks", ticks_per_action=per_action)
    ex = TickExecutor(
        world,
        lambda: world.step(actions[world.t]),
        params,
        disturbance or DisturbanceParams(),
        nominal_step(params),
        dispatch=dispatch,
        steps=len(plan),
    )
    if delays is not None:
        ex.lorr = FixedDelays(delays)
    return ex.run()


# Tick counts -----------------------------------------------------------------------------
def test_one_forward_move_takes_ticks_per_action():
    r = tick_run("rotation", [(0, 0, 0)], [[FW]])
    assert r["ticks"] == 10
    assert r["sim_time_s"] == pytest.approx(r["nominal_step_s"])
    assert r["executed_over_planned"] == pytest.approx(1.0)
    assert r["tick_s"] == pytest.approx(r["nominal_step_s"] / 10)


@pytest.mark.parametrize("action", [CR, CCR])
def test_a_rotation_takes_ticks_per_action(action):
    assert tick_run("r2", [(1, 1, 0)], [[action]], per_action=7)["ticks"] == 7


def test_actions_of_one_robot_add_up():
    r = tick_run("r2", [(0, 0, 0)], [[FW], [CR], [FW]], per_action=3)
    assert r["ticks"] == 9


def test_waits_cost_nothing_under_adg_and_a_timestep_under_timed():
    plan = [[W], [W], [FW]]
    assert tick_run("r2", [(0, 0, 0)], plan)["ticks"] == 10
    assert tick_run("r2", [(0, 0, 0)], plan, dispatch="timed")["ticks"] == 30


def test_a_vertex_model_move_that_turns_costs_the_turn_and_the_drive():
    # Facing E: S turns (90 deg) then drives, S again only drives, W turns (90) and drives.
    r = tick_run("robust", [(0, 1, 0)], [[S], [S], [WEST]], per_action=5)
    assert r["ticks"] == 10 + 5 + 10
    # A 180-degree turn is one turn primitive too.
    assert tick_run("robust", [(0, 1, 0)], [[WEST]], per_action=5)["ticks"] == 10


# The ADG order ---------------------------------------------------------------------------
def test_a_follower_waits_for_its_leader():
    # rotation allows following: B enters A's cell in the timestep A leaves it, but only
    # starts once A's move is done.
    r = tick_run("rotation", [(0, 1, 0), (0, 0, 0)], [[FW, FW]])
    assert r["ticks"] == 20
    assert r["adg_wait_s"] == pytest.approx(10 * r["tick_s"])


def test_timed_dispatch_ignores_the_leader():
    r = tick_run("rotation", [(0, 1, 0), (0, 0, 0)], [[FW, FW]], dispatch="timed")
    assert r["ticks"] == 10 and r["adg_wait_s"] == 0


def test_independent_robots_move_at_once():
    r = tick_run("r2", [(0, 0, 0), (2, 0, 0)], [[FW, FW], [FW, CR]])
    assert r["ticks"] == 20


def test_a_rotation_cycle_starts_together_even_if_one_member_is_delayed():
    # Four robots round the 2x2 square at (0, 0)-(1, 1), each facing its move.
    starts = [(0, 0, 0), (0, 1, 1), (1, 1, 2), (1, 0, 3)]
    assert tick_run("rotation", starts, [[FW] * 4])["ticks"] == 10
    r = tick_run("rotation", starts, [[FW] * 4], delays=[[], [], [[0, 3]], []])
    assert r["ticks"] == 13


# Delays ----------------------------------------------------------------------------------
@pytest.mark.parametrize(("interval", "extra"), [((0, 4), 4), ((3, 7), 4), ((9, 10), 1),
                                                 ((20, 25), 0)])  # fmt: skip
def test_a_lorr_delay_postpones_by_its_length(interval, extra):
    # Two forward moves: ticks 0-19; a delay before, inside or after them.
    r = tick_run("r2", [(0, 0, 0)], [[FW], [FW]], delays=[[list(interval)]])
    assert r["ticks"] == 20 + extra


def test_a_delayed_leader_delays_its_follower():
    # r2: B may enter A's cell only after A has left it, a timestep later.
    plan = [[FW, W], [W, FW]]
    assert tick_run("r2", [(0, 1, 0), (0, 0, 0)], plan)["ticks"] == 20
    assert tick_run("r2", [(0, 1, 0), (0, 0, 0)], plan, delays=[[[2, 7]], []])["ticks"] == 25


def test_a_lorr_delay_of_an_idle_robot_costs_nothing():
    r = tick_run("r2", [(0, 0, 0), (2, 0, 0)], [[FW, W], [FW, W]], delays=[[], [[0, 15]]])
    assert r["ticks"] == 20


def test_per_action_delays_in_ticks():
    probe = RobotParams(fidelity="ticks")
    tick_s = nominal_step(probe) / probe.ticks_per_action
    d = DisturbanceParams(delay_prob=1.0, delay_min=3 * tick_s, delay_max=3 * tick_s)
    assert tick_run("r2", [(0, 0, 0)], [[FW], [FW]], disturbance=d)["ticks"] == 26


def test_a_slow_robot_takes_longer():
    d = DisturbanceParams(speed_min=0.5, speed_max=0.5)
    assert tick_run("r2", [(0, 0, 0)], [[FW], [CR]], disturbance=d)["ticks"] == 40


def test_random_stops_hold_robots():
    plan = [[FW], [CR], [CR], [FW], [CR], [CR]] * 2
    free = tick_run("r2", [(0, 0, 0)], plan)["ticks"]
    d = DisturbanceParams(stop_rate=0.2, stop_min=1.0, stop_max=1.0)
    assert free == 120 and tick_run("r2", [(0, 0, 0)], plan, disturbance=d)["ticks"] > free


# Through execute -------------------------------------------------------------------------
def scenario(fidelity: str, agents: int = 6, steps: int = 24, **disturbance: Any):
    data = {
        "map": {"generator": "warehouse:rows=1,cols=2"},
        "agents": {"count": agents},
        "run": {"steps": steps, "seeds": [0]},
        "execution": {"mode": "physics"},
        "robot": {"fidelity": fidelity},
        "disturbance": disturbance,
    }
    return parse_scenario(data, None, Path("."))


LORR = {"lorr_event": "bernoulli", "lorr_p": 0.01, "lorr_min": 1, "lorr_max": 10}


@pytest.fixture(scope="module")
def ticks_summary():
    return run_scenario(scenario("ticks", **LORR))


def test_execute_runs_ticks_with_the_planar_figures(ticks_summary):
    p = ticks_summary["first_seed"]["physical"]
    assert p["fidelity"] == "ticks" and p["goals"] > 0 and not p["incomplete"]
    assert p["sim_time_s"] == pytest.approx(p["ticks"] * p["tick_s"])
    assert all(p[key] is None for key in GEOMETRIC_FIGURES)
    assert p["goals_per_min"] == pytest.approx(60 * p["goals"] / p["sim_time_s"])


def test_delay_intervals_are_the_delay_models_over_the_run(ticks_summary):
    p = ticks_summary["first_seed"]["physical"]
    s = scenario("ticks", **LORR)
    gen = LorrDelays(s.disturbance.params(), s.agents.count, seed=0)
    gen.delayed_at(p["ticks"])  # the executor looks at every tick up to its last
    assert p["delay_intervals"] == gen.intervals()
    assert sum(map(len, p["delay_intervals"])) > 0
    assert "delay_intervals" not in ticks_summary["physical"]  # per seed only


def test_the_table_shows_what_ticks_cannot_measure_as_na(ticks_summary):
    table = format_physical(ticks_summary)
    assert "physics: ticks robots" in table
    assert "min clearance m: n/a" in table and "contacts: n/a" in table


def test_ticks_has_no_poses_or_recording(tmp_path):
    s = scenario("ticks")
    for key in ("poses", "record"):
        out = parse_scenario({**s.to_dict(), "output": {key: str(tmp_path / "x")}}, None,
                             Path("."))  # fmt: skip
        with pytest.raises(ScenarioError, match=rf"\[output\] {key}: the ticks fidelity"):
            run_seed(out, 0, keep_trace=True)


def test_the_ticks_path_imports_no_mujoco():
    code = textwrap.dedent(
        """
        import sys
        from pathlib import Path
        from sjrl.runner import run_seed
        from sjrl.scenario import parse_scenario
        s = parse_scenario({"map": {"generator": "empty:6x6"}, "agents": {"count": 3},
                            "run": {"steps": 8}, "execution": {"mode": "physics"},
                            "robot": {"fidelity": "ticks"}}, None, Path("."))
        assert run_seed(s, 0)["physical"]["fidelity"] == "ticks"
        print(sorted(m for m in sys.modules if m.split(".")[0] == "mujoco"))
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)  # fmt: skip
    assert out.stdout.strip() == "[]"


def test_nominal_step_is_the_longer_motion_primitive():
    from sjrl.physics.motion import primitive_durations

    for params in (RobotParams(), RobotParams.preset("smart")):
        assert nominal_step(params) == pytest.approx(max(primitive_durations(params).values()))


# Agreement with planar -------------------------------------------------------------------
AGREEMENT = 0.1  # relative: ticks read 4.4 % longer here, 2-6 % for r2 plans (docs/physics.md)


def test_ticks_and_planar_agree_on_executed_over_planned():
    # The same plan (the planner does not see the execution) and the same LoRR delays.
    figures = {fid: run_seed(scenario(fid, agents=4, steps=16, **LORR), 0)["physical"]
               for fid in ("ticks", "planar")}  # fmt: skip
    ticks, planar = figures["ticks"], figures["planar"]
    assert ticks["goals"] == planar["goals"]
    ratio = ticks["executed_over_planned"] / planar["executed_over_planned"]
    assert math.isclose(ratio, 1.0, rel_tol=AGREEMENT)
    # Both saw the same delays over the ticks both runs lasted.
    common = min(ticks["ticks"], int(planar["sim_time_s"] / planar["tick_s"]))

    def early(intervals: list) -> list:
        return [[iv for iv in robot if iv[0] < common] for robot in intervals]

    assert early(ticks["delay_intervals"]) == early(planar["delay_intervals"])
    assert any(early(ticks["delay_intervals"]))
