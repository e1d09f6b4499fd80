"""Robot parameters and a MuJoCo fleet of differential-drive robots on a grid map.

:class:`RobotParams` holds the physical settings (frozen, validated); :class:`Fleet`
assembles one MuJoCo model with MjSpec — floor, merged obstacle boxes, boundary walls and
N copies of ``models/diffbot.xml`` under prefixes ``r{i}/`` — and exposes the state of all
robots as numpy arrays. Two fidelities share one wheel-speed interface:

- ``wheels`` (reference): the chassis rides on a free joint, two hinge wheels with velocity
  servos drive it through friction contacts with the floor, frictionless casters carry it.
- ``planar`` (light): the chassis rides on slide-x, slide-y and hinge-yaw joints; wheel
  speeds become, through diff-drive kinematics, a velocity servo along the heading (zero
  across it) and a yaw-rate servo, with the gains and force limits that the wheel servos
  would exert. Same mass, inertia and chassis contacts; no wheel or floor contacts.

Physical frame (docs/architecture.md section 2): x = col * cell, y = -row * cell, yaw 0 = East,
counter-clockwise positive; grid orientation o maps to yaw = -o * pi / 2.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np
from numba import njit

from sjrl.grid import Map
from sjrl.physics.params import DEFAULT_PHYSICS_DT, MUJOCO_FIDELITIES, RobotParams

MODEL_PATH = Path(str(resources.files("sjrl.models") / "diffbot.xml"))
"""The MJCF of one robot (loads on its own, with a floor): ``models/diffbot.xml`` in the
repository, package data ``sjrl.models`` once installed."""

# Contact bits, as documented in models/diffbot.xml.
CHASSIS_BITS = (1, 1)  # (contype, conaffinity)
OBSTACLE_BITS = (2, 1)
GROUND_BITS = (4, 0)

OBSTACLE_HEIGHT = 0.5  # m; taller than the chassis so that robots meet box sides
WALL_THICKNESS = 0.5  # m; boundary walls just outside the map

GRAVITY = 9.81
CHASSIS_HEIGHT = 0.2  # m, of the chassis cylinder in models/diffbot.xml

Poses = np.ndarray  # [N, 3] float64: x (m), y (m), yaw (rad)
WheelSpeeds = np.ndarray  # [N, 2] float64: left, right (rad/s)


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    return math.pi - np.mod(math.pi - np.asarray(a, dtype=np.float64), 2 * math.pi)


@njit(cache=True)
def wrap(a: float) -> float:
    """:func:`wrap_angle` of one angle, for compiled kernels (the same operations, so the
    same bits)."""
    return math.pi - np.mod(math.pi - a, 2 * math.pi)


@njit(cache=True)
def clip(x: float, low: float, high: float) -> float:
    """``np.clip`` of one value, for compiled kernels (numpy's comparisons: NaN passes,
    a signed zero keeps its sign)."""
    x = x if (x > low or x != x) else low
    return x if (x < high or x != x) else high


def grid_pose(cells_rc: np.ndarray, o: np.ndarray, cell: float = 1.0) -> Poses:
    """Physical poses ``[N, 3]`` of grid cells ``[N, 2]`` (row, col) and orientations ``[N]``.

    x = col * cell, y = -row * cell, yaw = -o * pi / 2 wrapped to (-pi, pi] (W is +pi).
    """
    rc = np.asarray(cells_rc, dtype=np.float64).reshape(-1, 2)
    o = np.broadcast_to(np.asarray(o, dtype=np.float64), rc.shape[:1])
    return np.stack([rc[:, 1] * cell, -rc[:, 0] * cell, wrap_angle(-o * math.pi / 2)], axis=1)


# Obstacles -----------------------------------------------------------------------------


def merge_blocked(blocked: np.ndarray) -> np.ndarray:
    """Rectangles ``[B, 4]`` (row0, col0, row1, col1; inclusive) that tile the blocked cells.

    Greedy: maximal runs of blocked cells in each row, then runs with the same columns in
    consecutive rows are stacked into one rectangle. Exactly the blocked cells are
    covered, each once.
    """
    blocked = np.asarray(blocked, dtype=bool)
    open_boxes: dict[tuple[int, int], int] = {}  # (c0, c1) -> row0 of the open rectangle
    boxes: list[tuple[int, int, int, int]] = []
    for r in range(blocked.shape[0]):
        padded = np.concatenate([[False], blocked[r], [False]])
        edges = np.flatnonzero(padded[1:] != padded[:-1])
        runs = {(int(a), int(b) - 1) for a, b in zip(edges[0::2], edges[1::2], strict=True)}
        for key in list(open_boxes):
            if key not in runs:
                boxes.append((open_boxes.pop(key), key[0], r - 1, key[1]))
        for key in runs:
            open_boxes.setdefault(key, r)
    for key, r0 in open_boxes.items():
        boxes.append((r0, key[0], blocked.shape[0] - 1, key[1]))
    boxes.sort()
    return np.array(boxes, dtype=np.int64).reshape(-1, 4)


# Fleet ---------------------------------------------------------------------------------


def _yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _robot_spec(params: RobotParams) -> mujoco.MjSpec:
    """models/diffbot.xml with the geometry of ``params`` (and, for planar, its joints)."""
    spec = mujoco.MjSpec.from_file(str(MODEL_PATH))
    r, wr = params.radius, params.wheel_radius
    chassis = spec.body("chassis")
    chassis.pos = [0.0, 0.0, wr]
    mass = chassis.mass
    chassis.inertia = [
        mass * (3 * r**2 + CHASSIS_HEIGHT**2) / 12,
        mass * (3 * r**2 + CHASSIS_HEIGHT**2) / 12,
        mass * r**2 / 2,
    ]
    for name in ("chassis_visual", "chassis_collision"):
        spec.geom(name).size[0] = r
    spec.geom("nose_visual").pos[0] = r - 0.08
    for name, sign in (("caster_front", 1), ("caster_back", -1)):
        for geom in (spec.geom(name), spec.geom(name + "_visual")):
            geom.size[0] = wr / 2
            geom.pos = [sign * 2 * r / 3, 0.0, -wr / 2]
    for name, sign in (("left_wheel", 1), ("right_wheel", -1)):
        spec.body(name).pos = [0.0, sign * params.track / 2, 0.0]
        for geom in (spec.geom(name), spec.geom(name + "_visual")):
            geom.size[0] = wr
    if params.fidelity == "planar":
        _make_planar(spec, params)
    return spec


def _make_planar(spec: mujoco.MjSpec, params: RobotParams) -> None:
    """Replace wheels and free joint by slide-x, slide-y, hinge-yaw joints and servos.

    The servos exert what the wheel servos would: a wheel servo of gain kv (torque per
    rad/s) and torque limit T gives, through diff-drive kinematics, a forward-speed gain
    2 kv / r^2 with force limit 2 T / r (at most the wheels' grip mu m g), and a yaw-rate
    gain kv track^2 / (2 r^2) with torque limit T track / r. The speed servos act on the
    world-frame slides (a site transmission in the body frame would cost a dense Jacobian
    per actuator and step, 4x the whole step), so :class:`Fleet` turns the forward speed
    into world x / y speeds at every physics step, and a push is resisted alike in every
    direction.
    """
    wheel_act = spec.actuator("left_wheel")
    kv = float(wheel_act.gainprm[0])
    torque = float(wheel_act.forcerange[1])
    r, track = params.wheel_radius, params.track
    total_mass = sum(b.mass for b in spec.bodies)
    friction = float(spec.geom("left_wheel").friction[0])
    for name in ("left_wheel", "right_wheel"):
        spec.delete(spec.actuator(name))
        spec.delete(spec.joint(name))
    for name in ("left_wheel", "right_wheel", "caster_front", "caster_back"):
        spec.delete(spec.geom(name))
    spec.delete(spec.joint("root"))
    chassis = spec.body("chassis")
    slide, hinge = mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE
    chassis.add_joint(name="x", type=slide, axis=[1, 0, 0])
    chassis.add_joint(name="y", type=slide, axis=[0, 1, 0])
    chassis.add_joint(name="yaw", type=hinge, axis=[0, 0, 1])
    grip = min(2 * torque / r, friction * total_mass * GRAVITY)
    for name, gain, limit in (
        ("x", 2 * kv / r**2, grip),
        ("y", 2 * kv / r**2, grip),
        ("yaw", kv * track**2 / (2 * r**2), torque * track / r),
    ):
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_velocity(kv=gain)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-limit, limit]


class Fleet:
    """N robots on a map in one MuJoCo model, with vectorised state access.

    Args:
        map_: the grid; every blocked cell becomes part of an obstacle box and the map is
            enclosed by walls just outside its border.
        start_poses: ``[N, 3]`` (x, y, yaw) in the physical frame (see :func:`grid_pose`).
        params: robot settings; ``params.fidelity`` picks the model.

    Attributes: ``model``, ``data`` (MuJoCo), ``spec`` (the MjSpec it was compiled from),
    ``params``, ``map``, ``num_robots``, ``chassis_body`` (``[N]`` body ids),
    ``obstacle_boxes`` (``[B, 4]`` cell rectangles, see :func:`merge_blocked`),
    ``geom_robot`` (``[ngeom]`` robot index of each robot geom, -1 elsewhere),
    ``geom_obstacle`` (``[ngeom]`` bool, boxes and walls).
    """

    def __init__(self, map_: Map, start_poses: Poses, params: RobotParams | None = None):
        self.params = params = params if params is not None else RobotParams()
        self.map = map_
        poses = np.asarray(start_poses, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != 3 or poses.shape[0] < 1:
            raise ValueError(f"start_poses must have shape [N, 3] with N >= 1, got {poses.shape}")
        if not np.isfinite(poses).all():
            raise ValueError("start_poses must be finite")
        self.num_robots = n = poses.shape[0]
        self.obstacle_boxes = merge_blocked(map_.blocked)

        spec = mujoco.MjSpec()
        spec.modelname = f"fleet-{map_.name}-{n}-{params.fidelity}"
        self._set_options(spec)
        self._add_scene(spec)
        robot = _robot_spec(params)
        # Same options as the scene, so attaching raises no option conflict.
        robot.option.timestep = spec.option.timestep
        robot.option.integrator = spec.option.integrator
        robot.option.disableflags = spec.option.disableflags
        wr = params.wheel_radius
        for i, (x, y, yaw) in enumerate(poses):
            frame = spec.worldbody.add_frame()
            body = frame.attach_body(robot.copy().body("chassis"), f"r{i}/", "")
            body.pos = [x, y, wr]
            body.quat = _yaw_quat(yaw)
            if params.fidelity == "planar":
                # Joint axes live in the body frame, which starts rotated by yaw: give the
                # slides the world axes expressed in it. ref = start value, so that qpos
                # reads world x, y, yaw directly and qpos0 is the start pose.
                c, s = math.cos(yaw), math.sin(yaw)
                for name, axis, ref in (("x", [c, -s, 0], x), ("y", [s, c, 0], y),
                                        ("yaw", [0, 0, 1], yaw)):  # fmt: skip
                    joint = spec.joint(f"r{i}/{name}")
                    joint.axis = axis
                    joint.ref = ref
        self.spec = spec
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        # The state arrays once (each attribute access of MjData builds a new array object).
        self._qpos_data, self._ctrl_data = self.data.qpos, self.data.ctrl
        self._aimed = False
        self._index(n)
        self._v_cmd = np.zeros(n)
        self._w_cmd = np.zeros(n)
        mujoco.mj_forward(self.model, self.data)

    # Assembly --------------------------------------------------------------------------
    def _set_options(self, spec: mujoco.MjSpec) -> None:
        p = self.params
        opt = spec.option
        opt.timestep = p.physics_dt
        # implicitfast integrates the velocity servos' damping implicitly: stiff gains stay
        # stable at long steps.
        opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        flags = mujoco.mjtDisableBit
        disabled = flags.mjDSBL_EQUALITY | flags.mjDSBL_LIMIT | flags.mjDSBL_FRICTIONLOSS
        if p.fidelity == "planar":
            # No vertical degree of freedom: gravity does no work; no joint springs.
            disabled |= flags.mjDSBL_GRAVITY | flags.mjDSBL_SPRING | flags.mjDSBL_DAMPER
        opt.disableflags = int(disabled)

    def _add_scene(self, spec: mujoco.MjSpec) -> None:
        p, m = self.params, self.map
        cell = p.cell
        world = spec.worldbody
        width, height = m.width * cell, m.height * cell
        cx, cy = (m.width - 1) * cell / 2, -(m.height - 1) * cell / 2
        ground = GROUND_BITS if p.fidelity == "wheels" else (0, 0)
        world.add_geom(
            name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, pos=[cx, cy, 0],
            size=[width / 2 + 1, height / 2 + 1, 0.05], contype=ground[0],
            conaffinity=ground[1], rgba=[0.85, 0.85, 0.85, 1],
        )  # fmt: skip
        box = mujoco.mjtGeom.mjGEOM_BOX
        z = OBSTACLE_HEIGHT / 2
        # One static body per box: the broadphase then prunes boxes by their own bounding
        # boxes; geoms of the world body would all be tested against every robot near the
        # map (a third of the planar step).
        for k, (r0, c0, r1, c1) in enumerate(self.obstacle_boxes):
            world.add_body(name=f"obstacle{k}").add_geom(
                name=f"obstacle{k}", type=box,
                pos=[(c0 + c1) * cell / 2, -(r0 + r1) * cell / 2, z],
                size=[(c1 - c0 + 1) * cell / 2, (r1 - r0 + 1) * cell / 2, z],
                contype=OBSTACLE_BITS[0], conaffinity=OBSTACLE_BITS[1],
                rgba=[0.45, 0.4, 0.35, 1],
            )  # fmt: skip
        t = WALL_THICKNESS
        left, right = -cell / 2, (m.width - 0.5) * cell
        top, bottom = cell / 2, -(m.height - 0.5) * cell
        for name, pos, size in (
            ("wall_north", [cx, top + t / 2, z], [width / 2 + t, t / 2, z]),
            ("wall_south", [cx, bottom - t / 2, z], [width / 2 + t, t / 2, z]),
            ("wall_west", [left - t / 2, cy, z], [t / 2, height / 2, z]),
            ("wall_east", [right + t / 2, cy, z], [t / 2, height / 2, z]),
        ):
            world.add_body(name=name).add_geom(
                name=name, type=box, pos=pos, size=size, contype=OBSTACLE_BITS[0],
                conaffinity=OBSTACLE_BITS[1], rgba=[0.3, 0.3, 0.3, 1],
            )  # fmt: skip

    def _index(self, n: int) -> None:
        """Index arrays from names, so that every hot-path access is one fancy index."""
        m = self.model
        robots = range(n)
        self.chassis_body = np.array([m.body(f"r{i}/chassis").id for i in robots])
        if self.params.fidelity == "planar":
            axes = ("x", "y", "yaw")
            self._qpos = np.array([[m.joint(f"r{i}/{a}").qposadr[0] for a in axes] for i in robots])
            self._qvel = np.array([[m.joint(f"r{i}/{a}").dofadr[0] for a in axes] for i in robots])
            self._ctrl = np.array([[m.actuator(f"r{i}/{a}").id for a in axes] for i in robots])
        else:
            q = np.array([m.joint(f"r{i}/root").qposadr[0] for i in robots])
            d = np.array([m.joint(f"r{i}/root").dofadr[0] for i in robots])
            self._qpos = q[:, None] + np.arange(7)  # x y z qw qx qy qz
            self._qvel = d[:, None] + np.arange(6)  # world linear, body angular
            wheels = ("left_wheel", "right_wheel")
            self._ctrl = np.array([[m.actuator(f"r{i}/{a}").id for a in wheels] for i in robots])
        # Every body of robot i hangs below its chassis, a child of the world.
        self._qpos = np.ascontiguousarray(self._qpos)
        self._ctrl = np.ascontiguousarray(self._ctrl)
        if self.params.fidelity == "planar":  # contiguous columns for the compiled _aim
            self._yaw_qpos = self._qpos[:, 2].copy()
            self._ctrl_x, self._ctrl_y, self._ctrl_yaw = (self._ctrl[:, k].copy() for k in range(3))
        robot_of_root = np.full(m.nbody, -1, dtype=np.int64)
        robot_of_root[self.chassis_body] = np.arange(n)
        self.geom_robot = robot_of_root[m.body_rootid[m.geom_bodyid]]
        names = [m.geom(g).name for g in range(m.ngeom)]
        self.geom_obstacle = np.array(
            [nm.startswith(("obstacle", "wall_")) for nm in names], dtype=bool
        )
        limit = self.params.wheel_limit
        if self.params.fidelity == "wheels":
            m.actuator_ctrlrange[self._ctrl.ravel()] = [-limit, limit]
            m.actuator_ctrllimited[self._ctrl.ravel()] = 1

    # State -----------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time (s)."""
        return float(self.data.time)

    def poses(self) -> Poses:
        """``[N, 3]``: x (m), y (m), yaw (rad, wrapped to (-pi, pi]); a new array."""
        out = np.empty((self.num_robots, 3))
        if self.params.fidelity == "planar":
            _planar_poses(self._qpos_data, self._qpos, out)
        else:
            _free_poses(self._qpos_data, self._qpos, out)
        return out

    def velocities(self) -> np.ndarray:
        """``[N, 2]``: forward speed along the heading (m/s) and yaw rate (rad/s)."""
        v = self.data.qvel[self._qvel]
        if self.params.fidelity == "planar":
            yaw = self.data.qpos[self._qpos[:, 2]]
            forward = v[:, 0] * np.cos(yaw) + v[:, 1] * np.sin(yaw)
            return np.stack([forward, v[:, 2]], axis=1)
        q = self.data.qpos[self._qpos[:, 3:]]
        w, x, y, z = q.T
        # Body x axis in world (first column of R) and the world-z row of R: the free
        # joint's angular velocity is in the body frame.
        heading = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], 1)
        row_z = np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1)
        forward = np.einsum("ij,ij->i", heading, v[:, :3])
        yaw_rate = np.einsum("ij,ij->i", row_z, v[:, 3:])
        return np.stack([forward, yaw_rate], axis=1)

    def set_wheel_speeds(self, w: WheelSpeeds) -> None:
        """Command wheel speeds ``[N, 2]`` (left, right; rad/s), clipped to the wheel limit.

        In the planar fidelity they become a forward speed r (wr + wl) / 2 and a yaw rate
        r (wr - wl) / track, with zero lateral speed.
        """
        w = np.asarray(w, dtype=np.float64)
        if w.shape != (self.num_robots, 2):
            raise ValueError(f"wheel speeds must have shape ({self.num_robots}, 2), got {w.shape}")
        p = self.params
        if p.fidelity == "wheels":
            self.data.ctrl[self._ctrl] = np.clip(w, -p.wheel_limit, p.wheel_limit)
            return
        _planar_command(np.ascontiguousarray(w), p.wheel_limit, p.wheel_radius, p.track,
                        self._v_cmd, self._w_cmd, self._ctrl_data, self._ctrl_yaw, self._qpos_data,
                        self._yaw_qpos, self._ctrl_x, self._ctrl_y, 0.5 * p.physics_dt)  # fmt: skip
        self._aimed = True  # the first physics step need not aim again

    def _aim(self) -> None:
        """Planar: point the world-frame speed servos along the heading half a step ahead
        (so that a constant wheel command drives an arc, not a chord-by-chord polygon)."""
        _aim(self._qpos_data, self._yaw_qpos, self._ctrl_data, self._ctrl_x, self._ctrl_y,
             self._v_cmd, self._w_cmd, 0.5 * self.params.physics_dt)  # fmt: skip

    def step(self, duration: float) -> None:
        """Advance by ``duration`` seconds, an integer number of physics steps."""
        dt = self.params.physics_dt
        n = round(duration / dt)
        if n < 0 or abs(n * dt - duration) > 1e-9 * max(1.0, abs(duration)):
            raise ValueError(
                f"step duration {duration} is not a non-negative multiple of physics_dt {dt}"
            )
        if self.params.fidelity == "wheels":
            if n:
                mujoco.mj_step(self.model, self.data, nstep=n)
            return
        for _ in range(n):
            if not self._aimed:
                self._aim()
            self._aimed = False
            mujoco.mj_step(self.model, self.data)

    def reset(self) -> None:
        """Back to the start poses at rest, time 0."""
        mujoco.mj_resetData(self.model, self.data)
        self._aimed = False
        self._v_cmd[:] = 0.0
        self._w_cmd[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    # Contacts --------------------------------------------------------------------------
    def _contact_owners(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ncon = self.data.ncon
        if ncon == 0:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty, empty
        con = self.data.contact
        touching = con.dist[:ncon] <= 0
        geom = con.geom[:ncon][touching]
        return geom[:, 0], geom[:, 1], self.geom_robot[geom]

    def contact_pairs(self) -> np.ndarray:
        """``[K, 2]`` int: the robot pairs (i < j) touching now, then one row ``(i, -1)``
        for each robot touching an obstacle box or a wall: what
        :meth:`SafetyMonitor.observe <sjrl.physics.safety.SafetyMonitor.observe>` takes.
        One pass over MuJoCo's contact arrays (none at all in the usual planar step)."""
        if self.data.ncon == 0:
            return _NO_PAIRS
        pairs = self.robot_contacts()
        walls = self.obstacle_contacts()
        if walls.size == 0:
            return pairs
        return np.concatenate([pairs, np.stack([walls, np.full(walls.size, -1)], axis=1)])

    def robot_contacts(self) -> np.ndarray:
        """``[K, 2]`` int: sorted, distinct pairs (i < j) of robots touching each other."""
        _, _, owner = self._contact_owners()
        if owner.size == 0:
            return np.zeros((0, 2), dtype=np.int64)
        pairs = owner[(owner[:, 0] >= 0) & (owner[:, 1] >= 0) & (owner[:, 0] != owner[:, 1])]
        if pairs.size == 0:
            return np.zeros((0, 2), dtype=np.int64)
        return np.unique(np.sort(pairs, axis=1), axis=0)

    def obstacle_contacts(self) -> np.ndarray:
        """``[K]`` int: sorted indices of robots touching an obstacle box or a wall."""
        g0, g1, owner = self._contact_owners()
        if owner.size == 0:
            return np.zeros(0, dtype=np.int64)
        obstacle = self.geom_obstacle
        hits = np.concatenate([owner[obstacle[g1], 0], owner[obstacle[g0], 1]])
        return np.unique(hits[hits >= 0])

    def warnings(self) -> dict[str, int]:
        """MuJoCo warnings raised so far, by name (empty when none)."""
        out = {}
        for k in range(mujoco.mjtWarning.mjNWARNING.value):
            count = int(self.data.warning[k].number)
            if count:
                out[mujoco.mjtWarning(k).name] = count
        return out


_NO_PAIRS = np.zeros((0, 2), dtype=np.int64)
_NO_PAIRS.flags.writeable = False


def wheels_group_params(params: RobotParams) -> RobotParams:
    """The settings of a mixed fleet's wheels robots: ``params`` on the wheels fidelity,
    at the wheels' default physics step (or the planar group's, where that is finer)."""
    dt = min(params.physics_dt, DEFAULT_PHYSICS_DT["wheels"])
    return replace(params, fidelity="wheels", physics_dt=dt, wheels_robots=())


class MixedFleet:
    """Robots on two fidelities stepped in lockstep: ``params.wheels_robots`` on the wheels
    fidelity, the rest on the planar one, each group a :class:`Fleet` (its own MuJoCo
    model and physics step) over the same map.

    The interface is the :class:`Fleet`'s that the executor uses, in global robot ids:
    poses and velocities are gathered in robot order, wheel speeds scattered to the
    groups, and :meth:`step` integrates the same control period in both models. Contacts
    are each model's own (wheels-wheels, planar-planar, robot-obstacle): a wheels robot
    and a planar one cannot touch physically, so their approaches show only in the
    clearance that :class:`~sjrl.physics.safety.SafetyMonitor` measures from the poses.

    Attributes: ``params`` (the planar group's), ``wheels`` and ``planar`` (the two
    :class:`Fleet`), ``wheels_ids`` and ``planar_ids`` (``[K]`` global ids of each
    group's robots, in the group's order), ``num_robots``, ``map``.
    """

    def __init__(self, map_: Map, start_poses: Poses, params: RobotParams):
        poses = np.asarray(start_poses, dtype=np.float64)
        n = poses.shape[0]
        ids = np.asarray(params.wheels_robots, dtype=np.int64)
        if ids.size == 0 or ids.size >= n or ids.max() >= n:
            raise ValueError(
                f"MixedFleet: wheels_robots must name some but not all of the {n} robots, "
                f"got {params.wheels_robots}"
            )
        self.params, self.map, self.num_robots = params, map_, n
        is_wheels = np.zeros(n, dtype=bool)
        is_wheels[ids] = True
        self.wheels_ids = np.flatnonzero(is_wheels)
        self.planar_ids = np.flatnonzero(~is_wheels)
        planar = replace(params, wheels_robots=())
        self.wheels = Fleet(map_, poses[self.wheels_ids], wheels_group_params(params))
        self.planar = Fleet(map_, poses[self.planar_ids], planar)
        self._groups = ((self.wheels, self.wheels_ids), (self.planar, self.planar_ids))

    @property
    def time(self) -> float:
        """Simulated time (s); both models keep the same."""
        return self.planar.time

    def poses(self) -> Poses:
        """``[N, 3]`` in robot order; a new array."""
        out = np.empty((self.num_robots, 3))
        for fleet, ids in self._groups:
            out[ids] = fleet.poses()
        return out

    def velocities(self) -> np.ndarray:
        """``[N, 2]``: forward speed (m/s) and yaw rate (rad/s), in robot order."""
        out = np.empty((self.num_robots, 2))
        for fleet, ids in self._groups:
            out[ids] = fleet.velocities()
        return out

    def set_wheel_speeds(self, w: WheelSpeeds) -> None:
        """Command wheel speeds ``[N, 2]`` (robot order) to both groups."""
        w = np.asarray(w, dtype=np.float64)
        if w.shape != (self.num_robots, 2):
            raise ValueError(f"wheel speeds must have shape ({self.num_robots}, 2), got {w.shape}")
        for fleet, ids in self._groups:
            fleet.set_wheel_speeds(w[ids])

    def step(self, duration: float) -> None:
        """Advance both models by ``duration`` seconds, each in its own physics steps."""
        for fleet, _ in self._groups:
            fleet.step(duration)

    def reset(self) -> None:
        """Both models back to the start poses at rest, time 0."""
        for fleet, _ in self._groups:
            fleet.reset()

    def contact_pairs(self) -> np.ndarray:
        """:meth:`Fleet.contact_pairs` of both models in global robot ids."""
        parts = []
        for fleet, ids in self._groups:
            pairs = fleet.contact_pairs()
            if pairs.size:
                parts.append(np.where(pairs >= 0, ids[np.maximum(pairs, 0)], -1))
        if not parts:
            return _NO_PAIRS
        return np.concatenate(parts) if len(parts) > 1 else parts[0]

    def robot_contacts(self) -> np.ndarray:
        """``[K, 2]`` sorted, distinct pairs (i < j) of robots touching, global ids."""
        parts = [ids[fleet.robot_contacts()] for fleet, ids in self._groups]
        pairs = np.concatenate(parts).reshape(-1, 2)
        if pairs.size == 0:
            return np.zeros((0, 2), dtype=np.int64)
        return np.unique(np.sort(pairs, axis=1), axis=0)

    def obstacle_contacts(self) -> np.ndarray:
        """``[K]`` sorted global ids of robots touching an obstacle box or a wall."""
        hits = [ids[fleet.obstacle_contacts()] for fleet, ids in self._groups]
        return np.unique(np.concatenate(hits)).astype(np.int64)

    def warnings(self) -> dict[str, int]:
        """MuJoCo warnings of both models, summed by name."""
        out: dict[str, int] = {}
        for fleet, _ in self._groups:
            for name, count in fleet.warnings().items():
                out[name] = out.get(name, 0) + count
        return out


def make_fleet(map_: Map, start_poses: Poses, params: RobotParams) -> Fleet | MixedFleet:
    """The fleet of ``params``: a :class:`MixedFleet` where some but not all robots are
    ``wheels_robots``, one :class:`Fleet` otherwise (all of them: on the wheels fidelity)."""
    n = np.asarray(start_poses).shape[0]
    ids = params.wheels_robots
    if ids and max(ids) >= n:
        raise ValueError(f"wheels_robots names robot {max(ids)} of only {n} robots")
    if not ids:
        return Fleet(map_, start_poses, params)
    if len(ids) == n:
        return Fleet(map_, start_poses, wheels_group_params(params))
    return MixedFleet(map_, start_poses, params)


# Compiled state access (one call per control tick instead of a dozen numpy passes) ------


@njit(cache=True)
def _planar_poses(qpos: np.ndarray, index: np.ndarray, out: np.ndarray) -> None:
    """Poses of planar robots: slide x, slide y and hinge yaw read world values directly."""
    for i in range(index.shape[0]):
        out[i, 0] = qpos[index[i, 0]]
        out[i, 1] = qpos[index[i, 1]]
        out[i, 2] = wrap(qpos[index[i, 2]])


@njit(cache=True)
def _free_poses(qpos: np.ndarray, index: np.ndarray, out: np.ndarray) -> None:
    """Poses of free-joint robots: position and the yaw of the quaternion (w, x, y, z)."""
    for i in range(index.shape[0]):
        w, x, y, z = qpos[index[i, 3]], qpos[index[i, 4]], qpos[index[i, 5]], qpos[index[i, 6]]
        out[i, 0] = qpos[index[i, 0]]
        out[i, 1] = qpos[index[i, 1]]
        out[i, 2] = wrap(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


@njit(cache=True)
def _planar_command(
    wheels: np.ndarray, limit: float, r: float, track: float, v_cmd: np.ndarray,
    w_cmd: np.ndarray, ctrl: np.ndarray, ctrl_yaw: np.ndarray, qpos: np.ndarray,
    yaw_index: np.ndarray, ctrl_x: np.ndarray, ctrl_y: np.ndarray, half_dt: float,
) -> None:  # fmt: skip
    """Wheel speeds [N, 2], clipped to the wheel limit, as forward speed and yaw rate: the
    yaw servos' command, and the slide servos' aimed by :func:`_aim`."""
    for i in range(wheels.shape[0]):
        left = clip(wheels[i, 0], -limit, limit)
        right = clip(wheels[i, 1], -limit, limit)
        v_cmd[i] = r * (right + left) / 2
        w_cmd[i] = r * (right - left) / track
        ctrl[ctrl_yaw[i]] = w_cmd[i]
    _aim(qpos, yaw_index, ctrl, ctrl_x, ctrl_y, v_cmd, w_cmd, half_dt)


@njit(cache=True)
def _aim(
    qpos: np.ndarray, yaw_index: np.ndarray, ctrl: np.ndarray, ctrl_x: np.ndarray,
    ctrl_y: np.ndarray, v_cmd: np.ndarray, w_cmd: np.ndarray, half_dt: float,
) -> None:  # fmt: skip
    """Planar: the world-frame speed servos along the heading half a physics step ahead."""
    for i in range(v_cmd.size):
        yaw = qpos[yaw_index[i]] + half_dt * w_cmd[i]
        ctrl[ctrl_x[i]] = v_cmd[i] * np.cos(yaw)
        ctrl[ctrl_y[i]] = v_cmd[i] * np.sin(yaw)


# Benchmark -----------------------------------------------------------------------------


def spread_starts(map_: Map, n: int, rng: np.random.Generator, cell: float = 1.0) -> Poses:
    """``n`` start poses on distinct free cells, drawn from ``rng``, random orientations."""
    if n > map_.num_vertices:
        raise ValueError(f"{n} robots do not fit on {map_.num_vertices} free cells")
    v = rng.choice(map_.num_vertices, size=n, replace=False)
    return grid_pose(map_.cells[v], rng.integers(0, 4, size=n), cell)


def bench_step(map_: Map, n: int, params: RobotParams, seconds: float = 5.0) -> dict[str, float]:
    """Raw mj_step cost: all robots spinning in place (no contacts), ms per simulated s."""
    rng = np.random.default_rng(0)
    fleet = Fleet(map_, spread_starts(map_, n, rng, params.cell), params)
    spin = rng.uniform(0.3, 1.0, size=n) * params.wheel_limit * 0.5
    fleet.set_wheel_speeds(np.stack([-spin, spin], axis=1))
    fleet.step(params.control_dt)  # warm-up
    steps = round(seconds / params.physics_dt)
    start = time.perf_counter()
    fleet.step(steps * params.physics_dt)
    wall = time.perf_counter() - start
    return {
        "ms_per_sim_s": 1000 * wall / seconds,
        "ms_per_step": 1000 * wall / steps,
        "ncon": float(fleet.data.ncon),
        "nv": float(fleet.model.nv),
        "ngeom": float(fleet.model.ngeom),
        "warnings": float(sum(fleet.warnings().values())),
    }


def main(argv: list[str] | None = None) -> None:
    """``python -m sjrl.physics.robot [MAP] [-n N] [-s SECONDS] [--fidelity F]
    [--physics-dt DT]``: raw mj_step cost per fidelity."""
    ap = argparse.ArgumentParser(prog="python -m sjrl.physics.robot", description=main.__doc__)
    ap.add_argument("map", nargs="?", default="warehouse_small", help="map file or name")
    ap.add_argument("-n", type=int, default=256, help="robots")
    ap.add_argument("-s", type=float, default=5.0, help="simulated seconds")
    ap.add_argument("--fidelity", choices=MUJOCO_FIDELITIES, action="append")
    ap.add_argument("--physics-dt", type=float, default=None,
                    help="physics step (s); default: the fidelity's")  # fmt: skip
    args = ap.parse_args(argv)
    from sjrl.grid import load_map

    map_ = load_map(args.map)
    for fidelity in args.fidelity or MUJOCO_FIDELITIES:
        p = replace(RobotParams(), fidelity=fidelity, physics_dt=args.physics_dt)
        r = bench_step(map_, args.n, p, args.s)
        print(
            f"{fidelity:7s} {map_.name} N={args.n} dt={p.physics_dt}: "
            f"{r['ms_per_sim_s']:.1f} ms per simulated s ({r['ms_per_step']:.3f} ms/step, "
            f"nv={r['nv']:.0f}, ngeom={r['ngeom']:.0f}, warnings={r['warnings']:.0f})"
        )


if __name__ == "__main__":
    main()
