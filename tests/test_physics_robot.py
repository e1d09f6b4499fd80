"""The robot model, fleet assembly and robot parameters (physics/robot.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from sjrl.grid import Map  # noqa: E402
from sjrl.physics.params import RobotParams  # noqa: E402
from sjrl.physics.robot import (  # noqa: E402
    MODEL_PATH,
    Fleet,
    grid_pose,
    merge_blocked,
    wrap_angle,
)

ROOM = """
@@@@@@
@....@
@....@
@.@@.@
@....@
@@@@@@
"""


def assert_clean(data) -> None:
    counts = {mujoco.mjtWarning(k).name: data.warning[k].number for k in range(len(data.warning))}
    assert not any(counts.values()), counts
    for name in ("qpos", "qvel", "qacc"):
        assert np.isfinite(getattr(data, name)).all(), name


# Model file ------------------------------------------------------------------------------


def test_model_file_loads_and_steps_on_its_own():
    model = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    data = mujoco.MjData(model)
    assert model.nu == 2 and model.njnt == 3  # free joint + two wheel hinges
    data.ctrl[:] = [5.0, 5.0]
    mujoco.mj_step(model, data, nstep=100)
    assert_clean(data)
    assert data.qvel[0] > 0.05  # it drives forward (+x)
    types = set(model.geom_type.tolist())
    primitives = {int(mujoco.mjtGeom.mjGEOM_PLANE), int(mujoco.mjtGeom.mjGEOM_SPHERE),
                  int(mujoco.mjtGeom.mjGEOM_CYLINDER), int(mujoco.mjtGeom.mjGEOM_BOX)}  # fmt: skip
    assert types <= primitives
    # Visual geoms (group 2) never collide; collision geoms (group 3) are not drawn there.
    visual = model.geom_group == 2
    assert visual.any() and not model.geom_contype[visual].any()
    assert not model.geom_conaffinity[visual].any()


@pytest.mark.parametrize("fidelity", ["planar", "wheels"])
def test_generated_scene_loads_and_steps(fidelity):
    m = Map.from_text(ROOM)
    params = RobotParams(fidelity=fidelity)
    starts = grid_pose(np.array([[1, 1], [4, 4]]), np.array([0, 3]), params.cell)
    fleet = Fleet(m, starts, params)
    np.testing.assert_allclose(fleet.poses(), starts, atol=1e-9)
    fleet.set_wheel_speeds(np.array([[3.0, 4.0], [-2.0, 2.0]]))
    fleet.step(100 * params.physics_dt)
    assert fleet.time == pytest.approx(100 * params.physics_dt)
    assert_clean(fleet.data)
    assert fleet.warnings() == {}
    assert fleet.num_robots == 2
    assert fleet.model.nbody > 2


def test_planar_scene_has_no_ground_contacts_and_few_geoms():
    m = Map.from_text(ROOM)
    fleet = Fleet(m, grid_pose(np.array([[1, 1]]), 0), RobotParams(fidelity="planar"))
    fleet.step(0.1)
    assert fleet.data.ncon == 0
    assert fleet.model.nv == 3  # slide x, slide y, hinge yaw


# Parameters ------------------------------------------------------------------------------


def test_params_defaults_match_the_wheel_limits():
    p = RobotParams()
    assert p.yaw_rate_max == pytest.approx(2 * p.v_max / p.track)
    assert p.yaw_acc_max == pytest.approx(2 * p.a_max / p.track)
    assert p.yaw_jerk_max == pytest.approx(2 * p.jerk_max / p.track)
    assert p.physics_dt == 0.01 and RobotParams(fidelity="wheels").physics_dt == 0.002
    assert p.wheel_limit == pytest.approx(p.wheel_margin * p.v_max / p.wheel_radius)


def test_smart_preset_and_overrides():
    s = RobotParams.preset("smart")
    assert (s.v_max, s.a_max, s.yaw_rate_max, s.merge_forward) == (2.0, 0.5, 1.57, True)
    assert s.yaw_acc_max == pytest.approx(2 * 0.5 / s.track)
    w = RobotParams.preset("smart", fidelity="wheels", v_max=1.5)
    assert w.v_max == 1.5 and w.physics_dt == 0.002
    assert RobotParams.preset("default") == RobotParams()
    with pytest.raises(ValueError, match="unknown robot preset 'fast'"):
        RobotParams.preset("fast")
    with pytest.raises(ValueError, match="unknown RobotParams field 'speed'"):
        RobotParams.preset("default", speed=3)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"v_max": 0}, "v_max"),
        ({"radius": -1}, "radius"),
        ({"jerk_max": float("nan")}, "jerk_max"),
        ({"yaw_rate_max": -2.0}, "yaw_rate_max"),
        ({"fidelity": "mesh"}, "fidelity"),
        ({"control_dt": 0.015}, "control_dt"),
        ({"physics_dt": 0.0}, "physics_dt"),
        ({"track": 0.7}, "track"),
        ({"radius": 1.2, "track": 0.4}, "radius"),
        ({"wheel_margin": 0.9}, "wheel_margin"),
        ({"merge_forward": 1}, "merge_forward"),
    ],
)
def test_params_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"RobotParams.{field}"):
        RobotParams(**kwargs)


def test_geometry_follows_params():
    m = Map.from_text(ROOM)
    p = RobotParams(radius=0.35, wheel_radius=0.06, track=0.5)
    fleet = Fleet(m, grid_pose(np.array([[1, 1]]), 0), replace(p, fidelity="wheels",
                                                             physics_dt=None))  # fmt: skip
    model = fleet.model
    assert model.geom("r0/chassis_collision").size[0] == pytest.approx(0.35)
    assert model.geom("r0/left_wheel").size[0] == pytest.approx(0.06)
    assert model.body("r0/left_wheel").pos[1] == pytest.approx(0.25)
    fleet.step(0.2)
    assert fleet.data.qpos[2] == pytest.approx(0.06, abs=2e-3)  # axle height settles


# Frames and state ------------------------------------------------------------------------


def test_grid_pose_frame():
    poses = grid_pose(np.array([[2, 3], [0, 0], [1, 1], [5, 4]]), np.array([0, 1, 2, 3]), 1.5)
    np.testing.assert_allclose(poses[:, :2], [[4.5, -3.0], [0, 0], [1.5, -1.5], [6.0, -7.5]])
    np.testing.assert_allclose(poses[:, 2], [0, -math.pi / 2, math.pi, math.pi / 2])
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


@pytest.mark.parametrize("fidelity", ["planar", "wheels"])
def test_wheel_speeds_drive_forward_and_turn(fidelity):
    m = Map.from_text(ROOM)
    p = RobotParams(fidelity=fidelity)
    fleet = Fleet(m, grid_pose(np.array([[2, 1], [1, 4]]), np.array([0, 1]), p.cell), p)
    start = fleet.poses()
    # Robot 0 drives straight (East), robot 1 spins counter-clockwise in place.
    fleet.set_wheel_speeds(np.array([[8.0, 8.0], [-6.0, 6.0]]))
    fleet.step(0.5)
    pose, vel = fleet.poses(), fleet.velocities()
    assert pose[0, 0] - start[0, 0] > 0.1 and abs(pose[0, 1] - start[0, 1]) < 1e-3
    assert vel[0, 0] == pytest.approx(8.0 * p.wheel_radius, rel=0.1)
    assert abs(vel[0, 1]) < 1e-2
    assert vel[1, 1] == pytest.approx(2 * 6.0 * p.wheel_radius / p.track, rel=0.1)
    assert abs(vel[1, 0]) < 1e-2
    assert wrap_angle(pose[1, 2] - start[1, 2]) > 0.3
    assert np.hypot(*(pose[1, :2] - start[1, :2])) < 0.01


def test_wheel_speeds_are_clipped_and_shape_checked():
    m = Map.from_text(ROOM)
    p = RobotParams()
    fleet = Fleet(m, grid_pose(np.array([[2, 1]]), 0), p)
    fleet.set_wheel_speeds(np.array([[1e3, 1e3]]))
    fleet.step(1.0)
    assert fleet.velocities()[0, 0] <= p.wheel_limit * p.wheel_radius + 1e-6
    with pytest.raises(ValueError, match="shape"):
        fleet.set_wheel_speeds(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="multiple of physics_dt"):
        fleet.step(0.015)


def test_reset_returns_to_start():
    m = Map.from_text(ROOM)
    starts = grid_pose(np.array([[1, 2]]), 3)
    fleet = Fleet(m, starts, RobotParams())
    fleet.set_wheel_speeds(np.array([[5.0, 7.0]]))
    fleet.step(0.4)
    fleet.reset()
    assert fleet.time == 0.0
    np.testing.assert_allclose(fleet.poses(), starts, atol=1e-12)
    fleet.step(0.2)
    np.testing.assert_allclose(fleet.poses(), starts, atol=1e-9)


# Contacts --------------------------------------------------------------------------------


@pytest.mark.parametrize("fidelity", ["planar", "wheels"])
def test_robots_driven_into_each_other_register(fidelity):
    m = Map.from_text(".....\n.....")
    p = RobotParams(fidelity=fidelity)
    starts = grid_pose(np.array([[0, 1], [0, 3], [1, 0]]), np.array([0, 2, 0]), p.cell)
    fleet = Fleet(m, starts, p)
    assert fleet.robot_contacts().shape == (0, 2)
    fleet.set_wheel_speeds(np.array([[10.0, 10.0], [10.0, 10.0], [0.0, 0.0]]))
    for _ in range(100):
        fleet.step(p.control_dt)
        if len(fleet.robot_contacts()):
            break
    np.testing.assert_array_equal(fleet.robot_contacts(), [[0, 1]])
    assert fleet.obstacle_contacts().size == 0
    gap = fleet.poses()[1, 0] - fleet.poses()[0, 0]
    assert gap < 2 * p.radius + 1e-3


def test_robot_driven_into_a_shelf_registers_an_obstacle_contact():
    m = Map.from_text(ROOM)
    p = RobotParams()
    # Robot 0 faces the shelf at (3, 2) from (2, 2) ... robot 1 faces the outer wall.
    starts = grid_pose(np.array([[2, 2], [1, 4]]), np.array([1, 0]), p.cell)
    fleet = Fleet(m, starts, p)
    fleet.set_wheel_speeds(np.full((2, 2), 8.0))
    fleet.step(1.5)
    np.testing.assert_array_equal(fleet.obstacle_contacts(), [0, 1])
    assert fleet.robot_contacts().shape == (0, 2)
    # The shelf stops it: its front stays near the cell border (y = -2.5).
    assert fleet.poses()[0, 1] - p.radius > -2.5 - 0.01


def test_map_border_is_walled():
    m = Map.from_text("...\n...")
    p = RobotParams()
    fleet = Fleet(m, grid_pose(np.array([[0, 2]]), 0), p)
    fleet.set_wheel_speeds(np.full((1, 2), 10.0))
    fleet.step(1.5)
    assert fleet.poses()[0, 0] + p.radius < 2.5 + 0.01
    np.testing.assert_array_equal(fleet.obstacle_contacts(), [0])


# Obstacles -------------------------------------------------------------------------------


def _coverage(boxes: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    count = np.zeros(shape, dtype=np.int64)
    for r0, c0, r1, c1 in boxes:
        count[r0 : r1 + 1, c0 : c1 + 1] += 1
    return count


@pytest.mark.parametrize("seed", range(5))
def test_merge_blocked_covers_exactly_the_blocked_cells(seed):
    rng = np.random.default_rng(seed)
    blocked = rng.random((13, 17)) < 0.4
    blocked[3:7, 2:9] = True  # a solid block should become few boxes
    boxes = merge_blocked(blocked)
    np.testing.assert_array_equal(_coverage(boxes, blocked.shape), blocked.astype(np.int64))
    assert (boxes[:, 2] >= boxes[:, 0]).all() and (boxes[:, 3] >= boxes[:, 1]).all()


def test_merge_blocked_keeps_the_geom_count_low():
    from sjrl.grid import warehouse

    m = warehouse()  # warehouse_small, cell for cell
    boxes = merge_blocked(m.blocked)
    assert int(m.blocked.sum()) > 400
    assert len(boxes) < m.blocked.sum() / 4
    np.testing.assert_array_equal(_coverage(boxes, m.blocked.shape), m.blocked.astype(np.int64))


def test_obstacle_geoms_in_the_model_match_the_blocked_cells():
    m = Map.from_text(ROOM)
    p = RobotParams(cell=1.5, radius=0.4, track=0.5)
    fleet = Fleet(m, grid_pose(np.array([[1, 1]]), 0, p.cell), p)
    model = fleet.model
    covered = np.zeros(m.blocked.shape, dtype=np.int64)
    rows = np.arange(m.height)
    cols = np.arange(m.width)
    for g in range(model.ngeom):
        if not model.geom(g).name.startswith("obstacle"):
            continue
        x, y, _ = model.geom_pos[g] + model.body_pos[model.geom_bodyid[g]]
        hx, hy, _ = model.geom_size[g]
        in_c = np.abs(cols * p.cell - x) < hx
        in_r = np.abs(-rows * p.cell - y) < hy
        covered += np.outer(in_r, in_c)
    np.testing.assert_array_equal(covered, m.blocked.astype(np.int64))
    assert fleet.geom_obstacle.sum() == len(fleet.obstacle_boxes) + 4  # + boundary walls
    robot_geoms = np.flatnonzero(fleet.geom_robot == 0)
    assert model.geom("r0/chassis_collision").id in robot_geoms
