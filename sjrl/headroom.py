"""How much could an agent policy gain over NORL? A one-step lookahead estimates it.

An agent policy (SARL, SJRL's agent half) changes one thing only: the first candidate a
FREE agent tries in Causal PIBT. The lookahead oracle makes that choice with knowledge no
policy has: at every timestep, ``per_step`` random FREE agents each try every alternative
to NORL's own first candidate in copies of the simulation, everyone else following NORL
for ``horizon`` timesteps, and take the alternative under which the team finishes the most
goals more than under NORL's choice, but only where that advantage is positive under
every one of ``draws`` independent draws of the future (goals after the current ones,
tie-breaking noise; two by default). One draw alone picks mostly noise: the advantages of
one alternative under two draws hardly correlate at a horizon of 32 timesteps
(BENCHMARKS.md); more draws make the oracle pickier and its deviations surer.

Where even this oracle finishes no more goals than NORL, a policy that sees an 11x11
view has little to learn at that map and density.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from sjrl.episode import Episode
from sjrl.grid import Map
from sjrl.guidance import HeuristicTable
from sjrl.planners import Planner
from sjrl.world import World


@dataclass(frozen=True)
class Headroom:
    """One episode of NORL and of the lookahead oracle on the same seed."""

    norl: float  # goals per timestep
    oracle: float
    decisions: int  # FREE agents the oracle considered
    deviations: int  # of those, the ones it moved off NORL's choice


def _branch(world: World, planner: Planner) -> tuple[World, Planner]:
    """A copy of the simulation that shares the read-only map, model and tables."""
    shared = (world.map, world.model, planner.heuristic, planner.guidance)
    return copy.deepcopy((world, planner), {id(x): x for x in shared})


def _goals_ahead(world, planner, proposals, horizon: int, draw: int) -> int:
    """Goals the team finishes in ``horizon`` timesteps after ``proposals`` (then NORL),
    under the future ``draw``."""
    world, planner = _branch(world, planner)
    world.goal_stream.rng = np.random.default_rng([world.seed, world.t, draw])
    planner.rng = np.random.default_rng([world.seed, world.t, draw, 1])
    start = world.finished
    episode = Episode(world, planner)
    episode.step(proposals)
    episode.run(horizon - 1)
    return world.finished - start


def _oracle_proposals(world, planner, agents: np.ndarray, horizon: int, draws: int) -> np.ndarray:
    """Proposals (-1: none) of the lookahead for ``agents``, each judged on its own under
    the futures 1..``draws``."""
    n = world.num_agents
    proposals = np.full(n, -1, dtype=np.int64)
    if agents.size == 0:
        return proposals
    first = _branch(world, planner)[1]._candidates(world, None)[:, 0]  # NORL's own choice
    futures = range(1, draws + 1)
    base = [_goals_ahead(world, planner, None, horizon, d) for d in futures]
    for i in agents:
        here = int(world.pos[i])
        options = [int(v) for v in world.map.nbr[here] if v >= 0] + [here]
        best, best_gain = -1, 0
        for v in options:
            if v == first[i]:
                continue
            single = np.full(n, -1, dtype=np.int64)
            single[i] = v
            gains = []
            for d, b in zip(futures, base, strict=True):
                gains.append(_goals_ahead(world, planner, single, horizon, d) - b)
                if gains[-1] <= 0:
                    break  # another draw cannot make it count
            if min(gains) > 0 and sum(gains) > best_gain:
                best, best_gain = v, sum(gains)
        proposals[i] = best
    return proposals


def lookahead_headroom(
    map_: Map,
    heuristic: HeuristicTable,
    w: np.ndarray,
    agents: int,
    seed: int,
    steps: int = 128,
    horizon: int = 16,
    per_step: int = 2,
    draws: int = 2,
) -> Headroom:
    """NORL and the lookahead oracle (``per_step`` agents a timestep, ``draws`` futures)
    on ``seed``, r2, both under guidance ``w`` (the graph ``heuristic`` was built on)."""
    if horizon < 1 or steps < 1 or draws < 1 or per_step < 0:
        raise ValueError(f"need horizon, steps, draws >= 1 and per_step >= 0, got {horizon}, "
                         f"{steps}, {draws}, {per_step}")  # fmt: skip

    def norl() -> Episode:
        return Episode.start(map_, "r2", agents, seed, "causal_pibt", heuristic, w)

    episode = norl()
    world, planner = episode.world, episode.planner
    pick = np.random.default_rng([seed, 5])
    decisions = deviations = 0

    def oracle(_: Episode) -> np.ndarray:
        nonlocal decisions, deviations
        free = np.flatnonzero(planner.free(world))
        chosen = pick.choice(free, min(per_step, free.size), replace=False)
        proposals = _oracle_proposals(world, planner, chosen, horizon, draws)
        decisions += chosen.size
        deviations += int((proposals >= 0).sum())
        return proposals

    episode.run(steps, oracle)
    return Headroom(norl().run(steps).throughput, episode.throughput, decisions, deviations)
