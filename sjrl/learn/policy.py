"""The agent policy inside Causal PIBT: observations -> AgentNet -> proposed next vertices.

Causal PIBT asks the policy for every agent's preferred candidate (E, S, W, N neighbour or
stay) and tries it first, then the heuristic order; only FREE agents choose, so only their
proposals matter (DESIGN.md section 5 and 8).
"""

from __future__ import annotations

import numpy as np
import torch

from sjrl.grid import Map
from sjrl.learn.networks import AgentNet, CriticNet, as_tensors
from sjrl.learn.obs import AgentInputs, ObservationBuilder
from sjrl.planners.causal_pibt import CausalPIBT
from sjrl.world import World

# The policy is a residual on the heuristic: its logits are the network's plus
# -PRIOR_PER_EDGE for every edge cost (of 5.5) a candidate adds on the way to the goal
# (candidate features are such costs / (5.5 * view)). An untrained policy thus proposes
# what the heuristic order would, mostly, and learning starts from NORL instead of from a
# random walk that Causal PIBT would have to repair.
PRIOR_PER_EDGE = 3.0


class AgentPolicy:
    """AgentNet (actor) and CriticNet with the observation builder of one map."""

    def __init__(self, map_: Map, actor: AgentNet | None = None, critic: CriticNet | None = None):
        self.builder = ObservationBuilder(map_)
        self.actor = actor if actor is not None else AgentNet()
        self.critic = critic if critic is not None else CriticNet()

    def inputs(self, world: World, planner: CausalPIBT) -> AgentInputs:
        """The network inputs of every agent for the planner's current state."""
        table, row = planner.heuristic.rows(world.goal)
        busy = planner.subgoal != world.pos
        return self.builder.agent_inputs(
            world, table, row, busy, planner.priority, planner.guidance
        )

    def logits(self, obs, cand, nbr_index, nbr_valid, mask):
        """Actor logits plus the heuristic prior (masked candidates stay -inf)."""
        prior = -PRIOR_PER_EDGE * self.builder.view * cand
        return self.actor(obs, cand, nbr_index, nbr_valid, mask) + prior

    @staticmethod
    def proposals(world: World, choice: np.ndarray) -> np.ndarray:
        """Candidate index (0..3 a neighbour E, S, W, N; 4 stay) -> vertex per agent."""
        nb = world.map.nbr[world.pos, np.minimum(choice, 3)]
        return np.where(choice == 4, world.pos, nb)

    @torch.no_grad()
    def greedy(self, world: World, planner: CausalPIBT) -> np.ndarray:
        """Inference: every agent's most likely candidate, as proposed vertices."""
        logits = self.logits(*as_tensors(self.inputs(world, planner)))
        return self.proposals(world, logits.argmax(dim=1).numpy())


class LearnedCausalPIBT(CausalPIBT):
    """Causal PIBT guided by a trained agent policy (sarl, sjrl) and/or a trained guidance
    graph (serl, sjrl, cmaes: the graph arrives as ``guidance``)."""

    def __init__(self, world, heuristic, guidance, seed=0, policy: AgentPolicy | None = None):
        super().__init__(world, heuristic, guidance, seed)
        self.policy = policy

    def plan(self, world: World, proposals: np.ndarray | None = None) -> np.ndarray:
        if proposals is None and self.policy is not None:
            proposals = self.policy.greedy(world, self)
        return super().plan(world, proposals)
