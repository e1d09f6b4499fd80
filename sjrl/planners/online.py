"""Online guidance: edge costs that follow the traffic of the fleet.

A fixed guidance graph routes every agent along the same cheapest corridors, and in long
runs the fleet jams there (BENCHMARKS.md, steady state). Online guidance makes the
planner's graph its base graph plus one or both of two congestion terms, each refreshed
at its own period:

- **waits** (``period``, ``weight``): the congestion the fleet met, ``weight`` times the
  mean number of agents that waited at each edge's target vertex per timestep over the
  last period (``World.wait_count``). After online guidance graph optimisation (Zang et
  al., AAAI 2025), with a fixed update rule instead of a learned one; the seed paper
  names online guidance as its future work.
- **flow** (``flow_period``, ``flow_weight``): the traffic the fleet is about to make,
  ``flow_weight`` times the number of agents whose path to their goal under the current
  costs runs the other way along the edge within their next ``FLOW_HORIZON`` moves
  (contraflow). Head-on traffic in a corridor is what jams it under the robust
  constraint, and a cost on the reverse of the planned flow sorts the corridors into
  lanes. After traffic flow optimisation for lifelong MAPF (Chen et al., AAAI 2024),
  there with a path per agent, here through the goals' shared cost-to-go rows.

Each estimate is averaged over its updates, keeping the share ``memory`` of the last
estimate at each update (default ``MEMORY``: weights halving per update), so that the
costs follow the traffic without chasing it back and forth.
The heuristic follows the new costs: the planner gets a table of its own for them, and
before each timestep's plan the rows of the goals agents have are computed if missing or
older than the costs. Every agent thus plans with its goal's row for the current costs,
the same plan as with a whole table rebuilt at each update, but only the goals in use
are searched (a row of the rotation state graph is one bucket-queue Dijkstra; see
sjrl.guidance), each only as far as its agent needs until a read goes beyond. It draws
no random numbers: runs stay reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from sjrl.guidance import HeuristicTable, compile_search

DEFAULT_WEIGHT = 10.0  # per agent waiting per timestep
# Per agent planning the reverse move (BENCHMARKS.md: 5 and 10 let Paris decay).
DEFAULT_FLOW_WEIGHT = 2.5
# How many moves ahead an agent's planned path counts in the flow estimate.
FLOW_HORIZON = 32
# The share of the previous congestion estimate kept at each update, by default. Without
# memory (0) the costs swing: a jam's corridor empties once it is expensive, and the
# traffic returns (BENCHMARKS.md: steady state 1.13-1.41 against 1.58-1.66 with 0.5). A
# longer one (0.8) holds Paris_1_256_small better but costs random-32-32-10 and
# empty-32-32 4-7% of their steady state (fourteenth section), so 0.5 stays the default.
MEMORY = 0.5
# The reverse of direction d (E, S, W, N).
OPPOSITE = np.array([2, 3, 0, 1])


@dataclass(frozen=True)
class OnlineGuidance:
    """How often (timesteps; 0: never) and how strongly each congestion term updates the
    graph: observed waits (``period``, ``weight``) and planned flow (``flow_period``,
    ``flow_weight``), and the share of each estimate kept at an update (``memory``, in
    [0, 1)). At least one period is positive."""

    period: int = 0
    weight: float = DEFAULT_WEIGHT
    flow_period: int = 0
    flow_weight: float = DEFAULT_FLOW_WEIGHT
    memory: float = MEMORY

    def __post_init__(self) -> None:
        for name in ("period", "flow_period"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"online guidance {name} must be an integer >= 0, got {value}")
        if not (self.period or self.flow_period):
            raise ValueError("online guidance needs a period or a flow_period above 0")
        for name in ("weight", "flow_weight"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"online guidance {name} must be a number >= 0, got {value}")
        if not 0 <= self.memory < 1:
            raise ValueError(f"online guidance memory must be in [0, 1), got {self.memory}")


class GuidanceAdapter:
    """The state of one planner's online guidance: its base graph, the wait counts at
    the last update, both congestion estimates and, once the costs first change, the
    planner's own heuristic table (the table it was given is shared with other seeds)."""

    def __init__(self, settings: OnlineGuidance, base: np.ndarray, wait_count: np.ndarray):
        self.settings = settings
        self.base = base
        self.waits_then = wait_count.copy()
        self.congestion = np.zeros(wait_count.shape)  # waiting agents per timestep [V]
        self.flow = np.zeros(base[:, :4].shape)  # agents planning the reverse move [V, 4]
        self.updates = 0
        self.table: HeuristicTable | None = None
        self.goals_then = np.zeros(0, dtype=np.int64)  # the goals at the last timestep
        compile_search()  # here, not in the first timed update

    def update(self, world, planner) -> None:
        """At a period's timestep, give ``planner`` the graph of the congestion estimated
        now; at every timestep from the first update on, make sure the heuristic rows of
        the goals in use are computed for the current graph."""
        s, t = self.settings, world.t
        waits_due = s.period and t and t % s.period == 0
        flow_due = s.flow_period and t % s.flow_period == 0
        if self.table is not None and (flow_due or not waits_due):
            # Goals unchanged since the last timestep have their rows for these costs;
            # the others' are needed now, or for the flow's paths.
            new = world.goal != self.goals_then
            if new.any():
                self.table.refresh(world.goal[new], world.state_ids[new])
        self.goals_then = world.goal.copy()
        if not (waits_due or flow_due):
            return
        if waits_due:
            recent = (world.wait_count - self.waits_then) / s.period  # waiting agents per step
            self.waits_then = world.wait_count.copy()
            self.congestion = s.memory * self.congestion + (1 - s.memory) * recent
        if flow_due:
            self.flow = s.memory * self.flow + (1 - s.memory) * contraflow(world, planner)
        nbr = world.map.nbr
        into = np.where(nbr >= 0, self.congestion[np.maximum(nbr, 0)], 0.0)
        w = self.base.copy()
        w[:, :4] += s.weight * into + s.flow_weight * self.flow  # inf (no edge) stays inf
        planner.guidance = w
        if self.table is None:
            # Its own table (the one it was given is shared with other seeds), lazy:
            # rows are computed only for the goals agents have.
            self.table = HeuristicTable(world.map, w, planner.rotates, lazy=True)
        else:
            self.table.set_costs(w)
        planner.heuristic = self.table
        self.updates += 1
        self.table.refresh(world.goal, world.state_ids)


def contraflow(world, planner) -> np.ndarray:
    """``[V, 4]``: for each edge (v, d), how many agents' paths to their goal (greedy
    descent of the planner's cost-to-go rows under its current graph, the next
    ``FLOW_HORIZON`` moves) run along it the other way, from its target into v; 0 where
    there is no edge."""
    rows = planner.heuristic.rows(world.goal)
    # Finish the rows whose agents have left the part searched for them: the paths descend
    # from the agents' states, and inside a row searched that far they are those of a
    # whole row.
    rows.at(world.state_ids)
    nbr = world.map.nbr
    moves = np.zeros(nbr.shape, dtype=np.float64)
    _trace_paths(world.pos, world.ori, planner.rotates, rows.table, rows.row, rows.levels,
                 planner.guidance, nbr, FLOW_HORIZON, moves)  # fmt: skip
    safe = np.maximum(nbr, 0)
    return np.where(nbr >= 0, moves[safe, OPPOSITE[None, :]], 0.0)


@njit(cache=True)
def _trace_paths(pos, ori, rotates, table, row, levels, w, nbr, horizon, moves):
    """Add each agent's next ``horizon`` moves along its goal's cost-to-go row (the
    cheapest successor state at each step, rotations included) to ``moves[v, d]``; the
    rows are ``table[row[i]]``, uint16 edge counts read through ``levels`` or float32
    costs (``levels`` None), as :class:`sjrl.guidance.CostRows` holds them."""
    for i in range(pos.size):
        r = row[i]
        v, o = pos[i], ori[i] if rotates else 0
        left = horizon
        for _ in range(3 * horizon):  # a move needs at most two rotations before it
            if left == 0:
                break
            here = _cost(table, levels, r, 4 * v + o if rotates else v)
            if here <= 0.0 or here == np.inf:
                break
            best, best_v, best_o = np.inf, -1, -1
            for d in range(4):
                u = nbr[v, d]
                if u < 0 or (rotates and d != o):
                    continue
                c = w[v, d] + _cost(table, levels, r, 4 * u + d if rotates else u)
                if c < best:
                    best, best_v, best_o = c, u, d
            if rotates:
                for turn in (1, 3):
                    c = w[v, 4] + _cost(table, levels, r, 4 * v + (o + turn) % 4)
                    if c < best:
                        best, best_v, best_o = c, v, (o + turn) % 4
            if best_v < 0:
                break
            if best_v != v:
                moves[v, best_o] += 1.0
                left -= 1
            v, o = best_v, best_o


@njit(cache=True)
def _cost(table, levels, r, state):
    if levels is None:  # numba compiles only the branch the argument types allow
        return np.float64(table[r, state])
    return np.float64(levels[table[r, state]])
