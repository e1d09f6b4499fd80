"""Run metrics: mean pairwise distance (MPD), wait heatmaps and statistics over seeds.

Throughput itself is counted by :class:`sjrl.world.World` (finished goals / timesteps).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sjrl.grid import Map

PositionsRC = np.ndarray
"""Agent cells over time, ``[T, N, 2]`` integer (row, col)."""


def pairwise_distance_per_step(pos_history_rc: PositionsRC) -> np.ndarray:
    """Mean Manhattan distance over all pairs of agents, for each timestep: ``[T]`` float64.

    Manhattan distance separates into rows and columns, and for sorted values
    ``x_(0) <= ... <= x_(n-1)`` the sum over pairs is
    ``sum_{i<j} |x_i - x_j| = sum_k x_(k) * (2k - n + 1)``, so each step costs
    O(N log N) instead of O(N^2). With fewer than two agents the distance is 0.
    """
    pos = np.asarray(pos_history_rc)
    if pos.ndim != 3 or pos.shape[2] != 2:
        raise ValueError(f"positions must have shape [T, N, 2], got {pos.shape}")
    steps, n = pos.shape[:2]
    if n < 2:
        return np.zeros(steps, dtype=np.float64)
    weight = 2 * np.arange(n, dtype=np.int64) - n + 1  # [N]
    # Sorting along the agent axis handles rows and columns of every step at once; int64
    # sums stay exact up to far beyond any grid size.
    pair_sum = (np.sort(pos.astype(np.int64), axis=1) * weight[None, :, None]).sum(axis=(1, 2))
    return pair_sum / (n * (n - 1) / 2)


def pairwise_distance(cells_rc: np.ndarray) -> float:
    """The mean Manhattan distance over all pairs of agents at one timestep (``[N, 2]``
    cells), as :func:`pairwise_distance_per_step` gives it."""
    return float(pairwise_distance_per_step(np.asarray(cells_rc)[None])[0])


def mean_pairwise_distance(pos_history_rc: PositionsRC) -> float:
    """MPD: the mean over timesteps of the mean Manhattan distance between agent pairs.

    ``pos_history_rc`` is ``[T, N, 2]`` (row, col), e.g. ``map.cells[world.history[0]]``.
    A low MPD means the agents bunch together (congestion); see
    :func:`pairwise_distance_per_step` for the O(N log N) per-step computation.
    """
    per_step = pairwise_distance_per_step(pos_history_rc)
    return float(per_step.mean()) if per_step.size else 0.0


def seed_stats(values: Sequence[float]) -> dict[str, Any]:
    """``{mean, std, per_seed}`` of a per-seed figure; std is the sample std (ddof=1),
    0 for a single seed."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.size == 0:
        raise ValueError("no values")
    std = float(arr.std(ddof=1)) if arr.size > 1 else 0.0
    # Counts (finished goals) stay integers in per_seed; everything else is a float.
    per_seed = [v if isinstance(v, int) else float(v) for v in values]
    return {"mean": float(arr.mean()), "std": std, "per_seed": per_seed}


def wait_heatmap(
    map: Map,
    wait_count: np.ndarray,
    path: str | Path,
    *,
    model: str | None = None,
    planner: str | None = None,
    title: str | None = None,
    scale: str = "log",
    dpi: int = 150,
) -> Path:
    """Draw per-vertex wait counts as a PNG (or any format matplotlib infers from ``path``).

    Obstacles are black, free cells without waits white, cells with waits in shades of
    red with a colorbar; ``scale`` is ``"log"`` (default: a few hot spots usually hold
    most waits) or ``"linear"``. The title names the map, model and planner unless
    ``title`` is given. ``wait_count`` is ``[V]`` (``World.wait_count``). Parent folders
    are created; returns the path written.
    """
    # Lazy: matplotlib costs about half a second to import and most runs draw nothing.
    # Figure without pyplot keeps the process free of global backend state (Agg canvas).
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import ListedColormap, LogNorm, Normalize
    from matplotlib.figure import Figure

    waits = np.asarray(wait_count)
    if waits.shape != (map.num_vertices,):
        raise ValueError(
            f"wait_count must have shape ({map.num_vertices},) for map {map.name!r}, "
            f"got {waits.shape}"
        )
    if scale not in ("log", "linear"):
        raise ValueError(f"scale must be 'log' or 'linear', got {scale!r}")
    grid = np.zeros((map.height, map.width), dtype=np.float64)
    grid[map.cells[:, 0], map.cells[:, 1]] = waits
    hot = np.ma.masked_where(map.blocked | (grid <= 0), grid)
    top = max(float(grid.max()), 1.0)
    norm = LogNorm(vmin=1.0, vmax=max(top, 10.0)) if scale == "log" else Normalize(0.0, top)

    aspect = map.width / map.height
    fig = Figure(figsize=(min(1.5 + 4.5 * aspect, 16.0), 5.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    background = ListedColormap(["white", "black"])
    ax.imshow(map.blocked.astype(np.int8), cmap=background, vmin=0, vmax=1, interpolation="nearest")
    image = ax.imshow(hot, cmap="Reds", norm=norm, interpolation="nearest")
    colorbar = fig.colorbar(image, ax=ax, shrink=0.9)
    colorbar.set_label(f"waits per vertex ({scale} scale)")
    if title is None:
        parts = [map.name] + [p for p in (model, planner) if p]
        total = int(waits.sum())
        title = f"{' / '.join(parts)}: waits (total {total})"
    ax.set_title(title)
    ax.set_xticks([])
    ax.set_yticks([])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path
