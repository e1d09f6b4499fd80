"""Results files (sjrl.results): every finished unit appended as a JSON line, and --resume.

A resumed sweep must give the figures of an uninterrupted one (timings aside), and a
sweep killed mid-way must finish on --resume with every unit exactly once. Tiny maps,
a few timesteps; the heuristic cache goes to a temporary folder.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import PHYSICS, assert_one_line_error, run_cli

from sjrl.errors import UsageError
from sjrl.pool import map_units
from sjrl.results import ResultsFile, config_digest, load_done, unit_id

# Figures that measure time, not the simulation: they differ between any two runs.
TIMINGS = ("wall_s", "total_wall_s", "planner_ms_per_step", "planner_ms_max", "heuristic_s",
           "heuristic_cached", "realtime_factor", "jobs", "prepare_s")  # fmt: skip


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("SJRL_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


def figures(document):
    """The document without its timings (and heatmap paths, which name their folder)."""
    if isinstance(document, dict):
        return {k: figures(v) for k, v in document.items() if k not in TIMINGS + ("heatmap",)}
    if isinstance(document, list):
        return [figures(v) for v in document]
    return document


def keep_lines(path: Path, count: int) -> None:
    path.write_text("".join(path.read_text().splitlines(keepends=True)[:count]))


def keys(path: Path) -> list:
    return [json.loads(line)["key"] for line in path.read_text().splitlines()]


# The file -------------------------------------------------------------------------------


def test_appended_units_read_back_by_key(tmp_path):
    path, config = tmp_path / "r.jsonl", config_digest({"a": 1, "b": [2]})
    assert config == config_digest({"b": [2], "a": 1})  # key order does not matter
    results = ResultsFile(path, config)
    results.append({"model": "r2", "level": "none"}, {"x": 0.5})
    results.append(3, {"x": 1})
    done = load_done(path, config)
    assert done == {unit_id({"level": "none", "model": "r2"}): {"x": 0.5}, unit_id(3): {"x": 1}}
    assert ResultsFile(path, config, resume=True).get(3) == {"x": 1}
    assert ResultsFile(path, config).done == {} and path.read_text() == ""  # no resume: new


def test_a_torn_last_line_is_ignored_with_a_warning_and_cut(tmp_path, capsys):
    path, config = tmp_path / "r.jsonl", config_digest({})
    ResultsFile(path, config).append(0, {"x": 1})
    with path.open("a") as f:
        f.write('{"key": 1, "config": "')  # a process killed while writing
    assert load_done(path, config) == {unit_id(0): {"x": 1}}
    assert "line 2: an unfinished line" in capsys.readouterr().err
    results = ResultsFile(path, config, resume=True)
    results.append(1, {"x": 2})
    assert keys(path) == [0, 1]  # the torn line is gone, the new one on a line of its own


def test_a_line_of_another_configuration_is_refused(tmp_path):
    path = tmp_path / "r.jsonl"
    ResultsFile(path, config_digest({"steps": 30})).append(0, {"x": 1})
    with pytest.raises(UsageError, match=r"r\.jsonl line 1: results of another configuration"):
        load_done(path, config_digest({"steps": 40}))
    path.write_text('not json\n{"key": 0}\n')
    with pytest.raises(UsageError, match=r"r\.jsonl line 1: not a results line"):
        load_done(path, config_digest({}))


def _slow_first(unit: int) -> int:
    time.sleep(0.3 if unit == 0 else 0.0)
    return unit * 10


def test_map_units_reports_as_units_finish_and_returns_them_in_order():
    finished = []
    results = map_units(_slow_first, [0, 1, 2], 2, on_result=lambda i, r: finished.append(i))
    assert results == [0, 10, 20]
    assert sorted(finished) == [0, 1, 2] and finished[-1] == 0  # the slow one came last
    finished.clear()
    assert map_units(_slow_first, [2, 1], 1, on_result=lambda i, r: finished.append(r)) == [20, 10]
    assert finished == [20, 10]


# sjrl run -------------------------------------------------------------------------------


def test_run_resumed_from_one_seed_gives_the_uninterrupted_figures(capsys, tiny, tmp_path):
    full, part = tmp_path / "full.json", tmp_path / "part.json"
    code, _, err = run_cli(capsys, "run", tiny, "--json", full, "-q")
    assert code == 0, err
    assert keys(full.with_suffix(".jsonl")) == [0, 1, 2]  # X.json -> X.jsonl by default
    part_results = tmp_path / "kept.jsonl"
    part_results.write_text(full.with_suffix(".jsonl").read_text())
    keep_lines(part_results, 1)
    trace = tmp_path / "t.json"
    code, _, err = run_cli(capsys, "run", tiny, "--json", part, "--results", part_results,
                           "--resume", "--jobs", 2, "--trace", trace, "-q")  # fmt: skip
    assert code == 0, err
    assert figures(json.loads(part.read_text())) == figures(json.loads(full.read_text()))
    assert sorted(keys(part_results)) == [0, 1, 2]
    assert trace.is_file()  # the first seed ran again for its trace


def test_run_resume_needs_a_results_file(capsys, tiny):
    code, _, err = run_cli(capsys, "run", tiny, "--resume", "-q")
    assert_one_line_error(code, err, "--resume", "--results")


def test_run_resume_refuses_results_of_another_configuration(capsys, tiny, tmp_path):
    results = tmp_path / "r.jsonl"
    code, _, err = run_cli(capsys, "run", tiny, "--results", results, "--num-seeds", 1, "-q")
    assert code == 0, err
    code, _, err = run_cli(capsys, "run", tiny, "--results", results, "--steps", 20,
                           "--resume", "-q")  # fmt: skip
    assert_one_line_error(code, err, "r.jsonl line 1", "another configuration")


def test_a_killed_run_resumes_with_every_seed_once(capsys, tiny, tmp_path):
    results, summary = tmp_path / "r.jsonl", tmp_path / "s.json"
    seeds = [str(s) for s in range(4)]
    command = [sys.executable, "-m", "sjrl", "run", str(tiny), "--jobs", "2", "--steps", "500",
               "--seeds", *seeds, "--results", str(results), "-q"]  # fmt: skip
    # A session of its own, so that the kill reaches the pool's workers too.
    sweep = subprocess.Popen(command, start_new_session=True, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not (results.exists() and results.read_text().count("\n") >= 1):
            assert sweep.poll() is None, "the sweep ended before it was killed"
            assert time.monotonic() < deadline
            time.sleep(0.01)
    finally:
        os.killpg(sweep.pid, signal.SIGKILL)
        sweep.wait()
    before = results.read_text().count("\n")
    assert 1 <= before < len(seeds)  # killed mid-way
    code, _, err = run_cli(capsys, *command[3:], "--resume", "--json", summary)
    assert code == 0, err
    assert sorted(keys(results)) == list(range(4))  # each seed once: none ran twice
    document = json.loads(summary.read_text())
    assert document["seeds"] == list(range(4))
    assert len(document["throughput"]["per_seed"]) == 4


# sjrl compare and sjrl eval ---------------------------------------------------------------


def test_compare_resumed_gives_the_uninterrupted_document(capsys, tmp_path):
    scen = tmp_path / "s.toml"
    scen.write_text(PHYSICS)
    sweep = ["compare", scen, "--pairs", "r2", "--modes", "adg", "timed", "--levels", "none",
             "--set", "robot.fidelity=ticks", "-q"]  # fmt: skip
    full, part = tmp_path / "full.json", tmp_path / "part.json"
    code, _, err = run_cli(capsys, *sweep, "--json", full)
    assert code == 0, err
    lines = full.with_suffix(".jsonl")
    assert [k["dispatch"] for k in keys(lines)] == ["adg", "timed"]
    keep_lines(lines, 1)
    code, _, err = run_cli(capsys, *sweep, "--json", part, "--results", lines, "--resume")
    assert code == 0, err
    assert figures(json.loads(part.read_text())) == figures(json.loads(full.read_text()))
    assert len(keys(lines)) == 2


def test_eval_resumed_gives_the_uninterrupted_curves(capsys, tiny, tmp_path):
    sweep = ["eval", tiny, "--methods", "norl", "--agents", 8, 4, "--num-seeds", 2,
             "--heatmaps", tmp_path / "heat", "-q"]  # fmt: skip
    full, part = tmp_path / "full.json", tmp_path / "part.json"
    code, _, err = run_cli(capsys, *sweep, "--json", full)
    assert code == 0, err
    lines = full.with_suffix(".jsonl")
    assert [(k["method"], k["agents"]) for k in keys(lines)] == [("norl", 8), ("norl", 4)]
    keep_lines(lines, 1)  # the point at the scenario's 8 agents: its heatmap from the file
    code, _, err = run_cli(capsys, *sweep, "--json", part, "--results", lines, "--resume")
    assert code == 0, err
    assert figures(json.loads(part.read_text())) == figures(json.loads(full.read_text()))
    assert (tmp_path / "heat" / "tiny-norl-8.png").is_file()
