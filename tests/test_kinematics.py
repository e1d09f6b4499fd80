"""The four motion models: action codes, transitions on a hand map, inferring actions."""

from __future__ import annotations

import numpy as np
import pytest

from sjrl.grid import Map
from sjrl.kinematics import (
    CCR,
    CR,
    FW,
    MODELS,
    MOVE_E,
    MOVE_N,
    MOVE_S,
    MOVE_W,
    WAIT,
    W,
    get_model,
    infer_actions,
)

# (0, 1) is blocked, so the centre of the bottom row (1, 1) has neighbours only E and W.
HAND = """
.@.
...
"""
ROTATION_MODELS = ("r2", "rotation")
VERTEX_MODELS = ("robust", "standard")


@pytest.fixture(scope="module")
def hand() -> Map:
    return Map.from_text(HAND)


def step(model_name: str, m: Map, cell, o: int, action: int) -> tuple[tuple[int, int] | None, int]:
    """The cell (None for -1) and orientation after one action from one state."""
    model = get_model(model_name)
    v, on = model.transition(m.nbr, np.array([m.vertex(*cell)]), np.array([o]), np.array([action]))
    return (None if v[0] < 0 else tuple(int(x) for x in m.cells[v[0]])), int(on[0])


def test_model_table_matches_design():
    # docs/architecture.md section 3: which models rotate and which collisions each forbids.
    assert {
        name: (m.rotates, m.forbid_following, m.forbid_swaps) for name, m in MODELS.items()
    } == {
        "r2": (True, True, True),
        "rotation": (True, False, True),
        "robust": (False, True, True),
        "standard": (False, False, True),
    }


def test_action_codes_and_names():
    for name in ROTATION_MODELS:
        m = get_model(name)
        assert m.actions == ("FW", "CR", "CCR", "W")
        assert [m.action_code(a) for a in m.actions] == [FW, CR, CCR, W]
        assert m.wait == W == 3
    for name in VERTEX_MODELS:
        m = get_model(name)
        assert m.actions == ("E", "S", "W", "N", "wait")
        assert [m.action_code(a) for a in m.actions] == [MOVE_E, MOVE_S, MOVE_W, MOVE_N, WAIT]
        assert m.wait == WAIT == 4


def test_unknown_names_are_errors():
    with pytest.raises(ValueError, match=r"unknown model 'r3' \(models: r2, rotation, robust"):
        get_model("r3")
    with pytest.raises(ValueError, match="model standard has no action 'FW'"):
        get_model("standard").action_code("FW")
    with pytest.raises(ValueError, match="model r2 has no action 'N'"):
        get_model("r2").action_code("N")


@pytest.mark.parametrize("name", ROTATION_MODELS)
def test_forward_moves_along_orientation_or_hits_wall(name, hand):
    # From (1, 1): E and W are free, S is off the map, N is the blocked (0, 1).
    assert step(name, hand, (1, 1), 0, FW) == ((1, 2), 0)
    assert step(name, hand, (1, 1), 2, FW) == ((1, 0), 2)
    assert step(name, hand, (1, 1), 1, FW) == (None, 1)
    assert step(name, hand, (1, 1), 3, FW) == (None, 3)
    # From (0, 0) only S is free.
    assert step(name, hand, (0, 0), 1, FW) == ((1, 0), 1)
    for o in (0, 2, 3):
        assert step(name, hand, (0, 0), o, FW)[0] is None


@pytest.mark.parametrize("name", ROTATION_MODELS)
def test_rotations_and_wait_keep_the_cell(name, hand):
    for o in range(4):
        assert step(name, hand, (1, 1), o, CR) == ((1, 1), (o + 1) % 4)
        assert step(name, hand, (1, 1), o, CCR) == ((1, 1), (o + 3) % 4)
        assert step(name, hand, (1, 1), o, W) == ((1, 1), o)
    # Rotating in place is possible even where every neighbour is blocked.
    assert step(name, hand, (0, 0), 0, CR) == ((0, 0), 1)


@pytest.mark.parametrize("name", ROTATION_MODELS)
def test_rotation_transition_is_vectorised(name, hand):
    model = get_model(name)
    v = np.full(4, hand.vertex(1, 1))
    o = np.array([0, 1, 2, 3])
    v1, o1 = model.transition(hand.nbr, v, o, np.array([FW, FW, CR, CCR]))
    assert v1.tolist() == [hand.vertex(1, 2), -1, v[0], v[0]]
    assert o1.tolist() == [0, 1, 3, 2]


@pytest.mark.parametrize("name", VERTEX_MODELS)
def test_vertex_moves_and_wait(name, hand):
    assert step(name, hand, (1, 1), 0, MOVE_E) == ((1, 2), 0)
    assert step(name, hand, (1, 1), 0, MOVE_W) == ((1, 0), 0)
    assert step(name, hand, (1, 1), 0, MOVE_S) == (None, 0)
    assert step(name, hand, (1, 1), 0, MOVE_N) == (None, 0)
    assert step(name, hand, (1, 1), 0, WAIT) == ((1, 1), 0)
    assert step(name, hand, (0, 0), 0, MOVE_S) == ((1, 0), 0)
    assert step(name, hand, (1, 0), 0, MOVE_N) == ((0, 0), 0)


@pytest.mark.parametrize("name", MODELS)
def test_unknown_action_codes_give_minus_one(name, hand):
    model = get_model(name)
    v = np.full(3, hand.vertex(1, 1))
    codes = np.array([-1, model.num_actions, 99])
    v1, _ = model.transition(hand.nbr, v, np.zeros(3, dtype=np.int64), codes)
    assert v1.tolist() == [-1, -1, -1]


def all_states(m: Map, rotates: bool) -> tuple[np.ndarray, np.ndarray]:
    V = m.num_vertices
    if rotates:
        return np.repeat(np.arange(V), 4), np.tile(np.arange(4), V)
    return np.arange(V), np.zeros(V, dtype=np.int64)


@pytest.mark.parametrize("name", MODELS)
def test_infer_actions_round_trip(name, hand):
    """Every feasible action from every state is recovered from the states it joins."""
    model = get_model(name)
    v0, o0 = all_states(hand, model.rotates)
    feasible = 0
    for code in range(model.num_actions):
        a = np.full(v0.shape, code)
        v1, o1 = model.transition(hand.nbr, v0, o0, a)
        ok = v1 >= 0
        feasible += int(ok.sum())
        got = infer_actions(model, hand.nbr, v0[ok], o0[ok], v1[ok], o1[ok])
        assert got.tolist() == [code] * int(ok.sum())
    # 4 edges (8 directed moves); rotation models add CR, CCR, W in each of 20 states,
    # vertex models one wait per vertex.
    assert feasible == (8 + 3 * 20 if model.rotates else 8 + 5)


@pytest.mark.parametrize("name", ROTATION_MODELS)
def test_infer_actions_rejects_impossible_rotation_moves(name, hand):
    model = get_model(name)
    c, e, far = hand.vertex(1, 1), hand.vertex(1, 2), hand.vertex(1, 0)
    v0 = np.array([c, c, c, c])
    o0 = np.array([0, 0, 2, 0])
    # a U-turn in one step, moving backwards (facing E, moving W; facing W, moving E),
    # and a forward move that also turns.
    v1 = np.array([c, far, e, e])
    o1 = np.array([2, 0, 2, 1])
    assert infer_actions(model, hand.nbr, v0, o0, v1, o1).tolist() == [-1, -1, -1, -1]
    # A jump of two cells along the orientation.
    zero = np.array([0])
    jump = infer_actions(model, hand.nbr, np.array([far]), zero, np.array([e]), zero)
    assert jump.tolist() == [-1]


@pytest.mark.parametrize("name", VERTEX_MODELS)
def test_infer_actions_rejects_impossible_vertex_moves(name, hand):
    model = get_model(name)
    left, c, right, top = (hand.vertex(*x) for x in ((1, 0), (1, 1), (1, 2), (0, 0)))
    v0 = np.array([left, c, c, c])
    o0 = np.zeros(4, dtype=np.int64)
    # a jump of two cells, a diagonal, a rotation in place, a move that sets o.
    v1 = np.array([right, top, c, right])
    o1 = np.array([0, 0, 1, 1])
    assert infer_actions(model, hand.nbr, v0, o0, v1, o1).tolist() == [-1, -1, -1, -1]
