"""sjrl.compare: pairs with checkpoints, and the table and figure of a hand-made document."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import PNG_MAGIC

from sjrl.compare import COLUMNS, Pair, format_table, parse_pair, plot, variant_key, variants
from sjrl.errors import ScenarioError
from sjrl.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def document(seeds: list[int]) -> dict:
    """Two variants whose every figure is 2.0 ± 0.5 over ``seeds`` (clearance: not
    measured, as under the ticks fidelity)."""
    figure = {"mean": 2.0, "std": 0.5, "per_seed": [1.5, 2.5][: len(seeds)]}
    physical = {key: figure for key, _, _ in COLUMNS if not key.startswith("grid")}
    physical["min_clearance_m"] = {"mean": None, "std": None, "per_seed": [None] * len(seeds)}
    variant = {
        "dispatch": "adg",
        "physical": physical,
        "grid_throughput": figure,
        "grid_steady_throughput": figure,
        "grid_time_course": {"verdict": "ok"},
    }
    return {
        "scenario": "hand",
        "agents": 4,
        "steps": 8,
        "seeds": seeds,
        "variants": [
            {**variant, "model": "r2", "planner": "causal_pibt", "level": "none"},
            {**variant, "model": "r2", "planner": "causal_pibt", "level": "delay10"},
        ],
    }


def test_the_table_gives_mean_and_std_over_seeds():
    rows = format_table(document([0, 1])).splitlines()
    assert len(rows) == 4
    assert "2.000 ± 0.500" in rows[2] and "2.0 ± 0.5" in rows[2]
    assert "nan" in rows[2]  # the clearance no fidelity measured here, without a spread
    assert "±" not in format_table(document([0]))  # one seed: no spread to show


def test_the_figure_draws_error_bars(tmp_path):
    path = plot(document([0, 1]), tmp_path / "c.png")
    assert path.read_bytes()[:8] == PNG_MAGIC


def test_pairs_take_a_checkpoint_of_their_own():
    assert parse_pair("r2") == Pair("r2", "causal_pibt")
    assert parse_pair("r2:sjrl@models/policies/small_warehouse-sjrl") == Pair(
        "r2", "sjrl", "models/policies/small_warehouse-sjrl"
    )
    assert str(parse_pair("standard:sillm@ckpt")) == "standard:sillm@ckpt"
    with pytest.raises(ScenarioError, match="takes no checkpoint"):
        parse_pair("standard:pibt@models/policies/small_warehouse-sjrl")


def test_a_pairs_checkpoint_replaces_the_base_scenarios():
    base = load_scenario(ROOT / "scenarios" / "small_warehouse_sarl.toml")
    own = ROOT / "models" / "policies" / "small_warehouse-sjrl"
    sweep = variants(base, (Pair("r2", "sjrl", str(own)), Pair("r2", "sarl"),
                            Pair("standard", "pibt")), ("adg",), ("none",))  # fmt: skip
    assert [v.planner.checkpoint for v in sweep] == [own, base.planner.checkpoint, None]
    keys = [variant_key(v) for v in sweep]
    assert keys[0]["checkpoint"] == str(own) and "checkpoint" not in keys[2]
