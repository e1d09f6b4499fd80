"""The lookahead oracle of sjrl.headroom: it leaves the real run alone and deviates only
where both futures agree."""

from __future__ import annotations

import numpy as np
import pytest

from sjrl import guidance
from sjrl.grid import Map
from sjrl.guidance import HeuristicTable
from sjrl.headroom import _goals_ahead, _oracle_proposals, lookahead_headroom
from sjrl.planners.causal_pibt import CausalPIBT
from sjrl.world import World

CORRIDORS = """
........
.@@.@@..
........
.@@.@@..
........
"""


@pytest.fixture(scope="module")
def setting():
    map_ = Map.from_text(CORRIDORS)
    w = guidance.uniform(map_)
    return map_, HeuristicTable(map_, w, rotations=True), w


def test_no_lookahead_is_norl(setting):
    result = lookahead_headroom(*setting, agents=6, seed=3, steps=20, horizon=4, per_step=0)
    assert result.oracle == result.norl and result.decisions == result.deviations == 0


def test_oracle_counts_its_decisions(setting):
    result = lookahead_headroom(*setting, agents=6, seed=3, steps=20, horizon=4, per_step=2)
    assert 0 < result.decisions <= 2 * 20
    assert 0 <= result.deviations <= result.decisions
    assert result.norl > 0 and result.oracle >= 0


def test_branches_leave_the_simulation_alone(setting):
    map_, table, w = setting
    world = World(map_, "r2", 6, seed=1)
    planner = CausalPIBT(world, table, w, 1)
    for _ in range(3):
        world.step(planner.plan(world))
    pos, goal, finished = world.pos.copy(), world.goal.copy(), world.finished
    rng_state, tasks_state = (
        planner.rng.bit_generator.state,
        world.goal_stream.rng.bit_generator.state,
    )
    ahead = _goals_ahead(world, planner, None, horizon=10, draw=1)
    assert ahead == _goals_ahead(world, planner, None, horizon=10, draw=1)  # deterministic
    assert np.array_equal(world.pos, pos) and np.array_equal(world.goal, goal)
    assert world.finished == finished and planner.rng.bit_generator.state == rng_state
    assert world.goal_stream.rng.bit_generator.state == tasks_state


def test_bad_arguments_are_errors(setting):
    with pytest.raises(ValueError, match="horizon"):
        lookahead_headroom(*setting, agents=4, seed=0, horizon=0)
    with pytest.raises(ValueError, match="draws"):
        lookahead_headroom(*setting, agents=4, seed=0, draws=0)


def test_more_draws_deviate_only_where_fewer_would(setting):
    map_, table, w = setting
    world = World(map_, "r2", 6, seed=2)
    planner = CausalPIBT(world, table, w, 2)
    deviating = {1: 0, 3: 0}
    for _ in range(12):
        free = np.flatnonzero(planner.free(world))
        by_draws = {d: _oracle_proposals(world, planner, free, 4, d) >= 0 for d in deviating}
        # An alternative taken under three futures gained under the first of them too.
        assert not np.any(by_draws[3] & ~by_draws[1])
        for d in deviating:
            deviating[d] += int(by_draws[d].sum())
        world.step(planner.plan(world))
    assert deviating[1] > deviating[3] >= 0  # the single draw takes noise the others refuse
