"""Observations of the learned agent policy, all agents at once (docs/architecture.md section 8).

Frame: every view is centred on the agent's cell and drawn in the map's own frame, not
turned with the agent: row-major, view row 0 is the northernmost row (the map's row 0 is
at the top), view column 0 the westernmost. Cell ``(a, b)`` of an agent's view at
``(row, col)`` shows map cell ``(row + a - r, col + b - r)`` with ``r = view // 2``; the
agent itself is at ``(r, r)``. The agent's orientation is carried by the heuristic
channels, one per orientation.

Channels of ``ObservationBuilder.build`` (``float32 [N, 7, view, view]``):

====  =========================================================================
0     obstacle: 1 where the cell is blocked or outside the map, else 0
1     priority: +1 where another agent of higher priority stands, -1 where one of
      lower (or equal) priority stands, 0 elsewhere; 0 at the agent's own cell
2     busy/free: +1 where a BUSY agent stands, -1 where a FREE agent stands, 0 on
      empty cells; the agent itself is included at the centre (its own status)
3..6  heuristic for orientations E, S, W, N: ``(h[g][4*v + o] - h[g][s_own]) / scale``
      at every free cell v in view, with ``s_own`` the agent's current state,
      ``scale = edge_cost * view`` and values clipped to ``[-HEURISTIC_CLIP,
      HEURISTIC_CLIP]``; blocked and outside cells hold ``BLOCKED_HEURISTIC`` (0: the
      obstacle channel already says they are blocked, and 0 keeps the input bounded).
      For vertex models (a table ``[R, V]``) the vertex heuristic ``h[g][v]`` fills all
      four channels, so one network serves both kinds of model.
====  =========================================================================

Candidates are always ordered E, S, W, N (the neighbours) and stay (index 4), as in
:func:`sjrl.planners.common.candidate_order`. ``candidate_features`` gives the key that
``candidate_order`` sorts by (rotations to face the neighbour, the edge, and the heuristic
of the state reached; staying costs one wait plus the current heuristic), relative to the
current heuristic and divided by the same scale as the view; so with the planner's guidance
graph the smallest feature is the heuristic's first choice.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from sjrl.grid import Map
from sjrl.guidance import UNIFORM_COST, CostRows
from sjrl.world import World

OBS_VERSION = "sjrl-obs/1"
NUM_CHANNELS = 7
NUM_CANDIDATES = 5
STAY = 4

HEURISTIC_CLIP = 4.0
"""Normalised heuristic values (view channels and candidate features) are clipped to +-this."""

BLOCKED_HEURISTIC = 0.0
"""Value of the heuristic channels on blocked and outside cells."""

BLOCKED_CANDIDATE = 5.0
"""Candidate feature of a blocked neighbour: above every valid (clipped) feature."""

# Rotations needed to turn from orientation o to face direction d: _TURNS[(d - o) % 4]
# (the same table as sjrl.planners.common.ROTATIONS).
_TURNS = np.array([0.0, 1.0, 2.0, 1.0])


def obs_layout(view: int = 11, edge_cost: float = UNIFORM_COST) -> str:
    """The layout string of an observation: checkpoints store it and refuse another."""
    return (
        f"{OBS_VERSION}: {NUM_CHANNELS}x{view}x{view} "
        "[obstacle, priority +1 higher/-1 lower, busy +1/free -1 (self included), "
        f"h_E, h_S, h_W, h_N rel. own state / ({edge_cost:g}*{view}) clip {HEURISTIC_CLIP:g}, "
        f"blocked {BLOCKED_HEURISTIC:g}]; map frame, row 0 north; "
        f"candidates [E, S, W, N, stay] blocked {BLOCKED_CANDIDATE:g}"
    )


OBS_LAYOUT = obs_layout()
"""Layout of the default builder (11x11 view, uniform edge cost 5.5)."""


class AgentInputs(NamedTuple):
    """Everything ``AgentNet.forward`` takes, as numpy arrays (see ``agent_inputs``)."""

    obs: np.ndarray  # float32 [N, 7, view, view]
    cand: np.ndarray  # float32 [N, 5]
    nbr_index: np.ndarray  # int64 [N, K]
    nbr_valid: np.ndarray  # bool [N, K]
    mask: np.ndarray  # bool [N, 5]


class ObservationBuilder:
    """Local views of every agent on one map (see the module docstring for the layout).

    ``edge_cost`` sets the heuristic scale ``edge_cost * view``: the mean edge cost of the
    guidance graphs the policy sees (5.5 for the uniform and learned [1, 10] costs; 1 for
    a unit-cost table). Keep it fixed for a trained policy: it is part of ``layout``.
    """

    def __init__(self, map_: Map, view: int = 11, edge_cost: float = UNIFORM_COST) -> None:
        if view < 1 or view % 2 == 0:
            raise ValueError(f"view must be a positive odd number, got {view}")
        if not (np.isfinite(edge_cost) and edge_cost > 0):
            raise ValueError(f"edge_cost must be a finite positive number, got {edge_cost}")
        self.map = map_
        self.view = int(view)
        self.radius = self.view // 2
        self.edge_cost = float(edge_cost)
        self.scale = self.edge_cost * self.view
        self.layout = obs_layout(self.view, self.edge_cost)
        r = self.radius
        # Vertex index with a border of r cells of -1: a view is a plain slice of it.
        self._padded = np.pad(map_.index.astype(np.int64), r, constant_values=-1)
        self._rows = map_.cells[:, 0].astype(np.int64)
        self._cols = map_.cells[:, 1].astype(np.int64)
        offsets = np.arange(self.view, dtype=np.int64)
        self._dr = offsets[None, :, None]
        self._dc = offsets[None, None, :]

    # Views ------------------------------------------------------------------------------
    def window(self, pos: np.ndarray) -> np.ndarray:
        """Vertex index of every cell in view, ``int64 [N, view, view]``, -1 blocked/outside."""
        pos = np.asarray(pos, dtype=np.int64)
        return self._padded[
            self._rows[pos][:, None, None] + self._dr, self._cols[pos][:, None, None] + self._dc
        ]

    def build(
        self,
        world: World,
        h: CostRows,
        busy: np.ndarray,
        priority: np.ndarray,
    ) -> np.ndarray:
        """Observations ``float32 [N, 7, view, view]`` of all agents.

        ``h`` as from ``HeuristicTable.rows(world.goal)`` (a table ``[R, 4V]`` with
        rotations, ``[R, V]`` without); ``busy`` bool [N] (an agent is FREE when its
        subgoal equals its vertex); ``priority`` float [N], larger = higher.
        """
        pos, ori = world.pos, world.ori
        n, V = pos.size, self.map.num_vertices
        busy = np.asarray(busy, dtype=bool)
        priority = np.asarray(priority, dtype=np.float64)
        if busy.shape != (n,) or priority.shape != (n,):
            raise ValueError(
                f"busy and priority must have shape ({n},), got {busy.shape} and {priority.shape}"
            )
        rotations = _rotations(h.table, V)
        win = self.window(pos)
        inside = win >= 0
        obs = np.zeros((n, NUM_CHANNELS, self.view, self.view), dtype=np.float32)
        obs[:, 0] = ~inside

        agent_at = np.full(V + 1, -1, dtype=np.int64)  # slot V: sentinel for blocked cells
        agent_at[pos] = np.arange(n)
        other = agent_at[np.where(inside, win, V)]
        present = other >= 0
        safe = np.where(present, other, 0)
        higher = priority[safe] > priority[:, None, None]
        is_self = other == np.arange(n)[:, None, None]
        obs[:, 1] = np.where(present & ~is_self, np.where(higher, 1.0, -1.0), 0.0)
        obs[:, 2] = np.where(present, np.where(busy[safe], 1.0, -1.0), 0.0)

        # One gather from the table, straight into [N, orientation, view, view].
        cells = np.where(inside, win, pos[:, None, None])[:, None]  # see candidate_order
        if rotations:
            states = 4 * cells + np.arange(4)[None, :, None, None]
            own = h.at(4 * pos + ori)
        else:
            states = cells
            own = h.at(pos)
        rel = (h.at(states) - own[:, None, None, None]) * np.float32(1.0 / self.scale)
        np.clip(rel, -HEURISTIC_CLIP, HEURISTIC_CLIP, out=rel)
        obs[:, 3:] = np.where(inside[:, None], rel, np.float32(BLOCKED_HEURISTIC))
        return obs

    # Candidates -------------------------------------------------------------------------
    def candidate_features(
        self,
        world: World,
        h: CostRows,
        w: np.ndarray | None = None,
    ) -> np.ndarray:
        """Normalised cost-to-go through each candidate, ``float32 [N, 5]`` (E, S, W, N, stay).

        The key of :func:`~sjrl.planners.common.candidate_order` minus the current
        heuristic, divided by ``scale`` and clipped; ``w`` is the guidance graph of the
        table (default: every edge and wait costs ``edge_cost``). Blocked neighbours hold
        ``BLOCKED_CANDIDATE``.
        """
        pos, ori = world.pos, world.ori
        rotations = _rotations(h.table, self.map.num_vertices)
        nb = self.map.nbr[pos].astype(np.int64)
        valid = nb >= 0
        safe = np.where(valid, nb, pos[:, None])  # see candidate_order
        if w is None:
            edge = np.full((pos.size, 4), self.edge_cost)
            wait = np.full(pos.size, self.edge_cost)
        else:
            w = np.asarray(w, dtype=np.float64)
            edge = np.where(valid, w[pos, :4], 0.0)
            wait = w[pos, 4]
        dirs = np.arange(4)
        key = np.empty((pos.size, NUM_CANDIDATES), dtype=np.float64)
        if rotations:
            own = h.at(4 * pos + ori).astype(np.float64)
            turns = _TURNS[(dirs[None, :] - ori[:, None]) % 4]
            key[:, :4] = turns * wait[:, None] + edge + h.at(4 * safe + dirs)
        else:
            own = h.at(pos).astype(np.float64)
            key[:, :4] = edge + h.at(safe)
        key[:, STAY] = wait + own
        feat = np.clip((key - own[:, None]) / self.scale, -HEURISTIC_CLIP, HEURISTIC_CLIP)
        feat[:, :4][~valid] = BLOCKED_CANDIDATE
        return feat.astype(np.float32)

    def agent_inputs(
        self,
        world: World,
        h: CostRows,
        busy: np.ndarray,
        priority: np.ndarray,
        w: np.ndarray | None = None,
        radius: int | None = None,
    ) -> AgentInputs:
        """All inputs of ``AgentNet`` at once; neighbours within ``radius`` (default: the view)."""
        index, valid = neighbours(world, self.radius if radius is None else radius)
        return AgentInputs(
            obs=self.build(world, h, busy, priority),
            cand=self.candidate_features(world, h, w),
            nbr_index=index,
            nbr_valid=valid,
            mask=candidate_mask(world),
        )


def candidate_mask(world: World) -> np.ndarray:
    """``bool [N, 5]``: True for a valid candidate (a free neighbour E, S, W, N; stay always)."""
    mask = np.ones((world.num_agents, NUM_CANDIDATES), dtype=bool)
    mask[:, :4] = world.map.nbr[world.pos] >= 0
    return mask


def action_mask(world: World) -> np.ndarray:
    """``bool [N, 4]`` over FW, CR, CCR, W (NACS ablation): FW needs a free cell ahead."""
    mask = np.ones((world.num_agents, 4), dtype=bool)
    mask[:, 0] = world.map.nbr[world.pos, world.ori] >= 0
    return mask


def pad_neighbours(index: list[np.ndarray], valid: list[np.ndarray]) -> tuple[np.ndarray, ...]:
    """Neighbour lists (:func:`neighbours`) of several timesteps padded to one K (padding:
    the agent itself, invalid): ``[B, N, K]`` each, for a batch of timesteps."""
    k = max(1, max(i.shape[1] for i in index))
    n = index[0].shape[0]
    out_i = np.tile(np.arange(n)[None, :, None], (len(index), 1, k))
    out_v = np.zeros((len(index), n, k), bool)
    for t, (i, ok) in enumerate(zip(index, valid, strict=True)):
        out_i[t, :, : i.shape[1]] = i
        out_v[t, :, : i.shape[1]] = ok
    return out_i, out_v


def neighbours(world: World, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Other agents in each agent's square window of half-width ``radius`` (Chebyshev).

    Returns ``(index int64 [N, K], valid bool [N, K])`` with K the largest count (0 if no
    agent has a neighbour). Each row lists the neighbours in row-major window order; the
    padding entries (``valid`` False) hold the agent's own index so gathers stay in range.
    Radius 5 is the 11x11 view (communication), radius 2 the 5x5 view (reward sharing).
    """
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    map_, pos = world.map, world.pos
    n = pos.size
    grid = np.full((map_.height + 2 * radius, map_.width + 2 * radius), -1, dtype=np.int64)
    rows = map_.cells[pos, 0].astype(np.int64)
    cols = map_.cells[pos, 1].astype(np.int64)
    grid[rows + radius, cols + radius] = np.arange(n)
    side = np.arange(2 * radius + 1, dtype=np.int64)
    dr = np.repeat(side, side.size)
    dc = np.tile(side, side.size)
    ids = grid[rows[:, None] + dr, cols[:, None] + dc]  # [N, (2r+1)^2]
    me = np.arange(n)[:, None]
    valid = (ids >= 0) & (ids != me)
    k = int(valid.sum(axis=1).max()) if n else 0
    order = np.argsort(~valid, axis=1, kind="stable")[:, :k]
    valid = np.take_along_axis(valid, order, axis=1)
    index = np.where(valid, np.take_along_axis(ids, order, axis=1), me)
    return index, valid


def _rotations(table: np.ndarray, num_vertices: int) -> bool:
    """Whether a heuristic table is over states (``[R, 4V]``) or vertices (``[R, V]``)."""
    if table.ndim != 2 or table.shape[1] not in (num_vertices, 4 * num_vertices):
        raise ValueError(
            f"heuristic table must have shape [R, {4 * num_vertices}] (states) or "
            f"[R, {num_vertices}] (vertices), got {list(table.shape)}"
        )
    return table.shape[1] == 4 * num_vertices
