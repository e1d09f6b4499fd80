"""Agent policies inside a planner: observations -> network -> proposals.

Causal PIBT asks the policy for every agent's preferred candidate (E, S, W, N neighbour or
stay) and tries it first, then the heuristic order; only FREE agents choose, so only their
proposals matter (docs/architecture.md section 5 and 8). The ablation's naive shields take the
proposals as they are: NVCS a next vertex per agent (the same policy), NACS a primitive
action per agent (:class:`ActionPolicy`, ActionNet's head over FW, CR, CCR, W).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sjrl.episode import Episode
from sjrl.grid import Map
from sjrl.guidance import HeuristicTable, resolve
from sjrl.learn import checkpoint as ckpt
from sjrl.learn.networks import ActionNet, AgentNet, CriticNet, as_tensors
from sjrl.learn.obs import OBS_LAYOUT, UNIFORM_COST, AgentInputs, ObservationBuilder, action_mask
from sjrl.planners.base import Planner
from sjrl.planners.shields import action_keys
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
        h = planner.heuristic.rows(world.goal)
        busy = ~planner.free(world)
        return self.builder.agent_inputs(world, h, busy, planner.priority, planner.guidance)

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


def policy_class(shield: str) -> type[AgentPolicy]:
    """The policy trained within ``shield``: actions for nacs, vertices otherwise."""
    return ActionPolicy if shield == "nacs" else AgentPolicy


def load_trained(path: Path, map_: Map, model: str) -> tuple[np.ndarray | None, Any]:
    """(guidance graph or None, agent policy or None) of a checkpoint for this map/model;
    the policy is an ActionPolicy for a checkpoint trained within nacs."""
    c = ckpt.load(path, map_, model, OBS_LAYOUT)
    policy = None
    if c.agent_state is not None:
        kind = policy_class(c.meta.get("shield", "causal_pibt"))
        actor = kind.network(**c.meta.get("actor_config", {}))
        actor.load_state_dict(c.agent_state)
        actor.eval()
        policy = kind(map_, actor)
    return c.guidance, policy


def measure_inference(map_: Map, agents: int, steps: int) -> dict[str, float]:
    """Mean milliseconds per timestep that an agent policy adds to Causal PIBT on
    ``map_`` (r2, uniform guidance): ``obs_ms`` (observations), ``network_ms`` and their
    sum ``inference_ms``. The policy is untrained: it costs what a trained one does."""
    w = resolve("uniform", map_)
    policy = AgentPolicy(map_)
    table = HeuristicTable(map_, w, rotations=True)
    episode = Episode.start(map_, "r2", agents, 0, "causal_pibt", table, w, policy)
    obs_s, net_s = [], []

    def propose(ep: Episode) -> np.ndarray:
        t0 = time.perf_counter()
        inputs, prior = policy.observe(ep.world, ep.planner)
        t1 = time.perf_counter()
        with torch.no_grad():
            logits = policy.logits(*as_tensors(inputs), torch.from_numpy(prior))
        obs_s.append(t1 - t0)
        net_s.append(time.perf_counter() - t1)
        return policy.proposals(ep.world, logits.argmax(1).numpy())

    episode.run(steps, propose)
    obs, net = np.array(obs_s), np.array(net_s)
    return {"obs_ms": 1e3 * obs.mean(), "network_ms": 1e3 * net.mean(),
            "inference_ms": 1e3 * (obs + net).mean()}  # fmt: skip
