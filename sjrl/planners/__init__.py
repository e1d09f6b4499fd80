"""Discrete planners: ``plan(world) -> actions[N]`` for one timestep (DESIGN.md section 5)."""

from __future__ import annotations

from sjrl.planners.base import Planner
from sjrl.planners.causal_pibt import CausalPIBT
from sjrl.planners.pibt import PIBT
from sjrl.planners.shields import NACS, NVCS
from sjrl.scenario import LEARNED_PLANNERS

PLANNER_CLASSES: dict[str, type[Planner]] = {p.name: p for p in (CausalPIBT, NVCS, NACS, PIBT)}


def make_planner(name: str, world, heuristic, guidance, seed: int = 0, policy=None) -> Planner:
    """The planner called ``name`` for ``world``; ValueError for unknown names or models.

    The learned planners (sarl, serl, sjrl, cmaes) are Causal PIBT with a trained agent
    ``policy`` (sjrl.learn.policy.AgentPolicy, or None) and a trained ``guidance`` graph;
    nvcs and nacs with a ``policy`` take its proposals (the shield ablation).
    """
    if name in LEARNED_PLANNERS or policy is not None:
        from sjrl.learn.policy import learned_planner  # torch only when asked for

        return learned_planner(name, world, heuristic, guidance, seed, policy)
    try:
        cls = PLANNER_CLASSES[name]
    except KeyError:
        raise ValueError(
            f"unknown planner {name!r} (planners: {', '.join(PLANNER_CLASSES)})"
        ) from None
    return cls(world, heuristic, guidance, seed)


__all__ = ["PLANNER_CLASSES", "Planner", "make_planner"]
