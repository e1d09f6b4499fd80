"""Mixed fleets: ``[robot] wheels_robots`` puts some robots on the wheels fidelity and the
rest on the planar one, two MuJoCo models stepped in lockstep (sjrl.physics.robot.MixedFleet).

Tiny runs: 4 robots (2 + 2) for 16-24 timesteps on an 18x25 generated warehouse.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import assert_one_line_error, run_cli

from sjrl.errors import ScenarioError
from sjrl.grid import generate
from sjrl.physics.params import RobotParams
from sjrl.physics.robot import Fleet, MixedFleet, grid_pose, make_fleet
from sjrl.runner import run_seed
from sjrl.scenario import parse_scenario

WAREHOUSE = "warehouse:rows=1,cols=2"  # 18x25, 320 free cells
# Figures that measure the machine, not the run.
WALL_CLOCK = ("wall_s", "realtime_factor")
GROUP_KEYS = {
    "robots", "min_clearance_m", "time_below_clearance_s", "contacts", "near_misses",
    "obstacle_contacts", "tracking_error_mean_m", "tracking_error_max_m",
}  # fmt: skip


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("SJRL_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


def scenario_data(agents: int = 4, steps: int = 16, **robot: Any) -> dict[str, Any]:
    return {
        "map": {"generator": WAREHOUSE},
        "agents": {"count": agents},
        "model": {"name": "r2"},
        "planner": {"name": "causal_pibt", "guidance": "expert"},
        "run": {"steps": steps, "seeds": [0]},
        "execution": {"mode": "physics", "dispatch": "adg"},
        "robot": {"fidelity": "planar", **robot},
        "disturbance": {"level": "none"},
    }


def toml(data: dict[str, dict[str, Any]]) -> str:
    """The few value types of these scenarios as TOML (json spells them alike)."""
    lines = []
    for table, values in data.items():
        lines.append(f"[{table}]")
        lines.extend(f"{key} = {json.dumps(value)}" for key, value in values.items())
    return "\n".join(lines) + "\n"


def physical(**kwargs: Any) -> dict[str, Any]:
    return run_seed(parse_scenario(scenario_data(**kwargs), None, Path(".")), 0)["physical"]


@pytest.fixture(scope="module")
def mixed_run() -> dict[str, Any]:
    return physical(steps=24, wheels_robots=[1, 3])


def test_mixed_fleet_executes_r2_without_robot_contacts(mixed_run):
    p = mixed_run
    assert p["incomplete"] is False
    assert p["goals"] > 0
    assert p["contacts"] == 0 and p["obstacle_contacts"] == 0
    assert p["min_clearance_m"] is not None and p["min_clearance_m"] > 0


def test_mixed_fleet_reports_each_group(mixed_run):
    groups = mixed_run["groups"]
    assert set(groups) == {"wheels", "planar"}
    assert groups["wheels"]["robots"] == 2 and groups["planar"]["robots"] == 2
    for figures in groups.values():
        assert set(figures) == GROUP_KEYS
        assert figures["contacts"] == 0
        assert 0 < figures["tracking_error_mean_m"] <= figures["tracking_error_max_m"]
        # A group's figures are those of some of the robots: never beyond the fleet's.
        assert figures["min_clearance_m"] >= mixed_run["min_clearance_m"]
        assert figures["tracking_error_max_m"] <= mixed_run["tracking_error_max_m"]
    lowest = min(g["min_clearance_m"] for g in groups.values())
    assert lowest == mixed_run["min_clearance_m"]
    assert max(g["tracking_error_max_m"] for g in groups.values()) == pytest.approx(
        mixed_run["tracking_error_max_m"]
    )


def test_no_wheels_robots_gives_todays_result():
    def figures(p: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in p.items() if k not in WALL_CLOCK}

    today = figures(physical(steps=12))
    assert "groups" not in today
    assert figures(physical(steps=12, wheels_robots=0)) == today
    assert figures(physical(steps=12, wheels_robots=[])) == today


def test_mixed_fleet_gathers_poses_in_robot_order():
    map_ = generate(WAREHOUSE)
    cells = map_.cells[[0, 5, 10, 40]]
    start = grid_pose(cells, np.array([0, 1, 2, 3]))
    params = RobotParams(wheels_robots=(2, 0))
    fleet = make_fleet(map_, start, params)
    assert isinstance(fleet, MixedFleet)
    assert fleet.wheels_ids.tolist() == [0, 2] and fleet.planar_ids.tolist() == [1, 3]
    assert fleet.wheels.params.fidelity == "wheels" and fleet.planar.params.fidelity == "planar"
    assert fleet.wheels.params.physics_dt == 0.002 and fleet.planar.params.physics_dt == 0.01
    np.testing.assert_allclose(fleet.poses()[:, :2], start[:, :2], atol=1e-6)
    # Robot 2 (wheels) and robot 3 (planar) drive forward; the others stay.
    wheels = np.zeros((4, 2))
    wheels[[2, 3]] = 10.0
    fleet.set_wheel_speeds(wheels)
    fleet.step(0.5)
    assert fleet.time == pytest.approx(0.5)
    moved = np.hypot(*(fleet.poses()[:, :2] - start[:, :2]).T)
    assert moved[2] > 0.05 and moved[3] > 0.05 and moved[0] < 0.01 and moved[1] < 0.01
    assert fleet.contact_pairs().shape[1] == 2
    assert isinstance(make_fleet(map_, start, RobotParams()), Fleet)
    every = make_fleet(map_, start, RobotParams(wheels_robots=4))
    assert isinstance(every, Fleet) and every.params.fidelity == "wheels"


@pytest.mark.parametrize(
    ("robot", "fragment"),
    [
        ({"wheels_robots": 5}, "count is 4"),
        ({"wheels_robots": [0, 4]}, "count is 4"),
        ({"wheels_robots": [1, 1]}, "twice"),
        ({"wheels_robots": -1}, "count >= 0"),
        ({"wheels_robots": "all"}, "count >= 0"),
        ({"wheels_robots": 2, "fidelity": "ticks"}, "planar"),
        ({"wheels_robots": 2, "fidelity": "wheels"}, "planar"),
    ],
)
def test_bad_wheels_robots_are_one_line_errors(capsys, tmp_path, robot, fragment):
    data = scenario_data(**robot)
    path = tmp_path / "s.toml"
    path.write_text(toml(data))
    with pytest.raises(ScenarioError, match="wheels_robots"):
        parse_scenario(data, None, Path("."))
    code, _, err = run_cli(capsys, "run", path, "--num-seeds", "1")
    assert_one_line_error(code, err, "[robot] wheels_robots", fragment)


def test_summary_carries_group_figures_over_seeds(capsys, tmp_path):
    path = tmp_path / "mixed.toml"
    path.write_text(toml(scenario_data(steps=12, wheels_robots=2)))
    out_json = tmp_path / "summary.json"
    code, out, err = run_cli(capsys, "run", path, "--num-seeds", "2", "--json", out_json)
    assert code == 0, err
    assert "wheels robots: 2 robots, min clearance (m)" in out
    assert "planar robots: 2 robots" in out
    groups = json.loads(out_json.read_text())["physical"]["groups"]
    assert groups["wheels"]["contacts"]["per_seed"] == [0, 0]
    assert len(groups["planar"]["tracking_error_mean_m"]["per_seed"]) == 2
    assert groups["planar"]["robots"]["mean"] == 2
