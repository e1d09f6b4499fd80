"""SafetyMonitor on hand cases: clearances, threshold time, contacts, near misses."""

from __future__ import annotations

import time

import numpy as np
import pytest

from sjrl.physics.safety import SafetyMonitor

# Dyadic numbers keep every clearance exact in floating point.
R = 0.25
THRESHOLD = 0.125
NEAR = 0.0625


def monitor(n=2, **kw) -> SafetyMonitor:
    return SafetyMonitor(n, R, threshold=THRESHOLD, near_miss=NEAR, **kw)


def pair(gap: float, y: float = 0.0) -> np.ndarray:
    """Two robots on a horizontal line whose clearance is ``gap``."""
    return np.array([[0.0, y], [2 * R + gap, y]])


def test_two_robots_approaching():
    m = monitor()
    gaps = [1.0, 0.5, 0.25, 0.125, 0.0625, 0.03125, 0.25]
    for k, g in enumerate(gaps):
        m.observe(k * 0.5, 0.5, pair(g))
        assert m.clearance_now == g
    s = m.summary()
    assert s["min_clearance_m"] == 0.03125
    assert s["per_robot"]["min_clearance_m"] == [0.03125, 0.03125]
    # Below 0.125 (strictly) during the ticks at 0.0625 and 0.03125.
    assert s["time_below_clearance_s"] == 1.0
    assert s["per_robot"]["time_below_clearance_s"] == [1.0, 1.0]
    assert s["contacts"] == 0
    assert s["near_misses"] == 1  # one episode below 0.0625 (entered at 0.03125)
    assert s["observed_s"] == 3.5


def test_clearance_without_close_pairs():
    exact = monitor(3)
    rough = monitor(3, exact=False)
    xy = np.array([[0.0, 0.0], [1.5, 0.0], [1.5, 2.0]])
    for m in (exact, rough):
        m.observe(0.0, 0.1, xy)
    assert exact.clearance_now == 1.0  # centres 1.5 m apart
    assert exact.summary()["per_robot"]["min_clearance_m"] == [1.0, 1.0, 1.5]
    # Only close pairs measured: the clearance is known to be at least the threshold.
    assert rough.clearance_now == THRESHOLD
    assert rough.summary()["time_below_clearance_s"] == 0.0


def test_rough_mode_measures_close_pairs_exactly():
    m = monitor(3, exact=False)
    m.observe(0.0, 0.1, np.array([[0.0, 0.0], [0.5625, 0.0], [5.0, 5.0]]))
    assert m.clearance_now == 0.0625
    assert m.summary()["per_robot"]["min_clearance_m"] == [0.0625, 0.0625, THRESHOLD]


def test_threshold_time_overall_and_per_robot():
    m = monitor(4)
    far = [10.0, 0.0]
    # Robots 0-1 close for three ticks, robots 2-3 for two ticks overlapping one of them.
    frames = [
        [[0, 0], [0.5625, 0], far, [20, 0]],  # 0-1 below
        [[0, 0], [0.5625, 0], [10, 0], [10.5625, 0]],  # both pairs below
        [[0, 0], [0.5625, 0], [10, 0], [10.5625, 0]],  # both pairs below
        [[0, 0], [3, 0], [10, 0], [13, 0]],  # none
    ]
    for k, xy in enumerate(frames):
        m.observe(k * 0.25, 0.25, np.array(xy, dtype=float))
    s = m.summary()
    assert s["time_below_clearance_s"] == 0.75
    assert s["per_robot"]["time_below_clearance_s"] == [0.75, 0.75, 0.5, 0.5]
    # Exactly at the threshold is not below it.
    m2 = monitor()
    m2.observe(0.0, 1.0, pair(THRESHOLD))
    assert m2.summary()["time_below_clearance_s"] == 0.0


def test_contact_counts_once_per_event():
    m = monitor(3)
    xy = np.array([[0.0, 0.0], [0.5, 0.0], [5.0, 0.0]])  # 0 and 1 touch
    touching = np.array([[0, 1]])
    for k in range(5):
        m.observe(k * 0.1, 0.1, xy, touching)
    assert m.contacts == 1
    m.observe(0.5, 0.1, xy, np.array([[1, 0], [0, 1]]))  # order and duplicates do not matter
    assert m.contacts == 1
    m.observe(0.6, 0.1, xy, np.zeros((0, 2), dtype=int))  # apart
    m.observe(0.7, 0.1, xy, touching)  # a second event
    m.observe(0.8, 0.1, xy, np.array([[0, 1], [2, 1]]))  # and a new pair
    s = m.summary()
    assert s["contacts"] == 3
    assert s["per_robot"]["contacts"] == [2, 3, 1]
    assert s["min_clearance_m"] == 0.0


def test_obstacle_contacts_are_separate():
    m = monitor(2)
    xy = pair(2.0)
    m.observe(0.0, 0.1, xy, np.array([[0, -1]]))
    m.observe(0.1, 0.1, xy, np.array([[-1, 0]]))
    m.observe(0.2, 0.1, xy, np.array([[-1, -1]]))  # nothing of ours: ignored
    m.observe(0.3, 0.1, xy, np.array([[0, -1], [1, -1]]))
    s = m.summary()
    assert s["contacts"] == 0
    assert s["obstacle_contacts"] == 3
    assert s["per_robot"]["obstacle_contacts"] == [2, 1]
    with pytest.raises(ValueError, match=r"indices must be in \[-1, 2\)"):
        m.observe(0.4, 0.1, xy, np.array([[0, 2]]))


def test_near_miss_counting():
    m = monitor(2)
    gaps = [0.5, 0.05, 0.04, 0.05, 0.5, 0.03, 1.0, 0.0625, 0.0]
    for k, g in enumerate(gaps):
        m.observe(k * 0.1, 0.1, pair(g))
    # Episodes below 0.0625: [0.05, 0.04, 0.05], [0.03], [0.0]. The clearance 0.0625 is
    # not below; 0.0 without a reported contact is still a near miss.
    assert m.near_misses == 3
    assert m.summary()["per_robot"]["near_misses"] == [3, 3]


def test_near_miss_that_ends_in_contact_is_a_contact():
    m = monitor(2)
    m.observe(0.0, 0.1, pair(0.5))
    m.observe(0.1, 0.1, pair(0.03125))
    assert m.near_misses == 1  # counted on entry
    m.observe(0.2, 0.1, pair(0.0), np.array([[0, 1]]))
    assert (m.near_misses, m.contacts) == (0, 1)  # the episode was a contact after all
    m.observe(0.3, 0.1, pair(0.03125))  # parts, same episode: nothing new
    m.observe(0.4, 0.1, pair(0.5))
    m.observe(0.5, 0.1, pair(0.0), np.array([[0, 1]]))  # straight into contact
    s = m.summary()
    assert (s["near_misses"], s["contacts"]) == (0, 2)
    assert s["per_robot"]["near_misses"] == [0, 0]


def test_single_robot_and_empty_summary():
    m = SafetyMonitor(1, 0.3)
    m.observe(0.0, 0.1, np.zeros((1, 2)))
    s = m.summary()
    assert s["min_clearance_m"] is None and s["per_robot"]["min_clearance_m"] == [None]
    assert s["observed_s"] == 0.1
    with pytest.raises(ValueError, match=r"xy must have shape \(1, 2\)"):
        m.observe(0.1, 0.1, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="radius must be > 0"):
        SafetyMonitor(2, 0.0)


def test_fleet_of_256_is_fast():
    rng = np.random.default_rng(0)
    cells = rng.choice(33 * 57, 256, replace=False)
    base = np.stack([cells % 57, -(cells // 57)], axis=1).astype(float)
    m = SafetyMonitor(256, 0.3)
    t0 = time.perf_counter()
    for k in range(200):
        m.observe(k * 0.02, 0.02, base + rng.normal(0, 0.05, base.shape))
    per_tick = (time.perf_counter() - t0) / 200
    assert per_tick < 2e-3, f"{per_tick * 1e3:.2f} ms per tick"
    assert 0.0 < m.summary()["min_clearance_m"] < 0.4  # neighbours 1 m apart, jittered
