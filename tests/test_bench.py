"""sjrl bench: the learning suite's figures (the other suites take minutes)."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from sjrl import bench, cli, grid, guidance


@pytest.fixture(scope="module")
def learning_run(tmp_path_factory):
    """One tiny run of the learning suite through the CLI: exit code, JSON, stdout."""
    out = tmp_path_factory.mktemp("bench") / "b.json"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = cli.main(
            ["bench", "--suite", "learning", "--agents", "8", "--policy-steps", "2", "--cpu",
             "-1", "--json", str(out)]
        )  # fmt: skip
    return code, json.loads(out.read_text()), printed.getvalue()


def test_learning_suite_reports_inference_and_rollout_speed(learning_run):
    code, document, printed = learning_run
    assert code == 0
    inference, training = document["learning"]
    assert inference["agents"] == 8 and inference["inference_ms"] > 0
    parts = inference["obs_ms"] + inference["network_ms"]
    assert inference["inference_ms"] == pytest.approx(parts)
    assert training["agent_steps_per_s"] > 0 and training["update_s"] > 0
    assert "== learning ==" in printed and "agent-steps/s" in printed


def test_learning_is_a_suite(learning_run):
    code, document, printed = learning_run
    assert code == 0
    # --suite learning runs that suite alone (not the default speed and large).
    assert [s for s in bench.SUITES if s in document] == ["learning"]
    assert printed.count("== ") == 1
    cases = {row["case"]: row for row in document["learning"]}
    assert sorted(cases) == [
        "agent policy inference (obs + AgentNet)",
        "sjrl train rollout + PPO update",
    ]
    inference = cases["agent policy inference (obs + AgentNet)"]
    assert inference["agents"] == 8
    assert all(inference[k] > 0 for k in ("obs_ms", "network_ms", "inference_ms"))
    training = cases["sjrl train rollout + PPO update"]
    assert training["map"] == grid.generate(bench.TRAIN_MAP).name and training["agents"] == 32
    assert training["agent_steps_per_s"] > 0 and training["update_s"] > 0


def test_headroom_suite_reports_a_paired_gain(tmp_path, capsys):
    out = tmp_path / "h.json"
    code = cli.main(
        ["bench", "--suite", "headroom", "--headroom-map", "warehouse:rows=1,cols=2",
         "--headroom-agents", "8", "--headroom-steps", "6", "--horizon", "3", "--seeds", "2",
         "--cpu", "-1", "--json", str(out)]
    )  # fmt: skip
    assert code == 0
    (row,) = json.loads(out.read_text())["headroom"]
    assert row["map"] == grid.generate("warehouse:rows=1,cols=2").name
    assert row["agents"] == 8 and row["seeds"] == 2 and row["horizon"] == 3
    assert row["guidance"] == "uniform" and row["per_step"] == 2 and row["draws"] == 2
    assert row["gain_mean"] == pytest.approx(row["oracle"] - row["norl"])
    assert 0 <= row["deviation_rate"] <= 1
    assert "paired gain" in capsys.readouterr().out


def test_headroom_suite_refuses_bad_counts(capsys):
    assert cli.main(["bench", "--suite", "headroom", "--horizon", "0"]) == 2
    assert "--horizon: must be a positive integer" in capsys.readouterr().err
    too_many = ["bench", "--suite", "headroom", "--headroom-agents", "900", "--cpu", "-1"]
    assert cli.main(too_many) == 2
    assert "900 agents do not fit" in capsys.readouterr().err


def _checkpoint(tmp_path, map_, graph, method=None):
    from sjrl.learn import checkpoint

    meta = {"map": map_.name, "map_digest": map_.digest(), "model": "r2", "method": method}
    stem = tmp_path / "graph"
    checkpoint.save(stem, checkpoint.Checkpoint(meta, guidance=graph))
    return str(stem)


def test_headroom_guidance_is_a_scenario_string_or_a_checkpoints_graph(tmp_path):
    map_ = grid.generate("warehouse:rows=1,cols=2")
    w = guidance.expert(map_)
    assert np.array_equal(bench._headroom_guidance("uniform", map_), guidance.uniform(map_))
    from_checkpoint = bench._headroom_guidance(_checkpoint(tmp_path, map_, w), map_)
    assert np.array_equal(from_checkpoint, w)
    assert not np.array_equal(from_checkpoint, guidance.uniform(map_))


def test_headroom_suite_runs_under_a_checkpoints_graph(tmp_path):
    spec = "warehouse:rows=1,cols=2"
    stem = _checkpoint(tmp_path, grid.generate(spec), guidance.expert(grid.generate(spec)))
    out = tmp_path / "h.json"
    code = cli.main(
        ["bench", "--suite", "headroom", "--headroom-map", spec, "--headroom-agents", "8",
         "--headroom-steps", "6", "--horizon", "3", "--seeds", "1", "--per-step", "3",
         "--draws", "1", "--headroom-guidance", stem, "--cpu", "-1", "--json", str(out)]
    )  # fmt: skip
    assert code == 0
    (row,) = json.loads(out.read_text())["headroom"]
    assert row["guidance"] == stem and row["per_step"] == 3 and row["draws"] == 1


def test_headroom_suite_refuses_checkpoints_without_a_graph(tmp_path, capsys):
    stem = _checkpoint(tmp_path, grid.generate(bench.TRAIN_MAP), None)
    for graph, message in ((stem, "holds no guidance graph"),
                           (str(tmp_path / "missing"), "checkpoint file not found")):  # fmt: skip
        args = ["bench", "--suite", "headroom", "--headroom-guidance", graph, "--cpu", "-1"]
        assert cli.main(args) == 2
        assert message in capsys.readouterr().err


def test_steady_suite_reports_the_time_course_of_every_planner(tmp_path, capsys):
    out = tmp_path / "s.json"
    code = cli.main(["bench", "--suite", "steady", "--steady-maps", "empty:12x12",
                     "--steady-steps", "300", "--steady-seeds", "2", "--agents", "20",
                     "--cpu", "-1", "--json", str(out), "-q"])  # fmt: skip
    assert code == 0 and capsys.readouterr().out == ""  # -q: the figures go to --json
    rows = json.loads(out.read_text())["steady"]
    assert [(r["planner"], r["model"]) for r in rows] == [(p, m) for p, m in bench.PAIRS]
    for r in rows:
        assert r["steps"] == 300 and len(r["verdicts"]) == 2 and len(r["windows"]) == 2
        assert 0 <= r["decay_ratio"]["mean"] <= 1 and r["planner_ms_per_step"]["mean"] > 0
        assert r["first_512"]["mean"] >= 0 and set(r["verdicts"]) <= {"ok", "livelock", "gridlock"}
    causal = rows[0]
    assert causal["steady_throughput"]["mean"] > 0 and causal["verdicts"] == ["ok", "ok"]
    late = causal["late_over_early"]
    assert 0 < late["min"] <= late["mean"] and late["std"] >= 0 and len(late["per_seed"]) == 2
    # Seeds without a ratio (no goal in the early span) are left out; none at all: "-".
    runs = [{"late_over_early": v} for v in (0.8, None, 1.0)]
    assert bench._late_over_early(runs) == {
        "mean": pytest.approx(0.9), "std": pytest.approx(0.1), "min": 0.8,
        "per_seed": [0.8, None, 1.0],
    }  # fmt: skip
    assert bench._late_over_early(runs[1:2]) is None and bench._late_text(None) == "-"


def test_large_suite_runs_both_maps_at_every_count_each_in_its_own_process(tmp_path, capsys):
    # Small stand-ins named like the large maps (--maps DIR), so that the test takes seconds.
    for name in bench.LARGE_MAPS:
        (tmp_path / f"{name}.map").write_text(
            "type octile\nheight 6\nwidth 8\nmap\n" + "........\n" * 6
        )
    out = tmp_path / "large.json"
    args = ["--maps", str(tmp_path), "--large-agents", "4", "8", "--large-steps", "5"]
    code = cli.main(["bench", "--suite", "large", *args, "--cpu", "-1", "--json", str(out)])
    assert code == 0
    rows = json.loads(out.read_text())["large"]
    assert [(r["map"], r["agents"]) for r in rows] == [
        (name, n) for name in bench.LARGE_MAPS for n in (4, 8)
    ]
    assert all(r["steps"] == 5 and r["peak_rss_mb"] > 0 for r in rows)
    assert all(r["planner_ms_first_step"] > 0 and r["heuristic_s"] >= 0 for r in rows)
    assert "first step" in capsys.readouterr().out


def test_memory_suite_reads_resident_memory_along_grid_and_physical_runs(tmp_path, capsys):
    out = tmp_path / "memory.json"
    args = ["--agents", "4", "--memory-steps", "1001", "--cpu", "-1", "--json", str(out)]
    assert cli.main(["bench", "--suite", "memory", *args]) == 0
    rows = json.loads(out.read_text())["memory"]
    assert [r["case"] for r in rows] == ["memory, grid", "memory, physical"]
    for r in rows:
        assert list(r["rss_mb"]) == ["1000", "1001"] and min(r["rss_mb"].values()) > 0
        assert r["last_over_first"] == pytest.approx(r["rss_mb"]["1001"] / r["rss_mb"]["1000"])
    assert "VmRSS MB after 1,000" in capsys.readouterr().out


def test_steady_suite_options_and_first_seed_reach_every_run(tmp_path, capsys, monkeypatch):
    seen, timed_run = [], bench.timed_run

    def spy(*args, **options):
        if "online" in options:  # the suite's runs (the warm-up passes none)
            seen.append((args[5], options["online"], options["restart_after"]))
        return timed_run(*args, **options)

    monkeypatch.setattr(bench, "timed_run", spy)
    out = tmp_path / "s.json"
    code = cli.main(["bench", "--suite", "steady", "--steady-maps", "empty:10x10",
                     "--steady-steps", "40", "--steady-seeds", "2", "--steady-first-seed", "7",
                     "--steady-pairs", "r2:causal_pibt", "--steady-flow", "8",
                     "--steady-restart", "4", "--steady-memory", "0.8", "--agents", "12",
                     "--cpu", "-1", "--json", str(out), "-q"])  # fmt: skip
    assert code == 0
    assert [s for s, _, _ in seen] == [7, 8]
    assert all(o.flow_period == 8 and o.period == 0 and r == 4 for _, o, r in seen)
    assert all(o.memory == 0.8 for _, o, _ in seen)
    row = json.loads(out.read_text())["steady"][0]
    assert (row["first_seed"], row["flow_guidance"], row["online_guidance"]) == (7, 8, 0)
    assert row["online_guidance_memory"] == 0.8


@pytest.mark.parametrize(
    ("flags", "message"),
    [(["--steady-online", "-3"], "online guidance period must be an integer >= 0, got -3"),
     (["--steady-flow", "8", "--steady-memory", "1.5"],
      "online guidance memory must be in [0, 1), got 1.5")],
)  # fmt: skip
def test_steady_suite_refuses_bad_online_guidance_in_one_line(flags, message, capsys):
    assert cli.main(["bench", "--suite", "steady", "--steady-maps", "empty:10x10", *flags]) == 2
    err = capsys.readouterr().err
    assert message in err and "--steady-memory" in err and "Traceback" not in err


def test_steady_suite_runs_a_learned_planner_with_each_maps_checkpoint(
    tmp_path, capsys, monkeypatch
):
    folder = tmp_path / "policies"
    folder.mkdir()
    trained = grid.generate("empty:10x10")
    stem = _checkpoint(folder, trained, guidance.uniform(trained) * 2, method="serl")
    seen, timed_run = [], bench.timed_run

    def spy(*args, **options):
        if len(args) > 6:  # the suite's runs (the warm-up names no guidance)
            seen.append((args[0].name, args[2], args[6]))  # map, planner, guidance
        return timed_run(*args, **options)

    monkeypatch.setattr(bench, "timed_run", spy)
    out = tmp_path / "s.json"
    code = cli.main(["bench", "--suite", "steady", "--steady-maps", "empty:10x10", "empty:8x8",
                     "--steady-steps", "30", "--steady-seeds", "1", "--agents", "10",
                     "--steady-pairs", "r2:serl", "r2:causal_pibt", "--steady-checkpoints",
                     str(folder), "--cpu", "-1", "--json", str(out)])  # fmt: skip
    assert code == 0
    rows = json.loads(out.read_text())["steady"]
    assert [(r["map"], r["planner"], r["guidance"]) for r in rows] == [
        (trained.name, "serl", stem), (trained.name, "causal_pibt", "uniform"),
        ("empty-8x8", "causal_pibt", "uniform"),
    ]  # fmt: skip
    assert (trained.name, "serl", stem) in [(m, p, str(g)) for m, p, g in seen]
    assert "empty-8x8" in capsys.readouterr().out.split("no checkpoint in")[0].splitlines()[-1]


def test_steady_suite_refuses_an_unknown_pair(capsys):
    assert cli.main(["bench", "--suite", "steady", "--steady-pairs", "standard:serl"]) == 2
    err = capsys.readouterr().err
    assert "'standard:serl' is not one of" in err and "r2:serl" in err
