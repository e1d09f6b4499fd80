"""Seeded disturbances: neutral level, statistical rates, determinism, validation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sjrl.physics.disturbances import Disturbances
from sjrl.physics.params import LEVELS, DisturbanceParams, level


def make(name_or_params, n=200, seed=0) -> Disturbances:
    p = level(name_or_params) if isinstance(name_or_params, str) else name_or_params
    return Disturbances(p, n, np.random.default_rng(seed))


def run_stops(d: Disturbances, seconds: float, dt: float) -> np.ndarray:
    """[ticks, N] stop masks over [0, seconds)."""
    return np.array([d.stopped(k * dt, dt) for k in range(round(seconds / dt))])


def test_none_changes_nothing():
    d = make("none")
    assert not d.params.active
    assert np.all(d.speed_factor == 1.0)
    assert np.all(d.action_delay(np.arange(200)) == 0.0)
    assert not run_stops(d, 100.0, 0.5).any()
    w = np.random.default_rng(1).normal(size=(200, 2))
    out = d.perturb(w)
    assert np.array_equal(out, w) and out is not w


def test_levels_are_valid_and_named():
    assert list(LEVELS) == ["none", "delay10", "delay30", "low", "medium", "high"]
    assert level("delay10").delay_prob == 0.1 and level("delay30").delay_prob == 0.3
    for name in ("delay10", "delay30"):
        p = level(name)
        assert (p.delay_min, p.delay_max) == (0.5, 2.0)
        assert p.speed_min == 1.0 and p.stop_rate == 0 and p.wheel_noise == 0
    # low < medium < high in every kind.
    keys = ("delay_prob", "stop_rate", "wheel_noise")
    for lo, hi in (("low", "medium"), ("medium", "high")):
        for k in keys:
            assert getattr(level(lo), k) < getattr(level(hi), k), (lo, hi, k)
        assert level(lo).speed_min > level(hi).speed_min
    with pytest.raises(ValueError, match=r"unknown disturbance level 'huge' \(levels: none, "):
        level("huge")


def test_action_delays_match_their_rate_and_range():
    p = level("delay30")
    d = make(p, n=100)
    delays = np.concatenate([d.action_delay(np.arange(100)) for _ in range(200)])
    hit = delays > 0
    assert abs(hit.mean() - 0.3) < 0.02  # 20 000 draws: std 0.003
    assert delays[hit].min() >= 0.5 and delays[hit].max() <= 2.0
    assert abs(delays[hit].mean() - 1.25) < 0.03
    assert d.action_delay(np.array([3, 7])).shape == (2,)


def test_speed_factors_cover_their_range():
    d = make("high", n=2000)
    s = d.speed_factor
    assert s.shape == (2000,)
    assert s.min() >= 0.5 and s.max() <= 1.0
    assert abs(s.mean() - 0.75) < 0.02


def test_stops_match_poisson_rate_and_durations():
    p = DisturbanceParams(stop_rate=0.05, stop_min=1.0, stop_max=3.0)
    d = make(p, n=200)
    T, dt = 400.0, 0.25
    mask = run_stops(d, T, dt)
    expected = 0.05 * T * 200  # 4000 stop starts
    assert abs(d.stops_started.sum() - expected) < 4 * np.sqrt(expected)
    # Fraction of time stopped: a point is free iff no stop began in the preceding stop
    # length, so P(stopped) = 1 - exp(-rate * E[length]) (~0.095 here), plus one tick of
    # discretisation per stop at most.
    frac = mask.mean()
    p_stop = 1 - np.exp(-0.05 * 2.0)
    assert p_stop - 0.01 < frac < p_stop + 0.05 * dt + 0.01


def test_stops_do_not_depend_on_the_tick():
    p = DisturbanceParams(stop_rate=0.1, stop_min=0.5, stop_max=1.0)
    fine = run_stops(make(p, n=20, seed=4), 50.0, 0.1)
    coarse = run_stops(make(p, n=20, seed=4), 50.0, 0.5)
    # A coarse tick is stopped iff one of its five fine ticks is.
    assert np.array_equal(coarse, fine.reshape(100, 5, 20).any(axis=1))


def test_wheel_noise_is_multiplicative_with_its_std():
    d = make("medium", n=5000)
    w = np.full((5000, 2), 2.0)
    out = d.perturb(w)
    rel = out / w - 1
    assert abs(rel.std() - 0.05) < 0.003 and abs(rel.mean()) < 0.003
    assert np.all(d.perturb(np.zeros((5000, 2))) == 0)  # standing wheels stay standing
    with pytest.raises(ValueError, match=r"shape \(5000, 2\)"):
        d.perturb(np.zeros((5000, 3)))


def test_determinism_by_seed():
    def sample(seed):
        d = make("high", n=50, seed=seed)
        return (
            d.speed_factor,
            d.action_delay(np.arange(50)),
            run_stops(d, 200.0, 0.5),
            d.perturb(np.ones((50, 2))),
        )

    a, b, c = sample(7), sample(7), sample(8)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x, y)
    assert not np.array_equal(a[0], c[0]) and not np.array_equal(a[1], c[1])


def test_kinds_draw_from_separate_streams():
    # Drawing action delays must not shift the stop times (and so on).
    p = level("high")
    quiet, busy = make(p, n=30, seed=3), make(p, n=30, seed=3)
    busy.action_delay(np.arange(30))
    busy.perturb(np.ones((30, 2)))
    assert np.array_equal(run_stops(quiet, 300.0, 1.0), run_stops(busy, 300.0, 1.0))


def test_stopped_rejects_time_going_back():
    d = make("high", n=3)
    d.stopped(5.0, 0.1)
    with pytest.raises(ValueError, match="time went back"):
        d.stopped(4.0, 0.1)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("delay_prob", 1.5, "delay_prob must be <= 1"),
        ("delay_prob", -0.1, "delay_prob must be >= 0"),
        ("delay_max", 0.1, r"delay_max \(0.1\) must be >= delay_min"),
        ("speed_min", 0.0, r"speed_min must be in \(0, 1\]"),
        ("speed_max", 1.2, r"speed_max must be in \[speed_min, 1\]"),
        ("stop_rate", -1.0, "stop_rate must be >= 0"),
        ("stop_max", 0.5, r"stop_max \(0.5\) must be >= stop_min"),
        ("wheel_noise", float("nan"), "wheel_noise must be finite"),
        ("stop_min", "2", "stop_min must be a number"),
        ("wheel_noise", True, "wheel_noise must be a number"),
    ],
)
def test_validation_names_the_field(field, value, message):
    with pytest.raises(ValueError, match=f"DisturbanceParams.{message}"):
        DisturbanceParams(**{field: value})


def test_overrides_through_replace_are_validated():
    p = dataclasses.replace(level("low"), delay_prob=0.5)
    assert p.delay_prob == 0.5 and p.stop_rate == level("low").stop_rate
    with pytest.raises(ValueError, match="speed_min"):
        dataclasses.replace(level("low"), speed_min=2.0)
    assert DisturbanceParams(delay_prob=np.float64(0.2), stop_rate=np.int64(1)).active
