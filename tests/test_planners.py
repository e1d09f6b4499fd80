"""Planners on hand cases (corridors, rings, dead ends, proposals) and property tests.

Every run goes through ``World.step``, which validates each joint move against the model
and raises IllegalMove, so "no illegal move" is checked at every step of every test.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import cells, first_goal_times, hand_world, planner_for, run
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sjrl import grid
from sjrl.kinematics import CCR, CR, FW, MOVE_E, MOVE_N, MOVE_S, WAIT, W
from sjrl.validate import IllegalMove, trace_violations
from sjrl.world import World

#: (planner, model) pairs each planner is meant for (docs/architecture.md section 5)
COMBOS = [
    ("causal_pibt", "r2"),
    ("causal_pibt", "robust"),
    ("nvcs", "r2"),
    ("nvcs", "robust"),
    ("nacs", "r2"),
    ("nacs", "robust"),
    ("pibt", "standard"),
    ("pibt", "rotation"),
]


def both_done(world: World) -> bool:
    return all(t is not None for t in first_goal_times(world))


def entered_occupied(world: World) -> list[list[int]]:
    """Per step, the agents that entered a vertex some other agent held the step before."""
    pos, _ = world.history
    out = []
    for t in range(len(pos) - 1):
        held = {int(v): i for i, v in enumerate(pos[t])}
        out.append(
            [i for i, v in enumerate(pos[t + 1]) if v != pos[t, i] and held.get(int(v), i) != i]
        )
    return out


# Construction ----------------------------------------------------------------------------


def test_planner_names_and_models_are_checked():
    w = hand_world("...", "r2", [(0, 0)], [(0, 2)])
    with pytest.raises(ValueError, match="unknown planner 'astar'"):
        planner_for("astar", w)
    with pytest.raises(ValueError, match="planner pibt does not support model r2"):
        planner_for("pibt", w)
    s = hand_world("...", "standard", [(0, 0)], [(0, 2)])
    for name in ("causal_pibt", "nvcs", "nacs"):
        with pytest.raises(ValueError, match=f"planner {name} does not support model standard"):
            planner_for(name, s)


# Head-on in a corridor with side pockets --------------------------------------------------

# A 1-wide corridor with a dead-end pocket near each end. Each agent heads for the pocket
# at the far end, so they must pass each other in the corridor.
POCKETS = """
.......
@.@@@.@
"""


@pytest.mark.parametrize("seed", range(10))
def test_head_on_in_corridor_causal_pibt_r2(seed):
    w = hand_world(
        POCKETS, "r2", [(0, 0), (0, 6)], [[(1, 5), (0, 6)], [(1, 1), (0, 0)]], oris=[0, 2]
    )
    planner = planner_for("causal_pibt", w, seed)
    run(w, planner, 30, until=both_done)
    assert both_done(w), f"not both at their goals after {w.t} steps: {cells(w)}"
    assert not any(entered_occupied(w))
    assert trace_violations(w.to_trace()) == []


# The same head-on with a single pocket in the middle and goals at the corridor ends.
ONE_POCKET = """
.......
@@@.@@@
"""


@pytest.mark.xfail(
    reason="PIBT limitation, not a coding slip: the pushed agent retreats straight past the "
    "pocket (turning into it costs an extra rotation) into the dead end, and since both "
    "priorities grow by one per step the pair stays deadlocked for ever",
    strict=True,
)
def test_head_on_one_pocket_goals_at_the_ends_causal_pibt_r2():
    for seed in range(5):
        w = hand_world(
            ONE_POCKET, "r2", [(0, 0), (0, 6)], [[(0, 6), (0, 0)], [(0, 0), (0, 6)]], oris=[0, 2]
        )
        run(w, planner_for("causal_pibt", w, seed), 60, until=both_done)
        assert both_done(w), f"seed {seed}: deadlocked at {cells(w)}"


# A swap request: agent 1 stands at the closed end of a corridor above a dead-end pocket;
# agent 0 can only reach that end once agent 1 has ducked into the pocket.
SWAP = """
.......
@@@@@@.
"""


@pytest.mark.parametrize(
    ("planner", "model", "bound"), [("causal_pibt", "r2", 40), ("pibt", "standard", 20)]
)
@pytest.mark.parametrize("seed", range(10))
def test_swap_request_in_corridor_with_pocket(planner, model, bound, seed):
    oris = [0, 2] if model == "r2" else None
    w = hand_world(SWAP, model, [(0, 1), (0, 6)], [[(0, 6), (0, 0)], [(0, 1), (0, 6)]], oris=oris)
    run(w, planner_for(planner, w, seed), bound, until=both_done)
    done = first_goal_times(w)
    assert None not in done, f"swap not done after {w.t} steps: {cells(w)}"
    pos, _ = w.history
    # when agent 0 reached the end, agent 1 was in the pocket
    assert tuple(w.map.cells[pos[done[0], 1]]) == (1, 6)


# Rings on a 2x2 block ------------------------------------------------------------------

CLOSED = """
@@@@
@..@
@..@
@@@@
"""
RING_START = [(1, 1), (1, 2), (2, 2), (2, 1)]
RING_GOAL = [(1, 2), (2, 2), (2, 1), (1, 1)]  # one cell clockwise
FACING_RING = [0, 1, 2, 3]  # each facing its next cell


@pytest.mark.parametrize("seed", range(3))
def test_ring_rotates_in_one_step_under_standard_pibt(seed):
    w = hand_world(CLOSED, "standard", RING_START, RING_GOAL)
    run(w, planner_for("pibt", w, seed), 1)
    assert cells(w) == RING_GOAL
    assert entered_occupied(w) == [[0, 1, 2, 3]]
    assert first_goal_times(w) == [1, 1, 1, 1]


def test_ring_under_rotation_pibt_waits_for_the_slowest_turn():
    w = hand_world(CLOSED, "rotation", RING_START, RING_GOAL, oris=[0, 1, 2, 2])
    taken = run(w, planner_for("pibt", w, 0), 2)
    # agent 3 must turn first; everyone in the cycle waits for it, then all move at once.
    assert taken[0].tolist() == [W, W, W, CR]
    assert taken[1].tolist() == [FW, FW, FW, FW]
    assert cells(w) == RING_GOAL


@pytest.mark.parametrize("model", ("r2", "robust"))
@pytest.mark.parametrize("seed", range(3))
def test_full_ring_cannot_move_under_the_robust_constraint(model, seed):
    oris = FACING_RING if model == "r2" else None
    w = hand_world(CLOSED, model, RING_START, RING_GOAL, oris=oris)
    run(w, planner_for("causal_pibt", w, seed), 10)
    pos, _ = w.history
    assert (pos == pos[0]).all()


OPEN = """
......
......
......
......
"""


@pytest.mark.parametrize("model", ("r2", "robust"))
@pytest.mark.parametrize("seed", range(5))
def test_ring_in_open_map_is_solved_without_a_cycle_move(model, seed):
    start = [(1, 2), (1, 3), (2, 3), (2, 2)]
    goals = [[(1, 3), (0, 0)], [(2, 3), (0, 5)], [(2, 2), (3, 5)], [(1, 2), (3, 0)]]
    oris = [0, 1, 2, 3] if model == "r2" else None
    w = hand_world(OPEN, model, start, goals, oris=oris)
    run(w, planner_for("causal_pibt", w, seed), 30, until=both_done)
    assert both_done(w)
    entered = entered_occupied(w)
    assert not any(len(e) == 4 for e in entered)  # never all four in a cycle
    assert not any(entered)  # in fact nobody ever enters a held vertex


# Following chains ----------------------------------------------------------------------

CORRIDOR_12 = "............"
CHAIN_START = [(0, 0), (0, 1), (0, 2)]
CHAIN_GOALS = [[(0, 9), (0, 0)], [(0, 10), (0, 0)], [(0, 11), (0, 0)]]


@pytest.mark.parametrize("model", ("standard", "rotation"))
@pytest.mark.parametrize("seed", range(3))
def test_following_chain_moves_together_under_pibt(model, seed):
    oris = [0, 0, 0] if model == "rotation" else None
    w = hand_world(CORRIDOR_12, model, CHAIN_START, CHAIN_GOALS, oris=oris)
    run(w, planner_for("pibt", w, seed), 8)
    pos, _ = w.history
    cols = w.map.cells[pos][..., 1]
    for t in range(9):
        assert cols[t].tolist() == [t, t + 1, t + 2]
    assert entered_occupied(w)[0] == [0, 1]


@pytest.mark.parametrize("model", ("r2", "robust"))
@pytest.mark.parametrize("seed", range(3))
def test_following_chain_keeps_a_gap_under_causal_pibt(model, seed):
    oris = [0, 0, 0] if model == "r2" else None
    w = hand_world(CORRIDOR_12, model, CHAIN_START, CHAIN_GOALS, oris=oris)
    run(w, planner_for("causal_pibt", w, seed), 8)
    pos, _ = w.history
    cols = w.map.cells[pos][..., 1]
    # only the head moves first; each follower starts once the cell ahead has emptied
    assert cols[1].tolist() == [0, 1, 3]
    assert cols[2].tolist() == [0, 2, 4]
    # from then on the convoy moves one cell per step with one free cell between agents
    for t in range(2, 9):
        assert cols[t].tolist() == [t - 2, t, t + 2]
    assert not any(entered_occupied(w))


# A dead end ----------------------------------------------------------------------------

# A dead-end corridor (column 3, rows 2-4) off a two-row hall. Agent 0 is at the bottom and
# wants out; agent 1 stands in the corridor above it, facing down, and wants agent 0's cell.
DEAD_END = """
.......
.......
@@@.@@@
@@@.@@@
@@@.@@@
"""


@pytest.mark.parametrize(
    ("planner", "model"),
    [("causal_pibt", "r2"), ("causal_pibt", "robust"), ("pibt", "standard"), ("pibt", "rotation")],
)
@pytest.mark.parametrize("seed", range(5))
def test_blocker_backs_out_of_dead_end(planner, model, seed):
    oris = [3, 1] if model in ("r2", "rotation") else None
    w = hand_world(
        DEAD_END, model, [(4, 3), (3, 3)], [[(0, 6), (4, 3)], [(4, 3), (0, 0)]], oris=oris
    )
    p = planner_for(planner, w, seed)
    p.priority[:] = [0.5, 0.0]  # agent 0, the one that wants out, has the higher priority
    run(w, p, 30, until=both_done)
    done = first_goal_times(w)
    assert None not in done, f"after {w.t} steps: {cells(w)}"
    pos, _ = w.history
    rows = w.map.cells[pos][..., 0]
    # agent 1 had to leave the dead end (reach the hall, row <= 1) before agent 0 could,
    # and could only reach the bottom once agent 0 was out.
    out_1 = int(np.argmax(rows[:, 1] <= 1))
    out_0 = int(np.argmax(rows[:, 0] <= 1))
    assert rows[out_1, 1] <= 1 and rows[out_0, 0] <= 1
    assert out_1 < out_0 <= done[1]


# Proposals -----------------------------------------------------------------------------

OPEN_3 = """
...
...
...
"""


def centre_world(model: str) -> World:
    """One agent in the centre of a 3x3 room, facing E, whose goal is the E neighbour."""
    oris = [0] if model in ("r2", "rotation") else None
    return hand_world(OPEN_3, model, [(1, 1)], [(1, 2)], oris=oris)


@pytest.mark.parametrize(
    ("planner", "model", "default", "north"),
    [
        ("causal_pibt", "r2", FW, CCR),
        ("causal_pibt", "robust", MOVE_E, MOVE_N),
        ("nvcs", "r2", FW, CCR),
        ("nvcs", "robust", MOVE_E, MOVE_N),
        ("pibt", "standard", MOVE_E, MOVE_N),
        ("pibt", "rotation", FW, CCR),
    ],
)
def test_vertex_proposal_overrides_the_heuristic(planner, model, default, north):
    w = centre_world(model)
    p = planner_for(planner, w, 0)
    assert p.plan(w).tolist() == [default]
    w = centre_world(model)
    p = planner_for(planner, w, 0)
    up = w.map.vertex(0, 1)
    assert p.plan(w, np.array([up])).tolist() == [north]
    if planner == "causal_pibt":
        assert p.subgoal.tolist() == [up]
    # no proposal (-1), or one that is not a neighbour, changes nothing
    for ignored in (-1, w.map.vertex(2, 2)):
        w = centre_world(model)
        p = planner_for(planner, w, 0)
        assert p.plan(w, np.array([ignored])).tolist() == [default]


@pytest.mark.parametrize("model", ("r2", "robust"))
def test_causal_pibt_proposal_to_stay(model):
    w = centre_world(model)
    p = planner_for("causal_pibt", w, 0)
    here = w.map.vertex(1, 1)
    assert p.plan(w, np.array([here])).tolist() == [w.model.wait]
    assert p.subgoal.tolist() == [here]


def test_causal_pibt_ignores_proposal_of_a_busy_agents_subgoal():
    # agent 1 at (0, 2) facing E is sent to (1, 2) and must turn first, so it stays BUSY
    # with that subgoal; agent 0 (FREE, it chose to stay) then proposes the same vertex.
    w = hand_world(OPEN_3, "r2", [(1, 1), (0, 2)], [(0, 1), (2, 2)], oris=[0, 0])
    p = planner_for("causal_pibt", w, 0)
    here, target = w.map.vertex(1, 1), w.map.vertex(1, 2)
    w.step(p.plan(w, np.array([here, target])))
    assert p.subgoal.tolist() == [here, target]
    assert cells(w) == [(1, 1), (0, 2)] and w.ori.tolist() == [0, 1]
    actions = p.plan(w, np.array([target, -1]))
    assert p.subgoal.tolist()[0] != target
    assert p.subgoal.tolist()[1] == target
    w.step(actions)


@pytest.mark.parametrize(("model", "code"), [("r2", CR), ("robust", MOVE_S)])
def test_nacs_action_proposal_is_used(model, code):
    w = centre_world(model)
    p = planner_for("nacs", w, 0)
    assert p.plan(w, np.array([code])).tolist() == [code]


@pytest.mark.parametrize("model", ("r2", "robust"))
def test_proposals_keep_following_chain_legal(model):
    # everybody proposes the cell ahead; the shields and causal_pibt must not follow.
    for planner in ("causal_pibt", "nvcs"):
        oris = [0, 0, 0] if model == "r2" else None
        w = hand_world(CORRIDOR_12, model, CHAIN_START, CHAIN_GOALS, oris=oris)
        p = planner_for(planner, w, 0)

        def ahead(world):
            return world.map.nbr[world.pos, 0].astype(np.int64)

        run(w, p, 8, proposals=ahead)
        assert not any(entered_occupied(w))


# The naive shields ---------------------------------------------------------------------

CORRIDOR_6 = "......"


@pytest.mark.parametrize("planner", ("nvcs", "nacs"))
@pytest.mark.parametrize("model", ("r2", "robust"))
def test_naive_shields_never_collide_head_on_but_stay_blocked(planner, model):
    oris = [0, 2] if model == "r2" else None
    w = hand_world(CORRIDOR_6, model, [(0, 1), (0, 4)], [(0, 5), (0, 0)], oris=oris)
    run(w, planner_for(planner, w, 0), 30)
    pos, ori = w.history
    # they close in, then neither yields: the last 20 steps are all waits.
    assert cells(w) == [(0, 2), (0, 3)]
    assert (pos[10:] == pos[10]).all() and (ori[10:] == ori[10]).all()
    assert first_goal_times(w) == [None, None]
    assert w.finished == 0


def wall_world(model: str) -> World:
    """Agent 0 in the top-left corner facing N (a wall); agent 1 facing E towards the last
    vertex (1, 2), which is empty."""
    oris = [3, 0] if model == "r2" else None
    return hand_world("...\n...", model, [(0, 0), (1, 1)], [(0, 2), (0, 0)], oris=oris)


@pytest.mark.parametrize(("model", "into_wall"), [("r2", FW), ("robust", MOVE_N)])
def test_nacs_shield_turns_infeasible_proposal_into_wait(model, into_wall):
    w = wall_world(model)
    p = planner_for("nacs", w, 0)
    actions = p.plan(w, np.array([into_wall, w.model.wait]))
    assert actions.tolist()[0] == w.model.wait
    w.step(actions)


@pytest.mark.parametrize(("model", "east"), [("r2", FW), ("robust", MOVE_E)])
def test_nacs_entry_into_the_last_vertex_is_allowed(model, east):
    # the control for the test below: with agent 0 waiting, agent 1 may enter (1, 2).
    w = wall_world(model)
    p = planner_for("nacs", w, 0)
    p.priority[:] = [0.5, 0.0]
    assert p.plan(w, np.array([w.model.wait, east])).tolist() == [w.model.wait, east]


@pytest.mark.parametrize(
    ("model", "into_wall", "east"), [("r2", FW, FW), ("robust", MOVE_N, MOVE_E)]
)
def test_nacs_infeasible_proposal_does_not_block_the_last_vertex(model, into_wall, east):
    w = wall_world(model)
    p = planner_for("nacs", w, 0)
    p.priority[:] = [0.5, 0.0]  # the wall-bound agent is shielded first
    assert w.map.vertex(1, 2) == w.map.num_vertices - 1
    actions = p.plan(w, np.array([into_wall, east]))
    assert actions.tolist()[1] == east


@pytest.mark.parametrize("model", ("r2", "robust"))
def test_nacs_minus_one_proposal_gives_a_legal_action(model):
    w = wall_world(model)
    p = planner_for("nacs", w, 0)
    actions = p.plan(w, np.array([-1, -1]))
    assert ((actions >= 0) & (actions < w.model.num_actions)).all()
    w.step(actions)


# Property tests ------------------------------------------------------------------------


@st.composite
def scenes(draw):
    h = draw(st.integers(4, 10))
    w = draw(st.integers(4, 10))
    ratio = draw(st.floats(0.0, 0.3))
    map_seed = draw(st.integers(0, 2**16))
    m = grid.random(h, w, ratio, np.random.default_rng(map_seed))
    n = draw(st.integers(1, max(1, m.num_vertices // 2)))
    seed = draw(st.integers(0, 2**16))
    return m, n, seed


PROPERTY = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def simulate(m, model: str, planner: str, n: int, seed: int, steps: int = 30, proposals=None):
    world = World(m, model, n, seed=seed)
    p = planner_for(planner, world, seed)
    run(world, p, steps, proposals=proposals)  # World.step raises on any illegal move
    return world, p


@pytest.mark.parametrize(("planner", "model"), COMBOS)
@PROPERTY
@given(scene=scenes())
def test_planner_never_emits_an_illegal_joint_move(planner, model, scene):
    m, n, seed = scene
    world, _ = simulate(m, model, planner, n, seed)
    assert trace_violations(world.to_trace()) == []


@pytest.mark.parametrize(("planner", "model"), [c for c in COMBOS if c[0] != "nacs"])
@PROPERTY
@given(scene=scenes(), data=st.data())
def test_random_vertex_proposals_stay_legal(planner, model, scene, data):
    m, n, seed = scene
    rng = np.random.default_rng(data.draw(st.integers(0, 2**16)))

    def propose(world):
        # a neighbour, the own vertex, any vertex at all, or none
        nb = np.concatenate([world.map.nbr[world.pos], world.pos[:, None]], axis=1)
        pick = nb[np.arange(world.num_agents), rng.integers(5, size=world.num_agents)]
        wild = rng.integers(-1, world.map.num_vertices, size=world.num_agents)
        return np.where(rng.random(world.num_agents) < 0.8, pick, wild).astype(np.int64)

    world, _ = simulate(m, model, planner, n, seed, proposals=propose)
    assert trace_violations(world.to_trace()) == []


@pytest.mark.parametrize("model", ("r2", "robust"))
@PROPERTY
@given(scene=scenes(), data=st.data())
def test_random_action_proposals_through_nacs_stay_legal(model, scene, data):
    m, n, seed = scene
    rng = np.random.default_rng(data.draw(st.integers(0, 2**16)))
    k = 4 if model == "r2" else 5

    def propose(world):
        # any action code, including ones into walls, and -1
        return rng.integers(-1, k, size=world.num_agents)

    world, _ = simulate(m, model, "nacs", n, seed, proposals=propose)
    assert trace_violations(world.to_trace()) == []


@pytest.mark.parametrize("model", ("r2", "robust"))
@PROPERTY
@given(scene=scenes())
def test_causal_pibt_subgoals_are_adjacent_and_distinct(model, scene):
    m, n, seed = scene
    world = World(m, model, n, seed=seed)
    p = planner_for("causal_pibt", world, seed)
    for _ in range(20):
        actions = p.plan(world)
        sg = p.subgoal
        assert len(set(sg.tolist())) == n
        adjacent = (m.nbr[world.pos] == sg[:, None]).any(axis=1) | (sg == world.pos)
        assert adjacent.all()
        world.step(actions)


@pytest.mark.parametrize(("planner", "model"), COMBOS)
@settings(max_examples=5, deadline=None)
@given(scene=scenes())
def test_same_seed_same_trace(planner, model, scene):
    m, n, seed = scene
    a, _ = simulate(m, model, planner, n, seed, steps=15)
    b, _ = simulate(m, model, planner, n, seed, steps=15)
    assert a.to_trace() == b.to_trace()


def test_illegal_actions_are_refused_by_the_world():
    # sanity check of the harness: an illegal joint action from outside does raise.
    w = hand_world(CORRIDOR_6, "r2", [(0, 0), (0, 1)], [(0, 5), (0, 5)], oris=[0, 0])
    with pytest.raises(IllegalMove):
        w.step(np.array([FW, W]))
    with pytest.raises(IllegalMove):
        w.step(np.array([WAIT, W]))  # code 4 does not exist with rotations
