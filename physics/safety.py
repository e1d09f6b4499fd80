"""Clearance and collision measurement of a physical run.

Clearance of two robots = centre distance minus two radii (0 when they touch). Called
once per control tick, :class:`SafetyMonitor` finds the pairs closer than ``threshold``
with a k-d tree and keeps:

- the minimum clearance overall and per robot (exact nearest-neighbour distances by
  default; with ``exact=False`` only close pairs are measured and a robot with none
  counts as ``max(threshold, near_miss)``, a lower bound);
- time below the threshold: overall (while any pair is below), and per robot (while that
  robot is in such a pair);
- contacts: robot-robot contact pairs reported by MuJoCo, one event per pair each time it
  starts touching (robot-obstacle contacts, given with -1 for the obstacle, separately);
- near misses: a pair whose clearance drops below ``near_miss`` counts once on entry;
  should the same episode (the pair stays below ``near_miss``) end in contact, it counts
  as that contact instead.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


class SafetyMonitor:
    """Safety statistics of ``num_robots`` disc robots of ``radius`` metres.

    Args:
        num_robots: N.
        radius: robot radius (m), > 0.
        threshold: clearance (m) below which time is counted, >= 0.
        near_miss: clearance (m) below which an approach without contact is a near miss.
        exact: measure the exact nearest-neighbour clearance of every robot at every
            tick (256 robots: about 0.3 ms per tick, against 0.1 ms for close pairs only).

    ``clearance_now`` is the smallest clearance at the latest tick (inf before any, or
    with one robot).
    """

    def __init__(
        self,
        num_robots: int,
        radius: float,
        threshold: float = 0.1,
        near_miss: float = 0.05,
        exact: bool = True,
    ) -> None:
        if num_robots < 1:
            raise ValueError(f"SafetyMonitor: num_robots must be >= 1, got {num_robots}")
        if not radius > 0:
            raise ValueError(f"SafetyMonitor: radius must be > 0, got {radius}")
        if not threshold >= 0:
            raise ValueError(f"SafetyMonitor: threshold must be >= 0, got {threshold}")
        if not near_miss >= 0:
            raise ValueError(f"SafetyMonitor: near_miss must be >= 0, got {near_miss}")
        n = num_robots
        self.num_robots = n
        self.radius = float(radius)
        self.threshold = float(threshold)
        self.near_miss = float(near_miss)
        self.exact = exact
        self._reach = max(self.threshold, self.near_miss)  # clearance up to which pairs are found
        self.observed_s = 0.0
        self.clearance_now = np.inf
        self.min_clearance = np.inf
        self.time_below = 0.0
        self.contacts = 0
        self.near_misses = 0
        self.obstacle_contacts = 0
        self.robot_min_clearance = np.full(n, np.inf)
        self.robot_time_below = np.zeros(n)
        self.robot_contacts = np.zeros(n, dtype=np.int64)
        self.robot_near_misses = np.zeros(n, dtype=np.int64)
        self.robot_obstacle_contacts = np.zeros(n, dtype=np.int64)
        self._touching = np.zeros(0, dtype=np.int64)  # pair keys i*N+j (i<j) in contact
        self._on_obstacle = np.zeros(n, dtype=bool)
        self._close = np.zeros(0, dtype=np.int64)  # pair keys below near_miss (episodes)
        self._close_touched = np.zeros(0, dtype=bool)  # ... whose episode had contact

    def observe(
        self, t: float, dt: float, xy: np.ndarray, contact_pairs: np.ndarray | None = None
    ) -> None:
        """Account for the state at time t, held for dt seconds.

        ``xy`` [N, 2] robot centres (m); ``contact_pairs`` [K, 2] robot indices of the
        pairs in contact now (-1 for a non-robot body; such rows count as obstacle
        contacts, rows with two -1 are ignored).
        """
        n = self.num_robots
        xy = np.asarray(xy, dtype=float)
        if xy.shape != (n, 2):
            raise ValueError(f"SafetyMonitor.observe: xy must have shape ({n}, 2), got {xy.shape}")
        self.observed_s += dt
        touching = self._contacts(contact_pairs)
        if n < 2:
            return

        tree = cKDTree(xy)
        if self.exact:
            dist, _ = tree.query(xy, k=2)
            per_robot = dist[:, 1] - 2 * self.radius
            # The usual tick: no pair is within reach, so there are no close pairs to list.
            near = per_robot.min() < self._reach
        else:
            near = True
        if near:
            pairs = tree.query_pairs(2 * self.radius + self._reach, output_type="ndarray")
            pairs = pairs.reshape(-1, 2).astype(np.int64)
        else:
            pairs = np.zeros((0, 2), dtype=np.int64)
        gap = np.linalg.norm(xy[pairs[:, 0]] - xy[pairs[:, 1]], axis=1) - 2 * self.radius
        if not self.exact:
            per_robot = np.full(n, self._reach)
            np.minimum.at(per_robot, pairs.ravel(), np.repeat(gap, 2))
        self.clearance_now = float(per_robot.min())
        self.min_clearance = min(self.min_clearance, self.clearance_now)
        np.minimum(self.robot_min_clearance, per_robot, out=self.robot_min_clearance)

        if pairs.size == 0:
            self._near_misses(pairs, touching)
            return
        below = pairs[gap < self.threshold]
        if below.size:
            self.time_below += dt
            self.robot_time_below[np.unique(below)] += dt
        self._near_misses(pairs[gap < self.near_miss], touching)

    def _contacts(self, contact_pairs: np.ndarray | None) -> np.ndarray:
        """Count contacts that begin now; returns the robot-robot pair keys touching now."""
        n = self.num_robots
        empty = contact_pairs is None or len(contact_pairs) == 0
        if empty and self._touching.size == 0 and not self._on_obstacle.any():
            return self._touching  # the usual tick: nothing touches, nothing did
        cp = np.zeros((0, 2), np.int64) if empty else np.asarray(contact_pairs)
        cp = cp.astype(np.int64).reshape(-1, 2)
        if ((cp < -1) | (cp >= n)).any():
            raise ValueError(
                f"SafetyMonitor.observe: contact pair indices must be in [-1, {n}), got "
                f"{cp[((cp < -1) | (cp >= n)).any(axis=1)][0].tolist()}"
            )
        robots = (cp >= 0).all(axis=1) & (cp[:, 0] != cp[:, 1])
        lo, hi = cp[robots].min(axis=1), cp[robots].max(axis=1)
        keys = np.unique(lo * n + hi)
        new = np.setdiff1d(keys, self._touching, assume_unique=True)
        self.contacts += new.size
        np.add.at(self.robot_contacts, new // n, 1)
        np.add.at(self.robot_contacts, new % n, 1)
        self._touching = keys

        obstacle = (cp >= 0).sum(axis=1) == 1
        on = np.zeros(n, dtype=bool)
        on[cp[obstacle].max(axis=1)] = True
        started = on & ~self._on_obstacle
        self.obstacle_contacts += int(started.sum())
        self.robot_obstacle_contacts += started
        self._on_obstacle = on
        return keys

    def _near_misses(self, close_pairs: np.ndarray, touching: np.ndarray) -> None:
        n = self.num_robots
        if close_pairs.size == 0 and self._close.size == 0:
            return
        keys = np.unique(close_pairs[:, 0] * n + close_pairs[:, 1])
        touched_now = np.isin(keys, touching)
        was_close = np.isin(keys, self._close)
        prev_touched = np.zeros(keys.size, dtype=bool)
        prev_touched[was_close] = self._close_touched[np.searchsorted(self._close, keys[was_close])]
        # Entry without contact: a near miss. A near miss whose episode reaches contact
        # becomes that contact instead.
        gained = keys[~was_close & ~touched_now]
        lost = keys[was_close & ~prev_touched & touched_now]
        self.near_misses += gained.size - lost.size
        for k, sign in ((gained, 1), (lost, -1)):
            np.add.at(self.robot_near_misses, k // n, sign)
            np.add.at(self.robot_near_misses, k % n, sign)
        self._close = keys
        self._close_touched = prev_touched | touched_now

    def summary(self) -> dict:
        """The statistics so far as plain Python values (None for undefined clearances)."""

        def clearance(x: float) -> float | None:
            return None if not np.isfinite(x) else float(x)

        return {
            "min_clearance_m": clearance(self.min_clearance),
            "time_below_clearance_s": float(self.time_below),
            "contacts": int(self.contacts),
            "near_misses": int(self.near_misses),
            "obstacle_contacts": int(self.obstacle_contacts),
            "observed_s": float(self.observed_s),
            "threshold_m": self.threshold,
            "near_miss_m": self.near_miss,
            "per_robot": {
                "min_clearance_m": [clearance(x) for x in self.robot_min_clearance],
                "time_below_clearance_s": self.robot_time_below.tolist(),
                "contacts": self.robot_contacts.tolist(),
                "near_misses": self.robot_near_misses.tolist(),
                "obstacle_contacts": self.robot_obstacle_contacts.tolist(),
            },
        }
