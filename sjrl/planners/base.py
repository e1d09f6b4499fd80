"""The planner interface and the state every planner keeps between timesteps."""

from __future__ import annotations

import numpy as np

from sjrl.guidance import HeuristicTable
from sjrl.planners.common import candidate_order, update_priorities
from sjrl.registry import PLANNERS
from sjrl.world import World

# Larger than any difference of candidate keys (a few edge costs of 5.5 on top of the
# heuristic): a stuck agent's candidate order becomes uniformly random.
RESTART_SPREAD = 1e3


class Planner:
    """``plan(world) -> actions[N]`` for one timestep.

    Planners keep PIBT priorities between calls; they draw tie-breaking noise from their
    own generator, seeded like the world, so runs are reproducible. ``proposals`` is the
    hook for learned policies: a preferred next vertex per agent (-1 for none; a primitive
    action per agent for NACS), tried before the heuristic order. A planner given an agent
    ``policy`` asks it for the proposals when the caller gives none: any object with
    ``greedy(world, planner) -> proposals`` and ``proposes`` ("vertices" or "actions"),
    such as sjrl.learn.policy.AgentPolicy; planners never import torch.
    """

    name = "planner"
    proposes = "vertices"  # what ``proposals`` holds; NACS takes actions
    # Online guidance (sjrl.planners.online.GuidanceAdapter), or None: the graph stays.
    adapter = None
    # Random restarts: an agent that has not left its vertex for this many timesteps
    # ranks its candidates at random (0: never, the seed's algorithms).
    restart_after = 0

    def __init__(
        self, world: World, heuristic: HeuristicTable, guidance: np.ndarray, seed=0, policy=None
    ):
        models = PLANNERS[self.name]
        if world.model.name not in models:
            raise ValueError(
                f"planner {self.name} does not support model {world.model.name} "
                f"(models: {', '.join(models)})"
            )
        self.heuristic = heuristic
        self.guidance = guidance
        self.policy = policy
        self.rng = np.random.default_rng([seed, 0x5EED])
        n = world.num_agents
        # Unique fractional tie-breakers, as in PIBT.
        self.priority = self.rng.permutation(n) / n
        self.rotates = world.model.rotates
        # Timesteps each agent has stood on its vertex, for the random restarts.
        self._still = np.zeros(n, dtype=np.int64)
        self._last_pos = world.pos.copy()

    def plan(self, world: World, proposals: np.ndarray | None = None) -> np.ndarray:
        """The joint action of this timestep (the agent policy's proposals by default)."""
        if self.adapter is not None:
            self.adapter.update(world, self)
        if proposals is None and self.policy is not None:
            proposals = self.policy.greedy(world, self)
        return self._plan(world, proposals)

    def _plan(self, world: World, proposals: np.ndarray | None) -> np.ndarray:
        raise NotImplementedError

    def free(self, world: World) -> np.ndarray:
        """``bool [N]``: the agents that choose their next step this timestep (all, here)."""
        return np.ones(world.num_agents, dtype=bool)

    def _restart_noise(self, world: World) -> np.ndarray:
        """``[N, 5]`` noise that shuffles the candidates of agents stuck on their vertex
        for ``restart_after`` timesteps. PIBT only retreats when pushed, so in a dense
        cluster whose every push chain fails all agents stay for ever (a gridlock:
        BENCHMARKS.md, steady state); a stuck agent that tries its neighbours in random
        order makes room, and the cluster dissolves."""
        self._still = np.where(world.pos == self._last_pos, self._still + 1, 0)
        self._last_pos = world.pos.copy()
        stuck = self._still >= self.restart_after
        noise = np.zeros((world.num_agents, 5))
        noise[stuck] = self.rng.random((int(stuck.sum()), 5)) * RESTART_SPREAD
        return noise

    def _advance_priorities(self, world: World) -> np.ndarray:
        """Update priorities for this timestep; agents in decreasing priority order."""
        update_priorities(self.priority, world.just_finished)
        return np.argsort(-self.priority, kind="stable")

    def _candidates(self, world: World, proposals: np.ndarray | None) -> np.ndarray:
        """Candidate vertices per agent, best first (see ``candidate_order``)."""
        h = self.heuristic.rows(world.goal)
        noise = self.rng.random((world.num_agents, 5)) * 1e-3
        if self.restart_after:
            noise += self._restart_noise(world)
        return candidate_order(
            world.pos,
            world.ori,
            world.map.nbr,
            self.guidance,
            h,
            self.rotates,
            noise,
            proposals,
        )
