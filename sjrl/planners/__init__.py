"""Discrete planners: ``plan(world) -> actions[N]`` per timestep (architecture.md section 5)."""

from __future__ import annotations

from sjrl.planners.base import Planner
from sjrl.planners.causal_pibt import CausalPIBT
from sjrl.planners.pibt import PIBT
from sjrl.planners.shields import NACS, NVCS
from sjrl.registry import LEARNED_PLANNERS

PLANNER_CLASSES: dict[str, type[Planner]] = {p.name: p for p in (CausalPIBT, NVCS, NACS, PIBT)}


def make_planner(name: str, world, heuristic, guidance, seed: int = 0, policy=None) -> Planner:
    """The planner called ``name`` for ``world``; ValueError for unknown names or models.

    The learned planners (sarl, serl, sjrl, cmaes) are Causal PIBT with a trained agent
    ``policy`` (e.g. sjrl.learn.policy.AgentPolicy, or None) and a trained ``guidance``
    graph; nvcs and nacs with a ``policy`` take its proposals (the shield ablation).
    """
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
    return planner


__all__ = ["PLANNER_CLASSES", "Planner", "make_planner"]
