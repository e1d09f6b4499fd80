"""SILLM-style imitation for the standard model: ``sjrl train`` with ``[train] method = "sillm"``.

The learned standard-model baseline of the seed paper's comparison (SILLM, MAGAT+ and
HMAGAT are all imitation-learned planners for vertex moves without rotations). Here:

- **Network**: the agent policy of SARL (:class:`~sjrl.learn.policy.AgentPolicy`: AgentNet
  over the 11x11 views, with the heuristic prior on its logits), choosing among the 5
  candidates E, S, W, N, stay. On a vertex model the candidate codes are the action codes,
  so the expert's action is the label as it is.
- **Expert**: PIBT (all agents, following allowed, swaps refused) under the scenario's
  ``[planner] guidance`` graph, ``"expert"`` for the shipped checkpoint.
- **Shield (CS-PIBT)**: the ``sillm`` planner is PIBT whose agents try the network's most
  likely candidate first and then the heuristic order: the proposal mechanism of
  :func:`sjrl.planners.common.candidate_order`, reused as it is. CS-PIBT as published ranks
  every candidate by the network; here only the first is the network's. With the heuristic
  prior on the logits the network's lower ranks mostly follow the heuristic anyway, and
  every joint move is collision-free either way, since PIBT assigns it.
- **Data (DAgger)**: iteration 1 rolls the expert out and records (observation, expert
  action) for every agent and timestep; every later iteration rolls the current ``sillm``
  planner out (the learner acts) and labels each visited state with what the expert would
  do there. An expert planner stepped beside the learner on the same world has the same
  priorities (they depend only on which agents finished goals) and the same tie-breaking
  noise (same seed), so its label is the expert's choice in exactly that state.
- **Update**: cross-entropy on the aggregated data (``EPOCHS`` passes per iteration, Adam
  at ``[train] lr``), minibatches of whole timesteps because the communication module
  needs every agent of a timestep in one forward pass.

Each iteration runs ``[train] rollouts`` rollouts of ``[train] rollout_steps`` timesteps on
the seeds ``100003 * seed + iteration * rollouts + k`` (as SARL's), all recorded in the
checkpoint's metadata (``training_seeds``), so evaluation can use others. The loop itself,
with its log, state file and checkpoint, is ``_train_sillm`` in :mod:`sjrl.learn.train`,
beside the other methods'.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from sjrl.episode import Episode
from sjrl.errors import ScenarioError
from sjrl.grid import Map
from sjrl.guidance import HeuristicTable, resolve
from sjrl.learn.networks import as_tensors
from sjrl.learn.obs import pad_neighbours
from sjrl.learn.policy import AgentPolicy
from sjrl.planners import make_planner
from sjrl.planners.common import move_actions
from sjrl.world import World

METHOD = "sillm"
MODEL = "standard"
EXPERT = "pibt"
# Passes over the aggregated data per iteration, and timesteps per minibatch (each with
# all its agents: 16 x 32 agents = 512 samples on the training map).
EPOCHS = 2
BATCH_STEPS = 16
MAX_GRAD_NORM = 1.0


@dataclass
class Demonstrations:
    """Per-timestep network inputs with the expert's action of every agent (lists of
    ``[N, ...]`` arrays, one entry per recorded timestep)."""

    obs: list[np.ndarray] = field(default_factory=list)
    cand: list[np.ndarray] = field(default_factory=list)
    mask: list[np.ndarray] = field(default_factory=list)
    prior: list[np.ndarray] = field(default_factory=list)
    nbr_index: list[np.ndarray] = field(default_factory=list)
    nbr_valid: list[np.ndarray] = field(default_factory=list)
    labels: list[np.ndarray] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.labels)

    @property
    def samples(self) -> int:
        return int(sum(label.size for label in self.labels))

    def extend(self, other: Demonstrations) -> None:
        for name in self.__dataclass_fields__:
            getattr(self, name).extend(getattr(other, name))

    def batch(self, steps: np.ndarray) -> tuple[torch.Tensor, ...]:
        """Tensors of the timesteps ``steps``: (obs, cand, nbr_index, nbr_valid, mask,
        prior, labels), each ``[B, N, ...]``."""
        nbr_i, nbr_v = pad_neighbours([self.nbr_index[t] for t in steps],
                                       [self.nbr_valid[t] for t in steps])  # fmt: skip

        def stack(name):
            return torch.from_numpy(np.stack([getattr(self, name)[t] for t in steps]))

        return (stack("obs"), stack("cand"), torch.from_numpy(nbr_i), torch.from_numpy(nbr_v),
                stack("mask"), stack("prior"), stack("labels"))  # fmt: skip

    def state(self) -> dict[str, list[np.ndarray]]:
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


@dataclass
class Rollout:
    """One rollout's demonstrations, its throughput and how often the learner's first
    choice was the expert's action (over every agent and timestep)."""

    data: Demonstrations
    throughput: float
    agreement: float
    seconds: float


def rollout(
    map_: Map, agents: int, steps: int, seed: int, policy: AgentPolicy, w: np.ndarray,
    heuristic: HeuristicTable, learner_acts: bool,
) -> Rollout:  # fmt: skip
    """Roll out the expert (``learner_acts`` False) or the sillm planner for ``steps``
    timesteps from seed ``seed`` and record every state with the expert's action there."""
    start = time.perf_counter()
    world = World(map_, MODEL, agents, seed)
    expert = make_planner(EXPERT, world, heuristic, w, seed)
    acting = make_planner(METHOD, world, heuristic, w, seed, policy) if learner_acts else expert
    episode = Episode(world, acting)
    data = Demonstrations()
    agree = 0
    for _ in range(steps):
        # The observation the planner's policy sees at this timestep (priorities as they
        # stand before the planner advances them, as in Planner.plan).
        inputs, prior = policy.observe(world, expert)
        with torch.no_grad():
            logits = policy.logits(*as_tensors(inputs), torch.from_numpy(prior))
        choice = logits.argmax(dim=1).numpy()
        before = world.pos.copy()
        if learner_acts:
            label = expert.plan(world)  # the expert's action here; the learner moves
            episode.step(policy.proposals(world, choice))
        else:
            episode.step()
            label = move_actions(before, world.ori, world.pos, map_.nbr, False)
        agree += int((choice == label).sum())
        data.obs.append(inputs.obs)
        data.cand.append(inputs.cand)
        data.mask.append(inputs.mask)
        data.prior.append(prior)
        data.nbr_index.append(inputs.nbr_index)
        data.nbr_valid.append(inputs.nbr_valid)
        data.labels.append(np.asarray(label, dtype=np.int64))
    seconds = time.perf_counter() - start
    return Rollout(data, world.throughput, agree / (steps * agents), seconds)


def imitation_update(
    policy: AgentPolicy, optimizer: torch.optim.Optimizer, data: Demonstrations,
    gen: torch.Generator, epochs: int = EPOCHS, batch_steps: int = BATCH_STEPS,
) -> dict[str, float]:  # fmt: skip
    """``epochs`` passes of cross-entropy over ``data`` (minibatches of whole timesteps in
    an order drawn from ``gen``); the mean loss and accuracy of the last pass."""
    policy.actor.train()
    losses, correct, total = [], 0, 0
    for _ in range(epochs):
        losses, correct, total = [], 0, 0
        order = torch.randperm(len(data), generator=gen).numpy()
        for first in range(0, len(order), batch_steps):
            obs, cand, nbr_i, nbr_v, mask, prior, labels = data.batch(
                order[first : first + batch_steps]
            )
            logits = policy.logits(obs, cand, nbr_i, nbr_v, mask, prior).flatten(0, 1)
            loss = F.cross_entropy(logits, labels.flatten())
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.actor.parameters(), MAX_GRAD_NORM)
            optimizer.step()
            losses.append(loss.item())
            correct += int((logits.argmax(dim=1) == labels.flatten()).sum())
            total += labels.numel()
    policy.actor.eval()
    return {
        "losses/cross_entropy": float(np.mean(losses)),
        "charts/train_accuracy": correct / total,
    }


@torch.no_grad()
def accuracy(policy: AgentPolicy, data: Demonstrations, batch_steps: int = 64) -> float:
    """How often the policy's most likely candidate is the expert's action in ``data``."""
    correct = 0
    for first in range(0, len(data), batch_steps):
        obs, cand, nbr_i, nbr_v, mask, prior, labels = data.batch(
            np.arange(first, min(first + batch_steps, len(data)))
        )
        logits = policy.logits(obs, cand, nbr_i, nbr_v, mask, prior)
        correct += int((logits.argmax(dim=-1) == labels).sum())
    return correct / max(data.samples, 1)


def iteration(
    map_: Map, agents: int, steps: int, seeds: list[int], policy: AgentPolicy,
    optimizer: torch.optim.Optimizer, data: Demonstrations, w: np.ndarray,
    heuristic: HeuristicTable, gen: torch.Generator, learner_acts: bool,
) -> dict[str, Any]:  # fmt: skip
    """One DAgger iteration: a rollout per seed (the expert's, or with ``learner_acts`` the
    sillm planner's), its states added to ``data``, then the cross-entropy update on all
    of ``data``. Returns the iteration's log row (without the iteration number)."""
    t0 = time.perf_counter()
    rolls = [rollout(map_, agents, steps, s, policy, w, heuristic, learner_acts) for s in seeds]
    for r in rolls:
        data.extend(r.data)
    t1 = time.perf_counter()
    metrics = imitation_update(policy, optimizer, data, gen)
    return {
        "charts/actor": "learner" if learner_acts else "expert",
        "charts/throughput": float(np.mean([r.throughput for r in rolls])),
        "charts/agreement": float(np.mean([r.agreement for r in rolls])),
        "charts/samples": data.samples,
        "charts/agent_steps_per_s": len(rolls) * agents * steps / (t1 - t0),
        "charts/collect_s": t1 - t0,
        "charts/update_s": time.perf_counter() - t1,
        **metrics,
    }


def check_scenario(scenario, map_: Map) -> np.ndarray:
    """The expert's guidance graph for a sillm training scenario: the scenario's
    ``[planner] guidance`` (a name or a .npy file); ScenarioError for another model."""
    if scenario.model != MODEL:
        raise ScenarioError(
            f'sillm learns the {MODEL} model, not {scenario.model}; set [model] name = "{MODEL}"',
            table="train",
            key="method",
        )
    spec = scenario.planner.guidance
    if isinstance(spec, Path) and spec.suffix != ".npy":
        raise ScenarioError(
            f"sillm imitates PIBT under a named graph or a .npy file, not the checkpoint {spec}",
            table="planner",
            key="guidance",
        )
    return resolve(str(spec), map_)


def meta(scenario, data: Demonstrations) -> dict[str, Any]:
    """What a sillm checkpoint's metadata adds to the common fields."""
    return {"shield": EXPERT, "expert": EXPERT, "expert_guidance": str(scenario.planner.guidance),
            "epochs_per_iteration": EPOCHS, "batch_steps": BATCH_STEPS,
            "samples": data.samples}  # fmt: skip


__all__ = [
    "Demonstrations",
    "Rollout",
    "accuracy",
    "check_scenario",
    "imitation_update",
    "iteration",
    "meta",
    "rollout",
]
