"""Physical settings as plain, validated data: robots and disturbances (no mujoco here).

The scenario checker builds these from ``[robot]`` and ``[disturbance]`` while it reads a
scenario, so that a setting the physics would refuse fails before any run starts; the
runner hands them to the executor. A bad value raises :class:`~sjrl.errors.ParamError`,
which names the field.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields
from typing import Any

from sjrl.errors import ParamError

# Physics step per MuJoCo fidelity when RobotParams.physics_dt is None. Wheel-floor contacts
# need a short step to stay stiff; the planar model has only servos and rare robot contacts.
DEFAULT_PHYSICS_DT = {"planar": 0.01, "wheels": 0.002}
MUJOCO_FIDELITIES = tuple(DEFAULT_PHYSICS_DT)
# The fidelities (sjrl.registry.FIDELITIES): the MuJoCo ones and "ticks", the plan executed
# on the grid in integer ticks as LoRR v3 executes it (sjrl.physics.ticks: no physics step,
# no MuJoCo).
TICKS = "ticks"
FIDELITIES = (*MUJOCO_FIDELITIES, TICKS)

# The League of Robot Runners v3 delay model ([disturbance] lorr_*, sjrl.physics.delays):
# which agents start a delay at a tick ("none": the model is off), and how long it lasts.
LORR_EVENTS = ("none", "bernoulli", "poisson")
LORR_DURATIONS = ("uniform", "gaussian")

# Named robot settings: the fields each preset sets (sjrl.registry.ROBOT_PRESETS).
# SMART gives no jerk or yaw-acceleration figure: jerk stays at the default and the yaw
# acceleration / jerk follow the wheel limits of straight driving.
PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "smart": {"cell": 1.0, "v_max": 2.0, "a_max": 0.5, "yaw_rate_max": 1.57,
              "merge_forward": True},
}  # fmt: skip


@dataclass(frozen=True)
class RobotParams:
    """Physical settings of every robot of a fleet (docs/architecture.md section 7).

    The yaw limits default (None) to the values that put the same speed, acceleration and
    jerk limits on the wheels as straight driving: a wheel at ``track / 2`` from the centre
    moves at ``yaw_rate * track / 2``, so ``yaw_rate_max = 2 * v_max / track`` and likewise
    for acceleration and jerk. None is resolved in ``__post_init__`` and stored, so
    ``dataclasses.replace(p, v_max=...)`` keeps the old yaw limits; use :meth:`preset`
    (or pass ``yaw_*=None``) to have them follow.
    """

    cell: float = 1.0
    """Grid cell size (m)."""
    radius: float = 0.3
    """Chassis radius (m); the collision cylinder and the clearance measure use it."""
    wheel_radius: float = 0.05
    """Wheel radius (m); the axle sits this high above the floor."""
    track: float = 0.4
    """Distance between the wheel centres (m)."""
    v_max: float = 1.0
    """Forward speed limit of motion profiles (m/s)."""
    a_max: float = 1.0
    """Forward acceleration limit (m/s^2)."""
    jerk_max: float = 5.0
    """Forward jerk limit (m/s^3)."""
    yaw_rate_max: float | None = None
    """Yaw-rate limit of rotation profiles (rad/s); None: 2 * v_max / track."""
    yaw_acc_max: float | None = None
    """Yaw-acceleration limit (rad/s^2); None: 2 * a_max / track."""
    yaw_jerk_max: float | None = None
    """Yaw-jerk limit (rad/s^3); None: 2 * jerk_max / track."""
    fidelity: str = "planar"
    """``planar`` (light: slide-slide-hinge chassis), ``wheels`` (reference) or ``ticks``
    (no MuJoCo: the grid in integer ticks, sjrl.physics.ticks)."""
    physics_dt: float | None = None
    """MuJoCo time step (s); None: 0.01 for planar, 0.002 for wheels (ticks has none)."""
    control_dt: float = 0.02
    """Controller period (s); an integer multiple of physics_dt."""
    merge_forward: bool = False
    """Whether the executor drives consecutive forward moves as one profile."""
    pos_tol: float = 0.05
    """A primitive is complete within this distance of its target position (m)."""
    yaw_tol: float = 0.05
    """... and within this angle of its target heading (rad)."""
    wheel_margin: float = 1.25
    """Wheel-speed limit = wheel_margin * v_max / wheel_radius: room above the profile's
    top wheel speed for the tracking controller's feedback."""
    ticks_per_action: int = 10
    """Ticks of one action (LoRR's agentCounter); a tick lasts nominal_step / this (s)."""
    wheels_robots: tuple[int, ...] = ()
    """Robot ids on the wheels fidelity in a mixed fleet (the rest on ``fidelity``,
    which must then be planar); a count k means the first k ids. Empty: one fidelity."""

    def __post_init__(self) -> None:
        positive = (
            "cell", "radius", "wheel_radius", "track", "v_max", "a_max", "jerk_max",
            "control_dt", "pos_tol", "yaw_tol",
        )  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ParamError("RobotParams", name, f"must be a positive number, got {value!r}")
        if self.fidelity not in FIDELITIES:
            raise ParamError(
                "RobotParams",
                "fidelity",
                f"must be one of {', '.join(FIDELITIES)}, got {self.fidelity!r}",
            )
        if not isinstance(self.merge_forward, bool):
            raise ParamError(
                "RobotParams",
                "merge_forward",
                f"must be a bool, got {self.merge_forward!r}",
            )
        if not (isinstance(self.wheel_margin, int | float) and self.wheel_margin >= 1.0):
            raise ParamError(
                "RobotParams", "wheel_margin", f"must be >= 1, got {self.wheel_margin!r}"
            )
        _set_count(self, "RobotParams", "ticks_per_action", minimum=1)
        object.__setattr__(self, "wheels_robots", _robot_ids(self.wheels_robots, self.fidelity))
        for name, base in (
            ("yaw_rate_max", self.v_max), ("yaw_acc_max", self.a_max),
            ("yaw_jerk_max", self.jerk_max),
        ):  # fmt: skip
            value = getattr(self, name)
            if value is None:
                object.__setattr__(self, name, 2.0 * base / self.track)
            elif not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ParamError("RobotParams", name, f"must be a positive number, got {value!r}")
        dt = self.physics_dt
        if dt is None:
            object.__setattr__(self, "physics_dt", DEFAULT_PHYSICS_DT.get(self.fidelity))
        elif not isinstance(dt, int | float) or not math.isfinite(dt) or dt <= 0:
            raise ParamError("RobotParams", "physics_dt", f"must be a positive number, got {dt!r}")
        ratio = 1.0 if self.physics_dt is None else self.control_dt / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
            raise ParamError(
                "RobotParams",
                "control_dt",
                f"({self.control_dt}) must be an integer multiple of "
                f"physics_dt ({self.physics_dt})",
            )
        # Wheels (half width 0.01 m) must sit inside the chassis cylinder.
        if self.track / 2 + 0.01 >= self.radius:
            raise ParamError(
                "RobotParams",
                "track",
                f"({self.track}) puts the wheels outside the chassis "
                f"(radius {self.radius}); need track / 2 + 0.01 < radius",
            )
        if self.radius >= self.cell:
            raise ParamError(
                "RobotParams",
                "radius",
                f"({self.radius}) must be smaller than cell ({self.cell})",
            )

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> RobotParams:
        """Named settings with overrides.

        - ``default``: the field defaults (docs/architecture.md section 7).
        - ``smart``: the SMART testbed used for the seed paper's ADG evaluation — 1 m
          cells, v_max 2.0 m/s, a_max 0.5 m/s^2, yaw rate 1.57 rad/s, consecutive forward
          moves merged. SMART gives no jerk or yaw-acceleration figure: jerk stays at the
          default 5 m/s^3 and the yaw acceleration / jerk match the wheel limits of
          straight driving (2 * a_max / track = 2.5 rad/s^2, 2 * jerk / track = 25 rad/s^3).
        """
        if name not in PRESETS:
            raise ParamError(
                None,
                "preset",
                f"unknown robot preset {name!r}; valid presets: {', '.join(PRESETS)}",
            )
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ParamError(
                None,
                unknown[0],
                f"unknown RobotParams field {unknown[0]!r}; "
                f"valid fields: {', '.join(sorted(known))}",
            )
        base = PRESETS[name]
        return cls(**{**base, **overrides})

    @property
    def wheel_limit(self) -> float:
        """Wheel-speed limit (rad/s) of the actuators and of every command."""
        return self.wheel_margin * self.v_max / self.wheel_radius

    @property
    def physics_steps_per_control(self) -> int:
        """Physics steps per controller period."""
        return round(self.control_dt / self.physics_dt)


@dataclass(frozen=True)
class DisturbanceParams:
    """The numbers of one disturbance setting (seconds, probabilities, relative factors)."""

    delay_prob: float = 0.0
    """Probability that a robot waits before starting an action, in [0, 1]."""
    delay_min: float = 0.5
    """Shortest such delay (s), >= 0."""
    delay_max: float = 2.0
    """Longest such delay (s), >= delay_min."""
    speed_min: float = 1.0
    """Lowest per-robot speed factor, in (0, 1]."""
    speed_max: float = 1.0
    """Highest per-robot speed factor, in [speed_min, 1]."""
    stop_rate: float = 0.0
    """Random stops per robot per second, >= 0."""
    stop_min: float = 1.0
    """Shortest random stop (s), >= 0."""
    stop_max: float = 3.0
    """Longest random stop (s), >= stop_min."""
    wheel_noise: float = 0.0
    """Relative standard deviation of the multiplicative wheel-speed noise, >= 0."""
    # The LoRR v3 delay model (sjrl.physics.delays): delays in integer ticks, the fields of
    # the kit's delayConfig; its defaults are the kit's.
    lorr_event: str = "none"
    """Who starts a delay at a tick: ``none`` (off), ``bernoulli`` (each undelayed agent
    with probability ``lorr_p``), ``poisson`` (Poisson(N * lorr_p) undelayed agents)."""
    lorr_p: float = 0.0
    """pDelay, in [0, 1]."""
    lorr_min: int = 1
    """minDelay: shortest delay (ticks), >= 1."""
    lorr_max: int = 1
    """maxDelay: longest delay (ticks), >= lorr_min."""
    lorr_duration: str = "uniform"
    """durationModel: ``uniform`` integers in [lorr_min, lorr_max] or ``gaussian``."""
    lorr_mean_ratio: float = 0.5
    """gaussMeanRatio: the gaussian's mean at lorr_min + ratio * (lorr_max - lorr_min)."""
    lorr_std_ratio: float = 0.0
    """gaussStdRatio: the gaussian's standard deviation, ratio * (lorr_max - lorr_min)."""
    lorr_seed: int | None = None
    """Seed of the delays (LoRR's delayConfig seed); None: the run seed."""

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name.startswith("lorr_"):
                continue  # checked in _check_lorr
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise ParamError("DisturbanceParams", f.name, f"must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ParamError("DisturbanceParams", f.name, f"must be finite, got {value!r}")
            if value < 0:
                raise ParamError("DisturbanceParams", f.name, f"must be >= 0, got {value!r}")
        if self.delay_prob > 1:
            raise ParamError(
                "DisturbanceParams", "delay_prob", f"must be <= 1, got {self.delay_prob}"
            )
        if self.delay_max < self.delay_min:
            raise ParamError(
                "DisturbanceParams",
                "delay_max",
                f"({self.delay_max}) must be >= delay_min ({self.delay_min})",
            )
        if not 0 < self.speed_min <= 1:
            raise ParamError(
                "DisturbanceParams", "speed_min", f"must be in (0, 1], got {self.speed_min}"
            )
        if not self.speed_min <= self.speed_max <= 1:
            raise ParamError(
                "DisturbanceParams",
                "speed_max",
                f"must be in [speed_min, 1] = [{self.speed_min}, 1], got {self.speed_max}",
            )
        if self.stop_max < self.stop_min:
            raise ParamError(
                "DisturbanceParams",
                "stop_max",
                f"({self.stop_max}) must be >= stop_min ({self.stop_min})",
            )
        self._check_lorr()

    def _check_lorr(self) -> None:
        """The kit's checks of a delayConfig (DelayGenerator::validate_config)."""
        owner = "DisturbanceParams"
        for name, choices in (("lorr_event", LORR_EVENTS), ("lorr_duration", LORR_DURATIONS)):
            value = getattr(self, name)
            if value not in choices:
                raise ParamError(owner, name, f"must be one of {', '.join(choices)}, got {value!r}")
        for name in ("lorr_p", "lorr_mean_ratio", "lorr_std_ratio"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise ParamError(owner, name, f"must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ParamError(owner, name, f"must be finite, got {value!r}")
        if not 0 <= self.lorr_p <= 1:
            raise ParamError(owner, "lorr_p", f"must be in [0, 1], got {self.lorr_p}")
        _set_count(self, owner, "lorr_min", minimum=1)
        _set_count(self, owner, "lorr_max", minimum=1)
        if self.lorr_max < self.lorr_min:
            raise ParamError(
                owner, "lorr_max", f"({self.lorr_max}) must be >= lorr_min ({self.lorr_min})"
            )
        # Like the kit, the ratios are checked only where the gaussian uses them.
        if self.lorr_duration == "gaussian":
            if not 0 <= self.lorr_mean_ratio <= 1:
                raise ParamError(
                    owner, "lorr_mean_ratio", f"must be in [0, 1], got {self.lorr_mean_ratio}"
                )
            if self.lorr_std_ratio < 0:
                raise ParamError(
                    owner, "lorr_std_ratio", f"must be >= 0, got {self.lorr_std_ratio}"
                )
        if self.lorr_seed is not None:
            _set_count(self, owner, "lorr_seed", minimum=0)

    @property
    def active(self) -> bool:
        """Whether any disturbance is switched on."""
        return (
            self.delay_prob > 0
            or self.speed_min < 1
            or self.stop_rate > 0
            or self.wheel_noise > 0
            or self.lorr
        )

    @property
    def lorr(self) -> bool:
        """Whether the LoRR delay model is on."""
        return self.lorr_event != "none"


def _robot_ids(value: Any, fidelity: str) -> tuple[int, ...]:
    """``RobotParams.wheels_robots`` as a tuple of distinct robot ids (a count k: 0..k-1)."""

    def fail(message: str) -> ParamError:
        return ParamError("RobotParams", "wheels_robots", message)

    def is_int(x: Any) -> bool:
        return isinstance(x, numbers.Integral) and not isinstance(x, bool)

    if is_int(value):
        if value < 0:
            raise fail(f"must be a count >= 0 or a list of robot ids, got {value!r}")
        ids = tuple(range(int(value)))
    elif isinstance(value, list | tuple) and all(is_int(x) for x in value):
        ids = tuple(int(x) for x in value)
        if any(x < 0 for x in ids):
            raise fail(f"robot ids must be >= 0, got {min(ids)}")
        if len(set(ids)) != len(ids):
            dup = next(x for x in ids if ids.count(x) > 1)
            raise fail(f"robot id {dup} is listed twice")
    else:
        raise fail(f"must be a count >= 0 or a list of robot ids, got {value!r}")
    if ids and fidelity != "planar":
        raise fail(
            f"a mixed fleet puts the other robots on the planar fidelity, not {fidelity!r}; "
            'set fidelity = "planar" or drop wheels_robots'
        )
    return ids


def _set_count(obj: Any, owner: str, name: str, minimum: int) -> None:
    """Check that ``obj.name`` is an integer >= ``minimum`` and store it as an int: an
    integral float (10.0: the scenario checker reads number keys as floats) becomes 10."""
    value = getattr(obj, name)
    if (
        isinstance(value, bool)
        or not isinstance(value, numbers.Real)
        or not float(value).is_integer()
        or value < minimum
    ):
        what = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
        shown = int(value) if isinstance(value, float) and value.is_integer() else value
        raise ParamError(owner, name, f"must be {what}, got {shown!r}")
    object.__setattr__(obj, name, int(value))


LEVELS: dict[str, DisturbanceParams] = {
    "none": DisturbanceParams(),
    "delay10": DisturbanceParams(delay_prob=0.1, delay_min=0.5, delay_max=2.0),
    "delay30": DisturbanceParams(delay_prob=0.3, delay_min=0.5, delay_max=2.0),
    "low": DisturbanceParams(
        delay_prob=0.05, delay_min=0.5, delay_max=1.0,
        speed_min=0.9, speed_max=1.0,
        stop_rate=1 / 300, stop_min=1.0, stop_max=3.0,
        wheel_noise=0.02,
    ),
    "medium": DisturbanceParams(
        delay_prob=0.1, delay_min=0.5, delay_max=2.0,
        speed_min=0.75, speed_max=1.0,
        stop_rate=1 / 120, stop_min=2.0, stop_max=5.0,
        wheel_noise=0.05,
    ),
    "high": DisturbanceParams(
        delay_prob=0.2, delay_min=0.5, delay_max=3.0,
        speed_min=0.5, speed_max=1.0,
        stop_rate=1 / 60, stop_min=3.0, stop_max=10.0,
        wheel_noise=0.1,
    ),
}  # fmt: skip
"""Named levels (delays; speed factors; stops; wheel noise):

- ``none``: nothing.
- ``delay10``: 10 % of actions start 0.5-2 s late; nothing else.
- ``delay30``: 30 % of actions start 0.5-2 s late; nothing else.
- ``low``: 5 % delays of 0.5-1 s; speed 0.9-1.0; a 1-3 s stop every 300 s per robot on
  average; 2 % wheel noise.
- ``medium``: 10 % delays of 0.5-2 s; speed 0.75-1.0; a 2-5 s stop every 120 s; 5 % noise.
- ``high``: 20 % delays of 0.5-3 s; speed 0.5-1.0; a 3-10 s stop every 60 s; 10 % noise.
"""


def level(name: str) -> DisturbanceParams:
    """The named level; ParamError listing the names otherwise."""
    try:
        return LEVELS[name]
    except KeyError:
        raise ParamError(
            None, "level", f"unknown disturbance level {name!r} (levels: {', '.join(LEVELS)})"
        ) from None
