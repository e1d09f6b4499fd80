"""Discrete planners: ``plan(world) -> actions[N]`` per timestep (architecture.md section 5).

Besides the built-in planners, any class that follows the plug-in protocol runs under its
``package.module:Class`` name or an entry point's name (sjrl.planners.plugin).
"""

from __future__ import annotations

from sjrl.planners.base import Planner
from sjrl.planners.causal_pibt import CausalPIBT
from sjrl.planners.online import GuidanceAdapter, OnlineGuidance
from sjrl.planners.pibt import PIBT
from sjrl.planners.plugin import PluginPlanner, is_known, is_plugin
from sjrl.planners.plugin import make as make_plugin
from sjrl.planners.shields import NACS, NVCS
from sjrl.registry import LEARNED_PLANNERS

PLANNER_CLASSES: dict[str, type[Planner]] = {p.name: p for p in (CausalPIBT, NVCS, NACS, PIBT)}
# The search a learned planner runs its agent policy in, where it is not Causal PIBT:
# sillm is CS-PIBT, PIBT trying the policy's proposal first (sjrl.learn.imitation).
LEARNED_SEARCH = {"sillm": "pibt"}


def make_planner(
    name: str,
    world,
    heuristic,
    guidance,
    seed: int = 0,
    policy=None,
    online: OnlineGuidance | None = None,
    restart_after: int = 0,
) -> Planner | PluginPlanner:
    """The planner called ``name`` for ``world``; ValueError for unknown names or models.

    The learned planners (sarl, serl, sjrl, cmaes) are Causal PIBT with a trained agent
    ``policy`` (e.g. sjrl.learn.policy.AgentPolicy, or None) and a trained ``guidance``
    graph, sillm is PIBT with one (standard model); nvcs and nacs with a ``policy`` take
    its proposals (the shield ablation).
    ``online`` adapts the guidance graph to congestion as the run goes (planners.online);
    ``restart_after`` > 0 has agents stuck on a vertex that long try their candidates in
    random order (Planner._restart_noise). A plug-in (``package.module:Class`` or an entry
    point's name) is built by sjrl.planners.plugin and takes none of these options.
    """
    if restart_after < 0:
        raise ValueError(f"restart_after must be >= 0, got {restart_after}")
    if is_plugin(name) and is_known(name):
        if policy is not None or online is not None or restart_after:
            raise ValueError(
                f"plug-in planner {name} takes no agent policy, online guidance or restarts"
            )
        return make_plugin(name, world, heuristic, guidance, seed)
    kind = LEARNED_SEARCH.get(name, "causal_pibt") if name in LEARNED_PLANNERS else name
    try:
        cls = PLANNER_CLASSES[kind]
    except KeyError:
        known = ", ".join([*PLANNER_CLASSES, *LEARNED_PLANNERS])
        raise ValueError(
            f"unknown planner {name!r} (planners: {known}; or a plug-in package.module:Class)"
        ) from None
    if policy is not None and policy.proposes != cls.proposes:
        raise ValueError(
            f"this checkpoint's policy proposes {policy.proposes}, planner {name} takes "
            f"{cls.proposes}"
        )
    planner = cls(world, heuristic, guidance, seed, policy)
    planner.name = name  # runs and outputs name the learned planner, not its search
    if online is not None:
        planner.adapter = GuidanceAdapter(online, guidance, world.wait_count)
    planner.restart_after = restart_after
    return planner


__all__ = ["PLANNER_CLASSES", "Planner", "PluginPlanner", "make_planner"]
