"""The Action Dependency Graph (Hoenig et al. 2019), built incrementally in lifelong runs.

One node per non-wait action of a committed plan: a *move* (the vertex changes) or a
*rotation* (only the orientation changes). Waits get no node, so they cost no physical
time. Two kinds of dependencies:

- type 1: each agent's nodes in plan order (an agent finishes one action before the next);
- type 2: a node that enters vertex u depends on the node by which the previous occupant
  of u (another agent) left it. Within one timestep leaves are processed before entries,
  so a following move at the same timestep (legal under ``standard`` and ``rotation``)
  depends on its leader's move, which must finish first.

Under these edges a robot "holds" the vertices of its current move from its start until
its finish (and its own vertex otherwise), and no two robots ever hold one vertex at once;
every vertex is entered in the planned order.

Rotation cycles. ``standard`` and ``rotation`` also allow k >= 3 agents to advance around
a cycle at one timestep, each entering the vertex the next one leaves. Type-2 edges would
make such a cycle wait on itself for ever, so the ADG drops the edges inside the cycle and
puts its nodes into one *group*: a group node is ready only when every member can start,
members are meant to start together (a synchronised carousel move), and no member's next
action starts before the whole group has finished. During a group move each vertex of
the cycle is held by two robots of the group (the one leaving, the one entering); that is
the only exception to the holding rule, and physically the riskiest moment of such plans.
Swaps (2-cycles) are illegal in every model and rejected.

Execution state lives next to the graph: nodes are started and finished by the executor;
``ready``/``ready_mask`` say which agents may start their next node. All node fields are
growing numpy arrays (``num_nodes`` long), so a 256-agent, 512-step plan builds in
milliseconds.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit

MOVE, ROTATE = 0, 1
KIND_NAMES = ("move", "rotate")
# At this many nodes an executor drops the finished ones (ADG.compact): a lifelong run
# would otherwise keep every action it ever planned.
COMPACT_NODES = 1 << 16
_INITIAL_CAPACITY = 1024


def _field(name: str) -> property:
    """A read-only view of the first ``num_nodes`` entries of one node field (made once per
    ``add_timestep``: the executors read node fields at every event)."""

    def get(self: ADG) -> np.ndarray:
        view = self._views.get(name)
        if view is None:
            view = getattr(self, "_" + name)[: self._n].view()
            view.flags.writeable = False
            self._views[name] = view
        return view

    return property(get, doc=f"[num_nodes] node field {name!r} (read-only view)")


class ADGDeadlock(RuntimeError):
    """No robot executes, none may start, but some nodes are unfinished.

    ``waits[agent]`` lists ``(other_agent, node)`` pairs the agent's next node waits for.
    """

    def __init__(self, message: str, waits: dict[int, list[tuple[int, int]]]) -> None:
        super().__init__(message)
        self.waits = waits


class ADG:
    """An incrementally built Action Dependency Graph with its execution state.

    Args:
        num_agents: N.
        start_vertices: [N] vertex of each agent at timestep ``t0``.
        t0: the first timestep that :meth:`add_timestep` will be called with.
        cells: optional [V, 2] (row, col) per vertex (``Map.cells``), only to name cells
            in error messages.

    Node fields (read-only views, ``num_nodes`` long, stale after the next
    :meth:`add_timestep`): ``agent``, ``timestep`` (the plan step t of the action from t to
    t+1), ``kind`` (MOVE or ROTATE), ``from_vertex``, ``to_vertex`` (equal for rotations),
    ``o_after`` (orientation after the action; always 0 for vertex models), ``goal``
    (the action brings its agent onto its goal), ``pred1`` (type-1 predecessor or -1),
    ``pred2`` (type-2 predecessor or -1; at most one per node, see ``add_timestep``),
    ``group`` (rotation-cycle group or -1), ``started``, ``finished``.
    """

    def __init__(
        self,
        num_agents: int,
        start_vertices: Sequence[int] | np.ndarray,
        t0: int = 0,
        cells: np.ndarray | None = None,
    ) -> None:
        start = np.asarray(start_vertices, dtype=np.int64)
        if num_agents < 1 or start.shape != (num_agents,):
            raise ValueError(
                f"ADG: start_vertices must have shape ({num_agents},), got {start.shape}"
            )
        if np.unique(start).size != num_agents:
            raise ValueError("ADG: two agents start on the same vertex")
        self.num_agents = num_agents
        self.cells = None if cells is None else np.asarray(cells)
        self.horizon = int(t0)  # the next timestep to commit; the plan is known up to here
        self._pos = start.copy()
        self._ori: np.ndarray | None = None
        self._n = 0
        self._views: dict[str, np.ndarray] = {}
        self._alloc(_INITIAL_CAPACITY)
        self._head = np.full(num_agents, -1, np.int64)  # first unfinished node per agent
        self._heads = self._head.view()
        self._heads.flags.writeable = False
        self._tail = np.full(num_agents, -1, np.int64)  # last node per agent
        self._pending = np.zeros(num_agents, np.int64)
        # The most recent node that left each vertex; grows with the largest vertex seen.
        self._last_leave = np.full(int(start.max()) + 1, -1, np.int64)
        self._groups: list[np.ndarray] = []
        self.dropped = 0  # nodes dropped by compact() so far

    # Storage ---------------------------------------------------------------------------
    _FIELDS = (
        ("agent", np.int32, 0), ("timestep", np.int64, 0), ("kind", np.int8, 0),
        ("from_vertex", np.int64, 0), ("to_vertex", np.int64, 0), ("o_after", np.int8, 0),
        ("goal", np.bool_, False), ("pred1", np.int64, -1), ("pred2", np.int64, -1),
        ("succ1", np.int64, -1), ("group", np.int64, -1), ("started", np.bool_, False),
        ("finished", np.bool_, False),
    )  # fmt: skip

    _FILL = {name: fill for name, _, fill in _FIELDS}

    def _alloc(self, capacity: int) -> None:
        for name, dtype, fill in self._FIELDS:
            new = np.full(capacity, fill, dtype=dtype)
            old = getattr(self, "_" + name, None)
            if old is not None:
                new[: self._n] = old[: self._n]
            setattr(self, "_" + name, new)
        self._capacity = capacity

    agent = _field("agent")
    timestep = _field("timestep")
    kind = _field("kind")
    from_vertex = _field("from_vertex")
    to_vertex = _field("to_vertex")
    o_after = _field("o_after")
    goal = _field("goal")
    pred1 = _field("pred1")
    pred2 = _field("pred2")
    succ1 = _field("succ1")
    group = _field("group")
    started = _field("started")
    finished = _field("finished")

    @property
    def num_nodes(self) -> int:
        return self._n

    @property
    def num_groups(self) -> int:
        """Rotation cycles seen so far (see the module docstring)."""
        return len(self._groups)

    def group_members(self, group: int) -> np.ndarray:
        """Node ids of one rotation-cycle group."""
        return self._groups[group].copy()

    def predecessors(self, node: int) -> list[int]:
        """The node's type-1 predecessor (if any) followed by its type-2 predecessor."""
        return [int(p) for p in (self._pred1[node], self._pred2[node]) if p >= 0]

    # Compaction ------------------------------------------------------------------------
    def compact(self, keep_from: int | None = None) -> int:
        """Drop the finished nodes that nothing needs any more and renumber the others;
        returns the shift: node ``k`` is now node ``k - shift`` (0: nothing dropped).

        A lifelong run adds nodes for ever; compacting from time to time keeps the graph
        as large as the unfinished part of the plan. The cut is the first node that is
        unfinished, belongs to a rotation cycle with an unfinished member, or is at least
        ``keep_from`` (the caller's oldest node id that it still holds: it must subtract
        the shift from every id it holds). Every node before the cut is finished, so links
        to them become -1 (a finished predecessor and none are the same to ``ready``);
        a group whose members are all dropped keeps no members. Node views made before
        are stale.
        """
        n = self._n
        cut = n if keep_from is None else min(int(keep_from), n)
        heads = self._head[self._head >= 0]
        if heads.size:
            cut = min(cut, int(heads.min()))
        for members in self._groups:
            if members.size and members[-1] >= cut and not self._finished[members].all():
                cut = min(cut, int(members[0]))
        if cut <= 0:
            return 0
        live = n - cut
        for name, _, _ in self._FIELDS:
            field = getattr(self, "_" + name)
            field[:live] = field[cut:n]
            field[live:n] = self._FILL[name]
        for links in (self._pred1, self._pred2, self._succ1):
            view = links[:live]
            view[:] = np.where(view >= cut, view - cut, -1)
        for ids in (self._head, self._tail, self._last_leave):
            ids[:] = np.where(ids >= cut, ids - cut, -1)
        self._groups = [members[members >= cut] - cut for members in self._groups]
        self._n = live
        self._views.clear()
        self.dropped += cut
        return cut

    # Building --------------------------------------------------------------------------
    def add_timestep(
        self,
        t: int,
        v_before: np.ndarray,
        v_after: np.ndarray,
        o_before: np.ndarray,
        o_after: np.ndarray,
        goal_reached: np.ndarray,
    ) -> list[int]:
        """Commit the joint move from timestep t to t+1; returns the new node ids.

        ``v_before`` must be the committed positions (those after the previous call, or
        the start vertices), ``t`` the ``horizon``. ``goal_reached[i]`` (World.step's
        return value) marks agents standing on their goal at t+1; only a move can do that.
        ValueError for inconsistent input, vertex collisions and swaps.
        """
        v0, v1, o0, o1, reached = self._step_arrays(
            v_before, v_after, o_before, o_after, goal_reached
        )
        self._check_continuation(t, v0, o0)
        self._check_arrival(t, v0, v1, reached)
        moved = v1 != v0
        acting = np.flatnonzero(moved | (o1 != o0))  # agents in increasing order

        first = self._n
        ids = self._write_nodes(t, acting, moved, v0, v1, o1, reached)
        self._link_type1(acting, ids)
        mv = ids[moved[acting]]
        p2 = self._link_type2(mv, acting[moved[acting]], v0, v1)
        self._n = first + acting.size
        self._views.clear()
        self._find_cycles(mv, p2, first, t)

        self._pos = v1.copy()
        self._ori = o1.copy()
        self.horizon = t + 1
        return ids.tolist()

    def _step_arrays(
        self,
        v_before: np.ndarray,
        v_after: np.ndarray,
        o_before: np.ndarray,
        o_after: np.ndarray,
        goal_reached: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``add_timestep``'s arguments as [N] arrays (int64, the last bool)."""
        n = self.num_agents
        v0, v1, o0, o1 = (
            np.asarray(x, dtype=np.int64) for x in (v_before, v_after, o_before, o_after)
        )
        reached = np.asarray(goal_reached, dtype=bool)
        for name, x in (("v_before", v0), ("v_after", v1), ("o_before", o0),
                        ("o_after", o1), ("goal_reached", reached)):  # fmt: skip
            if x.shape != (n,):
                raise ValueError(f"ADG.add_timestep: {name} must have shape ({n},), got {x.shape}")
        return v0, v1, o0, o1, reached

    def _check_continuation(self, t: int, v0: np.ndarray, o0: np.ndarray) -> None:
        """``t`` is the horizon and starts from the committed vertices and orientations."""
        if t != self.horizon:
            raise ValueError(f"ADG.add_timestep: expected timestep {self.horizon}, got {t}")
        if not np.array_equal(v0, self._pos):
            i = int(np.flatnonzero(v0 != self._pos)[0])
            raise ValueError(
                f"ADG.add_timestep: agent {i} is committed at {self._cell(self._pos[i])} "
                f"but v_before says {self._cell(v0[i])} at t={t}"
            )
        if self._ori is not None and not np.array_equal(o0, self._ori):
            i = int(np.flatnonzero(o0 != self._ori)[0])
            raise ValueError(
                f"ADG.add_timestep: agent {i} is committed with o={self._ori[i]} "
                f"but o_before says o={o0[i]} at t={t}"
            )

    def _check_arrival(self, t: int, v0: np.ndarray, v1: np.ndarray, reached: np.ndarray) -> None:
        """The vertices at t+1 are real and distinct, and only movers reach their goal."""
        if v1.min(initial=0) < 0:
            raise ValueError(f"ADG.add_timestep: negative vertex in v_after at t={t}")
        if np.unique(v1).size != self.num_agents:
            order = np.argsort(v1, kind="stable")
            k = int(np.flatnonzero(v1[order][1:] == v1[order][:-1])[0])
            i, j = sorted((int(order[k]), int(order[k + 1])))
            raise ValueError(
                f"vertex collision: agents {i} and {j} both at {self._cell(v1[i])} at t={t + 1}"
            )
        bad_goal = reached & (v1 == v0)
        if bad_goal.any():
            i = int(np.flatnonzero(bad_goal)[0])
            raise ValueError(
                f"ADG.add_timestep: agent {i} reaches its goal at t={t + 1} without moving"
            )

    def _write_nodes(
        self,
        t: int,
        acting: np.ndarray,
        moved: np.ndarray,
        v0: np.ndarray,
        v1: np.ndarray,
        o1: np.ndarray,
        reached: np.ndarray,
    ) -> np.ndarray:
        """Store one node per acting agent after the existing ones; their ids.

        Only the node fields are written; ``num_nodes`` still counts the old nodes.
        """
        k = acting.size
        first = self._n
        if first + k > self._capacity:
            self._alloc(max(2 * self._capacity, first + k))
        ids = np.arange(first, first + k, dtype=np.int64)
        sl = slice(first, first + k)
        self._agent[sl] = acting
        self._timestep[sl] = t
        self._kind[sl] = np.where(moved[acting], MOVE, ROTATE)
        self._from_vertex[sl] = v0[acting]
        self._to_vertex[sl] = v1[acting]
        self._o_after[sl] = o1[acting]
        self._goal[sl] = reached[acting]
        return ids

    def _link_type1(self, acting: np.ndarray, ids: np.ndarray) -> None:
        """Append the new nodes ``ids`` to their agents' chains."""
        prev = self._tail[acting]
        self._pred1[ids] = prev
        self._succ1[prev[prev >= 0]] = ids[prev >= 0]
        self._tail[acting] = ids
        self._head[acting] = np.where(self._head[acting] < 0, ids, self._head[acting])
        self._pending[acting] += 1

    def _link_type2(
        self, mv: np.ndarray, mv_agents: np.ndarray, v0: np.ndarray, v1: np.ndarray
    ) -> np.ndarray:
        """Link the new moves ``mv`` of ``mv_agents`` to the leaves of the vertices they
        enter; their type-2 predecessors (-1 for none).

        Only the most recent leaver of u is needed: the occupants of u form one chain in
        plan order (no two agents are ever on u at one timestep), and each occupant's entry
        already waits for its own predecessor's leave, which precedes (type 1) that
        occupant's own leave. So every earlier leave of u is an ancestor of the last one and
        the other edges are implied transitively. Leaves of this timestep are recorded
        before entries are looked up, so a follower depends on its leader's move of the
        same timestep.
        """
        top = int(max(v0.max(), v1.max()))
        if top >= self._last_leave.size:
            grown = np.full(max(2 * self._last_leave.size, top + 1), -1, np.int64)
            grown[: self._last_leave.size] = self._last_leave
            self._last_leave = grown
        self._last_leave[v0[mv_agents]] = mv
        p2 = self._last_leave[v1[mv_agents]]
        own = (p2 >= 0) & (self._agent[np.maximum(p2, 0)] == mv_agents)
        p2 = np.where(own, -1, p2)  # returning to a vertex nobody used meanwhile: type 1
        self._pred2[mv] = p2
        return p2

    def _find_cycles(self, mv: np.ndarray, p2: np.ndarray, first: int, t: int) -> None:
        """Turn same-timestep following cycles into groups; reject swaps."""
        same = p2 >= first
        if not same.any():
            return
        # Local functional graph on this timestep's moves: f[i] = local index of the
        # leader i follows, or the sink m. Every leaving node has at most one follower, so
        # components are simple paths or simple cycles; x is on a cycle iff f^K(x) never
        # reaches the sink for K >= m.
        m = mv.size
        local = np.full(self._n - first, m, np.int64)
        local[mv - first] = np.arange(m)
        f = np.full(m + 1, m, np.int64)
        f[:m] = np.where(same, local[np.maximum(p2 - first, 0)], m)
        g = f.copy()
        for _ in range(int(m).bit_length() + 1):
            g = g[g]
        on_cycle = np.flatnonzero(g[:m] != m)
        if on_cycle.size == 0:
            return
        seen = np.zeros(m, dtype=bool)
        for start in on_cycle:
            if seen[start]:
                continue
            members = [int(start)]
            seen[start] = True
            x = int(f[start])
            while x != start:
                members.append(x)
                seen[x] = True
                x = int(f[x])
            nodes = mv[members]
            if len(members) == 2:
                a, b = sorted(int(self._agent[x]) for x in nodes)
                raise ValueError(
                    f"swap: agents {a} and {b} exchange {self._cell(self._from_vertex[nodes[0]])} "
                    f"and {self._cell(self._from_vertex[nodes[1]])} between t={t} and t={t + 1}"
                )
            self._group[nodes] = len(self._groups)
            self._pred2[nodes] = -1  # the edges inside the cycle would wait on themselves
            self._groups.append(np.sort(nodes))

    # Execution -------------------------------------------------------------------------
    def next_node(self, agent: int) -> int | None:
        """The agent's first unfinished node, or None."""
        h = int(self._head[agent])
        return None if h < 0 else h

    def next_nodes(self) -> np.ndarray:
        """[N] first unfinished node per agent, -1 where none."""
        return self._head.copy()

    def ready(self, agent: int) -> bool:
        """The agent's next node exists, is not started and all its dependencies finished.

        (Its type-1 predecessor is finished by construction: nodes finish in order.) A
        rotation-cycle node is ready only when every other member of its group is started
        or could start but for the group; the node after one only when the whole group
        has finished.
        """
        h = int(self._head[agent])
        if h < 0 or self._started[h]:
            return False
        p = int(self._pred2[h])
        if p >= 0 and not self._finished[p]:
            return False
        if not self._after_group_done(h):
            return False
        g = int(self._group[h])
        return g < 0 or self._group_launchable(g)

    def _may_start_alone(self, node: int) -> bool:
        """Every condition of ``ready`` but the group's: next, not started, inputs done."""
        if self._started[node] or self._head[self._agent[node]] != node:
            return False
        p = int(self._pred2[node])
        return (p < 0 or bool(self._finished[p])) and self._after_group_done(node)

    def ready_mask(self) -> np.ndarray:
        """[N] bool: ``ready(agent)`` for every agent, in one compiled pass."""
        ok = np.zeros(self.num_agents, dtype=np.bool_)
        ok[self.ready_agents()] = True
        return ok

    def ready_agents(self, among: np.ndarray | None = None) -> np.ndarray:
        """The agents (ascending) for which ``ready(agent)`` holds, of those where the bool
        mask ``among [N]`` is set (all without it): the executors ask at every tick."""
        if among is None:
            among = np.ones(self.num_agents, dtype=np.bool_)
        agents, grouped = _ready_alone(among, self._head, self._started, self._finished,
                                       self._pred1, self._pred2, self._group)  # fmt: skip
        if grouped:  # rotation cycles are rare: check them one by one
            keep = [a for a in agents.tolist() if not self._grouped(a) or self.ready(a)]
            agents = np.array(keep, dtype=np.int64)
        return agents

    def _grouped(self, agent: int) -> bool:
        """The agent's next node belongs to a rotation cycle or follows one."""
        h = self._head[agent]
        q = self._pred1[h]
        return bool(self._group[h] >= 0 or (q >= 0 and self._group[q] >= 0))

    @property
    def heads(self) -> np.ndarray:
        """[N] first unfinished node per agent, -1 where none (a read-only view; what
        ``next_nodes()`` copies)."""
        return self._heads

    def _group_launchable(self, g: int) -> bool:
        return all(self._started[m] or self._may_start_alone(int(m)) for m in self._groups[g])

    def _after_group_done(self, node: int) -> bool:
        """A node right after a group node waits until the whole group has finished.

        Inside a cycle a fast member may complete its move while the robot ahead is still
        leaving; if it went on at once, whoever enters the vertex it leaves next could meet
        that slow robot. Closing the group first restores the holding rule for every
        action after the cycle.
        """
        q = int(self._pred1[node])
        if q < 0 or self._group[q] < 0:
            return True
        return bool(self._finished[self._groups[self._group[q]]].all())

    def start(self, node: int, force: bool = False) -> None:
        """Mark a node started. It must be its agent's next node, not started, and ready.

        ``force=True`` skips the type-2 and group conditions (open-loop ``timed``
        dispatch); the node must still be its agent's next one.
        """
        node = int(node)
        self._check_node(node)
        a = int(self._agent[node])
        if self._head[a] != node:
            raise RuntimeError(
                f"ADG.start: node {node} ({self.describe(node)}) is not agent {a}'s next "
                f"action (next: {self.next_node(a)})"
            )
        if self._started[node]:
            raise RuntimeError(f"ADG.start: node {node} ({self.describe(node)}) already started")
        if not force and not self.ready(a):
            waits = ", ".join(f"agent {b} node {m}" for b, m in self.blocking(a))
            raise RuntimeError(
                f"ADG.start: node {node} ({self.describe(node)}) is not ready: waits for {waits}"
            )
        self._started[node] = True

    def start_ready(self, among: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Start the next node of every agent of the bool mask ``among [N]`` that is ready:
        the agents (ascending) and their nodes, now started (the executors' dispatch)."""
        agents = self.ready_agents(among)
        nodes = self._head[agents]
        self._started[nodes] = True
        return agents, nodes

    def finish(self, node: int) -> None:
        """Mark a started node finished; RuntimeError if not started or out of order."""
        node = int(node)
        self._check_node(node)
        a = int(self._agent[node])
        if self._finished[node]:
            raise RuntimeError(f"ADG.finish: node {node} ({self.describe(node)}) already finished")
        if not self._started[node]:
            raise RuntimeError(f"ADG.finish: node {node} ({self.describe(node)}) was not started")
        if self._head[a] != node:
            raise RuntimeError(
                f"ADG.finish: node {node} ({self.describe(node)}) finished out of order "
                f"(agent {a}'s next unfinished node is {self.next_node(a)})"
            )
        self._finished[node] = True
        self._head[a] = self._succ1[node]
        self._pending[a] -= 1

    def blocking(self, agent: int) -> list[tuple[int, int]]:
        """``(other_agent, node)`` pairs that keep the agent's next node from starting.

        The unfinished type-2 predecessor; after a rotation-cycle node, the group's
        unfinished nodes; for a rotation-cycle node, what keeps each other member from
        starting (its unfinished current node, or its own unfinished inputs).
        """
        h = int(self._head[agent])
        if h < 0:
            return []
        out = self._inputs_missing(h)
        g = int(self._group[h])
        if g >= 0:
            for m in self._groups[g]:
                b = int(self._agent[m])
                if b == agent or self._started[m] or self._may_start_alone(int(m)):
                    continue
                if self._head[b] != m:
                    out.append((b, int(self._head[b])))
                else:
                    out += self._inputs_missing(int(m))
        return list(dict.fromkeys(out))

    def _inputs_missing(self, node: int) -> list[tuple[int, int]]:
        """Unfinished type-2 predecessor and unfinished nodes of a preceding group."""
        out = []
        p = int(self._pred2[node])
        if p >= 0 and not self._finished[p]:
            out.append((int(self._agent[p]), p))
        q = int(self._pred1[node])
        if q >= 0 and self._group[q] >= 0:
            out += [
                (int(self._agent[m]), int(m))
                for m in self._groups[self._group[q]]
                if not self._finished[m]
            ]
        return out

    def done_timestep(self, agent: int) -> int:
        """The planned timestep whose state the agent has physically reached.

        The timestep of its first unfinished node (waits before it cost no time, so this is
        its last finished node's timestep + 1 when no wait lies between), or ``horizon``
        when it has no unfinished node. The planner may commit timestep t only while
        ``t < min over agents of done_timestep + lead``.
        """
        h = int(self._head[agent])
        return self.horizon if h < 0 else int(self._timestep[h])

    def done_timesteps(self) -> np.ndarray:
        """[N] ``done_timestep`` of every agent, vectorised."""
        h = self._head
        return np.where(h >= 0, self._timestep[np.maximum(h, 0)], self.horizon)

    def min_done_timestep(self) -> int:
        """``done_timesteps().min()``, without the arrays (the lead test of every tick)."""
        return int(_min_done(self._head, self._timestep, self.horizon))

    def pending(self, agent: int) -> int:
        """Number of the agent's unfinished nodes."""
        return int(self._pending[agent])

    @property
    def total_pending(self) -> int:
        return int(self._pending.sum())

    def check_deadlock(self, executing: np.ndarray) -> None:
        """Raise ADGDeadlock when nothing executes, nothing is ready, yet nodes remain.

        ``executing[i]`` is True while robot i performs an action (stopped or delayed
        robots included); a started, unfinished node also counts as executing.
        """
        executing = np.asarray(executing, dtype=bool)
        if executing.shape != (self.num_agents,):
            raise ValueError(f"check_deadlock: executing must have shape ({self.num_agents},)")
        if self.total_pending == 0 or executing.any():
            return
        h = self._head
        if (self._started[h[h >= 0]]).any() or self.ready_mask().any():
            return
        waits = {int(a): self.blocking(int(a)) for a in np.flatnonzero(h >= 0)}
        lines = []
        for a, blockers in list(waits.items())[:10]:
            what = (
                "; ".join(f"agent {b} node {m} ({self.describe(m)})" for b, m in blockers)
                or "nothing (inconsistent state)"
            )
            lines.append(f"agent {a} ({self.describe(int(h[a]))}) waits for {what}")
        more = f"; and {len(waits) - 10} more agents" if len(waits) > 10 else ""
        raise ADGDeadlock(
            f"ADG deadlock: {len(waits)} agents wait, none executes or is ready: "
            + "; ".join(lines)
            + more,
            waits,
        )

    # Naming ----------------------------------------------------------------------------
    def describe(self, node: int) -> str:
        """``"move (2, 3)->(2, 4) at t=7"`` style description of a node."""
        kind = KIND_NAMES[self._kind[node]]
        t = int(self._timestep[node])
        if self._kind[node] == MOVE:
            where = f"{self._cell(self._from_vertex[node])}->{self._cell(self._to_vertex[node])}"
        else:
            where = f"at {self._cell(self._from_vertex[node])} to o={self._o_after[node]}"
        return f"{kind} {where} at t={t}"

    def _cell(self, v) -> str:
        v = int(v)
        if self.cells is not None and 0 <= v < len(self.cells):
            r, c = self.cells[v]
            return f"({int(r)}, {int(c)})"
        return f"v{v}"

    def _check_node(self, node: int) -> None:
        if not 0 <= node < self._n:
            raise IndexError(f"ADG: no node {node} (num_nodes={self._n})")


@njit(cache=True)
def _ready_alone(among, head, started, finished, pred1, pred2, group) -> tuple[np.ndarray, bool]:
    """The agents a of ``among`` whose next node exists, is not started and whose type-2
    predecessor has finished; and whether some such node belongs to a rotation cycle or
    follows one (then the group conditions of ``ADG.ready`` still apply)."""
    agents = np.empty(head.size, dtype=np.int64)
    k = 0
    grouped = False
    for a in range(head.size):
        h = head[a]
        if not among[a] or h < 0 or started[h]:
            continue
        p = pred2[h]
        if p < 0 or finished[p]:
            agents[k] = a
            k += 1
            q = pred1[h]
            grouped |= group[h] >= 0 or (q >= 0 and group[q] >= 0)
    return agents[:k], grouped


@njit(cache=True)
def _min_done(head, timestep, horizon) -> int:
    smallest = horizon
    for a in range(head.size):
        smallest = min(smallest, horizon if head[a] < 0 else timestep[head[a]])
    return smallest
