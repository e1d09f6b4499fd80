"""Online guidance: the graph follows the congestion met, every ``period`` timesteps."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sjrl import cli
from sjrl.episode import Episode
from sjrl.grid import Map
from sjrl.guidance import HeuristicTable, resolve
from sjrl.planners.online import (
    FLOW_HORIZON,
    MEMORY,
    OPPOSITE,
    GuidanceAdapter,
    OnlineGuidance,
    contraflow,
)

# A corridor with a side room: 12 agents crowd it, so some wait every timestep.
CORRIDOR = """
..........
.@@@@@@@@.
..........
"""


def episode(online: OnlineGuidance | None, seed: int = 0) -> Episode:
    m = Map.from_text(CORRIDOR)
    w = resolve("uniform", m)
    return Episode.start(m, "r2", 12, seed, "causal_pibt", HeuristicTable(m, w, True), w,
                         online=online)  # fmt: skip


def test_without_online_guidance_the_graph_stays():
    ep = episode(None).run(30)
    assert ep.planner.adapter is None
    assert np.array_equal(ep.planner.guidance, resolve("uniform", ep.world.map))


def test_the_graph_adapts_at_each_period_to_the_waits_seen():
    ep = episode(OnlineGuidance(period=10, weight=2.0))
    base = ep.planner.guidance.copy()
    ep.run(10)  # planned at timesteps 0..9: no update yet
    assert ep.planner.adapter.updates == 0 and np.array_equal(ep.planner.guidance, base)
    waits = ep.world.wait_count.copy()
    table = ep.planner.heuristic
    ep.step()  # the plan at timestep 10 updates the graph first
    adapter = ep.planner.adapter
    assert adapter.updates == 1
    # The congestion: waiting agents per timestep at each vertex, blended with memory.
    assert np.allclose(adapter.congestion, (1 - MEMORY) * waits / 10)
    # Every real edge costs its base plus weight x the congestion at its target vertex.
    nbr = ep.world.map.nbr
    expected = base.copy()
    expected[:, :4] += 2.0 * np.where(nbr >= 0, adapter.congestion[np.maximum(nbr, 0)], 0.0)
    assert np.array_equal(ep.planner.guidance, expected)
    assert (ep.planner.guidance[:, :4] > base[:, :4]).any()  # somebody waited somewhere
    assert np.isinf(ep.planner.guidance[:, :4][np.isinf(base[:, :4])]).all()  # no edge stays
    # The planner has its own table now; the goals in use have rows for the new costs,
    # and the table it was given (shared between seeds) is untouched.
    assert ep.planner.heuristic is not table
    goals = ep.world.goal
    fresh = HeuristicTable(ep.world.map, expected, True)
    mine = ep.planner.heuristic.rows(goals)
    np.testing.assert_array_equal(mine.costs()[mine.row], fresh.rows(goals).costs()[goals])
    given = HeuristicTable(ep.world.map, base, True)
    np.testing.assert_array_equal(
        table.rows(goals).costs()[goals], given.rows(goals).costs()[goals]
    )


def test_the_memory_sets_how_much_of_the_last_estimate_each_update_keeps():
    ep = episode(OnlineGuidance(period=10, weight=2.0, flow_period=5, memory=0.8))
    ep.run(10)
    flow_then, waits = ep.planner.adapter.flow.copy(), ep.world.wait_count.copy()
    fresh = contraflow(ep.world, ep.planner)  # what the update at timestep 10 traces
    ep.step()
    adapter = ep.planner.adapter
    assert np.allclose(adapter.congestion, 0.2 * waits / 10)
    assert np.allclose(adapter.flow, 0.8 * flow_then + 0.2 * fresh)
    assert (flow_then > 0).any() and (waits > 0).any()


def test_online_guidance_is_reproducible_and_changes_the_plan():
    a = episode(OnlineGuidance(period=8)).run(80).world.to_trace()
    b = episode(OnlineGuidance(period=8)).run(80).world.to_trace()
    fixed = episode(None).run(80).world.to_trace()
    assert a == b
    assert a["states"] != fixed["states"]


def test_rows_refreshed_on_demand_plan_as_a_table_rebuilt_at_each_update(monkeypatch):
    # The adapter recomputes a goal's row only when an agent has that goal; the plan is
    # the same as with a whole new table at every update (its first implementation).
    lazy = episode(OnlineGuidance(period=6, weight=3.0)).run(60)
    rebuilt = lazy.planner.adapter.updates * lazy.world.map.num_vertices
    assert lazy.planner.heuristic.computed_goals < rebuilt

    def rebuild(self, world, planner):
        if world.t and world.t % self.settings.period == 0:
            recent = (world.wait_count - self.waits_then) / self.settings.period
            self.waits_then = world.wait_count.copy()
            self.congestion = MEMORY * self.congestion + (1 - MEMORY) * recent
            nbr = world.map.nbr
            w = self.base.copy()
            w[:, :4] += self.settings.weight * np.where(
                nbr >= 0, self.congestion[np.maximum(nbr, 0)], 0.0
            )
            planner.guidance = w
            planner.heuristic = HeuristicTable(world.map, w, planner.rotates)
            self.updates += 1

    monkeypatch.setattr(GuidanceAdapter, "update", rebuild)
    whole = episode(OnlineGuidance(period=6, weight=3.0)).run(60)
    assert whole.planner.adapter.updates == lazy.planner.adapter.updates == 9
    assert lazy.world.to_trace() == whole.world.to_trace()


def test_rows_searched_only_around_their_agents_plan_as_whole_rows(monkeypatch):
    # On a map wide enough that a row's agent needs only part of it, the adapter's rows
    # are searched that far and finished when a read goes beyond: the same plan as with
    # whole rows.
    rng = np.random.default_rng(4)
    text = "\n".join("".join("@" if rng.random() < 0.1 else "." for _ in range(24))
                     for _ in range(24))  # fmt: skip
    m = Map.from_text(text)

    def run():
        w = resolve("uniform", m)
        ep = Episode.start(m, "r2", 40, 0, "causal_pibt", HeuristicTable(m, w, True), w,
                           online=OnlineGuidance(period=16, flow_period=8))  # fmt: skip
        return ep.run(120)

    part = run()
    held = part.planner.heuristic
    assert held.finished_goals > 0  # some rows were searched part of the way
    whole_refresh = HeuristicTable.refresh
    monkeypatch.setattr(HeuristicTable, "refresh",
                        lambda self, goals, states=None: whole_refresh(self, goals))  # fmt: skip
    whole = run()
    assert whole.planner.heuristic.finished_goals == 0
    assert part.world.to_trace() == whole.world.to_trace()


@pytest.mark.parametrize(
    "settings",
    [dict(period=0), dict(period=-3), dict(period=4, weight=-1.0), dict(flow_period=-1),
     dict(flow_period=2, flow_weight=-1.0), dict(period=3, flow_period=1.5),
     dict(period=4, memory=1.0), dict(period=4, memory=-0.1)],
)  # fmt: skip
def test_bad_settings_are_refused(settings):
    with pytest.raises(ValueError, match="online guidance"):
        OnlineGuidance(**settings)


@pytest.mark.parametrize(
    ("flags", "options"),
    [(["--online-guidance", "16", "--restart-after", "8"],
      {"online_guidance": 16, "restart_after": 8, "flow_guidance": 0}),
     (["--flow-guidance", "8", "--flow-guidance-weight", "2"],
      {"flow_guidance": 8, "flow_guidance_weight": 2.0, "online_guidance": 0,
       "online_guidance_memory": 0.5}),
     (["--online-guidance", "8", "--online-guidance-memory", "0.8"],
      {"online_guidance": 8, "online_guidance_memory": 0.8})],
)  # fmt: skip
def test_scenario_keys_and_flags(tmp_path, capsys, flags, options):
    summary = tmp_path / "s.json"
    code = cli.main(["run", "--map", "empty:12x12", "--agents", "20", "--steps", "40",
                     "--num-seeds", "1", *flags, "--json", str(summary), "-q"])  # fmt: skip
    assert code == 0
    recorded = json.loads(summary.read_text())["planner_options"]
    assert {key: recorded[key] for key in options} == options
    assert cli.main(["run", flags[0], "-1"]) == 2
    assert f"{flags[0]}: must be a non-negative integer (0: off)" in capsys.readouterr().err


# Random restarts ---------------------------------------------------------------------


def _random20(tmp_path, capsys, restart_after: int) -> dict:
    summary = tmp_path / f"r{restart_after}.json"
    code = cli.main(["run", "--map", "random-32-32-20", "--agents", "256", "--model", "standard",
                     "--steps", "1000", "--num-seeds", "1", "--window", "128",
                     "--restart-after", str(restart_after), "--json", str(summary),
                     "-q"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    return json.loads(summary.read_text())


def test_random_restarts_dissolve_the_gridlock_of_a_dense_cluster(tmp_path, capsys):
    # PIBT for the standard model gridlocks on Random-20 at 256 agents within 300 steps;
    # stuck agents that try their neighbours in random order keep the fleet moving.
    seed_algorithm = _random20(tmp_path, capsys, 0)
    assert seed_algorithm["time_course"]["verdicts"] == ["gridlock"]
    restarted = _random20(tmp_path, capsys, 16)
    assert restarted["time_course"]["verdicts"] == ["ok"]
    assert restarted["steady_throughput"]["mean"] > 1.0


def test_random_restarts_are_reproducible_and_off_by_default():
    m = Map.from_text(CORRIDOR)
    w = resolve("uniform", m)
    table = HeuristicTable(m, w, True)

    def trace(restart_after: int) -> dict:
        return Episode.start(m, "r2", 12, 3, "causal_pibt", table, w,
                             restart_after=restart_after).run(60).world.to_trace()  # fmt: skip

    assert Episode.start(m, "r2", 12, 3, "causal_pibt", table, w).planner.restart_after == 0
    assert trace(4) == trace(4)
    assert (
        trace(0) == Episode.start(m, "r2", 12, 3, "causal_pibt", table, w).run(60).world.to_trace()
    )
    assert trace(4) != trace(0)


# Online guidance from planned flow ----------------------------------------------------

# A one-lane corridor between two rooms: agents crossing it in both directions meet
# head-on.
LANE = """
...@@@@@@...
............
...@@@@@@...
"""


def test_contraflow_counts_the_planned_moves_against_each_edge():
    m = Map.from_text(LANE)
    w = resolve("uniform", m)
    ep = Episode.start(m, "r2", 2, 0, "causal_pibt", HeuristicTable(m, w, True), w)
    world = ep.world
    # Agent 0 at the lane's west end heading east, agent 1 at its east end heading west.
    west, east = m.vertex(1, 2), m.vertex(1, 9)
    world.pos[:] = [west, east]
    world.ori[:] = [0, 2]
    world.goal[:] = [m.vertex(1, 11), m.vertex(1, 0)]
    flow = contraflow(world, ep.planner)
    # An edge's figure is the moves planned along its reverse: the eastward edges of the
    # lane carry agent 1's westward path, the westward edges agent 0's eastward one.
    for col in range(3, 9):
        v = m.vertex(1, col)
        assert flow[v, 0] == 1.0 and flow[v, 2] == 1.0  # E edge: 1 west; W edge: 0 east
        assert flow[v, 1] == flow[v, 3] == 0.0  # nobody plans north or south there
    assert (flow >= 0).all() and flow.sum() <= 2 * FLOW_HORIZON
    assert (flow[m.nbr < 0] == 0).all()
    assert OPPOSITE.tolist() == [2, 3, 0, 1]


def test_flow_guidance_updates_from_the_first_timestep_and_combines_with_waits():
    ep = episode(OnlineGuidance(period=10, weight=2.0, flow_period=4, flow_weight=3.0))
    base = ep.planner.guidance.copy()
    ep.step()  # timestep 0: the flow term, from the paths planned at the start
    adapter = ep.planner.adapter
    assert adapter.updates == 1 and adapter.flow.any()
    assert np.array_equal(adapter.congestion, np.zeros_like(adapter.congestion))
    expected = base.copy()
    expected[:, :4] += 3.0 * adapter.flow
    assert np.array_equal(ep.planner.guidance, expected)
    ep.run(10)  # timesteps 1..10: the flow term at 4 and 8, the waits term at 10
    assert adapter.updates == 4  # 0, 4, 8 (flow) and 10 (waits)
    nbr = ep.world.map.nbr
    into = np.where(nbr >= 0, adapter.congestion[np.maximum(nbr, 0)], 0.0)
    expected = base.copy()
    expected[:, :4] += 2.0 * into + 3.0 * adapter.flow
    assert np.array_equal(ep.planner.guidance, expected)
    a = episode(OnlineGuidance(flow_period=4)).run(60).world.to_trace()
    assert a == episode(OnlineGuidance(flow_period=4)).run(60).world.to_trace()
    assert a != episode(None).run(60).world.to_trace()
