"""Naive priority collision shields of the seed paper's ablation (NVCS, NACS).

Each agent proposes a next step on its own — the best vertex (NVCS) or the best primitive
action (NACS) by the heuristic, or a learned policy's choice through ``proposals`` — and a
shield lets agents through in priority order: an agent may enter a vertex only if it is
empty now (the robust constraint) and not entered by a higher-priority agent; otherwise
it waits. There is no priority inheritance, so head-on conflicts are never resolved.
"""

from __future__ import annotations

import numpy as np

from sjrl.kinematics import CCR, CR, FW, W
from sjrl.planners.base import Planner
from sjrl.planners.common import move_actions, occupancy, shield_entries
from sjrl.world import World


class _Shield(Planner):
    """The shield both naive planners share; subclasses make the proposals."""

    def _shielded(self, world: World, order: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The proposed joint action with every entry the shield refuses turned into a wait."""
        v1, _ = world.model.transition(world.map.nbr, world.pos, world.ori, actions)
        # A proposal into a wall (v1 == -1) is infeasible: it becomes a wait as well.
        enters = (v1 != world.pos) & (v1 >= 0)
        shield_entries(order, v1, occupancy(world.pos, world.map.num_vertices), enters)
        return np.where((v1 != world.pos) & ~enters, world.model.wait, actions)

    def _vertex_proposals(self, world: World, proposals: np.ndarray | None) -> np.ndarray:
        target = self._candidates(world, proposals)[:, 0]
        return move_actions(world.pos, world.ori, target, world.map.nbr, self.rotates)


class NVCS(_Shield):
    """Naive vertex-based shield: proposals are next vertices."""

    name = "nvcs"

    def _plan(self, world: World, proposals: np.ndarray | None) -> np.ndarray:
        order = self._advance_priorities(world)
        return self._shielded(world, order, self._vertex_proposals(world, proposals))


class NACS(_Shield):
    """Naive action-based shield: proposals are the model's action codes."""

    name = "nacs"
    proposes = "actions"

    def _plan(self, world: World, proposals: np.ndarray | None) -> np.ndarray:
        order = self._advance_priorities(world)
        if proposals is not None:
            actions = np.asarray(proposals, dtype=np.int64)
        elif self.rotates:
            actions = self._best_rotation_actions(world)
        else:  # without rotations the best action is the move to the best vertex
            actions = self._vertex_proposals(world, None)
        return self._shielded(world, order, actions)

    def _best_rotation_actions(self, world: World) -> np.ndarray:
        """Per agent, the action minimising its cost plus the heuristic of the next state."""
        keys = action_keys(world, self.heuristic, self.guidance)
        keys += self.rng.random(keys.shape) * 1e-3
        return np.argmin(keys, axis=1)


def action_keys(world: World, heuristic, w: np.ndarray) -> np.ndarray:
    """``float [N, 4]`` over FW, CR, CCR, W (rotating models): each action's cost plus the
    heuristic of the state it leads to; FW into a wall is inf."""
    pos, ori = world.pos, world.ori
    h = heuristic.rows(world.goal)
    ahead = world.map.nbr[pos, ori]
    keys = np.empty((world.num_agents, 4))
    safe = np.where(ahead >= 0, ahead, pos)  # not vertex 0: see candidate_order
    keys[:, FW] = np.where(ahead >= 0, w[pos, ori] + h.at(4 * safe + ori), np.inf)
    keys[:, CR] = w[pos, 4] + h.at(4 * pos + (ori + 1) % 4)
    keys[:, CCR] = w[pos, 4] + h.at(4 * pos + (ori + 3) % 4)
    keys[:, W] = w[pos, 4] + h.at(4 * pos + ori)
    return keys
