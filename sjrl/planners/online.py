"""Online guidance: edge costs that follow the congestion the fleet meets.

A fixed guidance graph routes every agent along the same cheapest corridors, and in long
runs the fleet jams there (BENCHMARKS.md, steady state). With online guidance, every
``period`` timesteps the planner's graph becomes its base graph plus ``weight`` times the
congestion at each edge's target vertex: the mean number of agents that waited there per
timestep (``World.wait_count``), averaged over periods with weights halving per period
(``MEMORY``), so that the costs follow the jams without chasing them back and forth. The
heuristic is then rebuilt for the new costs, so agents route around the jams that
formed. This is the simplest form of online guidance (the seed paper's future work;
after online guidance graph optimisation, Zang et al., AAAI 2025, with a fixed update
rule instead of a learned one). It draws no random numbers: runs stay reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sjrl.guidance import HeuristicTable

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
    """The state of one planner's online guidance: its base graph and the wait counts at
    the last update."""

    def __init__(self, settings: OnlineGuidance, base: np.ndarray, wait_count: np.ndarray):
        self.settings = settings
        self.base = base
        self.waits_then = wait_count.copy()
        self.congestion = np.zeros(wait_count.shape)
        self.updates = 0

    def update(self, world, planner) -> None:
        """At every ``period``-th timestep, give ``planner`` the graph of the last period's
        congestion and a heuristic for it."""
        period = self.settings.period
        if world.t == 0 or world.t % period:
            return
        recent = (world.wait_count - self.waits_then) / period  # waiting agents per step
        self.waits_then = world.wait_count.copy()
        self.congestion = MEMORY * self.congestion + (1 - MEMORY) * recent
        nbr = world.map.nbr
        into = np.where(nbr >= 0, self.congestion[np.maximum(nbr, 0)], 0.0)
        w = self.base.copy()
        w[:, :4] += self.settings.weight * into  # inf (no edge) stays inf
        planner.guidance = w
        planner.heuristic = HeuristicTable(world.map, w, planner.rotates)
        self.updates += 1
