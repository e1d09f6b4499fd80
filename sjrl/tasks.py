"""Lifelong goal streams: every agent always holds one goal vertex.

A stream answers ``next_goal(agent, current_vertex)`` with the agent's next goal, never the
vertex it stands on. Streams are deterministic given their generator or file. The League
of Robot Runners streams (:class:`RevealedTasks` of the 2023 kit, :class:`TaskPool` of v3)
also keep per-task bookkeeping for the LoRR output files (sjrl.lorr, docs/lorr.md).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from sjrl.errors import MapError
from sjrl.grid import Map
from sjrl.registry import LORR_STRATEGIES


class GoalStream(Protocol):
    def next_goal(self, agent: int, current: int) -> int: ...


class UniformGoals:
    """Goals drawn uniformly over the free vertices other than the agent's own."""

    def __init__(self, num_vertices: int, rng: np.random.Generator) -> None:
        if num_vertices < 2:
            raise ValueError("uniform goals need at least two free vertices")
        self.num_vertices = num_vertices
        self.rng = rng

    def next_goal(self, agent: int, current: int) -> int:
        # Drawing from V-1 values and skipping `current` is uniform over the others.
        g = int(self.rng.integers(self.num_vertices - 1))
        return g + 1 if g >= current else g


class GoalsFromFile:
    """Goals taken in file order by whichever agent needs one next (a shared queue).

    The file lists one goal per line as ``row col`` (blank lines and ``#`` comments are
    ignored). A goal equal to the requesting agent's own vertex is skipped; when the list
    runs out it starts again from the top.
    """

    def __init__(self, path: str | Path, map_: Map) -> None:
        path = Path(path)
        try:
            lines = path.read_text().splitlines()
        except OSError as err:
            raise ValueError(f"{path}: cannot read task file ({err.strerror})") from None
        goals = []
        for lineno, line in enumerate(lines, 1):
            text = line.split("#", 1)[0].strip()
            if not text:
                continue
            try:
                row, col = (int(x) for x in text.split())
                goals.append(map_.vertex(row, col))
            except (ValueError, MapError) as err:
                reason = err if isinstance(err, MapError) else "expected 'row col'"
                raise ValueError(f"{path}:{lineno}: bad task line {line!r}: {reason}") from None
        if len(set(goals)) < 2:
            raise ValueError(f"{path}: a task file needs at least two distinct goals")
        self.goals = goals
        self.cursor = 0

    def next_goal(self, agent: int, current: int) -> int:
        while True:
            g = self.goals[self.cursor % len(self.goals)]
            self.cursor += 1
            if g != current:
                return g


# League of Robot Runners task assignment (sjrl.lorr, docs/lorr.md) ---------------------
@dataclass
class TaskRecord:
    """The history of one LoRR task, in timesteps (-1: has not happened yet).

    ``errands`` are vertices, done in order; the task finishes with its last errand.
    ``assigned`` is when the task was given to ``agent`` (a 2023 task: when it entered the
    agent's revealed queue), ``started`` when its first errand became the agent's goal.
    """

    id: int
    errands: tuple[int, ...]
    release: int
    agent: int = -1
    assigned: int = -1
    started: int = -1
    done: list[int] = field(default_factory=list)

    @property
    def finished(self) -> int:
        """When the last errand was done, or -1."""
        return self.done[-1]


@dataclass
class _Task:
    """A task as a stream keeps it: times as indices of the stream's answers ("calls")."""

    errands: tuple[int, ...]
    release_call: int
    agent: int = -1
    assign_call: int = -1
    start_call: int = -1
    next: int = 0  # the errand the agent works on


class _LorrStream:
    """Bookkeeping shared by the LoRR streams.

    The world logs every answer of ``next_goal`` as one task_log row, in order (World._assign),
    so the k-th answer's row holds its agent, the timestep it was given and when it was
    finished; the streams keep only answer indices and :meth:`records` turns them into
    timesteps. Errands at the cell the agent already stands on are done on the spot (the
    world needs a goal elsewhere); they are recorded at the timestep of that answer.
    """

    def __init__(self, cells: np.ndarray) -> None:
        self.cells = np.asarray(cells)  # [V, 2] (row, col) per vertex
        self.tasks: dict[int, _Task] = {}
        self.calls = 0
        self._answers: list[tuple[int, int]] = []  # (task id, errand) per answer
        self._on_the_spot: list[tuple[int, int, int]] = []  # (task id, errand, answer)

    def _answer(self, task_id: int) -> int:
        task = self.tasks[task_id]
        self._answers.append((task_id, task.next))
        return task.errands[task.next]

    def records(self, task_log: Sequence[Sequence[int]]) -> list[TaskRecord]:
        """Every task revealed so far, in id order, timed by the world's ``task_log``."""
        if len(task_log) != len(self._answers):
            raise ValueError(
                f"the task stream gave {len(self._answers)} goals but the world logged "
                f"{len(task_log)}: records() needs the task_log of the world that used it"
            )

        def when(call: int) -> int:
            return -1 if call < 0 else int(task_log[call][2])

        out = {
            tid: TaskRecord(tid, task.errands, when(task.release_call), task.agent,
                            when(task.assign_call), when(task.start_call),
                            [-1] * len(task.errands))
            for tid, task in sorted(self.tasks.items())
        }  # fmt: skip
        for call, (tid, errand) in enumerate(self._answers):
            out[tid].done[errand] = int(task_log[call][3])
        for tid, errand, call in self._on_the_spot:
            out[tid].done[errand] = when(call)
        return list(out.values())


class RevealedTasks(_LorrStream):
    """The 2023 LoRR kit's task assignment: each agent holds ``reveal`` revealed tasks and
    works on the first; a finished task is replaced by the next one for that agent.

    ``order="roundrobin"`` (the kit's InfAssignSystem): agent k's j-th task is
    ``goals[(j * N + k) % len(goals)]``. ``order="greedy"``: agents take the next task of
    the file in the order they ask (the kit stops when the file runs out; here the file
    starts again from the top). Task ids count the tasks in the order they are revealed.
    """

    def __init__(
        self,
        goals: Sequence[int],
        num_agents: int,
        cells: np.ndarray,
        reveal: int = 1,
        order: str = "roundrobin",
    ) -> None:
        super().__init__(cells)
        if order not in LORR_STRATEGIES:
            raise ValueError(f"unknown task order {order!r}")
        if not goals or reveal < 1:
            raise ValueError("revealed tasks need a non-empty task list and reveal >= 1")
        self.goals = [int(g) for g in goals]
        self.num_agents, self.reveal, self.order = num_agents, reveal, order
        self.queue: list[deque[int]] = [deque() for _ in range(num_agents)]
        self.taken = np.zeros(num_agents, dtype=np.int64)  # j: tasks each agent was given
        self.cursor = 0  # the next file line for "greedy"
        self.working = np.zeros(num_agents, dtype=bool)  # whether queue[k][0] is the goal

    def _cycle(self) -> int:
        """How many tasks an agent may skip before its tasks repeat."""
        m = len(self.goals)
        return m if self.order == "greedy" else m // math.gcd(self.num_agents, m)

    def _refill(self, agent: int, call: int) -> None:
        queue = self.queue[agent]
        while len(queue) < self.reveal:
            if self.order == "roundrobin":
                line = int(self.taken[agent]) * self.num_agents + agent
            else:
                line, self.cursor = self.cursor, self.cursor + 1
            self.taken[agent] += 1
            tid = len(self.tasks)
            self.tasks[tid] = _Task((self.goals[line % len(self.goals)],), call, agent, call)
            queue.append(tid)

    def next_goal(self, agent: int, current: int) -> int:
        call, self.calls = self.calls, self.calls + 1
        queue = self.queue[agent]
        if self.working[agent]:
            queue.popleft()  # the world asks again once the goal is finished
        for _ in range(self._cycle() + 1):
            self._refill(agent, call)
            task = self.tasks[queue[0]]
            task.start_call = call
            if task.errands[0] != current:
                self.working[agent] = True
                return self._answer(queue[0])
            self._on_the_spot.append((queue.popleft(), 0, call))
        raise ValueError(f"every task the {self.order} order gives agent {agent} is the cell "
                         "it stands on; the task file needs other cells")  # fmt: skip


class TaskPool(_LorrStream):
    """The LoRR v3 task pool with sjrl's default scheduler.

    ``int(reveal * N)`` tasks are revealed in file order (the file starts again from the
    top when it runs out) and one more whenever one finishes, as the kit does. A free
    agent takes, greedily, the revealed unassigned task whose first errand is nearest to
    it (Manhattan distance; ties go to the lowest task id) and keeps it until its last
    errand is done. Agents that finish at one timestep choose in the order the world asks
    (agent index order), each after its own finished task's replacement was revealed.
    """

    def __init__(
        self, tasks: Sequence[Sequence[int]], num_agents: int, cells: np.ndarray, reveal: float
    ) -> None:
        super().__init__(cells)
        self.lines = [tuple(int(v) for v in task) for task in tasks]
        if not self.lines or not all(self.lines):
            raise ValueError("a task pool needs a non-empty list of non-empty tasks")
        self.size = int(reveal * num_agents)  # the kit's float-to-int truncation
        if self.size < num_agents:
            raise ValueError(
                f"a pool of {self.size} tasks leaves some of {num_agents} agents without one"
            )
        self.open = 0  # revealed, not finished
        self.current = np.full(num_agents, -1, dtype=np.int64)
        # The unassigned revealed tasks: the first `free` entries, in no particular order
        # (taking one moves the last entry into its place), with their first errands' cells.
        self.free = 0
        self.free_ids = np.zeros(self.size, dtype=np.int64)
        self.free_rows = np.zeros(self.size, dtype=np.int64)
        self.free_cols = np.zeros(self.size, dtype=np.int64)

    def _reveal(self, call: int) -> None:
        while self.open < self.size:
            tid = len(self.tasks)
            self.tasks[tid] = _Task(self.lines[tid % len(self.lines)], call)
            self.open += 1
            k, self.free = self.free, self.free + 1
            self.free_ids[k] = tid
            self.free_rows[k], self.free_cols[k] = self.cells[self.tasks[tid].errands[0]]

    def _take_nearest(self, agent: int, current: int, call: int) -> int:
        n = self.free
        row, col = self.cells[current]
        distance = np.abs(self.free_rows[:n] - row) + np.abs(self.free_cols[:n] - col)
        nearest = np.flatnonzero(distance == distance.min())
        k = int(nearest[np.argmin(self.free_ids[nearest])])  # ties: the lowest task id
        tid = int(self.free_ids[k])
        last = n - 1
        for column in (self.free_ids, self.free_rows, self.free_cols):
            column[k] = column[last]
        self.free = last
        task = self.tasks[tid]
        task.agent, task.assign_call, task.start_call = agent, call, call
        self.current[agent] = tid
        return tid

    def _errand_done(self, agent: int, call: int) -> None:
        task = self.tasks[int(self.current[agent])]
        task.next += 1
        if task.next == len(task.errands):
            self.open -= 1
            self.current[agent] = -1
            self._reveal(call)

    def next_goal(self, agent: int, current: int) -> int:
        call, self.calls = self.calls, self.calls + 1
        self._reveal(call)
        if self.current[agent] >= 0:
            self._errand_done(agent, call)  # the world asks again once the goal is done
        for _ in range(len(self.lines) + 1):
            if self.current[agent] < 0:
                self._take_nearest(agent, current, call)
            tid = int(self.current[agent])
            task = self.tasks[tid]
            while self.current[agent] == tid and task.errands[task.next] == current:
                self._on_the_spot.append((tid, task.next, call))
                self._errand_done(agent, call)
            if self.current[agent] == tid:
                return self._answer(tid)
        raise ValueError(f"every task agent {agent} takes lies on the cell it stands on; "
                         "the task file needs other cells")  # fmt: skip
