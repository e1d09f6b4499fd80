"""Guidance graphs and heuristic tables on tiny inline maps."""

from __future__ import annotations

import heapq

import numpy as np
import pytest

from sjrl import guidance
from sjrl.grid import Map, load_map
from sjrl.guidance import GuidanceError, HeuristicTable

E, S, W, N, WAIT = 0, 1, 2, 3, 4

# Row 1 has no horizontal edge and columns 1 and 3 have no vertical edge, so the expert
# alternation must skip them: rows 0, 2 prefer E, W; columns 0, 2 prefer S, N.
HAND = """
....
.@.@
....
"""

RANDOM = """
......@.
.@@.....
...@.@@.
.@......
...@@.@.
.@......
"""


def corridor() -> Map:
    return Map.from_text("....")


def random_costs(m: Map, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w = rng.uniform(1.0, 10.0, size=(m.num_vertices, 5))
    w[:, :4][m.nbr < 0] = np.inf
    return w


def reference(m: Map, w: np.ndarray, rotations: bool, goal: int) -> np.ndarray:
    """Plain heapq Dijkstra from the goal's states over reversed edges."""
    V = m.num_vertices
    preds: dict[int, list[tuple[int, float]]] = {}
    if rotations:
        for v in range(V):
            for o in range(4):
                s = 4 * v + o
                if m.nbr[v, o] >= 0:
                    preds.setdefault(4 * int(m.nbr[v, o]) + o, []).append((s, w[v, o]))
                for t in (4 * v + (o + 1) % 4, 4 * v + (o + 3) % 4):
                    preds.setdefault(t, []).append((s, w[v, WAIT]))
        starts = [4 * goal + o for o in range(4)]
        size = 4 * V
    else:
        for v in range(V):
            for d in range(4):
                if m.nbr[v, d] >= 0:
                    preds.setdefault(int(m.nbr[v, d]), []).append((v, w[v, d]))
        starts = [goal]
        size = V
    dist = np.full(size, np.inf)
    heap = [(0.0, s) for s in starts]
    for s in starts:
        dist[s] = 0.0
    while heap:
        d, t = heapq.heappop(heap)
        if d > dist[t]:
            continue
        for s, c in preds.get(t, []):
            if d + c < dist[s]:
                dist[s] = d + c
                heapq.heappush(heap, (d + c, s))
    return dist


# Guidance graphs ----------------------------------------------------------------------


def test_uniform_values_and_invalid_edges() -> None:
    m = Map.from_text(HAND)
    w = guidance.uniform(m, 2.0)
    valid = np.concatenate([m.nbr >= 0, np.ones((m.num_vertices, 1), bool)], axis=1)
    assert w.shape == (m.num_vertices, 5) and w.dtype == np.float64
    assert np.all(w[valid] == 2.0) and np.all(np.isinf(w[~valid]))
    assert np.all(guidance.uniform(m)[valid] == 5.5)
    with pytest.raises(GuidanceError, match="positive"):
        guidance.uniform(m, 0.0)


def test_expert_alternates_and_skips_rows_without_edges() -> None:
    m = Map.from_text(HAND)
    w = guidance.expert(m)
    v = m.vertex
    # Row 0 prefers E, row 2 (the next row with horizontal edges) prefers W.
    assert w[v(0, 0), E] == 3 and w[v(0, 1), W] == 7
    assert w[v(2, 0), E] == 7 and w[v(2, 1), W] == 3
    # Column 0 prefers S, column 2 (next with vertical edges) prefers N.
    assert w[v(0, 0), S] == 3 and w[v(1, 0), N] == 7
    assert w[v(0, 2), S] == 7 and w[v(2, 2), N] == 3
    assert np.all(w[:, WAIT] == 5.5)
    assert np.isinf(w[v(0, 1), S]) and np.isinf(w[v(0, 3), E]) and np.isinf(w[v(1, 0), E])
    # The same prior passes validation (it is a usable guidance graph).
    np.testing.assert_array_equal(guidance.validate(w, m), w)


def test_load_round_trip_and_errors(tmp_path) -> None:
    m = Map.from_text(HAND)
    w = guidance.expert(m)
    good = tmp_path / "good.npy"
    guidance.save(good, w)
    np.testing.assert_array_equal(guidance.load(good, m), w)
    np.testing.assert_array_equal(guidance.resolve("good.npy", m, base_dir=tmp_path), w)

    with pytest.raises(GuidanceError, match=r"missing\.npy: guidance file not found"):
        guidance.load(tmp_path / "missing.npy", m)

    shape = tmp_path / "shape.npy"
    np.save(shape, np.ones((m.num_vertices, 4)))
    with pytest.raises(GuidanceError, match=r"shape\.npy: expected shape \(10, 5\)"):
        guidance.load(shape, m)

    negative = tmp_path / "negative.npy"
    bad = w.copy()
    bad[m.vertex(0, 0), E] = -1.0
    np.save(negative, bad)
    with pytest.raises(GuidanceError, match=r"negative\.npy: 1 edge cost.*\(0, 0\) towards E"):
        guidance.load(negative, m)

    nan = tmp_path / "nan.npy"
    bad = w.copy()
    bad[3, WAIT] = np.nan
    np.save(nan, bad)
    with pytest.raises(GuidanceError, match="wait"):
        guidance.load(nan, m)

    junk = tmp_path / "junk.npy"
    junk.write_bytes(b"not an array")
    with pytest.raises(GuidanceError, match=r"junk\.npy: not a readable"):
        guidance.load(junk, m)

    # Invalid edges may hold anything in a file; they come back as inf.
    anything = tmp_path / "anything.npy"
    np.save(anything, np.where(np.isinf(w), -5.0, w))
    np.testing.assert_array_equal(guidance.load(anything, m), w)


def test_resolve_names_and_unknown_spec() -> None:
    m = Map.from_text(HAND)
    np.testing.assert_array_equal(guidance.resolve("uniform", m), guidance.uniform(m))
    np.testing.assert_array_equal(guidance.resolve("expert", m), guidance.expert(m))
    with pytest.raises(GuidanceError, match="unknown guidance 'fancy'"):
        guidance.resolve("fancy", m)


def test_cost_digest_tracks_content() -> None:
    m = Map.from_text(HAND)
    a, b = guidance.uniform(m), guidance.expert(m)
    assert guidance.cost_digest(a) == guidance.cost_digest(a.copy())
    assert guidance.cost_digest(a) != guidance.cost_digest(b)
    assert len(guidance.cost_digest(a)) == 16


# Heuristic tables ---------------------------------------------------------------------


def test_corridor_state_heuristic() -> None:
    m = corridor()
    h = HeuristicTable(m, guidance.uniform(m, 1.0), rotations=True)
    assert h.all_goals and h.num_states == 16
    row = h.lookup(3)
    assert row[4 * 0 + E] == 3  # three forwards
    assert row[4 * 0 + W] == 5  # two rotations, three forwards
    assert row[4 * 0 + N] == 4  # one rotation, three forwards
    np.testing.assert_array_equal(row[12:16], 0)
    assert not row.flags.writeable

    h_rows = h.rows(np.array([3, 0, 3]))

    table, row_of_agent = h_rows.costs(), h_rows.row
    assert table.dtype == np.float32 and table.flags.c_contiguous and table.shape == (4, 16)
    assert row_of_agent.dtype == np.int64
    np.testing.assert_array_equal(row_of_agent, [3, 0, 3])


@pytest.mark.parametrize("rotations", [True, False])
def test_all_goals_matches_reference(rotations: bool) -> None:
    m = Map.from_text(RANDOM)
    w = random_costs(m)
    h = HeuristicTable(m, w, rotations=rotations)
    assert h.all_goals
    for g in range(m.num_vertices):
        np.testing.assert_allclose(h.lookup(g), reference(m, w, rotations, g), rtol=1e-6)


@pytest.mark.parametrize("rotations", [True, False])
def test_on_demand_equals_all_goals(rotations: bool) -> None:
    m = Map.from_text(RANDOM)
    w = random_costs(m, seed=1)
    full = HeuristicTable(m, w, rotations=rotations)
    # Room for 3 rows only: every call that asks for more must grow, others must evict.
    small = HeuristicTable(m, w, rotations=rotations, budget_bytes=3 * full.num_states * 4)
    assert full.all_goals and not small.all_goals
    rng = np.random.default_rng(2)
    most = 0
    for size in [2, 3, 5, 1, 3, 8, 2, 2]:
        goals = rng.integers(0, m.num_vertices, size=size)
        most = max(most, np.unique(goals).size)
        h_rows = small.rows(goals)
        table, row_of_agent = h_rows.costs(), h_rows.row
        assert table.dtype == np.float32 and table.flags.c_contiguous
        assert row_of_agent.dtype == np.int64
        h_rows = full.rows(goals)
        full_table, full_rows = h_rows.costs(), h_rows.row
        np.testing.assert_array_equal(full_rows, goals)
        np.testing.assert_array_equal(table[row_of_agent], full_table[goals])
    # Past the budget it grew to room for a whole call (8 goals), no further.
    assert most <= small.capacity <= 8 and most > 3
    assert small.computed_goals > 0 and small.build_seconds > 0
    # A stale-proof copy from lookup survives later evictions.
    kept = small.lookup(0)
    small.rows(np.arange(1, m.num_vertices))
    np.testing.assert_array_equal(kept, full.lookup(0))


def test_on_demand_keeps_recent_goals() -> None:
    m = Map.from_text(RANDOM)
    h = HeuristicTable(m, guidance.uniform(m), rotations=True, budget_bytes=1)
    h.rows(np.array([1, 2]))
    done = h.computed_goals
    h.rows(np.array([2, 1, 1]))
    assert h.computed_goals == done  # both resident, nothing recomputed


def test_cache_round_trip(tmp_path) -> None:
    m = Map.from_text(RANDOM)
    w = random_costs(m)
    first = HeuristicTable(m, w, rotations=True, cache_dir=tmp_path)
    files = list(tmp_path.glob("*.npy"))
    assert len(files) == 1 and not first.from_cache
    assert m.digest() in files[0].name and guidance.cost_digest(w) in files[0].name
    second = HeuristicTable(m, w, rotations=True, cache_dir=tmp_path)
    assert second.from_cache and second.build_seconds == 0
    np.testing.assert_array_equal(
        second.rows(np.arange(3)).costs(), first.rows(np.arange(3)).costs()
    )
    # Another cost array, model or unit flag is another file.
    HeuristicTable(m, w, rotations=False, cache_dir=tmp_path)
    HeuristicTable(m, w, rotations=True, cache_dir=tmp_path, unit_cost=True)
    HeuristicTable(m, random_costs(m, seed=5), rotations=True, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("*.npy"))) == 4
    assert not list(tmp_path.glob("*.tmp"))
    # A damaged cache file is recomputed, not trusted.
    files[0].write_bytes(b"garbage")
    third = HeuristicTable(m, w, rotations=True, cache_dir=tmp_path)
    assert not third.from_cache
    np.testing.assert_array_equal(third.lookup(4), first.lookup(4))


@pytest.mark.parametrize("rotations", [True, False])
def test_unit_cost_ignores_w(rotations: bool) -> None:
    m = Map.from_text(RANDOM)
    ones = HeuristicTable(m, guidance.uniform(m, 1.0), rotations=rotations)
    unit = HeuristicTable(m, random_costs(m), rotations=rotations, unit_cost=True)
    no_w = HeuristicTable(m, None, rotations=rotations, unit_cost=True)
    goals = np.arange(m.num_vertices)
    np.testing.assert_array_equal(unit.rows(goals).costs(), ones.rows(goals).costs())
    np.testing.assert_array_equal(no_w.rows(goals).costs(), ones.rows(goals).costs())
    with pytest.raises(GuidanceError):
        HeuristicTable(m, None, rotations=rotations)


def test_vertex_graph_corridor_with_expert_costs() -> None:
    m = corridor()
    h = HeuristicTable(m, guidance.expert(m), rotations=False)
    assert h.num_states == 4
    assert h.lookup(3)[0] == 9  # three moves along the preferred direction E
    assert h.lookup(0)[3] == 21  # three moves against it
    assert h.lookup(2)[2] == 0


def test_bad_goals_and_bad_costs() -> None:
    m = corridor()
    h = HeuristicTable(m, guidance.uniform(m), rotations=True)
    with pytest.raises(IndexError):
        h.rows(np.array([4]))
    with pytest.raises(ValueError):
        h.rows(np.array([0.5]))
    with pytest.raises(GuidanceError, match="expected shape"):
        HeuristicTable(m, np.ones((3, 5)), rotations=True)


# The bucket search against scipy, and new costs ---------------------------------------


def scipy_rows(m: Map, w: np.ndarray | None, rotations: bool, unit_cost: bool = False):
    """Every goal's row by scipy's Dijkstra on the module's reversed graphs (float32)."""
    from scipy.sparse.csgraph import dijkstra

    if rotations:
        graph = guidance.reversed_state_graph(m, w, unit_cost)
        return np.stack([
            dijkstra(graph, directed=True, indices=4 * g + np.arange(4), min_only=True)
            for g in range(m.num_vertices)
        ]).astype(np.float32)  # fmt: skip
    graph = guidance.reversed_vertex_graph(m, w, unit_cost)
    return dijkstra(graph, directed=True, indices=np.arange(m.num_vertices)).astype(np.float32)


@pytest.mark.parametrize("rotations", [True, False])
@pytest.mark.parametrize("costs", ["random", "expert", "unit", "uniform"])
def test_search_gives_scipys_rows_exactly(rotations: bool, costs: str) -> None:
    m = Map.from_text(RANDOM)
    w = {"expert": guidance.expert(m), "uniform": guidance.uniform(m)}.get(costs)
    w = random_costs(m, seed=3) if w is None else w
    unit = costs == "unit"
    h = HeuristicTable(m, w, rotations=rotations, unit_cost=unit)
    # One cost on every edge: breadth-first edge counts, held as uint16.
    assert h.dtype == (np.uint16 if costs in ("unit", "uniform") else np.float32)
    goals = np.arange(m.num_vertices)
    np.testing.assert_array_equal(h.rows(goals).costs(), scipy_rows(m, w, rotations, unit))
    states = np.array([[0, 5], [3, 1]])
    rows = h.rows(np.array([2, 7]))
    want = scipy_rows(m, w, rotations, unit)[[[2], [7]], states]
    np.testing.assert_array_equal(rows.at(states), want)
    assert rows.at(states).dtype == np.float32


@pytest.mark.parametrize("rotations", [True, False])
def test_bucket_search_with_congestion_costs(rotations: bool) -> None:
    # Costs as online guidance makes them: the uniform 5.5 plus 10 x a waiting fraction.
    m = load_map("random:16x16,0.2,seed=1")
    rng = np.random.default_rng(9)
    w = guidance.uniform(m)
    w[:, :4] += 10 * rng.random((m.num_vertices, 4)) * (rng.random((m.num_vertices, 4)) < 0.3)
    h = HeuristicTable(m, w, rotations=rotations)
    np.testing.assert_array_equal(h.rows(np.arange(m.num_vertices)).costs(),
                                  scipy_rows(m, w, rotations))  # fmt: skip


@pytest.mark.parametrize("rotations", [True, False])
def test_very_uneven_costs_take_scipys_heap(rotations: bool, monkeypatch) -> None:
    m = Map.from_text(RANDOM)
    w = random_costs(m, seed=4)
    v = int(np.flatnonzero(m.nbr[:, E] >= 0)[0])
    w[v, E] = 1e-3  # largest / least cost beyond the bucket ring's size
    monkeypatch.setattr(guidance, "_bucket_rows", None)  # would fail if called
    h = HeuristicTable(m, w, rotations=rotations)
    np.testing.assert_array_equal(h.rows(np.arange(m.num_vertices)).costs(),
                                  scipy_rows(m, w, rotations))  # fmt: skip


def test_uniform_rows_on_demand() -> None:
    m = corridor()
    w = guidance.uniform(m)
    full = HeuristicTable(m, w, rotations=True)
    small = HeuristicTable(m, w, rotations=True, budget_bytes=1)
    assert not small.all_goals and small.dtype == np.uint16
    rows = small.rows(np.array([0, 3, 0]))
    want = full.rows(np.array([0, 3, 0])).costs()[[0, 3, 0]]
    np.testing.assert_array_equal(rows.costs()[rows.row], want)
    assert rows.at(np.array([4 * 1 + W, 4 * 0 + E, 0])).tolist() == [5.5, 16.5, 0.0]
    assert small.lookup(3).dtype == np.float32 and small.lookup(3)[4 * 0 + E] == 16.5
    # Maps keep one connected part, so no state is unreachable; the code still reads inf.
    assert guidance._levels(5.5)[guidance.UNREACHED] == np.inf


def test_uniform_table_turns_to_float32_for_costs_that_differ() -> None:
    m = Map.from_text(RANDOM)
    w0, w1 = guidance.uniform(m), random_costs(m, seed=6)
    for h in (HeuristicTable(m, w0, rotations=True), HeuristicTable(m, w0, True, budget_bytes=1)):
        goals = np.array([2, 5])
        before = h.rows(goals).costs()[h.rows(goals).row].copy()
        h.set_costs(w0 * 1.0)  # the same single cost: still edge counts
        assert h.dtype == np.uint16
        h.set_costs(w1)
        assert h.dtype == np.float32
        rows = h.rows(goals)
        np.testing.assert_array_equal(rows.costs()[rows.row], before)  # stale, as held
        h.refresh(goals)
        fresh = HeuristicTable(m, w1, rotations=True)
        np.testing.assert_array_equal(h.rows(goals).costs()[h.rows(goals).row],
                                      fresh.rows(goals).costs()[goals])  # fmt: skip


def test_counts_too_long_for_uint16_fall_back_to_float32() -> None:
    # A one-cell-wide serpentine of 128 rows of 512 cells: its two ends are 65,662 moves
    # apart (128 x 511 along the rows, 2 through each of 127 gaps), beyond uint16 counts.
    lines = []
    for r in range(255):
        if r % 2 == 0:
            lines.append("." * 512)
        else:
            gap = 511 if r % 4 == 1 else 0
            lines.append("".join("." if c == gap else "@" for c in range(512)))
    m = Map.from_text("\n".join(lines))
    start, middle, end = (int(m.index[r, c]) for r, c in ((0, 0), (128, 256), (254, 0)))
    h = HeuristicTable(m, None, rotations=False, unit_cost=True, budget_bytes=1)
    near = h.lookup(middle)  # every count from the middle fits
    assert h.dtype == np.uint16
    far = h.lookup(start)
    assert h.dtype == np.float32 and far[end] == 128 * 511 + 127 * 2
    np.testing.assert_array_equal(h.lookup(middle), near)  # rows held are converted


def test_new_costs_go_stale_until_refreshed() -> None:
    m = Map.from_text(RANDOM)
    w0, w1 = random_costs(m, seed=5), random_costs(m, seed=6)
    h = HeuristicTable(m, w0, rotations=True)
    before = h.rows(np.arange(m.num_vertices)).costs().copy()
    h.set_costs(w1)
    assert h.costs_version == 1
    fresh = HeuristicTable(m, w1, rotations=True)
    np.testing.assert_array_equal(h.lookup(2), before[2])  # stale rows are served as held
    assert h.refresh(np.array([2, 7, 2])) == 2
    assert h.refresh(np.array([7, 2])) == 0  # refreshed already
    np.testing.assert_array_equal(h.lookup(2), fresh.lookup(2))
    np.testing.assert_array_equal(h.lookup(7), fresh.lookup(7))
    np.testing.assert_array_equal(h.lookup(3), before[3])
    assert not np.array_equal(fresh.lookup(3), before[3])
    with pytest.raises(GuidanceError, match="expected shape"):
        h.set_costs(np.ones((2, 5)))
    with pytest.raises(GuidanceError, match="unit-cost"):
        HeuristicTable(m, None, rotations=True, unit_cost=True).set_costs(w1)


def test_lazy_table_computes_rows_when_first_asked(tmp_path) -> None:
    m = Map.from_text(RANDOM)
    w0, w1 = random_costs(m, seed=5), random_costs(m, seed=6)
    full0, full1 = HeuristicTable(m, w0, rotations=True), HeuristicTable(m, w1, rotations=True)
    h = HeuristicTable(m, w0, rotations=True, lazy=True)
    assert h.all_goals and h.computed_goals == 0
    h_rows = h.rows(np.array([3, 5, 3]))
    table, row = h_rows.costs(), h_rows.row
    assert h.computed_goals == 2
    np.testing.assert_array_equal(table[row], full0.rows(np.array([3, 5, 3])).costs()[[3, 5, 3]])
    np.testing.assert_array_equal(h.lookup(6), full0.lookup(6))
    h.set_costs(w1)
    assert h.refresh(np.array([3, 9])) == 2  # 3 is stale, 9 not computed yet
    np.testing.assert_array_equal(h.lookup(9), full1.lookup(9))
    np.testing.assert_array_equal(h.lookup(3), full1.lookup(3))
    np.testing.assert_array_equal(h.lookup(5), full0.lookup(5))  # stale until refreshed
    np.testing.assert_array_equal(h.lookup(1), full1.lookup(1))  # new: the new costs
    assert h.computed_goals == 6
    with pytest.raises(ValueError, match="never cached"):
        HeuristicTable(m, w0, rotations=True, lazy=True, cache_dir=tmp_path)


def _open_map(side: int = 24) -> Map:
    # Open enough that a row searched as far as an agent near its goal needs is part of it.
    rng = np.random.default_rng(3)
    return Map.from_text("\n".join(
        "".join("@" if rng.random() < 0.15 else "." for _ in range(side)) for _ in range(side)
    ))  # fmt: skip


@pytest.mark.parametrize("rotations", [True, False])
def test_rows_searched_as_far_as_their_agents_need_read_as_whole_rows(rotations) -> None:
    m = _open_map()
    w = random_costs(m, seed=9)
    whole = HeuristicTable(m, w, rotations)
    h = HeuristicTable(m, w, rotations, lazy=True)
    per = 4 if rotations else 1
    goals = np.array([5, 5, 40, 300])
    # Agents next to their goal, except the second one of goal 5, across the map.
    states = per * np.array([6, m.num_vertices - 1, 41, 301])
    assert h.refresh(goals, states) == 3
    raw = h.rows(goals).table  # underneath: the rows as searched
    full = whole.rows(np.arange(m.num_vertices)).costs()
    for g, s in zip(goals, states, strict=True):
        searched = np.isfinite(raw[g])
        assert searched[s] and raw[g][s] == full[g][s]  # each agent's state is final
        np.testing.assert_array_equal(raw[g][searched], full[g][searched])
        # The search stops beyond the farthest agent: what it leaves is farther still.
        left = ~searched & np.isfinite(full[g])
        assert not left.any() or full[g][left].min() > full[g][states[goals == g]].max()
    assert not np.isfinite(raw[40]).all() and not np.isfinite(raw[300]).all()
    assert np.isfinite(raw[5][np.isfinite(full[5])]).all()  # its far agent needs it all
    # Any read sees the whole row: a read beyond finishes the row first.
    rows = h.rows(goals)
    assert h.finished_goals == 0
    np.testing.assert_array_equal(rows.at(states), full[goals, states])
    assert h.finished_goals == 0  # the agents' own states lie inside
    everywhere = np.tile(np.arange(whole.num_states), (goals.size, 1))
    np.testing.assert_array_equal(rows.at(everywhere), full[goals])
    assert h.finished_goals == 2 and h.computed_goals == 5
    h.refresh(np.array([7]), np.array([per * 8]))
    np.testing.assert_array_equal(h.lookup(7), full[7])
    h.refresh(np.array([9]), np.array([per * 10]))
    np.testing.assert_array_equal(h.rows(np.array([9])).costs()[9], full[9])
    with pytest.raises(IndexError, match="state out of range"):
        h.refresh(np.array([11]), np.array([whole.num_states]))


def test_rows_searched_in_chunks_under_a_progress_bar_are_the_same() -> None:
    m = _open_map(side=30)
    w = random_costs(m, seed=9)
    goals = np.arange(m.num_vertices)
    assert goals.size >= guidance.PROGRESS_ROWS  # the bar's chunks, agents split across
    states = 4 * np.roll(goals, 1)
    plain, shown = HeuristicTable(m, w, True, lazy=True), HeuristicTable(m, w, True, lazy=True)
    shown.show_progress = True
    plain.show_progress = False
    plain.refresh(goals, states)
    shown.refresh(goals, states)
    np.testing.assert_array_equal(shown.rows(goals).table, plain.rows(goals).table)
    assert not np.isfinite(plain.rows(goals).table).all()


def test_rows_searched_part_of_the_way_do_not_outlive_their_costs() -> None:
    m = _open_map()
    w0, w1 = random_costs(m, seed=9), random_costs(m, seed=10)
    h = HeuristicTable(m, w0, rotations=True, lazy=True)
    h.refresh(np.array([40, 300]), np.array([4 * 41, 4 * 300]))
    h.lookup(300)  # finished: a whole row, served stale after new costs
    h.set_costs(w1)
    np.testing.assert_array_equal(h.lookup(300), HeuristicTable(m, w0, True).lookup(300))
    # The part row cannot be finished for the costs it was searched for: it is dropped,
    # and computed for the new costs when next asked for.
    new = HeuristicTable(m, w1, True)
    np.testing.assert_array_equal(h.lookup(40), new.lookup(40))
    # Rows handed out before a refresh leaves a row part of the way still read it whole.
    held = h.rows(np.array([300]))  # stale still: the finished row of w0
    h.refresh(np.array([300]), np.array([4 * 301]))
    assert not np.isfinite(held.table[300]).all()
    np.testing.assert_array_equal(held.at(np.arange(4 * m.num_vertices)[None, :])[0],
                                  new.lookup(300))  # fmt: skip


def test_a_row_whose_agent_cannot_reach_it_is_searched_whole() -> None:
    # The search itself, on a chain 3 -> 2 -> 1 -> 0 and a state 4 that reaches nothing
    # (maps keep one component, so this is the kernel's own case): a row for state 4 runs
    # out and is whole; the next row, for state 1, stops after it, not marked by the first.
    pred = np.array([[1], [2], [3], [-1], [-1]], dtype=np.int32)
    cost = np.ones((5, 1))
    out = np.zeros((2, 5), dtype=np.float32)
    partial = np.zeros(2, dtype=bool)
    guidance._bucket_rows(pred, cost, np.zeros(0), 1 - 1e-9, 3, np.array([0, 0]), out,
                          np.array([0, 1]), np.array([4, 1], dtype=np.int32),
                          np.array([0, 1, 2]), 0.0, partial)  # fmt: skip
    np.testing.assert_array_equal(out, [[0, 1, 2, 3, np.inf], [0, 1, np.inf, np.inf, np.inf]])
    assert partial.tolist() == [False, True]


def test_on_demand_new_costs() -> None:
    m = Map.from_text(RANDOM)
    w0, w1 = random_costs(m, seed=7), random_costs(m, seed=8)
    full0, full1 = HeuristicTable(m, w0, rotations=True), HeuristicTable(m, w1, rotations=True)
    h = HeuristicTable(m, w0, rotations=True, budget_bytes=3 * full0.num_states * 4)
    assert not h.all_goals
    h.rows(np.array([1, 4]))
    h.set_costs(w1)
    h_rows = h.rows(np.array([1, 5]))  # 1 is held (stale), 5 is computed for w1
    table, row = h_rows.costs(), h_rows.row
    np.testing.assert_array_equal(table[row[0]], full0.lookup(1))
    np.testing.assert_array_equal(table[row[1]], full1.lookup(5))
    assert h.refresh(np.array([1, 4, 5, 9])) == 2  # 1 and 4 held and stale; 9 not held
    h_rows = h.rows(np.array([1, 4, 9]))
    table, row = h_rows.costs(), h_rows.row
    for i, g in enumerate([1, 4, 9]):
        np.testing.assert_array_equal(table[row[i]], full1.lookup(g))


def test_a_long_computation_draws_a_progress_bar_and_gives_the_same_rows(capsys):
    m = load_map("warehouse_small")
    w = guidance.uniform(m)
    quiet = HeuristicTable(m, w, rotations=True, budget_bytes=10**6)
    shown = HeuristicTable(m, w, rotations=True, budget_bytes=10**6)
    shown.show_progress = True
    goals = np.arange(600)  # above PROGRESS_ROWS: computed in chunks under a bar
    h_rows = shown.rows(goals)
    table, row = h_rows.costs(), h_rows.row
    rows = table[row].copy()
    assert "heuristic rows" in capsys.readouterr().err
    h_rows = quiet.rows(goals)
    table, row = h_rows.costs(), h_rows.row
    assert np.array_equal(rows, table[row])
    assert "heuristic rows" not in capsys.readouterr().err
