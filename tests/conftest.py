"""Shared helpers for the discrete-core tests: hand-placed worlds and planner runs.

``World`` has no public way to put agents on chosen cells, so :func:`hand_world` builds a
world normally and then overwrites the state that ``World.reset`` creates (positions,
orientations, goal stream, task log, counters, history), exactly as ``reset`` would have
left it had the random draw produced those cells.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest

from sjrl import guidance
from sjrl.grid import Map
from sjrl.guidance import HeuristicTable
from sjrl.planners import make_planner
from sjrl.world import World

Cell = tuple[int, int]


class ScriptedGoals:
    """A goal stream that hands agent i the cells of ``goals[i]`` in turn (cycling).

    A goal equal to the agent's current vertex is skipped, as every stream must.
    """

    def __init__(self, map_: Map, goals: Sequence[Sequence[Cell]]) -> None:
        self.goals = [[map_.vertex(r, c) for r, c in seq] for seq in goals]
        self.cursor = [0] * len(goals)

    def next_goal(self, agent: int, current: int) -> int:
        seq = self.goals[agent]
        for _ in range(len(seq)):
            g = seq[self.cursor[agent] % len(seq)]
            self.cursor[agent] += 1
            if g != current:
                return g
        raise AssertionError(f"scripted goals of agent {agent} are all its current vertex")


def hand_world(
    text: str,
    model: str,
    starts: Sequence[Cell],
    goals: Sequence[Cell | Sequence[Cell]],
    oris: Sequence[int] | None = None,
) -> World:
    """A world on ``Map.from_text(text)`` with agents on ``starts`` and scripted goals.

    ``goals[i]`` is one cell or a sequence of cells (agent i's goals in order, cycling);
    one cell g stands for ``[g, starts[i]]``: after its goal the agent heads back.
    Orientations default to 0 (East); they must be 0 for vertex models.
    """
    map_ = Map.from_text(text)
    n = len(starts)
    world = World(map_, model, n, seed=0)
    seqs = [
        [g, s] if isinstance(g[0], int) else list(g) for g, s in zip(goals, starts, strict=True)
    ]
    world.goal_stream = ScriptedGoals(map_, seqs)
    world.pos = np.array([map_.vertex(r, c) for r, c in starts], dtype=np.int64)
    assert len(set(world.pos.tolist())) == n, "hand-placed agents must start on distinct cells"
    world.ori = np.array(oris if oris is not None else [0] * n, dtype=np.int64)
    world.occupancy[:] = 0
    np.add.at(world.occupancy, world.pos, 1)
    world.wait_count[:] = 0
    world.task_log = []
    for i in range(n):
        world._assign(i)
    world._history_pos = [world.pos.copy()]
    world._history_ori = [world.ori.copy()]
    return world


def planner_for(name: str, world: World, seed: int = 0, w: np.ndarray | None = None):
    """The planner ``name`` with uniform guidance and its heuristic table."""
    w = guidance.uniform(world.map) if w is None else w
    table = HeuristicTable(world.map, w, rotations=world.model.rotates)
    return make_planner(name, world, table, w, seed)


def run(
    world: World,
    planner,
    steps: int,
    proposals: Callable[[World], np.ndarray] | None = None,
    until: Callable[[World], bool] | None = None,
) -> list[np.ndarray]:
    """Plan and step ``steps`` times (World.step raises on any illegal joint move).

    Returns the joint actions taken. Stops early once ``until(world)`` holds.
    """
    taken = []
    for _ in range(steps):
        p = proposals(world) if proposals is not None else None
        actions = planner.plan(world, p) if p is not None else planner.plan(world)
        world.step(actions)
        taken.append(np.asarray(actions).copy())
        if until is not None and until(world):
            break
    return taken


def first_goal_times(world: World) -> list[int | None]:
    """The timestep at which each agent finished its first goal (None while open)."""
    out: list[int | None] = [None] * world.num_agents
    for agent, _goal, assigned, finished in world.task_log:
        if assigned == 0 and finished >= 0:
            out[agent] = finished
    return out


def cells(world: World, pos: np.ndarray | None = None) -> list[Cell]:
    pos = world.pos if pos is None else pos
    return [tuple(int(x) for x in world.map.cells[v]) for v in pos]


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    """Run ``sjrl`` in-process; (exit code, stdout, stderr)."""
    from sjrl import cli

    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code: int, err: str, *fragments: str) -> None:
    """Exit code 2 and one ``sjrl: error:`` line, without a traceback, naming fragments."""
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("sjrl: error: ")
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])


# A tiny grid scenario (three seeds, seconds) and a tiny physical one, for command tests.
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
"""The first bytes of every PNG file."""

TINY = """\
[map]
generator = "random:10x10,0.1,seed=1"

[agents]
count = 8

[planner]
guidance = "expert"

[run]
steps = 30
seeds = [0, 1, 2]
"""

PHYSICS = """\
[map]
generator = "warehouse:rows=1,cols=2"

[agents]
count = 6

[run]
steps = 16
seeds = 1

[execution]
mode = "physics"
"""


# The figures that `sjrl run --json` reports under "physical" (docs/cli.md).
PHYSICAL_KEYS = (
    "fidelity", "goals_per_min", "throughput_per_nominal_step", "grid_throughput",
    "executed_over_planned", "min_clearance_m", "time_below_clearance_s", "contacts",
    "near_misses", "adg_wait_s", "realtime_factor",
)  # fmt: skip


@pytest.fixture
def tiny(tmp_path) -> Path:
    """The tiny grid scenario as a file."""
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path
