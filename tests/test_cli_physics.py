"""CLI smoke tests of physical execution: `sjrl run` on a physics scenario with its
outputs, the physics error paths, and `sjrl compare`.

Tiny generated maps and a few timesteps; the heuristic cache goes to a temporary folder.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import PHYSICAL_KEYS, PHYSICS, PNG_MAGIC, assert_one_line_error, run_cli

GRID = """\
[map]
generator = "empty:4x5"

[agents]
count = 3

[run]
steps = 4
"""


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("SJRL_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# sjrl run ------------------------------------------------------------------------------


def test_run_physics_writes_json_poses_and_record(capsys, tmp_path):
    scen = write(tmp_path, PHYSICS)
    out_dir = tmp_path / "out"
    poses, record, summary = out_dir / "p.npz", out_dir / "r.rrd", out_dir / "s.json"
    code, out, err = run_cli(
        capsys, "run", scen, "--poses", poses, "--record", record, "--json", summary
    )
    assert code == 0, err
    assert "physics:" in out
    assert "dispatch adg" in out
    for title in ("goals/min", "min clearance m", "contacts"):
        assert title in out
    for what in ("summary", "poses", "record"):
        assert f"wrote {what}" in out

    document = json.loads(summary.read_text())
    phys = document["physical"]
    for key in PHYSICAL_KEYS:
        assert key in phys, key
    assert phys["fidelity"] == "planar"
    assert phys["incomplete"] is False
    assert phys["contacts"]["per_seed"] == [0]
    assert phys["min_clearance_m"]["mean"] > 0
    # Grid throughput of the physical run is the run's own (grid) throughput.
    assert phys["grid_throughput"]["mean"] == document["throughput"]["mean"]
    assert document["execution"] == {"mode": "physics", "dispatch": "adg", "lead": 10}
    assert document["disturbance"]["level"] == "none"

    with np.load(poses) as z:
        assert z["pose"].shape[1:] == (6, 3)
        assert z["t"].shape == z["pose"].shape[:1]
    assert record.stat().st_size > 0


def test_run_quiet_physics_prints_nothing(capsys, tmp_path):
    scen = write(tmp_path, PHYSICS.replace("steps = 16", "steps = 4"))
    assert run_cli(capsys, "run", scen, "-q") == (0, "", "")


@pytest.mark.parametrize("flag", ["--poses", "--record"])
def test_physics_outputs_on_a_grid_scenario_are_usage_errors(capsys, tmp_path, flag):
    scen = write(tmp_path, GRID)
    out = tmp_path / ("x.npz" if flag == "--poses" else "x.rrd")
    code, _, err = run_cli(capsys, "run", scen, flag, out)
    assert_one_line_error(code, err, "physics")
    assert not out.exists()


BAD_TABLES = [
    ("[robot]\nv_max = 0", "[robot] v_max"),
    ("[robot]\nv_max = -1", "[robot] v_max"),
    ('[robot]\nradius = "big"', "[robot] radius"),
    ('[robot]\nfidelity = "rigid"', "[robot] fidelity"),
    ('[robot]\npreset = "fast"', "[robot] preset"),
    ("[robot]\nmerge_forward = 1", "[robot] merge_forward"),
    ("[robot]\nspeed = 1", "[robot]", "speed"),
    ('[disturbance]\nlevel = "extreme"', "[disturbance] level"),
    ("[disturbance]\ndelay_prob = 1.5", "[disturbance] delay_prob"),
    ("[disturbance]\nwheel_noise = -0.1", "[disturbance] wheel_noise"),
    ("[disturbance]\nstop_rate = inf", "[disturbance] stop_rate"),
    ("[disturbance]\ndelays = 3", "[disturbance]", "delays"),
    ('[execution]\nmode = "mujoco"', "[execution] mode"),
    ('[execution]\ndispatch = "asap"', "[execution] dispatch"),
    ("[execution]\nlead = 0", "[execution] lead"),
]


@pytest.mark.parametrize(("table", "fragments"), [(b[0], b[1:]) for b in BAD_TABLES])
def test_bad_physics_values_are_one_line_errors(capsys, tmp_path, table, fragments):
    if table.startswith("[execution]"):  # replaces the scenario's own table
        text = PHYSICS.replace('[execution]\nmode = "physics"', table)
    else:
        text = PHYSICS + "\n" + table + "\n"
    scen = write(tmp_path, text)
    code, _, err = run_cli(capsys, "run", scen, "-q")
    assert_one_line_error(code, err, "s.toml", *fragments)


# Values that pass the per-key checks of sjrl.scenario but not RobotParams /
# DisturbanceParams (relations between keys, ranges only those classes know).
CROSS_FIELD = [
    ("[robot]\nphysics_dt = 0.03", "[robot]", "physics_dt"),
    ("[robot]\nradius = 1.5", "[robot]", "radius"),
    ("[disturbance]\ndelay_min = 3.0\ndelay_max = 1.0", "[disturbance]", "delay_m"),
    ("[disturbance]\nspeed_min = 2.0", "[disturbance]", "speed_min"),
]


@pytest.mark.parametrize(("table", "fragments"), [(b[0], b[1:]) for b in CROSS_FIELD])
def test_cross_field_physics_values_are_one_line_errors(capsys, tmp_path, table, fragments):
    scen = write(tmp_path, PHYSICS + "\n" + table + "\n")
    code, _, err = run_cli(capsys, "run", scen, "-q")
    assert_one_line_error(code, err, "s.toml", *fragments)


def test_cross_field_physics_values_are_one_line_errors_in_compare(capsys, tmp_path):
    scen = write(tmp_path, PHYSICS + "\n[robot]\nradius = 1.5\n")
    code, _, err = run_cli(
        capsys, "compare", scen, "--pairs", "r2", "--modes", "adg", "--levels", "none",
        "--quiet",
    )  # fmt: skip
    assert_one_line_error(code, err, "[robot]", "radius")


# sjrl compare --------------------------------------------------------------------------


def test_compare_sweep_writes_json_and_png(capsys, tmp_path):
    scen = write(tmp_path, PHYSICS)
    doc_path, png = tmp_path / "out" / "c.json", tmp_path / "out" / "c.png"
    code, out, err = run_cli(
        capsys, "compare", scen,
        "--pairs", "r2", "standard", "--modes", "adg", "timed",
        "--levels", "none", "delay30", "--steps", 16, "--agents", 6,
        "--json", doc_path, "--png", png,
    )  # fmt: skip
    assert code == 0, err
    document = json.loads(doc_path.read_text())
    assert (document["agents"], document["steps"]) == (6, 16)
    variants = document["variants"]
    assert len(variants) == 8
    combos = {(v["model"], v["planner"], v["dispatch"], v["level"]) for v in variants}
    assert combos == {
        (m, p, d, lvl)
        for m, p in (("r2", "causal_pibt"), ("standard", "pibt"))
        for d in ("adg", "timed")
        for lvl in ("none", "delay30")
    }
    for v in variants:
        phys = v["physical"]
        for key in PHYSICAL_KEYS:
            assert key in phys, (key, v["model"], v["dispatch"], v["level"])
        assert phys["dispatch"] == v["dispatch"]
        assert phys["goals_per_min"]["mean"] > 0
        if v["dispatch"] == "adg":
            assert phys["contacts"]["mean"] == 0
    # The table: a header and one row per variant.
    lines = out.strip().splitlines()
    assert len(lines) == 2 + 8
    assert "phys thr" in lines[0] and "min clear m" in lines[0]
    assert png.read_bytes()[:8] == PNG_MAGIC


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["--levels", "extreme"], ("--levels", "extreme")),
        (["--levels", "none", "delay99"], ("--levels", "delay99")),
        (["--pairs", "r2:pibt"], ("--pairs", "r2:pibt")),
        (["--pairs", "turtle"], ("--pairs", "turtle")),
        (["--modes", "asap"], ("--modes", "asap")),
        (["--jobs", "0"], ("--jobs",)),
    ],
)
def test_compare_bad_arguments_are_one_line_errors(capsys, tmp_path, args, fragments):
    scen = write(tmp_path, PHYSICS)
    png = tmp_path / "c.png"
    code, out, err = run_cli(capsys, "compare", scen, *args, "--png", png)
    assert_one_line_error(code, err, *fragments)
    assert out == ""
    assert not png.exists()


def test_compare_missing_scenario(capsys, tmp_path):
    code, _, err = run_cli(capsys, "compare", tmp_path / "nope.toml")
    assert_one_line_error(code, err, "nope.toml")
