"""Seeded disturbances of physical execution: delays, slow robots, random stops, wheel noise.

Four kinds, each switched off by its neutral value:

- action delays: when a robot is about to start an action, with probability
  ``delay_prob`` it first stands still for a time uniform in ``[delay_min, delay_max]``;
- speed factors: each robot gets one factor uniform in ``[speed_min, speed_max]`` for the
  whole run, meant to scale its motion limits (velocity, acceleration, yaw rate);
- random stops: each robot stops at the times of a Poisson process of rate ``stop_rate``
  (per second of simulated time, moving or not), each stop lasting a time uniform in
  ``[stop_min, stop_max]`` (overlapping stops merge);
- wheel noise: commanded wheel speeds are multiplied by ``1 + wheel_noise * N(0, 1)``,
  independently per wheel and control tick (slip, motor error).

Every draw comes from child generators spawned from the one :class:`Disturbances` gets,
one per kind, so the kinds do not shift each other's random streams; stop times are
drawn in fixed blocks per robot, so they do not depend on the control tick either.
"""

from __future__ import annotations

import numpy as np

from sjrl.physics.params import DisturbanceParams

_STOP_BLOCK = 16  # stop times drawn per robot at a time


class Disturbances:
    """The disturbances of one run for ``num_robots`` robots, drawn from ``rng``.

    Attributes: ``params``, ``num_robots``, ``speed_factor`` [N] (drawn once),
    ``stops_started`` [N] (random stops begun so far, up to the latest ``stopped`` call).
    """

    def __init__(
        self, params: DisturbanceParams, num_robots: int, rng: np.random.Generator
    ) -> None:
        if num_robots < 1:
            raise ValueError(f"Disturbances: num_robots must be >= 1, got {num_robots}")
        self.params = params
        self.num_robots = num_robots
        speed_rng, self._delay_rng, self._stop_rng, self._noise_rng = rng.spawn(4)
        p = params
        self.speed_factor = speed_rng.uniform(p.speed_min, p.speed_max, num_robots)
        if p.speed_min == p.speed_max:
            self.speed_factor[:] = p.speed_min  # exact, not low + 0 * u
        # Stops: absolute start times and durations, [N, k] blocks extended on demand.
        self._stop_start = np.full((num_robots, 0), np.inf)
        self._stop_length = np.zeros((num_robots, 0))
        self._next = np.zeros(num_robots, dtype=np.int64)  # first unprocessed stop
        self._until = np.full(num_robots, -np.inf)  # end of the latest processed stop
        self._last_t = -np.inf
        if p.stop_rate > 0:
            self._draw_stops()

    def _draw_stops(self) -> None:
        n, p = self.num_robots, self.params
        gaps = self._stop_rng.exponential(1.0 / p.stop_rate, (n, _STOP_BLOCK))
        lengths = self._stop_rng.uniform(p.stop_min, p.stop_max, (n, _STOP_BLOCK))
        last = self._stop_start[:, -1] if self._stop_start.shape[1] else np.zeros(n)
        self._stop_start = np.concatenate([self._stop_start, last[:, None] + gaps.cumsum(1)], 1)
        self._stop_length = np.concatenate([self._stop_length, lengths], 1)

    @property
    def has_stops(self) -> bool:
        """Whether random stops are on (else :meth:`stopped` is all False)."""
        return self.params.stop_rate > 0

    @property
    def stops_started(self) -> np.ndarray:
        return self._next.copy()

    def action_delay(self, robots: np.ndarray) -> np.ndarray:
        """Seconds each of ``robots`` (indices) waits before the action it starts now."""
        robots = np.asarray(robots, dtype=np.int64)
        p = self.params
        if p.delay_prob == 0:  # nothing to draw (the stream serves delays only)
            return np.zeros(robots.shape)
        hit = self._delay_rng.random(robots.shape) < p.delay_prob
        length = self._delay_rng.uniform(p.delay_min, p.delay_max, robots.shape)
        return np.where(hit, length, 0.0)

    def stopped(self, t: float, dt: float) -> np.ndarray:
        """[N] bool: robots in a random stop at some time in ``[t, t + dt)``.

        Calls must come in non-decreasing ``t`` (one per control tick).
        """
        if t < self._last_t:
            raise ValueError(f"Disturbances.stopped: time went back from {self._last_t} to {t}")
        self._last_t = t
        n = self.num_robots
        if self.params.stop_rate == 0:
            return np.zeros(n, dtype=bool)
        rows = np.arange(n)
        end = t + dt
        while True:
            if (self._next >= self._stop_start.shape[1]).any():
                self._draw_stops()
            starts = self._stop_start[rows, self._next]
            due = starts < end
            if not due.any():
                break
            begun = self._next[due]
            self._until[due] = np.maximum(
                self._until[due], starts[due] + self._stop_length[rows[due], begun]
            )
            self._next[due] += 1
        return self._until > t

    def perturb(self, wheel_speeds: np.ndarray) -> np.ndarray:
        """[N, 2] wheel speeds with multiplicative noise (a copy; unchanged without noise)."""
        w = np.array(wheel_speeds, dtype=float)
        if w.shape != (self.num_robots, 2):
            raise ValueError(
                f"Disturbances.perturb: wheel_speeds must have shape ({self.num_robots}, 2), "
                f"got {w.shape}"
            )
        if self.params.wheel_noise == 0:
            return w
        return w * (1.0 + self.params.wheel_noise * self._noise_rng.standard_normal(w.shape))
