"""The ``ticks`` fidelity: the plan executed on the grid in integer ticks, as LoRR v3 does.

No MuJoCo and no geometry: every robot is a vertex (and an orientation) of the grid, and
every action lasts a whole number of ticks. The League of Robot Runners v3 simulator
(Start-Kit, src/ActionModel.cpp) gives each Forward or Rotate action ``agentCounter``
ticks and moves the agent when the last of them is done; a delayed agent waits, pausing
an action in progress. Here:

- each rotation node (CR, CCR) and each forward move of the ADG takes
  ``ticks_per_action`` ticks (``T``); a move of the vertex models that needs a turn first
  costs the turn's primitive and the drive's, ``2 T`` (the planar executor turns by 90 or
  180 degrees in one rotate primitive, then drives; each primitive is one action here).
  An action that starts at tick k and is never held finishes at the end of tick
  ``k + T - 1``, and whoever waits for it may start at tick ``k + T``;
- an action starts when the ADG releases it (``adg`` dispatch), or, under ``timed``, at
  its nominal tick ``t * T`` (plan step t; ``2 t T`` under the vertex models, whose
  timestep budgets a turn and a drive), ignoring the other robots, or as soon as the
  robot has finished its previous action if that is later (a grid robot cannot skip an
  action, so a late robot stays late instead of being cut off as under planar ``timed``);
- a tick lasts ``tick_s = nominal_step_s / T`` seconds (``/ 2T`` under the vertex models;
  the planar executor's nominal timestep, sjrl.physics.executor.nominal_step), so the
  figures read in physical time.

Disturbances, in ticks:

- LoRR delays (sjrl.physics.delays): a robot in a delay starts nothing and its action in
  progress pauses (the kit's rule);
- per-action delays: a drawn delay of s seconds holds the action's start for
  ``round(s / tick_s)`` ticks;
- speed factors: an action of a robot with factor f takes ``round(ticks / f)`` ticks;
- random stops: a robot stopped at some time during a tick does nothing in that tick;
- wheel noise has no effect: it is zero-mean noise per control period, which the planar
  tracking controller absorbs within an action, and there are no wheels here.

``[robot] merge_forward`` has no effect either: every forward move is one action.

Figures are those of the planar executor (:meth:`TickExecutor.run`), with ``None`` for
those that need geometry (clearance, contacts, near misses), and ``ticks`` (the run's
length) and ``tick_s``. State lives in arrays of shape [N], updated once per tick for all
robots; only ADG starts and finishes go node by node.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from sjrl.physics import adg as adg_module
from sjrl.physics.adg import ADG, MOVE
from sjrl.physics.delays import LorrDelays
from sjrl.physics.disturbances import Disturbances
from sjrl.physics.params import DisturbanceParams, RobotParams
from sjrl.timecourse import DEFAULT_WINDOW, time_course
from sjrl.world import World

# An adg run that needs this many times its planned duration (plus a minute) is stopped and
# reported as incomplete (sjrl.physics.executor uses the same cap).
TIME_CAP_FACTOR = 10.0
# Figures of the planar executor that need geometry: None here.
GEOMETRIC_FIGURES = (
    "min_clearance_m", "time_below_clearance_s", "contacts", "near_misses", "obstacle_contacts",
)  # fmt: skip
_DISTURBANCE_STREAM = 0xD15  # the planar executor's: the same speed factors and stops
# Direction code (E S W N = 0 1 2 3) of a cell step (d_row, d_col), indexed [d_row + 1,
# d_col + 1]; 3 where there is no step.
_DIRECTION = np.array([[3, 3, 3], [2, 3, 0], [3, 1, 3]])


def goal_time_course(
    goal_times: np.ndarray, sim: float, nominal: float, window: int
) -> dict[str, Any]:
    """Goals per minute in windows of ``window`` nominal timesteps of physical time, the
    steady state (the second half of the run) and the decay ratio, from the physical times
    (s) of the goals of a run ``sim`` seconds long."""
    bins = max(1, math.ceil(sim / nominal))
    step = np.minimum((np.asarray(goal_times) / nominal).astype(np.int64), bins - 1)
    goals = np.bincount(step, minlength=bins)
    no_stall_check = np.ones(bins, dtype=bool)  # the ADG deadlock check covers stalls
    course = time_course(goals, no_stall_check, np.zeros(0), window)
    per_min = 60.0 / nominal
    return {
        "goals_per_min_windows": [w * per_min for w in course.windows],
        "steady_goals_per_min": course.steady * per_min,
        "physical_decay_ratio": course.decay,
    }


class TickExecutor:
    """One run of the ticks fidelity; the same arguments as the planar
    :class:`~sjrl.physics.executor.Executor` but ``nominal_s``, the seconds of a nominal
    timestep (``executor.nominal_step(params, world.model.rotates)``), and no recording."""

    def __init__(
        self,
        world: World,
        plan_step: Callable[[], np.ndarray],
        params: RobotParams,
        disturbance: DisturbanceParams,
        nominal_s: float,
        dispatch: str = "adg",
        lead: int = 10,
        steps: int = 512,
        seed: int = 0,
        window: int = DEFAULT_WINDOW,
    ) -> None:
        if dispatch not in ("adg", "timed"):
            raise ValueError(f"TickExecutor: dispatch must be adg or timed, got {dispatch!r}")
        self.world, self.plan_step, self.params = world, plan_step, params
        self.dispatch, self.lead, self.steps, self.window = dispatch, lead, steps, window
        self.n = n = world.num_agents
        self.cells = world.map.cells
        self.per_action = params.ticks_per_action
        # A timestep is one action under the rotation models, two (a turn, then the
        # drive) under the vertex models (executor.nominal_step).
        self.per_step = self.per_action * (1 if world.model.rotates else 2)
        self.nominal = nominal_s
        self.tick_s = nominal_s / self.per_step
        self.adg = ADG(n, world.pos, t0=world.t, cells=self.cells)
        rng = np.random.default_rng([seed, _DISTURBANCE_STREAM])
        self.disturb = Disturbances(disturbance, n, rng)
        self.lorr = LorrDelays(disturbance, n, seed) if disturbance.lorr else None
        # Per robot: the node in progress (-1: idle), its ticks of motion still to do, the
        # ticks its per-action delay still holds it, the orientation it faces and the one
        # it will face when the node is done.
        self.node = np.full(n, -1, dtype=np.int64)
        self.work = np.zeros(n, dtype=np.int64)
        self.hold = np.zeros(n, dtype=np.int64)
        self.heading = np.asarray(world.ori, dtype=np.int64).copy()
        self.heading_after = self.heading.copy()
        self.tick = 0  # ticks simulated so far
        self._compact_at = adg_module.COMPACT_NODES
        self._fields()
        self._never_blocked = np.zeros(n, dtype=bool)
        self.goal_ticks: list[int] = []  # the tick at whose end each goal was reached
        self.wait_ticks = 0  # robot-ticks idle, waiting for an ADG dependency

    # Planning --------------------------------------------------------------------------
    def _commit(self) -> None:
        world = self.world
        v0, o0 = world.pos.copy(), world.ori.copy()
        arrived = self.plan_step()
        self.adg.add_timestep(world.t - 1, v0, world.pos, o0, world.ori, arrived)
        if self.adg.num_nodes >= self._compact_at:
            self._compact()
        self._fields()

    def _compact(self) -> None:
        """Drop the ADG's finished nodes, as the planar executor does, and renumber the
        nodes in progress."""
        held = self.node[self.node >= 0]
        shift = self.adg.compact(keep_from=int(held.min()) if held.size else None)
        if shift:
            self.node[self.node >= 0] -= shift
        # Compacting costs the unfinished part of the graph: not more often than it doubles.
        self._compact_at = max(adg_module.COMPACT_NODES, 2 * self.adg.num_nodes)

    def _fields(self) -> None:
        """Views of the ADG's fixed node fields, taken once per commit (not per tick)."""
        adg = self.adg
        self._kind, self._timestep, self._group = adg.kind, adg.timestep, adg.group
        self._from, self._to = adg.from_vertex, adg.to_vertex
        self._o_after, self._goal = adg.o_after, adg.goal

    def _plan_ahead(self) -> None:
        world = self.world
        if self.dispatch == "adg":
            while (
                world.t < self.steps
                and self.adg.horizon < self.adg.done_timesteps().min() + self.lead
            ):
                self._commit()
        else:  # timed: keep the plan one timestep ahead of the clock
            while world.t < self.steps and world.t * self.per_step <= self.tick + self.per_step:
                self._commit()

    # One tick --------------------------------------------------------------------------
    def _blocked(self) -> np.ndarray:
        """[N] bool: robots that may do nothing in this tick (LoRR delay, random stop)."""
        blocked = self._never_blocked
        if self.disturb.params.stop_rate > 0:
            blocked = self.disturb.stopped(self.tick * self.tick_s, self.tick_s)
        if self.lorr is not None:
            blocked = blocked | self.lorr.delayed_at(self.tick)
        return blocked

    def _dispatch(self, blocked: np.ndarray) -> int:
        """Start the next action of every idle, unblocked robot that may start it now; the
        number of idle robots that have a next action and do not start it."""
        adg = self.adg
        head = adg.next_nodes()
        waiting = (self.node < 0) & (head >= 0)
        free = waiting & ~blocked
        if self.dispatch == "adg":
            start = free & adg.ready_mask()
            if adg.num_groups:
                self._keep_cycles_together(start, head)
            robots = np.flatnonzero(start)
        else:
            robots = np.flatnonzero(free)
            robots = robots[self._timestep[head[robots]] * self.per_step <= self.tick]
        left = int(np.count_nonzero(waiting)) - robots.size
        if robots.size == 0:
            return left
        nodes = head[robots]
        for node in nodes:
            # adg: ready_mask has checked the dependencies; timed ignores them.
            adg.start(int(node), force=True)
        self.node[robots] = nodes
        self.work[robots] = self._action_ticks(robots, nodes)
        self.hold[robots] = self._delay_ticks(robots, nodes)
        return left

    def _keep_cycles_together(self, start: np.ndarray, head: np.ndarray) -> None:
        """A rotation cycle starts as one: drop its members from ``start`` unless all of
        them start (a member may be blocked by a delay or a stop)."""
        group = self._group[np.maximum(head, 0)]
        for g in np.unique(group[start & (group >= 0)]):
            members = self.adg.agent[self.adg.group_members(int(g))]
            if not start[members].all():
                start[members] = False

    def _action_ticks(self, robots: np.ndarray, nodes: np.ndarray) -> np.ndarray:
        """Ticks of motion of each robot's new node; notes the heading it leaves the robot
        with in ``heading_after``."""
        moves = self._kind[nodes] == MOVE
        # The direction of a move from its cells (a rotation's delta is 0 and its heading
        # after is its o_after).
        delta = self.cells[self._to[nodes]] - self.cells[self._from[nodes]]
        direction = _DIRECTION[delta[:, 0] + 1, delta[:, 1] + 1]
        self.heading_after[robots] = np.where(moves, direction, self._o_after[nodes])
        turns = moves & (direction != self.heading[robots])  # vertex models: turn, then drive
        ticks = self.per_action * (1 + turns)
        if self.disturb.params.speed_min == 1:
            return ticks
        factor = self.disturb.speed_factor[robots]
        return np.maximum(1, np.rint(ticks / factor)).astype(np.int64)

    def _delay_ticks(self, robots: np.ndarray, nodes: np.ndarray) -> np.ndarray:
        """Ticks each robot's per-action delay holds its new action (a rotation cycle's
        members share their longest)."""
        if self.disturb.params.delay_prob == 0:
            return np.zeros(robots.size, dtype=np.int64)
        hold = np.rint(self.disturb.action_delay(robots) / self.tick_s).astype(np.int64)
        group = self._group[nodes]
        for g in np.unique(group[group >= 0]):
            hold[group == g] = hold[group == g].max()
        return hold

    def _advance(self, blocked: np.ndarray) -> None:
        """One tick of work for every robot with an action; finish those that are done."""
        active = self.node >= 0
        holding = active & (self.hold > 0)
        self.hold[holding] -= 1
        moving = active & ~holding & ~blocked
        self.work[moving] -= 1
        done = np.flatnonzero(moving & (self.work == 0))
        if done.size == 0:
            return
        nodes = self.node[done]
        for node in nodes:
            self.adg.finish(int(node))
        goals = int(np.count_nonzero(self._goal[nodes]))
        self.goal_ticks.extend([self.tick] * goals)
        self.heading[done] = self.heading_after[done]
        self.node[done] = -1

    # Main loop -------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Execute every planned timestep; the ``physical`` figures of the run."""
        wall0 = time.perf_counter()
        planned = self.steps * self.nominal
        cap = math.ceil((TIME_CAP_FACTOR * planned + 60.0) / self.tick_s)
        incomplete = False
        while True:
            self._plan_ahead()
            blocked = self._blocked()
            waiting = self._dispatch(blocked)
            if self.world.t >= self.steps and self.adg.total_pending == 0:
                break  # no node left: every robot is idle
            if self.tick >= cap:
                incomplete = True
                break
            if self.dispatch == "adg":
                self.wait_ticks += waiting
            self._advance(blocked)
            self.tick += 1
            if self.dispatch == "adg" and self.tick % self.per_action == 0:
                self.adg.check_deadlock(self.node >= 0)
        return self._figures(time.perf_counter() - wall0, planned, incomplete)

    def _figures(self, wall: float, planned: float, incomplete: bool) -> dict[str, Any]:
        sim, goals = self.tick * self.tick_s, len(self.goal_ticks)
        goal_times = (np.asarray(self.goal_ticks, dtype=np.float64) + 1.0) * self.tick_s
        figures = {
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
            **dict.fromkeys(GEOMETRIC_FIGURES),
            **goal_time_course(goal_times, sim, self.nominal, self.window),
            "adg_wait_s": self.wait_ticks * self.tick_s,
            "realtime_factor": sim / wall if wall else 0.0,
            "wall_s": wall,
            "incomplete": incomplete,
            "ticks": self.tick,
            "tick_s": self.tick_s,
        }
        if self.lorr is not None:
            figures["delay_intervals"] = self.lorr.intervals()
        return figures
