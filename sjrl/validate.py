"""Pure checkers of a joint move and of a whole trace against a model.

``joint_move_violations`` lists every broken rule of one timestep as a message that names
the rule, the agents, the cells and the timestep; ``validate_joint_move`` raises the first
ones and ``is_valid_joint_move`` answers yes or no. ``trace_violations`` re-checks a whole
lmapf-trace/1 document from its own content.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sjrl.errors import IllegalMove, MapError
from sjrl.grid import Map
from sjrl.kinematics import Model, get_model, infer_actions


def _cell(map_: Map, v: int) -> str:
    r, c = map_.cells[v]
    return f"({r}, {c})"


def joint_move_violations(
    model: Model,
    map_: Map,
    v0: np.ndarray,
    o0: np.ndarray,
    v1: np.ndarray,
    o1: np.ndarray,
    t: int,
    limit: int = 10,
) -> list[str]:
    """Messages for every rule the move from states (v0, o0) at t to (v1, o1) at t+1 breaks.

    Checks that each agent's transition is one action of the model, that no two agents
    share a vertex at t+1, and the model's following or swap rule. At most ``limit``
    messages are returned.
    """
    v0, o0, v1, o1 = (np.asarray(x, dtype=np.int64) for x in (v0, o0, v1, o1))
    out: list[str] = []
    V = map_.num_vertices
    bad_range = (v1 < 0) | (v1 >= V)
    for i in np.flatnonzero(bad_range)[:limit]:
        out.append(
            f"off the map: agent {i} leaves {_cell(map_, v0[i])} at t={t} into a blocked cell"
        )
    if bad_range.any():
        return out[:limit]

    actions = infer_actions(model, map_.nbr, v0, o0, v1, o1)
    for i in np.flatnonzero(actions < 0)[:limit]:
        out.append(
            f"illegal transition: agent {i} goes from {_cell(map_, v0[i])} o={o0[i]} to "
            f"{_cell(map_, v1[i])} o={o1[i]} at t={t}, which no {model.name} action does"
        )

    out += collision_violations(model, map_, v0, v1, t, limit)
    return out[:limit]


def collision_violations(
    model: Model, map_: Map, v0: np.ndarray, v1: np.ndarray, t: int, limit: int = 10
) -> list[str]:
    """Vertex collisions and the model's following or swap rule for a move from t to t+1."""
    out: list[str] = []
    V = map_.num_vertices
    order = np.argsort(v1, kind="stable")
    same = np.flatnonzero(v1[order][1:] == v1[order][:-1])
    for k in same[:limit]:
        i, j = sorted((int(order[k]), int(order[k + 1])))
        out.append(
            f"vertex collision: agents {i} and {j} both at {_cell(map_, v1[i])} at t={t + 1}"
        )

    occupant = np.full(V, -1, dtype=np.int64)
    occupant[v0] = np.arange(v0.size)
    held_by = occupant[v1]
    enters_held = (held_by >= 0) & (held_by != np.arange(v0.size))
    if model.forbid_following:
        for i in np.flatnonzero(enters_held)[:limit]:
            j = held_by[i]
            kind = "swap" if v1[j] == v0[i] else "following collision"
            out.append(f"{kind}: agent {i} enters {_cell(map_, v1[i])} held by agent {j} at t={t}")
    elif model.forbid_swaps:
        swaps = enters_held & (v1[np.where(held_by >= 0, held_by, 0)] == v0)
        for i in np.flatnonzero(swaps)[:limit]:
            j = int(held_by[i])
            if i < j:
                out.append(
                    f"swap: agents {i} and {j} exchange {_cell(map_, v0[i])} and "
                    f"{_cell(map_, v0[j])} between t={t} and t={t + 1}"
                )
    return out[:limit]


def validate_joint_move(model, map_, v0, o0, v1, o1, t) -> None:
    """Raise IllegalMove naming the broken rules, if any."""
    errors = joint_move_violations(model, map_, v0, o0, v1, o1, t)
    if errors:
        raise IllegalMove("; ".join(errors))


def is_valid_joint_move(model, map_, v0, o0, v1, o1, t=0) -> bool:
    return not joint_move_violations(model, map_, v0, o0, v1, o1, t, limit=1)


def trace_violations(trace: dict[str, Any], limit: int = 20, tasks: bool = True) -> list[str]:
    """Every rule a lmapf-trace/1 document breaks, checked from the document alone.

    Map, model, every transition, every collision rule and (with ``tasks``) every goal
    event and the stated throughput; at most ``limit`` messages.
    """
    out: list[str] = []
    if trace.get("format") != "lmapf-trace/1":
        return [f"format: expected 'lmapf-trace/1', found {trace.get('format')!r}"]
    try:
        model = get_model(trace["model"])
        grid = trace["map"]["grid"]
        map_ = Map.from_text("\n".join(grid), name=trace["map"].get("name", "trace"))
        if map_.grid_lines() != list(grid):
            out.append("map: grid is not preprocessed (free cells outside the largest component)")
        if (map_.height, map_.width) != (trace["map"]["height"], trace["map"]["width"]):
            out.append("map: height/width do not match the grid")
        states = np.asarray(trace["states"], dtype=np.int64)
        n, steps = int(trace["num_agents"]), int(trace["steps"])
    except (KeyError, TypeError, ValueError, MapError) as err:
        return [f"malformed trace: {err}"]
    if states.shape != (steps + 1, n, 3):
        return [f"states: expected shape ({steps + 1}, {n}, 3), found {states.shape}"]
    rows, cols, ori = states[..., 0], states[..., 1], states[..., 2]
    inside = (rows >= 0) & (rows < map_.height) & (cols >= 0) & (cols < map_.width)
    if not inside.all():
        t, i = np.argwhere(~inside)[0]
        return [f"states: agent {i} at t={t} is outside the map"]
    v = map_.index[rows, cols].astype(np.int64)
    if (v < 0).any():
        t, i = np.argwhere(v < 0)[0]
        return [f"states: agent {i} at t={t} stands on blocked cell ({rows[t, i]}, {cols[t, i]})"]
    if not model.rotates and (ori != 0).any():
        out.append(f"states: model {model.name} has no orientations but some o != 0")
    elif ((ori < 0) | (ori > 3)).any():
        return out + ["states: orientation outside 0..3"]
    if len(np.unique(v[0])) != n:
        out.append("vertex collision at t=0: two agents start on one vertex")
    for t in range(steps):
        out += joint_move_violations(model, map_, v[t], ori[t], v[t + 1], ori[t + 1], t, limit)
        if len(out) >= limit:
            return out[:limit]
    if tasks:
        out += _task_violations(trace, v, map_, limit)
    return out[:limit]


def _task_violations(trace: dict[str, Any], v: np.ndarray, map_: Map, limit: int) -> list[str]:
    """Replay goal bookkeeping: each agent holds one goal, finished on first arrival."""
    out: list[str] = []
    steps, n = v.shape[0] - 1, v.shape[1]
    by_agent: dict[int, list[dict]] = {i: [] for i in range(n)}
    try:
        for task in trace["tasks"]:
            by_agent[int(task["agent"])].append(task)
        finished_count = 0
        for i, tasks in by_agent.items():
            tasks.sort(key=lambda task: task["assigned"])
            t_free = 0  # the timestep at which agent i needs its next goal
            for k, task in enumerate(tasks):
                goal = map_.vertex(*task["goal"])
                if not 0 <= task["assigned"] <= steps:
                    out.append(
                        f"task: agent {i} got goal {tuple(task['goal'])} at "
                        f"t={task['assigned']}, outside the trace's 0..{steps}"
                    )
                    break
                if v[task["assigned"], i] == goal:
                    out.append(
                        f"task: agent {i} got goal {tuple(task['goal'])} where it stands "
                        f"at t={task['assigned']}"
                    )
                if task["assigned"] != t_free:
                    out.append(
                        f"task: agent {i} got goal {tuple(task['goal'])} at "
                        f"t={task['assigned']}, expected t={t_free}"
                    )
                arrivals = (
                    np.flatnonzero(v[task["assigned"] + 1 :, i] == goal) + task["assigned"] + 1
                )
                expected = int(arrivals[0]) if arrivals.size else None
                if task["finished"] != expected:
                    out.append(
                        f"task: agent {i} goal {tuple(task['goal'])} finished at "
                        f"{task['finished']}, expected {expected}"
                    )
                if expected is None:
                    if k != len(tasks) - 1:
                        out.append(f"task: agent {i} got a new goal before finishing the last")
                    break
                finished_count += 1
                t_free = expected
                if k == len(tasks) - 1 and t_free <= steps:
                    out.append(f"task: agent {i} finished at t={t_free} but got no next goal")
            if not tasks:
                out.append(f"task: agent {i} never got a goal")
            if len(out) >= limit:
                return out
    except (KeyError, TypeError, ValueError, MapError) as err:
        return out + [f"malformed tasks: {err}"]
    throughput = finished_count / steps if steps else 0.0
    stated = trace.get("throughput")
    if not isinstance(stated, int | float) or abs(stated - throughput) > 1e-9:
        out.append(f"throughput: stated {stated}, recomputed {throughput}")
    return out
