"""Pieces every planner shares: priorities, candidate order, the PIBT kernel, greedy actions.

Candidates are the 4 neighbours (E, S, W, N) and the agent's own vertex (index 4, "stay").
``candidate_order`` ranks them per agent by the guidance-graph cost of going through each
candidate to the goal; a proposed vertex (the hook for learned policies) goes first.
The search itself runs in compiled kernels (numba) over arrays of shape [N] and [V].
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sjrl.guidance import CostRows
from sjrl.kinematics import CCR, CR, FW, WAIT, W

NO_AGENT = -1
STAY = 4
# Rotations needed to turn from orientation o to face direction d: ROTATIONS[(d - o) % 4].
ROTATIONS = np.array([0, 1, 2, 1], dtype=np.float64)


def update_priorities(priority: np.ndarray, at_goal: np.ndarray) -> None:
    """PIBT priorities: +1 per timestep away from the goal, fractional part on arrival."""
    priority += 1.0
    priority[at_goal] = np.mod(priority[at_goal], 1.0)


def candidate_order(
    pos: np.ndarray,
    ori: np.ndarray,
    nbr: np.ndarray,
    w: np.ndarray,
    h: CostRows,
    rotates: bool,
    noise: np.ndarray,
    proposals: np.ndarray | None = None,
) -> np.ndarray:
    """Candidate vertices per agent, best first: int64 [N, 5], -1 for blocked neighbours.

    The key of neighbour u in direction d is the cost of the rotations to face d, of the
    edge, and the heuristic from the state reached; staying costs one wait plus the
    heuristic of the current state (``h``: the agents' goal rows, ``HeuristicTable.rows``).
    ``noise`` [N, 5] in [0, 1e-3) breaks ties.
    """
    nb = nbr[pos]  # [N, 4]
    valid = nb >= 0
    # Blocked neighbours read the agent's own vertex: a row searched only around the
    # agent (online guidance) is read there without being finished.
    safe = np.where(valid, nb, pos[:, None])
    keys = np.empty((pos.size, 5), dtype=np.float64)
    if rotates:
        dirs = np.arange(4)[None, :]
        turns = ROTATIONS[(dirs - ori[:, None]) % 4]
        keys[:, :4] = turns * w[pos, 4:5] + w[pos, :4] + h.at(4 * safe + dirs)
        keys[:, 4] = w[pos, 4] + h.at(4 * pos + ori)
    else:
        keys[:, :4] = w[pos, :4] + h.at(safe)
        keys[:, 4] = w[pos, 4] + h.at(pos)
    keys[:, :4][~valid] = np.inf
    keys += noise
    cand = np.concatenate([np.where(valid, nb, -1), pos[:, None]], axis=1)
    if proposals is not None:
        chosen = (cand == proposals[:, None]) & (proposals[:, None] >= 0)
        keys[chosen] = -np.inf
    order = np.argsort(keys, axis=1, kind="stable")
    return np.take_along_axis(cand, order, axis=1)


@njit(cache=True)
def pibt_assign(
    agents: np.ndarray,
    pos: np.ndarray,
    cand: np.ndarray,
    occ_now: np.ndarray,
    occ_next: np.ndarray,
    blocked: np.ndarray,
    nxt: np.ndarray,
    forbid_cycles: bool,
) -> None:
    """PIBT with priority inheritance and backtracking, iteratively, for ``agents`` in order.

    ``nxt[i] == -1`` marks an undecided agent; only undecided agents are planned, and
    agents with a decision already are left alone. ``occ_now[v]`` is the agent at v now
    (-1 none), ``occ_next`` the reservations being made, ``blocked[v]`` vertices that no
    agent may choose. Swaps are always rejected; with ``forbid_cycles`` an agent may not
    move into the current vertex of the root of its inheritance chain (under the robust
    constraint such a rotation cycle could never be executed).
    """
    n = pos.size
    stack = np.empty(n, dtype=np.int64)
    tried = np.zeros(n, dtype=np.int64)  # next candidate index to try, per agent
    for root in agents:
        if nxt[root] != -1:
            continue
        depth = 0
        stack[0] = root
        tried[root] = 0
        result = 0  # what the frame below reported: 0 nothing, 1 secured, 2 failed
        while depth >= 0:
            i = stack[depth]
            if result == 1:
                depth -= 1  # the child moved away, so this agent's choice stands
                continue
            k = tried[i] + (1 if result == 2 else 0)
            result = 0
            descended = False
            while k < 5:
                u = cand[i, k]
                k += 1
                if u < 0 or occ_next[u] != -1 or blocked[u]:
                    continue
                j = occ_now[u]
                if j != -1 and j != i:
                    if nxt[j] == pos[i]:
                        continue  # swap
                    if forbid_cycles and j == root:
                        continue  # closes a rotation cycle back into the root's vertex
                nxt[i] = u
                occ_next[u] = i
                if j != -1 and j != i and nxt[j] == -1:
                    tried[i] = k - 1
                    depth += 1
                    stack[depth] = j
                    tried[j] = 0
                else:
                    depth -= 1
                    result = 1
                descended = True
                break
            if not descended:
                # No candidate left: stay, which also tells the parent its choice failed.
                nxt[i] = pos[i]
                occ_next[pos[i]] = i
                depth -= 1
                result = 2


@njit(cache=True)
def greedy_actions(
    pos: np.ndarray,
    ori: np.ndarray,
    subgoal: np.ndarray,
    occ_now: np.ndarray,
    nbr: np.ndarray,
    rotates: bool,
    actions: np.ndarray,
) -> None:
    """One action per agent towards its adjacent subgoal under the robust constraint.

    Rotate until facing the subgoal; wait while another agent occupies it; else move.
    A subgoal equal to the current vertex is one wait.
    """
    for i in range(pos.size):
        v, u = pos[i], subgoal[i]
        if u == v:
            actions[i] = W if rotates else WAIT
            continue
        d = 0
        while nbr[v, d] != u:
            d += 1
        if rotates and ori[i] != d:
            actions[i] = CR if (d - ori[i]) % 4 != 3 else CCR
        elif occ_now[u] != -1:
            actions[i] = W if rotates else WAIT
        else:
            actions[i] = FW if rotates else d


def occupancy(pos: np.ndarray, num_vertices: int) -> np.ndarray:
    """occ[v] = the agent at vertex v, -1 where none."""
    occ = np.full(num_vertices, NO_AGENT, dtype=np.int64)
    occ[pos] = np.arange(pos.size)
    return occ


@njit(cache=True)
def hold_back(pos: np.ndarray, target: np.ndarray, moving: np.ndarray, occ_now: np.ndarray):
    """Stop every mover whose target is held by an agent that does not move, transitively.

    Used where following is allowed: a planned chain of moves only executes as far as its
    head actually leaves (an agent that must rotate first stays where it is).
    """
    changed = True
    while changed:
        changed = False
        for i in range(pos.size):
            if moving[i]:
                j = occ_now[target[i]]
                if j != -1 and j != i and not moving[j]:
                    moving[i] = False
                    changed = True


@njit(cache=True)
def shield_entries(order: np.ndarray, target: np.ndarray, occ_now: np.ndarray, enters):
    """Naive priority shield under the robust constraint.

    In priority order, an agent may enter its target vertex only if nobody stands there
    now and no higher-priority agent enters it this timestep; ``enters[i]`` is cleared
    where it may not.
    """
    reserved = np.zeros(occ_now.size, dtype=np.bool_)
    for i in order:
        if enters[i]:
            u = target[i]
            if occ_now[u] != -1 or reserved[u]:
                enters[i] = False
            else:
                reserved[u] = True


def move_actions(pos, ori, target, nbr, rotates: bool) -> np.ndarray:
    """The action that takes each agent one step towards an adjacent target (or waits)."""
    nb = nbr[pos]
    d = np.argmax(nb == target[:, None], axis=1)
    stay = target == pos
    if not rotates:
        return np.where(stay, WAIT, d)
    turn = (d - ori) % 4
    act = np.where(turn == 0, FW, np.where(turn == 3, CCR, CR))
    return np.where(stay, W, act)
