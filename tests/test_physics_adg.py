"""The Action Dependency Graph: hand cases and property tests under an abstract executor.

The executor here has no physics: every action takes a random duration, robots start
their next action as soon as the ADG says it is ready (sometimes after a random extra
delay), and the plan is committed incrementally, at most ``lead`` timesteps ahead of the
slowest robot, as in a lifelong run. From its start and finish times we check that no two
robots ever hold one vertex at once, that every vertex is entered in the planned order and
that every node finishes.
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass

import numpy as np
import pytest
from conftest import hand_world, planner_for
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sjrl import grid
from sjrl.kinematics import CCR, CR, FW, MOVE_E, MOVE_N, MOVE_S, MOVE_W, WAIT, W
from sjrl.physics.adg import ADG, MOVE, ROTATE, ADGDeadlock
from sjrl.world import World


@dataclass
class Plan:
    pos: np.ndarray  # [T+1, N]
    ori: np.ndarray  # [T+1, N]
    goals: np.ndarray  # [T, N] goal reached at t+1

    @property
    def steps(self) -> int:
        return len(self.goals)


def record(world: World, actions: list[np.ndarray]) -> Plan:
    goals = [world.step(a) for a in actions]
    pos, ori = world.history
    return Plan(pos, ori, np.array(goals, dtype=bool).reshape(len(goals), world.num_agents))


def planned(world: World, planner, steps: int) -> Plan:
    goals = [world.step(planner.plan(world)) for _ in range(steps)]
    pos, ori = world.history
    return Plan(pos, ori, np.array(goals, dtype=bool))


def build(plan: Plan) -> ADG:
    adg = ADG(plan.pos.shape[1], plan.pos[0])
    for t in range(plan.steps):
        adg.add_timestep(t, plan.pos[t], plan.pos[t + 1], plan.ori[t], plan.ori[t + 1],
                         plan.goals[t])  # fmt: skip
    return adg


# The abstract executor ------------------------------------------------------------------


@dataclass
class Execution:
    adg: ADG
    start: np.ndarray  # [num_nodes] physical start time
    finish: np.ndarray  # [num_nodes] physical finish time


def execute(plan: Plan, lead: int, rng: np.random.Generator, delay_prob: float) -> Execution:
    """Run the plan through an incrementally built ADG with random action durations."""
    n = plan.pos.shape[1]
    adg = ADG(n, plan.pos[0])
    start: dict[int, float] = {}
    finish: dict[int, float] = {}
    events: list[tuple[float, int, int, int]] = []  # (time, seq, kind 0=finish 1=start, node)
    busy = np.zeros(n, dtype=bool)  # started or about to start its next node
    now, seq = 0.0, 0
    while True:
        while adg.horizon < plan.steps and adg.horizon < adg.done_timesteps().min() + lead:
            t = adg.horizon
            adg.add_timestep(t, plan.pos[t], plan.pos[t + 1], plan.ori[t], plan.ori[t + 1],
                             plan.goals[t])  # fmt: skip
        ready = adg.ready_mask()
        assert ready.tolist() == [adg.ready(a) for a in range(n)]
        for a in np.flatnonzero(ready & ~busy):
            delay = rng.uniform(0.0, 2.0) if rng.random() < delay_prob else 0.0
            heapq.heappush(events, (now + delay, seq, 1, int(adg.next_node(a))))
            seq += 1
            busy[a] = True
        if not events:
            adg.check_deadlock(busy)
            break
        now, _, kind, node = heapq.heappop(events)
        if kind == 1:
            adg.start(node)
            start[node] = now
            heapq.heappush(events, (now + rng.uniform(0.2, 1.5), seq, 0, node))
            seq += 1
        else:
            adg.finish(node)
            finish[node] = now
            busy[adg.agent[node]] = False
    m = adg.num_nodes
    return Execution(
        adg,
        np.array([start.get(i, math.nan) for i in range(m)]),
        np.array([finish.get(i, math.nan) for i in range(m)]),
    )


def holds(plan: Plan, ex: Execution) -> dict[int, list[tuple[float, float, int, int, int]]]:
    """Per vertex: (from, until, agent, entering node, leaving node) hold intervals.

    A robot holds its vertex from the start of the move that enters it (time 0 for its
    start vertex) until the finish of the move that leaves it.
    """
    adg = ex.adg
    out: dict[int, list] = {}
    for a in range(plan.pos.shape[1]):
        v, since, entered = int(plan.pos[0, a]), 0.0, -1
        for node in np.flatnonzero(adg.agent == a):
            if adg.kind[node] != MOVE:
                continue
            out.setdefault(v, []).append((since, ex.finish[node], a, entered, int(node)))
            v, since, entered = int(adg.to_vertex[node]), ex.start[node], int(node)
        out.setdefault(v, []).append((since, math.inf, a, entered, -1))
    return out


def check_execution(plan: Plan, ex: Execution) -> None:
    adg = ex.adg
    # (c) every node finished, and the graph holds every action of the plan.
    assert adg.horizon == plan.steps
    acting = (plan.pos[1:] != plan.pos[:-1]) | (plan.ori[1:] != plan.ori[:-1])
    assert adg.num_nodes == int(acting.sum())
    assert adg.finished.all() and adg.total_pending == 0
    assert np.all(ex.start <= ex.finish)
    group = adg.group
    for v, intervals in holds(plan, ex).items():
        intervals.sort()
        # (a) no two robots hold v at once, except leaver and entrant of one rotation cycle.
        for i, (_s1, e1, a1, _, leave1) in enumerate(intervals):
            for s2, _e2, a2, enter2, _ in intervals[i + 1 :]:
                if s2 >= e1:
                    break
                same_cycle = leave1 >= 0 and enter2 >= 0 and group[leave1] == group[enter2] >= 0
                assert same_cycle, (
                    f"agents {a1} and {a2} both hold v{v} during [{s2:.3f}, {e1:.3f})"
                )
        # (b) physical entry order equals the planned order.
        physical = [a for _, _, a, _, _ in intervals]
        first = [int(a) for a in np.flatnonzero(plan.pos[0] == v)]
        moves_in = np.argwhere((plan.pos[1:] == v) & (plan.pos[:-1] != v))  # (t, agent) by t
        assert physical == first + [int(a) for _, a in moves_in], f"entry order at v{v}"


# Property tests --------------------------------------------------------------------------

PLANNER_OF = {"r2": "causal_pibt", "robust": "causal_pibt", "rotation": "pibt", "standard": "pibt"}


@st.composite
def scenarios(draw):
    size = draw(st.integers(4, 8))
    ratio = draw(st.sampled_from([0.0, 0.1, 0.2, 0.3, 0.4]))
    seed = draw(st.integers(0, 2**16))
    map_ = grid.random(size, size, ratio, np.random.default_rng(seed))
    agents = draw(st.integers(2, max(2, map_.num_vertices * 2 // 3)))
    steps = draw(st.integers(20, 40))
    lead = draw(st.sampled_from([1, 2, 3, 5, 1000]))
    delay_prob = draw(st.sampled_from([0.0, 0.3]))
    return map_, agents, seed, steps, lead, delay_prob


@pytest.mark.parametrize("model", ["r2", "rotation", "robust", "standard"])
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=scenarios())
def test_adg_execution_is_safe_ordered_and_complete(model, case):
    map_, agents, seed, steps, lead, delay_prob = case
    world = World(map_, model, agents, seed=seed)
    plan = planned(world, planner_for(PLANNER_OF[model], world, seed), steps)
    ex = execute(plan, lead, np.random.default_rng(seed), delay_prob)
    check_execution(plan, ex)


def test_rotation_cycles_of_standard_plans_execute_safely():
    # Dense open maps make PIBT rotate 2x2 blocks; make sure the group path is exercised.
    groups = 0
    for seed in range(6):
        map_ = grid.empty(5, 5)
        world = World(map_, "standard", 16, seed=seed)
        plan = planned(world, planner_for("pibt", world, seed), 30)
        ex = execute(plan, 3, np.random.default_rng(seed), 0.3)
        check_execution(plan, ex)
        groups += ex.adg.num_groups
    assert groups > 0


def event_log(plan: Plan, lead: int, rng: np.random.Generator, compact: bool) -> list:
    """``execute`` as a log of (time, start or finish, agent, timestep); with ``compact``
    the graph is compacted after every committed timestep and the held node ids are
    renumbered, as the physical executor does."""
    n = plan.pos.shape[1]
    adg = ADG(n, plan.pos[0])
    events: list[tuple[float, int, int, int]] = []  # (time, seq, kind 0=finish 1=start, node)
    busy = np.zeros(n, dtype=bool)
    now, seq, log, dropped = 0.0, 0, [], 0
    while True:
        while adg.horizon < plan.steps and adg.horizon < adg.done_timesteps().min() + lead:
            t = adg.horizon
            adg.add_timestep(t, plan.pos[t], plan.pos[t + 1], plan.ori[t], plan.ori[t + 1],
                             plan.goals[t])  # fmt: skip
            if compact:
                held = [node for _, _, _, node in events]
                shift = adg.compact(keep_from=min(held, default=None))
                events = [(a, b, c, node - shift) for a, b, c, node in events]
                dropped += shift
        for a in adg.ready_agents(~busy).tolist():
            delay = rng.uniform(0.0, 2.0) if rng.random() < 0.3 else 0.0
            heapq.heappush(events, (now + delay, seq, 1, int(adg.next_node(a))))
            seq += 1
            busy[a] = True
        if not events:
            adg.check_deadlock(busy)
            break
        now, _, kind, node = heapq.heappop(events)
        agent = int(adg.agent[node])
        log.append((now, kind, agent, int(adg.timestep[node])))
        if kind == 1:
            adg.start(node)
            heapq.heappush(events, (now + rng.uniform(0.2, 1.5), seq, 0, node))
            seq += 1
        else:
            adg.finish(node)
            busy[agent] = False
    assert adg.total_pending == 0 and adg.dropped == dropped
    if compact:
        assert dropped > 0 and adg.num_nodes < dropped  # the graph stayed small
    return log


@pytest.mark.parametrize(("model", "agents"), [("r2", 12), ("standard", 16), ("rotation", 14)])
def test_compaction_changes_no_execution(model, agents):
    # Dense open maps: rotation cycles (groups) too, and nodes that straddle the cut.
    cycles = 0
    for seed in range(3):
        world = World(grid.empty(5, 5), model, agents, seed=seed)
        plan = planned(world, planner_for(PLANNER_OF[model], world, seed), 40)
        logs = [event_log(plan, 3, np.random.default_rng(seed), compact) for compact in (0, 1)]
        assert logs[0] == logs[1]
        cycles += build(plan).num_groups
    if model == "standard":
        assert cycles > 0


# Hand cases ---------------------------------------------------------------------------------

LINE = "......"


def test_following_chain_depends_on_leaders():
    w = hand_world(LINE, "standard", [(0, 0), (0, 1), (0, 2)], [(0, 5), (0, 4), (0, 3)])
    plan = record(w, [np.array([MOVE_E, MOVE_E, MOVE_E])])
    adg = build(plan)
    assert adg.num_nodes == 3
    assert adg.agent.tolist() == [0, 1, 2]
    assert adg.kind.tolist() == [MOVE] * 3
    # follower -> leader: agent 0 waits for agent 1's move, agent 1 for agent 2's.
    assert adg.pred2.tolist() == [1, 2, -1]
    assert adg.pred1.tolist() == [-1, -1, -1]
    assert adg.ready_mask().tolist() == [False, False, True]
    assert adg.blocking(0) == [(1, 1)]
    adg.start(2)
    assert not adg.ready(1)
    adg.finish(2)
    assert adg.ready(1) and not adg.ready(0)
    adg.start(1)
    adg.finish(1)
    adg.start(0)
    adg.finish(0)
    assert adg.total_pending == 0


def test_type2_edge_to_an_earlier_leave_and_goal_flag():
    # Agent 1 leaves (0, 1) at t=0; agent 0 enters it at t=1 (robust: no following).
    w = hand_world(LINE, "robust", [(0, 0), (0, 1)], [(0, 1), (0, 5)])
    plan = record(w, [np.array([WAIT, MOVE_E]), np.array([MOVE_E, MOVE_E])])
    adg = build(plan)
    assert adg.agent.tolist() == [1, 0, 1]
    assert adg.timestep.tolist() == [0, 1, 1]
    assert adg.pred2.tolist() == [-1, 0, -1]
    assert adg.pred1.tolist() == [-1, -1, 0]
    assert adg.goal.tolist() == [False, True, False]
    # Agent 0 waited at t=0: it has reached planned timestep 1 before doing anything.
    assert adg.done_timestep(0) == 1 and adg.done_timestep(1) == 0
    assert adg.pending(1) == 2 and adg.pending(0) == 1


def test_rotation_has_no_type2_edge():
    w = hand_world(LINE, "r2", [(0, 1), (0, 3)], [(0, 5), (0, 0)], oris=[0, 2])
    # Agent 0 turns around and back; agent 1 moves west into (0, 2).
    plan = record(w, [np.array([CR, FW]), np.array([CCR, W]), np.array([W, W])])
    adg = build(plan)
    rot = np.flatnonzero(adg.kind == ROTATE)
    assert adg.agent[rot].tolist() == [0, 0]
    assert np.all(adg.from_vertex[rot] == adg.to_vertex[rot])
    assert adg.o_after[rot].tolist() == [1, 0]
    assert np.all(adg.pred2 == -1)
    assert adg.pred1.tolist() == [-1, -1, 0]
    # Waits cost nothing: after both rotations agent 0 has reached the horizon.
    adg.start(0)
    adg.finish(0)
    assert adg.done_timestep(0) == 1
    adg.start(2)
    adg.finish(2)
    assert adg.done_timestep(0) == adg.horizon == 3


SQUARE = """
..
..
"""
WIDE = """
...
...
"""
CYCLE_STARTS = [(0, 0), (0, 1), (1, 1), (1, 0)]
CYCLE_GOALS = [(1, 1), (1, 0), (0, 0), (0, 1)]
CLOCKWISE = np.array([MOVE_E, MOVE_S, MOVE_W, MOVE_N])


def test_rotation_cycle_becomes_a_group():
    # Four agents rotate clockwise around a 2x2 block in one timestep (standard), then
    # agent 1 moves on east into a cell nobody used.
    w = hand_world(WIDE, "standard", CYCLE_STARTS, CYCLE_GOALS)
    plan = record(w, [CLOCKWISE, np.array([WAIT, MOVE_E, WAIT, WAIT])])
    adg = build(plan)
    assert adg.num_groups == 1
    assert adg.group_members(0).tolist() == [0, 1, 2, 3]
    assert adg.group.tolist() == [0, 0, 0, 0, -1]
    assert np.all(adg.pred2 == -1)  # the edges inside the cycle are dropped
    assert adg.ready_mask().tolist() == [True] * 4
    adg.start(0)
    assert adg.ready_mask().tolist() == [False, True, True, True]
    for node in (1, 2, 3):
        adg.start(node)
    # Agent 1's next move waits until the whole group has finished.
    adg.finish(1)
    assert adg.next_node(1) == 4 and not adg.ready(1)
    assert adg.blocking(1) == [(0, 0), (2, 2), (3, 3)]
    for node in (0, 2):
        adg.finish(node)
    assert not adg.ready(1)
    adg.finish(3)
    assert adg.ready(1)


def test_group_starts_only_when_every_member_can():
    # Two consecutive rotations of the block: two groups.
    w = hand_world(SQUARE, "standard", CYCLE_STARTS, CYCLE_GOALS)
    plan = record(w, [CLOCKWISE, np.array([MOVE_S, MOVE_W, MOVE_N, MOVE_E])])
    adg = build(plan)
    assert adg.num_groups == 2
    assert adg.group.tolist() == [0] * 4 + [1] * 4
    for node in range(4):
        adg.start(node)
    for node in (0, 1, 2):
        adg.finish(node)
    # Three members are at their second-cycle node, the fourth is still moving.
    assert not adg.ready_mask().any()
    assert adg.blocking(0) == [(3, 3)]
    adg.finish(3)
    assert adg.ready_mask().tolist() == [True] * 4


def test_group_member_waits_for_the_group_before_it():
    # Cycle 0 on the left 2x2 block, then cycle 1 on the right block with two members of
    # cycle 0 (agents 0 and 1) and two newcomers (4 and 5).
    starts = [(0, 0), (0, 1), (1, 1), (1, 0), (0, 2), (1, 2)]
    w = hand_world(WIDE, "standard", starts, [(1, 2)] * 4 + [(0, 0)] * 2)
    right = np.array([MOVE_E, MOVE_N, WAIT, WAIT, MOVE_S, MOVE_W])
    plan = record(w, [np.array([MOVE_E, MOVE_S, MOVE_W, MOVE_N, WAIT, WAIT]), right])
    adg = build(plan)
    assert adg.num_groups == 2
    assert adg.agent[adg.group_members(1)].tolist() == [0, 1, 4, 5]
    for node in range(4):
        adg.start(node)
    adg.finish(0)
    adg.finish(1)
    # Agents 0 and 1 stand at their cycle-1 nodes, but agent 2 is still leaving (1, 1)
    # and agent 3 (1, 0): cycle 1 must not start, newcomers included.
    assert adg.ready_mask().tolist() == [False] * 6
    assert adg.blocking(4) == [(2, 2), (3, 3)]
    adg.finish(2)
    adg.finish(3)
    assert adg.ready_mask().tolist() == [True, True, False, False, True, True]


def test_swap_and_vertex_collision_are_rejected():
    adg = ADG(2, [0, 1])
    z = np.zeros(2, dtype=np.int64)
    no = np.zeros(2, dtype=bool)
    with pytest.raises(ValueError, match="swap: agents 0 and 1"):
        adg.add_timestep(0, [0, 1], [1, 0], z, z, no)
    adg = ADG(2, [0, 1])
    with pytest.raises(ValueError, match="vertex collision: agents 0 and 1"):
        adg.add_timestep(0, [0, 1], [2, 2], z, z, no)
    adg = ADG(2, [0, 1])
    with pytest.raises(ValueError, match="agent 1 is committed at v1"):
        adg.add_timestep(0, [0, 5], [0, 1], z, z, no)
    with pytest.raises(ValueError, match="expected timestep 0"):
        adg.add_timestep(3, [0, 1], [0, 1], z, z, no)
    with pytest.raises(ValueError, match="without moving"):
        adg.add_timestep(0, [0, 1], [0, 1], z, z, np.array([True, False]))


def test_start_and_finish_enforce_order():
    w = hand_world(LINE, "standard", [(0, 0), (0, 1)], [(0, 5), (0, 4)])
    plan = record(w, [np.array([MOVE_E, MOVE_E]), np.array([MOVE_E, MOVE_E])])
    adg = build(plan)  # nodes: 0 (a0,t0) 1 (a1,t0) 2 (a0,t1) 3 (a1,t1)
    with pytest.raises(RuntimeError, match="not ready: waits for agent 1 node 1"):
        adg.start(0)
    with pytest.raises(RuntimeError, match="not agent 1's next action"):
        adg.start(3)
    with pytest.raises(RuntimeError, match="was not started"):
        adg.finish(1)
    adg.start(1)
    with pytest.raises(RuntimeError, match="already started"):
        adg.start(1)
    adg.finish(1)
    with pytest.raises(RuntimeError, match="already finished"):
        adg.finish(1)
    adg.start(0, force=False)
    adg.start(3)
    adg.finish(3)
    adg.finish(0)
    assert adg.ready(0)


def test_timed_dispatch_can_force_a_start():
    w = hand_world(LINE, "standard", [(0, 0), (0, 1)], [(0, 5), (0, 4)])
    adg = build(record(w, [np.array([MOVE_E, MOVE_E])]))
    adg.start(0, force=True)
    assert adg.started.tolist() == [True, False]


def test_check_deadlock_names_agents_of_a_broken_graph():
    map_ = grid.Map.from_text(LINE)
    w = hand_world(LINE, "robust", [(0, 0), (0, 3)], [(0, 1), (0, 4)])
    plan = record(w, [np.array([MOVE_E, MOVE_E])])
    adg = ADG(2, plan.pos[0], cells=map_.cells)
    adg.add_timestep(0, plan.pos[0], plan.pos[1], plan.ori[0], plan.ori[1], plan.goals[0])
    adg.check_deadlock(np.zeros(2, dtype=bool))  # a legal graph: both are ready
    adg._pred2[0], adg._pred2[1] = 1, 0  # break it: each waits for the other
    assert not adg.ready_mask().any()
    adg.check_deadlock(np.array([True, False]))  # someone executes: not (yet) a deadlock
    with pytest.raises(ADGDeadlock) as err:
        adg.check_deadlock(np.zeros(2, dtype=bool))
    msg = str(err.value)
    assert "agent 0 (move (0, 0)->(0, 1) at t=0) waits for agent 1 node 1" in msg
    assert "agent 1 (move (0, 3)->(0, 4) at t=0) waits for agent 0 node 0" in msg
    assert err.value.waits == {0: [(1, 1)], 1: [(0, 0)]}


def test_build_is_fast_for_a_warehouse_fleet():
    # 256 agents x 512 timesteps: a conveyor round a ring through all free vertices of the
    # warehouse (not grid moves, which the ADG does not check), every agent moving at
    # every step, each entering a vertex left three steps earlier.
    map_ = grid.warehouse()
    n, steps, V = 256, 512, map_.num_vertices
    ring = np.random.default_rng(0).permutation(V)
    slots = np.arange(n) * (V // n)
    adg = ADG(n, ring[slots])
    z = np.zeros(n, dtype=np.int64)
    no = np.zeros(n, dtype=bool)
    t0 = time.perf_counter()
    for t in range(steps):
        adg.add_timestep(t, ring[slots % V], ring[(slots + 1) % V], z, z, no)
        slots += 1
    elapsed = time.perf_counter() - t0
    assert adg.num_nodes == n * steps
    assert (adg.pred2 >= 0).sum() > n * (steps - 10)
    assert elapsed < 1.0, f"ADG build took {elapsed:.2f} s"
