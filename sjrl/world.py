"""The lifelong simulator: agent state arrays, legal steps, goal bookkeeping, counters.

Agents live in arrays of shape [N]: vertex ``pos``, orientation ``ori`` (always 0 for
models without rotation) and ``goal``. ``step(actions)`` applies a joint action only if it
is legal under the model, else raises :class:`~sjrl.validate.IllegalMove` and changes
nothing. When an agent stands on its goal after a step, the goal counts as finished at
that timestep and the agent gets its next goal at once.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from sjrl.grid import Map
from sjrl.kinematics import Model, get_model
from sjrl.tasks import GoalsFromFile, GoalStream, UniformGoals
from sjrl.validate import IllegalMove, collision_violations

TRACE_FORMAT = "lmapf-trace/1"


class World:
    """N agents on a map under one model, with a lifelong goal stream.

    ``tasks`` is ``"uniform"`` (goals from the seeded stream), a path to a task file, or
    a function ``make(rng) -> GoalStream`` called at every reset (for task sources of
    their own: LoRR problems, the tasks of an external plan). ``starts`` gives the start
    vertices and orientations (two int arrays [N]); without it start vertices are
    distinct and uniform, orientations uniform. Every random choice comes from
    ``numpy.random.default_rng(seed)``. ``keep_history=False`` keeps no states of past
    timesteps (no :attr:`history`, no :meth:`to_trace`), so that a long run's memory
    stays flat; :attr:`moved` and the counters are kept either way.
    """

    def __init__(
        self,
        map_: Map,
        model: Model | str,
        num_agents: int,
        seed: int = 0,
        tasks: str | Path | Callable[[np.random.Generator], GoalStream] = "uniform",
        starts: tuple[np.ndarray, np.ndarray] | None = None,
        keep_history: bool = True,
    ) -> None:
        self.map = map_
        self.keep_history = keep_history
        self.model = get_model(model) if isinstance(model, str) else model
        if not 0 < num_agents <= map_.num_vertices:
            raise ValueError(
                f"{num_agents} agents do not fit on {map_.name} with {map_.num_vertices} free cells"
            )
        self.num_agents = num_agents
        self.tasks_source = tasks
        self.starts = None if starts is None else self._checked_starts(*starts)
        self.reset(seed)

    def _checked_starts(self, pos, ori) -> tuple[np.ndarray, np.ndarray]:
        pos, ori = np.asarray(pos, dtype=np.int64), np.asarray(ori, dtype=np.int64)
        n, V = self.num_agents, self.map.num_vertices
        if pos.shape != (n,) or ori.shape != (n,):
            raise ValueError(
                f"starts must be two arrays of {n} entries, got {pos.shape}, {ori.shape}"
            )
        if ((pos < 0) | (pos >= V)).any() or len(np.unique(pos)) != n:
            raise ValueError("start vertices must be distinct free vertices of the map")
        if ((ori < 0) | (ori > 3)).any() or (not self.model.rotates and ori.any()):
            raise ValueError(f"start orientations must be 0..3 (all 0 under {self.model.name})")
        return pos, ori

    # Episode -------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Place agents and goals anew; the same seed gives the same episode."""
        if seed is not None:
            self.seed = seed
        start_rng, task_rng = np.random.default_rng(self.seed).spawn(2)
        n, V = self.num_agents, self.map.num_vertices
        if self.starts is not None:
            self.pos, self.ori = self.starts[0].copy(), self.starts[1].copy()
        else:
            self.pos = start_rng.choice(V, size=n, replace=False).astype(np.int64)
            if self.model.rotates:
                self.ori = start_rng.integers(4, size=n).astype(np.int64)
            else:
                self.ori = np.zeros(n, dtype=np.int64)
        if callable(self.tasks_source):
            self.goal_stream: GoalStream = self.tasks_source(task_rng)
        elif self.tasks_source == "uniform":
            self.goal_stream = UniformGoals(V, task_rng)
        else:
            self.goal_stream = GoalsFromFile(self.tasks_source, self.map)
        self.t = 0
        self.finished = 0
        self.finished_per_agent = np.zeros(n, dtype=np.int64)
        self.just_finished = np.zeros(n, dtype=bool)  # agents that finished a goal at t
        self.just_moved = False  # whether any agent changed vertex or orientation at t
        self.wait_count = np.zeros(V, dtype=np.int64)
        self.occupancy = np.zeros(V, dtype=np.int64)
        np.add.at(self.occupancy, self.pos, 1)
        # tasks[k] = [agent, goal vertex, assigned, finished or -1]; open_task[i] indexes it.
        self.task_log: list[list[int]] = []
        self.open_task = np.zeros(n, dtype=np.int64)
        self.goal = np.zeros(n, dtype=np.int64)
        for i in range(n):
            self._assign(i)
        self._history_pos = [self.pos.copy()]
        self._history_ori = [self.ori.copy()]
        self._moved = bytearray()  # per timestep: did any agent change vertex or orientation

    def _assign(self, agent: int) -> None:
        goal = self.goal_stream.next_goal(agent, int(self.pos[agent]))
        self.goal[agent] = goal
        self.open_task[agent] = len(self.task_log)
        self.task_log.append([agent, goal, self.t, -1])

    # Dynamics ------------------------------------------------------------------------
    def next_states(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The states a joint action leads to; IllegalMove if it breaks a rule."""
        actions = np.asarray(actions)
        if actions.shape != (self.num_agents,):
            raise IllegalMove(
                f"joint action has shape {actions.shape}, expected ({self.num_agents},)"
            )
        v1, o1 = self.model.transition(self.map.nbr, self.pos, self.ori, actions)
        errors = []
        for i in np.flatnonzero(v1 < 0)[:10]:
            r, c = self.map.cells[self.pos[i]]
            a = int(actions[i])
            name = self.model.actions[a] if 0 <= a < self.model.num_actions else f"code {a}"
            errors.append(
                f"illegal action: agent {i} at ({r}, {c}) o={self.ori[i]} takes {name} "
                f"at t={self.t} into a blocked cell or unknown action"
            )
        if not errors:
            errors = collision_violations(self.model, self.map, self.pos, v1, self.t)
        if errors:
            raise IllegalMove("; ".join(errors))
        return v1, o1

    def step(self, actions: np.ndarray) -> np.ndarray:
        """Apply a legal joint action; returns the agents that finished a goal (bool [N])."""
        v1, o1 = self.next_states(actions)
        waited = (v1 == self.pos) & (o1 == self.ori)
        np.add.at(self.wait_count, self.pos[waited], 1)
        self.just_moved = not waited.all()
        self.pos, self.ori = v1, o1
        self.t += 1
        np.add.at(self.occupancy, self.pos, 1)
        arrived = self.pos == self.goal
        self.just_finished = arrived
        for i in np.flatnonzero(arrived):
            self.task_log[self.open_task[i]][3] = self.t
            self.finished += 1
            self.finished_per_agent[i] += 1
            self._assign(int(i))
        self._moved.append(self.just_moved)
        if self.keep_history:
            self._history_pos.append(self.pos.copy())
            self._history_ori.append(self.ori.copy())
        return arrived

    @property
    def state_ids(self) -> np.ndarray:
        """Each agent's state as the heuristic tables index it: ``4 * pos + ori`` where
        the model rotates, else ``pos``."""
        return 4 * self.pos + self.ori if self.model.rotates else self.pos

    # Results -------------------------------------------------------------------------
    @property
    def throughput(self) -> float:
        """Finished goals per timestep so far."""
        return self.finished / self.t if self.t else 0.0

    @property
    def history(self) -> tuple[np.ndarray, np.ndarray]:
        """Vertices and orientations at every timestep so far: two arrays [t+1, N]."""
        if not self.keep_history:
            raise ValueError("this world keeps no history (it was made with keep_history=False)")
        return np.stack(self._history_pos), np.stack(self._history_ori)

    @property
    def moved(self) -> np.ndarray:
        """``bool [t]``: whether any agent changed vertex or orientation at timesteps 1..t."""
        return np.frombuffer(bytes(self._moved), dtype=np.bool_)

    def wait_fraction(self) -> float:
        """Share of agent-timesteps spent waiting (neither moving nor rotating)."""
        return float(self.wait_count.sum()) / (self.t * self.num_agents) if self.t else 0.0

    def to_trace(self) -> dict:
        """The whole discrete history as an lmapf-trace/1 document (architecture.md section 6)."""
        pos, ori = self.history
        rc = self.map.cells[pos]  # [T+1, N, 2]
        states = np.concatenate([rc, ori[..., None]], axis=2).tolist()
        tasks = [
            {
                "agent": agent,
                "goal": self.map.cells[goal].tolist(),
                "assigned": assigned,
                "finished": None if finished < 0 else finished,
            }
            for agent, goal, assigned, finished in self.task_log
        ]
        return {
            "format": TRACE_FORMAT,
            "model": self.model.name,
            "map": {
                "name": self.map.name,
                "height": self.map.height,
                "width": self.map.width,
                "grid": self.map.grid_lines(),
            },
            "num_agents": self.num_agents,
            "steps": self.t,
            "states": states,
            "tasks": tasks,
            "throughput": self.throughput,
        }
