"""The one timestep loop: a World and a planner, one committed timestep at a time.

Every run of the discrete world goes through :class:`Episode`: each seed of ``sjrl run``
(on the grid, and under physics as the executor's planning step), the bench timings, the
scoring of guidance graphs in CMA-ES and SERL, the training rollouts and the branches of
the headroom oracle. A timestep is: ask the planner (with the caller's proposals, if any),
time it, commit the joint move to the world (which checks it against the model). A
plug-in planner's illegal move is reported with its name, the timestep and the agents
(sjrl.planners.plugin).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from sjrl.errors import IllegalMove
from sjrl.grid import Map
from sjrl.guidance import HeuristicTable
from sjrl.planners import Planner, PluginPlanner, make_planner
from sjrl.planners.online import OnlineGuidance
from sjrl.world import World

# ``propose(episode)``: this timestep's proposals (None: the planner's own choice).
Propose = Callable[["Episode"], np.ndarray | None]
# ``after(episode, arrived)``: called after each timestep with the agents that finished a
# goal; a true result ends the run there.
After = Callable[["Episode", np.ndarray], bool | None]


class Episode:
    """``world`` driven by ``planner``. ``plan_s`` and ``world_s`` hold, per timestep run
    here, the seconds spent in ``planner.plan`` and in ``world.step``."""

    def __init__(self, world: World, planner: Planner | PluginPlanner) -> None:
        self.world, self.planner = world, planner
        self.plan_s: list[float] = []
        self.world_s: list[float] = []

    @classmethod
    def start(
        cls,
        map_: Map,
        model: str,
        agents: int,
        seed: int,
        planner: str,
        heuristic: HeuristicTable,
        guidance: np.ndarray,
        policy=None,
        tasks="uniform",
        online: OnlineGuidance | None = None,
        restart_after: int = 0,
        starts: tuple[np.ndarray, np.ndarray] | None = None,
        keep_history: bool = True,
    ) -> Episode:
        """A fresh world of ``agents`` agents and the planner called ``planner`` (a
        built-in's name or a plug-in's), both seeded with ``seed`` (``policy``: a learned
        planner's agent policy; ``online``: online guidance; ``restart_after``: random
        restarts of stuck agents; ``tasks``, ``starts`` and ``keep_history`` as for
        :class:`~sjrl.world.World`)."""
        world = World(map_, model, agents, seed, tasks, starts, keep_history)
        made = make_planner(planner, world, heuristic, guidance, seed, policy, online,
                            restart_after)  # fmt: skip
        return cls(world, made)

    def step(self, proposals: np.ndarray | None = None) -> np.ndarray:
        """Plan and commit one timestep; the agents that finished a goal."""
        t0 = time.perf_counter()
        actions = self.planner.plan(self.world, proposals)
        t1 = time.perf_counter()
        try:
            arrived = self.world.step(actions)
        except IllegalMove as err:
            if isinstance(self.planner, PluginPlanner):
                raise self.planner.illegal_move(self.world.t, err) from None
            raise
        self.plan_s.append(t1 - t0)
        self.world_s.append(time.perf_counter() - t1)
        return arrived

    def run(self, steps: int, propose: Propose | None = None, after: After | None = None):
        """Run ``steps`` timesteps; returns the episode. ``propose`` gives each timestep's
        proposals, ``after`` sees each timestep's result and may end the run early."""
        for _ in range(steps):
            arrived = self.step(None if propose is None else propose(self))
            if after is not None and after(self, arrived):
                break
        return self

    @property
    def throughput(self) -> float:
        """Finished goals per timestep so far."""
        return self.world.throughput
