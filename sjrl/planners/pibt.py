"""PIBT for the models that allow following (standard, rotation).

One PIBT search per timestep over all agents (priority inheritance and backtracking,
swaps rejected, rotation cycles allowed). Under ``rotation`` an agent whose next vertex
is not straight ahead rotates towards it instead, and every agent planned to follow it
waits (transitively), so the executed move stays legal.
"""

from __future__ import annotations

import numpy as np

from sjrl.kinematics import FW, W
from sjrl.planners.base import Planner
from sjrl.planners.common import hold_back, move_actions, occupancy, pibt_assign
from sjrl.world import World


class PIBT(Planner):
    name = "pibt"

    def _plan(self, world: World, proposals: np.ndarray | None) -> np.ndarray:
        pos, n, V = world.pos, world.num_agents, world.map.num_vertices
        order = self._advance_priorities(world)
        cand = self._candidates(world, proposals)
        occ_now = occupancy(pos, V)
        occ_next = np.full(V, -1, dtype=np.int64)
        nxt = np.full(n, -1, dtype=np.int64)
        blocked = np.zeros(V, dtype=np.bool_)
        pibt_assign(order, pos, cand, occ_now, occ_next, blocked, nxt, False)
        actions = move_actions(pos, world.ori, nxt, world.map.nbr, self.rotates)
        if self.rotates:
            moving = actions == FW
            hold_back(pos, nxt, moving, occ_now)
            actions[(actions == FW) & ~moving] = W
        return actions
