"""Multi-agent PPO pieces (docs/architecture.md section 8), independent of the networks.

Read top to bottom as in CleanRL's ppo.py: the config, advantage estimation (standard GAE
and its decision-point form for Causal PIBT agents, who act only when FREE), the seed's
reward sharing, the log-probability helpers and the clipped update.

The functions take arrays: the advantage and reward functions accept numpy arrays or
torch tensors and answer in the same kind (numpy float64, or a tensor of the rewards'
dtype and device); :func:`ppo_update` works on torch tensors and calls a pluggable
``forward`` so that one update serves the per-agent categorical policy over the 5
candidate vertices and the single-step Gaussian "bandit" policy of the guidance network.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
import torch
from torch import nn

ArrayLike = Any
"""A numpy array, a torch tensor (any device) or anything ``np.asarray`` takes."""


# Config -------------------------------------------------------------------------------


@dataclass(frozen=True)
class PPOConfig:
    """Hyperparameters of one PPO learner; the defaults are the agent policy's (the seed's)."""

    lr: float = 5e-5
    """Adam learning rate (see :func:`make_optimizer`); the guidance network uses 5e-4."""
    clip: float = 0.2
    """Clip range epsilon of the probability ratio; the guidance network uses 0.1."""
    gae_lambda: float = 0.95
    """GAE lambda: 0 is the one-step TD error, 1 the Monte Carlo return."""
    gamma: float = 0.99
    """Discount per timestep (also across the timesteps between two decisions)."""
    max_grad_norm: float = 1.0
    """Gradients are clipped to this global L2 norm before every optimiser step."""
    target_kl: float | None = 0.02
    """Stop the update before a minibatch whose approx KL to the rollout policy exceeds this
    (None: never stop early)."""
    epochs: int = 4
    """Passes over the batch per update."""
    num_minibatches: int = 4
    """Minibatches per epoch; the batch's valid rows are shuffled and split this many ways
    (a count rather than a size, since the number of decision points per rollout varies)."""
    value_coef: float = 0.5
    """Weight of the value loss ``0.5 * mean((V - returns)^2)`` in the total loss."""
    entropy_coef: float = 0.01
    """Weight of the entropy bonus (subtracted from the loss)."""
    rollout_steps: int = 512
    """Timesteps simulated per rollout before an update (the seed's batch of 512 steps)."""
    normalize_advantages: bool = True
    """Standardise the advantages over the batch's valid rows (mean 0, std 1) before the
    update; for the bandit policy this turns raw returns into normalised returns."""

    def __post_init__(self) -> None:
        def need(ok: bool, name: str, rule: str) -> None:
            if not ok:
                raise ValueError(f"PPOConfig.{name} must be {rule}, got {getattr(self, name)!r}")

        def number(name: str) -> float:
            value = getattr(self, name)
            need(
                isinstance(value, int | float) and not isinstance(value, bool)
                and math.isfinite(value),
                name,
                "a finite number",
            )
            return float(value)

        def count(name: str) -> None:
            value = getattr(self, name)
            need(isinstance(value, int) and not isinstance(value, bool) and value >= 1, name,
                 "an integer >= 1")

        need(number("lr") > 0, "lr", "> 0")
        need(number("clip") > 0, "clip", "> 0")
        need(0 <= number("gae_lambda") <= 1, "gae_lambda", "in [0, 1]")
        need(0 <= number("gamma") <= 1, "gamma", "in [0, 1]")
        need(number("max_grad_norm") > 0, "max_grad_norm", "> 0")
        if self.target_kl is not None:
            need(number("target_kl") > 0, "target_kl", "> 0 or None")
        count("epochs")
        count("num_minibatches")
        need(number("value_coef") >= 0, "value_coef", ">= 0")
        need(number("entropy_coef") >= 0, "entropy_coef", ">= 0")
        count("rollout_steps")
        need(isinstance(self.normalize_advantages, bool), "normalize_advantages", "a bool")

    def to_dict(self) -> dict[str, Any]:
        """The fields as a plain dict (checkpoint metadata)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


AGENT_PPO = PPOConfig()
"""The agent policy's settings (docs/architecture.md section 8)."""

GUIDANCE_PPO = replace(
    AGENT_PPO, lr=5e-4, clip=0.1, value_coef=0.0, entropy_coef=0.0, num_minibatches=1
)
"""The guidance network's settings: a single-step game of the vertices without a critic
(advantages are the normalised shared returns) and without an entropy bonus (the sampled
costs' spread is the network's own to learn)."""


def make_optimizer(params: Iterable[nn.Parameter], config: PPOConfig) -> torch.optim.Adam:
    """Adam at ``config.lr`` with eps 1e-5, as CleanRL's PPO."""
    return torch.optim.Adam(params, lr=config.lr, eps=1e-5)


# Advantages ---------------------------------------------------------------------------


def gae(
    rewards: ArrayLike,
    values: ArrayLike,
    dones: ArrayLike,
    last_value: float,
    gamma: float,
    lam: float,
) -> tuple[ArrayLike, ArrayLike]:
    """Generalised advantage estimation for one trajectory; ``(advantages [T], returns [T])``.

    ``rewards[t]`` follows the action at t, ``values[t] = V(s_t)``, ``dones[t]`` is True
    when the episode ended with step t (nothing after it is bootstrapped) and
    ``last_value = V(s_T)``. With ``V(s_T) = last_value`` and ``m_t = 1 - dones[t]``::

        delta_t = r_t + gamma * m_t * V(s_{t+1}) - V(s_t)
        A_t     = delta_t + gamma * lam * m_t * A_{t+1}        (A_T = 0)
        R_t     = A_t + V(s_t)
    """
    r, v = _float(rewards), _float(values)
    keep = 1.0 - _float(dones)
    advantages = np.zeros_like(r)
    next_value, next_adv = float(last_value), 0.0
    for t in reversed(range(r.shape[0])):
        delta = r[t] + gamma * next_value * keep[t] - v[t]
        next_adv = delta + gamma * lam * keep[t] * next_adv
        advantages[t] = next_adv
        next_value = v[t]
    return _like(advantages, rewards), _like(advantages + v, rewards)


def decision_gae(
    rewards: ArrayLike,
    values: ArrayLike,
    decision: ArrayLike,
    last_values: ArrayLike,
    gamma: float,
    lam: float,
) -> tuple[ArrayLike, ArrayLike]:
    """GAE over each agent's decision points; ``(advantages [T, N], returns [T, N])``.

    Agents act only at their decision points (``decision[t, i]``: agent i was FREE at t
    and chose a candidate), so agent i's transition k runs from its decision at
    ``t_k`` to its next one at ``t_{k+1} = t_k + D``. ``rewards[t, i]`` is the agent's
    reward for timestep t, ``values[t, i]`` its value at t (read at decisions only) and
    ``last_values[i]`` its value at T, which stands in for the next decision of every
    transition still open when the rollout ends. Per agent::

        G_k     = sum_{u=0}^{D-1} gamma^u r_{t_k + u}          (rewards until the next decision)
        delta_k = G_k + gamma^D V(t_{k+1}) - V(t_k)
        A_k     = delta_k + (gamma * lam)^D A_{k+1}            (A = 0 past the rollout)
        R_k     = A_k + V(t_k)

    Entries off decision points are 0 in both outputs. Rewards before an agent's first
    decision in the rollout belong to a transition of the previous rollout and are
    dropped. When every timestep is a decision, D = 1 and this is :func:`gae` with no
    dones, term for term (the accumulators below reset to ``G = r_t``, ``gamma^1``,
    ``(gamma * lam)^1`` at every step). Vectorised over agents, one backward pass over T.
    """
    r, v = _float(rewards), _float(values)
    is_decision = _bool(decision)
    T, N = r.shape
    if v.shape != (T, N) or is_decision.shape != (T, N):
        raise ValueError(
            f"rewards, values and decision must all be [T, N]; got {r.shape}, {v.shape}, "
            f"{is_decision.shape}"
        )
    advantages = np.zeros((T, N))
    # Per agent, seen from timestep t: value and advantage of its next decision, the
    # discounted rewards from t up to that decision, and gamma^D, (gamma*lam)^D for D
    # the steps from t to it.
    next_value = _float(last_values).reshape(N).copy()
    next_adv = np.zeros(N)
    reward_sum = np.zeros(N)
    discount = np.ones(N)
    trace = np.ones(N)
    for t in reversed(range(T)):
        reward_sum = r[t] + gamma * reward_sum
        discount = discount * gamma
        trace = trace * (gamma * lam)
        here = is_decision[t]
        delta = reward_sum + discount * next_value - v[t]
        adv = delta + trace * next_adv
        advantages[t] = np.where(here, adv, 0.0)
        # A decision here is the next decision of the timesteps before it.
        next_value = np.where(here, v[t], next_value)
        next_adv = np.where(here, adv, next_adv)
        reward_sum = np.where(here, 0.0, reward_sum)
        discount = np.where(here, 1.0, discount)
        trace = np.where(here, 1.0, trace)
    returns = np.where(is_decision, advantages + v, 0.0)
    return _like(advantages, rewards), _like(returns, rewards)


def shared_rewards(
    step_rewards: ArrayLike, neighbour_index: ArrayLike, neighbour_valid: ArrayLike
) -> ArrayLike:
    """Each agent's reward plus the mean reward of the agents in its view; ``[N]``.

    ``neighbour_index[i, k]`` lists the other agents in agent i's view where
    ``neighbour_valid[i, k]`` (as :func:`sjrl.learn.obs.neighbours` gives them, radius 2
    for the 5x5 view; padding entries may hold any index). The agent itself must not be
    listed. An agent with no neighbour gets only its own reward.
    """
    r = _float(step_rewards)
    index = np.asarray(_numpy(neighbour_index), dtype=np.int64)
    valid = _bool(neighbour_valid)
    if index.shape != valid.shape or index.ndim != 2 or index.shape[0] != r.shape[0]:
        raise ValueError(
            f"expected step_rewards [N] and neighbour_index / neighbour_valid [N, K]; got "
            f"{r.shape}, {index.shape}, {valid.shape}"
        )
    gathered = np.where(valid, r[np.where(valid, index, 0)], 0.0)
    count = valid.sum(axis=1)
    mean = np.divide(gathered.sum(axis=1), count, out=np.zeros_like(r), where=count > 0)
    return _like(r + mean, step_rewards)


# Log-probabilities --------------------------------------------------------------------


def categorical_logp_entropy(
    logits: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Log-probability of ``actions [B]`` and entropy under a categorical; both ``[B]``.

    ``logits [B, A]``; ``mask [B, A]`` (True = allowed) removes the other choices, which
    then have probability 0 and add nothing to the entropy. Logits that are already
    ``-inf`` (masked by the network) count as masked too. Every row needs an allowed
    choice (stay always is one).
    """
    # The most negative finite logit instead of -inf: p * log p is then 0 * finite, so
    # neither the entropy nor its gradient turns into NaN.
    lowest = torch.finfo(logits.dtype).min
    logits = logits.clamp(min=lowest)
    if mask is not None:
        logits = logits.masked_fill(~mask.bool(), lowest)
    log_p = torch.log_softmax(logits, dim=-1)
    logp = log_p.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)
    entropy = -(log_p.exp() * log_p).sum(-1)
    return logp, entropy


_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def gaussian_logp_entropy(
    mean: torch.Tensor,
    log_std: torch.Tensor,
    actions: torch.Tensor,
    mask: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Log-density of ``actions`` and entropy under a diagonal Gaussian; both ``[B]``.

    ``mean`` and ``actions`` are ``[B, ...]`` (e.g. ``[B, V, 5]``), ``log_std``
    broadcasts to them; ``mask`` (True = a real edge, broadcastable) keeps only those
    dimensions. Both are summed over every dimension but the first, so one sample is one
    action of the bandit. Pass the sample *before* any squashing (arctan into [1, 10]):
    the squash's Jacobian is the same under old and new policy and cancels in the ratio.
    """
    log_std = log_std.expand_as(mean)
    z = (actions - mean) * torch.exp(-log_std)
    logp = -0.5 * z * z - log_std - _LOG_SQRT_2PI
    entropy = 0.5 + _LOG_SQRT_2PI + log_std
    if mask is not None:
        keep = mask.to(mean.dtype).expand_as(mean)
        logp, entropy = logp * keep, entropy * keep
    return logp.flatten(1).sum(1), entropy.flatten(1).sum(1)


# Update -------------------------------------------------------------------------------


def ppo_loss(
    logp: torch.Tensor,
    logp_old: torch.Tensor,
    advantages: torch.Tensor,
    entropy: torch.Tensor,
    values: torch.Tensor | None,
    returns: torch.Tensor | None,
    config: PPOConfig,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The clipped PPO loss of one minibatch and its parts (detached).

    ``loss = policy - entropy_coef * entropy + value_coef * value`` with
    ``policy = mean(max(-A * ratio, -A * clip(ratio, 1 - eps, 1 + eps)))``,
    ``value = 0.5 * mean((V - returns)^2)`` (0 without values) and CleanRL's
    ``approx_kl = mean((ratio - 1) - log ratio)``.
    """
    log_ratio = logp - logp_old
    ratio = log_ratio.exp()
    clipped = ratio.clamp(1.0 - config.clip, 1.0 + config.clip)
    policy_loss = torch.max(-advantages * ratio, -advantages * clipped).mean()
    if values is None:
        value_loss = torch.zeros((), dtype=logp.dtype, device=logp.device)
    else:
        if returns is None:
            raise ValueError("a value prediction needs batch['returns']")
        value_loss = 0.5 * (values.reshape(returns.shape) - returns).pow(2).mean()
    entropy_mean = entropy.mean()
    loss = policy_loss - config.entropy_coef * entropy_mean + config.value_coef * value_loss
    with torch.no_grad():
        parts = {
            "policy": policy_loss.detach(),
            "value": value_loss.detach(),
            "entropy": entropy_mean.detach(),
            "approx_kl": ((ratio - 1.0) - log_ratio).mean(),
            "clipfrac": ((ratio - 1.0).abs() > config.clip).float().mean(),
        }
    return loss, parts


Forward = Callable[[dict[str, torch.Tensor]], tuple]
"""``forward(minibatch)`` -> ``(logits, values)`` or ``(logp, entropy, values)``."""


def ppo_update(
    policy: nn.Module | None,
    value_fn: nn.Module | None,
    optimizer: torch.optim.Optimizer,
    batch: Mapping[str, torch.Tensor],
    config: PPOConfig,
    forward: Forward,
    generator: torch.Generator | None = None,
) -> dict[str, float]:
    """``config.epochs`` passes of clipped PPO over ``batch``; the update's metrics.

    ``batch`` holds tensors with B rows: ``actions``, ``logp_old`` (of the rollout policy),
    ``advantages``, ``returns`` (needed when forward gives values), optionally ``masks``
    (``[B, A]`` bool, allowed choices), ``valid`` (``[B]`` bool: rows that are samples,
    e.g. decision points of a flattened ``[T * N]`` buffer; default all), ``values``
    (rollout values, for ``losses/explained_variance``), ``group`` (``[B]`` int:
    minibatches are then unions of whole groups, e.g. timesteps whose forward pass needs
    all their agents) and any observation tensors.
    Every tensor with B rows is cut to the minibatch; anything else is passed unchanged.

    ``forward(mb)`` gets that minibatch dict, with ``mb["index"]`` the LongTensor of its
    rows in ``batch`` (to reach data it cannot slice, e.g. a whole timestep's agents), and
    returns either ``(logits [b, A], values [b] | None)``, a categorical over
    ``mb["actions"]`` masked by ``mb["masks"]``, or ``(logp [b], entropy [b], values [b] |
    None)`` for any other distribution (see :func:`gaussian_logp_entropy`).

    Advantages are standardised once over the valid rows when
    ``config.normalize_advantages``. Before each gradient step the minibatch's approx KL
    is checked; above ``config.target_kl`` (or not finite) the update stops without that
    step. Gradients of ``policy`` and ``value_fn`` (the optimiser's parameters when both
    are None) are clipped to ``config.max_grad_norm``. ``generator`` seeds the shuffling.

    Metrics: ``losses/policy``, ``losses/value``, ``losses/entropy``, ``losses/clipfrac``
    (means over the minibatches evaluated), ``losses/approx_kl`` (the last one measured,
    i.e. the one that stopped the update if it stopped), ``charts/epochs_run`` (epochs in
    which a gradient step was taken), ``charts/gradient_steps``, ``charts/early_stopped``
    (1.0 or 0.0) and, with ``batch["values"]``, ``losses/explained_variance``.
    """
    size = batch["advantages"].shape[0]
    rows = _valid_rows(batch, size)
    advantages = _training_advantages(batch["advantages"], rows, config.normalize_advantages)
    params = _parameters(policy, value_fn, optimizer)
    groups = batch["group"].reshape(size)[rows] if "group" in batch else None

    evaluated: list[dict[str, float]] = []
    gradient_steps, epochs_run, stopped = 0, 0, False
    for _epoch in range(config.epochs):
        minibatches = _minibatches(rows, groups, config.num_minibatches, generator)
        parts, stopped = _train_epoch(
            forward, optimizer, params, batch, advantages, minibatches, config
        )
        # The minibatch that stopped the update was evaluated but took no step.
        steps = len(parts) - 1 if stopped else len(parts)
        evaluated += parts
        gradient_steps += steps
        epochs_run += steps > 0
        if stopped:
            break
    return _ppo_metrics(batch, rows, evaluated, epochs_run, gradient_steps, stopped)


def _valid_rows(batch: Mapping[str, torch.Tensor], size: int) -> torch.Tensor:
    """The indices of the batch rows that are samples (every row without ``batch["valid"]``)."""
    if "valid" in batch:
        rows = torch.nonzero(batch["valid"].bool().reshape(size)).squeeze(1)
    else:
        rows = torch.arange(size, device=batch["advantages"].device)
    if rows.numel() == 0:
        raise ValueError("ppo_update: the batch has no valid rows")
    return rows


def _training_advantages(
    advantages: torch.Tensor, rows: torch.Tensor, normalize: bool
) -> torch.Tensor:
    """A detached float copy of the advantages, standardised over ``rows`` if ``normalize``."""
    advantages = advantages.detach().float().clone()
    if normalize and rows.numel() > 1:
        picked = advantages[rows]
        advantages[rows] = (picked - picked.mean()) / (picked.std() + 1e-8)
    return advantages


def _train_epoch(
    forward: Forward,
    optimizer: torch.optim.Optimizer,
    params: list[nn.Parameter],
    batch: Mapping[str, torch.Tensor],
    advantages: torch.Tensor,
    minibatches: list[torch.Tensor],
    config: PPOConfig,
) -> tuple[list[dict[str, float]], bool]:
    """One pass over ``minibatches``, a gradient step each; ``(parts, stopped)``.

    ``parts`` are the loss parts of every minibatch evaluated; ``stopped`` says that the
    last one's approx KL ended the update before its step.
    """
    evaluated = []
    for index in minibatches:
        mb = _cut_minibatch(batch, index, advantages.shape[0])
        logp, entropy, values = _distribution(forward(mb), mb)
        loss, parts = ppo_loss(
            logp, mb["logp_old"], advantages[index], entropy, values, mb.get("returns"), config
        )
        evaluated.append({key: float(value) for key, value in parts.items()})
        # "not <=" also stops on a NaN KL (a diverged policy).
        if config.target_kl is not None and not evaluated[-1]["approx_kl"] <= config.target_kl:
            return evaluated, True
        optimizer.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(params, config.max_grad_norm)
        optimizer.step()
    return evaluated, False


def _cut_minibatch(
    batch: Mapping[str, torch.Tensor], index: torch.Tensor, size: int
) -> dict[str, torch.Tensor]:
    """The rows ``index`` of every tensor in ``batch`` with ``size`` rows, the rest unchanged,
    and ``"index"`` itself."""
    mb = {
        key: value[index]
        if isinstance(value, torch.Tensor) and value.ndim and value.shape[0] == size
        else value
        for key, value in batch.items()
    }
    mb["index"] = index
    return mb


def _ppo_metrics(
    batch: Mapping[str, torch.Tensor],
    rows: torch.Tensor,
    evaluated: list[dict[str, float]],
    epochs_run: int,
    gradient_steps: int,
    stopped: bool,
) -> dict[str, float]:
    """The metrics :func:`ppo_update` returns, from the loss parts of its minibatches."""
    sums = dict.fromkeys(("policy", "value", "entropy", "clipfrac"), 0.0)
    for parts in evaluated:
        for key in sums:
            sums[key] += parts[key]
    metrics = {f"losses/{key}": total / len(evaluated) for key, total in sums.items()}
    metrics["losses/approx_kl"] = evaluated[-1]["approx_kl"]
    metrics["charts/epochs_run"] = float(epochs_run)
    metrics["charts/gradient_steps"] = float(gradient_steps)
    metrics["charts/early_stopped"] = float(stopped)
    if "values" in batch and "returns" in batch:
        size = batch["advantages"].shape[0]
        metrics["losses/explained_variance"] = explained_variance(
            batch["values"].reshape(size)[rows], batch["returns"].reshape(size)[rows]
        )
    return metrics


def _minibatches(
    rows: torch.Tensor, groups: torch.Tensor | None, count: int, generator
) -> list[torch.Tensor]:
    """One epoch's minibatches of ``rows``: shuffled rows cut ``count`` ways, or, given
    each row's group, shuffled whole groups cut ``count`` ways."""
    if groups is None:
        order = rows[torch.randperm(rows.numel(), generator=generator).to(rows.device)]
        return list(order.split(math.ceil(rows.numel() / count)))
    ids = torch.unique(groups)
    ids = ids[torch.randperm(ids.numel(), generator=generator).to(ids.device)]
    return [rows[torch.isin(groups, chunk)] for chunk in ids.tensor_split(min(count, ids.numel()))]


def explained_variance(predicted: torch.Tensor, target: torch.Tensor) -> float:
    """``1 - Var(target - predicted) / Var(target)`` (NaN when the target is constant)."""
    var = float(target.float().var(unbiased=False))
    if var == 0:
        return float("nan")
    return 1.0 - float((target.float() - predicted.float()).var(unbiased=False)) / var


def _distribution(out: tuple, mb: Mapping[str, torch.Tensor]):
    """``(logp, entropy, values)`` from either form of forward's answer."""
    if len(out) == 2:
        logits, values = out
        logp, entropy = categorical_logp_entropy(logits, mb["actions"], mb.get("masks"))
        return logp, entropy, values
    if len(out) == 3:
        return out
    raise ValueError(
        f"forward must return (logits, values) or (logp, entropy, values), got {len(out)} items"
    )


def _parameters(
    policy: nn.Module | None, value_fn: nn.Module | None, optimizer: torch.optim.Optimizer
) -> list[nn.Parameter]:
    """The parameters whose gradients are clipped together (each once, if shared)."""
    modules = [m for m in (policy, value_fn) if m is not None]
    if modules:
        candidates = (p for m in modules for p in m.parameters())
    else:
        candidates = (p for group in optimizer.param_groups for p in group["params"])
    seen: dict[int, nn.Parameter] = {}
    for p in candidates:
        seen.setdefault(id(p), p)
    return list(seen.values())


# Array plumbing -----------------------------------------------------------------------


def _numpy(x: ArrayLike) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def _float(x: ArrayLike) -> np.ndarray:
    return np.asarray(_numpy(x), dtype=np.float64)


def _bool(x: ArrayLike) -> np.ndarray:
    return np.asarray(_numpy(x), dtype=bool)


def _like(result: np.ndarray, reference: ArrayLike) -> ArrayLike:
    """``result`` as a tensor of ``reference``'s float dtype and device, or as numpy."""
    if isinstance(reference, torch.Tensor):
        dtype = reference.dtype if reference.is_floating_point() else torch.float32
        return torch.as_tensor(result, dtype=dtype, device=reference.device)
    return result
