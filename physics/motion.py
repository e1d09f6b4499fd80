"""Motion primitives timed with ruckig, a vectorised reference and the tracking controller.

Every discrete action becomes a primitive: forward ``k`` cells (one profile, optionally
entered and left at a cruise speed) or rotate by an angle (+-90 deg). Profiles are 1-DOF,
jerk-limited and time-optimal (ruckig, position interface), sampled once and memoised:
identical primitives recur millions of times in a lifelong run. :class:`Primitives` keeps
one primitive per robot in arrays of shape ``[N]`` and evaluates all references in one
numpy pass; :class:`Tracker` turns reference and measured pose into wheel speeds
(Kanayama-style feed-forward plus feedback); :func:`reached` is the completion test.

The per-robot arithmetic of references, tracking and completion lives in compiled kernels
(numba) that loop over the robots once per control tick: :meth:`Primitives.reference`,
:meth:`Tracker.wheel_speeds` and :func:`track` (both at once, what the executor calls)
use the same scalar functions, which repeat numpy's operations in numpy's order, so every
way gives the same bits.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import ruckig
from numba import njit

from sjrl.physics.params import RobotParams
from sjrl.physics.robot import Poses, WheelSpeeds, clip, wrap, wrap_angle

PROFILE_SAMPLE_DT = 0.002
"""Largest spacing (s) of profile samples; linear interpolation between them is exact to
about a_max * dt^2 / 8 (0.5 um at 1 m/s^2)."""

_ROUND = 9  # decimals of the memo key: primitives that agree to 1e-9 share one profile


class MotionError(RuntimeError):
    """A motion profile that ruckig cannot compute; the message names the primitive."""


class Kind(IntEnum):
    """What a robot is doing: hold its pose, drive forward, rotate in place."""

    IDLE = 0
    FORWARD = 1
    ROTATE = 2


IDLE, FORWARD, ROTATE = Kind.IDLE, Kind.FORWARD, Kind.ROTATE
_IDLE, _FORWARD, _ROTATE = int(IDLE), int(FORWARD), int(ROTATE)  # plain ints compare faster


def _is_scalar(x) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) or np.ndim(x) == 0


# Profiles ------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Profile:
    """A 1-DOF motion sampled on ``[0, duration]``.

    ``pos``, ``vel``, ``acc`` are ``[S]`` samples at ``t_k = k * dt`` (``dt = duration /
    (S - 1)``; one sample and ``dt = 0`` for a zero-length motion). ``target`` is the end
    position, ``v0`` / ``v1`` the start / end speeds.
    """

    duration: float
    target: float
    v0: float
    v1: float
    dt: float
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray

    def at(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity at times ``t`` (any shape), clamped to ``[0, duration]``:
        before the start the start state, after the end the end state (end speed v1)."""
        t = np.asarray(t, dtype=np.float64)
        if self.dt == 0.0:
            return np.full(t.shape, self.pos[0]), np.full(t.shape, self.vel[0])
        k = np.clip(t, 0.0, self.duration) / self.dt
        i0 = np.minimum(k.astype(np.int64), self.pos.size - 2)
        f = k - i0
        pos = self.pos[i0] + f * (self.pos[i0 + 1] - self.pos[i0])
        vel = self.vel[i0] + f * (self.vel[i0 + 1] - self.vel[i0])
        return pos, vel

    def time_at(self, position: np.ndarray | float) -> np.ndarray:
        """First time at which the motion reaches ``position`` (monotone profiles, such as
        every forward profile): e.g. when a merged k-cell drive passes cell j."""
        if self.dt == 0.0:
            return np.zeros(np.shape(position))
        times = np.linspace(0.0, self.duration, self.pos.size)
        if self.target >= self.pos[0]:
            return np.interp(position, self.pos, times)
        return np.interp(-np.asarray(position), -self.pos, times)

    @property
    def peak_speed(self) -> float:
        return float(np.max(np.abs(self.vel)))


def _solve(
    what: str, target: float, v0: float, v1: float, v_max: float, a_max: float, j_max: float,
    forward_only: bool,
) -> Profile:  # fmt: skip
    """The time-optimal profile from (0, v0, 0) to (target, v1, 0); MotionError on failure."""
    inp = ruckig.InputParameter(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [v0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [target], [v1], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v_max], [a_max], [j_max]
    if forward_only:
        # A robot driving forward never backs up: where the end speed cannot be reached
        # within the distance, ruckig fails instead of planning a run-up in reverse.
        inp.min_velocity = [0.0]
    traj = ruckig.Trajectory(1)
    try:
        result = ruckig.Ruckig(1).calculate(inp, traj)
    except ruckig.RuckigError as err:
        detail = str(err).strip().splitlines()[0]
        raise MotionError(f"ruckig cannot time {what}: {detail}") from None
    if result != ruckig.Result.Working:
        raise MotionError(f"ruckig cannot time {what}: result {result.name}")
    duration = float(traj.duration)
    samples = 1 if duration == 0.0 else max(2, math.ceil(duration / PROFILE_SAMPLE_DT) + 1)
    times = np.linspace(0.0, duration, samples)
    states = np.array([[s[0] for s in traj.at_time(float(t))] for t in times])
    pos, vel, acc = (np.ascontiguousarray(states[:, k]) for k in range(3))
    pos[-1], vel[-1], acc[-1] = target, v1, 0.0  # exact end state, free of rounding
    for a in (pos, vel, acc):
        a.setflags(write=False)
    dt = duration / (samples - 1) if samples > 1 else 0.0
    return Profile(duration, float(target), float(v0), float(v1), dt, pos, vel, acc)


@functools.lru_cache(maxsize=4096)
def _forward_cached(distance: float, v0: float, v1: float, v: float, a: float, j: float):
    what = f"forward_profile(distance={distance:g}, v0={v0:g}, v1={v1:g})"
    return _solve(what, distance, v0, v1, v, a, j, forward_only=True)


@functools.lru_cache(maxsize=4096)
def _rotate_cached(angle: float, w: float, a: float, j: float):
    return _solve(f"rotate_profile(angle={angle:g})", angle, 0.0, 0.0, w, a, j, False)


def forward_profile(
    distance: float, params: RobotParams, v0: float = 0.0, v1: float = 0.0
) -> Profile:
    """Drive ``distance`` metres (>= 0) along the heading, from speed v0 to speed v1.

    Time-optimal under v_max, a_max and jerk_max, never reversing. ``distance = k * cell``
    with v0 = v1 = 0 drives k cells as one merged motion; non-zero v0 / v1 chain profiles
    without stopping in between. MotionError where no forward-only profile exists (v1 too
    high to reach within the distance, v0 too high to stop, a speed above v_max). Zero
    distance at rest has duration 0. Memoised on the arguments rounded to 1e-9.
    """
    for name, value in (("distance", distance), ("v0", v0), ("v1", v1)):
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"forward_profile: {name} must be finite and >= 0, got {value!r}")
    key = (round(distance, _ROUND), round(v0, _ROUND), round(v1, _ROUND))
    return _forward_cached(*key, params.v_max, params.a_max, params.jerk_max)


def rotate_profile(angle: float, params: RobotParams) -> Profile:
    """Rotate in place by ``angle`` radians (counter-clockwise positive), from rest to rest.

    Time-optimal under yaw_rate_max, yaw_acc_max and yaw_jerk_max; positions and speeds of
    the profile carry the sign of ``angle``. Zero angle has duration 0. Memoised.
    """
    if not math.isfinite(angle):
        raise ValueError(f"rotate_profile: angle must be finite, got {angle!r}")
    return _rotate_cached(
        round(angle, _ROUND), params.yaw_rate_max, params.yaw_acc_max, params.yaw_jerk_max
    )


def primitive_durations(params: RobotParams) -> dict[str, float]:
    """Durations (s) of forward one cell and rotate 90 deg: the nominal timestep costs."""
    return {
        "forward": forward_profile(params.cell, params).duration,
        "rotate": rotate_profile(math.pi / 2, params).duration,
    }


# Vectorised reference ------------------------------------------------------------------


class Primitives:
    """One primitive per robot, all evaluated at once.

    State arrays of shape ``[N]``: ``kind`` (:class:`Kind`), ``start_time``, ``profile``
    (row of the profile bank), and ``[N, 3]``: ``start_pose``, ``target_pose``. The bank
    stacks the samples of every profile in use (``[P, S]``, rows padded with their end
    state), so that :meth:`reference` is a handful of fancy-indexing operations whatever
    mix of primitives the robots execute. Row 0 is the zero profile (IDLE).

    Args:
        params: robot settings (limits, cell).
        poses: ``[N, 3]`` poses that the robots hold until their first primitive.
    """

    def __init__(self, params: RobotParams, poses: Poses):
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != 3:
            raise ValueError(f"poses must have shape [N, 3], got {poses.shape}")
        n = poses.shape[0]
        self.params = params
        self.num_robots = n
        self.kind = np.full(n, IDLE, dtype=np.int8)
        self.start_pose = poses.copy()
        self.target_pose = poses.copy()
        self.start_time = np.zeros(n)
        self.profile = np.zeros(n, dtype=np.int64)
        self.profiles: list[Profile] = []
        self._rows: dict[tuple[int, float, float, float], int] = {}
        self._pos = np.zeros((0, 2))
        self._vel = np.zeros((0, 2))
        self._dt = np.zeros(0)
        self._dur = np.zeros(0)
        self._add_row((int(IDLE), 0.0, 0.0, 0.0), forward_profile(0.0, params))

    # Bank ------------------------------------------------------------------------------
    def _add_row(self, key: tuple[int, float, float, float], prof: Profile) -> int:
        width = max(self._pos.shape[1], prof.pos.size, 2)
        if width > self._pos.shape[1]:
            pad = ((0, 0), (0, width - self._pos.shape[1]))
            self._pos = np.pad(self._pos, pad, mode="edge")
            self._vel = np.pad(self._vel, pad, mode="edge")
        row_pos = np.full(width, prof.pos[-1])
        row_vel = np.full(width, prof.vel[-1])
        row_pos[: prof.pos.size] = prof.pos
        row_vel[: prof.vel.size] = prof.vel
        self._pos = np.vstack([self._pos, row_pos])
        self._vel = np.vstack([self._vel, row_vel])
        # A zero-length profile gets dt = 1 so that indexing needs no special case.
        self._dt = np.append(self._dt, prof.dt if prof.dt > 0 else 1.0)
        self._dur = np.append(self._dur, prof.duration)
        self.profiles.append(prof)
        self._rows[key] = len(self.profiles) - 1
        return self._rows[key]

    def _row(self, kind: int, amount: float, v0: float, v1: float) -> int:
        key = (kind, round(amount, _ROUND), round(v0, _ROUND), round(v1, _ROUND))
        row = self._rows.get(key)
        if row is not None:
            return row
        if kind == FORWARD:
            prof = forward_profile(amount, self.params, v0, v1)
        elif kind == ROTATE:
            prof = rotate_profile(amount, self.params)
        else:
            prof = self.profiles[0]
        return self._add_row(key, prof)

    # Commands --------------------------------------------------------------------------
    def start(
        self,
        robots: np.ndarray | int,
        kind: np.ndarray | int,
        start_pose: Poses,
        amount: np.ndarray | float,
        t: np.ndarray | float,
        v0: np.ndarray | float = 0.0,
        v1: np.ndarray | float = 0.0,
    ) -> None:
        """Start primitives for ``robots`` ``[M]`` at times ``t``.

        ``kind``: FORWARD (``amount`` = distance in metres, >= 0; ``v0`` / ``v1`` = entry
        and exit speeds of a chained drive), ROTATE (``amount`` = angle in radians, CCW
        positive) or IDLE (hold ``start_pose``). ``start_pose`` ``[M, 3]`` is where the
        primitive begins — pass the nominal grid pose (:func:`sjrl.physics.robot.grid_pose`),
        not the measured one, so that tracking errors never accumulate. Start a follow-on
        primitive at its predecessor's :meth:`end_time`, not at the current clock, so that
        the reference stays continuous.
        """
        if _is_scalar(robots) and _is_scalar(kind) and _is_scalar(amount):
            self._start_one(int(robots), int(kind), start_pose, float(amount), t, v0, v1)
            return
        robots = np.atleast_1d(np.asarray(robots, dtype=np.int64))
        m = robots.size
        kind = np.broadcast_to(np.asarray(kind, dtype=np.int64), (m,))
        start_pose = np.asarray(start_pose, dtype=np.float64).reshape(m, 3)
        amount = np.broadcast_to(np.asarray(amount, dtype=np.float64), (m,))
        keys = np.stack(
            [kind, amount, np.broadcast_to(v0, (m,)), np.broadcast_to(v1, (m,))], axis=1
        ).astype(np.float64)
        keys[kind != FORWARD, 2:] = 0.0
        keys[kind == IDLE, 1] = 0.0
        unique, inverse = np.unique(keys, axis=0, return_inverse=True)
        # Python floats, as the one-robot path passes them: the same memo keys either way.
        rows = np.array([self._row(int(k), float(a), float(b), float(c))
                         for k, a, b, c in unique], dtype=np.int64)  # fmt: skip
        self.kind[robots] = kind
        self.start_pose[robots] = start_pose
        self.start_time[robots] = np.broadcast_to(np.asarray(t, dtype=np.float64), (m,))
        self.profile[robots] = rows[inverse.ravel()]
        target = start_pose.copy()
        fwd = kind == FORWARD
        target[fwd, 0] += amount[fwd] * np.cos(start_pose[fwd, 2])
        target[fwd, 1] += amount[fwd] * np.sin(start_pose[fwd, 2])
        rot = kind == ROTATE
        target[rot, 2] = wrap_angle(start_pose[rot, 2] + amount[rot])
        self.target_pose[robots] = target

    def _start_one(self, robot, kind, start_pose, amount, t, v0, v1) -> None:
        """``start`` for one robot: the executor's common case, in scalar arithmetic (the
        same operations as numpy's, so the same bits)."""
        if kind != _FORWARD:
            v0 = v1 = 0.0
        if kind == _IDLE:
            amount = 0.0
        if isinstance(start_pose, tuple):
            x, y, yaw = start_pose
        else:
            x, y, yaw = np.asarray(start_pose, dtype=np.float64).reshape(3).tolist()
        self.kind[robot] = kind
        self.start_pose[robot] = (x, y, yaw)
        self.start_time[robot] = t
        self.profile[robot] = self._row(kind, amount, float(v0), float(v1))
        if kind == _FORWARD:
            x += amount * math.cos(yaw)
            y += amount * math.sin(yaw)
        elif kind == _ROTATE:
            yaw = math.pi - (math.pi - (yaw + amount)) % (2 * math.pi)  # wrap_angle
        self.target_pose[robot] = (x, y, yaw)

    def hold(self, robots: np.ndarray | int, pose: Poses, t: np.ndarray | float = 0.0) -> None:
        """Make ``robots`` IDLE, holding ``pose`` ``[M, 3]``."""
        self.start(robots, IDLE, pose, 0.0, t)

    # Queries ---------------------------------------------------------------------------
    @property
    def duration(self) -> np.ndarray:
        """``[N]`` profile duration of each robot's primitive (0 for IDLE)."""
        return self._dur[self.profile]

    def end_time(self) -> np.ndarray:
        """``[N]`` time at which each robot's profile ends."""
        return self.start_time + self._dur[self.profile]

    def reference(self, t: float | np.ndarray) -> tuple[Poses, np.ndarray, np.ndarray, np.ndarray]:
        """The references at time ``t`` (one clock, or ``[N]`` per-robot clocks):
        ``ref_pose [N, 3]``, ``ref_v [N]`` (m/s), ``ref_w [N]`` (rad/s) and
        ``finished_in_time [N]`` (the profile has run out).

        After its profile has run out a robot holds its target at zero speed.
        """
        clocks = np.broadcast_to(np.asarray(t, dtype=np.float64), (self.num_robots,))
        n = self.num_robots
        ref, ref_v, ref_w = np.empty((n, 3)), np.empty(n), np.empty(n)
        finished = np.empty(n, dtype=np.bool_)
        _references(clocks, *self.arrays(), ref, ref_v, ref_w, finished)
        return ref, ref_v, ref_w, finished

    def arrays(self) -> tuple[np.ndarray, ...]:
        """The state and the bank as the kernels take them: ``kind``, ``start_pose``,
        ``start_time``, ``profile`` and the bank's positions, speeds, sample spacings and
        durations."""
        return (self.kind, self.start_pose, self.start_time, self.profile, self._pos,
                self._vel, self._dt, self._dur)  # fmt: skip

    def completed(self, t: np.ndarray, pose: Poses, among: np.ndarray) -> np.ndarray:
        """``[N]`` bool: robots of ``among`` whose profile has run out by their clock
        ``t [N]`` (within 1e-9 s) and that have :func:`reached` their target."""
        done = np.empty(self.num_robots, dtype=np.bool_)
        p = self.params
        _completed(np.asarray(t, dtype=np.float64), np.ascontiguousarray(pose), among,
                   self.start_time, self.profile, self._dur, self.target_pose, p.pos_tol,
                   p.yaw_tol, done)  # fmt: skip
        return done


@njit(cache=True)
def _reference(
    i: int, t: float, kind: np.ndarray, start_pose: np.ndarray, start_time: np.ndarray,
    profile: np.ndarray, bank_pos: np.ndarray, bank_vel: np.ndarray, bank_dt: np.ndarray,
    bank_dur: np.ndarray,
) -> tuple[float, float, float, float, float, bool]:  # fmt: skip
    """Robot i's reference at its clock t: x, y, yaw, v, w and whether the profile has run
    out (then it holds its target at zero speed)."""
    p = profile[i]
    elapsed = t - start_time[i]
    duration = bank_dur[p]
    k = clip(elapsed, 0.0, duration) / bank_dt[p]
    i0 = min(np.int64(k), bank_pos.shape[1] - 2)
    f = k - i0
    s = bank_pos[p, i0] + f * (bank_pos[p, i0 + 1] - bank_pos[p, i0])
    v = bank_vel[p, i0] + f * (bank_vel[p, i0 + 1] - bank_vel[p, i0])
    finished = elapsed >= duration - 1e-12
    if finished:
        v = 0.0
    forward, rotate = kind[i] == FORWARD, kind[i] == ROTATE
    yaw0 = start_pose[i, 2]
    along = s if forward else 0.0
    x = start_pose[i, 0] + along * np.cos(yaw0)
    y = start_pose[i, 1] + along * np.sin(yaw0)
    yaw = wrap(yaw0 + (s if rotate else 0.0))
    return x, y, yaw, v if forward else 0.0, v if rotate else 0.0, finished


@njit(cache=True)
def _references(
    t, kind, start_pose, start_time, profile, bank_pos, bank_vel, bank_dt, bank_dur, ref,
    ref_v, ref_w, finished,
) -> None:  # fmt: skip
    for i in range(kind.size):
        x, y, yaw, v, w, fin = _reference(i, t[i], kind, start_pose, start_time, profile,
                                          bank_pos, bank_vel, bank_dt, bank_dur)  # fmt: skip
        ref[i, 0], ref[i, 1], ref[i, 2] = x, y, yaw
        ref_v[i], ref_w[i], finished[i] = v, w, fin


@njit(cache=True)
def _completed(
    t, pose, among, start_time, profile, bank_dur, target, pos_tol, yaw_tol, done
) -> None:  # fmt: skip
    for i in range(among.size):
        done[i] = (
            among[i]
            and t[i] - start_time[i] >= bank_dur[profile[i]] - 1e-9
            and _reached(pose[i, 0], pose[i, 1], pose[i, 2], target[i, 0], target[i, 1],
                         target[i, 2], pos_tol, yaw_tol)
        )  # fmt: skip


# Tracking ------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrackerGains:
    """Feedback gains of :class:`Tracker`."""

    k_x: float = 3.0
    """Along-track: speed correction per metre of error (1/s)."""
    k_y: float = 10.0
    """Cross-track: yaw-rate correction per metre of error and m/s of speed (1/m^2)."""
    k_theta: float = 5.0
    """Heading: yaw-rate correction per unit sin(heading error) (1/s)."""

    def __post_init__(self) -> None:
        for name in ("k_x", "k_y", "k_theta"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"TrackerGains.{name} must be finite and >= 0, got {value!r}")


class Tracker:
    """Reference tracking for N differential-drive robots.

    Errors in the robot frame, e = R(-yaw) (p_ref - p), e_theta = wrap(yaw_ref - yaw):

        v = v_ref cos(e_theta) + k_x e_x
        w = w_ref + k_y v_ref e_y + k_theta sin(e_theta)

    Kanayama's law, except that the heading term is not scaled by v_ref, so that heading
    errors are corrected while rotating in place or holding a pose as well. Linearised
    about the reference, the cross-track error behaves like s^2 + k_theta s + k_y v_ref^2.
    (v, w) become wheel speeds wr, wl = (v +- w track / 2) / wheel_radius; where one
    exceeds the wheel limit both are scaled down together, keeping the curvature.
    """

    def __init__(self, params: RobotParams, gains: TrackerGains | None = None):
        self.params = params
        self.gains = gains if gains is not None else TrackerGains()

    def commands(
        self, pose: Poses, ref_pose: Poses, ref_v: np.ndarray, ref_w: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Body speeds ``v [N]`` (m/s) and ``w [N]`` (rad/s) before the wheel limit."""
        n = pose.shape[0]
        v, w = np.empty(n), np.empty(n)
        _commands(*_as_float(pose, ref_pose, ref_v, ref_w), *self.gain_values(), v, w)
        return v, w

    def wheel_speeds(
        self, pose: Poses, ref_pose: Poses, ref_v: np.ndarray, ref_w: np.ndarray
    ) -> WheelSpeeds:
        """``[N, 2]`` wheel speeds (left, right; rad/s) within the wheel limit."""
        wheels = np.empty((pose.shape[0], 2))
        _wheel_speeds(*_as_float(pose, ref_pose, ref_v, ref_w), *self.gain_values(),
                      *self.wheel_values(), wheels)  # fmt: skip
        return wheels

    def gain_values(self) -> tuple[float, float, float]:
        g = self.gains
        return g.k_x, g.k_y, g.k_theta

    def wheel_values(self) -> tuple[float, float, float]:
        """Half the track, the wheel radius and the wheel limit, as the kernels take them."""
        p = self.params
        return p.track / 2, p.wheel_radius, p.wheel_limit


def track(
    prims: Primitives,
    tracker: Tracker,
    clocks: np.ndarray,
    rate: np.ndarray,
    pose: Poses,
    advance: float = 0.0,
    errors: np.ndarray | None = None,
    last_ref: np.ndarray | None = None,
) -> WheelSpeeds:
    """``[N, 2]`` wheel speeds that track every robot's reference at its clock: what
    ``tracker.wheel_speeds(pose, ref, rate * ref_v, rate * ref_w)`` gives for
    ``ref, ref_v, ref_w, _ = prims.reference(clocks)``, in one pass over the robots.

    ``rate [N]`` scales the reference speeds (a slow robot's profile clock); with
    ``advance`` the clocks (a float64 array) first move on by ``rate * advance`` in place,
    as ``clocks += rate * advance`` would. With ``errors`` (float64 [2]) and ``last_ref``
    (``[N, 2]``, the reference positions of the previous call) the tracking error, the
    distance from each robot to the reference it was driven to, is added up in
    ``errors[0]`` and its largest value kept in ``errors[1]``; ``last_ref`` then holds the
    new references.
    """
    wheels = np.empty((prims.num_robots, 2))
    if errors is None or last_ref is None:
        errors, last_ref = np.zeros(0), np.zeros((0, 2))
    _track(clocks, np.asarray(rate, dtype=np.float64), advance, *prims.arrays(),
           np.ascontiguousarray(pose), *tracker.gain_values(), *tracker.wheel_values(),
           wheels, errors, last_ref)  # fmt: skip
    return wheels


def _as_float(*arrays) -> list[np.ndarray]:
    return [np.ascontiguousarray(a, dtype=np.float64) for a in arrays]


@njit(cache=True)
def _command(
    px, py, pyaw, rx, ry, ryaw, ref_v, ref_w, k_x, k_y, k_theta
) -> tuple[float, float]:  # fmt: skip
    """Tracker's law for one robot: body speeds (v, w)."""
    c, s = np.cos(pyaw), np.sin(pyaw)
    dx = rx - px
    dy = ry - py
    e_x = c * dx + s * dy
    e_y = -s * dx + c * dy
    e_th = wrap(ryaw - pyaw)
    v = ref_v * np.cos(e_th) + k_x * e_x
    w = ref_w + k_y * ref_v * e_y + k_theta * np.sin(e_th)
    return v, w


@njit(cache=True)
def _to_wheels(v, w, half_track, wheel_radius, limit) -> tuple[float, float]:
    """(v, w) as wheel speeds (left, right), both scaled down together past the limit."""
    half = w * half_track
    left = (v - half) / wheel_radius
    right = (v + half) / wheel_radius
    peak = max(abs(left), abs(right))
    scale = limit / max(peak, 1e-12) if peak > limit else 1.0
    return left * scale, right * scale


@njit(cache=True)
def _commands(pose, ref, ref_v, ref_w, k_x, k_y, k_theta, v, w) -> None:
    for i in range(pose.shape[0]):
        v[i], w[i] = _command(pose[i, 0], pose[i, 1], pose[i, 2], ref[i, 0], ref[i, 1],
                              ref[i, 2], ref_v[i], ref_w[i], k_x, k_y, k_theta)  # fmt: skip


@njit(cache=True)
def _wheel_speeds(
    pose, ref, ref_v, ref_w, k_x, k_y, k_theta, half_track, wheel_radius, limit, wheels
) -> None:  # fmt: skip
    for i in range(pose.shape[0]):
        v, w = _command(pose[i, 0], pose[i, 1], pose[i, 2], ref[i, 0], ref[i, 1], ref[i, 2],
                        ref_v[i], ref_w[i], k_x, k_y, k_theta)  # fmt: skip
        wheels[i, 0], wheels[i, 1] = _to_wheels(v, w, half_track, wheel_radius, limit)


@njit(cache=True)
def _track(
    t, rate, advance, kind, start_pose, start_time, profile, bank_pos, bank_vel, bank_dt,
    bank_dur, pose, k_x, k_y, k_theta, half_track, wheel_radius, limit, wheels, errors,
    last_ref,
) -> None:  # fmt: skip
    for i in range(kind.size):
        if errors.size:
            error = np.hypot(last_ref[i, 0] - pose[i, 0], last_ref[i, 1] - pose[i, 1])
            errors[0] += error
            errors[1] = max(errors[1], error)
        if advance != 0.0:
            t[i] = t[i] + rate[i] * advance
        x, y, yaw, ref_v, ref_w, _ = _reference(i, t[i], kind, start_pose, start_time, profile,
                                                bank_pos, bank_vel, bank_dt, bank_dur)  # fmt: skip
        if errors.size:
            last_ref[i, 0], last_ref[i, 1] = x, y
        v, w = _command(pose[i, 0], pose[i, 1], pose[i, 2], x, y, yaw, ref_v * rate[i],
                        ref_w * rate[i], k_x, k_y, k_theta)  # fmt: skip
        wheels[i, 0], wheels[i, 1] = _to_wheels(v, w, half_track, wheel_radius, limit)


@njit(cache=True)
def _reached(px, py, pyaw, tx, ty, tyaw, pos_tol, yaw_tol) -> bool:
    return np.hypot(tx - px, ty - py) <= pos_tol and abs(wrap(tyaw - pyaw)) <= yaw_tol


def reached(pose: Poses, target_pose: Poses, params: RobotParams) -> np.ndarray:
    """``[N]`` bool: within ``pos_tol`` of the target position and ``yaw_tol`` of its
    heading."""
    pose = np.asarray(pose, dtype=np.float64)
    target_pose = np.asarray(target_pose, dtype=np.float64)
    dist = np.hypot(target_pose[:, 0] - pose[:, 0], target_pose[:, 1] - pose[:, 1])
    dyaw = np.abs(wrap_angle(target_pose[:, 2] - pose[:, 2]))
    return (dist <= params.pos_tol) & (dyaw <= params.yaw_tol)
