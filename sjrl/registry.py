"""Every list of names sjrl knows, in one place.

The scenario checker, the planners, the command line and physics all read these; nothing
else spells them out. Where the names belong to data (the robot presets, the fidelities'
physics steps, the disturbance levels' numbers), they are taken from that data, so the two
cannot drift apart.
"""

from __future__ import annotations

from dataclasses import fields

from sjrl import kinematics
from sjrl.physics.params import (
    FIDELITIES,
    LEVELS,
    LORR_DURATIONS,
    LORR_EVENTS,
    PRESETS,
    DisturbanceParams,
    RobotParams,
)

MODELS = tuple(kinematics.MODELS)
DEFAULT_MODEL = "r2"

# Planner name -> the models it can plan for. The first planner listed for a model is
# that model's default planner.
PLANNERS: dict[str, tuple[str, ...]] = {
    "causal_pibt": ("r2", "robust"),
    "nvcs": ("r2", "robust"),
    "nacs": ("r2", "robust"),
    "pibt": ("standard", "rotation"),
    # Learned: Causal PIBT with a trained agent policy and/or guidance graph (checkpoint).
    "sarl": ("r2", "robust"),
    "serl": ("r2", "robust"),
    "sjrl": ("r2", "robust"),
    "cmaes": ("r2", "robust"),
    # Learned, standard model: PIBT shielding an agent policy trained by imitation of PIBT
    # under the expert graph (SILLM style, sjrl.learn.imitation).
    "sillm": ("standard",),
}
# The learned planners, which are also the methods `sjrl train` trains.
LEARNED_PLANNERS = ("sarl", "serl", "sjrl", "cmaes", "sillm")
# The planners an agent policy acts within ([train] shield): Causal PIBT, and the naive
# shields of the ablation, which run such a policy with a checkpoint of their own.
SHIELDS = ("causal_pibt", "nvcs", "nacs")
CHECKPOINT_PLANNERS = (*LEARNED_PLANNERS, "nvcs", "nacs")
# The entry-point group of plug-in planners (sjrl.planners.plugin): an entry point
# `name = "package.module:Class"` in it makes `--planner name` run that class.
PLANNER_ENTRY_POINTS = "sjrl.planners"
# The agent policy's reward ([train] reward): own + mean of the 5x5 view (the seed's), or own.
REWARDS = ("shared", "own")
# `sjrl eval`'s methods: NORL (causal_pibt without a checkpoint) and the learned planners
# that plan for its models (sillm plans for standard, where NORL does not run).
EVAL_METHODS = ("norl", *(p for p in LEARNED_PLANNERS if DEFAULT_MODEL in PLANNERS[p]))

# A run's stall verdict (sjrl.timecourse), from good to worst.
VERDICTS = ("ok", "livelock", "gridlock")

GUIDANCE_NAMED = ("uniform", "expert")
# Where a sweep's units run (sjrl.pool): this machine's process pool, or Ray tasks.
BACKENDS = ("local", "ray")
EXECUTION_MODES = ("grid", "physics")
DISPATCH_MODES = ("adg", "timed")
# League of Robot Runners files (sjrl.lorr, docs/lorr.md): the kit versions read and
# written ("2023": the 2023 start kit; "2026": the current v3 kit, "2026 LoRR"), the 2023
# task assignment strategies sjrl runs, and the models whose runs a LoRR output file holds
# (its actionModel MAPF_T has rotations).
LORR_VERSIONS = ("2023", "2026")
LORR_STRATEGIES = ("roundrobin", "greedy")
LORR_MODELS = ("rotation", "r2")

ROBOT_PRESETS = tuple(PRESETS)
# (FIDELITIES comes from sjrl.physics.params: the MuJoCo fidelities with their physics
# steps, and ticks. So do LORR_EVENTS and LORR_DURATIONS, the LoRR delay model's names.)
DISTURBANCE_LEVELS = tuple(LEVELS)
# [robot] and [disturbance] keys that override a preset's or level's numbers: the numeric
# fields of the parameter dataclasses (the robot's fidelity, merge flag, wheels_robots and the LoRR
# delay models are keys of their own; wheel_margin is an internal margin, not a scenario
# key).
ROBOT_NUMBERS = tuple(
    f.name
    for f in fields(RobotParams)
    if f.name not in ("fidelity", "merge_forward", "wheel_margin", "wheels_robots")
)
DISTURBANCE_NUMBERS = tuple(
    f.name for f in fields(DisturbanceParams) if f.name not in ("lorr_event", "lorr_duration")
)


def default_planner(model: str | None) -> str:
    """The first planner that plans for ``model`` (causal_pibt for an unknown model)."""
    return next((p for p, models in PLANNERS.items() if model in models), "causal_pibt")


__all__ = [
    "BACKENDS",
    "CHECKPOINT_PLANNERS",
    "DEFAULT_MODEL",
    "DISPATCH_MODES",
    "DISTURBANCE_LEVELS",
    "DISTURBANCE_NUMBERS",
    "EVAL_METHODS",
    "EXECUTION_MODES",
    "FIDELITIES",
    "GUIDANCE_NAMED",
    "LEARNED_PLANNERS",
    "LORR_DURATIONS",
    "LORR_EVENTS",
    "LORR_MODELS",
    "LORR_STRATEGIES",
    "LORR_VERSIONS",
    "MODELS",
    "PLANNERS",
    "PLANNER_ENTRY_POINTS",
    "REWARDS",
    "ROBOT_NUMBERS",
    "ROBOT_PRESETS",
    "SHIELDS",
    "VERDICTS",
    "default_planner",
]
