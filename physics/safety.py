"""Clearance and collision measurement of a physical run.

Clearance of two robots = centre distance minus two radii (0 when they touch). Called
once per control tick, :class:`SafetyMonitor` finds every robot's nearest neighbour and
the pairs closer than ``threshold`` in one compiled sweep over the robots sorted by x
(numba; the distances are the k-d tree's to the bit, ``sqrt(dx^2 + dy^2)``) and keeps:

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
from numba import njit


class SafetyMonitor:
    """Safety statistics of ``num_robots`` disc robots of ``radius`` metres.

    Args:
        num_robots: N.
        radius: robot radius (m), > 0.
        threshold: clearance (m) below which time is counted, >= 0.
        near_miss: clearance (m) below which an approach without contact is a near miss.
        exact: measure the exact nearest-neighbour clearance of every robot at every
            tick (256 robots: about 20 us per tick); else only close pairs.
        groups: named groups of robots (name -> robot ids), whose own figures
            :meth:`group_summary` gives (a mixed fleet's wheels and planar robots).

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
        groups: dict[str, np.ndarray] | None = None,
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
        self._any_on_obstacle = False
        self._close = np.zeros(0, dtype=np.int64)  # pair keys below near_miss (episodes)
        self._close_touched = np.zeros(0, dtype=bool)  # ... whose episode had contact
        self._order = np.arange(n)  # robots sorted by x at the latest tick
        # Named groups of robots (a mixed fleet's fidelities): [N] bool masks.
        self._groups: dict[str, np.ndarray] = {}
        for name, ids in (groups or {}).items():
            mask = np.zeros(n, dtype=bool)
            mask[np.asarray(ids, dtype=np.int64)] = True
            self._groups[name] = mask
        self.group_time_below = dict.fromkeys(self._groups, 0.0)
        self.group_contacts = dict.fromkeys(self._groups, 0)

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

        diameter = 2 * self.radius
        if self.exact:
            # Every robot's nearest neighbour, folded into the per-robot minima.
            now = _nearest(xy, self._order, diameter, self.robot_min_clearance)
            # The usual tick: no pair is within reach, so there are no close pairs to list.
            near = now < self._reach
        else:
            _sort_by_x(xy, self._order)
            near = True
        if near:
            pairs, gap = _close_pairs(xy, self._order, diameter, self._reach)
        else:
            pairs, gap = _NO_PAIRS, _NO_GAPS
        if not self.exact:
            per_robot = np.full(n, self._reach)
            np.minimum.at(per_robot, pairs.ravel(), np.repeat(gap, 2))
            now = float(per_robot.min())
            np.minimum(self.robot_min_clearance, per_robot, out=self.robot_min_clearance)
        self.clearance_now = now
        self.min_clearance = min(self.min_clearance, now)

        if pairs.size == 0:
            self._near_misses(pairs, touching)
            return
        below = pairs[gap < self.threshold]
        if below.size:
            self.time_below += dt
            robots = np.unique(below)
            self.robot_time_below[robots] += dt
            for name, mask in self._groups.items():
                if mask[robots].any():
                    self.group_time_below[name] += dt
        self._near_misses(pairs[gap < self.near_miss], touching)

    def _contacts(self, contact_pairs: np.ndarray | None) -> np.ndarray:
        """Count contacts that begin now; returns the robot-robot pair keys touching now."""
        n = self.num_robots
        empty = contact_pairs is None or len(contact_pairs) == 0
        if empty and self._touching.size == 0 and not self._any_on_obstacle:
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
        for name, mask in self._groups.items():
            self.group_contacts[name] += int((mask[new // n] | mask[new % n]).sum())
        self._touching = keys

        obstacle = (cp >= 0).sum(axis=1) == 1
        on = np.zeros(n, dtype=bool)
        on[cp[obstacle].max(axis=1)] = True
        started = on & ~self._on_obstacle
        self.obstacle_contacts += int(started.sum())
        self.robot_obstacle_contacts += started
        self._on_obstacle = on
        self._any_on_obstacle = bool(on.any())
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

    def group_summary(self) -> dict[str, dict]:
        """Per named group: its robots' figures. ``min_clearance_m`` is the smallest
        clearance of a group robot to any robot (of either group), ``time_below_clearance_s``
        the time while a group robot is in a pair below the threshold, ``contacts`` the
        robot-robot contact events with a group robot in them."""
        out = {}
        for name, mask in self._groups.items():
            low = float(self.robot_min_clearance[mask].min()) if mask.any() else np.inf
            out[name] = {
                "robots": int(mask.sum()),
                "min_clearance_m": float(low) if np.isfinite(low) else None,
                "time_below_clearance_s": float(self.group_time_below[name]),
                "contacts": int(self.group_contacts[name]),
                "near_misses": int(self.robot_near_misses[mask].sum()),
                "obstacle_contacts": int(self.robot_obstacle_contacts[mask].sum()),
            }
        return out


_NO_PAIRS = np.zeros((0, 2), dtype=np.int64)
_NO_GAPS = np.zeros(0)


@njit(cache=True)
def _sort_by_x(xy: np.ndarray, order: np.ndarray) -> None:
    """Sort the permutation ``order`` by x in place: insertion sort, which is linear on the
    last tick's order (robots move a few centimetres per tick)."""
    for a in range(1, order.size):
        k = order[a]
        x = xy[k, 0]
        b = a - 1
        while b >= 0 and xy[order[b], 0] > x:
            order[b + 1] = order[b]
            b -= 1
        order[b + 1] = k


@njit(cache=True)
def _nearest(xy: np.ndarray, order: np.ndarray, diameter: float, minima: np.ndarray) -> float:
    """Every robot's clearance to its nearest neighbour (centre distance - ``diameter``):
    folded into ``minima [N]`` in place; returns the smallest (inf for a lone robot).

    ``order``, the robots sorted by x at the latest tick, is sorted anew first. From each
    robot outwards in both directions until the x distance alone is no shorter than the best
    distance found; squared distances are compared and the root taken once (the root is
    monotone: the same bits).
    """
    n = xy.shape[0]
    _sort_by_x(xy, order)
    xs, ys = xy[order, 0], xy[order, 1]
    smallest = np.inf
    for a in range(n):
        x, y = xs[a], ys[a]
        squared = np.inf
        for b in range(a + 1, n):
            dx = x - xs[b]
            if dx * dx >= squared:
                break
            dy = y - ys[b]
            squared = min(squared, dx * dx + dy * dy)
        for b in range(a - 1, -1, -1):
            dx = x - xs[b]
            if dx * dx >= squared:
                break
            dy = y - ys[b]
            squared = min(squared, dx * dx + dy * dy)
        gap = np.sqrt(squared) - diameter
        i = order[a]
        minima[i] = min(minima[i], gap)
        smallest = min(smallest, gap)
    return smallest


@njit(cache=True)
def _close_pairs(
    xy: np.ndarray, order: np.ndarray, diameter: float, reach: float
) -> tuple[np.ndarray, np.ndarray]:
    """Pairs ``[K, 2]`` (i < j) whose clearance (centre distance - ``diameter``) is at most
    ``reach``, and their clearances ``[K]``; ``order`` sorts the robots by x."""
    n = xy.shape[0]
    limit = diameter + reach
    found = []
    for a in range(n):
        i = order[a]
        for b in range(a + 1, n):
            j = order[b]
            dx = xy[j, 0] - xy[i, 0]
            if dx > limit:
                break
            dy = xy[j, 1] - xy[i, 1]
            d = np.sqrt(dx * dx + dy * dy)
            if d <= limit:
                found.append((min(i, j), max(i, j), d - diameter))
    pairs = np.empty((len(found), 2), dtype=np.int64)
    gap = np.empty(len(found))
    for k, (i, j, g) in enumerate(found):
        pairs[k, 0], pairs[k, 1], gap[k] = i, j, g
    return pairs, gap
