"""The time course of a run: windows, steady state, decay, stuck agents and stall verdicts."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sjrl import cli
from sjrl.episode import Episode
from sjrl.grid import Map
from sjrl.guidance import HeuristicTable, resolve
from sjrl.timecourse import StallWatch, late_over_early, time_course, world_record


def course(goals, moved=None, last=(), window=4, warmup=None):
    goals = np.asarray(goals)
    moved = np.ones(goals.size, bool) if moved is None else np.asarray(moved, bool)
    return time_course(goals, moved, np.asarray(last, dtype=np.int64), window, warmup)


def test_windows_steady_state_and_decay_by_hand():
    # 10 timesteps, windows of 4: [2, 2, 2, 2] [1, 1, 1, 1] [0, 0] (the remainder).
    c = course([2, 2, 2, 2, 1, 1, 1, 1, 0, 0], window=4, warmup=4)
    assert c.windows == (2.0, 1.0, 0.0)
    assert c.steady == pytest.approx(4 / 6)  # timesteps 5..10
    # Last 4 timesteps 1, 1, 0, 0 (0.5) over the best full window after the warm-up (1.0).
    assert c.decay == pytest.approx(0.5)
    assert c.warmup == 4 and c.verdict == "ok" and c.verdict_t is None


def test_default_warmup_is_half_the_run_and_a_steady_run_does_not_decay():
    c = course([1] * 12, window=4)
    assert c.warmup == 6 and c.steady == 1.0 and c.decay == 1.0


def test_late_over_early_compares_the_last_fifth_with_the_second_and_third_tenths():
    # 20 timesteps: early = timesteps 3..6 (indices 2..5), late = timesteps 17..20.
    goals = np.zeros(20)
    goals[2:6] = 2  # early mean 2
    goals[16:] = [1, 1, 0, 1]  # late mean 0.75
    goals[[0, 1, 6, 15]] = 9  # outside both spans: no effect
    assert late_over_early(goals) == pytest.approx(0.375)
    # 10,000 timesteps: exactly the 8,001-10,000 over 1,001-3,000.
    goals = np.zeros(10_000)
    goals[1000:3000], goals[8000:] = 2.0, 1.8
    goals[999], goals[3000], goals[7999] = 100, 100, 100
    assert late_over_early(goals) == pytest.approx(0.9)
    assert late_over_early(np.zeros(100)) is None  # nothing finished early: no ratio
    assert late_over_early(np.ones(3)) is None  # too short to have both spans


def test_stuck_agents_finished_no_goal_in_the_last_window():
    c = course([1] * 8, last=[8, 4, 5, 0], window=4)  # last window: timesteps 5..8
    assert c.stuck_agents == 2  # agents 1 (last goal at 4) and 3 (none)


def test_livelock_and_gridlock_with_their_first_timestep():
    # Goals stop after timestep 3; agents keep moving: a livelock from timestep 4.
    live = course([1, 1, 1, 0, 0, 0, 0, 0], moved=[1] * 8, window=4)
    assert (live.verdict, live.verdict_t) == ("livelock", 4)
    # Nothing moves from timestep 5 on: the gridlock wins over the livelock before it.
    grid = course([1, 1, 0, 0, 0, 0, 0, 0, 0], moved=[1, 1, 1, 1, 0, 0, 0, 0, 0], window=4)
    assert (grid.verdict, grid.verdict_t) == ("gridlock", 5)
    # One goal inside every window keeps it ok.
    assert course([0, 0, 0, 1] * 3, window=4).verdict == "ok"


def test_stall_watch_reports_at_the_window_and_resets():
    watch = StallWatch(3)
    assert [watch.update(True, 0) for _ in range(3)] == [None, None, "livelock"]
    assert watch.update(True, 1) is None  # a goal resets the count
    assert [watch.update(False, 0) for _ in range(3)] == [None, None, "gridlock"]
    with pytest.raises(ValueError, match="window"):
        StallWatch(0)


def test_world_record_counts_what_the_world_did():
    m = Map.from_text("......\n......\n......")
    w = resolve("uniform", m)
    episode = Episode.start(m, "r2", 4, 0, "causal_pibt", HeuristicTable(m, w, True), w)
    episode.run(40)
    goals, moved, last_goal_t = world_record(episode.world)
    assert goals.shape == moved.shape == (40,)
    assert goals.sum() == episode.world.finished > 0
    assert moved.any()
    assert last_goal_t.max() <= 40 and (last_goal_t > 0).sum() <= 4


def _run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_run_reports_the_time_course_and_draws_the_timeline(capsys, tmp_path):
    summary, png = tmp_path / "s.json", tmp_path / "t.png"
    code, out, err = _run(capsys, "run", "--steps", 300, "--num-seeds", 2, "--window", 100,
                          "--json", summary, "--timeline", png)  # fmt: skip
    assert code == 0, err
    assert "steady" in out and "throughput per 100 timesteps" in out
    doc = json.loads(summary.read_text())
    course = doc["time_course"]
    assert course["window"] == 100 and doc["warmup"] == 150
    assert len(course["windows"]["per_seed"]) == 2 and len(course["windows"]["mean"]) == 3
    assert course["verdicts"] == ["ok", "ok"] and course["stopped_at"] == [None, None]
    assert len(doc["steady_throughput"]["per_seed"]) == 2
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_stop_on_gridlock_ends_a_stalling_seed_and_says_so(capsys, tmp_path):
    # The standard model's PIBT stalls on Random-20 at 256 agents within a few hundred steps.
    summary = tmp_path / "s.json"
    code, out, err = _run(capsys, "run", "--map", "random-32-32-20", "--agents", 256,
                          "--model", "standard", "--steps", 3000, "--window", 64,
                          "--num-seeds", 1, "--stop-on-gridlock", "--json", summary)  # fmt: skip
    assert code == 0, err
    doc = json.loads(summary.read_text())
    course = doc["time_course"]
    (stopped,) = course["stopped_at"]
    assert stopped is not None and stopped < 3000
    assert course["verdicts"][0] in ("gridlock", "livelock")
    assert stopped == course["verdict_t"][0] + 64 - 1
    assert ", stopped" in out


def test_stop_on_gridlock_is_refused_for_physical_runs(capsys, tmp_path):
    scenario = tmp_path / "p.toml"
    scenario.write_text('[map]\ngenerator = "empty:6x6"\n[agents]\ncount = 2\n'
                        '[execution]\nmode = "physics"\n')  # fmt: skip
    code, _, err = _run(capsys, "run", scenario, "--stop-on-gridlock")
    assert code == 2 and "--stop-on-gridlock: ends grid runs only" in err


@pytest.mark.parametrize(
    ("flags", "fragment"),
    [
        (["--window", 0], "--window: must be a positive integer"),
        (["--warmup", 600], "--warmup: must be below [run] steps (512)"),
        (["--warmup", -1], "--warmup: must be a non-negative integer"),
    ],
)
def test_time_course_flags_are_checked(capsys, flags, fragment):
    code, _, err = _run(capsys, "run", *flags)
    assert code == 2 and fragment in err
