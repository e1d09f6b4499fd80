"""Online guidance: edge costs that follow the congestion the fleet meets.

A fixed guidance graph routes every agent along the same cheapest corridors, and in long
runs the fleet jams there (BENCHMARKS.md, steady state). With online guidance, every
``period`` timesteps the planner's graph becomes its base graph plus ``weight`` times the
congestion at each edge's target vertex: the mean number of agents that waited there per
timestep (``World.wait_count``), averaged over periods with weights halving per period
(``MEMORY``), so that the costs follow the jams without chasing them back and forth. The
heuristic follows the new costs, so agents route around the jams that formed: the
planner gets a table of its own for them, and before each timestep's plan the rows of
the goals agents have are computed if missing or older than the costs. Every agent thus
plans with its goal's row for the current costs, the same plan as with a whole table
rebuilt at each update, but only the goals in use are searched (a row of the rotation
state graph is one bucket-queue Dijkstra; see sjrl.guidance). This is the simplest form
of online guidance (the seed paper's future work; after online guidance graph
optimisation, Zang et al., AAAI 2025, with a fixed update rule instead of a learned
one). It draws no random numbers: runs stay reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sjrl.guidance import HeuristicTable, compile_search

DEFAULT_WEIGHT = 10.0
# The share of the previous congestion estimate kept at each update. Without memory
# (0) the costs swing: a jam's corridor empties once it is expensive, and the traffic
# returns (BENCHMARKS.md: steady state 1.13-1.41 against 1.58-1.66 with 0.5).
MEMORY = 0.5


@dataclass(frozen=True)
class OnlineGuidance:
    """How often (timesteps) and how strongly (cost per waiting agent) the graph adapts."""

    period: int
    weight: float = DEFAULT_WEIGHT

    def __post_init__(self) -> None:
        if isinstance(self.period, bool) or not isinstance(self.period, int) or self.period < 1:
            raise ValueError(
                f"online guidance period must be a positive integer, got {self.period}"
            )
        if not (np.isfinite(self.weight) and self.weight >= 0):
            raise ValueError(f"online guidance weight must be a number >= 0, got {self.weight}")


class GuidanceAdapter:
    """The state of one planner's online guidance: its base graph, the wait counts at
    the last update and, once the costs first change, the planner's own heuristic table
    (the table it was given is shared with other seeds)."""

    def __init__(self, settings: OnlineGuidance, base: np.ndarray, wait_count: np.ndarray):
        self.settings = settings
        self.base = base
        self.waits_then = wait_count.copy()
        self.congestion = np.zeros(wait_count.shape)
        self.updates = 0
        self.table: HeuristicTable | None = None
        self.goals_then = np.zeros(0, dtype=np.int64)  # the goals at the last timestep
        compile_search()  # here, not in the first timed update

    def update(self, world, planner) -> None:
        """At every ``period``-th timestep, give ``planner`` the graph of the last period's
        congestion; at every timestep from the first update on, make sure the heuristic
        rows of the goals in use are computed for the current graph."""
        period = self.settings.period
        if world.t and world.t % period == 0:
            recent = (world.wait_count - self.waits_then) / period  # waiting agents per step
            self.waits_then = world.wait_count.copy()
            self.congestion = MEMORY * self.congestion + (1 - MEMORY) * recent
            nbr = world.map.nbr
            into = np.where(nbr >= 0, self.congestion[np.maximum(nbr, 0)], 0.0)
            w = self.base.copy()
            w[:, :4] += self.settings.weight * into  # inf (no edge) stays inf
            planner.guidance = w
            if self.table is None:
                # Its own table (the one it was given is shared with other seeds), lazy:
                # rows are computed only for the goals agents have.
                self.table = HeuristicTable(world.map, w, planner.rotates, lazy=True)
            else:
                self.table.set_costs(w)
            planner.heuristic = self.table
            self.updates += 1
            self.table.refresh(world.goal)
        elif self.table is not None:
            # Goals unchanged since the last timestep have their rows for these costs.
            new = world.goal != self.goals_then
            if new.any():
                self.table.refresh(world.goal[new])
        self.goals_then = world.goal.copy()
