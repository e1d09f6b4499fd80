"""A plug-in planner in a few dozen lines: greedy one-step moves for the rotation models.

Run it from the repository root (docs/bring_your_own.md):

    PYTHONPATH=docs/examples sjrl run --map random:16x16,0.1,seed=1 --agents 12 \\
        --model rotation --steps 100 --planner greedy_planner:Greedy

Each agent looks for the neighbour whose cost-to-go (from the run's heuristic table) is
lowest. Facing it, the agent moves forward if that cell is empty now and no other agent
has claimed it this timestep; not facing it, the agent rotates towards it; otherwise it
waits. Entering only cells that are empty now, one agent per cell, is legal under both
r2 and rotation, so the joint move is legal by construction. There is no priority or
negotiation: agents that want each other's cells wait for ever (a deadlock), which is why
the built-in planners exist.
"""

import numpy as np

FW, CR, CCR, W = 0, 1, 2, 3  # the rotation models' action codes (sjrl.kinematics)


class Greedy:
    models = ("r2", "rotation")  # the models it plans for

    def __init__(self, world, heuristic, guidance, seed):
        self.heuristic = heuristic  # cost-to-go tables h[goal][4 * vertex + orientation]
        self.rng = np.random.default_rng(seed)  # who wins a contested cell

    def plan(self, world, proposals):
        pos, ori, nbr = world.pos, world.ori, world.map.nbr
        h = self.heuristic.rows(world.goal)  # h.at(states): each agent's cost-to-go
        ahead = nbr[pos]  # [N, 4]: the neighbour towards E, S, W, N; -1 where blocked
        states = 4 * np.maximum(ahead, 0) + np.arange(4)  # facing d on the neighbour
        cost = np.where(ahead >= 0, h.at(states), np.inf)
        best = np.argmin(cost, axis=1)  # the direction to go

        actions = np.full(world.num_agents, W)
        taken = np.zeros(world.map.num_vertices, dtype=bool)
        taken[pos] = True  # cells held now: nobody may enter them (no following)
        for i in self.rng.permutation(world.num_agents):
            turn = (best[i] - ori[i]) % 4
            if turn == 0:
                target = ahead[i, best[i]]
                if target >= 0 and not taken[target]:
                    actions[i] = FW
                    taken[target] = True
            else:
                actions[i] = CCR if turn == 3 else CR
        return actions
