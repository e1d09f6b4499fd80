"""Metrics: MPD against brute force, statistics over seeds, wait heatmaps."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from sjrl.grid import Map
from sjrl.metrics import (
    mean_pairwise_distance,
    pairwise_distance_per_step,
    seed_stats,
    wait_heatmap,
)


def brute_force_mpd_per_step(pos: np.ndarray) -> np.ndarray:
    out = []
    for step in pos:
        pairs = list(itertools.combinations(range(len(step)), 2))
        if not pairs:
            out.append(0.0)
            continue
        out.append(np.mean([np.abs(step[i] - step[j]).sum() for i, j in pairs]))
    return np.array(out)


@pytest.mark.parametrize("n", [0, 1, 2, 3, 7, 40])
def test_mpd_matches_brute_force(n):
    rng = np.random.default_rng(n)
    pos = rng.integers(0, 30, size=(6, n, 2))
    np.testing.assert_allclose(pairwise_distance_per_step(pos), brute_force_mpd_per_step(pos))
    expected = brute_force_mpd_per_step(pos).mean()
    assert mean_pairwise_distance(pos) == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_mpd_with_ties_and_known_value():
    # Agents at (0,0), (0,2), (3,0): distances 2, 3, 5 -> mean 10/3; step 2: all together.
    pos = np.array([[[0, 0], [0, 2], [3, 0]], [[1, 1], [1, 1], [1, 1]]])
    np.testing.assert_allclose(pairwise_distance_per_step(pos), [10 / 3, 0.0])
    assert mean_pairwise_distance(pos) == pytest.approx(5 / 3)


def test_mpd_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"\[T, N, 2\]"):
        mean_pairwise_distance(np.zeros((4, 3)))


def test_mpd_no_steps():
    assert mean_pairwise_distance(np.zeros((0, 5, 2), dtype=int)) == 0.0


def test_seed_stats():
    s = seed_stats([1.0, 2.0, 3.0])
    assert s == {"mean": 2.0, "std": 1.0, "per_seed": [1.0, 2.0, 3.0]}  # sample std
    assert seed_stats([4.0])["std"] == 0.0
    with pytest.raises(ValueError):
        seed_stats([])


@pytest.mark.parametrize("scale", ["log", "linear"])
def test_wait_heatmap_writes_png(tmp_path, scale):
    m = Map.from_text("....\n.@@.\n....")
    waits = np.arange(m.num_vertices)
    out = wait_heatmap(
        m, waits, tmp_path / "sub" / "h.png", model="r2", planner="pibt", scale=scale
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_wait_heatmap_without_waits(tmp_path):
    m = Map.from_text("...\n...")
    out = wait_heatmap(m, np.zeros(m.num_vertices, int), tmp_path / "h.png")
    assert out.stat().st_size > 0


def test_wait_heatmap_checks_inputs(tmp_path):
    m = Map.from_text("...\n...")
    with pytest.raises(ValueError, match="shape"):
        wait_heatmap(m, np.zeros(3), tmp_path / "h.png")
    with pytest.raises(ValueError, match="scale"):
        wait_heatmap(m, np.zeros(m.num_vertices), tmp_path / "h.png", scale="sqrt")
