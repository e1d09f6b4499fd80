"""Physical execution: planner -> ADG -> controllers -> MuJoCo, with physical goal counting.

The discrete planner commits timesteps into the World; every committed timestep adds its
non-wait actions to the Action Dependency Graph; robots start an action as soon as the
ADG releases it (``adg`` dispatch) or at its nominal clock time whatever happened before
(``timed`` dispatch, open loop — what execution without ADG gives). Each action becomes a
motion primitive (forward one cell, rotate by 90 degrees; a vertex-model move that needs
a turn rotates first); a feedback controller tracks it and MuJoCo integrates the robots.

The nominal duration of a timestep (``nominal_step_s``, :func:`nominal_step`) is one
that the model's actions can keep: the longer of the forward-one-cell and the
rotate-by-90-degree primitives under the rotation models, two of them under the vertex
models (whose moves may turn first); ``timed`` dispatch starts the action of timestep t
at ``t * nominal_step_s``, and "planned duration" means ``steps * nominal_step_s``.
Waits in the plan cost no physical time under ``adg`` dispatch. A goal counts when the
robot physically finishes the action that brings it onto the goal vertex. With ``lead``
the planner runs at most that many timesteps ahead of the slowest robot.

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
from numba import njit

from sjrl.errors import ScenarioError
from sjrl.physics import adg as adg_module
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
# Distance from robot to reference at every control tick: over all robots and ticks.
TRACKING_FIGURES = ("tracking_error_mean_m", "tracking_error_max_m")
NEAR_MISS = 0.05  # m
# An adg run that needs TIME_CAP_FACTOR times its planned duration (plus a minute) is
# stopped and reported as incomplete, so that robots wedged against each other cannot hang
# a sweep. A timed run keeps its schedule: it ends this many nominal timesteps after the
# schedule at the latest.
TIMED_GRACE_STEPS = 5

# Robot states.
# ALIGNED: a member of a rotation cycle that faces its move and waits for the others, so
# that the whole cycle drives off together (a member still turning would be run into).
# The two moving states come last: moving = state >= TURNING.
IDLE_STATE, DELAYED, ALIGNED, TURNING, DRIVING = 0, 1, 2, 3, 4


def nominal_step(params: RobotParams, rotates: bool = True) -> float:
    """Seconds of a nominal timestep, one that every action of the model can keep.

    Under the rotation models an action is one primitive: the longer of forward one cell
    and rotate 90 deg (an *action*'s time). Under the vertex models a move may have to
    turn in place first, by 90 or 180 degrees, so a timestep budgets two actions, or a
    180-degree turn and the drive where that is longer: open-loop ``timed`` dispatch of a
    vertex model then keeps to its schedule instead of running late into its neighbours.
    The durations of sjrl.physics.motion's profiles (``primitive_durations``), timed here
    with ruckig directly, so that the ticks fidelity needs no MuJoCo.
    """
    drive = _rest_to_rest(params.cell, params.v_max, params.a_max, params.jerk_max)
    yaw = (params.yaw_rate_max, params.yaw_acc_max, params.yaw_jerk_max)
    action = max(drive, _rest_to_rest(math.pi / 2, *yaw))
    if rotates:
        return action
    return max(2 * action, drive + _rest_to_rest(math.pi, *yaw))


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
        nominal = nominal_step(params, world.model.rotates)
        ticks = TickExecutor(world, plan_step, params, disturbance, nominal, **options)
        # No physical reference to track on the grid: the tracking figures are n/a.
        return {**ticks.run(), **dict.fromkeys(TRACKING_FIGURES)}
    return Executor(world, plan_step, params, disturbance, poses_path=poses_path, **options).run()


def _load_simulation() -> None:
    """Import the MuJoCo side into this module's namespace, on the first Executor: the
    ticks fidelity runs without mujoco."""
    global FORWARD, ROTATE, Primitives, Tracker, track, make_fleet, grid_pose, wrap_angle
    from sjrl.physics.motion import FORWARD, ROTATE, Primitives, Tracker, track
    from sjrl.physics.robot import grid_pose, make_fleet, wrap_angle


class Executor:
    """One physical run. Robot state lives in arrays of shape [N]; events (an action
    starts, a primitive ends) touch only the robots concerned.

    The work of every control tick is a handful of compiled passes over the robots
    (references and tracking, MuJoCo's state, completion, clearances: sjrl.physics.motion,
    robot and safety) and a few numpy tests that find the robots with an event; only
    those run Python code of their own. With ``poses_path`` the pose log streams to
    that file (:class:`~sjrl.physics.record.PoseLog`); without it nothing is kept.
    """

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
        poses_path: Path | None = None,
    ) -> None:
        _load_simulation()
        self.world, self.plan_step, self.params = world, plan_step, params
        self.dispatch, self.lead, self.steps, self.window = dispatch, lead, steps, window
        n = world.num_agents
        self.n = n
        self.map = world.map
        start = grid_pose(self.map.cells[world.pos], world.ori, params.cell)
        self.groups = _fidelity_groups(params, n)
        self.fleet = make_fleet(self.map, start, params)
        self.adg = ADG(n, world.pos, t0=world.t, cells=self.map.cells)
        self.prims = Primitives(params, start)
        self.tracker = Tracker(params)
        rng = np.random.default_rng([seed, 0xD15])
        self.disturb = Disturbances(disturbance, n, rng)
        self.safety = SafetyMonitor(
            n, params.radius, CLEARANCE_THRESHOLD, NEAR_MISS, groups=self.groups or None
        )
        # Per fidelity group of a mixed fleet: tracking error sum and largest value.
        self._group_errors = {name: np.zeros(2) for name in self.groups}
        self.nominal = nominal_step(params, world.model.rotates)
        self._drive_s = _rest_to_rest(params.cell, params.v_max, params.a_max, params.jerk_max)
        # LoRR delays: tick k is the time [k, k + 1) * tick_s, ticks_per_action ticks to
        # an action.
        self.tick_s = nominal_step(params) / params.ticks_per_action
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
        self._compact_at = adg_module.COMPACT_NODES
        # Tracking error, robot to the reference it was driven to at every control tick: sum,
        # largest; samples; the references of the latest tick.
        self._errors = np.zeros(2)
        self._error_samples = 0
        self._last_ref = np.ascontiguousarray(start[:, :2])
        self.adg_wait_s = 0.0
        self.t = 0.0
        # Per vertex, as Python numbers for the event code: (row, col) and the grid position.
        self._rc = self.map.cells.tolist()
        self._xy = [(c * params.cell, -r * params.cell) for r, c in self._rc]
        # The heading of a move by its (row, col) step: dr, dc in -1..1 -> [3 * (dr + 1) + dc + 1].
        self._headings = [math.atan2(-dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)]
        self._poses = self.fleet.poses()  # after the latest physics step
        self._next_release = math.inf  # the earliest release_at of a DELAYED robot (adg)
        self.recorder = None
        if record_path is not None:
            from sjrl.physics.record import Recorder

            self.recorder = Recorder(record_path, self.map, params.cell, params.radius)
        self.pose_log = None
        if poses_path is not None:
            from sjrl.physics.record import PoseLog

            self.pose_log = PoseLog(poses_path, n, params.radius, params.cell)
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile the per-tick kernels (or load them from numba's cache) before the clock
        of :meth:`run` starts: every call here leaves the run's state as it was."""
        self.fleet.set_wheel_speeds(np.zeros((self.n, 2)))  # at rest already
        self._poses = self.fleet.poses()
        rate = self.disturb.speed_factor
        track(self.prims, self.tracker, self.clock.copy(), rate, self._poses, 0.0, np.zeros(2),
              self._last_ref.copy())  # fmt: skip
        self.prims.completed(self.clock, self._poses, self.state >= TURNING)
        self.adg.ready_agents(self.state == IDLE_STATE)
        self.adg.min_done_timestep()
        _tally(self.state, self.adg.heads)
        if self.params.merge_forward:
            self._pass_cells(self._poses, self.merged)  # nobody has a merged drive yet
        for exact in (True, False):
            monitor = SafetyMonitor(self.n, self.params.radius, exact=exact)
            monitor.observe(0.0, 0.0, self._poses[:, :2])

    # Planning --------------------------------------------------------------------------
    def _commit(self) -> None:
        world = self.world
        v0, o0 = world.pos.copy(), world.ori.copy()
        arrived = self.plan_step()
        self.adg.add_timestep(world.t - 1, v0, world.pos, o0, world.ori, arrived)
        if self.adg.num_nodes >= self._compact_at:
            self._compact()
        if self.recorder is not None:
            self.recorder.log_plan(world.t, world.pos)

    def _compact(self) -> None:
        """Drop the ADG's finished nodes (a lifelong run would keep them all) and renumber
        the node ids held here."""
        held = [drive[0] for drive in self.drive if drive]
        shift = self.adg.compact(keep_from=min(held, default=None))
        if shift:
            self.node[self.node >= 0] -= shift
            self.drive = [[q - shift for q in drive] for drive in self.drive]
        # Compacting costs the unfinished part of the graph: not more often than it doubles.
        self._compact_at = max(adg_module.COMPACT_NODES, 2 * self.adg.num_nodes)

    def _plan_ahead(self) -> None:
        world = self.world
        if self.dispatch == "adg":
            while (
                world.t < self.steps and self.adg.horizon < self.adg.min_done_timestep() + self.lead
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
        idle = self.state == IDLE_STATE
        if self.lorr is not None:
            idle &= ~self._lorr_delayed(self.t)
        ready, nodes = self.adg.start_ready(idle)
        if ready.size:
            delay = self.disturb.action_delay(ready)
            if self.adg.num_groups:
                groups = self.adg.group[nodes]
                for g in np.unique(groups[groups >= 0]):
                    # A rotation cycle moves as one: one shared delay for all its members.
                    delay[groups == g] = delay[groups == g].max()
            self.node[ready] = nodes
            self.release_at[ready] = self.t + delay
            now = self.release_at[ready] <= self.t + 1e-9
            for robot, node, go in zip(ready.tolist(), nodes.tolist(), now.tolist(), strict=True):
                self.drive[robot] = [node]
                if go:  # no delay: the action starts at once
                    self._begin(robot, self.clock[robot])
                else:
                    self.state[robot] = DELAYED
                    self._next_release = min(self._next_release, self.release_at[robot])
        if self.t + 1e-9 >= self._next_release:  # some delay is over
            delayed = self.state == DELAYED
            due = delayed & (self.release_at <= self.t + 1e-9)
            for robot in np.flatnonzero(due).tolist():
                self._begin(robot, self.clock[robot])
            waiting = self.release_at[delayed & ~due]
            self._next_release = waiting.min() if waiting.size else math.inf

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
        yaw = self.yaw[robot]
        start = self._grid_pose(adg.from_vertex[node], yaw)
        if adg.kind[node] == MOVE:
            turn = _wrap(self._heading(node) - yaw)
            if abs(turn) > 1e-6:  # vertex models: turn in place first
                self.prims.start(robot, ROTATE, start, turn, t0)
                self.state[robot] = TURNING
                return
            if adg.group[node] >= 0 and self.dispatch == "adg":
                self.state[robot] = ALIGNED
                return
            self._drive(robot, self._drive_start(node, t0))
        else:
            turn = _wrap(-adg.o_after[node] * math.pi / 2 - yaw)
            self.prims.start(robot, ROTATE, start, turn, t0)
            self.state[robot] = TURNING

    def _drive_start(self, node: int, t0: float) -> float:
        """When a move's drive starts: at ``t0``, but under ``timed`` dispatch of a vertex
        model every drive of a timestep starts once its turns are done, and ends with the
        timestep: a robot that follows another into its cell then drives behind it
        instead of into it while the other still turns."""
        if self.dispatch == "adg" or self.world.model.rotates:
            return t0
        return max(t0, (self.adg.timestep[node] + 1) * self.nominal - self._drive_s)

    def _drive(self, robot: int, t0: float) -> None:
        """Start the forward primitive of the robot's current (move) node."""
        node = int(self.node[robot])
        p = self.params
        start = self._grid_pose(self.adg.from_vertex[node], self.yaw[robot])
        cells = 1
        if p.merge_forward and self.dispatch == "adg":
            self.drive[robot] = self._merge(robot, node)
            cells = len(self.drive[robot])  # later nodes start as cells are passed
            self.merged[robot] = cells > 1
        self.prims.start(robot, FORWARD, start, cells * p.cell, t0)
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
        a, b = self._rc[self.adg.from_vertex[node]], self._rc[self.adg.to_vertex[node]]
        return self._headings[3 * (b[0] - a[0] + 1) + b[1] - a[1] + 1]

    def _grid_pose(self, vertex: int, yaw: float) -> tuple[float, float, float]:
        x, y = self._xy[vertex]
        return (x, y, float(yaw))

    # Completion ------------------------------------------------------------------------
    def _complete(self, poses: np.ndarray) -> None:
        clock = self.clock if self.dispatch == "adg" else np.full(self.n, self.t)
        done = self.prims.completed(clock, poses, self.state >= TURNING)
        # Merged drives let go of each cell as the robot passes its centre.
        if self.params.merge_forward:
            self._pass_cells(poses, done)
        for robot in np.flatnonzero(done).tolist():
            if self.state[robot] == TURNING:
                self.yaw[robot] = self.prims.target_pose[robot, 2]
                node = int(self.node[robot])
                if self.adg.kind[node] == MOVE:  # the turn before a vertex-model move
                    self._begin(robot, clock[robot])
                    continue
            self._finish_current(robot)

    def _pass_cells(self, poses: np.ndarray, done: np.ndarray) -> None:
        """Finish each node of a merged drive once the robot has passed its cell centre
        (the robots of merged drives that did not complete their whole drive now)."""
        passed = np.empty(self.n, dtype=np.int64)
        passing = _passing(poses, self.prims.start_pose, self.merged, done, self.cells_done,
                           self.params.pos_tol, self.params.cell, passed)  # fmt: skip
        for robot in passing.tolist():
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
            pose = self._poses[robot]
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
        self._log_pose(self._poses)
        incomplete = False
        try:
            while True:
                self._plan_ahead()
                if self.dispatch == "adg":
                    self._dispatch_adg()
                else:
                    self._dispatch_timed()
                if self.world.t >= self.steps and self._all_done():
                    break
                if self.t > cap:
                    incomplete = True
                    break
                poses = self._control(dt)
                self._complete(poses)
                if self.dispatch == "adg":
                    waiting, aligned = _tally(self.state, self.adg.heads)
                    if aligned:  # (launching turns ALIGNED robots into DRIVING ones, not idle)
                        self._launch_cycles()
                    self.adg_wait_s += dt * waiting
                    if self.t >= next_deadlock_check:
                        next_deadlock_check += DEADLOCK_CHECK_DT
                        self.adg.check_deadlock(self.state != IDLE_STATE)
                ticks += 1
                if ticks % log_every == 0:
                    self._log_pose(poses)
                if self.recorder is not None:
                    self._record(poses)
        except BaseException:
            if self.pose_log is not None:
                self.pose_log.discard()
            raise
        wall = time.perf_counter() - wall0
        if self.recorder is not None:
            self.recorder.close()
        if self.pose_log is not None:
            self.pose_log.close()
        return self._figures(wall, planned, incomplete)

    def _record(self, poses: np.ndarray) -> None:
        if self.dispatch == "adg":
            waiting = (self.state == IDLE_STATE) & (self.adg.heads >= 0)
        else:
            waiting = np.zeros(self.n, dtype=bool)
        self.recorder.log_physics(
            self.t, poses, self.world.goal, waiting, self.safety.clearance_now
        )

    def _all_done(self) -> bool:
        """Every committed action executed and every robot idle."""
        return self.adg.total_pending == 0 and bool((self.state == IDLE_STATE).all())

    def _log_pose(self, poses: np.ndarray) -> None:
        if self.pose_log is not None:
            self.pose_log.append(self.t, poses)

    def _stopped(self, t: float, dt: float) -> np.ndarray | None:
        """[N] bool: robots frozen during this control period (random stops, timed delays,
        LoRR delays); None when no robot can be."""
        stopped = None
        if self.disturb.has_stops:
            stopped = self.disturb.stopped(t, dt)
        if self.dispatch == "timed":  # timed delays freeze robots while the schedule runs
            frozen = self.frozen_until > t
            stopped = frozen if stopped is None else stopped | frozen
        if self.lorr is not None:
            delayed = self._lorr_delayed(t)
            stopped = delayed if stopped is None else stopped | delayed
        return stopped

    def _control(self, dt: float) -> np.ndarray:
        """One control period: references, feedback, disturbances, physics, safety."""
        t = self.t
        stopped = self._stopped(t, dt)
        # The poses have not changed since the latest physics step.
        if self.dispatch == "adg":  # the profile clocks run at the robots' speed factors
            speed = self.disturb.speed_factor
            rate = speed if stopped is None else np.where(stopped, 0.0, speed)
            clock, advance = self.clock, dt
        else:
            clock, rate, advance = np.full(self.n, t + dt), np.ones(self.n), 0.0
        for name, ids in self.groups.items():  # (mixed fleets only) as track measures it
            error = np.hypot(*(self._last_ref[ids] - self._poses[ids, :2]).T)
            self._group_errors[name] += (error.sum(), 0.0)
            self._group_errors[name][1] = max(self._group_errors[name][1], error.max())
        wheels = track(self.prims, self.tracker, clock, rate, self._poses, advance, self._errors,
                       self._last_ref)  # fmt: skip
        self._error_samples += self.n
        if self.dispatch == "timed":
            # A slower robot cannot keep to the schedule: its wheels are capped.
            limit = self.params.wheel_limit * self.disturb.speed_factor
            wheels = np.clip(wheels, -limit[:, None], limit[:, None])
        if stopped is not None:
            wheels[stopped] = 0.0
        if self.disturb.params.wheel_noise:
            wheels = self.disturb.perturb(wheels)
        self.fleet.set_wheel_speeds(wheels)
        self.fleet.step(dt)
        self.t += dt
        self._poses = poses = self.fleet.poses()
        self.safety.observe(self.t, dt, poses[:, :2], self.fleet.contact_pairs())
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
            "tracking_error_mean_m": float(self._errors[0] / max(1, self._error_samples)),
            "tracking_error_max_m": float(self._errors[1]),
            **self._time_course(sim),
            "adg_wait_s": self.adg_wait_s,
            "realtime_factor": sim / wall if wall else 0.0,
            "wall_s": wall,
            "incomplete": incomplete,
            **self._lorr_figures(),
            **self._group_figures(),
        }

    def _group_figures(self) -> dict[str, Any]:
        """A mixed fleet's figures per fidelity group (``groups``: wheels, planar)."""
        if not self.groups:
            return {}
        groups = self.safety.group_summary()
        samples = max(1, self._error_samples // self.n)  # control ticks
        for name, ids in self.groups.items():
            total, largest = self._group_errors[name]
            groups[name]["tracking_error_mean_m"] = float(total / (samples * len(ids)))
            groups[name]["tracking_error_max_m"] = float(largest)
        return {"groups": groups}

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


def _fidelity_groups(params: RobotParams, n: int) -> dict[str, np.ndarray]:
    """Robot ids per fidelity of a mixed fleet (``[robot] wheels_robots``); {} without."""
    ids = params.wheels_robots
    if not ids:
        return {}
    if len(ids) > n or max(ids) >= n:
        what = f"{len(ids)} robots" if len(ids) > n else f"robot id {max(ids)}"
        raise ScenarioError(
            f"names {what} but the run has {n} robots (ids 0..{n - 1})",
            table="robot",
            key="wheels_robots",
        )
    wheels = np.zeros(n, dtype=bool)
    wheels[list(ids)] = True
    groups = {"wheels": np.flatnonzero(wheels), "planar": np.flatnonzero(~wheels)}
    return {name: robots for name, robots in groups.items() if robots.size}


def _wrap(a: float) -> float:
    """wrap_angle of one angle as a float (Python's % is numpy's mod, bit for bit)."""
    return math.pi - (math.pi - a) % (2 * math.pi)


@njit(cache=True)
def _tally(state: np.ndarray, heads: np.ndarray) -> tuple[int, bool]:
    """Robots idle with a next action (waiting for the ADG), and whether any is ALIGNED."""
    waiting, aligned = 0, False
    for i in range(state.size):
        waiting += state[i] == IDLE_STATE and heads[i] >= 0
        aligned |= state[i] == ALIGNED
    return waiting, aligned


@njit(cache=True)
def _passing(poses, start_pose, merged, done, cells_done, pos_tol, cell, passed) -> np.ndarray:
    """Robots of a merged drive, not done with it, that have passed another cell centre;
    ``passed [N]`` gets the number of cells each has passed (numpy's arithmetic: the
    distance along the drive's start heading, floor-divided by the cell)."""
    out = np.empty(merged.size, dtype=np.int64)
    k = 0
    for i in range(merged.size):
        if not merged[i] or done[i]:
            continue
        yaw = start_pose[i, 2]
        along = (poses[i, 0] - start_pose[i, 0]) * np.cos(yaw) + (
            poses[i, 1] - start_pose[i, 1]
        ) * np.sin(yaw)
        passed[i] = np.int64((along + pos_tol) // cell)
        if passed[i] > cells_done[i]:
            out[k] = i
            k += 1
    return out[:k]
