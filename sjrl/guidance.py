"""Guidance graphs (edge costs) and backward-Dijkstra heuristic tables.

A guidance graph is an array ``w[V, 5]`` (float64) of edge costs: ``w[v, d]`` for leaving
vertex v towards E, S, W, N (``d = 0..3``) and ``w[v, 4]`` for waiting or rotating in
place. Edges that leave the map (``nbr[v, d] == -1``) hold ``np.inf`` so that misuse shows.

A :class:`HeuristicTable` holds ``h[g][s]``, the least cost from state s to any state at
goal vertex g. With rotations the states are ``s = 4*v + o`` and the forward
edges are ``FW`` from ``(v, o)`` to ``(nbr[v, o], o)`` at ``w[v, o]`` and ``CR`` / ``CCR``
to ``(v, o +- 1)`` at ``w[v, 4]``; without rotations the states are the vertices and a
move from v to ``nbr[v, d]`` costs ``w[v, d]``. Tables are found by Dijkstra on the
reversed graph (a compiled bucket queue; scipy.sparse.csgraph where the costs are too
uneven for buckets), all goals at once where they fit a memory budget, else per goal on
demand behind an LRU slot buffer. Where every edge costs the same (uniform guidance, unit
costs) a compiled breadth-first search counts each state's edges to the goal instead, and
the table keeps the counts as uint16: half the memory of float32 and about three times
faster to compute. Planners read either kind through :class:`CostRows`, as float32 costs.
A table can take new costs (online guidance): its rows then go stale until refreshed; a
lazy table computes each goal's row when first asked, and a refresh given the agents'
states searches each row only as far as they need, finishing it when a read goes beyond.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from numba import njit
from scipy.sparse.csgraph import dijkstra

from sjrl.errors import GuidanceError
from sjrl.grid import Map

WAIT = 4
"""Column of ``w`` that holds the wait / rotate cost."""

UNIFORM_COST = 5.5
"""Default cost of every edge (the seed paper's initial mean)."""

EXPERT_WITH, EXPERT_AGAINST, EXPERT_WAIT = 3.0, 7.0, 5.5
"""Expert prior: cost along an aisle's preferred direction, against it, and of waiting."""

DIRECTION_NAMES = ("E", "S", "W", "N", "wait")

DEFAULT_BUDGET_BYTES = 512 * 2**20

MIN_SLOTS = 16
"""Smallest slot buffer of an on-demand table (when the budget allows it)."""

# A call that computes this many rows draws a progress bar (on a terminal), in chunks.
PROGRESS_ROWS = 512
PROGRESS_CHUNK = 64

# Float64 scratch that one batched vertex-graph Dijkstra call may allocate.
_SCRATCH_BYTES = 32 * 2**20

UNREACHED = np.iinfo(np.uint16).max
"""A uint16 table's entry for a state that cannot reach the goal (read as inf)."""

# How far beyond its agents' states a row searched for them goes (refresh), in edges of
# the mean cost: the reads of the next timesteps, around the agents, mostly stay inside.
REACH_EDGES = 6

# Most buckets of the bucket-queue Dijkstra: it needs about (largest / smallest edge cost)
# of them, and scans every bucket up to the largest distance; costs more uneven than this
# go to scipy's heap instead.
_MAX_BUCKETS = 4096


# Guidance graphs ----------------------------------------------------------------------


def _valid_edges(map: Map) -> np.ndarray:
    """``[V, 5]`` bool: which entries of a guidance graph are real edges (waits always)."""
    return np.concatenate([map.nbr >= 0, np.ones((map.num_vertices, 1), dtype=bool)], axis=1)


def uniform(map: Map, cost: float = UNIFORM_COST) -> np.ndarray:
    """The guidance graph with the same cost on every edge and wait (invalid edges inf)."""
    cost = float(cost)
    if not (np.isfinite(cost) and cost > 0):
        raise GuidanceError(f"uniform guidance: cost must be a finite positive number, got {cost}")
    w = np.full((map.num_vertices, 5), cost, dtype=np.float64)
    w[~_valid_edges(map)] = np.inf
    return w


def expert(map: Map) -> np.ndarray:
    """The crisscross one-way aisle prior, derived from the map layout alone.

    Definition (so that it applies to any map, warehouse or sortation, generated or read
    from a file):

    - A row *has a horizontal edge* if two horizontally adjacent free cells lie in it.
      Those rows, counted from the top, prefer E, W, E, W, ... in turn; rows without a
      horizontal edge are skipped and do not break the alternation.
    - A column *has a vertical edge* if two vertically adjacent free cells lie in it.
      Those columns, counted from the left, prefer S, N, S, N, ... in turn.
    - A horizontal move costs 3 along its row's preferred direction and 7 against it; a
      vertical move costs 3 along its column's preferred direction and 7 against it.
      Waiting / rotating costs 5.5. Edges that leave the free cells are ``np.inf``.
    """
    rows, cols = map.cells[:, 0], map.cells[:, 1]
    # An E edge always has its W twin, so "has an E edge" finds the rows with horizontal
    # edges; the same holds for S / N and columns.
    row_rank = np.full(map.height, -1, dtype=np.int64)
    h_rows = np.unique(rows[map.nbr[:, 0] >= 0])
    row_rank[h_rows] = np.arange(h_rows.size)
    col_rank = np.full(map.width, -1, dtype=np.int64)
    v_cols = np.unique(cols[map.nbr[:, 1] >= 0])
    col_rank[v_cols] = np.arange(v_cols.size)

    # Vertices in a skipped row/column get rank -1; they have no such edges, so the
    # value chosen there is overwritten by inf below.
    east = row_rank[rows] % 2 == 0
    south = col_rank[cols] % 2 == 0
    w = np.empty((map.num_vertices, 5), dtype=np.float64)
    w[:, 0] = np.where(east, EXPERT_WITH, EXPERT_AGAINST)
    w[:, 2] = np.where(east, EXPERT_AGAINST, EXPERT_WITH)
    w[:, 1] = np.where(south, EXPERT_WITH, EXPERT_AGAINST)
    w[:, 3] = np.where(south, EXPERT_AGAINST, EXPERT_WITH)
    w[:, WAIT] = EXPERT_WAIT
    w[~_valid_edges(map)] = np.inf
    return w


def validate(w: np.ndarray, map: Map, source: str = "guidance graph") -> np.ndarray:
    """Check a guidance graph against a map and return a float64 copy.

    The array must have shape ``(V, 5)`` and hold finite positive costs on every real edge
    and wait; entries of edges that leave the map may hold anything and come back as inf.
    Raises :class:`GuidanceError` naming ``source`` and the first fault.
    """
    arr = np.asarray(w)
    V = map.num_vertices
    if arr.shape != (V, 5):
        raise GuidanceError(
            f"{source}: expected shape ({V}, 5) for map {map.name!r} ({V} vertices), "
            f"found {arr.shape}"
        )
    if arr.dtype.kind not in "iuf":
        raise GuidanceError(f"{source}: edge costs must be numbers, found dtype {arr.dtype}")
    arr = arr.astype(np.float64, copy=True)
    valid = _valid_edges(map)
    with np.errstate(invalid="ignore"):
        bad = valid & ~(np.isfinite(arr) & (arr > 0))
    if bad.any():
        v, d = (int(x) for x in np.argwhere(bad)[0])
        row, col = (int(x) for x in map.cells[v])
        raise GuidanceError(
            f"{source}: {int(bad.sum())} edge cost(s) are not finite positive numbers; "
            f"first: vertex {v} at ({row}, {col}) towards {DIRECTION_NAMES[d]} = {arr[v, d]}"
        )
    arr[~valid] = np.inf
    return arr


def load(path: str | Path, map: Map) -> np.ndarray:
    """Read a guidance graph from a ``.npy`` file and :func:`validate` it against ``map``."""
    path = Path(path)
    if not path.is_file():
        raise GuidanceError(f"{path}: guidance file not found")
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as err:
        raise GuidanceError(f"{path}: not a readable .npy array ({err})") from None
    if isinstance(arr, np.lib.npyio.NpzFile):
        arr.close()
        raise GuidanceError(f"{path}: is an .npz archive, expected a single .npy array")
    return validate(arr, map, source=str(path))


def save(path: str | Path, w: np.ndarray) -> None:
    """Write a guidance graph as ``.npy``, atomically (a reader never sees half a file)."""
    path = Path(path)
    _atomic_save(path, np.asarray(w, dtype=np.float64))


def resolve(spec: str, map: Map, base_dir: str | Path | None = None) -> np.ndarray:
    """A guidance graph from a scenario string: ``"uniform"``, ``"expert"`` or a .npy path.

    Relative paths are taken relative to ``base_dir`` (the scenario file's folder) when
    given, else to the working directory.
    """
    if spec == "uniform":
        return uniform(map)
    if spec == "expert":
        return expert(map)
    path = Path(spec)
    if path.suffix != ".npy":
        raise GuidanceError(
            f"unknown guidance {spec!r}: expected 'uniform', 'expert' or a path to a .npy file"
        )
    if base_dir is not None and not path.is_absolute():
        path = Path(base_dir) / path
    return load(path, map)


def cost_digest(w: np.ndarray) -> str:
    """A short content hash of a guidance graph (cache keys, run metadata)."""
    arr = np.ascontiguousarray(w, dtype=np.float64)
    h = hashlib.sha256(arr.tobytes())
    h.update(str(arr.shape).encode())
    return h.hexdigest()[:16]


# Search graphs ------------------------------------------------------------------------


def reversed_state_graph(map: Map, w: np.ndarray | None, unit_cost: bool = False) -> sp.csr_matrix:
    """The reversed rotation state graph as CSR ``[4V, 4V]`` (entry ``[t, s]`` = cost s->t).

    ``w`` must be validated already; it is ignored (and may be None) when ``unit_cost``.
    """
    V = map.num_vertices
    nbr = map.nbr.astype(np.int64)
    v = np.repeat(np.arange(V, dtype=np.int64), 4)
    o = np.tile(np.arange(4, dtype=np.int64), V)
    s = 4 * v + o
    ahead = nbr[v, o]
    ok = ahead >= 0
    if unit_cost:
        fw_cost = np.ones(int(ok.sum()))
        turn_cost = np.ones(s.size)
    else:
        assert w is not None
        fw_cost = w[v[ok], o[ok]]
        turn_cost = w[v, WAIT]
    src = np.concatenate([s[ok], s, s])
    dst = np.concatenate([4 * ahead[ok] + o[ok], 4 * v + (o + 1) % 4, 4 * v + (o + 3) % 4])
    cost = np.concatenate([fw_cost, turn_cost, turn_cost])
    # Every (src, dst) pair is distinct, so the COO -> CSR conversion sums nothing.
    return sp.csr_matrix((cost, (dst, src)), shape=(4 * V, 4 * V))


def reversed_vertex_graph(map: Map, w: np.ndarray | None, unit_cost: bool = False) -> sp.csr_matrix:
    """The reversed vertex graph (no rotations) as CSR ``[V, V]`` (entry ``[u, v]`` = v->u)."""
    V = map.num_vertices
    v, d = np.nonzero(map.nbr >= 0)
    u = map.nbr[v, d].astype(np.int64)
    if unit_cost:
        cost = np.ones(v.size)
    else:
        assert w is not None
        cost = w[v, d]
    return sp.csr_matrix((cost, (u, v)), shape=(V, V))


# Heuristic tables ---------------------------------------------------------------------


class CostRows:
    """The cost-to-go rows of some goals, as :meth:`HeuristicTable.rows` hands them out.

    ``at(states)`` reads ``h[goals[i]][states[i, ...]]`` for every goal i as float32 costs
    (inf where the goal cannot be reached), ``states`` of shape ``[G]`` or ``[G, ...]``.
    Underneath, ``table[row[i]]`` holds goal i's row: float32 costs, or (``levels`` given)
    uint16 edge counts that ``levels`` turns into costs. Where the table holds rows
    searched only part of the way (:meth:`HeuristicTable.refresh` with ``states``),
    ``finish`` completes the rows of the goals given, and a read that meets such a row's
    inf finishes it first: every read sees whole rows.
    """

    __slots__ = ("table", "row", "levels", "finish")

    def __init__(self, table: np.ndarray, row: np.ndarray, levels: np.ndarray | None,
                 finish=None) -> None:  # fmt: skip
        self.table, self.row, self.levels, self.finish = table, row, levels, finish

    def at(self, states: np.ndarray) -> np.ndarray:
        states = np.asarray(states)
        row = self.row.reshape(self.row.shape + (1,) * max(states.ndim - 1, 0))
        raw = self.table[row, states]
        if self.finish is not None and raw.size:
            beyond = np.isinf(raw).reshape(raw.shape[0], -1).any(axis=1)
            if beyond.any() and self.finish(self.row[beyond]):
                raw = self.table[row, states]
        return raw if self.levels is None else self.levels[raw]

    def costs(self) -> np.ndarray:
        """The whole ``table`` as float32 costs (a copy where it holds edge counts), the
        rows of these goals whole."""
        if self.finish is not None:
            self.finish(self.row)
        return self.table if self.levels is None else self.levels[self.table]


class HeuristicTable:
    """Cost-to-go tables ``h[g][s]`` for goal vertices g, as the planners use them.

    ``rotations`` picks the state graph (``S = 4V`` states ``s = 4*v + o``) or the vertex
    graph (``S = V``). ``unit_cost=True`` counts every action as 1, giving ``dist(s, g)``
    in timesteps regardless of ``w`` (``w`` may then be None). Rows are float32 costs, or
    uint16 edge counts where every edge costs the same (read through :class:`CostRows`).

    If the full ``[V, S]`` table fits ``budget_bytes`` every goal is computed at
    construction (and, with ``cache_dir``, saved to / loaded from a .npy named by map
    digest, cost digest, ``rotations`` and ``unit_cost``), or with ``lazy`` each goal's
    row when it is first asked for (never cached). Otherwise goals are computed on demand
    into a slot buffer with least-recently-used eviction.

    :meth:`set_costs` gives the table new edge costs (online guidance): the rows held
    go stale and are served as they are until :meth:`refresh` recomputes them; rows
    computed after it (first asked for) use the new costs at once. Tables are shared
    between seeds: a planner that changes costs builds its own. Given the agents'
    states, :meth:`refresh` searches a row only as far as they need (all-goals tables
    with costs that differ), and finishes it when a read goes beyond.

    Attributes: ``map``, ``rotations``, ``unit_cost``, ``num_states`` (S), ``dtype``
    (of the rows held: uint16 or float32),
    ``build_seconds`` (cumulative time spent computing tables, not loading them),
    ``computed_goals`` (cumulative number of goals computed, whole or in part),
    ``finished_goals`` (how many of them a read finished later), ``from_cache`` (the full
    table was read from ``cache_dir``), ``costs_version`` (how many times the costs were
    set since construction).
    """

    def __init__(
        self,
        map: Map,
        w: np.ndarray | None,
        rotations: bool,
        budget_bytes: int = DEFAULT_BUDGET_BYTES,
        cache_dir: str | Path | None = None,
        unit_cost: bool = False,
        lazy: bool = False,
    ) -> None:
        if lazy and cache_dir is not None:
            raise ValueError("HeuristicTable: a lazy table is never cached; give no cache_dir")
        self.map = map
        self.rotations = bool(rotations)
        self.unit_cost = bool(unit_cost)
        V = map.num_vertices
        self.num_states = 4 * V if self.rotations else V
        self.build_seconds = 0.0
        self.show_progress = sys.stderr.isatty()  # for long computations (_compute)
        self.computed_goals = 0
        self.finished_goals = 0
        self.from_cache = False
        self.costs_version = 0
        # The costs_version each goal's row was computed for (meaningful while it is held;
        # -1: a lazy table's row not computed yet).
        self._row_version = np.zeros(V, dtype=np.int64)
        self._unfilled = False  # a lazy table with rows not computed yet
        self._partial = np.zeros(V, dtype=bool)  # rows searched part of the way (refresh)

        if self.unit_cost:
            self._w = None
            cost_key = "unit"
        else:
            if w is None:
                raise GuidanceError("HeuristicTable: a guidance graph w is needed unless unit_cost")
            self._w = validate(w, map)
            cost_key = cost_digest(self._w)
        self._set_graph()
        # Rows hold edge counts (uint16) while every edge costs self._levels_cost; the
        # first costs that differ turn the table to float32 for good (set_costs).
        self._levels_cost = self._uniform_cost
        self._levels = None if self._levels_cost is None else _levels(self._levels_cost)

        row_bytes = self.num_states * self.dtype.itemsize
        self._all_goals = V * row_bytes <= budget_bytes
        if self._all_goals and lazy:
            self._table = np.empty((V, self.num_states), dtype=self.dtype)
            self._row_version[:] = -1
            self._unfilled = True
        elif self._all_goals:
            self._table = self._full_table(cache_dir, cost_key)
        else:
            self._budget_rows = int(budget_bytes // row_bytes)
            self._slot_of_goal = np.full(V, -1, dtype=np.int64)
            self._goal_of_slot = np.zeros(0, dtype=np.int64)
            self._last_used = np.zeros(0, dtype=np.int64)
            self._buffer = np.zeros((0, self.num_states), dtype=self.dtype)
            self._tick = 0
            self._grow(max(1, min(MIN_SLOTS, self._budget_rows)))

    # Public interface -------------------------------------------------------------------
    @property
    def all_goals(self) -> bool:
        """True when the whole ``[V, S]`` table is held (computed at construction, or as
        goals are first asked for in a lazy table)."""
        return self._all_goals

    @property
    def dtype(self) -> np.dtype:
        """The type of the rows held: uint16 edge counts or float32 costs."""
        return np.dtype(np.float32 if self._levels is None else np.uint16)

    @property
    def capacity(self) -> int:
        """How many goals' rows are held (V in all-goals mode)."""
        return self.map.num_vertices if self._all_goals else int(self._buffer.shape[0])

    @property
    def nbytes(self) -> int:
        """Bytes held by the table or slot buffer."""
        return int((self._table if self._all_goals else self._buffer).nbytes)

    def rows(self, goals: np.ndarray) -> CostRows:
        """The rows of the given goal vertices: ``rows(goals).at(states)`` is
        ``h[goals[i]][states[i]]`` (see :class:`CostRows`).

        Underneath, ``table`` is a C-contiguous ``[R, S]`` array of :attr:`dtype` and
        ``table[row[i]]`` (int64) holds ``h[goals[i]]``. In all-goals mode ``table`` is the
        full table (a lazy one holds only the rows asked for so far) and ``row`` equals
        ``goals``. In on-demand mode ``table`` is the slot buffer; it is only valid until
        the next call to :meth:`rows` or :meth:`lookup` (slots get reused, the buffer may
        be reallocated). Do not write into ``table``.
        """
        goals = self._check_goals(goals)
        if self._all_goals:
            if self._unfilled:
                self._fill(goals)
            # Float32 rows may be searched part of the way (refresh), now or later.
            finish = self._finish if self._levels is None else None
            return CostRows(self._table, goals, self._levels, finish)
        slots = self._make_resident(goals)  # may reallocate the buffer: read it after
        return CostRows(self._buffer, slots, self._levels)

    def lookup(self, goal: int) -> np.ndarray:
        """``h[goal]`` as a read-only float32 array of shape ``[S]`` that stays valid."""
        goals = self._check_goals(np.array([goal]))
        if self._all_goals:
            if self._unfilled:
                self._fill(goals)
            self._finish(goals)
            row = self._table[int(goals[0])]
        else:
            slot = int(self._make_resident(goals)[0])  # may replace the buffer: read it after
            row = self._buffer[slot].copy()
        row = row.view() if self._levels is None else self._levels[row]
        row.setflags(write=False)
        return row

    def set_costs(self, w: np.ndarray) -> None:
        """Take the guidance graph ``w`` as the new edge costs. Every row held goes stale
        (served as it is until :meth:`refresh`); rows computed from now on use ``w``."""
        if self.unit_cost:
            raise GuidanceError("HeuristicTable: a unit-cost table has no edge costs to set")
        self._w = validate(w, self.map)
        self._set_graph()
        if self._levels is not None and self._uniform_cost != self._levels_cost:
            self._hold_costs()
        self.costs_version += 1
        if self._partial.any():  # a part row cannot be finished for the old costs: drop it
            self._row_version[self._partial] = -1
            self._unfilled = True
            self._partial[:] = False

    def refresh(self, goals: np.ndarray, states: np.ndarray | None = None) -> int:
        """Recompute the stale rows among ``goals`` for the current costs, and compute a
        lazy table's rows not computed yet (goals not held in on-demand mode are left to
        :meth:`rows`, which computes them for the current costs). Returns how many rows
        were computed. Like :meth:`rows`, this invalidates an on-demand ``table`` handed
        out before.

        ``states`` (one per goal: the state of the agent that has it) lets an all-goals
        table with costs that differ search each row only until its agents' states are
        final and :data:`REACH_EDGES` edges of the mean cost beyond (about half the
        states of a row lie farther from the goal than its agent). The rest of the row is
        left to the first read that goes beyond (:class:`CostRows`), so every read sees
        the whole row."""
        goals = self._check_goals(goals)
        old = self._row_version[goals] < self.costs_version
        if not old.any():  # the common case, every timestep: keep it cheap
            return 0
        stale = goals[old]
        if not self._all_goals:
            stale = np.unique(stale)
            stale = stale[self._slot_of_goal[stale] >= 0]
            if stale.size:
                self._compute(stale, self._slot_of_goal[stale])
            return int(stale.size)
        if states is None:
            stale = np.unique(stale)
            self._compute(stale, stale)
        else:  # each goal's agents' states, grouped by goal
            order = np.argsort(stale, kind="stable")
            near = np.asarray(states, dtype=np.int32)[old][order]
            if near.min() < 0 or near.max() >= self.num_states:
                raise IndexError(f"state out of range [0, {self.num_states})")
            stale, first = np.unique(stale[order], return_index=True)
            self._compute(stale, stale, near, np.append(first, near.size))
        if self._unfilled:
            self._unfilled = bool((self._row_version < 0).any())
        return int(stale.size)

    def _finish(self, goals: np.ndarray) -> bool:
        """Search the rows among ``goals`` left part of the way to the end; returns
        whether there was any."""
        part = goals[self._partial[goals]]
        if not part.size:
            return False
        part = np.unique(part)
        self._compute(part, part)
        self.finished_goals += int(part.size)
        return True

    def _hold_costs(self) -> None:
        """Turn the rows held from edge counts into float32 costs, for good: the costs
        are no longer one value (new costs, or a search too long for uint16)."""
        held = self._table if self._all_goals else self._buffer
        costs = self._levels[held]  # a lazy table's rows not computed yet stay unread
        if self._all_goals:
            self._table = costs
        else:
            self._buffer = costs
        self._levels = self._levels_cost = None

    # All-goals mode ---------------------------------------------------------------------
    def _fill(self, goals: np.ndarray) -> None:
        """Compute a lazy table's rows of ``goals`` that are not computed yet."""
        missing = np.unique(goals[self._row_version[goals] < 0])
        if missing.size:
            self._compute(missing, missing)
            self._unfilled = bool((self._row_version < 0).any())

    def _full_table(self, cache_dir: str | Path | None, cost_key: str) -> np.ndarray:
        V, S = self.map.num_vertices, self.num_states
        path = None
        if cache_dir is not None:
            name = (
                f"heuristic_{self.map.digest()}_{cost_key}_"
                f"{'rot' if self.rotations else 'norot'}_{'unit' if self.unit_cost else 'w'}.npy"
            )
            path = Path(cache_dir) / name
            table = _try_load(path, (V, S), self.dtype)
            if table is not None:
                self.from_cache = True
                return table
        self._table = np.empty((V, S), dtype=self.dtype)
        goals = np.arange(V, dtype=np.int64)
        self._compute(goals, goals)
        table = self._table  # float32 if the search outgrew uint16 counts
        if path is not None:
            try:
                _atomic_save(path, table)
            except OSError as err:
                # A cache that cannot be written costs time later, not correctness now.
                warnings.warn(f"{path}: cannot write heuristic cache ({err})", stacklevel=3)
        return table

    # On-demand mode ---------------------------------------------------------------------
    def _make_resident(self, goals: np.ndarray) -> np.ndarray:
        """Ensure every goal has a slot holding its table; return the slot of each."""
        uniq = np.unique(goals)
        # 2x slack keeps recently used goals (e.g. alternating endpoints) across calls, but
        # never beyond the budget unless the call itself needs more rows than it allows.
        want = min(max(MIN_SLOTS, 2 * goals.size), max(1, self._budget_rows))
        if uniq.size > want:  # beyond the budget: room for every goal of calls this size
            want = goals.size
        if want > self._buffer.shape[0]:
            self._grow(want)

        self._tick += 1
        slots = self._slot_of_goal[uniq]
        self._last_used[slots[slots >= 0]] = self._tick
        missing = uniq[slots < 0]
        if missing.size:
            take = np.flatnonzero(self._goal_of_slot < 0)[: missing.size]
            if take.size < missing.size:
                # Evict the least recently used goals that this call does not ask for.
                held = np.flatnonzero((self._goal_of_slot >= 0) & (self._last_used < self._tick))
                order = held[np.argsort(self._last_used[held], kind="stable")]
                evict = order[: missing.size - take.size]
                self._slot_of_goal[self._goal_of_slot[evict]] = -1
                self._goal_of_slot[evict] = -1
                take = np.concatenate([take, evict])
            self._compute(missing, take)
            self._goal_of_slot[take] = missing
            self._slot_of_goal[missing] = take
            self._last_used[take] = self._tick
        return self._slot_of_goal[goals]

    def _grow(self, capacity: int) -> None:
        old = self._buffer.shape[0]
        buffer = np.empty((capacity, self.num_states), dtype=self.dtype)
        buffer[:old] = self._buffer
        self._buffer = buffer
        self._goal_of_slot = np.concatenate(
            [self._goal_of_slot, np.full(capacity - old, -1, dtype=np.int64)]
        )
        self._last_used = np.concatenate(
            [self._last_used, np.zeros(capacity - old, dtype=np.int64)]
        )

    # Search -----------------------------------------------------------------------------
    def _set_graph(self) -> None:
        """Set up the search for the current costs: each state's predecessors in the
        forward graph (the edges of the reversed graph) and the bucket width."""
        pred, cost, turn = _predecessors(self.map, self._w, self.rotations, self.unit_cost)
        self._pred, self._pred_cost, self._turn_cost = pred, cost, turn
        real = np.concatenate([cost[pred >= 0], turn])
        least, most = (float(real.min()), float(real.max())) if real.size else (1.0, 1.0)
        self._uniform_cost = least if least == most else None
        self._reach = REACH_EDGES * (float(real.mean()) if real.size else 1.0)
        # A bucket spans at most the least edge cost, a little less so that rounding
        # cannot let a state of the current bucket lower another of it (see _bucket_rows).
        self._width = least * (1 - 1e-9)
        ratio = most / self._width
        self._bucket_mask = -1
        if ratio + 2 <= _MAX_BUCKETS:
            self._bucket_mask = (1 << int(np.ceil(np.log2(ratio + 2)))) - 1
        self._graph = None  # scipy's CSR graph, built when the heap search needs it

    def _compute(self, goals: np.ndarray, at: np.ndarray, near: np.ndarray | None = None,
                 first: np.ndarray | None = None) -> None:  # fmt: skip
        """Fill row ``at[i]`` of the table or slot buffer with ``h[goals[i]]``, as far as
        the states ``near[first[i]:first[i + 1]]`` need if given (see :meth:`refresh`); a
        call of :data:`PROGRESS_ROWS` rows or more (a whole table, or the first timestep
        of thousands of agents, which can take half a minute) draws a progress bar when
        ``show_progress`` (stderr is a terminal)."""
        if near is None:
            near, first = np.zeros(0, dtype=np.int32), np.zeros(goals.size + 1, dtype=np.int64)
        if goals.size < PROGRESS_ROWS or not self.show_progress:
            self._compute_rows(goals, at, near, first)
            return
        from tqdm import tqdm

        with tqdm(total=goals.size, unit="row", desc="heuristic rows", file=sys.stderr,
                  leave=False) as bar:  # fmt: skip
            for a in range(0, goals.size, PROGRESS_CHUNK):
                b = min(a + PROGRESS_CHUNK, goals.size)
                self._compute_rows(goals[a:b], at[a:b], near[first[a] : first[b]],
                                   first[a : b + 1] - first[a])  # fmt: skip
                bar.update(b - a)

    def _compute_rows(self, goals: np.ndarray, at: np.ndarray, near: np.ndarray,
                      first: np.ndarray) -> None:  # fmt: skip
        """Fill row ``at[i]`` with ``h[goals[i]]`` by a search of the reversed graph (as
        far as ``near`` needs where the bucket search runs; all-goals tables only)."""
        start = time.perf_counter()
        held = self._table if self._all_goals else self._buffer
        if self._levels is not None and _bfs_rows(self._pred, self.rotations, goals, held, at):
            self._hold_costs()  # a search too long for uint16 counts: float32 from now on
            held = self._table if self._all_goals else self._buffer
        partial = np.zeros(goals.size, dtype=bool)
        if self._levels is None:  # costs that differ: Dijkstra
            if self._bucket_mask >= 0:
                _bucket_rows(self._pred, self._pred_cost, self._turn_cost, self._width,
                             self._bucket_mask, goals, held, at, near, first.astype(np.int64),
                             self._reach, partial)  # fmt: skip
            else:
                rows = np.empty((goals.size, self.num_states), dtype=np.float32)
                self._heap_rows(goals, rows)
                held[at] = rows
        if self._all_goals:
            self._partial[goals] = partial
        self._row_version[goals] = self.costs_version
        self.build_seconds += time.perf_counter() - start
        self.computed_goals += int(goals.size)

    def _heap_rows(self, goals: np.ndarray, out: np.ndarray) -> None:
        """scipy's Dijkstra, for costs too uneven for buckets."""
        if self._graph is None:
            build = reversed_state_graph if self.rotations else reversed_vertex_graph
            self._graph = build(self.map, self._w, self.unit_cost)
        if self.rotations:
            # One multi-source search per goal from its four states (min_only gives one
            # [S] row). Batching goals through virtual source nodes measured no faster
            # (warehouse_small, all goals: 0.55-0.79 s vs 0.59 s) and needs more scratch.
            offsets = np.arange(4, dtype=np.int64)
            for i, g in enumerate(goals):
                out[i] = dijkstra(
                    self._graph, directed=True, indices=4 * int(g) + offsets, min_only=True
                )
        else:
            # Single-source searches batch into one call; chunk to bound float64 scratch.
            chunk = max(1, _SCRATCH_BYTES // (8 * self.num_states))
            for a in range(0, goals.size, chunk):
                part = goals[a : a + chunk]
                out[a : a + part.size] = dijkstra(self._graph, directed=True, indices=part)

    def _check_goals(self, goals: np.ndarray) -> np.ndarray:
        arr = np.asarray(goals)
        if arr.ndim != 1 or (arr.size and arr.dtype.kind not in "iu"):
            raise ValueError(f"goals must be a 1-D integer array, got {arr.dtype} {arr.shape}")
        arr = arr.astype(np.int64, copy=True)
        V = self.map.num_vertices
        if arr.size and (arr.min() < 0 or arr.max() >= V):
            raise IndexError(f"goal vertex out of range [0, {V}): {arr.min()}..{arr.max()}")
        return arr


def _predecessors(
    map: Map, w: np.ndarray | None, rotations: bool, unit_cost: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The edges of the reversed graph, in the compact form the bucket search reads:
    ``pred[S, K]`` (int32, -1: none) and ``cost[S, K]``, the states with an edge into
    each state and its cost, and ``turn[V]``, the cost of a turn at each vertex.

    With rotations (the edges of :func:`reversed_state_graph`) K = 1, the state behind,
    and the turns into ``(v, o)`` come from ``(v, o +- 1)`` at ``turn[v]``; without (those
    of :func:`reversed_vertex_graph`) K = 4, the neighbours, and ``turn`` is empty. A
    small working set matters: a table refreshed online searches with cold caches."""
    V = map.num_vertices
    nbr = map.nbr.astype(np.int64)
    costs = np.ones((V, 5)) if unit_cost else w
    assert costs is not None
    if rotations:
        v = np.repeat(np.arange(V, dtype=np.int64), 4)
        o = np.tile(np.arange(4, dtype=np.int64), V)
        behind = nbr[v, (o + 2) % 4]  # FW from (behind, o) enters (v, o): grids are symmetric
        has = behind >= 0
        pred = np.where(has, 4 * behind + o, -1)[:, None]
        cost = np.where(has, costs[np.maximum(behind, 0), o], np.inf)[:, None]
        turn = costs[:, WAIT]
    else:
        pred = nbr  # u = nbr[v, d] enters v towards the opposite direction
        d = np.arange(4)
        cost = np.where(nbr >= 0, costs[np.maximum(nbr, 0), (d + 2) % 4], np.inf)
        turn = np.zeros(0)
    return (
        np.ascontiguousarray(pred, dtype=np.int32),
        np.ascontiguousarray(cost, dtype=np.float64),
        np.ascontiguousarray(turn, dtype=np.float64),
    )


def compile_search() -> None:
    """Compile the searches (or load them from numba's cache) now, so that the first
    table computed inside a timed run, such as online guidance's first update, is not
    billed for it."""
    one = np.zeros((1, 1), dtype=np.float32)
    pred, cost = np.full((1, 1), -1, dtype=np.int32), np.ones((1, 1))
    zero = np.zeros(1, dtype=np.int64)
    _bucket_rows(pred, cost, np.zeros(0), 1.0, 3, zero, one, zero, np.zeros(0, dtype=np.int32),
                 np.zeros(2, dtype=np.int64), 0.0, np.zeros(1, dtype=bool))  # fmt: skip
    four = np.full((4, 1), -1, dtype=np.int32)  # the four states of one vertex
    for rotations in (False, True):
        _bfs_rows(four, rotations, zero, np.zeros((1, 4), dtype=np.uint16), zero)


@njit(cache=True)
def _bucket_rows(pred, cost, turn, width, mask, goals, out, at, targets, first, margin,
                 partial):  # pragma: no cover  # fmt: skip
    """Dijkstra with a bucket queue (Dinitz): ``out[at[i]]`` = least costs to the states
    of goal vertex ``goals[i]`` (its four ``(v, o)`` with turns, else the vertex) from
    every state, over the edges of the reversed graph (see :func:`_predecessors`).

    Row i with targets (``targets[first[i]:first[i + 1]]``, states) is searched only until
    every target is final and the buckets reach ``margin`` beyond the farthest of them;
    the states not final then read inf, and ``partial[i]`` says whether any was left
    (a row without targets, or whose search ran out first, is whole).

    Bucket ``b`` holds states with tentative distance in ``[b, b + 1) * width``. With
    ``width`` below the least edge cost no state of the lowest bucket can lower another
    of it, so the one taken first is final whatever the order inside a bucket: every
    distance is the least over the edges of ``dist + cost`` in float64, the same value
    any Dijkstra finds. ``mask + 1`` buckets (a power of two, more than largest cost /
    width + 1) are reused in a ring, each a stack of entries; a state pushed again when
    its distance drops leaves an old entry behind, skipped when it is popped because the
    state's distance now lies in an earlier bucket (a state pushed twice into one bucket
    is scanned twice, the second time lowering nothing). Skipping by bucket instead of
    keeping a done flag per state measured 8-27% faster a row (BENCHMARKS.md, 13th section).
    """
    num, fan = pred.shape
    per_goal = 4 if turn.size else 1
    dist = np.empty(num)
    # A scan pushes at most fan entries plus two turns, and only the first scan of a
    # state pushes any: states of a bucket cannot lower each other.
    cap = num * (fan + (2 if turn.size else 0)) + per_goal
    state = np.empty(cap, dtype=np.int32)
    below = np.empty(cap, dtype=np.int32)  # the entry under it in its bucket, or -1
    top = np.full(mask + 1, -1, dtype=np.int32)
    inv = 1.0 / width
    target = np.zeros(num, dtype=np.bool_)
    for i in range(goals.size):
        dist[:] = np.inf
        left = 0  # targets not final yet
        for j in range(first[i], first[i + 1]):
            if not target[targets[j]]:
                target[targets[j]] = True
                left += 1
        last = np.iinfo(np.int64).max  # the last bucket to take, once the targets are final
        used = 0
        for source in range(per_goal * goals[i], per_goal * (goals[i] + 1)):
            dist[source] = 0.0
            state[used], below[used] = source, top[0]
            top[0] = used
            used += 1
        pending = used
        b = 0
        while pending > 0 and b <= last:
            # Take bucket b's whole stack: what its states push goes to later buckets.
            e = top[b & mask]
            top[b & mask] = -1
            while e >= 0:
                u = state[e]
                e = below[e]
                pending -= 1
                d = dist[u]
                if np.int64(d * inv) != b:  # an old entry: u was scanned in an earlier bucket
                    continue
                if target[u]:
                    target[u] = False
                    left -= 1
                    if left == 0:
                        last = np.int64((d + margin) * inv)
                for k in range(fan):
                    t = pred[u, k]
                    if t < 0:
                        continue
                    nd = d + cost[u, k]
                    if nd < dist[t]:
                        dist[t] = nd
                        q = np.int64(nd * inv) & mask
                        state[used], below[used] = t, top[q]
                        top[q] = used
                        used += 1
                        pending += 1
                if turn.size:  # from (v, o + 1) and (v, o + 3) into u = (v, o), at turn[v]
                    nd = d + turn[u >> 2]
                    q = np.int64(nd * inv) & mask
                    for t in ((u & ~3) | ((u + 1) & 3), (u & ~3) | ((u + 3) & 3)):
                        if nd < dist[t]:
                            dist[t] = nd
                            state[used], below[used] = t, top[q]
                            top[q] = used
                            used += 1
                            pending += 1
            b += 1
        row = out[at[i]]
        partial[i] = pending > 0
        if pending > 0:  # stopped early: the states of buckets from b on are not final
            top[:] = -1
            for s in range(num):
                row[s] = dist[s] if dist[s] * inv < b else np.inf
        else:
            for s in range(num):
                row[s] = dist[s]
        for j in range(first[i], first[i + 1]):  # unreachable targets are still marked
            target[targets[j]] = False


@njit(cache=True)
def _bfs_rows(pred, rotations, goals, out, at):  # pragma: no cover
    """Breadth-first search where every edge costs the same: ``out[at[i]]`` (uint16) =
    the number of edges from every state to the states of goal vertex ``goals[i]`` (its
    four ``(v, o)`` with ``rotations``, else the vertex), :data:`UNREACHED` where there is
    no path, over the edges of the reversed graph (see :func:`_predecessors`). Returns
    True, leaving the rows unfinished, if a count would reach :data:`UNREACHED`."""
    num, fan = pred.shape
    per_goal = 4 if rotations else 1
    queue = np.empty(num, dtype=np.int32)  # each state enters once, when first reached
    for i in range(goals.size):
        row = out[at[i]]
        row[:] = UNREACHED
        head = tail = 0
        for source in range(per_goal * goals[i], per_goal * (goals[i] + 1)):
            row[source] = 0
            queue[tail] = source
            tail += 1
        while head < tail:
            u = queue[head]
            head += 1
            level = row[u] + 1
            if level >= UNREACHED:
                return True
            for k in range(fan):
                t = pred[u, k]
                if t >= 0 and row[t] == UNREACHED:
                    row[t] = level
                    queue[tail] = t
                    tail += 1
            if rotations:  # from (v, o -+ 1) into u = (v, o)
                for t in ((u & ~3) | ((u + 1) & 3), (u & ~3) | ((u + 3) & 3)):
                    if row[t] == UNREACHED:
                        row[t] = level
                        queue[tail] = t
                        tail += 1
    return False


def _levels(cost: float) -> np.ndarray:
    """float32 ``[65536]``: the cost of each uint16 edge count (inf for UNREACHED)."""
    levels = (np.arange(UNREACHED + 1, dtype=np.float64) * cost).astype(np.float32)
    levels[UNREACHED] = np.inf
    return levels


def _try_load(path: Path, shape: tuple[int, int], dtype: np.dtype) -> np.ndarray | None:
    """A cached table, or None if absent or unusable (then it is recomputed and replaced)."""
    if not path.is_file():
        return None
    try:
        table = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError):
        return None
    if not isinstance(table, np.ndarray) or table.shape != shape or table.dtype != dtype:
        return None
    return np.ascontiguousarray(table)


def _atomic_save(path: Path, array: np.ndarray) -> None:
    """np.save to a temporary file beside ``path``, then rename it into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.save(f, array)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
