"""Discrete planners: ``plan(world) -> actions[N]`` per timestep (architecture.md section 5)."""

from __future__ import annotations

from sjrl.planners.base import Planner
from sjrl.planners.causal_pibt import CausalPIBT
from sjrl.planners.online import GuidanceAdapter, OnlineGuidance
from sjrl.planners.pibt import PIBT
from sjrl.planners.shields import NACS, NVCS
from sjrl.registry import LEARNED_PLANNERS

PLANNER_CLASSES: dict[str, type[Planner]] = {p.name: p for p in (CausalPIBT, NVCS, NACS, PIBT)}


def make_planner(
    name: str,
    world,
    heuristic,
    guidance,
    seed: int = 0,
    policy=None,
    online: OnlineGuidance | None = None,
    restart_after: int = 0,
) -> Planner:
    """The planner called ``name`` for ``world``; ValueError for unknown names or models.

    The learned planners (sarl, serl, sjrl, cmaes) are Causal PIBT with a trained agent
    ``policy`` (e.g. sjrl.learn.policy.AgentPolicy, or None) and a trained ``guidance``
    graph; nvcs and nacs with a ``policy`` take its proposals (the shield ablation).
    ``online`` adapts the guidance graph to congestion as the run goes (planners.online);
    ``restart_after`` > 0 has agents stuck on a vertex that long try their candidates in
    random order (Planner._restart_noise).
    """
    if restart_after < 0:
        raise ValueError(f"restart_after must be >= 0, got {restart_after}")
    kind = "causal_pibt" if name in LEARNED_PLANNERS else name
    try:
        cls = PLANNER_CLASSES[kind]
    except KeyError:
        known = ", ".join([*PLANNER_CLASSES, *LEARNED_PLANNERS])
        raise ValueError(f"unknown planner {name!r} (planners: {known})") from None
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


__all__ = ["PLANNER_CLASSES", "Planner", "make_planner"]
