"""Synchronized Causal PIBT for the robust models (r2, robust): NORL of the seed paper.

Each agent is FREE (idle) or BUSY with an adjacent subgoal vertex. Every timestep FREE
agents choose subgoals by PIBT with priority inheritance, treating the current and
subgoal vertices of BUSY agents as obstacles, rejecting swaps and any move that closes a
cycle back into the root agent's vertex. Then every agent takes one greedy action towards
its subgoal: rotate until facing it, wait while it is occupied, else move forward. Since
nobody enters an occupied vertex, no following collision can arise, and since subgoals
are distinct no two agents meet on a vertex.
"""

from __future__ import annotations

import numpy as np

from sjrl.planners.base import Planner
from sjrl.planners.common import greedy_actions, occupancy, pibt_assign
from sjrl.world import World


class CausalPIBT(Planner):
    name = "causal_pibt"

    def __init__(self, world: World, heuristic, guidance, seed=0, policy=None):
        super().__init__(world, heuristic, guidance, seed, policy)
        # An agent is FREE when it stands on its subgoal, BUSY otherwise.
        self.subgoal = world.pos.copy()

    def free(self, world: World) -> np.ndarray:
        """FREE agents (on their subgoal) choose; BUSY ones keep going."""
        return self.subgoal == world.pos

    def _plan(self, world: World, proposals: np.ndarray | None) -> np.ndarray:
        pos, V = world.pos, world.map.num_vertices
        order = self._advance_priorities(world)
        cand = self._candidates(world, proposals)
        busy = self.subgoal != pos
        occ_now = occupancy(pos, V)
        blocked = np.zeros(V, dtype=np.bool_)
        blocked[pos[busy]] = True
        blocked[self.subgoal[busy]] = True
        occ_next = np.full(V, -1, dtype=np.int64)
        nxt = np.where(busy, self.subgoal, -1)
        pibt_assign(order, pos, cand, occ_now, occ_next, blocked, nxt, True)
        self.subgoal = nxt
        actions = np.empty(world.num_agents, dtype=np.int64)
        greedy_actions(pos, world.ori, nxt, occ_now, world.map.nbr, self.rotates, actions)
        return actions
