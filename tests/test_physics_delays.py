"""The LoRR v3 delay model (sjrl.physics.delays) and its settings: the kit's rules, the
statistics of each event and duration model, seeding, and the scenario keys."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import norm

from sjrl.errors import ParamError, ScenarioError
from sjrl.physics.delays import LorrDelays
from sjrl.physics.params import DisturbanceParams, RobotParams
from sjrl.scenario import parse_scenario


def delays(num_robots: int = 1, seed: int = 0, **fields) -> LorrDelays:
    fields.setdefault("lorr_event", "bernoulli")
    return LorrDelays(DisturbanceParams(**fields), num_robots, seed)


def run(gen: LorrDelays, ticks: int) -> np.ndarray:
    """[ticks, N] bool: who is delayed at each tick."""
    return np.stack([gen.next_tick() for _ in range(ticks)])


# The kit's rules -------------------------------------------------------------------------
def test_the_kits_own_test_case():
    # Start-Kit tests/delay_generator_test.cpp: pDelay 1, min = max = 2, one agent.
    gen = delays(lorr_p=1.0, lorr_min=2, lorr_max=2)
    delayed = run(gen, 6)
    assert delayed.all()  # a new delay starts as soon as the last one ends
    assert gen.intervals() == [[[0, 2], [2, 4], [4, 6]]]


def test_an_interval_holds_the_robot_from_its_start_up_to_but_not_at_its_end():
    gen = delays(num_robots=50, seed=3, lorr_p=0.05, lorr_min=1, lorr_max=6)
    delayed = run(gen, 300)
    expected = np.zeros_like(delayed)
    for robot, intervals in enumerate(gen.intervals()):
        for start, end in intervals:
            assert 1 <= end - start <= 6
            expected[start:end, robot] = True
    assert gen.intervals() and np.array_equal(delayed, expected)


def test_a_robot_is_not_delayed_twice_at_once():
    gen = delays(num_robots=20, lorr_event="poisson", lorr_p=0.2, lorr_min=3, lorr_max=9)
    run(gen, 400)
    for intervals in gen.intervals():
        for (_, end), (start, _) in zip(intervals, intervals[1:], strict=False):
            assert start >= end


def test_delayed_at_generates_up_to_the_tick_and_keeps_its_answer():
    gen = delays(num_robots=30, lorr_p=0.1, lorr_min=1, lorr_max=4)
    at_5 = gen.delayed_at(5)
    assert gen.tick == 6
    assert np.array_equal(gen.delayed_at(5), at_5)  # the same tick again: no new draws
    assert gen.tick == 6
    with pytest.raises(ValueError, match="before"):
        gen.delayed_at(3)


def test_off_model_is_refused():
    with pytest.raises(ValueError, match="off"):
        LorrDelays(DisturbanceParams(), 3, 0)


def test_intervals_list_every_robot():
    gen = delays(num_robots=4, lorr_p=0.0)
    run(gen, 10)
    assert gen.intervals() == [[], [], [], []]


# Statistics ------------------------------------------------------------------------------
def test_bernoulli_delays_each_available_robot_with_probability_p():
    p, n, ticks = 0.03, 200, 1500
    gen = delays(num_robots=n, seed=1, lorr_p=p, lorr_min=1, lorr_max=8)
    offered = 0
    for _ in range(ticks):
        offered += int(np.count_nonzero(gen.remaining <= 1))  # available after the countdown
        gen.next_tick()
    started = len(gen.events()[0])
    sigma = math.sqrt(p * (1 - p) / offered)
    assert abs(started / offered - p) < 4 * sigma


def test_poisson_starts_team_size_times_p_delays_per_tick_on_average():
    p, n, ticks = 0.02, 100, 3000
    # One-tick delays: every robot is available again at the next tick, so the cap by the
    # number of available robots never binds and the count is Poisson(n * p).
    gen = delays(num_robots=n, seed=2, lorr_event="poisson", lorr_p=p, lorr_min=1, lorr_max=1)
    run(gen, ticks)
    _, start, _ = gen.events()
    counts = np.bincount(start, minlength=ticks)
    lam = n * p
    assert abs(counts.mean() - lam) < 4 * math.sqrt(lam / ticks)
    assert abs(counts.var() - lam) < 0.2 * lam  # Poisson: variance = mean


def test_poisson_chooses_robots_uniformly():
    gen = delays(num_robots=10, seed=4, lorr_event="poisson", lorr_p=0.1, lorr_min=1, lorr_max=1)
    run(gen, 4000)
    per_robot = np.bincount(gen.events()[0], minlength=10)
    expected = per_robot.sum() / 10
    assert np.abs(per_robot - expected).max() < 4 * math.sqrt(expected)


def durations(**fields) -> np.ndarray:
    gen = delays(num_robots=100, seed=5, lorr_p=0.5, **fields)
    run(gen, 400)
    _, start, end = gen.events()
    return end - start


def test_uniform_durations_cover_min_to_max_evenly():
    d = durations(lorr_min=2, lorr_max=7, lorr_duration="uniform")
    assert d.min() == 2 and d.max() == 7
    assert set(np.unique(d)) == set(range(2, 8))
    sigma = math.sqrt((6**2 - 1) / 12 / d.size)
    assert abs(d.mean() - 4.5) < 4 * sigma


def test_gaussian_durations_have_the_kits_mean_and_spread():
    lo, hi = 1, 21  # mean 1 + 0.5 * 20 = 11, std 0.1 * 20 = 2: clipping is 5 sigma away
    d = durations(lorr_min=lo, lorr_max=hi, lorr_duration="gaussian", lorr_std_ratio=0.1)
    assert lo <= d.min() and d.max() <= hi
    assert abs(d.mean() - 11) < 4 * 2 / math.sqrt(d.size)
    assert abs(d.std() - 2) < 0.15 * 2


def test_gaussian_durations_are_rounded_and_clipped():
    lo, hi, mean_ratio, std_ratio = 1, 6, 0.9, 0.4
    d = durations(lorr_min=lo, lorr_max=hi, lorr_duration="gaussian",
                  lorr_mean_ratio=mean_ratio, lorr_std_ratio=std_ratio)  # fmt: skip
    assert lo <= d.min() and d.max() == hi
    # The mean of clip(round(X), lo, hi) for X ~ N(mean, std).
    span = hi - lo
    mean, std = lo + mean_ratio * span, std_ratio * span
    k = np.arange(lo, hi + 1)
    upper = np.where(k == hi, np.inf, k + 0.5)
    lower = np.where(k == lo, -np.inf, k - 0.5)
    prob = norm.cdf(upper, mean, std) - norm.cdf(lower, mean, std)
    expected = float((k * prob).sum())
    spread = math.sqrt(float((k**2 * prob).sum()) - expected**2)
    assert abs(d.mean() - expected) < 4 * spread / math.sqrt(d.size)


def test_gaussian_without_spread_rounds_half_away_from_zero():
    # mean 1 + 0.5 * 3 = 2.5: std::lround gives 3 (numpy's rint would give 2).
    d = durations(lorr_min=1, lorr_max=4, lorr_duration="gaussian", lorr_std_ratio=0.0)
    assert set(np.unique(d)) == {3}


def test_equal_min_and_max_give_that_duration():
    assert set(np.unique(durations(lorr_min=4, lorr_max=4, lorr_duration="gaussian",
                                   lorr_std_ratio=1.0))) == {4}  # fmt: skip


# Seeds -----------------------------------------------------------------------------------
def intervals(seed: int, **fields) -> list:
    gen = delays(num_robots=20, seed=seed, lorr_p=0.05, lorr_min=1, lorr_max=5, **fields)
    run(gen, 200)
    return gen.intervals()


def test_same_seed_same_intervals_other_seed_other_intervals():
    assert intervals(7) == intervals(7)
    assert intervals(7) != intervals(8)


def test_lorr_seed_replaces_the_run_seed():
    assert intervals(1, lorr_seed=11) == intervals(2, lorr_seed=11)
    assert intervals(1, lorr_seed=11) != intervals(1)


def test_durations_do_not_shift_which_robots_are_delayed():
    # Separate streams: at the first tick (everyone available) the same robots are chosen
    # whatever the duration model draws.
    gen_a = delays(num_robots=40, seed=9, lorr_p=0.2, lorr_min=1, lorr_max=1)
    gen_b = delays(num_robots=40, seed=9, lorr_p=0.2, lorr_min=1, lorr_max=9)
    first = gen_a.next_tick()
    assert first.any() and np.array_equal(first, gen_b.next_tick())
    assert gen_a.remaining.max() == 1 and gen_b.remaining.max() > 1


# Settings --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("fields", "field", "fragment"),
    [
        ({"lorr_event": "often"}, "lorr_event", "none, bernoulli, poisson"),
        ({"lorr_duration": "normal"}, "lorr_duration", "uniform, gaussian"),
        ({"lorr_p": 1.5}, "lorr_p", "[0, 1]"),
        ({"lorr_min": 0}, "lorr_min", "positive integer"),
        ({"lorr_min": 1.5}, "lorr_min", "positive integer"),
        ({"lorr_min": 3, "lorr_max": 2}, "lorr_max", ">= lorr_min"),
        ({"lorr_duration": "gaussian", "lorr_mean_ratio": 1.2}, "lorr_mean_ratio", "[0, 1]"),
        ({"lorr_duration": "gaussian", "lorr_std_ratio": -0.1}, "lorr_std_ratio", ">= 0"),
        ({"lorr_seed": -1}, "lorr_seed", "integer >= 0"),
    ],
)
def test_bad_lorr_settings_name_the_field(fields, field, fragment):
    with pytest.raises(ParamError, match=field) as err:
        DisturbanceParams(**fields)
    assert err.value.field == field and fragment in err.value.reason


def test_ratios_are_checked_only_for_the_gaussian_like_the_kit():
    assert DisturbanceParams(lorr_mean_ratio=3.0).lorr_mean_ratio == 3.0


def test_integral_floats_become_ints():
    p = DisturbanceParams(lorr_event="bernoulli", lorr_min=2.0, lorr_max=5.0, lorr_seed=3.0)
    assert (p.lorr_min, p.lorr_max, p.lorr_seed) == (2, 5, 3)
    assert all(type(x) is int for x in (p.lorr_min, p.lorr_max, p.lorr_seed))
    assert RobotParams(ticks_per_action=4.0).ticks_per_action == 4
    with pytest.raises(ParamError, match="ticks_per_action"):
        RobotParams(ticks_per_action=0)


def test_the_model_counts_as_a_disturbance():
    assert not DisturbanceParams().lorr and not DisturbanceParams().active
    assert DisturbanceParams(lorr_event="poisson").lorr
    assert DisturbanceParams(lorr_event="poisson").active


SCENARIO = {
    "map": {"generator": "empty:8x8"},
    "agents": {"count": 4},
    "execution": {"mode": "physics"},
}


def test_scenario_keys_reach_the_parameters():
    data = {
        **SCENARIO,
        "robot": {"fidelity": "ticks", "ticks_per_action": 5},
        "disturbance": {"level": "delay10", "lorr_event": "poisson", "lorr_p": 0.01,
                        "lorr_min": 2, "lorr_max": 9, "lorr_duration": "gaussian",
                        "lorr_mean_ratio": 0.3, "lorr_std_ratio": 0.2, "lorr_seed": 42},
    }  # fmt: skip
    s = parse_scenario(data, None, Path("."))
    d, r = s.disturbance.params(), s.robot.params()
    assert (d.lorr_event, d.lorr_p, d.lorr_min, d.lorr_max) == ("poisson", 0.01, 2, 9)
    assert (d.lorr_duration, d.lorr_mean_ratio, d.lorr_std_ratio) == ("gaussian", 0.3, 0.2)
    assert d.lorr_seed == 42 and d.delay_prob == 0.1  # the level stays
    assert r.fidelity == "ticks" and r.ticks_per_action == 5
    again = parse_scenario(s.to_dict(), None, Path("."))
    assert again.disturbance.params() == d and again.robot.params() == r


def test_scenario_defaults_leave_the_model_off():
    s = parse_scenario(SCENARIO, None, Path("."))
    assert not s.disturbance.params().lorr
    assert "lorr_event" not in s.to_dict()["disturbance"]


@pytest.mark.parametrize(
    ("table", "body", "where"),
    [
        ("disturbance", {"lorr_event": "sometimes"}, "[disturbance] lorr_event"),
        ("disturbance", {"lorr_duration": 3}, "[disturbance] lorr_duration"),
        ("disturbance", {"lorr_event": "bernoulli", "lorr_p": 2}, "[disturbance] lorr_p"),
        ("disturbance", {"lorr_min": 4, "lorr_max": 2}, "[disturbance] lorr_max"),
        ("robot", {"ticks_per_action": 2.5}, "[robot] ticks_per_action"),
        ("robot", {"fidelity": "grid"}, "[robot] fidelity"),
    ],
)
def test_bad_scenario_keys_are_one_line_errors(table, body, where):
    with pytest.raises(ScenarioError) as err:
        parse_scenario({**SCENARIO, table: body}, None, Path("."))
    assert str(err.value).startswith(where) and "\n" not in str(err.value)
