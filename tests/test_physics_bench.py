"""sjrl bench --suite physics on a tiny fleet: every row has the raw MuJoCo rate of its
fleet next to the pipeline's, and their ratio."""

from __future__ import annotations

import json

import pytest

from sjrl import cli

pytest.importorskip("mujoco")


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("SJRL_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


def test_physics_suite_prints_the_raw_rate_and_the_ratio(tmp_path, capsys):
    out = tmp_path / "p.json"
    args = ["bench", "--suite", "physics", "--agents", "4", "--physics-steps", "2",
            "--wheels-steps", "2", "--cpu", "-1", "--json", str(out)]  # fmt: skip
    assert cli.main(args) == 0
    rows = json.loads(out.read_text())["physics"]
    assert {row["fidelity"] for row in rows} == {"planar", "wheels"}
    for row in rows:
        assert row["raw_realtime_factor"] > 0 and row["realtime_factor"] > 0
        assert row["pipeline_over_raw"] == pytest.approx(
            row["realtime_factor"] / row["raw_realtime_factor"]
        )
    printed = capsys.readouterr().out
    assert printed.count("raw MuJoCo x") == len(rows)
    assert "ratio " in printed
