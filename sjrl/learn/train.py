"""``sjrl train``: SARL (agent policy by PPO inside Causal PIBT), SERL (guidance network as
a PPO bandit), SJRL (both, after an agent warm-up) and the CMA-ES guidance baseline, with
CSV logs, resumable checkpoints and seeded determinism. See docs/learning.md.

SARL, top to bottom (CleanRL style): each iteration runs ``[train] rollouts`` rollouts
(one by default) of ``[train] rollout_steps`` timesteps, each with a fresh seed and in
``[train] workers`` processes; Causal PIBT is part of the environment and asks the policy
for the FREE agents' next vertices. Rewards per agent and timestep: -1, plus the progress
``dist(s_t, g) - dist(s_t+1, g)`` in unit-cost timesteps (summed between an agent's
decisions this is the progress from decision to decision), plus the mean reward of the
agents in its 5x5 view (``[train] reward = "own"`` leaves that out). Advantages by
decision-point GAE, then a PPO update (lr, clip 0.2, GAE lambda 0.95, gamma 0.99, max
grad norm 1, target KL 0.02).
The guidance graph is the scenario's ``[planner] guidance`` when it is ``"expert"``, else
uniform (the warm-up setting of the seed paper); SJRL warms up under it and its guidance
network starts from it (ablation: expert against uniform initialisation). With
``[train] shield = "nvcs" | "nacs"`` a naive shield takes Causal PIBT's place, and
``[train] skip = false`` drops the agent network's skip connections (ablations).
With ``[train] backend = "ray"`` the rollouts and scoring runs of ``workers`` are Ray
tasks instead of processes (sjrl.pool).
"""

from __future__ import annotations

import csv
import functools
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sjrl.episode import Episode
from sjrl.grid import Map, load_map
from sjrl.guidance import CostRows, HeuristicTable, resolve
from sjrl.kinematics import get_model
from sjrl.learn import checkpoint as ckpt
from sjrl.learn import imitation
from sjrl.learn.cmaes import evaluate_guidance, optimise_guidance
from sjrl.learn.networks import CriticNet, GuidanceNet, as_tensors, valid_edges
from sjrl.learn.obs import OBS_LAYOUT, neighbours, pad_neighbours
from sjrl.learn.policy import AgentPolicy, policy_class
from sjrl.learn.ppo import (
    GUIDANCE_PPO,
    PPOConfig,
    decision_gae,
    gaussian_logp_entropy,
    make_optimizer,
    ppo_update,
    shared_rewards,
)
from sjrl.pool import worker_map
from sjrl.registry import REWARDS
from sjrl.scenario import Scenario


@dataclass
class Rollout:
    """One rollout's buffers, [T, N, ...], and its throughput."""

    obs: np.ndarray
    cand: np.ndarray
    mask: np.ndarray
    prior: np.ndarray
    nbr_index: list[np.ndarray]
    nbr_valid: list[np.ndarray]
    actions: np.ndarray
    logp: np.ndarray
    values: np.ndarray
    decision: np.ndarray
    rewards: np.ndarray
    last_values: np.ndarray
    throughput: float
    seconds: float


def rollout(
    map_: Map, model: str, agents: int, steps: int, seed: int, policy: AgentPolicy,
    w: np.ndarray, gen: torch.Generator, shield: str = "causal_pibt", reward: str = "shared",
) -> Rollout:  # fmt: skip
    """Run ``shield`` (Causal PIBT, or a naive shield) under guidance ``w`` with the
    sampling policy for ``steps`` timesteps, recording all; ``reward`` "shared" adds the
    mean reward of the agents in each one's 5x5 view (the seed's), "own" does not."""
    if reward not in REWARDS:
        raise ValueError(f"reward must be one of {', '.join(REWARDS)}, got {reward!r}")
    share = reward == "shared"
    start = time.perf_counter()
    heuristic, distance = rollout_tables(map_, model, w)
    episode = Episode.start(map_, model, agents, seed, shield, heuristic, w)
    world, planner = episode.world, episode.planner
    v, choices = policy.builder.view, policy.actor.config["outputs"]
    obs = np.zeros((steps, agents, 7, v, v), np.float32)
    cand = np.zeros((steps, agents, 5), np.float32)
    mask = np.zeros((steps, agents, choices), bool)
    prior = np.zeros((steps, agents, choices), np.float32)
    actions = np.zeros((steps, agents), np.int64)
    logp = np.zeros((steps, agents), np.float32)
    values = np.zeros((steps, agents), np.float32)
    decision = np.zeros((steps, agents), bool)
    rewards = np.zeros((steps, agents), np.float32)
    nbr_index, nbr_valid = [], []
    # The unit-cost distance rows of the goals held at t, and each agent's distance to its
    # goal before timestep t's move: the progress part of the reward.
    goal_rows: CostRows | None = None
    before = np.zeros(agents)

    def propose(_: Episode) -> np.ndarray:
        """Sample every agent's choice and record what PPO needs of timestep t."""
        nonlocal goal_rows, before
        t = world.t
        inputs, prior[t] = policy.observe(world, planner)
        with torch.no_grad():
            tensors = as_tensors(inputs)
            logits = policy.logits(*tensors, torch.from_numpy(prior[t]))
            values[t] = policy.critic(*tensors).numpy()
            dist = torch.distributions.Categorical(logits=logits)
            choice = torch.multinomial(dist.probs, 1, generator=gen).squeeze(1)
            logp[t] = dist.log_prob(choice).numpy()
        obs[t], cand[t], mask[t] = inputs.obs, inputs.cand, inputs.mask
        nbr_index.append(inputs.nbr_index)
        nbr_valid.append(inputs.nbr_valid)
        actions[t] = choice.numpy()
        decision[t] = planner.free(world)  # e.g. Causal PIBT's FREE agents
        goal_rows = distance.rows(world.goal.copy())  # the step hands out new goals
        before = goal_rows.at(world.state_ids)
        return policy.proposals(world, actions[t])

    def reward(_: Episode, __: np.ndarray) -> None:
        own = -1.0 + (before - goal_rows.at(world.state_ids))
        rewards[world.t - 1] = shared_rewards(own, *neighbours(world, 2)) if share else own

    episode.run(steps, propose, reward)
    with torch.no_grad():
        last = policy.critic(*as_tensors(policy.inputs(world, planner))).numpy()
    seconds = time.perf_counter() - start
    return Rollout(obs, cand, mask, prior, nbr_index, nbr_valid, actions, logp, values,
                   decision, rewards, last, world.throughput, seconds)  # fmt: skip


_DISTANCES: dict[tuple, HeuristicTable] = {}
_HEURISTICS: dict[tuple, HeuristicTable] = {}  # the latest guidance graph's only


def rollout_tables(map_: Map, model: str, w: np.ndarray) -> tuple[HeuristicTable, HeuristicTable]:
    """(heuristic under ``w``, unit-cost distance of the rewards), kept per process: their
    rows fill lazily, so reusing them across iterations (and a pool worker across tasks)
    saves the searches."""
    rotates = get_model(model).rotates
    key = (map_.digest(), model)
    if key not in _DISTANCES:
        _DISTANCES[key] = HeuristicTable(map_, None, rotations=rotates, unit_cost=True)
    graph = (*key, np.ascontiguousarray(w).tobytes())
    if graph not in _HEURISTICS:
        _HEURISTICS.clear()
        _HEURISTICS[graph] = HeuristicTable(map_, w, rotations=rotates)
    return _HEURISTICS[graph], _DISTANCES[key]


def collect(
    map_: Map, model: str, agents: int, steps: int, seeds: list[int], policy: AgentPolicy,
    w: np.ndarray, gen: torch.Generator, shield: str = "causal_pibt", reward: str = "shared",
    map_fn: Callable = map,
) -> tuple[list[Rollout], float]:  # fmt: skip
    """One rollout per seed and the wall time they took. A single rollout samples from the
    run's generator ``gen`` here; several each sample from a generator of their own seed,
    so they can run in ``map_fn``'s processes and do not depend on how many there are."""
    start = time.perf_counter()
    if len(seeds) == 1:
        rolls = [rollout(map_, model, agents, steps, seeds[0], policy, w, gen, shield, reward)]
    else:
        job = functools.partial(_seeded_rollout, map_, model, agents, steps, policy, w, shield,
                                reward)  # fmt: skip
        rolls = list(map_fn(job, seeds))
    return rolls, time.perf_counter() - start


def _seeded_rollout(map_, model, agents, steps, policy, w, shield, reward, seed) -> Rollout:
    torch.set_num_threads(1)  # also in a pool's worker
    gen = torch.Generator().manual_seed(seed)
    return rollout(map_, model, agents, steps, seed, policy, w, gen, shield, reward)


def agent_update(policy: AgentPolicy, optimizer, rolls: list[Rollout], config: PPOConfig, gen):
    """PPO on the rollouts (each with its own advantages, then stacked along time);
    minibatches are rows (agent-timesteps), forward by timestep."""
    gae = [decision_gae(r.rewards, r.values, r.decision, r.last_values, config.gamma,
                        config.gae_lambda) for r in rolls]  # fmt: skip

    def stack(name):
        return np.concatenate([getattr(r, name) for r in rolls])

    actions = stack("actions")
    steps, n = actions.shape
    nbr_i, nbr_v = pad_neighbours(
        [i for r in rolls for i in r.nbr_index], [v for r in rolls for v in r.nbr_valid]
    )
    obs = torch.from_numpy(stack("obs"))
    cand = torch.from_numpy(stack("cand"))
    mask = torch.from_numpy(stack("mask"))
    prior = torch.from_numpy(stack("prior"))
    nbr_i, nbr_v = torch.from_numpy(nbr_i), torch.from_numpy(nbr_v)

    def flat(x):
        return torch.as_tensor(x).reshape(steps * n, *x.shape[2:])

    batch = {
        "actions": flat(actions),
        "logp_old": flat(stack("logp")),
        "advantages": flat(np.concatenate([adv for adv, _ in gae])).float(),
        "returns": flat(np.concatenate([ret for _, ret in gae])).float(),
        "values": flat(stack("values")),
        "masks": flat(mask),
        "valid": flat(stack("decision")),
        "group": torch.arange(steps).repeat_interleave(n),  # minibatches of whole timesteps
    }

    def forward(mb):
        # Communication needs every agent of a timestep: run whole timesteps, pick rows.
        rows = mb["index"]
        ts = torch.unique(rows // n)
        args = (obs[ts], cand[ts], nbr_i[ts], nbr_v[ts], mask[ts])
        logits = policy.logits(*args, prior[ts]).flatten(0, 1)
        value = policy.critic(*args).flatten()
        local = torch.searchsorted(ts, rows // n) * n + rows % n
        return logits[local], value[local]

    return ppo_update(policy.actor, policy.critic, optimizer, batch, config, forward, gen)


def measure_training_speed(map_: Map, agents: int = 32, steps: int = 64) -> dict[str, float]:
    """What one SARL iteration costs on ``map_`` (r2, uniform guidance, an untrained
    policy): ``agent_steps_per_s`` of a rollout of ``agents`` x ``steps``, and
    ``update_s``, the seconds of the PPO update on it."""
    w = resolve("uniform", map_)
    policy = AgentPolicy(map_)
    gen = torch.Generator().manual_seed(0)
    rollout_tables(map_, "r2", w)  # built once per training run, not per rollout
    roll = rollout(map_, "r2", agents, steps, 0, policy, w, gen)
    config = PPOConfig(lr=1e-3, rollout_steps=steps)
    optimizer = make_optimizer([*policy.actor.parameters(), *policy.critic.parameters()], config)
    t0 = time.perf_counter()
    agent_update(policy, optimizer, [roll], config, gen)
    return {"agent_steps_per_s": agents * steps / roll.seconds,
            "update_s": time.perf_counter() - t0}  # fmt: skip


def train(scenario: Scenario, out: Path, iterations: int | None = None, resume: bool = False,
          progress: bool = True) -> dict[str, Any]:  # fmt: skip
    """Train ``scenario.train.method``; writes ``out``.pt/.json and ``out``.csv."""
    spec = scenario.train
    iterations = spec.iterations if iterations is None else iterations
    map_ = load_map(scenario.map.spec())
    torch.manual_seed(spec.seed)
    torch.set_num_threads(1)  # rollouts are small; one thread is the fair, repeatable choice
    if spec.method == "cmaes":
        return _train_cmaes(scenario, map_, out, iterations, resume, progress)
    if spec.method == "serl":
        return _train_serl(scenario, map_, out, iterations, resume, progress)
    if spec.method == "sjrl":
        return _train_sjrl(scenario, map_, out, iterations, resume, progress)
    if spec.method == "sillm":
        return _train_sillm(scenario, map_, out, iterations, resume, progress)
    return _train_sarl(scenario, map_, out, iterations, resume, progress)


def _meta(scenario: Scenario, map_: Map, method: str, extra: dict) -> dict[str, Any]:
    train = scenario.to_dict().get("train")
    if train is not None and "iterations" in extra:
        train = {**train, "iterations": extra["iterations"]}  # what ran, --iterations included
    return {
        "method": method,
        "map": map_.name,
        "map_digest": map_.digest(),
        "model": scenario.model,
        "agents": scenario.agents.count,
        "obs_layout": OBS_LAYOUT,
        "train": train,
        "command": " ".join(["sjrl", *sys.argv[1:]]) if sys.argv else "",
        **extra,
    }


def initial_guidance(scenario: Scenario) -> str:
    """The graph training starts from: ``"expert"`` when the scenario's ``[planner]
    guidance`` is, else ``"uniform"``."""
    return "expert" if scenario.planner.guidance == "expert" else "uniform"


def _new_policy(spec, map_: Map) -> AgentPolicy:
    """An untrained agent policy on ``map_`` for ``[train]``'s shield, with or without
    skip connections."""
    kind = policy_class(spec.shield)
    return kind(map_, kind.network(skip=spec.skip), CriticNet(skip=spec.skip))


def _train_sarl(scenario, map_, out, iterations, resume, progress) -> dict[str, Any]:
    spec = scenario.train
    model, agents, steps = scenario.model, scenario.agents.count, spec.rollout_steps
    w = resolve(initial_guidance(scenario), map_)
    policy = _new_policy(spec, map_)
    config = PPOConfig(lr=spec.lr, rollout_steps=steps)
    optimizer = make_optimizer(list(policy.actor.parameters()) + list(policy.critic.parameters()),
                               config)  # fmt: skip
    gen = torch.Generator().manual_seed(spec.seed)
    state = TrainState(out, "sarl", gen, actor=policy.actor, critic=policy.critic,
                       optimizer=optimizer)  # fmt: skip
    start_it, rows = state.restore() if resume else (0, [])
    log = TrainLog(out, iterations, progress, rows)
    with worker_map(spec.workers, spec.pool) as map_fn:
        for it in range(start_it, iterations):
            rolls, seconds = collect(map_, model, agents, steps, _rollout_seeds(spec, it), policy,
                                     w, gen, spec.shield, spec.reward, map_fn)  # fmt: skip
            t0 = time.perf_counter()
            metrics = agent_update(policy, optimizer, rolls, config, gen)
            row = {
                "iteration": it + 1,
                "charts/throughput": float(np.mean([r.throughput for r in rolls])),
                "charts/decisions": int(sum(r.decision.sum() for r in rolls)),
                "charts/agent_steps_per_s": len(rolls) * agents * steps / seconds,
                "charts/update_s": time.perf_counter() - t0,
                **metrics,
            }
            log.add(row)
            state.save(it + 1, log.rows)
    log.close()
    final = log.rows[-1] if log.rows else {}
    meta = _meta(scenario, map_, "sarl", {
        "actor_config": policy.actor.config, "shield": spec.shield, "ppo": config.to_dict(),
        "guidance_init": initial_guidance(scenario), "iterations": iterations, "final": final,
    })  # fmt: skip
    ckpt.save(out, ckpt.Checkpoint(meta, policy.actor.state_dict(), policy.critic.state_dict()))
    return {"method": "sarl", "out": str(out), "log": log.rows}


def _train_sillm(scenario, map_, out, iterations, resume, progress) -> dict[str, Any]:
    """SILLM-style imitation of PIBT for the standard model (sjrl.learn.imitation): DAgger,
    iteration 1 on expert rollouts, later ones on the learner's, each followed by
    cross-entropy on all the states gathered. The state file keeps them for --resume."""
    spec = scenario.train
    w = imitation.check_scenario(scenario, map_)
    heuristic = HeuristicTable(map_, w, rotations=False)
    policy = AgentPolicy(map_)
    policy.actor.eval()
    optimizer = torch.optim.Adam(policy.actor.parameters(), lr=spec.lr)
    gen = torch.Generator().manual_seed(spec.seed)
    state = TrainState(out, "sillm", gen, actor=policy.actor, optimizer=optimizer)
    saved = state.load() if resume else None
    start_it, rows = state.restore() if saved else (0, [])
    data = imitation.Demonstrations(**saved["data"]) if saved else imitation.Demonstrations()
    log = TrainLog(out, iterations, progress, rows)
    for it in range(start_it, iterations):
        row = imitation.iteration(map_, scenario.agents.count, spec.rollout_steps,
                                  _rollout_seeds(spec, it), policy, optimizer, data, w,
                                  heuristic, gen, learner_acts=it > 0)  # fmt: skip
        log.add({"iteration": it + 1, **row})
        state.save(it + 1, log.rows, data=data.state())
    log.close()
    seeds = [s for it in range(iterations) for s in _rollout_seeds(spec, it)]
    meta = _meta(scenario, map_, "sillm", {
        "actor_config": policy.actor.config, "iterations": iterations, "training_seeds": seeds,
        "final": log.rows[-1], **imitation.meta(scenario, data),
    })  # fmt: skip
    # The graph travels with the policy: its heuristic features were computed under it.
    ckpt.save(out, ckpt.Checkpoint(meta, policy.actor.state_dict(), guidance=w))
    return {"method": "sillm", "out": str(out), "log": log.rows}


def _train_sjrl(scenario, map_, out, iterations, resume, progress) -> dict[str, Any]:
    """SJRL: warm up the agent policy on uniform costs (``[train] warmup`` iterations, by
    default a third of ``[train] iterations``), then train both policies on shared
    simulations: each iteration samples ``popsize`` guidance graphs and scores each by the
    throughput of Causal PIBT with the current agent policy (greedy, as at inference) on
    SERL's scoring seeds (in ``[train] workers`` processes): the guidance network's
    returns. The agent policy then takes a PPO update on ``[train] rollouts`` rollouts
    under the guidance network's mean graph (the one it is deployed with), on fresh seeds
    as in SARL."""
    spec = scenario.train
    model, agents, steps = scenario.model, scenario.agents.count, spec.rollout_steps
    initial_w = resolve(initial_guidance(scenario), map_)
    policy = _new_policy(spec, map_)
    config = PPOConfig(lr=spec.lr, rollout_steps=steps)
    agent_opt = make_optimizer(
        list(policy.actor.parameters()) + list(policy.critic.parameters()), config
    )
    features = torch.from_numpy(guidance_features(map_, model, agents, steps, spec.seed))
    net = _guidance_net(scenario, map_)
    guide_opt = make_optimizer(net.parameters(), GUIDANCE_PPO)
    gen = torch.Generator().manual_seed(spec.seed)
    score = _guidance_score(scenario, map_)
    # The default hangs on the scenario, not on --iterations, so that resuming is stable.
    warmup = max(1, spec.iterations // 3) if spec.warmup is None else spec.warmup
    state = TrainState(
        out,
        "sjrl",
        gen,
        actor=policy.actor,
        critic=policy.critic,
        agent_optimizer=agent_opt,
        guidance=net,
        guidance_optimizer=guide_opt,
    )
    start_it, rows = state.restore() if resume else (0, [])
    log = TrainLog(out, iterations, progress, rows)
    with worker_map(spec.workers, spec.pool) as map_fn:
        for it in range(start_it, iterations):
            t0 = time.perf_counter()
            w = initial_w
            guide_metrics: dict[str, float] = {}
            if it >= warmup:
                samples = [
                    net.sample(features, map_, gen, return_raw=True) for _ in range(spec.popsize)
                ]
                graphs = [graph for graph, _ in samples]
                scores = map_fn(functools.partial(score, policy=policy), graphs)
                returns = torch.tensor(list(scores), dtype=torch.float32)
                x = torch.stack([raw for _, raw in samples])
                update = guidance_update(net, guide_opt, features, map_, x, returns, gen)
                guide_metrics = {f"guidance/{k}": v for k, v in update.items()}
                guide_metrics["guidance/charts/throughput"] = float(returns.mean())
                w = net.mean_costs(features, map_)  # the graph the agent is deployed with
            rolls, _ = collect(map_, model, agents, steps, _rollout_seeds(spec, it), policy, w,
                               gen, reward=spec.reward, map_fn=map_fn)  # fmt: skip
            agent_metrics = agent_update(policy, agent_opt, rolls, config, gen)
            row = {
                "iteration": it + 1,
                "charts/phase": "warmup" if it < warmup else "joint",
                "charts/throughput": float(np.mean([r.throughput for r in rolls])),
                "charts/iteration_s": time.perf_counter() - t0,
                **agent_metrics,
                **guide_metrics,
            }
            log.add(row)
            state.save(it + 1, log.rows)
    log.close()
    meta = _meta(scenario, map_, "sjrl", {
        "actor_config": policy.actor.config, "shield": "causal_pibt", "ppo": config.to_dict(),
        "guidance_ppo": GUIDANCE_PPO.to_dict(), "guidance_init": initial_guidance(scenario),
        "iterations": iterations, "warmup_iterations": warmup, "final": log.rows[-1],
    })  # fmt: skip
    ckpt.save(out, ckpt.Checkpoint(
        meta, policy.actor.state_dict(), policy.critic.state_dict(), net.state_dict(),
        net.mean_costs(features, map_),
    ))  # fmt: skip
    return {"method": "sjrl", "out": str(out), "log": log.rows}


def _train_cmaes(scenario, map_, out, iterations, resume, progress) -> dict[str, Any]:
    spec = scenario.train
    evaluate = _guidance_score(scenario, map_)
    state = TrainState(out, "cmaes")
    saved = state.load() if resume else None
    log = TrainLog(out, iterations + 1, progress, saved["log"] if saved else None)  # + start
    x0 = initial_guidance(scenario)

    def save(run: dict[str, Any]) -> None:
        state.save(run["history"][-1]["iteration"], run["history"], run=run)

    with worker_map(spec.workers, spec.pool) as map_fn:
        best, history = optimise_guidance(
            map_, evaluate, iterations, popsize=spec.popsize, seed=spec.seed, x0=x0,
            progress=lambda entry: log.add(entry, "best"), map_fn=map_fn,
            state=saved["run"] if saved else None, save=save,
        )  # fmt: skip
    log.close()
    meta = _meta(scenario, map_, "cmaes", {"iterations": iterations, "final": history[-1]})
    ckpt.save(out, ckpt.Checkpoint(meta, guidance=best))
    return {"method": "cmaes", "out": str(out), "log": history}


def guidance_features(map_: Map, model: str, agents: int, steps: int, seed: int) -> np.ndarray:
    """The guidance network's input [3, H, W]: obstacles, and the visitation and traversal
    frequencies (each scaled to [0, 1]) of a warm-up run of causal_pibt on uniform costs."""
    w = resolve("uniform", map_)
    heuristic, _ = rollout_tables(map_, model, w)  # SJRL's warm-up rollouts reuse it
    world = Episode.start(map_, model, agents, seed, "causal_pibt", heuristic, w).run(steps).world
    visits = world.occupancy.astype(np.float64)
    moves = visits - world.wait_count  # timesteps spent moving or rotating, per vertex
    features = np.zeros((3, map_.height, map_.width), np.float32)
    features[0] = map_.blocked
    rows, cols = map_.cells[:, 0], map_.cells[:, 1]
    features[1, rows, cols] = visits / max(visits.max(), 1.0)
    features[2, rows, cols] = moves / max(moves.max(), 1.0)
    return features


def guidance_update(net, optimizer, features, map_, x, returns, gen) -> dict[str, float]:
    """One PPO update of the guidance network from samples ``x [E, V, 5]`` (unsquashed)
    and their returns ``[E]``. Every vertex is an agent of a one-step game with a shared
    reward (MAPPO style): its own ratio over its 5 edge costs is clipped, and its advantage
    is the sample's normalised return. A joint ratio over all ``5 V`` costs would move far
    outside the clip range with the smallest step."""
    samples, vertices = x.shape[:2]
    valid = torch.from_numpy(valid_edges(map_))

    def per_vertex(rows, actions):
        mean, std = net.distribution(features, map_)
        v = rows % vertices
        return gaussian_logp_entropy(mean[v], std[v].log(), actions, valid[v])

    rows = torch.arange(samples * vertices)
    actions = x.reshape(samples * vertices, 5)
    with torch.no_grad():
        logp_old, _ = per_vertex(rows, actions)
    batch = {
        "actions": actions,
        "logp_old": logp_old,
        "advantages": returns.float().repeat_interleave(vertices),
        "returns": returns.float().repeat_interleave(vertices),
    }

    def forward(mb):
        return (*per_vertex(mb["index"], mb["actions"]), None)

    return ppo_update(None, None, optimizer, batch, GUIDANCE_PPO, forward, gen)


def _guidance_score(scenario, map_):
    """w -> mean throughput of causal_pibt over ``[train] scoring_seeds`` seeds: the
    reward of a guidance graph for SERL and CMA-ES."""
    spec = scenario.train
    seeds = tuple(range(spec.seed, spec.seed + spec.scoring_seeds))
    return functools.partial(evaluate_guidance, map_, scenario.model, "causal_pibt",
                             scenario.agents.count, spec.rollout_steps, seeds)  # fmt: skip


def _guidance_net(scenario, map_) -> GuidanceNet:
    net = GuidanceNet(in_channels=3)
    if initial_guidance(scenario) == "expert":
        net.from_expert(resolve("expert", map_))
    return net


def _train_serl(scenario, map_, out, iterations, resume, progress) -> dict[str, Any]:
    """SERL: the guidance network as a one-step game of the vertices. Each iteration
    samples ``popsize`` guidance graphs, scores each by the throughput of causal_pibt (the
    agents' shared reward), and takes a PPO update with the normalised returns."""
    spec = scenario.train
    model, agents, steps = scenario.model, scenario.agents.count, spec.rollout_steps
    features = torch.from_numpy(guidance_features(map_, model, agents, steps, spec.seed))
    net = _guidance_net(scenario, map_)
    optimizer = make_optimizer(net.parameters(), GUIDANCE_PPO)
    gen = torch.Generator().manual_seed(spec.seed)
    evaluate = _guidance_score(scenario, map_)
    state = TrainState(out, "serl", gen, guidance=net, optimizer=optimizer)
    start_it, rows = state.restore() if resume else (0, [])
    log = TrainLog(out, iterations, progress, rows)
    with worker_map(spec.workers, spec.pool) as map_fn:
        for it in range(start_it, iterations):
            t0 = time.perf_counter()
            samples = [
                net.sample(features, map_, gen, return_raw=True) for _ in range(spec.popsize)
            ]
            scores = list(map_fn(evaluate, [w for w, _ in samples]))
            returns = torch.tensor(scores, dtype=torch.float32)
            x = torch.stack([raw for _, raw in samples])
            metrics = guidance_update(net, optimizer, features, map_, x, returns, gen)
            row = {
                "iteration": it + 1,
                "charts/throughput": float(returns.mean()),
                "charts/throughput_best_sample": float(returns.max()),
                "charts/iteration_s": time.perf_counter() - t0,
                **metrics,
            }
            log.add(row)
            state.save(it + 1, log.rows)
    log.close()
    meta = _meta(scenario, map_, "serl", {"iterations": iterations, "final": log.rows[-1],
                                         "ppo": GUIDANCE_PPO.to_dict()})  # fmt: skip
    guidance = net.mean_costs(features, map_)  # means at inference
    ckpt.save(out, ckpt.Checkpoint(meta, guidance_state=net.state_dict(), guidance=guidance))
    return {"method": "serl", "out": str(out), "log": log.rows}


def _rollout_seeds(spec, it: int) -> list[int]:
    """The world seeds of iteration ``it``'s ``[train] rollouts`` rollouts."""
    first = spec.seed * 100003 + it * spec.rollouts
    return list(range(first, first + spec.rollouts))


class TrainState:
    """``out.state.pt``, rewritten after every iteration: the run's modules and optimisers
    (``parts``), its generator, the iteration reached, the log and any picklable extras
    (cmaes: the optimiser). ``--resume`` restores it, so a resumed run continues exactly
    as an uninterrupted one would."""

    def __init__(self, out: Path, method: str, gen: torch.Generator | None = None, **parts):
        self.path = Path(out).with_suffix(".state.pt")
        self.method, self.gen, self.parts = method, gen, parts

    def load(self) -> dict[str, Any] | None:
        """The saved state (parts not yet restored), or None when there is none."""
        if not self.path.is_file():
            return None
        state = torch.load(self.path, weights_only=False)
        if state.get("method") != self.method:
            raise ValueError(
                f"{self.path} is the state of a {state.get('method')} run, not {self.method}"
            )
        return state

    def restore(self) -> tuple[int, list[dict]]:
        """(iterations done, log rows) after restoring every part; (0, []) without a state."""
        state = self.load()
        if state is None:
            return 0, []
        for name, part in self.parts.items():
            part.load_state_dict(state[name])
        if self.gen is not None:
            self.gen.set_state(state["generator"])
        return state["iteration"], state["log"]

    def save(self, iteration: int, rows: list[dict], **extra: Any) -> None:
        state = {name: part.state_dict() for name, part in self.parts.items()}
        if self.gen is not None:
            state["generator"] = self.gen.get_state()
        torch.save({**state, **extra, "method": self.method, "iteration": iteration,
                    "log": rows}, self.path)  # fmt: skip


class TrainLog:
    """One row per iteration: kept in memory, rewritten to ``out.csv``, shown on a bar."""

    def __init__(self, out: Path, total: int, progress: bool, rows: list[dict] | None = None):
        self.rows = list(rows or [])
        self.csv = Path(out).with_suffix(".csv")
        self.bar = None
        if progress and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=len(self.rows), unit="it", file=sys.stderr)

    def add(self, row: dict, figure: str = "charts/throughput") -> None:
        self.rows.append(row)
        _write_csv(self.csv, self.rows)
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix({figure.split("/")[-1]: f"{row[figure]:.3f}"})

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _write_csv(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, keys)
        writer.writeheader()
        writer.writerows(rows)
