"""The joint-move checker (every rule, by name) and the whole-trace re-checker."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from conftest import planner_for, run

from sjrl.grid import Map
from sjrl.kinematics import get_model
from sjrl.validate import (
    IllegalMove,
    is_valid_joint_move,
    joint_move_violations,
    trace_violations,
    validate_joint_move,
)
from sjrl.world import World

ALL = ("r2", "rotation", "robust", "standard")
ROTATING = ("r2", "rotation")
FOLLOWING_ALLOWED = ("rotation", "standard")
FOLLOWING_FORBIDDEN = ("r2", "robust")

WIDE = """
..........
..........
"""
BLOCK = """
..
..
"""


def check(model: str, m: Map, before, after, t: int = 0, limit: int = 10, raw: bool = False):
    """Violations of a move given as lists of (row, col, o) per agent.

    Orientations are set to 0 for vertex models unless ``raw``.
    """
    mod = get_model(model)
    v0 = np.array([m.vertex(r, c) for r, c, _ in before])
    v1 = np.array([m.vertex(r, c) for r, c, _ in after])
    o0 = np.array([o for _, _, o in before])
    o1 = np.array([o for _, _, o in after])
    if not (mod.rotates or raw):
        o0, o1 = np.zeros_like(o0), np.zeros_like(o1)
    return joint_move_violations(mod, m, v0, o0, v1, o1, t, limit)


def parked(n: int) -> list[tuple[int, int, int]]:
    """n agents on row 1 of WIDE, facing E, that will just wait."""
    return [(1, c, 0) for c in range(n)]


# Joint moves ---------------------------------------------------------------------------


@pytest.mark.parametrize("model", FOLLOWING_ALLOWED)
def test_following_is_legal_where_allowed(model):
    m = Map.from_text(WIDE)
    before = parked(10)
    after = parked(10)
    # agent 9 leaves (0, 5) eastwards and agent 3 moves into it in the same step.
    before[9], after[9] = (0, 5, 0), (0, 6, 0)
    before[3], after[3] = (0, 4, 0), (0, 5, 0)
    assert check(model, m, before, after, t=12) == []


@pytest.mark.parametrize("model", FOLLOWING_FORBIDDEN)
def test_following_collision_names_rule_agents_cell_and_time(model):
    m = Map.from_text(WIDE)
    before, after = parked(10), parked(10)
    before[9], after[9] = (0, 5, 0), (0, 6, 0)
    before[3], after[3] = (0, 4, 0), (0, 5, 0)
    assert check(model, m, before, after, t=12) == [
        "following collision: agent 3 enters (0, 5) held by agent 9 at t=12"
    ]


@pytest.mark.parametrize("model", ALL)
def test_vertex_collision(model):
    m = Map.from_text(WIDE)
    # agents 0 and 1 both step into (0, 2), from the W and from the S.
    before = [(0, 1, 0), (1, 2, 3)]
    after = [(0, 2, 0), (0, 2, 3)]
    assert check(model, m, before, after, t=4) == [
        "vertex collision: agents 0 and 1 both at (0, 2) at t=5"
    ]


@pytest.mark.parametrize("model", ALL)
def test_entering_a_cell_whose_holder_stays_is_a_vertex_collision(model):
    m = Map.from_text(WIDE)
    before = [(0, 1, 0), (0, 2, 0)]
    after = [(0, 2, 0), (0, 2, 0)]
    errors = check(model, m, before, after, t=0)
    assert errors[0] == "vertex collision: agents 0 and 1 both at (0, 2) at t=1"
    if model in FOLLOWING_FORBIDDEN:
        assert errors[1:] == ["following collision: agent 0 enters (0, 2) held by agent 1 at t=0"]
    else:
        assert errors[1:] == []


@pytest.mark.parametrize("model", FOLLOWING_ALLOWED)
def test_swap_is_forbidden_where_following_is_allowed(model):
    m = Map.from_text(WIDE)
    before = [(0, 1, 0), (0, 2, 2)]
    after = [(0, 2, 0), (0, 1, 2)]
    assert check(model, m, before, after, t=5) == [
        "swap: agents 0 and 1 exchange (0, 1) and (0, 2) between t=5 and t=6"
    ]


@pytest.mark.parametrize("model", FOLLOWING_FORBIDDEN)
def test_swap_is_forbidden_under_the_robust_constraint(model):
    m = Map.from_text(WIDE)
    before = [(0, 1, 0), (0, 2, 2)]
    after = [(0, 2, 0), (0, 1, 2)]
    assert check(model, m, before, after, t=5) == [
        "swap: agent 0 enters (0, 2) held by agent 1 at t=5",
        "swap: agent 1 enters (0, 1) held by agent 0 at t=5",
    ]


def ring_move() -> tuple[list, list]:
    """Four agents on a 2x2 block each moving one cell clockwise, facing their move."""
    before = [(0, 0, 0), (0, 1, 1), (1, 1, 2), (1, 0, 3)]
    after = [(0, 1, 0), (1, 1, 1), (1, 0, 2), (0, 0, 3)]
    return before, after


@pytest.mark.parametrize("model", FOLLOWING_ALLOWED)
def test_rotation_cycle_is_legal_where_following_is_allowed(model):
    m = Map.from_text(BLOCK)
    before, after = ring_move()
    assert check(model, m, before, after) == []


@pytest.mark.parametrize("model", FOLLOWING_FORBIDDEN)
def test_rotation_cycle_is_illegal_under_the_robust_constraint(model):
    m = Map.from_text(BLOCK)
    before, after = ring_move()
    assert check(model, m, before, after, t=7) == [
        "following collision: agent 0 enters (0, 1) held by agent 1 at t=7",
        "following collision: agent 1 enters (1, 1) held by agent 2 at t=7",
        "following collision: agent 2 enters (1, 0) held by agent 3 at t=7",
        "following collision: agent 3 enters (0, 0) held by agent 0 at t=7",
    ]


@pytest.mark.parametrize("model", ALL)
def test_jump_of_two_cells_is_an_illegal_transition(model):
    m = Map.from_text(WIDE)
    errors = check(model, m, [(0, 0, 0)], [(0, 2, 0)], t=3)
    assert errors == [
        f"illegal transition: agent 0 goes from (0, 0) o=0 to (0, 2) o=0 at t=3, "
        f"which no {model} action does"
    ]


@pytest.mark.parametrize("model", ("robust", "standard"))
def test_rotation_in_a_vertex_model_is_an_illegal_transition(model):
    m = Map.from_text(WIDE)
    assert check(model, m, [(0, 3, 0)], [(0, 3, 1)], t=2, raw=True) == [
        f"illegal transition: agent 0 goes from (0, 3) o=0 to (0, 3) o=1 at t=2, "
        f"which no {model} action does"
    ]


@pytest.mark.parametrize("model", ROTATING)
def test_u_turn_and_sideways_move_are_illegal_with_rotations(model):
    m = Map.from_text(WIDE)
    errors = check(model, m, [(0, 3, 0), (1, 3, 0)], [(0, 3, 2), (0, 3, 0)], t=0)
    # the second agent also moves into a cell the first holds: under r2 that is following.
    assert errors[0].startswith("illegal transition: agent 0 goes from (0, 3) o=0 to (0, 3) o=2")
    assert errors[1].startswith("illegal transition: agent 1 goes from (1, 3) o=0 to (0, 3) o=0")
    assert any(e.startswith("vertex collision: agents 0 and 1 both at (0, 3)") for e in errors)


@pytest.mark.parametrize("model", ALL)
def test_every_single_action_alone_is_legal(model):
    m = Map.from_text("...\n...\n...")
    mod = get_model(model)
    v0, o0 = np.array([m.vertex(1, 1)]), np.array([0])
    for a in range(mod.num_actions):
        v1, o1 = mod.transition(m.nbr, v0, o0, np.array([a]))
        assert is_valid_joint_move(mod, m, v0, o0, v1, o1), mod.actions[a]


def test_off_the_map():
    m = Map.from_text(WIDE)
    model = get_model("standard")
    errors = joint_move_violations(
        model, m, np.array([0]), np.array([0]), np.array([-1]), np.array([0]), 6
    )
    assert errors == ["off the map: agent 0 leaves (0, 0) at t=6 into a blocked cell"]


def test_validate_and_is_valid_pair():
    m = Map.from_text(WIDE)
    model = get_model("r2")
    v0 = np.array([m.vertex(0, 1), m.vertex(0, 2)])
    o = np.array([0, 0])
    ahead = np.array([m.vertex(0, 2), m.vertex(0, 3)])
    assert is_valid_joint_move(get_model("rotation"), m, v0, o, ahead, o)
    validate_joint_move(get_model("rotation"), m, v0, o, ahead, o, 0)
    assert not is_valid_joint_move(model, m, v0, o, ahead, o)
    with pytest.raises(IllegalMove, match=r"^following collision: agent 0 enters \(0, 2\)"):
        validate_joint_move(model, m, v0, o, ahead, o, 0)
    # several broken rules are all named, joined by "; ".
    same = np.array([m.vertex(0, 3), m.vertex(0, 3)])
    with pytest.raises(IllegalMove) as info:
        validate_joint_move(model, m, v0, o, same, o, 0)
    rules = str(info.value).split("; ")
    assert rules[0].startswith("illegal transition: agent 0")
    assert rules[1] == "vertex collision: agents 0 and 1 both at (0, 3) at t=1"


def test_limit_caps_the_messages():
    m = Map.from_text(WIDE)
    model = get_model("standard")
    n = 10
    v0 = np.array([m.vertex(1, c) for c in range(n)])
    v1 = np.array([m.vertex(0, 0)] * n)  # everybody jumps to one cell
    o = np.zeros(n, dtype=np.int64)
    assert len(joint_move_violations(model, m, v0, o, v1, o, 0, limit=3)) == 3
    assert len(joint_move_violations(model, m, v0, o, v1, o, 0)) == 10


# Traces --------------------------------------------------------------------------------

TRACE_MAP = """
......
.@..@.
......
.@@...
"""


def traced_run(model: str, planner: str, n: int, steps: int, seed: int) -> dict:
    world = World(Map.from_text(TRACE_MAP, name="tiny"), model, n, seed=seed)
    run(world, planner_for(planner, world, seed), steps)
    return world.to_trace()


@pytest.fixture(scope="module")
def r2_trace() -> dict:
    trace = traced_run("r2", "causal_pibt", 6, 40, seed=3)
    assert any(t["finished"] is not None for t in trace["tasks"])
    return trace


@pytest.fixture(scope="module")
def standard_trace() -> dict:
    trace = traced_run("standard", "pibt", 8, 40, seed=1)
    states = np.array(trace["states"])[..., :2]
    # the run must contain a following move, so that relabelling it robust must fail.
    assert any(
        (tuple(states[t + 1, i]) != tuple(states[t, i]))
        and tuple(states[t + 1, i]) in {tuple(x) for x in states[t]}
        for t in range(len(states) - 1)
        for i in range(states.shape[1])
    )
    return trace


@pytest.mark.parametrize("which", ["r2_trace", "standard_trace"])
def test_clean_trace_has_no_violations(which, request):
    trace = request.getfixturevalue(which)
    assert trace_violations(trace) == []
    # re-checkable from the file alone
    assert trace_violations(json.loads(json.dumps(trace))) == []


def tampered(trace: dict, change) -> list[str]:
    doc = copy.deepcopy(trace)
    change(doc)
    return trace_violations(doc)


def test_moved_agent_is_caught(r2_trace):
    def teleport(doc):
        r, c, o = doc["states"][10][0]
        # put agent 0 on a free cell two or more cells away for one timestep
        for rr, row in enumerate(doc["map"]["grid"]):
            for cc, ch in enumerate(row):
                occupied = {(s[0], s[1]) for s in doc["states"][10]}
                if ch == "." and abs(rr - r) + abs(cc - c) >= 2 and (rr, cc) not in occupied:
                    doc["states"][10][0] = [rr, cc, o]
                    return

    errors = tampered(r2_trace, teleport)
    assert errors
    assert errors[0].startswith("illegal transition: agent 0 goes from")
    assert "at t=9, which no r2 action does" in errors[0]


def test_collision_is_caught(r2_trace):
    def pile_up(doc):
        doc["states"][5][1] = list(doc["states"][5][0])

    errors = tampered(r2_trace, pile_up)
    assert any(e.startswith("vertex collision: agents 0 and 1 both at") for e in errors)


def test_orientation_flip_is_caught(r2_trace):
    def flip(doc):
        r, c, o = doc["states"][7][2]
        doc["states"][7][2] = [r, c, (o + 2) % 4]

    errors = tampered(r2_trace, flip)
    assert errors and all(e.startswith("illegal transition: agent 2") for e in errors)


def test_wrong_throughput_is_caught(r2_trace):
    errors = tampered(r2_trace, lambda d: d.update(throughput=d["throughput"] + 0.01))
    assert len(errors) == 1 and errors[0].startswith("throughput: stated")


def test_wrong_finished_time_is_caught(r2_trace):
    def late(doc):
        task = next(t for t in doc["tasks"] if t["finished"] is not None)
        task["finished"] += 1

    errors = tampered(r2_trace, late)
    assert errors and errors[0].startswith("task: agent")
    assert "finished at" in errors[0] and "expected" in errors[0]


def test_open_task_claimed_finished_is_caught(r2_trace):
    def claim(doc):
        task = next(t for t in doc["tasks"] if t["finished"] is None)
        task["finished"] = doc["steps"]

    errors = tampered(r2_trace, claim)
    assert any("expected None" in e for e in errors)


def test_missing_next_goal_is_caught(r2_trace):
    def drop(doc):
        # the last task of an agent that finished something
        agent = next(t["agent"] for t in doc["tasks"] if t["finished"] is not None)
        last = max(
            (k for k, t in enumerate(doc["tasks"]) if t["agent"] == agent),
            key=lambda k: doc["tasks"][k]["assigned"],
        )
        del doc["tasks"][last]

    errors = tampered(r2_trace, drop)
    assert any("got no next goal" in e for e in errors)


def test_goal_where_the_agent_stands_is_caught(r2_trace):
    def here(doc):
        task = doc["tasks"][0]
        r, c, _ = doc["states"][0][task["agent"]]
        task["goal"] = [r, c]

    errors = tampered(r2_trace, here)
    assert any("where it stands at t=0" in e for e in errors)


def test_unknown_model_name_is_caught(r2_trace):
    errors = tampered(r2_trace, lambda d: d.update(model="r3"))
    assert errors == [
        "malformed trace: unknown model 'r3' (models: r2, rotation, robust, standard)"
    ]


def test_rotation_trace_relabelled_standard_is_caught(r2_trace):
    errors = tampered(r2_trace, lambda d: d.update(model="standard"))
    assert errors[0] == "states: model standard has no orientations but some o != 0"


def test_following_trace_relabelled_robust_is_caught(standard_trace):
    errors = tampered(standard_trace, lambda d: d.update(model="robust"))
    assert errors and all(e.startswith("following collision:") for e in errors)


def test_bad_format_string_is_caught(r2_trace):
    errors = tampered(r2_trace, lambda d: d.update(format="lmapf-trace/2"))
    assert errors == ["format: expected 'lmapf-trace/1', found 'lmapf-trace/2'"]
    assert tampered(r2_trace, lambda d: d.pop("format")) == [
        "format: expected 'lmapf-trace/1', found None"
    ]


def test_map_and_shape_faults_are_caught(r2_trace):
    def block_start(doc):
        r, c, _ = doc["states"][0][0]
        row = doc["map"]["grid"][r]
        doc["map"]["grid"][r] = row[:c] + "@" + row[c + 1 :]

    assert tampered(r2_trace, block_start)[0].startswith("states: agent 0 at t=0 stands on")
    assert tampered(r2_trace, lambda d: d["map"].update(height=9)) == [
        "map: height/width do not match the grid"
    ]
    assert tampered(r2_trace, lambda d: d.update(steps=d["steps"] - 1))[0].startswith(
        "states: expected shape"
    )
    assert tampered(r2_trace, lambda d: d.pop("tasks")) == ["malformed tasks: 'tasks'"]


def test_unpreprocessed_grid_is_caught(r2_trace):
    def island(doc):
        # a free cell cut off from the rest is not what preprocessing leaves behind
        doc["map"]["grid"] = [row + "@." for row in doc["map"]["grid"]]
        doc["map"]["width"] += 2

    assert "map: grid is not preprocessed" in tampered(r2_trace, island)[0]


def test_null_throughput_is_reported_not_raised(r2_trace):
    errors = tampered(r2_trace, lambda d: d.update(throughput=None))
    assert errors and errors[0].startswith("throughput")


def test_task_assigned_beyond_the_trace_is_reported_not_raised(r2_trace):
    def far(doc):
        doc["tasks"][-1]["assigned"] = doc["steps"] + 100

    errors = tampered(r2_trace, far)
    assert errors
