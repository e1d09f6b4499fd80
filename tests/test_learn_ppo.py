"""PPO pieces: GAE by hand, decision-point GAE, reward sharing, the clipped update."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from sjrl.learn.ppo import (
    AGENT_PPO,
    GUIDANCE_PPO,
    PPOConfig,
    categorical_logp_entropy,
    decision_gae,
    gae,
    gaussian_logp_entropy,
    make_optimizer,
    ppo_loss,
    ppo_update,
    shared_rewards,
)

# Config -------------------------------------------------------------------------------


def test_config_defaults_are_the_seeds():
    c = AGENT_PPO
    assert (c.lr, c.clip, c.gae_lambda, c.gamma) == (5e-5, 0.2, 0.95, 0.99)
    assert (c.max_grad_norm, c.target_kl, c.rollout_steps) == (1.0, 0.02, 512)
    assert (GUIDANCE_PPO.lr, GUIDANCE_PPO.clip) == (5e-4, 0.1)
    assert PPOConfig().to_dict()["epochs"] == 4


@pytest.mark.parametrize(
    ("field", "value"),
    [("lr", 0.0), ("clip", -0.1), ("gamma", 1.5), ("gae_lambda", float("nan")),
     ("epochs", 0), ("num_minibatches", 2.0), ("target_kl", 0.0), ("entropy_coef", -1.0),
     ("normalize_advantages", 1)],
)
def test_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=f"PPOConfig.{field} must be"):
        PPOConfig(**{field: value})


# Advantages ---------------------------------------------------------------------------


def test_gae_three_steps_by_hand():
    # gamma = 0.5, lam = 0.5, so gamma * lam = 0.25; V(s_3) = last_value = 4.
    r, v = [1.0, 0.0, 2.0], [0.5, 1.0, 2.0]
    adv, ret = gae(r, v, [False, False, False], 4.0, gamma=0.5, lam=0.5)
    # delta_2 = 2 + 0.5 * 4 - 2 = 2            A_2 = 2
    # delta_1 = 0 + 0.5 * 2 - 1 = 0            A_1 = 0 + 0.25 * 2 = 0.5
    # delta_0 = 1 + 0.5 * 1 - 0.5 = 1          A_0 = 1 + 0.25 * 0.5 = 1.125
    np.testing.assert_allclose(adv, [1.125, 0.5, 2.0])
    np.testing.assert_allclose(ret, [1.625, 1.5, 4.0])


def test_gae_done_stops_bootstrap():
    # The episode ends with step 1: neither V(s_2) nor A_2 reach step 1.
    adv, _ = gae([1.0, 0.0, 2.0], [0.5, 1.0, 2.0], [False, True, False], 4.0, 0.5, 0.5)
    # A_2 = 2; delta_1 = 0 - 1 = -1, A_1 = -1; delta_0 = 1 + 0.5 - 0.5 = 1, A_0 = 1 - 0.25
    np.testing.assert_allclose(adv, [0.75, -1.0, 2.0])


def test_decision_gae_with_every_step_a_decision_is_gae():
    rng = np.random.default_rng(0)
    T, N = 7, 3
    r, v, last = rng.normal(size=(T, N)), rng.normal(size=(T, N)), rng.normal(size=N)
    adv, ret = decision_gae(r, v, np.ones((T, N), bool), last, 0.99, 0.95)
    for i in range(N):
        a_i, r_i = gae(r[:, i], v[:, i], np.zeros(T, bool), last[i], 0.99, 0.95)
        np.testing.assert_allclose(adv[:, i], a_i, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ret[:, i], r_i, rtol=0, atol=1e-12)


def test_decision_gae_gap_of_two_by_hand():
    # Agent 0 decides at t = 0 and t = 2 (the decision at 0 spans two steps); agent 1
    # decides at t = 1 only, so its transition runs to the end of the rollout (T = 4).
    gamma, lam = 0.5, 0.5
    r = np.array([[1.0, 9.0], [2.0, 1.0], [0.0, 2.0], [4.0, 4.0]])
    v = np.array([[1.0, 9.0], [9.0, 1.0], [2.0, 9.0], [9.0, 9.0]])  # 9s: not decisions
    decision = np.array([[True, False], [False, True], [True, False], [False, False]])
    last = np.array([8.0, 2.0])
    adv, ret = decision_gae(r, v, decision, last, gamma, lam)
    # Agent 0, decision at t = 2 (D = 2 to T): G = 0 + 0.5 * 4 = 2;
    #   delta = 2 + 0.25 * 8 - 2 = 2, A = 2.
    # Agent 0, decision at t = 0 (D = 2): G = 1 + 0.5 * 2 = 2;
    #   delta = 2 + 0.25 * V(2) - V(0) = 2 + 0.5 - 1 = 1.5, A = 1.5 + 0.25^2 * 2 = 1.625.
    # Agent 1, decision at t = 1 (D = 3 to T): G = 1 + 0.5 * 2 + 0.25 * 4 = 3;
    #   delta = 3 + 0.125 * 2 - 1 = 2.25, A = 2.25. Its reward 9 at t = 0 is dropped.
    expected = np.array([[1.625, 0.0], [0.0, 2.25], [2.0, 0.0], [0.0, 0.0]])
    np.testing.assert_allclose(adv, expected)
    np.testing.assert_allclose(ret, np.where(decision, expected + v, 0.0))


def test_decision_gae_answers_in_tensors_for_tensors():
    r = torch.ones(3, 2)
    adv, ret = decision_gae(r, torch.zeros(3, 2), torch.ones(3, 2, dtype=torch.bool),
                            torch.zeros(2), 0.9, 1.0)
    assert isinstance(adv, torch.Tensor) and adv.dtype == torch.float32
    # lam = 1, V = 0: the discounted reward sums 1 + 0.9 + 0.81, 1 + 0.9, 1.
    torch.testing.assert_close(ret[:, 0], torch.tensor([2.71, 1.9, 1.0]))


def test_shared_rewards_by_hand():
    rewards = np.array([1.0, -1.0, 3.0, 5.0])
    # Agent 0 sees 1 and 2, agent 1 sees 0, agent 2 sees nobody, agent 3 sees 2.
    index = np.array([[1, 2], [0, 1], [2, 2], [2, 3]])
    valid = np.array([[True, True], [True, False], [False, False], [True, False]])
    out = shared_rewards(rewards, index, valid)
    np.testing.assert_allclose(out, [1 + (-1 + 3) / 2, -1 + 1, 3.0, 5 + 3])


def test_shared_rewards_without_any_neighbour_column():
    out = shared_rewards(np.array([2.0, 3.0]), np.zeros((2, 0), int), np.zeros((2, 0), bool))
    np.testing.assert_allclose(out, [2.0, 3.0])


# Log-probabilities --------------------------------------------------------------------


def test_categorical_mask_removes_choices():
    logits = torch.zeros(2, 5)
    mask = torch.tensor([[True, False, False, False, True], [True] * 5])
    logp, entropy = categorical_logp_entropy(logits, torch.tensor([4, 2]), mask)
    torch.testing.assert_close(logp, torch.tensor([math.log(0.5), math.log(0.2)]))
    torch.testing.assert_close(entropy, torch.tensor([math.log(2), math.log(5)]))


def test_categorical_with_minus_inf_logits_has_finite_gradients():
    logits = torch.tensor([[0.0, float("-inf"), 1.0, float("-inf"), 0.0]], requires_grad=True)
    logp, entropy = categorical_logp_entropy(logits, torch.tensor([2]))
    (logp + entropy).sum().backward()
    assert torch.isfinite(entropy).all() and torch.isfinite(logits.grad).all()
    assert logits.grad[0, 1] == 0.0


def test_gaussian_matches_torch_distributions():
    mean, log_std = torch.randn(3, 4, 5), torch.randn(4, 5) * 0.3
    actions = torch.randn(3, 4, 5)
    mask = torch.rand(4, 5) > 0.3
    logp, entropy = gaussian_logp_entropy(mean, log_std, actions, mask)
    dist = torch.distributions.Normal(mean, log_std.exp().expand_as(mean))
    torch.testing.assert_close(logp, (dist.log_prob(actions) * mask).flatten(1).sum(1))
    torch.testing.assert_close(entropy, (dist.entropy() * mask).flatten(1).sum(1))


# Update -------------------------------------------------------------------------------


def agent_problem(seed: int = 0, rows: int = 256, features: int = 8):
    """A linear policy and critic on random features, and a batch sampled from it."""
    torch.manual_seed(seed)
    policy, critic = torch.nn.Linear(features, 5), torch.nn.Linear(features, 1)
    obs = torch.randn(rows, features)
    masks = torch.rand(rows, 5) > 0.3
    masks[:, 4] = True  # stay is always a candidate
    with torch.no_grad():
        logits = policy(obs).masked_fill(~masks, torch.finfo(torch.float32).min)
        actions = torch.distributions.Categorical(logits=logits).sample()
        logp_old, _ = categorical_logp_entropy(policy(obs), actions, masks)
    batch = {
        "obs": obs,
        "actions": actions,
        "logp_old": logp_old,
        "advantages": torch.randn(rows),
        "returns": torch.randn(rows),
        "masks": masks,
    }

    def forward(mb):
        return policy(mb["obs"]), critic(mb["obs"]).squeeze(-1)

    return policy, critic, batch, forward


def surrogate_plus_value(policy, critic, batch, config):
    with torch.no_grad():
        logits, values = policy(batch["obs"]), critic(batch["obs"]).squeeze(-1)
        logp, entropy = categorical_logp_entropy(logits, batch["actions"], batch["masks"])
        adv = batch["advantages"]
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        _, parts = ppo_loss(logp, batch["logp_old"], adv, entropy, values, batch["returns"],
                            config)
    return float(parts["policy"] + parts["value"])


def test_one_update_lowers_the_loss():
    policy, critic, batch, forward = agent_problem()
    config = PPOConfig(lr=1e-2, target_kl=None, epochs=4, num_minibatches=4)
    optimizer = make_optimizer([*policy.parameters(), *critic.parameters()], config)
    before = surrogate_plus_value(policy, critic, batch, config)
    metrics = ppo_update(policy, critic, optimizer, batch, config, forward,
                         generator=torch.Generator().manual_seed(0))
    after = surrogate_plus_value(policy, critic, batch, config)
    assert after < before - 1e-3
    assert metrics["charts/epochs_run"] == 4 and metrics["charts/gradient_steps"] == 16
    assert metrics["charts/early_stopped"] == 0.0
    for key in ("policy", "value", "entropy", "approx_kl", "clipfrac"):
        assert math.isfinite(metrics[f"losses/{key}"])


def test_huge_lr_triggers_the_kl_early_stop():
    policy, critic, batch, forward = agent_problem()
    config = PPOConfig(lr=10.0, target_kl=0.02, epochs=4, num_minibatches=2)
    optimizer = make_optimizer([*policy.parameters(), *critic.parameters()], config)
    metrics = ppo_update(policy, critic, optimizer, batch, config, forward,
                         generator=torch.Generator().manual_seed(0))
    assert metrics["charts/early_stopped"] == 1.0
    assert metrics["charts/gradient_steps"] < 8
    assert not metrics["losses/approx_kl"] <= 0.02


def spied(forward):
    """(the list of every minibatch's row index, forward recording into it)."""
    seen = []

    def spying_forward(mb):
        seen.append(mb["index"])
        return forward(mb)

    return seen, spying_forward


def test_invalid_rows_are_never_used():
    policy, critic, batch, forward = agent_problem()
    batch["valid"] = torch.arange(256) % 2 == 0
    batch["logp_old"][~batch["valid"]] = float("nan")  # would poison any loss it entered
    seen, spying_forward = spied(forward)
    config = PPOConfig(lr=1e-3, target_kl=None, epochs=2, num_minibatches=3)
    optimizer = make_optimizer([*policy.parameters(), *critic.parameters()], config)
    metrics = ppo_update(policy, critic, optimizer, batch, config, spying_forward)
    used = torch.cat(seen)
    assert used.numel() == 2 * 128 and bool((used % 2 == 0).all())
    assert math.isfinite(metrics["losses/policy"])


def test_grouped_minibatches_hold_whole_groups():
    policy, critic, batch, forward = agent_problem()
    batch["group"] = torch.arange(256) // 16  # 16 "timesteps" of 16 agents
    seen, spying_forward = spied(forward)
    config = PPOConfig(lr=1e-3, target_kl=None, epochs=2, num_minibatches=4)
    optimizer = make_optimizer([*policy.parameters(), *critic.parameters()], config)
    ppo_update(policy, critic, optimizer, batch, config, spying_forward,
               generator=torch.Generator().manual_seed(0))
    assert len(seen) == 2 * 4
    for index in seen:
        groups = torch.unique(index // 16)
        assert groups.numel() == 4 and index.numel() == 4 * 16  # four whole groups
    assert torch.equal(torch.sort(torch.cat(seen[:4])).values, torch.arange(256))


def test_gaussian_bandit_moves_towards_the_better_costs():
    # The guidance network's shape of problem: one Gaussian action over [V, 5] per sample,
    # advantages = (normalised) returns, no critic.
    torch.manual_seed(1)
    V, samples = 6, 64
    target = torch.full((V, 5), 2.0)
    mean = torch.nn.Parameter(torch.zeros(V, 5))
    log_std = torch.nn.Parameter(torch.zeros(V, 5))
    config = GUIDANCE_PPO
    optimizer = torch.optim.Adam([mean, log_std], lr=0.05)
    for _ in range(30):
        with torch.no_grad():
            actions = mean + log_std.exp() * torch.randn(samples, V, 5)
            logp_old, _ = gaussian_logp_entropy(mean.expand_as(actions), log_std, actions)
            returns = -(actions - target).pow(2).flatten(1).sum(1)
        batch = {"actions": actions, "logp_old": logp_old, "advantages": returns,
                 "returns": returns}

        def forward(mb):
            logp, entropy = gaussian_logp_entropy(mean.expand_as(mb["actions"]), log_std,
                                                  mb["actions"])
            return logp, entropy, None

        metrics = ppo_update(None, None, optimizer, batch, config, forward)
    assert metrics["losses/value"] == 0.0
    assert float((mean.detach() - target).abs().mean()) < 1.0  # started at 2.0
