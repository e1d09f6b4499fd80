"""A PettingZoo environment over the world: one learning agent per robot, any model.

::

    from sjrl.env import parallel_env

    env = parallel_env(map="empty:8x8", model="r2", agents=4, steps=64, shield="causal_pibt")
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample(obs[a]["action_mask"]) for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)

Agents are ``agent_0`` ... ``agent_{N-1}``, robot i of the world. Each observation is a
dict: ``observation`` the agent policy's local view (sjrl.learn.obs: ``float32 [7, 11,
11]``, obstacles, priorities, busy/free, four heuristic channels), ``candidates`` the
normalised cost-to-go through each candidate E, S, W, N, stay (``float32 [5]``) and
``action_mask`` (``int8``): 1 for the actions the model allows this agent alone, moves
into walls masked (other agents are not masked: resolving them is the shield's job).
The reward of an agent is the number of goals it finished at that step (0 or 1). Goals
are lifelong, so nobody terminates; every agent is truncated after ``steps`` timesteps.

Actions, with a ``shield`` (``causal_pibt``/``nvcs`` for r2 and robust, ``pibt`` for
standard and rotation: the built-in planners that take next-vertex proposals): the
candidate E, S, W, N (0-3) or stay (4) as a proposal of the next vertex, which the shield
planner turns into a legal joint move as it does a learned policy's (Causal PIBT only
asks FREE agents; a BUSY agent keeps going to its subgoal). Without a shield: the model's
own action codes (FW, CR, CCR, W for the rotation models, E, S, W, N, wait for the vertex
models), and the rule that makes a joint move legal is that agents whose moves clash wait:
two agents entering one vertex both wait, as do agents that would swap and, under r2 and
robust, an agent entering a vertex held at this timestep; waiting can cause new clashes,
so the rule repeats until none is left. Either way an action the mask forbids, or an
agent missing from the actions, stays or waits, and ``World.step`` checks every joint
move. Resets are seeded: ``reset(seed=s)`` starts the episode of seed ``s`` (the same
starts and goals as ``sjrl run`` with that seed), and a reset without a seed takes the
seed after the last one (the first: the ``seed`` argument).

``render()`` returns an RGB image ``uint8 [H * cell, W * cell, 3]``: obstacles dark,
agents coloured squares (a dark notch on the side they face, under rotation models) and
each agent's goal a small square of its colour.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

try:
    from gymnasium import spaces
    from pettingzoo import ParallelEnv
except ImportError as err:  # an optional extra
    raise ImportError(
        f"sjrl.env needs pettingzoo and gymnasium ({err}); install them with pip install "
        "'sjrl[env]'"
    ) from None

from sjrl.grid import Map, load_map
from sjrl.guidance import HeuristicTable, resolve
from sjrl.kinematics import Model, get_model
from sjrl.learn.obs import (
    BLOCKED_CANDIDATE,
    HEURISTIC_CLIP,
    NUM_CANDIDATES,
    NUM_CHANNELS,
    STAY,
    ObservationBuilder,
    action_mask,
    candidate_mask,
)
from sjrl.planners import PLANNER_CLASSES, make_planner
from sjrl.planners.common import update_priorities
from sjrl.registry import PLANNERS
from sjrl.scenario import Scenario, load_scenario
from sjrl.world import World

DEFAULTS = {"map": "empty:8x8", "model": "r2", "agents": 4, "steps": 128, "seed": 0}
# The planners that can shield an agent's proposals: those that take next vertices.
ENV_SHIELDS = tuple(n for n, cls in PLANNER_CLASSES.items() if cls.proposes == "vertices")
CELL_PIXELS = 8

_FREE, _BLOCKED, _NOTCH = (235, 235, 235), (60, 60, 60), (20, 20, 20)
_DELTAS = np.array([(0, 1), (1, 0), (0, -1), (-1, 0)])  # E, S, W, N as (row, col)
# Agent colours, repeated for larger fleets (the tab10 palette).
_PALETTE = np.array(
    [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
     (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)],
    dtype=np.uint8,
)  # fmt: skip


def parallel_env(
    map: str | Map | None = None,
    model: str | None = None,
    agents: int | None = None,
    steps: int | None = None,
    seed: int | None = None,
    shield: str | None = None,
    scenario: Scenario | str | Path | None = None,
    guidance: str | np.ndarray | None = None,
    render_mode: str = "rgb_array",
) -> SjrlParallelEnv:
    """The environment (see the module docstring). ``map`` is a shipped map's name, a
    ``.map`` file, a generator spec or a Map; ``scenario`` (a Scenario or a TOML file)
    gives the map, model, agent count and tasks, steps, first seed and guidance graph
    that the other arguments do not; without either the defaults are
    :data:`DEFAULTS`. ``guidance`` ("uniform", the default, "expert", a .npy file or an
    array ``w[V, 5]``) shapes the heuristic of the observations and the shield. ValueError
    (MapError, ScenarioError, GuidanceError) for unusable arguments."""
    given = {"map": map, "model": model, "agents": agents, "steps": steps, "seed": seed}
    tasks: Any = "uniform"
    if scenario is not None:
        s = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        base = {"map": s.map.spec(), "model": s.model, "agents": s.agents.count,
                "steps": s.run.steps, "seed": s.run.seeds[0]}  # fmt: skip
        guidance = s.planner.guidance if guidance is None else guidance
        tasks = s.agents.tasks
    else:
        base = DEFAULTS
    args = {key: base[key] if value is None else value for key, value in given.items()}
    return SjrlParallelEnv(
        **args, shield=shield, guidance="uniform" if guidance is None else guidance,
        tasks=tasks, render_mode=render_mode,
    )  # fmt: skip


class SjrlParallelEnv(ParallelEnv):
    """The world as a PettingZoo ParallelEnv; build it with :func:`parallel_env`.

    ``world`` is the current episode's World, ``planner`` its shield planner (None
    without a shield).
    """

    metadata = {"name": "sjrl_v0", "render_modes": ["rgb_array"], "is_parallelizable": True}

    def __init__(
        self,
        map: str | Map,
        model: str,
        agents: int,
        steps: int,
        seed: int,
        shield: str | None,
        guidance: str | Path | np.ndarray,
        tasks: Any = "uniform",
        render_mode: str = "rgb_array",
    ) -> None:
        self.map = map if isinstance(map, Map) else load_map(str(map))
        self.model: Model = get_model(model)
        for name, value in (("agents", agents), ("steps", steps)):
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if agents > self.map.num_vertices:
            raise ValueError(
                f"{agents} agents do not fit on {self.map.name} with {self.map.num_vertices} "
                "free cells"
            )
        if shield is not None and (shield not in ENV_SHIELDS or model not in PLANNERS[shield]):
            fits = [s for s in ENV_SHIELDS if model in PLANNERS[s]]
            raise ValueError(
                f"shield {shield!r} cannot shield model {model}; shields for {model}: "
                f"{', '.join(fits)} (or None)"
            )
        if render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.num_robots, self.steps, self.shield, self.tasks = agents, steps, shield, tasks
        self.guidance = (
            np.asarray(guidance, dtype=np.float64)
            if isinstance(guidance, np.ndarray)
            else resolve(str(guidance), self.map)
        )
        self.heuristic = HeuristicTable(self.map, self.guidance, self.model.rotates)
        self.builder = ObservationBuilder(self.map)
        self.possible_agents = [f"agent_{i}" for i in range(agents)]
        self.agents: list[str] = []
        self._index = {name: i for i, name in enumerate(self.possible_agents)}
        # With a shield the choices are the candidates E, S, W, N, stay; without, actions.
        self._choices = NUM_CANDIDATES if shield else self.model.num_actions
        self._stay = STAY if shield else self.model.wait
        view = self.builder.view
        self._observation_space = spaces.Dict({
            "observation": spaces.Box(-HEURISTIC_CLIP, HEURISTIC_CLIP,
                                      (NUM_CHANNELS, view, view), np.float32),
            "candidates": spaces.Box(-HEURISTIC_CLIP, BLOCKED_CANDIDATE, (NUM_CANDIDATES,),
                                     np.float32),
            "action_mask": spaces.MultiBinary(self._choices),
        })  # fmt: skip
        self._action_spaces = {a: spaces.Discrete(self._choices) for a in self.possible_agents}
        self._next_seed = seed
        self.world: World | None = None
        self.planner = None

    # Spaces (the same object every call, as PettingZoo asks) ------------------------------
    def observation_space(self, agent: str) -> spaces.Dict:
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._action_spaces[agent]

    # Episodes ----------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start the episode of ``seed`` (default: the seed after the last one)."""
        if seed is not None:
            self._next_seed = int(seed)
        self.seed = self._next_seed
        self._next_seed += 1
        self.world = World(self.map, self.model, self.num_robots, self.seed, self.tasks)
        if self.shield is not None:
            self.planner = make_planner(self.shield, self.world, self.heuristic,
                                        self.guidance, self.seed)  # fmt: skip
            self._priority = self.planner.priority
        else:
            # PIBT priorities for the observation's priority channel, seeded like a
            # planner's (a shield keeps its own).
            rng = np.random.default_rng([self.seed, 0x5EED])
            self._priority = rng.permutation(self.num_robots) / self.num_robots
        self.agents = list(self.possible_agents)
        return self._observe(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]):
        """One timestep for every live agent (see the module docstring)."""
        if not self.agents:
            raise RuntimeError("the episode is over (every agent truncated): call reset()")
        world = self.world
        choice = np.full(self.num_robots, self._stay, dtype=np.int64)
        for name, action in actions.items():
            if name not in self._index:
                last = self.possible_agents[-1]
                raise ValueError(f"unknown agent {name!r} (agents: agent_0 ... {last})")
            a = int(action)
            if not 0 <= a < self._choices:
                raise ValueError(f"{name}: action {a} is not in 0..{self._choices - 1}")
            choice[self._index[name]] = a
        allowed = self._allowed[np.arange(self.num_robots), choice]  # as last observed
        choice = np.where(allowed, choice, self._stay)
        if self.planner is not None:
            ahead = world.map.nbr[world.pos, np.minimum(choice, 3)]
            proposals = np.where(choice == STAY, world.pos, ahead)
            joint = self.planner.plan(world, proposals)
            self._priority = self.planner.priority
        else:
            joint = self._without_clashes(choice)
        arrived = world.step(joint)
        if self.planner is None:
            update_priorities(self._priority, arrived)
        names = self.agents
        rewards = {a: float(arrived[self._index[a]]) for a in names}
        truncated = world.t >= self.steps
        observations = self._observe()
        terminations = dict.fromkeys(names, False)
        truncations = dict.fromkeys(names, truncated)
        infos = {a: {} for a in names}
        if truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def _without_clashes(self, actions: np.ndarray) -> np.ndarray:
        """The no-shield rule: agents whose moves clash wait, until no clash is left (each
        round stops at least one more mover, so it ends)."""
        world, model = self.world, self.model
        pos, V = world.pos, world.map.num_vertices
        holder = np.full(V, -1, dtype=np.int64)
        holder[pos] = np.arange(pos.size)
        actions = actions.copy()
        while True:
            v1, _ = model.transition(world.map.nbr, pos, world.ori, actions)
            moving = v1 != pos
            clash = moving & (np.bincount(v1, minlength=V)[v1] > 1)
            held = holder[v1]
            enters_held = moving & (held >= 0)
            if model.forbid_following:
                clash |= enters_held
            elif model.forbid_swaps:
                clash |= enters_held & (v1[np.maximum(held, 0)] == pos)
            if not clash.any():
                return actions
            actions[clash] = model.wait

    # Observations ------------------------------------------------------------------------
    def _mask(self) -> np.ndarray:
        """``bool [N, choices]``: the choices each agent has on its own."""
        if self.planner is None and self.model.rotates:
            return action_mask(self.world)
        return candidate_mask(self.world)  # candidates; the vertex models' codes alike

    def _observe(self) -> dict[str, dict[str, np.ndarray]]:
        world = self.world
        h = self.heuristic.rows(world.goal)
        if self.planner is not None:
            busy = ~self.planner.free(world)
        else:
            busy = np.zeros(self.num_robots, dtype=bool)
        views = self.builder.build(world, h, busy, self._priority)
        cand = self.builder.candidate_features(world, h, self.guidance)
        self._allowed = self._mask()
        mask = self._allowed.astype(np.int8)
        return {
            name: {"observation": views[i], "candidates": cand[i], "action_mask": mask[i]}
            for i, name in enumerate(self.possible_agents)
        }

    # Rendering ---------------------------------------------------------------------------
    def render(self) -> np.ndarray:
        """The current state as an RGB image ``uint8 [H * cell, W * cell, 3]``."""
        if self.world is None:
            raise RuntimeError("call reset() before render()")
        s, world = CELL_PIXELS, self.world
        grid = np.where(self.map.blocked[..., None], np.uint8(_BLOCKED), np.uint8(_FREE))
        image = np.repeat(np.repeat(grid.astype(np.uint8), s, axis=0), s, axis=1)
        colours = _PALETTE[np.arange(self.num_robots) % len(_PALETTE)]
        q = s // 4
        for i in range(self.num_robots):
            r, c = self.map.cells[world.goal[i]] * s
            image[r + s // 2 - q : r + s // 2 + q, c + s // 2 - q : c + s // 2 + q] = colours[i]
        for i in range(self.num_robots):
            r, c = self.map.cells[world.pos[i]] * s
            image[r + 1 : r + s - 1, c + 1 : c + s - 1] = colours[i]
            if self.model.rotates:  # a 2x2 notch on the side the robot faces
                dr, dc = _DELTAS[world.ori[i]]
                nr, nc = r + s // 2 + dr * (s // 2 - 2) - 1, c + s // 2 + dc * (s // 2 - 2) - 1
                image[nr : nr + 2, nc : nc + 2] = _NOTCH
        return image

    def close(self) -> None:
        """Nothing to release (no window)."""


__all__ = ["DEFAULTS", "ENV_SHIELDS", "SjrlParallelEnv", "parallel_env"]
