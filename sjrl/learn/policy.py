"""Agent policies inside a planner: observations -> network -> proposals.

Causal PIBT asks the policy for every agent's preferred candidate (E, S, W, N neighbour or
stay) and tries it first, then the heuristic order; only FREE agents choose, so only their
proposals matter (DESIGN.md section 5 and 8). The ablation's naive shields take the
proposals as they are: NVCS a next vertex per agent (the same policy), NACS a primitive
action per agent (:class:`ActionPolicy`, ActionNet's head over FW, CR, CCR, W).
"""

from __future__ import annotations

import numpy as np
import torch

from sjrl.grid import Map
from sjrl.learn.networks import ActionNet, AgentNet, CriticNet, as_tensors
from sjrl.learn.obs import UNIFORM_COST, AgentInputs, ObservationBuilder, action_mask
from sjrl.planners.base import Planner
from sjrl.planners.causal_pibt import CausalPIBT
from sjrl.planners.shields import NACS, NVCS, action_keys
from sjrl.world import World

# The policy is a residual on the heuristic: its logits are the network's plus
# -PRIOR_PER_EDGE for every edge cost (of 5.5) a choice adds on the way to the goal. An
# untrained policy thus proposes what the heuristic order would, mostly, and learning
# starts from NORL instead of from a random walk that the planner would have to repair.
PRIOR_PER_EDGE = 3.0


class AgentPolicy:
    """AgentNet (actor) and CriticNet with the observation builder of one map; choices are
    the 5 candidates E, S, W, N, stay."""

    network = AgentNet
    proposes = "vertices"  # for Causal PIBT and NVCS

    def __init__(self, map_: Map, actor: AgentNet | None = None, critic: CriticNet | None = None):
        self.builder = ObservationBuilder(map_)
        self.actor = actor if actor is not None else self.network()
        self.critic = critic if critic is not None else CriticNet()

    def inputs(self, world: World, planner: Planner) -> AgentInputs:
        """The network inputs of every agent for the planner's current state."""
        table, row = planner.heuristic.rows(world.goal)
        busy = ~planner.free(world)
        return self.builder.agent_inputs(
            world, table, row, busy, planner.priority, planner.guidance
        )

    def prior(self, world: World, planner: Planner, inputs: AgentInputs) -> np.ndarray:
        """``float32 [N, choices]``: the heuristic prior added to the network's logits
        (candidate features are costs-to-go / (5.5 * view))."""
        return -PRIOR_PER_EDGE * self.builder.view * inputs.cand

    def logits(self, obs, cand, nbr_index, nbr_valid, mask, prior):
        """Actor logits plus the heuristic prior (masked choices stay -inf)."""
        return self.actor(obs, cand, nbr_index, nbr_valid, mask) + prior

    def observe(self, world: World, planner: Planner) -> tuple[AgentInputs, np.ndarray]:
        """Inputs and prior of every agent, the pair :meth:`logits` needs."""
        inputs = self.inputs(world, planner)
        return inputs, self.prior(world, planner, inputs).astype(np.float32)

    @staticmethod
    def proposals(world: World, choice: np.ndarray) -> np.ndarray:
        """Candidate index (0..3 a neighbour E, S, W, N; 4 stay) -> vertex per agent."""
        nb = world.map.nbr[world.pos, np.minimum(choice, 3)]
        return np.where(choice == 4, world.pos, nb)

    @torch.no_grad()
    def greedy(self, world: World, planner: Planner) -> np.ndarray:
        """Inference: every agent's most likely choice, as the planner's proposals."""
        inputs, prior = self.observe(world, planner)
        logits = self.logits(*as_tensors(inputs), torch.from_numpy(prior))
        return self.proposals(world, logits.argmax(dim=1).numpy())


class ActionPolicy(AgentPolicy):
    """The NACS ablation's policy: ActionNet's logits over FW, CR, CCR, W (rotating models
    only), with the heuristic prior of each action's cost plus the next state's
    heuristic. The candidate features still feed the skip connections."""

    network = ActionNet
    proposes = "actions"  # for NACS

    def inputs(self, world: World, planner: Planner) -> AgentInputs:
        if not world.model.rotates:
            raise ValueError(f"an action policy needs a rotating model, not {world.model.name}")
        return super().inputs(world, planner)._replace(mask=action_mask(world))

    def prior(self, world: World, planner: Planner, inputs: AgentInputs) -> np.ndarray:
        keys = action_keys(world, planner.heuristic, planner.guidance)
        best = keys.min(axis=1, keepdims=True)
        extra = np.where(np.isfinite(keys), keys - best, 0.0)  # masked anyway
        return -PRIOR_PER_EDGE * extra / UNIFORM_COST

    @staticmethod
    def proposals(world: World, choice: np.ndarray) -> np.ndarray:
        """The choices are the action codes FW, CR, CCR, W themselves."""
        return np.asarray(choice, dtype=np.int64)


class _Learned:
    """A planner whose proposals come from an agent policy when the caller gives none."""

    def __init__(self, world, heuristic, guidance, seed=0, policy: AgentPolicy | None = None):
        super().__init__(world, heuristic, guidance, seed)
        self.policy = policy

    def plan(self, world: World, proposals: np.ndarray | None = None) -> np.ndarray:
        if proposals is None and self.policy is not None:
            proposals = self.policy.greedy(world, self)
        return super().plan(world, proposals)


class LearnedCausalPIBT(_Learned, CausalPIBT):
    """Causal PIBT guided by a trained agent policy (sarl, sjrl) and/or a trained guidance
    graph (serl, sjrl, cmaes: the graph arrives as ``guidance``)."""


class LearnedNVCS(_Learned, NVCS):
    """NVCS with a trained vertex policy (the seed paper's shield ablation)."""


class LearnedNACS(_Learned, NACS):
    """NACS with a trained primitive-action policy (:class:`ActionPolicy`)."""


SHIELD_PLANNERS = {"causal_pibt": LearnedCausalPIBT, "nvcs": LearnedNVCS, "nacs": LearnedNACS}
"""The planner class of each ``[train] shield`` (sjrl.scenario.SHIELDS)."""


def policy_class(shield: str) -> type[AgentPolicy]:
    """The policy trained within ``shield``: actions for nacs, vertices otherwise."""
    return ActionPolicy if shield == "nacs" else AgentPolicy


def learned_planner(name: str, world, heuristic, guidance, seed=0, policy=None) -> Planner:
    """The planner ``name`` (a learned one runs within Causal PIBT, nvcs and nacs within
    themselves) with ``policy`` proposing; ValueError where the policy's kind of
    proposals does not fit the planner (an action policy needs nacs and only nacs)."""
    shield = name if name in SHIELD_PLANNERS else "causal_pibt"
    takes = "actions" if shield == "nacs" else "vertices"
    if policy is not None and policy.proposes != takes:
        raise ValueError(
            f"this checkpoint's policy proposes {policy.proposes}, planner {name} takes {takes}"
        )
    planner = SHIELD_PLANNERS[shield](world, heuristic, guidance, seed, policy)
    planner.name = name
    return planner
