"""Physical execution: planner -> ADG -> controllers -> MuJoCo, with physical goal counting.

The discrete planner commits timesteps into the World; every committed timestep adds its
non-wait actions to the Action Dependency Graph; robots start an action as soon as the
ADG releases it (``adg`` dispatch) or at its nominal clock time whatever happened before
(``timed`` dispatch, open loop — what execution without ADG gives). Each action becomes a
motion primitive (forward one cell, rotate by 90 degrees; a vertex-model move that needs
a turn rotates first); a feedback controller tracks it and MuJoCo integrates the robots.

The nominal duration of a timestep is the longer of the forward-one-cell and the
rotate-by-90-degree primitives of the robot settings (``nominal_step_s``); ``timed``
dispatch starts the action of timestep t at ``t * nominal_step_s``, and "planned
duration" means ``steps * nominal_step_s``. Waits in the plan cost no physical time under
``adg`` dispatch. A goal counts when the robot physically finishes the action that brings
it onto the goal vertex. With ``lead`` the planner runs at most that many timesteps ahead
of the slowest robot.

Disturbances (sjrl.physics.disturbances): per-action delays postpone an action's start under
``adg`` and freeze the robot while its schedule runs on under ``timed``; random stops
freeze a robot; speed factors slow a robot's profile clock (``adg``) or cap its wheels
(``timed``); wheel noise perturbs the commanded wheel speeds. The LoRR delay model
(sjrl.physics.delays) freezes a robot during its delays, tick ``k`` being the time
``[k, k + 1) * tick_s`` with ``tick_s = nominal_step_s / ticks_per_action``; a robot in such
a delay starts no new action under ``adg``.

The ``ticks`` fidelity (sjrl.physics.ticks) executes on the grid in integer ticks without
MuJoCo: :func:`execute` hands it over, and this module loads the MuJoCo side (robot,
motion) only when an :class:`Executor` is built.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import ruckig

from sjrl.errors import ScenarioError
from sjrl.physics.adg import ADG, MOVE
from sjrl.physics.delays import LorrDelays
from sjrl.physics.disturbances import Disturbances
from sjrl.physics.params import TICKS, DisturbanceParams, RobotParams
from sjrl.physics.safety import SafetyMonitor
from sjrl.physics.ticks import TIME_CAP_FACTOR, TickExecutor, goal_time_course
from sjrl.timecourse import DEFAULT_WINDOW
from sjrl.world import World

POSE_LOG_DT = 0.1  # s between pose-log samples
DEADLOCK_CHECK_DT = 1.0  # s between ADG deadlock checks
CLEARANCE_THRESHOLD = 0.1  # m: "time below clearance" counts below this
NEAR_MISS = 0.05  # m
# An adg run that needs TIME_CAP_FACTOR times its planned duration (plus a minute) is
# stopped and reported as incomplete, so that robots wedged against each other cannot hang
# a sweep. A timed run keeps its schedule: it ends this many nominal timesteps after the
# schedule at the latest.
TIMED_GRACE_STEPS = 5

# Robot states.
# ALIGNED: a member of a rotation cycle that faces its move and waits for the others, so
# that the whole cycle drives off together (a member still turning would be run into).
IDLE_STATE, DELAYED, TURNING, DRIVING, ALIGNED = 0, 1, 2, 3, 4


def nominal_step(params: RobotParams) -> float:
    """Seconds of a nominal timestep: the longer of forward one cell and rotate 90 deg.

    The durations of sjrl.physics.motion's profiles (``primitive_durations``), timed here
    with ruckig directly, so that the ticks fidelity needs no MuJoCo.
    """
    return max(
        _rest_to_rest(params.cell, params.v_max, params.a_max, params.jerk_max),
        _rest_to_rest(math.pi / 2, params.yaw_rate_max, params.yaw_acc_max, params.yaw_jerk_max),
    )


@functools.lru_cache(maxsize=64)
def _rest_to_rest(distance: float, v_max: float, a_max: float, j_max: float) -> float:
    """Duration (s) of the time-optimal jerk-limited 1-DOF motion over ``distance`` from
    rest to rest (zero acceleration at both ends), as motion.forward_profile times it."""
    inp = ruckig.InputParameter(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [0.0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [distance], [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v_max], [a_max], [j_max]
    traj = ruckig.Trajectory(1)
    result = ruckig.Ruckig(1).calculate(inp, traj)
    if result != ruckig.Result.Working:
        raise RuntimeError(f"ruckig cannot time a rest-to-rest motion of {distance}: {result}")
    return float(traj.duration)


def execute(
    world: World,
    plan_step: Callable[[], np.ndarray],
    params: RobotParams,
    disturbance: DisturbanceParams,
    poses_path: Path | None = None,
    **options: Any,
) -> dict[str, Any]:
    """Execute planned timesteps physically; the ``physical`` part of the run summary.

    ``plan_step()`` plans and commits one timestep of ``world`` and returns the agents
    that finished a goal; ``options`` are the :class:`Executor`'s (dispatch, lead, steps,
    seed, record_path, window). With ``poses_path`` the pose log is written there.
    ``params.fidelity == "ticks"`` runs the :class:`~sjrl.physics.ticks.TickExecutor`
    instead, without MuJoCo; it has neither a pose log nor a recording.
    """
    if params.fidelity == TICKS:
        for name, path in (("poses", poses_path), ("record", options.pop("record_path", None))):
            if path is not None:
                # A ScenarioError: the command line reports it as one line.
                raise ScenarioError(
                    f"the ticks fidelity has no physical poses to write; drop it (--{name}) "
                    'or use [robot] fidelity = "planar"',
                    table="output",
                    key=name,
                )
        ticks = TickExecutor(world, plan_step, params, disturbance, nominal_step(params), **options)
        return ticks.run()
    executor = Executor(world, plan_step, params, disturbance, **options)
    result = executor.run()
    if poses_path is not None:
        executor.save_poses(poses_path)
    return result


def _load_simulation() -> None:
    """Import the MuJoCo side into this module's namespace, on the first Executor: the
    ticks fidelity runs without mujoco."""
    global FORWARD, ROTATE, Primitives, Tracker, reached, Fleet, grid_pose, wrap_angle
    from sjrl.physics.motion import FORWARD, ROTATE, Primitives, Tracker, reached
    from sjrl.physics.robot import Fleet, grid_pose, wrap_angle


class Executor:
    """One physical run. Robot state lives in arrays of shape [N]; events (an action
    starts, a primitive ends) touch only the robots concerned."""

    def __init__(
        self,
        world: World,
        plan_step: Callable[[], np.ndarray],
        params: RobotParams,
        disturbance: DisturbanceParams,
        dispatch: str = "adg",
        lead: int = 10,
        steps: int = 512,
        seed: int = 0,
        record_path: Path | None = None,
        window: int = DEFAULT_WINDOW,
    ) -> None:
        _load_simulation()
        self.world, self.plan_step, self.params = world, plan_step, params
        self.dispatch, self.lead, self.steps, self.window = dispatch, lead, steps, window
        n = world.num_agents
        self.n = n
        self.map = world.map
        start = grid_pose(self.map.cells[world.pos], world.ori, params.cell)
        self.fleet = Fleet(self.map, start, params)
        self.adg = ADG(n, world.pos, t0=world.t, cells=self.map.cells)
        self.prims = Primitives(params, start)
        self.tracker = Tracker(params)
        rng = np.random.default_rng([seed, 0xD15])
        self.disturb = Disturbances(disturbance, n, rng)
        self.safety = SafetyMonitor(n, params.radius, CLEARANCE_THRESHOLD, NEAR_MISS)
        self.nominal = nominal_step(params)
        # LoRR delays: tick k is the time [k, k + 1) * tick_s.
        self.tick_s = self.nominal / params.ticks_per_action
        self.lorr = LorrDelays(disturbance, n, seed) if disturbance.lorr else None
        # Per robot: state, the node being executed and the nodes of a merged drive,
        # the nominal (grid) yaw, the profile clock, and until when it is frozen.
        self.state = np.zeros(n, dtype=np.int8)
        self.node = np.full(n, -1, dtype=np.int64)
        self.drive: list[list[int]] = [[] for _ in range(n)]
        self.merged = np.zeros(n, dtype=bool)  # driving more than one cell in one profile
        self.cells_done = np.zeros(n, dtype=np.int64)  # nodes of the drive finished so far
        self.yaw = start[:, 2].copy()
        self.clock = np.zeros(n)
        self.release_at = np.zeros(n)
        self.frozen_until = np.zeros(n)
        self.goal_times: list[float] = []  # simulated time of every physical goal
        self.adg_wait_s = 0.0
        self.t = 0.0
        self.pose_t: list[float] = []
        self.pose_log: list[np.ndarray] = []
        self.recorder = None
        if record_path is not None:
            from sjrl.physics.record import Recorder

            self.recorder = Recorder(record_path, self.map, params.cell, params.radius)

    # Planning --------------------------------------------------------------------------
    def _commit(self) -> None:
        world = self.world
        v0, o0 = world.pos.copy(), world.ori.copy()
        arrived = self.plan_step()
        self.adg.add_timestep(world.t - 1, v0, world.pos, o0, world.ori, arrived)
        if self.recorder is not None:
            self.recorder.log_plan(world.t, world.pos)

    def _plan_ahead(self) -> None:
        world = self.world
        if self.dispatch == "adg":
            while (
                world.t < self.steps
                and self.adg.horizon < self.adg.done_timesteps().min() + self.lead
            ):
                self._commit()
        else:  # timed: keep the plan one timestep ahead of the clock
            while world.t < self.steps and world.t * self.nominal <= self.t + self.nominal:
                self._commit()

    # Dispatch --------------------------------------------------------------------------
    def _lorr_delayed(self, t: float) -> np.ndarray:
        """[N] bool: robots in a LoRR delay at time ``t`` (none without the model)."""
        if self.lorr is None:
            return np.zeros(self.n, dtype=bool)
        return self.lorr.delayed_at(int(t / self.tick_s + 1e-9))

    def _dispatch_adg(self) -> None:
        idle = (self.state == IDLE_STATE) & ~self._lorr_delayed(self.t)
        ready = np.flatnonzero(idle & self.adg.ready_mask())
        if ready.size:
            nodes = self.adg.next_nodes()[ready]
            delay = self.disturb.action_delay(ready)
            groups = self.adg.group[nodes]
            for g in np.unique(groups[groups >= 0]):
                # A rotation cycle moves as one: one shared delay for all its members.
                delay[groups == g] = delay[groups == g].max()
            for robot, node in zip(ready, nodes, strict=True):
                self.adg.start(int(node))
                self.node[robot] = node
                self.drive[robot] = [int(node)]
            self.state[ready] = DELAYED
            self.release_at[ready] = self.t + delay
        released = np.flatnonzero((self.state == DELAYED) & (self.release_at <= self.t + 1e-9))
        for robot in released:
            self._begin(int(robot), self.clock[robot])

    def _dispatch_timed(self) -> None:
        adg = self.adg
        head = adg.next_nodes()
        running = (head >= 0) & adg.started[np.maximum(head, 0)]
        # The next action to start: after the running one, else the first unfinished.
        cand = np.where(running, adg.succ1[np.maximum(head, 0)], head)
        due = np.flatnonzero(
            (cand >= 0) & (adg.timestep[np.maximum(cand, 0)] * self.nominal <= self.t + 1e-9)
        )
        if due.size == 0:
            return
        delay = self.disturb.action_delay(due)
        for robot in due:
            robot, node = int(robot), int(cand[robot])
            if running[robot]:
                self._finish_current(robot, superseded=True)
            adg.start(node, force=True)
            self.node[robot] = node
            self.drive[robot] = [node]
            # The schedule, not where the robot actually is, anchors the reference.
            self._begin(robot, adg.timestep[node] * self.nominal)
        self.frozen_until[due] = np.maximum(self.frozen_until[due], self.t + delay)

    def _begin(self, robot: int, t0: float) -> None:
        """Start the primitive of the robot's current node at profile time ``t0``."""
        node = int(self.node[robot])
        adg = self.adg
        start = self._grid_pose(int(adg.from_vertex[node]), self.yaw[robot])
        if adg.kind[node] == MOVE:
            heading = self._heading(node)
            turn = wrap_angle(heading - self.yaw[robot])
            if abs(turn) > 1e-6:  # vertex models: turn in place first
                self.prims.start(robot, ROTATE, start[None], turn, t0)
                self.state[robot] = TURNING
                return
            if adg.group[node] >= 0 and self.dispatch == "adg":
                self.state[robot] = ALIGNED
                return
            self._drive(robot, t0)
        else:
            turn = wrap_angle(-adg.o_after[node] * math.pi / 2 - self.yaw[robot])
            self.prims.start(robot, ROTATE, start[None], turn, t0)
            self.state[robot] = TURNING

    def _drive(self, robot: int, t0: float) -> None:
        """Start the forward primitive of the robot's current (move) node."""
        node = int(self.node[robot])
        p = self.params
        start = self._grid_pose(int(self.adg.from_vertex[node]), self.yaw[robot])
        cells = 1
        if p.merge_forward and self.dispatch == "adg":
            self.drive[robot] = self._merge(robot, node)
            cells = len(self.drive[robot])  # later nodes start as cells are passed
            self.merged[robot] = cells > 1
        self.prims.start(robot, FORWARD, start[None], cells * p.cell, t0)
        self.state[robot] = DRIVING

    def _launch_cycles(self) -> None:
        """Start the drives of every rotation cycle whose members all face their moves."""
        aligned = np.flatnonzero(self.state == ALIGNED)
        for g in np.unique(self.adg.group[self.node[aligned]]):
            members = self.adg.agent[self.adg.group_members(int(g))]
            if (self.state[members] == ALIGNED).all():
                for robot in members:
                    self._drive(int(robot), self.clock[robot])

    def _merge(self, robot: int, node: int) -> list[int]:
        """The node and the following forward moves in the same direction that the ADG has
        already released (their other robots' actions are done): one drive."""
        adg = self.adg
        drive = [node]
        heading = self._heading(node)
        nxt = node
        while True:
            nxt = int(adg.succ1[nxt])
            if nxt < 0 or adg.kind[nxt] != MOVE or adg.group[nxt] >= 0:
                break
            if abs(wrap_angle(self._heading(nxt) - heading)) > 1e-6:
                break
            if any(not adg.finished[q] for q in adg.predecessors(nxt) if q != drive[-1]):
                break
            drive.append(nxt)
        return drive

    def _heading(self, node: int) -> float:
        """Yaw of a move from its from-vertex to its to-vertex."""
        a, b = self.map.cells[self.adg.from_vertex[node]], self.map.cells[self.adg.to_vertex[node]]
        return math.atan2(-(b[0] - a[0]), b[1] - a[1])

    def _grid_pose(self, vertex: int, yaw: float) -> np.ndarray:
        r, c = self.map.cells[vertex]
        return np.array([c * self.params.cell, -r * self.params.cell, yaw])

    # Completion ------------------------------------------------------------------------
    def _complete(self, poses: np.ndarray) -> None:
        moving = (self.state == TURNING) | (self.state == DRIVING)
        if not moving.any():
            return
        clock = self.clock if self.dispatch == "adg" else np.full(self.n, self.t)
        in_time = clock - self.prims.start_time >= self.prims.duration - 1e-9
        done = moving & in_time & reached(poses, self.prims.target_pose, self.params)
        # Merged drives let go of each cell as the robot passes its centre.
        if self.params.merge_forward and self.merged.any():
            self._pass_cells(poses, self.merged & ~done)
        for robot in np.flatnonzero(done):
            robot = int(robot)
            if self.state[robot] == TURNING:
                self.yaw[robot] = self.prims.target_pose[robot, 2]
                node = int(self.node[robot])
                if self.adg.kind[node] == MOVE:  # the turn before a vertex-model move
                    self._begin(robot, clock[robot])
                    continue
            self._finish_current(robot)

    def _pass_cells(self, poses: np.ndarray, driving: np.ndarray) -> None:
        """Finish each node of a merged drive once the robot has passed its cell centre."""
        start = self.prims.start_pose
        along = (poses[:, 0] - start[:, 0]) * np.cos(start[:, 2]) + (
            poses[:, 1] - start[:, 1]
        ) * np.sin(start[:, 2])
        passed = ((along + self.params.pos_tol) // self.params.cell).astype(np.int64)
        for robot in np.flatnonzero(driving & (passed > self.cells_done)):
            drive = self.drive[robot]
            while self.cells_done[robot] < min(passed[robot], len(drive) - 1):
                k = self.cells_done[robot]
                self.adg.finish(drive[k])
                if self.adg.goal[drive[k]]:
                    self.goal_times.append(self.t)
                self.adg.start(drive[k + 1])
                self.node[robot] = drive[k + 1]
                self.cells_done[robot] += 1

    def _finish_current(self, robot: int, superseded: bool = False) -> None:
        """Finish the robot's current node (and what is left of a merged drive).

        ``superseded``: timed dispatch starts the next action whatever happened; the goal
        of the interrupted one counts only if the robot is within half a cell of it.
        """
        node = int(self.node[robot])
        count_goal = True
        if superseded and self.adg.goal[node]:
            pose = self.fleet.poses()[robot]
            goal = self._grid_pose(int(self.adg.to_vertex[node]), 0.0)
            count_goal = math.hypot(pose[0] - goal[0], pose[1] - goal[1]) <= self.params.cell / 2
        for q in self.drive[robot]:
            if not self.adg.finished[q]:
                if not self.adg.started[q]:
                    self.adg.start(q)
                self.adg.finish(q)
                if self.adg.goal[q] and count_goal:
                    self.goal_times.append(self.t)
        # The nominal heading the plan gives after this action.
        if self.adg.kind[node] == MOVE:
            self.yaw[robot] = self._heading(node)
        else:
            self.yaw[robot] = -self.adg.o_after[node] * math.pi / 2
        self._to_idle(robot)

    def _to_idle(self, robot: int) -> None:
        self.state[robot] = IDLE_STATE
        self.node[robot] = -1
        self.drive[robot] = []
        self.merged[robot] = False
        self.cells_done[robot] = 0
        # No new primitive: a run-out profile holds its target pose at zero speed.

    # Main loop -------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        p = self.params
        dt = p.control_dt
        wall0 = time.perf_counter()
        planned = self.steps * self.nominal
        if self.dispatch == "adg":
            cap = TIME_CAP_FACTOR * planned + 60.0
        else:
            cap = planned + TIMED_GRACE_STEPS * self.nominal
        next_deadlock_check = DEADLOCK_CHECK_DT
        ticks, log_every = 0, max(1, round(POSE_LOG_DT / dt))
        self._log_pose(self.fleet.poses())
        incomplete = False
        while True:
            self._plan_ahead()
            if self.dispatch == "adg":
                self._dispatch_adg()
            else:
                self._dispatch_timed()
            done = self.adg.total_pending == 0 and (self.state == IDLE_STATE).all()
            if self.world.t >= self.steps and done:
                break
            if self.t > cap:
                incomplete = True
                break
            poses = self._control(dt)
            self._complete(poses)
            if self.dispatch == "adg":
                self._launch_cycles()
                waiting = (self.state == IDLE_STATE) & (self.adg.next_nodes() >= 0)
                self.adg_wait_s += dt * int(np.count_nonzero(waiting))
                if self.t >= next_deadlock_check:
                    next_deadlock_check += DEADLOCK_CHECK_DT
                    self.adg.check_deadlock(self.state != IDLE_STATE)
            else:
                waiting = np.zeros(self.n, dtype=bool)
            ticks += 1
            if ticks % log_every == 0:
                self._log_pose(poses)
            if self.recorder is not None:
                self.recorder.log_physics(
                    self.t, poses, self.world.goal, waiting, self.safety.clearance_now
                )
        wall = time.perf_counter() - wall0
        if self.recorder is not None:
            self.recorder.close()
        return self._figures(wall, planned, incomplete)

    def _log_pose(self, poses: np.ndarray) -> None:
        self.pose_t.append(self.t)
        self.pose_log.append(poses.astype(np.float32))

    def _control(self, dt: float) -> np.ndarray:
        """One control period: references, feedback, disturbances, physics, safety."""
        t = self.t
        stopped = self.disturb.stopped(t, dt) | (self.frozen_until > t) | self._lorr_delayed(t)
        if self.dispatch == "adg":
            rate = np.where(stopped, 0.0, self.disturb.speed_factor)
            self.clock += rate * dt
            clock = self.clock
        else:
            rate = np.ones(self.n)
            clock = np.full(self.n, t + dt)
        ref_pose, ref_v, ref_w, _ = self.prims.reference(clock)
        poses = self.fleet.poses()
        wheels = self.tracker.wheel_speeds(poses, ref_pose, ref_v * rate, ref_w * rate)
        if self.dispatch == "timed":
            # A slower robot cannot keep to the schedule: its wheels are capped.
            limit = self.params.wheel_limit * self.disturb.speed_factor
            wheels = np.clip(wheels, -limit[:, None], limit[:, None])
        wheels[stopped] = 0.0
        self.fleet.set_wheel_speeds(self.disturb.perturb(wheels))
        self.fleet.step(dt)
        self.t += dt
        poses = self.fleet.poses()
        pairs = self.fleet.robot_contacts()
        walls = self.fleet.obstacle_contacts()
        if walls.size:
            pairs = np.concatenate([pairs, np.stack([walls, np.full(walls.size, -1)], axis=1)])
        self.safety.observe(self.t, dt, poses[:, :2], pairs)
        return poses

    # Results ---------------------------------------------------------------------------
    def _figures(self, wall: float, planned: float, incomplete: bool) -> dict[str, Any]:
        sim, goals = self.t, len(self.goal_times)
        safety = self.safety.summary()
        return {
            "fidelity": self.params.fidelity,
            "dispatch": self.dispatch,
            "goals": goals,
            "goals_per_min": 60.0 * goals / sim if sim else 0.0,
            "throughput_per_nominal_step": goals * self.nominal / sim if sim else 0.0,
            "grid_throughput": self.world.throughput,
            "executed_over_planned": sim / planned if planned else 0.0,
            "sim_time_s": sim,
            "planned_time_s": planned,
            "nominal_step_s": self.nominal,
            "min_clearance_m": safety["min_clearance_m"],
            "time_below_clearance_s": safety["time_below_clearance_s"],
            "contacts": safety["contacts"],
            "near_misses": safety["near_misses"],
            "obstacle_contacts": safety["obstacle_contacts"],
            **self._time_course(sim),
            "adg_wait_s": self.adg_wait_s,
            "realtime_factor": sim / wall if wall else 0.0,
            "wall_s": wall,
            "incomplete": incomplete,
            **self._lorr_figures(),
        }

    def _lorr_figures(self) -> dict[str, Any]:
        """With the LoRR delay model: the tick length and every robot's delay intervals
        ([start_tick, end_tick], the kit's delayIntervals)."""
        if self.lorr is None:
            return {}
        return {"tick_s": self.tick_s, "delay_intervals": self.lorr.intervals()}

    def _time_course(self, sim: float) -> dict[str, Any]:
        """Goals per minute in windows of ``window`` nominal timesteps of physical time,
        the steady state (the second half of the run) and the decay ratio."""
        return goal_time_course(np.asarray(self.goal_times), sim, self.nominal, self.window)

    def save_poses(self, path: Path) -> None:
        """The pose log of docs/architecture.md section 7: t[K], pose[K, N, 3], radius, cell."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            path,
            t=np.asarray(self.pose_t),
            pose=np.stack(self.pose_log) if self.pose_log else np.zeros((0, self.n, 3)),
            radius=self.params.radius,
            cell=self.params.cell,
        )
