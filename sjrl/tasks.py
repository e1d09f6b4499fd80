"""Lifelong goal streams: every agent always holds one goal vertex.

A stream answers ``next_goal(agent, current_vertex)`` with the agent's next goal, never the
vertex it stands on. Streams are deterministic given their generator or file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from sjrl.errors import MapError
from sjrl.grid import Map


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
