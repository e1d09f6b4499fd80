"""The lifelong simulator: placement, determinism, legal steps, goals, counters, task files."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from conftest import hand_world, planner_for, run

from sjrl.grid import Map
from sjrl.kinematics import CR, FW, MOVE_E, MOVE_W, WAIT, W
from sjrl.tasks import GoalsFromFile, UniformGoals
from sjrl.validate import IllegalMove, trace_violations
from sjrl.world import World

SMALL = """
.....
.@.@.
.....
..@..
"""
ALL = ("r2", "rotation", "robust", "standard")


# Placement -------------------------------------------------------------------------------


@pytest.mark.parametrize("model", ALL)
@pytest.mark.parametrize("seed", range(5))
def test_starts_are_distinct_free_vertices_and_goals_differ(model, seed):
    m = Map.from_text(SMALL)
    for n in (1, 5, m.num_vertices):
        w = World(m, model, n, seed=seed)
        assert w.pos.shape == w.ori.shape == w.goal.shape == (n,)
        assert len(set(w.pos.tolist())) == n
        assert ((w.pos >= 0) & (w.pos < m.num_vertices)).all()
        assert (w.goal != w.pos).all()
        if w.model.rotates:
            assert ((w.ori >= 0) & (w.ori < 4)).all()
        else:
            assert (w.ori == 0).all()
        assert w.t == 0 and w.finished == 0 and w.throughput == 0.0
        assert [row[2:] for row in w.task_log] == [[0, -1]] * n


def test_agent_count_must_fit():
    m = Map.from_text(SMALL)
    with pytest.raises(ValueError, match=f"{m.num_vertices + 1} agents do not fit on inline"):
        World(m, "r2", m.num_vertices + 1)
    with pytest.raises(ValueError, match="0 agents do not fit"):
        World(m, "r2", 0)
    with pytest.raises(ValueError, match="unknown model 'r3'"):
        World(m, "r3", 2)


# Determinism -----------------------------------------------------------------------------


def traced(model: str, planner: str, seed: int, steps: int = 25) -> dict:
    w = World(Map.from_text(SMALL), model, 6, seed=seed)
    run(w, planner_for(planner, w, seed), steps)
    return w.to_trace()


@pytest.mark.parametrize(("model", "planner"), [("r2", "causal_pibt"), ("standard", "pibt")])
def test_same_seed_same_trace_other_seed_other_trace(model, planner):
    a, b = traced(model, planner, 4), traced(model, planner, 4)
    assert a == b
    assert traced(model, planner, 5) != a


def test_a_world_without_history_keeps_only_what_each_step_needs():
    kept = World(Map.from_text(SMALL), "r2", 6, seed=4)
    lean = World(Map.from_text(SMALL), "r2", 6, seed=4, keep_history=False)
    for w in (kept, lean):
        planner = planner_for("causal_pibt", w, 4)
        for t in range(40):  # every third timestep the whole fleet waits
            w.step(np.full(6, W) if t % 3 == 0 else planner.plan(w))
    pos, ori = kept.history
    moved = ((pos[1:] != pos[:-1]) | (ori[1:] != ori[:-1])).any(axis=1)
    assert moved.any() and not moved.all()
    np.testing.assert_array_equal(kept.moved, moved)
    np.testing.assert_array_equal(lean.moved, moved)
    assert lean.task_log == kept.task_log and lean.t == kept.t == 40
    assert len(lean._history_pos) == 1  # the start only
    with pytest.raises(ValueError, match="keeps no history"):
        lean.to_trace()


def test_reset_replays_the_episode():
    w = World(Map.from_text(SMALL), "robust", 5, seed=2)
    first = (w.pos.copy(), w.ori.copy(), w.goal.copy())
    w.step(np.full(5, WAIT))
    w.reset(7)
    w.reset(2)
    assert (w.pos == first[0]).all() and (w.ori == first[1]).all()
    assert (w.goal == first[2]).all()
    assert w.t == 0 and w.task_log == [[i, int(first[2][i]), 0, -1] for i in range(5)]


# Illegal steps ---------------------------------------------------------------------------


def snapshot(w: World):
    return (
        w.pos.copy(),
        w.ori.copy(),
        w.goal.copy(),
        w.t,
        w.finished,
        w.wait_count.copy(),
        w.occupancy.copy(),
        [row[:] for row in w.task_log],
        w.history[0].copy(),
    )


def same(a, b) -> bool:
    return all(
        np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y
        for x, y in zip(a, b, strict=True)
    )


CORRIDOR = "....."


@pytest.mark.parametrize(
    ("model", "oris", "actions", "rule"),
    [
        # agent 0 runs into the west wall
        ("r2", [2, 0], [FW, W], "illegal action: agent 0 at (0, 0) o=2 takes FW at t=0"),
        ("standard", None, [MOVE_W, WAIT], "illegal action: agent 0 at (0, 0) o=0 takes W at t=0"),
        # an unknown action code
        ("r2", [0, 0], [7, W], "illegal action: agent 0 at (0, 0) o=0 takes code 7 at t=0"),
        # agent 0 follows agent 1 eastwards
        ("r2", [0, 0], [FW, FW], "following collision: agent 0 enters (0, 1) held by agent 1"),
        ("robust", None, [MOVE_E, MOVE_E], "following collision: agent 0 enters (0, 1)"),
        # a swap
        ("standard", None, [MOVE_E, MOVE_W], "swap: agents 0 and 1 exchange (0, 0) and (0, 1)"),
        ("rotation", [0, 2], [FW, FW], "swap: agents 0 and 1 exchange (0, 0) and (0, 1)"),
    ],
)
def test_illegal_step_raises_and_changes_nothing(model, oris, actions, rule):
    w = hand_world(CORRIDOR, model, [(0, 0), (0, 1)], [(0, 4), (0, 4)], oris=oris)
    before = snapshot(w)
    with pytest.raises(IllegalMove, match=re.escape(rule)):
        w.step(np.array(actions))
    assert same(snapshot(w), before)
    # the world still works after the refused step
    w.step(np.full(2, w.model.wait))
    assert w.t == 1


def test_wrong_shape_is_illegal():
    w = hand_world(CORRIDOR, "r2", [(0, 0), (0, 1)], [(0, 4), (0, 4)])
    with pytest.raises(IllegalMove, match=r"joint action has shape \(3,\), expected \(2,\)"):
        w.step(np.array([W, W, W]))
    assert w.t == 0


@pytest.mark.parametrize("model", ("rotation", "standard"))
def test_following_steps_are_applied_where_allowed(model):
    oris = [0, 0] if model == "rotation" else None
    w = hand_world(CORRIDOR, model, [(0, 0), (0, 1)], [(0, 4), (0, 4)], oris=oris)
    go = FW if model == "rotation" else MOVE_E
    w.step(np.array([go, go]))
    assert w.map.cells[w.pos].tolist() == [[0, 1], [0, 2]]


# Goals and counters ----------------------------------------------------------------------


def test_goal_bookkeeping_on_two_cells():
    m = Map.from_text("..")
    w = World(m, "standard", 1, seed=0)
    start, goal = int(w.pos[0]), int(w.goal[0])
    assert {start, goal} == {0, 1}
    towards = MOVE_E if goal > start else MOVE_W
    arrived = w.step(np.array([towards]))
    assert arrived.tolist() == [True] and w.just_finished.tolist() == [True]
    assert w.finished == 1 and w.finished_per_agent.tolist() == [1]
    assert w.throughput == 1.0
    assert int(w.pos[0]) == goal
    assert int(w.goal[0]) == start  # the only vertex other than where it stands
    assert w.task_log == [[0, goal, 0, 1], [0, start, 1, -1]]

    w.step(np.array([WAIT]))
    assert w.just_finished.tolist() == [False]
    assert w.finished == 1 and w.throughput == 0.5
    assert w.task_log[-1] == [0, start, 1, -1]
    assert trace_violations(w.to_trace()) == []


def test_goal_bookkeeping_with_rotations():
    # facing away from the goal: two turns, then forward.
    w = hand_world("...", "r2", [(0, 1)], [[(0, 2), (0, 0)]], oris=[2])
    assert w.step(np.array([CR])).tolist() == [False]
    assert w.step(np.array([CR])).tolist() == [False]
    assert w.ori.tolist() == [0]
    assert w.step(np.array([FW])).tolist() == [True]
    assert w.finished == 1 and w.throughput == pytest.approx(1 / 3)
    assert w.map.cells[w.goal].tolist() == [[0, 0]]
    assert w.task_log == [[0, 2, 0, 3], [0, 0, 3, -1]]
    trace = w.to_trace()
    assert trace["tasks"] == [
        {"agent": 0, "goal": [0, 2], "assigned": 0, "finished": 3},
        {"agent": 0, "goal": [0, 0], "assigned": 3, "finished": None},
    ]
    assert trace["states"][0] == [[0, 1, 2]] and trace["states"][-1] == [[0, 2, 0]]
    assert trace_violations(trace) == []


def test_goals_never_equal_the_vertex_reached():
    m = Map.from_text(SMALL)
    w = World(m, "standard", 8, seed=11)
    planner = planner_for("pibt", w, 11)
    for _ in range(60):
        w.step(planner.plan(w))
        assert (w.goal != w.pos).all()
    assert w.finished > 0
    assert w.finished == sum(1 for row in w.task_log if row[3] >= 0)
    assert w.finished_per_agent.sum() == w.finished
    assert w.throughput == w.finished / w.t


def test_wait_and_occupancy_counters():
    w = hand_world(CORRIDOR, "r2", [(0, 0), (0, 3)], [(0, 4), (0, 0)], oris=[0, 0])
    v = w.map.vertex
    # t=0: both wait; t=1: agent 0 forward, agent 1 turns; t=2: agent 0 waits, agent 1 waits.
    w.step(np.array([W, W]))
    w.step(np.array([FW, CR]))
    w.step(np.array([W, W]))
    expected_waits = np.zeros(w.map.num_vertices, dtype=np.int64)
    expected_waits[v(0, 0)] = 1
    expected_waits[v(0, 3)] = 2
    expected_waits[v(0, 1)] = 1
    assert w.wait_count.tolist() == expected_waits.tolist()
    assert w.wait_fraction() == pytest.approx(4 / 6)
    expected_occ = np.zeros(w.map.num_vertices, dtype=np.int64)
    expected_occ[v(0, 0)] = 2  # t=0, t=1
    expected_occ[v(0, 1)] = 2  # t=2, t=3
    expected_occ[v(0, 3)] = 4  # t=0..3
    assert w.occupancy.tolist() == expected_occ.tolist()
    assert w.occupancy.sum() == (w.t + 1) * w.num_agents
    pos, ori = w.history
    assert pos.shape == ori.shape == (4, 2)
    assert ori[:, 1].tolist() == [0, 0, 1, 1]


# Task files ------------------------------------------------------------------------------


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "tasks.txt"
    path.write_text(text)
    return path


def test_goals_from_file_in_order_skipping_own_vertex(tmp_path):
    m = Map.from_text(SMALL)
    path = write(tmp_path, "# pick-ups\n0 0\n\n0 4   # far corner\n2 2\n")
    stream = GoalsFromFile(path, m)
    v = m.vertex
    assert stream.goals == [v(0, 0), v(0, 4), v(2, 2)]
    # agent 5 stands on (0, 4): that entry is skipped, the queue moves on.
    assert stream.next_goal(0, v(3, 0)) == v(0, 0)
    assert stream.next_goal(5, v(0, 4)) == v(2, 2)
    assert stream.next_goal(1, v(3, 0)) == v(0, 0)  # wrapped around


def test_world_takes_goals_from_file(tmp_path):
    m = Map.from_text(SMALL)
    cells = [(0, 0), (0, 4), (2, 2), (3, 4), (2, 0)]
    path = write(tmp_path, "".join(f"{r} {c}\n" for r, c in cells))
    w = World(m, "standard", 3, seed=1, tasks=path)
    expected = []
    queue = [m.vertex(*c) for c in cells]
    k = 0
    for i in range(3):
        while queue[k % len(queue)] == w.pos[i]:
            k += 1
        expected.append(queue[k % len(queue)])
        k += 1
    assert w.goal.tolist() == expected
    planner = planner_for("pibt", w, 1)
    run(w, planner, 40)
    assert set(w.goal.tolist()) <= set(queue)
    assert trace_violations(w.to_trace()) == []
    # reset restarts the file from the top
    w.reset(1)
    assert w.goal.tolist() == expected


@pytest.mark.parametrize(
    ("text", "line", "why"),
    [
        ("0 0\n0 4\n2 x\n", 3, "expected 'row col'"),
        ("0 0\n1 2 3\n0 4\n", 2, "expected 'row col'"),
        ("0 0\n\n# note\n7\n", 4, "expected 'row col'"),
        ("0 0\n1 1\n", 2, r"cell \(1, 1\) is not a free cell"),  # an obstacle
        ("0 0\n0 9\n", 2, r"cell \(0, 9\) is not a free cell"),  # outside the map
    ],
)
def test_bad_task_lines_name_file_and_line(tmp_path, text, line, why):
    m = Map.from_text(SMALL)
    path = write(tmp_path, text)
    with pytest.raises(ValueError, match=rf"^{path}:{line}: bad task line .*{why}"):
        GoalsFromFile(path, m)
    with pytest.raises(ValueError, match=rf"^{path}:{line}: "):
        World(m, "r2", 2, tasks=path)


def test_task_file_needs_two_distinct_goals_and_must_exist(tmp_path):
    m = Map.from_text(SMALL)
    path = write(tmp_path, "0 0\n0 0\n")
    with pytest.raises(ValueError, match="needs at least two distinct goals"):
        GoalsFromFile(path, m)
    with pytest.raises(ValueError, match="cannot read task file"):
        GoalsFromFile(tmp_path / "missing.txt", m)


def test_uniform_goals_never_return_the_current_vertex():
    rng = np.random.default_rng(0)
    stream = UniformGoals(4, rng)
    seen = {c: set() for c in range(4)}
    for _ in range(400):
        c = int(rng.integers(4))
        g = stream.next_goal(0, c)
        assert g != c and 0 <= g < 4
        seen[c].add(g)
    assert all(seen[c] == set(range(4)) - {c} for c in range(4))
    with pytest.raises(ValueError, match="at least two free vertices"):
        UniformGoals(1, rng)
