"""Motion profiles, the vectorised reference and the tracking controller (physics/motion.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("ruckig")

from sjrl.grid import Map  # noqa: E402
from sjrl.physics.motion import (  # noqa: E402
    FORWARD,
    IDLE,
    ROTATE,
    MotionError,
    Primitives,
    Tracker,
    TrackerGains,
    forward_profile,
    primitive_durations,
    reached,
    rotate_profile,
)
from sjrl.physics.params import RobotParams  # noqa: E402
from sjrl.physics.robot import Fleet, grid_pose, wrap_angle  # noqa: E402

EPS = 1e-6
ROOM = """
......
......
......
"""


# Profiles --------------------------------------------------------------------------------


@pytest.mark.parametrize("preset", ["default", "smart"])
def test_profiles_respect_limits(preset):
    p = RobotParams.preset(preset)
    for prof, v, a in (
        (forward_profile(p.cell, p), p.v_max, p.a_max),
        (forward_profile(5 * p.cell, p), p.v_max, p.a_max),
        (rotate_profile(math.pi / 2, p), p.yaw_rate_max, p.yaw_acc_max),
        (rotate_profile(-math.pi / 2, p), p.yaw_rate_max, p.yaw_acc_max),
    ):
        assert prof.duration > 0
        assert np.abs(prof.vel).max() <= v + EPS
        assert np.abs(prof.acc).max() <= a + EPS
        pos, vel = prof.at(np.array([0.0, prof.duration]))
        np.testing.assert_allclose(pos, [0.0, prof.target], atol=1e-9)
        np.testing.assert_allclose(vel, [0.0, 0.0], atol=1e-9)
        # Numerical acceleration from the samples stays within the limit too.
        assert np.abs(np.diff(prof.vel) / prof.dt).max() <= a * (1 + 1e-3)


def test_rotation_carries_the_sign_and_time_is_symmetric():
    p = RobotParams()
    ccw, cw = rotate_profile(math.pi / 2, p), rotate_profile(-math.pi / 2, p)
    assert ccw.duration == pytest.approx(cw.duration)
    assert ccw.target == pytest.approx(math.pi / 2) and cw.target == pytest.approx(-math.pi / 2)
    assert (ccw.vel >= -EPS).all() and (cw.vel <= EPS).all()


def test_zero_length_motions_take_no_time():
    p = RobotParams()
    for prof in (forward_profile(0.0, p), rotate_profile(0.0, p)):
        assert prof.duration == 0.0
        pos, vel = prof.at(np.array([-1.0, 0.0, 2.0]))
        np.testing.assert_array_equal(pos, 0.0)
        np.testing.assert_array_equal(vel, 0.0)


def test_profile_at_is_vectorised_and_clamped():
    p = RobotParams()
    prof = forward_profile(1.0, p)
    t = np.linspace(-1.0, prof.duration + 1.0, 101).reshape(1, 101)
    pos, vel = prof.at(t)
    assert pos.shape == vel.shape == (1, 101)
    assert pos[0, 0] == 0.0 and pos[0, -1] == pytest.approx(1.0)
    assert vel[0, 0] == 0.0 and vel[0, -1] == 0.0
    assert (np.diff(pos[0]) >= -1e-12).all()
    # Half way in time of a symmetric rest-to-rest profile is half way in distance.
    assert prof.at(prof.duration / 2)[0] == pytest.approx(0.5, abs=1e-6)
    assert prof.time_at(0.5) == pytest.approx(prof.duration / 2, abs=1e-3)


def test_profiles_are_memoised():
    p = RobotParams()
    assert forward_profile(1.0, p) is forward_profile(1.0 + 1e-12, p)
    assert rotate_profile(math.pi / 2, p) is rotate_profile(math.pi / 2, RobotParams(cell=2.0))


def test_ruckig_failures_raise_motion_error():
    p = RobotParams()
    with pytest.raises(MotionError, match="ruckig cannot time forward_profile"):
        forward_profile(1.0, p, v1=2 * p.v_max)  # end speed above the limit
    smart = RobotParams.preset("smart")
    with pytest.raises(MotionError, match=r"forward_profile\(distance=1, v0=0, v1=1\.5\)"):
        forward_profile(1.0, smart, v1=1.5)  # cannot reach 1.5 m/s within 1 m at 0.5 m/s^2
    with pytest.raises(MotionError):
        forward_profile(0.1, p, v0=1.0)  # cannot stop within 0.1 m without reversing
    with pytest.raises(ValueError, match="distance"):
        forward_profile(-1.0, p)
    with pytest.raises(ValueError, match="angle"):
        rotate_profile(float("nan"), p)


@pytest.mark.parametrize("preset", ["default", "smart"])
def test_merged_forward_is_faster_than_separate_stops(preset):
    p = RobotParams.preset(preset)
    one = forward_profile(p.cell, p)
    merged = forward_profile(3 * p.cell, p)
    assert merged.duration < 3 * one.duration
    # Chained one-cell profiles entered and left at a cruise speed are faster as well.
    cruise = 0.8 * p.v_max if preset == "default" else 0.8
    chain = [
        forward_profile(p.cell, p, v1=cruise),
        forward_profile(p.cell, p, v0=cruise, v1=cruise),
        forward_profile(p.cell, p, v0=cruise),
    ]
    assert sum(c.duration for c in chain) < 3 * one.duration
    assert chain[0].at(chain[0].duration)[1] == pytest.approx(cruise)
    assert all((c.vel >= -EPS).all() and c.vel.max() <= p.v_max + EPS for c in chain)
    # The merged drive passes the cell borders in order.
    times = merged.time_at(np.array([1.0, 2.0, 3.0]) * p.cell)
    assert (np.diff(times) > 0).all() and times[-1] == pytest.approx(merged.duration)


def test_primitive_durations():
    d = primitive_durations(RobotParams())
    assert d["forward"] == pytest.approx(forward_profile(1.0, RobotParams()).duration)
    assert 0 < d["rotate"] < d["forward"]


# Reference -------------------------------------------------------------------------------


def test_reference_is_evaluated_for_every_robot_at_once():
    p = RobotParams()
    poses = grid_pose(np.array([[0, 0], [1, 1], [2, 2]]), np.array([0, 1, 2]), p.cell)
    prims = Primitives(p, poses)
    ref, v, w, finished = prims.reference(0.0)
    np.testing.assert_allclose(ref, poses)
    assert finished.all() and not v.any() and not w.any()

    prims.start(np.array([0, 1]), np.array([FORWARD, ROTATE]), poses[:2],
                np.array([p.cell, -math.pi / 2]), 1.0)  # fmt: skip
    fwd, rot = forward_profile(p.cell, p), rotate_profile(-math.pi / 2, p)
    t = 1.0 + 0.5 * rot.duration
    ref, v, w, finished = prims.reference(t)
    s, sv = fwd.at(t - 1.0)
    a, av = rot.at(t - 1.0)
    np.testing.assert_allclose(ref[0], [poses[0, 0] + s, poses[0, 1], 0.0], atol=1e-9)
    np.testing.assert_allclose([v[0], w[0]], [sv, 0.0], atol=1e-9)
    np.testing.assert_allclose(ref[1], [poses[1, 0], poses[1, 1], wrap_angle(-math.pi / 2 + a)],
                               atol=1e-9)  # fmt: skip
    np.testing.assert_allclose([v[1], w[1]], [0.0, av], atol=1e-9)
    np.testing.assert_array_equal(finished, [False, False, True])
    np.testing.assert_allclose(prims.target_pose[0], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(prims.target_pose[1], [1.0, -1.0, math.pi])

    ref, v, w, finished = prims.reference(1.0 + fwd.duration)
    assert finished.all() and not v.any() and not w.any()
    np.testing.assert_allclose(ref, prims.target_pose, atol=1e-9)
    np.testing.assert_allclose(prims.end_time()[:2], [1.0 + fwd.duration, 1.0 + rot.duration])
    # Per-robot clocks give the same references as one clock each.
    clocks = np.array([1.2, 1.7, 0.0])
    ref_n, v_n, w_n, fin_n = prims.reference(clocks)
    for i, c in enumerate(clocks):
        ref_i, v_i, w_i, fin_i = prims.reference(c)
        np.testing.assert_allclose(ref_n[i], ref_i[i])
        assert (v_n[i], w_n[i], fin_n[i]) == (v_i[i], w_i[i], fin_i[i])
    prims.hold(0, ref[:1], 5.0)
    assert prims.kind[0] == IDLE and prims.duration[0] == 0.0


def test_reference_bank_reuses_rows():
    p = RobotParams()
    prims = Primitives(p, np.zeros((4, 3)))
    prims.start(np.arange(4), FORWARD, np.zeros((4, 3)), 1.0, 0.0)
    prims.start(np.arange(4), np.array([FORWARD, ROTATE, ROTATE, FORWARD]), np.zeros((4, 3)),
                np.array([1.0, math.pi / 2, math.pi / 2, 2.0]), 0.0)  # fmt: skip
    assert len(prims.profiles) == 4  # idle, forward 1, rotate +90, forward 2
    assert prims.profile[1] == prims.profile[2]


# Tracking --------------------------------------------------------------------------------


def test_tracker_corrects_errors_and_respects_the_wheel_limit():
    p = RobotParams()
    tracker = Tracker(p)
    pose = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    ref = np.array([[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.2], [5.0, 0.0, 3.0]])
    v, w = tracker.commands(pose, ref, np.array([0.0, 1.0, 0.0, 0.0]), np.zeros(4))
    assert v[0] > 0 and w[0] == 0  # behind the reference: speed up
    assert w[1] > 0  # reference to the left while moving: turn left
    assert w[2] > 0 and v[2] == 0  # heading error at rest: rotate in place
    wheels = tracker.wheel_speeds(pose, ref, np.array([0.0, 1.0, 0.0, 0.0]), np.zeros(4))
    assert np.abs(wheels).max() <= p.wheel_limit + 1e-9
    # Saturation keeps the ratio of the wheel speeds (the curvature).
    raw_v, raw_w = v[3], w[3]
    raw = np.array([raw_v - raw_w * p.track / 2, raw_v + raw_w * p.track / 2]) / p.wheel_radius
    np.testing.assert_allclose(wheels[3] / np.abs(wheels[3]).max(), raw / np.abs(raw).max())
    with pytest.raises(ValueError, match="TrackerGains.k_x"):
        TrackerGains(k_x=-1.0)


def test_reached_uses_both_tolerances():
    p = RobotParams(pos_tol=0.05, yaw_tol=0.05)
    target = np.array([[1.0, 0.0, math.pi]] * 4)
    pose = np.array([[1.03, 0.03, -math.pi + 0.04], [1.06, 0, math.pi], [1, 0, 3.0], target[0]])
    np.testing.assert_array_equal(reached(pose, target, p), [True, False, False, True])


def run_primitive(fleet, prims, tracker, robot, kind, amount, start_pose, v0=0.0, v1=0.0):
    """Closed loop until robot's primitive is finished in time and within tolerance;
    returns the physical time it took."""
    params = fleet.params
    t0 = fleet.time
    prims.start(robot, kind, start_pose, amount, t0, v0, v1)
    limit = 3 * prims.duration[robot] + 1.0
    while True:
        pose = fleet.poses()
        ref, ref_v, ref_w, finished = prims.reference(fleet.time)
        if finished[robot] and reached(pose, prims.target_pose, params)[robot]:
            return fleet.time - t0
        assert fleet.time - t0 < limit, f"{kind.name} {amount} did not complete"
        fleet.set_wheel_speeds(tracker.wheel_speeds(pose, ref, ref_v, ref_w))
        fleet.step(params.control_dt)


@pytest.mark.parametrize("fidelity", ["planar", "wheels"])
@pytest.mark.parametrize("preset", ["default", "smart"])
def test_closed_loop_forward_cr_ccr_within_tolerance(fidelity, preset):
    m = Map.from_text(ROOM)
    p = RobotParams.preset(preset, fidelity=fidelity)
    start = grid_pose(np.array([[1, 1]]), np.array([0]), p.cell)
    fleet = Fleet(m, start, p)
    prims, tracker = Primitives(p, start), Tracker(p)
    nominal = start.copy()
    # FW to (1, 2), CR to face South, CCR back to East: grid orientations 0 -> 1 -> 0.
    plan = [(FORWARD, p.cell, (1, 2), 0), (ROTATE, -math.pi / 2, (1, 2), 1),
            (ROTATE, math.pi / 2, (1, 2), 0)]  # fmt: skip
    for kind, amount, cell, o in plan:
        took = run_primitive(fleet, prims, tracker, 0, kind, amount, nominal)
        expected = grid_pose(np.array([cell]), np.array([o]), p.cell)
        assert reached(fleet.poses(), expected, p)[0]
        assert took <= 1.5 * prims.duration[0], (kind.name, took, prims.duration[0])
        nominal = expected
    assert fleet.warnings() == {}
    assert fleet.robot_contacts().shape == (0, 2) and fleet.obstacle_contacts().size == 0


def test_closed_loop_merged_drive_beats_three_stops():
    m = Map.from_text(ROOM)
    p = RobotParams()
    start = grid_pose(np.array([[0, 0], [2, 0]]), np.array([0, 0]), p.cell)
    fleet = Fleet(m, start, p)
    prims, tracker = Primitives(p, start), Tracker(p)
    merged = run_primitive(fleet, prims, tracker, 0, FORWARD, 3 * p.cell, start[:1])
    separate = 0.0
    nominal = start[1:]
    for _ in range(3):
        separate += run_primitive(fleet, prims, tracker, 1, FORWARD, p.cell, nominal)
        nominal = prims.target_pose[1:].copy()
    np.testing.assert_allclose(fleet.poses()[:, 0], [3 * p.cell, 3 * p.cell], atol=p.pos_tol)
    assert merged < 0.75 * separate
