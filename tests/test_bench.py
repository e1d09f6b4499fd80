"""sjrl bench: the learning suite's figures (the other suites take minutes)."""

from __future__ import annotations

import argparse
import json

import pytest

from sjrl import bench, cli, grid


def test_learning_suite_reports_inference_and_rollout_speed(tmp_path, capsys):
    out = tmp_path / "b.json"
    code = cli.main(
        ["bench", "--suite", "learning", "--agents", "16", "--policy-steps", "2", "--cpu", "-1",
         "--json", str(out)]
    )  # fmt: skip
    assert code == 0
    inference, training = json.loads(out.read_text())["learning"]
    assert inference["agents"] == 16 and inference["inference_ms"] > 0
    parts = inference["obs_ms"] + inference["network_ms"]
    assert inference["inference_ms"] == pytest.approx(parts)
    assert training["agent_steps_per_s"] > 0 and training["update_s"] > 0
    printed = capsys.readouterr().out
    assert "== learning ==" in printed and "agent-steps/s" in printed


def test_learning_is_a_suite():
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    assert parser.parse_args(["--suite", "learning"]).suite == ["learning"]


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
    assert row["gain_mean"] == pytest.approx(row["oracle"] - row["norl"])
    assert 0 <= row["deviation_rate"] <= 1
    assert "paired gain" in capsys.readouterr().out


def test_headroom_suite_refuses_bad_counts(capsys):
    assert cli.main(["bench", "--suite", "headroom", "--horizon", "0"]) == 2
    assert "--horizon: must be a positive integer" in capsys.readouterr().err
    too_many = ["bench", "--suite", "headroom", "--headroom-agents", "900", "--cpu", "-1"]
    assert cli.main(too_many) == 2
    assert "900 agents do not fit" in capsys.readouterr().err
