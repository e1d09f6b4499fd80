"""Agent, critic and guidance networks: shapes, masking, gradients, communication, bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from sjrl import guidance
from sjrl.grid import Map
from sjrl.guidance import HeuristicTable
from sjrl.learn.networks import (
    ActionNet,
    AgentNet,
    CriticNet,
    GuidanceNet,
    as_tensors,
    count_parameters,
    masked_logits,
    squash,
    unsquash,
    valid_edges,
)
from sjrl.learn.obs import ObservationBuilder
from sjrl.world import World

SMALL = """
.......
.@.@@..
.......
..@....
"""


def random_batch(n: int = 6, k: int = 3, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 7, 11, 11, generator=g)
    cand = torch.rand(n, 5, generator=g)
    index = torch.randint(0, n, (n, k), generator=g)
    valid = torch.rand(n, k, generator=g) < 0.7
    mask = torch.rand(n, 5, generator=g) < 0.6
    mask[:, 4] = True
    return obs, cand, index, valid, mask


def test_output_shapes_and_parameter_budget():
    obs, cand, index, valid, mask = random_batch()
    assert AgentNet()(obs, cand, index, valid, mask).shape == (6, 5)
    assert CriticNet()(obs, cand, index, valid).shape == (6,)
    assert ActionNet()(obs, cand, index, valid, mask[:, :4]).shape == (6, 4)
    assert AgentNet(outputs=4)(obs, cand, index, valid).shape == (6, 4)
    for net in (AgentNet(), CriticNet(), ActionNet()):
        assert count_parameters(net) < 400_000
    # No neighbour at all (K = 0) is a valid input.
    empty = torch.zeros(6, 0, dtype=torch.int64), torch.zeros(6, 0, dtype=torch.bool)
    assert torch.isfinite(AgentNet()(obs, cand, *empty)).all()


def test_logits_are_minus_inf_exactly_where_masked():
    obs, cand, index, valid, mask = random_batch()
    logits = AgentNet()(obs, cand, index, valid, mask)
    assert torch.all(logits[~mask] == float("-inf"))
    assert torch.isfinite(logits[mask]).all()
    probs = torch.softmax(logits, dim=1)
    assert torch.all(probs[~mask] == 0) and torch.allclose(probs.sum(1), torch.ones(6))


def test_all_masked_row_stays_finite():
    logits = torch.randn(3, 5)
    mask = torch.tensor([[True] * 5, [False] * 5, [False, False, False, False, True]])
    out = masked_logits(logits, mask)
    assert torch.equal(out[1], logits[1])  # safe path: unmasked, not NaN
    assert torch.isinf(out[2, :4]).all() and out[2, 4] == logits[2, 4]


def test_gradients_reach_every_parameter():
    torch.manual_seed(0)
    obs, cand, index, valid, mask = random_batch(n=8, k=4)
    actor, critic = AgentNet(), CriticNet()
    logp = torch.log_softmax(actor(obs, cand, index, valid, mask), dim=1)
    loss = logp.masked_fill(~mask, 0.0).square().sum() + critic(obs, cand, index, valid).sum()
    loss.backward()
    for net in (actor, critic):
        for name, p in net.named_parameters():
            assert p.grad is not None, name
            assert p.grad.abs().sum() > 0, name


def test_communication_reaches_neighbours_only():
    torch.manual_seed(1)
    net = AgentNet().eval()
    obs, cand, _, _, mask = random_batch(n=3)
    index = torch.tensor([[1], [0], [0]])
    valid = torch.tensor([[True], [True], [False]])  # agent 2 has no neighbour
    with torch.no_grad():
        base = net(obs, cand, index, valid, mask)
        moved_nbr = obs.clone()
        moved_nbr[1] += torch.randn(7, 11, 11)
        after_nbr = net(moved_nbr, cand, index, valid, mask)
        moved_far = obs.clone()
        moved_far[2] += torch.randn(7, 11, 11)
        after_far = net(moved_far, cand, index, valid, mask)
    ok = mask[0]
    assert (after_nbr[0, ok] - base[0, ok]).abs().max() > 1e-4
    assert torch.allclose(after_far[0, ok], base[0, ok], rtol=0, atol=1e-6)
    assert (after_far[2, mask[2]] - base[2, mask[2]]).abs().max() > 1e-4


def test_communication_is_attention_over_self_and_valid_neighbours():
    torch.manual_seed(2)
    comm = AgentNet().body.comm[0]
    n, dim, heads = 5, 128, comm.heads
    h = torch.randn(n, dim)
    index = torch.tensor([[1, 2], [0, 1], [4, 2], [3, 3], [0, 3]])  # padding: own index
    valid = torch.tensor([[True, True], [True, False], [True, False], [False, False],
                          [True, True]])  # fmt: skip
    with torch.no_grad():
        out = comm(h, index, valid)
        q, k, v = comm.qkv(h).view(n, 3, heads, dim // heads).unbind(1)
        for i in range(n):
            who = [i] + [int(j) for j, ok in zip(index[i], valid[i], strict=True) if ok]
            scores = (q[i] * k[who]).sum(-1) / math.sqrt(dim // heads)  # [1 + K_i, heads]
            msg = (torch.softmax(scores, dim=0)[..., None] * v[who]).sum(0).reshape(dim)
            expected = comm.norm(h[i] + comm.out(msg))
            assert torch.allclose(out[i], expected, atol=1e-5), i


def test_leading_dimensions_are_independent_timesteps():
    torch.manual_seed(3)
    actor, critic = AgentNet().eval(), CriticNet().eval()
    steps = [random_batch(n=4, k=2, seed=s) for s in range(3)]
    stacked = [torch.stack(parts) for parts in zip(*steps, strict=True)]  # [T=3, N=4, ...]
    with torch.no_grad():
        logits, values = actor(*stacked), critic(*stacked)
        assert logits.shape == (3, 4, 5) and values.shape == (3, 4)
        for t, batch in enumerate(steps):
            assert torch.allclose(logits[t], actor(*batch), atol=1e-5, equal_nan=True)
            assert torch.allclose(values[t], critic(*batch), atol=1e-5)


def test_construction_is_deterministic_under_manual_seed():
    for cls in (AgentNet, CriticNet, lambda: GuidanceNet(3)):
        torch.manual_seed(7)
        a = cls().state_dict()
        torch.manual_seed(7)
        b = cls().state_dict()
        assert a.keys() == b.keys()
        assert all(torch.equal(a[k], b[k]) for k in a)


def test_agent_net_on_real_observations():
    world = World(Map.from_text(SMALL), "r2", 6, seed=2)
    w = guidance.uniform(world.map)
    h = HeuristicTable(world.map, w, rotations=True).rows(world.goal)
    inputs = ObservationBuilder(world.map).agent_inputs(
        world, h, np.zeros(6, bool), np.arange(6.0), w=w
    )
    logits = AgentNet()(*as_tensors(inputs))
    assert logits.shape == (6, 5)
    assert torch.all(torch.isinf(logits) == torch.as_tensor(~inputs.mask))


# Environment policy ----------------------------------------------------------------------


def features_for(map_: Map, channels: int = 3, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    feats = rng.random((channels, map_.height, map_.width)).astype(np.float32)
    feats[0] = map_.blocked
    return feats


def test_squash_bounds_and_centre():
    x = torch.tensor([-1e9, -100.0, -1.0, 0.0, 1.0, 100.0, 1e9])
    c = squash(x)
    assert torch.all((c >= 1.0) & (c <= 10.0))
    assert squash(torch.zeros(3)).tolist() == [5.5, 5.5, 5.5]
    assert GuidanceNet.costs(torch.tensor([1.0])).item() == pytest.approx(5.5 + 4.5 / 2)
    w = np.array([1.5, 3.0, 5.5, 7.0, 9.5])
    np.testing.assert_allclose(squash(torch.as_tensor(unsquash(w))).numpy(), w, atol=1e-9)


def test_guidance_net_initial_means_are_uniform():
    map_ = Map.from_text(SMALL)
    torch.manual_seed(0)
    net = GuidanceNet(3)
    feats = features_for(map_)
    mean, std = net.distribution(feats, map_)
    assert mean.shape == std.shape == (map_.num_vertices, 5)
    assert torch.all(mean == 0)
    assert torch.allclose(std, torch.full_like(std, 0.5), atol=0.05)
    w = net.mean_costs(feats, map_)
    valid = valid_edges(map_)
    assert w.shape == (map_.num_vertices, 5) and w.dtype == np.float64
    assert np.all(w[valid] == 5.5) and np.all(np.isinf(w[~valid]))
    guidance.validate(w, map_)  # a usable guidance graph


def test_guidance_net_samples_in_bounds_with_invalid_inf():
    map_ = Map.from_text(SMALL)
    torch.manual_seed(0)
    net = GuidanceNet(3, init_std=3.0)
    feats = features_for(map_)
    gen = torch.Generator().manual_seed(3)
    w, x = net.sample(feats, map_, generator=gen, return_raw=True)
    valid = valid_edges(map_)
    assert np.all((w[valid] >= 1) & (w[valid] <= 10)) and np.all(np.isinf(w[~valid]))
    assert w[valid].std() > 0.5
    again = net.sample(feats, map_, generator=torch.Generator().manual_seed(3))
    np.testing.assert_array_equal(w, again)
    # Log-probability of the sample is finite and trains the network.
    lp = net.log_prob(feats, map_, x)
    assert torch.isfinite(lp)
    (-lp - net.entropy(feats, map_)).backward()
    assert net.net[-1].weight.grad.abs().sum() > 0


def test_guidance_net_from_expert_reproduces_prior_and_round_trips():
    map_ = Map.from_text(SMALL)
    torch.manual_seed(0)
    w_expert = guidance.expert(map_)
    net = GuidanceNet(3).from_expert(w_expert)
    feats = features_for(map_)
    w = net.mean_costs(feats, map_)
    valid = valid_edges(map_)
    np.testing.assert_allclose(w[valid], w_expert[valid], atol=1e-4)
    assert np.all(np.isinf(w[~valid]))
    fresh = GuidanceNet(3)
    fresh.load_state_dict(net.state_dict())
    np.testing.assert_array_equal(fresh.mean_costs(feats, map_), w)
    with pytest.raises(ValueError, match="vertices"):
        net.distribution(features_for(Map.from_text("...\n...")), Map.from_text("...\n..."))


def test_guidance_net_refuses_wrong_feature_shape():
    map_ = Map.from_text(SMALL)
    with pytest.raises(ValueError, match="features must have shape"):
        GuidanceNet(2).distribution(features_for(map_, channels=3), map_)


def test_guidance_costs_squash_any_output():
    map_ = Map.from_text(SMALL)
    torch.manual_seed(0)
    net = GuidanceNet(3)
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(50.0)  # push the raw outputs far out
    w = net.mean_costs(features_for(map_) * 100, map_)
    valid = valid_edges(map_)
    assert np.all((w[valid] >= 1) & (w[valid] <= 10))
    assert math.isclose(float(squash(torch.tensor(0.0))), 5.5)


def test_config_rebuilds_the_same_architecture():
    obs, cand, index, valid, mask = random_batch(n=5, k=2, seed=4)
    masks = {AgentNet: (mask,), ActionNet: (mask[:, :4],), CriticNet: ()}
    for seed, (cls, extra) in enumerate(masks.items()):
        torch.manual_seed(seed)
        net = cls(widths=(16, 32, 32), comm_rounds=2).eval()
        torch.manual_seed(seed + 100)  # other initial weights: only the load can match them
        again = cls(**net.config).eval()
        assert again.config == net.config
        with torch.no_grad():
            before = again(obs, cand, index, valid, *extra)
            expected = net(obs, cand, index, valid, *extra)
        finite = torch.isfinite(expected)
        assert not torch.allclose(before[finite], expected[finite]), cls.__name__
        result = again.load_state_dict(net.state_dict(), strict=True)
        assert not result.missing_keys and not result.unexpected_keys
        with torch.no_grad():
            assert torch.equal(again(obs, cand, index, valid, *extra), expected), cls.__name__
        # Another architecture does not take these weights.
        for other in (dict(net.config, comm_rounds=1), dict(net.config, widths=[16, 32, 64])):
            with pytest.raises(RuntimeError, match="Missing key|Unexpected key|size mismatch"):
                cls(**other).load_state_dict(net.state_dict(), strict=True)


def test_without_skip_connections_the_candidates_do_not_reach_the_output():
    obs, cand, index, valid, mask = random_batch(n=5, k=2, seed=5)
    other = torch.rand_like(cand)
    for cls, extra in ((AgentNet, (mask,)), (ActionNet, (mask[:, :4],)), (CriticNet, ())):
        with torch.no_grad():
            plain = cls(skip=False).eval()
            assert plain.config["skip"] is False and cls(**plain.config).body.skip is False
            assert torch.equal(plain(obs, cand, index, valid, *extra),
                               plain(obs, other, index, valid, *extra))  # fmt: skip
            skipped = cls().eval()
            assert "skip" not in skipped.config  # absent means on (older checkpoints)
            a = skipped(obs, cand, index, valid, *extra)
            b = skipped(obs, other, index, valid, *extra)
            finite = torch.isfinite(a)
            assert not torch.equal(a[finite], b[finite])
