"""CLI smoke tests: `sjrl run / map / validate`, the throughput gate and every error path.

Runs use tiny generated maps and a few steps; the heuristic cache goes to a temporary
folder so that tests never touch the user's cache.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from conftest import TINY, assert_one_line_error, run_cli

from sjrl import cli, gate, runner
from sjrl.scenario import load_scenario
from sjrl.trace import read_trace, write_trace

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("SJRL_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


# sjrl run ------------------------------------------------------------------------------


def test_run_writes_all_outputs(capsys, tiny, tmp_path):
    out_dir = tmp_path / "out"
    code, out, err = run_cli(
        capsys,
        "run",
        tiny,
        "--trace",
        out_dir / "t.json",
        "--json",
        out_dir / "s.json",
        "--heatmap",
        out_dir / "h.png",
    )
    assert code == 0, err
    # The table: a header, one row per seed and a mean ± std row.
    assert "mean ± std" in out
    for title in ("throughput", "finished", "planner ms/step", "wait frac", "MPD"):
        assert title in out
    assert "wrote trace" in out

    summary = json.loads((out_dir / "s.json").read_text())
    for key in (
        "scenario",
        "map",
        "model",
        "planner",
        "guidance",
        "agents",
        "steps",
        "seeds",
        "throughput",
        "planner_ms_per_step",
        "heuristic_s",
        "wall_s",
        "wait_fraction",
        "mpd",
        "sjrl_version",
        "free_cells",
        "finished",
    ):
        assert key in summary, key
    assert summary["scenario"] == "tiny"
    assert summary["seeds"] == [0, 1, 2]
    assert summary["free_cells"] == 90
    assert len(summary["throughput"]["per_seed"]) == 3
    assert "first_seed" not in summary

    trace = read_trace(out_dir / "t.json")
    assert trace["num_agents"] == 8 and trace["steps"] == 30
    assert trace["throughput"] == summary["throughput"]["per_seed"][0]  # the first seed
    assert (out_dir / "h.png").read_bytes()[:4] == b"\x89PNG"

    code, out, _ = run_cli(capsys, "validate", out_dir / "t.json")
    assert code == 0
    assert out.strip() == f"OK: 8 agents, 30 steps, throughput {trace['throughput']:.4f}"


def test_gzipped_trace_and_determinism(capsys, tiny, tmp_path):
    for name in ("a.json.gz", "b.json.gz"):
        code, _, err = run_cli(capsys, "run", tiny, "--trace", tmp_path / name, "-q")
        assert code == 0, err
    a, b = (tmp_path / "a.json.gz").read_bytes(), (tmp_path / "b.json.gz").read_bytes()
    assert a[:2] == b"\x1f\x8b"
    assert a == b  # same scenario + same seed = same trace, byte for byte
    code, out, _ = run_cli(capsys, "validate", tmp_path / "a.json.gz")
    assert code == 0 and out.startswith("OK: ")


def test_tampered_trace_fails_validation(capsys, tiny, tmp_path):
    path = tmp_path / "t.json"
    assert run_cli(capsys, "run", tiny, "--trace", path, "-q")[0] == 0
    trace = read_trace(path)
    trace["states"][5][1] = list(trace["states"][5][0])  # agent 1 jumps onto agent 0
    write_trace(trace, path)
    code, out, err = run_cli(capsys, "validate", path)
    assert code == 1, err
    assert out.startswith("INVALID: ")
    assert "agent 1" in out

    trace = read_trace(path)
    trace["throughput"] = 99.0
    write_trace(trace, path)
    code, out, _ = run_cli(capsys, "validate", path, "--limit", "1")
    assert code == 1 and len(out.strip().splitlines()) == 2


@pytest.mark.parametrize(
    "tamper",
    [
        lambda t: t.update(throughput=None),
        lambda t: t["tasks"].append(
            {"agent": 0, "goal": [0, 0], "assigned": 999, "finished": None}
        ),
        lambda t: t.update(states="nonsense"),
        lambda t: t.pop("tasks"),
    ],
)
def test_malformed_trace_content_is_invalid_not_a_crash(capsys, tiny, tmp_path, tamper):
    path = tmp_path / "t.json"
    assert run_cli(capsys, "run", tiny, "--trace", path, "-q")[0] == 0
    trace = read_trace(path)
    tamper(trace)
    write_trace(trace, path)
    code, out, err = run_cli(capsys, "validate", path)
    assert code == 1 and out.startswith("INVALID: "), (out, err)


def test_quiet_prints_nothing(capsys, tiny):
    code, out, err = run_cli(capsys, "run", tiny, "--quiet")
    assert (code, out, err) == (0, "", "")


def test_scenario_output_table_is_used(capsys, tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(TINY + '\n[output]\njson = "results/s.json"\n')
    assert run_cli(capsys, "run", path, "-q")[0] == 0
    assert (tmp_path / "results" / "s.json").is_file()  # relative to the scenario file
    # A flag wins over the table, and "" disables the output.
    (tmp_path / "results" / "s.json").unlink()
    assert run_cli(capsys, "run", path, "-q", "--json", "")[0] == 0
    assert not (tmp_path / "results" / "s.json").exists()


def test_overrides_reach_the_run(capsys, tiny, tmp_path):
    out = tmp_path / "s.json"
    code, _, err = run_cli(
        capsys,
        "run",
        tiny,
        "-q",
        "--agents",
        5,
        "--seeds",
        4,
        7,
        "--steps",
        12,
        "--map",
        "empty:6x6",
        "--model",
        "robust",
        "--guidance",
        "uniform",
        "--json",
        out,
    )
    assert code == 0, err
    s = json.loads(out.read_text())
    assert (s["agents"], s["seeds"], s["steps"], s["map"], s["model"], s["guidance"]) == (
        5,
        [4, 7],
        12,
        "empty-6x6",
        "robust",
        "uniform",
    )
    code, _, err = run_cli(
        capsys,
        "run",
        tiny,
        "-q",
        "--num-seeds",
        2,
        "--model",
        "standard",
        "--steps",
        5,
        "--json",
        out,
    )
    assert code == 0, err
    s = json.loads(out.read_text())
    assert s["seeds"] == [0, 1] and s["planner"] == "pibt"


def test_parallel_jobs_give_the_same_per_seed_results(capsys, tiny, tmp_path):
    results = {}
    for jobs in (1, 2):
        out = tmp_path / f"j{jobs}.json"
        code, _, err = run_cli(capsys, "run", tiny, "-q", "--jobs", jobs, "--json", out)
        assert code == 0, err
        results[jobs] = json.loads(out.read_text())
    assert results[2]["jobs"] == 2
    for key in ("throughput", "finished", "wait_fraction", "mpd"):
        assert results[1][key]["per_seed"] == results[2][key]["per_seed"], key
    assert results[1]["seeds"] == results[2]["seeds"] == [0, 1, 2]


def test_parallel_trace_is_the_first_seed(capsys, tiny, tmp_path):
    code, _, err = run_cli(
        capsys,
        "run",
        tiny,
        "-q",
        "--jobs",
        2,
        "--seeds",
        2,
        0,
        "--trace",
        tmp_path / "p.json",
        "--json",
        tmp_path / "s.json",
    )
    assert code == 0, err
    s = json.loads((tmp_path / "s.json").read_text())
    assert read_trace(tmp_path / "p.json")["throughput"] == s["throughput"]["per_seed"][0]


def test_default_scenario_is_quickstart(capsys, tmp_path, monkeypatch):
    with (ROOT / "scenarios" / "quickstart.toml").open("rb") as f:
        assert tomllib.load(f) == cli.DEFAULT_SCENARIO
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(capsys, "run", "--steps", 3, "--num-seeds", 1)
    assert code == 0, err
    assert out.startswith("quickstart: warehouse-33x57")


def test_shipped_scenarios_are_self_contained():
    files = sorted((ROOT / "scenarios").glob("*.toml"))
    assert {f.stem for f in files} >= {
        "quickstart", "warehouse", "sortation", "random", "empty",
        "physics_quickstart", "compare_quickstart", "warehouse_physics",
    }  # fmt: skip
    shipped_maps = ROOT / "sjrl" / "maps"
    for f in files:
        assert "shared" not in f.read_text(), f  # must run on a fresh machine
        s = load_scenario(f)
        # A generated map, or one that ships with the package.
        assert s.map.generator or s.map.file.parent == shipped_maps, f
        if s.execution.mode == "grid" and f.stem in PAPER_SCENARIOS:
            assert (s.agents.count, s.run.steps) == (256, 512), f  # the paper's setting
    assert {f.stem for f in files} >= set(PAPER_SCENARIOS)


# One scenario per map family of the seed paper (and random.toml, a generated Random-20).
PAPER_SCENARIOS = ("warehouse", "sortation", "paris", "empty", "random_10", "random_20", "random")


# Throughput gate -------------------------------------------------------------------------


def test_baseline_save_pass_fail_and_mismatch(capsys, tiny, tmp_path):
    base = tmp_path / "base.json"
    code, _, err = run_cli(capsys, "run", tiny, "-q", "--save-baseline", base)
    assert code == 0, err
    doc = json.loads(base.read_text())
    for key in ("scenario", "map", "model", "planner", "agents", "steps", "seeds"):
        assert key in doc
    assert doc["tolerance"] == {"relative": 0.05, "sigmas": 3.0}
    assert doc["format"] == "sjrl-baseline/2" and doc["verdicts"] == ["ok"] * 3
    for figure in ("throughput", "steady_throughput", "decay_ratio"):
        assert set(doc[figure]) == {"mean", "std", "per_seed"}

    code, out, _ = run_cli(capsys, "run", tiny, "-q", "--baseline", base)
    assert code == 0
    assert out.startswith("PASS: ")

    # The mean over the run is on record only; the steady state is gated.
    raised = dict(doc, throughput=dict(doc["throughput"], mean=doc["throughput"]["mean"] * 2))
    base.write_text(json.dumps(raised))
    assert run_cli(capsys, "run", tiny, "-q", "--baseline", base)[0] == 0
    steady = doc["steady_throughput"]
    raised = dict(doc, steady_throughput=dict(steady, mean=steady["mean"] * 2))
    base.write_text(json.dumps(raised))
    code, out, _ = run_cli(capsys, "run", tiny, "-q", "--baseline", base)
    assert code == 3
    assert out.startswith("FAIL: steady throughput")

    code, out, err = run_cli(capsys, "run", tiny, "-q", "--baseline", base, "--agents", 7)
    assert_one_line_error(code, err, "differ in configuration", "agents 7 vs 8")
    code, out, err = run_cli(
        capsys, "run", tiny, "--baseline", base, "--guidance", "uniform", "--seeds", 0, 1, 3
    )
    assert_one_line_error(code, err, "guidance uniform vs expert", "seeds [0, 1, 3] vs [0, 1, 2]")
    assert out == ""  # refused before running: not even the table


def test_baseline_tolerance_flag(capsys, tiny, tmp_path):
    base = tmp_path / "base.json"
    assert run_cli(capsys, "run", tiny, "-q", "--save-baseline", base, "--tolerance", 0.2)[0] == 0
    doc = json.loads(base.read_text())
    assert doc["tolerance"]["relative"] == 0.2
    # 10% above the run: within the stored 20%, outside a 5% override.
    doc["steady_throughput"]["mean"] *= 1.1
    doc["steady_throughput"]["std"] = 0.0
    base.write_text(json.dumps(doc))
    assert run_cli(capsys, "run", tiny, "-q", "--baseline", base)[0] == 0
    assert run_cli(capsys, "run", tiny, "-q", "--baseline", base, "--tolerance", 0.05)[0] == 3


def _summary(steady: float, decay: float = 1.0, verdicts=("ok",), verdict_t=(None,)) -> dict:
    return {
        "seeds": list(range(len(verdicts))),
        "steady_throughput": {"mean": steady},
        "decay_ratio": {"mean": decay},
        "time_course": {"verdicts": list(verdicts), "verdict_t": list(verdict_t)},
    }


def _baseline(steady: float, std: float, relative=0.05, sigmas=3.0, decay=1.0) -> dict:
    return {
        "steady_throughput": {"mean": steady, "std": std},
        "decay_ratio": {"mean": decay, "std": 0.0},
        "tolerance": {"relative": relative, "sigmas": sigmas},
    }


def test_gate_rule_needs_both_the_relative_and_the_sigma_drop():
    # Drop of 10%: beyond 5%, but within 3 std when the seeds scatter widely -> PASS.
    assert gate.check_baseline(_summary(0.9), _baseline(1.0, std=0.05)).passed
    # Same drop with tight seeds -> FAIL.
    assert not gate.check_baseline(_summary(0.9), _baseline(1.0, std=0.01)).passed
    # A drop of 3% is within the relative tolerance however tight the seeds.
    assert gate.check_baseline(_summary(0.97), _baseline(1.0, std=0.0)).passed
    # One seed (std 0): the relative tolerance alone decides.
    assert not gate.check_baseline(_summary(0.94), _baseline(1.0, std=0.0)).passed
    # Improvements always pass; an identical run passes despite float round-off.
    assert gate.check_baseline(_summary(1.5), _baseline(1.0, std=0.0)).passed
    assert gate.check_baseline(_summary(1.0), _baseline(1.0, 0.0, relative=0.0)).passed
    result = gate.check_baseline(_summary(0.9), _baseline(1.0, std=0.01))
    assert result.checks[0].threshold == pytest.approx(0.95)
    assert "steady throughput 0.9000 vs baseline 1.0000" in result.line
    assert "-10.00%" in result.line


def test_gate_fails_a_decaying_or_stalling_run():
    decayed = gate.check_baseline(_summary(1.0, decay=0.5), _baseline(1.0, 0.0, decay=0.9))
    assert not decayed.passed and decayed.line.startswith("FAIL: decay ratio 0.5000")
    stalled = _summary(1.0, verdicts=("ok", "livelock", "gridlock"), verdict_t=(None, 40, 7))
    result = gate.check_baseline(stalled, _baseline(1.0, 0.0))
    assert not result.passed
    assert result.stalls == ("seed 1 livelocks at timestep 40", "seed 2 gridlocks at timestep 7")
    assert result.line.startswith("FAIL: seed 1 livelocks at timestep 40; seed 2 gridlocks")


def test_baselines_of_the_old_format_are_refused_with_the_fix(capsys, tiny, tmp_path):
    base = tmp_path / "old.json"
    base.write_text(json.dumps({"format": "sjrl-baseline/1", "throughput": {"mean": 1.0}}))
    code, _, err = run_cli(capsys, "run", tiny, "--baseline", base)
    assert_one_line_error(code, err, "'sjrl-baseline/1' holds the mean throughput only",
                          "--save-baseline")  # fmt: skip


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        ("{", "not a JSON baseline"),
        ('{"format": "x"}', "format 'x'"),
        ('{"format": "sjrl-baseline/2"}', "not a baseline file"),
    ],
)
def test_bad_baseline_files(capsys, tiny, tmp_path, content, fragment):
    base = tmp_path / "b.json"
    base.write_text(content)
    code, _, err = run_cli(capsys, "run", tiny, "--baseline", base)
    assert_one_line_error(code, err, fragment, str(base))


# sjrl map --------------------------------------------------------------------------------


def test_map_command(capsys):
    code, out, _ = run_cli(capsys, "map", "empty:3x4")
    assert code == 0
    assert out.splitlines() == [
        "....",
        "....",
        "....",
        "empty-3x4: 3x4, 12 free cells, 0 endpoints (E), 0 stations (S)",
    ]
    code, out, _ = run_cli(capsys, "map", "warehouse")
    lines = out.splitlines()
    assert code == 0 and len(lines) == 34
    assert "E" in out and "S" in out
    assert lines[-1].startswith("warehouse-33x57: 33x57, 1277 free cells")
    code, out, _ = run_cli(capsys, "map", "warehouse", "--plain")
    assert set("".join(out.splitlines()[:-1])) == {".", "@"}


def test_map_command_reads_files(capsys, tmp_path):
    path = tmp_path / "m.map"
    path.write_text("type octile\nheight 2\nwidth 3\nmap\n.E.\n@@.\n")
    code, out, _ = run_cli(capsys, "map", path)
    assert code == 0 and out.splitlines()[:2] == [".E.", "@@."]
    assert "m: 2x3, 4 free cells, 1 endpoints (E)" in out


# Errors: one line on stderr, exit 2, no traceback -----------------------------------------


@pytest.mark.parametrize(
    ("toml", "args", "fragments"),
    [
        ("[map\n", [], ["invalid TOML"]),
        (TINY + "\n[extra]\nx = 1\n", [], ["unknown table [extra]"]),
        (TINY.replace("count = 8", "count = 8\ncolour = 1"), [], ["unknown key 'colour'"]),
        ('[map]\nfile = "nowhere.map"\n[agents]\ncount = 2\n', [], ["map file not found"]),
        (TINY.replace("count = 8", "count = 500"), [], ["500 agents do not fit", "90 free"]),
        (TINY, ["--agents", "91"], ["--agents: 91 agents do not fit"]),
        (TINY, ["--map", "empty:2x2"], ["--map: 8 agents do not fit on a map with 4 free"]),
        (TINY, ["--model", "teleport"], ["--model", "teleport"]),
        (TINY, ["--planner", "astar"], ["--planner", "astar"]),
        (TINY, ["--model", "standard", "--planner", "causal_pibt"], ["pibt"]),
        (TINY, ["--map", "missing.map"], ["--map", "map file not found"]),
        (TINY, ["--map", "random:5x5,3"], ["obstacle_ratio"]),
        (TINY, ["--map", "warehouse:rows=0"], ["rows must be >= 1"]),
        (TINY, ["--guidance", "nope.npy"], ["--guidance", "not found"]),
        (TINY, ["--agents", "many"], ["--agents", "invalid int"]),
        (TINY, ["--seeds", "-1"], ["--seeds"]),
        (TINY, ["--steps", "0"], ["--steps"]),
        (TINY, ["--jobs", "0"], ["--jobs"]),
        (TINY, ["--tolerance", "1.5"], ["--tolerance"]),
        (TINY, ["--sigmas", "-1"], ["--sigmas"]),
        (TINY, ["--seeds", "1", "--num-seeds", "2"], ["not allowed with"]),
        (TINY, ["--baseline", "absent.json"], ["baseline file not found"]),
        (TINY, ["--no-such-flag"], ["unrecognized arguments"]),
    ],
)
def test_run_errors(capsys, tmp_path, toml, args, fragments):
    path = tmp_path / "bad.toml"
    path.write_text(toml)
    code, out, err = run_cli(capsys, "run", path, *args)
    assert_one_line_error(code, err, *fragments)
    assert out == ""


def test_missing_scenario(capsys, tmp_path):
    code, _, err = run_cli(capsys, "run", tmp_path / "absent.toml")
    assert_one_line_error(code, err, "scenario file not found")


def test_output_in_a_missing_place(capsys, tiny, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    code, _, err = run_cli(capsys, "run", tiny, "--json", blocker / "s.json")
    assert_one_line_error(code, err, str(blocker))
    code, _, err = run_cli(capsys, "run", tiny, "--trace", tmp_path)
    assert_one_line_error(code, err, "is a directory")


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["map", "nowhere.map"], "map file not found"),
        (["map", "hexagon:3"], "unknown generator"),
        (["validate", "absent.json"], "trace file not found"),
        (["validate", "bad.json"], "not valid JSON"),
        (["validate", "other.json"], "not a trace"),
        (["validate", "bad.json", "--limit", "0"], "--limit"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_other_errors(capsys, tmp_path, monkeypatch, argv, fragment):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.json").write_text("{oops")
    (tmp_path / "other.json").write_text('{"format": "geojson"}')
    code, _, err = run_cli(capsys, *argv)
    assert_one_line_error(code, err, fragment)


def test_no_command_prints_help(capsys):
    code, _, err = run_cli(capsys)
    assert code == 2 and "usage: sjrl" in err


def test_help_and_version(capsys):
    assert run_cli(capsys, "--version")[1].strip() == "sjrl 0.1.0"
    code, out, _ = run_cli(capsys, "run", "--help")
    assert code == 0 and "--save-baseline" in out


def test_every_flag_has_help():
    parser = cli.build_parser()
    stack = [parser]
    while stack:
        p = stack.pop()
        for action in p._actions:
            if action.dest == "help":
                continue
            assert action.help, f"{p.prog}: {action.option_strings or action.dest} has no help"
            if hasattr(action, "choices") and isinstance(action.choices, dict):
                # sjrl bench's flags belong to sjrl/bench.py and its tests.
                stack.extend(v for k, v in action.choices.items() if k != "bench")


# The console script ------------------------------------------------------------------------


def test_console_script(tiny, tmp_path):
    script = shutil.which("sjrl", path=str(Path(sys.executable).parent)) or shutil.which("sjrl")
    assert script, "the sjrl console script is not installed"
    env = dict(os.environ)
    proc = subprocess.run(
        [script, "run", str(tiny), "--steps", "5", "--trace", str(tmp_path / "t.json.gz")],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "mean ± std" in proc.stdout
    assert proc.stderr == ""  # not a terminal: no progress bar
    proc = subprocess.run(
        [script, "validate", str(tmp_path / "t.json.gz")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0 and proc.stdout.startswith("OK: 8 agents, 5 steps")
    proc = subprocess.run(
        [script, "run", str(tmp_path / "absent.toml")], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"sjrl: error: scenario file not found: {tmp_path}/absent.toml"


# The runner API ------------------------------------------------------------------------------


def test_cache_dir_from_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("SJRL_CACHE_DIR", str(tmp_path / "c"))
    assert runner.cache_dir() == tmp_path / "c"
    monkeypatch.setenv("SJRL_CACHE_DIR", "")
    assert runner.cache_dir() is None
    monkeypatch.delenv("SJRL_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert runner.cache_dir() == tmp_path / "xdg" / "sjrl"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert runner.cache_dir() == tmp_path / "home" / ".cache" / "sjrl"


def test_heuristic_cache_is_reused(monkeypatch, tiny, tmp_path):
    monkeypatch.setenv("SJRL_CACHE_DIR", str(tmp_path / "c"))
    scenario = load_scenario(tiny)
    first = runner.run_scenario(scenario)
    assert not first["heuristic_cached"] and list((tmp_path / "c").iterdir())
    second = runner.run_scenario(scenario)
    assert second["heuristic_cached"] and second["heuristic_s"] == 0.0
    assert first["throughput"] == second["throughput"]


def test_run_seed_is_reproducible(tiny):
    scenario = load_scenario(tiny)
    a = runner.run_seed(scenario, 4, keep_trace=True)
    b = runner.run_seed(scenario, 4, keep_trace=True)
    assert a["trace"] == b["trace"]
    assert a["throughput"] == a["trace"]["throughput"] == a["finished"] / 30
    assert sum(a["wait_count"]) == round(a["wait_fraction"] * 30 * 8)


def test_the_command_line_keeps_freed_memory_unless_the_user_tuned_malloc(monkeypatch):
    import platform

    glibc = platform.libc_ver()[0] == "glibc"
    assert cli.keep_freed_memory() is glibc  # mallopt accepts both values on glibc
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "131072")
    assert cli.keep_freed_memory() is False


def test_run_set_changes_any_key_and_names_itself_in_errors(capsys, tmp_path):
    out = tmp_path / "s.json"
    code, _, err = run_cli(
        capsys, "run", "--map", "empty:8x8", "--agents", 4, "--steps", 40, "--num-seeds", 1,
        "--set", "run.window=8", "--set", 'planner.guidance="uniform"', "--json", out, "-q",
    )  # fmt: skip
    assert code == 0, err
    document = json.loads(out.read_text())
    assert document["window"] == 8 and document["guidance"] == "uniform"
    assert len(document["time_course"]["windows"]["mean"]) == 5  # 40 steps in windows of 8
    code, _, err = run_cli(capsys, "run", "--map", "empty:8x8", "--set", "robot.v_max=-1")
    assert_one_line_error(code, err, "--set robot.v_max=-1", "got -1")
    code, _, err = run_cli(capsys, "run", "--map", "empty:8x8", "--set", "robot")
    assert_one_line_error(code, err, "expected TABLE.KEY=VALUE")
