"""A nominal timestep that every model's actions can keep, so that ``timed`` dispatch
compares the models fairly: a vertex model's move may turn by 90 or 180 degrees first."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from sjrl.physics.executor import _rest_to_rest, nominal_step
from sjrl.physics.params import RobotParams
from sjrl.runner import run_seed
from sjrl.scenario import parse_scenario


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("SJRL_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


def physical(model: str, planner: str, fidelity: str, dispatch: str = "timed") -> dict:
    data = {
        "map": {"generator": "warehouse:rows=2,cols=4"},
        "agents": {"count": 16},
        "model": {"name": model},
        "planner": {"name": planner, "guidance": "expert"},
        "run": {"steps": 24, "seeds": [0]},
        "execution": {"mode": "physics", "dispatch": dispatch},
        "robot": {"fidelity": fidelity},
        "disturbance": {"level": "none"},
    }
    return run_seed(parse_scenario(data, None, Path(".")), 0)["physical"]


def test_a_vertex_timestep_budgets_a_turn_and_the_drive():
    p = RobotParams()
    action = nominal_step(p)
    drive = _rest_to_rest(p.cell, p.v_max, p.a_max, p.jerk_max)
    half_turn = _rest_to_rest(math.pi, p.yaw_rate_max, p.yaw_acc_max, p.yaw_jerk_max)
    assert nominal_step(p, rotates=True) == action
    vertex = nominal_step(p, rotates=False)
    assert vertex >= 2 * action and vertex >= drive + half_turn


def test_timed_standard_keeps_its_schedule_without_disturbances():
    # With a timestep of one action the robots that turned ran late into those that
    # followed them (hundreds of contacts in the compare quickstart).
    standard = physical("standard", "pibt", "planar")
    assert standard["contacts"] == 0 and standard["min_clearance_m"] > 0
    assert standard["executed_over_planned"] == pytest.approx(1.0, abs=1e-3)  # not late
    assert standard["nominal_step_s"] == pytest.approx(nominal_step(RobotParams(), False))
    r2 = physical("r2", "causal_pibt", "planar")
    assert r2["nominal_step_s"] == pytest.approx(nominal_step(RobotParams()))


def test_ticks_give_a_vertex_timestep_two_actions():
    ticks = physical("standard", "pibt", "ticks")
    assert ticks["nominal_step_s"] == pytest.approx(nominal_step(RobotParams(), False))
    assert ticks["executed_over_planned"] <= 1.0 + 1e-9  # a turn and a drive fit a timestep
