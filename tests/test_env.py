"""The PettingZoo environment (sjrl.env): the API test, legal joint moves under random
masked actions on every model, the no-shield rule, seeded resets, rewards and rendering.

Tiny maps; World.step raises on any illegal joint move, so a run that finishes is legal.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pettingzoo")
from pettingzoo.test import parallel_api_test  # noqa: E402

from sjrl.env import ENV_SHIELDS, parallel_env  # noqa: E402
from sjrl.errors import ScenarioError  # noqa: E402
from sjrl.world import World  # noqa: E402

TINY = "random:6x6,0.1,seed=1"


def random_masked(env, obs, rng) -> dict[str, int]:
    """A uniformly random allowed action per live agent (what parallel_api_test does,
    without gymnasium's slower per-agent sampling)."""
    actions = {}
    for agent in env.agents:
        allowed = np.flatnonzero(obs[agent]["action_mask"])
        actions[agent] = int(allowed[rng.integers(allowed.size)])
    return actions


def run_random(env, seed: int = 0) -> tuple[float, list[tuple[np.ndarray, np.ndarray]]]:
    """Step ``env`` with random masked actions to its truncation; (total reward, states)."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    total, states = 0.0, []
    while env.agents:
        obs, rewards, terminations, truncations, _ = env.step(random_masked(env, obs, rng))
        total += sum(rewards.values())
        states.append((env.world.pos.copy(), env.world.ori.copy()))
        assert not any(terminations.values())
    assert all(truncations.values())
    return total, states


def test_shields_are_the_planners_that_take_next_vertices():
    assert ENV_SHIELDS == ("causal_pibt", "nvcs", "pibt")


@pytest.mark.parametrize(
    ("model", "shield"), [("r2", "causal_pibt"), ("robust", "nvcs"), ("standard", "pibt"),
                          ("rotation", None)],
)  # fmt: skip
def test_passes_the_pettingzoo_parallel_api_test(model, shield):
    env = parallel_env(map=TINY, model=model, agents=5, steps=40, shield=shield)
    parallel_api_test(env, num_cycles=60)  # truncation at 40 ends both episodes


# Every joint move legal under random masked actions, 1,000 timesteps per model: a shield
# where the model has a Causal PIBT-style one, the no-shield rule for the others.
@pytest.mark.parametrize(
    ("model", "shield"),
    [("r2", "causal_pibt"), ("robust", "nvcs"), ("standard", None), ("rotation", None)],
)
def test_a_thousand_random_timesteps_are_legal(model, shield):
    env = parallel_env(map=TINY, model=model, agents=8, steps=1000, shield=shield)
    total, states = run_random(env)
    assert env.world.t == 1000 and len(states) == 1000
    assert total == env.world.finished > 0
    assert env.observation_space("agent_0").contains(env._observe()["agent_0"])


@pytest.mark.parametrize(
    ("model", "shield"),
    [("r2", None), ("robust", None), ("standard", "pibt"), ("rotation", "pibt"),
     ("r2", "nvcs"), ("robust", "causal_pibt")],
)  # fmt: skip
def test_the_other_shield_choices_stay_legal_on_a_crowded_map(model, shield):
    # 16 agents on 32 free cells: clashes every timestep.
    env = parallel_env(map=TINY, model=model, agents=16, steps=150, shield=shield)
    total, _ = run_random(env, seed=3)
    assert env.world.t == 150
    assert total == env.world.finished


def place(env, vertices: list[int]) -> None:
    """Put the agents of a freshly reset ``env`` on chosen vertices (orientation E)."""
    env.world.pos[:] = vertices
    env.world.ori[:] = 0
    env._observe()  # the action masks of the new cells


def test_without_a_shield_clashing_agents_wait():
    east, west = 0, 2
    env = parallel_env(map="empty:1x3", model="standard", agents=2, steps=5)
    env.reset(seed=0)
    place(env, [0, 2])
    env.step({"agent_0": east, "agent_1": west})  # both into the middle cell: both wait
    assert env.world.pos.tolist() == [0, 2]
    env.step({"agent_0": east, "agent_1": east})  # agent_1's move is masked (a wall): waits
    assert env.world.pos.tolist() == [1, 2]
    env.step({"agent_0": west, "agent_1": west})  # following is allowed under standard
    assert env.world.pos.tolist() == [0, 1]
    env.step({"agent_0": east, "agent_1": west})  # a swap: both wait
    assert env.world.pos.tolist() == [0, 1]


def test_without_a_shield_under_robust_nobody_follows():
    env = parallel_env(map="empty:1x4", model="robust", agents=2, steps=5)
    env.reset(seed=0)
    place(env, [0, 1])
    env.step({"agent_0": 0, "agent_1": 0})  # agent_0 may not enter the cell agent_1 leaves
    assert env.world.pos.tolist() == [0, 2]


def test_with_a_shield_actions_propose_the_next_vertex():
    env = parallel_env(map="empty:1x3", model="robust", agents=1, steps=4, shield="nvcs")
    env.reset(seed=0)
    place(env, [0])
    assert env._observe()["agent_0"]["action_mask"].tolist() == [1, 0, 0, 0, 1]  # E or stay
    env.step({"agent_0": 4})
    assert env.world.pos.tolist() == [0]
    env.step({"agent_0": 0})
    assert env.world.pos.tolist() == [1]


def test_seeded_resets_repeat_and_unseeded_ones_move_on():
    env = parallel_env(map=TINY, model="r2", agents=6, steps=30, shield="causal_pibt", seed=7)
    first = run_random(env, seed=5)
    again = run_random(env, seed=5)
    assert first[0] == again[0]
    assert all((a[0] == b[0]).all() and (a[1] == b[1]).all()
               for a, b in zip(first[1], again[1], strict=True))  # fmt: skip
    env.reset(seed=5)
    assert (env.world.pos == World(env.map, "r2", 6, seed=5).pos).all()
    env.reset()  # the seed after 5
    assert env.seed == 6
    fresh = parallel_env(map=TINY, model="r2", agents=6, steps=30, seed=7)
    fresh.reset()
    assert fresh.seed == 7


def test_reward_is_the_goals_each_agent_finished():
    env = parallel_env(map=TINY, model="standard", agents=6, steps=200, shield="pibt")
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    per_agent = np.zeros(6)
    while env.agents:
        obs, rewards, *_ = env.step(random_masked(env, obs, rng))
        assert set(rewards.values()) <= {0.0, 1.0}
        per_agent += [rewards[f"agent_{i}"] for i in range(6)]
    assert per_agent.tolist() == env.world.finished_per_agent.tolist()
    assert per_agent.sum() > 0


def test_render_is_an_rgb_grid_with_the_agents_on_it():
    env = parallel_env(map="empty:4x5", model="rotation", agents=3, steps=10)
    env.reset(seed=1)
    image = env.render()
    cell = 8
    assert image.shape == (4 * cell, 5 * cell, 3) and image.dtype == np.uint8
    colours = {tuple(image[r * cell + 1, c * cell + 1]) for r, c in env.map.cells[env.world.pos]}
    assert len(colours) == 3 and (235, 235, 235) not in colours
    env.step({})
    assert env.render().shape == image.shape


def test_a_scenario_supplies_what_the_arguments_do_not(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(
        '[map]\ngenerator = "empty:5x6"\n[agents]\ncount = 3\n[model]\nname = "robust"\n'
        "[run]\nsteps = 12\nseeds = [4, 5]\n"
    )
    env = parallel_env(scenario=path, agents=2)
    env.reset()
    assert (env.map.height, env.map.width, env.model.name) == (5, 6, "robust")
    assert (len(env.possible_agents), env.steps, env.seed) == (2, 12, 4)
    with pytest.raises(ScenarioError, match="scenario file not found"):
        parallel_env(scenario=tmp_path / "absent.toml")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"model": "standard", "shield": "causal_pibt"}, "shields for standard: pibt"),
        ({"model": "r2", "shield": "nacs"}, "shields for r2: causal_pibt, nvcs"),
        ({"agents": 0}, "agents must be a positive integer"),
        ({"agents": 99}, "99 agents do not fit"),
        ({"model": "r3"}, "unknown model 'r3'"),
        ({"render_mode": "human"}, "render_mode must be 'rgb_array'"),
    ],
)
def test_bad_arguments_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        parallel_env(map="empty:4x4", **kwargs)


def test_stepping_after_the_end_or_an_unknown_agent_is_an_error():
    env = parallel_env(map="empty:3x3", agents=2, steps=1)
    env.reset()
    with pytest.raises(ValueError, match="unknown agent 'agent_9'"):
        env.step({"agent_9": 0})
    with pytest.raises(ValueError, match="action 7 is not in 0..3"):
        env.step({"agent_0": 7})
    env.step({})
    assert env.agents == []
    with pytest.raises(RuntimeError, match="call reset"):
        env.step({})
