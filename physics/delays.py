"""The League of Robot Runners v3 delay model: per-robot delays in integer ticks (no mujoco).

The kit's ``DelayGenerator`` (Start-Kit, src/DelayGenerator.cpp) at every execution tick:

1. counts down every running delay by one tick;
2. picks, among the agents not in a delay ("available"), those that start one now:
   ``bernoulli``: each available agent with probability ``pDelay``; ``poisson``: a count
   drawn from Poisson(teamSize * pDelay) (capped at the number available) of available
   agents chosen uniformly without replacement;
3. draws each new delay's duration: ``minDelay`` when ``minDelay == maxDelay``; else
   ``uniform``: an integer uniform in [minDelay, maxDelay]; ``gaussian``: a normal of mean
   ``minDelay + gaussMeanRatio * (maxDelay - minDelay)`` and standard deviation
   ``gaussStdRatio * (maxDelay - minDelay)`` (the mean itself where that is 0), rounded
   half away from zero and clipped to [minDelay, maxDelay];
4. records the interval ``[tick, tick + duration]``.

An agent is in a delay at tick k when its countdown, after these steps of tick k, is
above zero: a delay recorded as ``[s, e]`` holds the agent during ticks s, s+1, ..., e-1
(``e - s`` ticks, the duration) and the agent may act again, or start a new delay, at tick
e. This is the kit's ``delayIntervals`` output. A delayed agent only waits: an action in
progress pauses and goes on afterwards.

The draws come from numpy Generators seeded with ``[seed, 0x1022]`` (``seed`` is
``lorr_seed``, or the run seed): the same seed gives the same intervals, but not the kit's
own stream (its std::mt19937 and distributions are not reproduced). Events and durations
use separate child generators, so durations never shift which agents are delayed.
Everything is computed one tick at a time, on demand, in arrays of shape [N]; the delays
depend on nothing but the seed and the number of robots, so every fidelity that executes
the same run sees the same delays.
"""

from __future__ import annotations

import numpy as np

from sjrl.physics.params import DisturbanceParams

_STREAM = 0x1022  # the delays' seed stream, next to the run seed


class LorrDelays:
    """The LoRR v3 delays of ``num_robots`` robots, generated tick by tick.

    Attributes: ``tick`` (the next tick to generate; ticks 0 .. tick-1 are known),
    ``remaining`` [N] (ticks each robot's delay still lasts, counted as the kit counts
    them: above zero means delayed at tick ``tick - 1``).
    """

    def __init__(self, params: DisturbanceParams, num_robots: int, seed: int) -> None:
        if not params.lorr:
            raise ValueError("LorrDelays: the LoRR delay model is off (lorr_event = 'none')")
        if num_robots < 1:
            raise ValueError(f"LorrDelays: num_robots must be >= 1, got {num_robots}")
        self.params = params
        self.num_robots = num_robots
        base = seed if params.lorr_seed is None else params.lorr_seed
        root = np.random.default_rng([base, _STREAM])
        self._event_rng, self._duration_rng = root.spawn(2)
        self.tick = 0
        self.remaining = np.zeros(num_robots, dtype=np.int64)
        # Intervals in order of their start: robot, start tick, end tick; one array per tick
        # that started any.
        self._robots: list[np.ndarray] = []
        self._starts: list[np.ndarray] = []
        self._ends: list[np.ndarray] = []

    # Generation --------------------------------------------------------------------------
    def next_tick(self) -> np.ndarray:
        """Generate tick ``tick``; [N] bool: the robots in a delay during it."""
        remaining = self.remaining
        np.subtract(remaining, 1, out=remaining, where=remaining > 0)
        chosen = self._choose(remaining == 0)
        if chosen.size:
            duration = self._durations(chosen.size)
            self.remaining[chosen] = duration
            self._robots.append(chosen)
            self._starts.append(np.full(chosen.size, self.tick, dtype=np.int64))
            self._ends.append(self.tick + duration)
        self.tick += 1
        return self.remaining > 0

    def delayed_at(self, tick: int) -> np.ndarray:
        """[N] bool: the robots in a delay during ``tick``, generating up to it.

        ``tick`` must be the last generated tick or a later one (calls go forward in time).
        """
        if tick < self.tick - 1:
            raise ValueError(f"LorrDelays.delayed_at: tick {tick} is before {self.tick - 1}")
        delayed = self.remaining > 0
        while self.tick <= tick:
            delayed = self.next_tick()
        return delayed

    def _choose(self, available: np.ndarray) -> np.ndarray:
        """The robots (sorted indices) that start a delay at this tick, of the ``available``
        ones ([N] bool)."""
        p = self.params
        rng = self._event_rng
        if p.lorr_p == 0:
            return np.zeros(0, dtype=np.int64)
        if p.lorr_event == "bernoulli":
            # One draw per robot, whether available or not: the same distribution, and
            # cheaper than gathering the available ones first.
            return np.flatnonzero((rng.random(self.num_robots) < p.lorr_p) & available)
        count = int(rng.poisson(self.num_robots * p.lorr_p))
        if count == 0:
            return np.zeros(0, dtype=np.int64)
        candidates = np.flatnonzero(available)
        count = min(count, candidates.size)
        return np.sort(rng.choice(candidates, size=count, replace=False))

    def _durations(self, count: int) -> np.ndarray:
        """``count`` delay durations (ticks) by the duration model."""
        p = self.params
        lo, hi = p.lorr_min, p.lorr_max
        if lo == hi:
            return np.full(count, lo, dtype=np.int64)
        rng = self._duration_rng
        if p.lorr_duration == "uniform":
            return rng.integers(lo, hi, size=count, endpoint=True, dtype=np.int64)
        span = hi - lo
        mean, std = lo + span * p.lorr_mean_ratio, span * p.lorr_std_ratio
        x = np.full(count, mean) if std <= 0 else rng.normal(mean, std, count)
        rounded = np.sign(x) * np.floor(np.abs(x) + 0.5)  # std::lround: half away from zero
        return np.clip(rounded, lo, hi).astype(np.int64)

    # Results ---------------------------------------------------------------------------
    def events(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every delay so far as arrays ``(robot, start, end)`` in order of start."""
        if not self._robots:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty.copy(), empty.copy()
        return tuple(np.concatenate(x) for x in (self._robots, self._starts, self._ends))

    def intervals(self) -> list[list[list[int]]]:
        """The kit's ``delayIntervals``: per robot a list of ``[start_tick, end_tick]``."""
        robot, start, end = self.events()
        order = np.argsort(robot, kind="stable")  # per robot, still in order of start
        bounds = np.searchsorted(robot[order], np.arange(self.num_robots + 1))
        pairs = np.stack([start[order], end[order]], axis=1).tolist()
        return [pairs[bounds[i] : bounds[i + 1]] for i in range(self.num_robots)]
