"""The time course of a run: does its throughput hold?

A mean over the whole run hides a collapse, so every run also reports

- ``windows``: goals per timestep in consecutive windows of ``window`` timesteps (the last
  one may be shorter: the run's remainder);
- ``steady``: goals per timestep after the warm-up (default: the first half of the run);
- ``decay``: the throughput of the run's last ``window`` timesteps over that of the best
  full window that starts after the warm-up (or of any full window when none does); 1
  means the run holds its best, 0 that it stopped;
- ``stuck_agents``: agents that finished no goal in the last ``window`` timesteps;
- ``verdict`` with its first timestep ``verdict_t``: ``gridlock`` when no agent changed
  vertex or orientation for ``window`` consecutive timesteps, ``livelock`` when agents
  moved but the fleet finished no goal for ``window`` consecutive timesteps, else ``ok``.
  ``verdict_t`` is the first timestep of that window-long run (a gridlock wins over a
  livelock, being the harder stop).

The steady benchmark (``sjrl bench --suite steady``) adds :func:`late_over_early`, the
last fifth of a run against its second and third tenths.

:class:`StallWatch` detects the verdicts timestep by timestep (``--stop-on-gridlock``
ends a run with it); :func:`time_course` runs the same watch over a whole record.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sjrl.world import World

DEFAULT_WINDOW = 256


class StallWatch:
    """Counts the timesteps since something last moved and since a goal was last
    finished; :meth:`update` returns the verdict when one of them reaches ``window``."""

    def __init__(self, window: int) -> None:
        if window < 1:
            raise ValueError(f"window must be a positive integer, got {window}")
        self.window = window
        self.still = 0  # timesteps in a row in which no agent changed its state
        self.dry = 0  # timesteps in a row in which no goal was finished

    def update(self, moved: bool, goals: int) -> str | None:
        """Take one timestep; ``gridlock``, ``livelock`` or None (nothing yet)."""
        self.still = 0 if moved else self.still + 1
        self.dry = 0 if goals else self.dry + 1
        if self.still >= self.window:
            return "gridlock"
        if self.dry >= self.window:
            return "livelock"
        return None


@dataclass(frozen=True)
class TimeCourse:
    """The figures of the module docstring for one run (goals per timestep)."""

    window: int
    warmup: int
    windows: tuple[float, ...]
    steady: float
    decay: float
    stuck_agents: int
    verdict: str
    verdict_t: int | None

    def figures(self) -> dict[str, Any]:
        """The per-run figures of a run result and a bench row, by their summary names."""
        return {
            "steady_throughput": self.steady,
            "decay_ratio": self.decay,
            "stuck_agents": self.stuck_agents,
            "verdict": self.verdict,
            "verdict_t": self.verdict_t,
            "windows": list(self.windows),
        }


def time_course(
    goals: np.ndarray,
    moved: np.ndarray,
    last_goal_t: np.ndarray,
    window: int = DEFAULT_WINDOW,
    warmup: int | None = None,
) -> TimeCourse:
    """The time course of a run of ``T`` timesteps from ``goals[T]`` (goals finished at
    timestep t = 1..T), ``moved[T]`` (whether any agent changed vertex or orientation at
    t) and ``last_goal_t[N]`` (the last timestep each agent finished a goal, 0 for none).
    ``warmup`` defaults to ``T // 2``."""
    goals = np.asarray(goals, dtype=np.int64)
    moved = np.asarray(moved, dtype=bool)
    steps = goals.size
    if moved.shape != goals.shape:
        raise ValueError(f"goals and moved differ in length: {goals.size} vs {moved.size}")
    warmup = steps // 2 if warmup is None else min(int(warmup), steps)
    if window < 1 or warmup < 0:
        raise ValueError(f"need window >= 1 and warmup >= 0, got {window}, {warmup}")
    starts = np.arange(0, steps, window)
    sums = np.add.reduceat(goals, starts) if steps else np.zeros(0, np.int64)
    lengths = np.minimum(starts + window, steps) - starts
    windows = sums / np.maximum(lengths, 1)
    full = lengths == window
    after = full & (starts >= warmup)
    pool = windows[after] if after.any() else windows[full] if full.any() else windows
    last = float(goals[-window:].mean()) if steps else 0.0
    best = max(float(pool.max()), last) if pool.size else 0.0
    verdict, verdict_t = _verdict(goals, moved, window)
    return TimeCourse(
        window=window,
        warmup=warmup,
        windows=tuple(float(w) for w in windows),
        steady=float(goals[warmup:].mean()) if steps > warmup else 0.0,
        decay=float(last / best) if best > 0 else 0.0,
        stuck_agents=int((np.asarray(last_goal_t) <= steps - min(window, steps)).sum()),
        verdict=verdict,
        verdict_t=verdict_t,
    )


def late_over_early(goals: np.ndarray) -> float | None:
    """Throughput of the last fifth of a run over that of its second and third tenths
    (timesteps 8,001-10,000 over 1,001-3,000 of a 10,000-step run: issue 15's test of
    whether a long run holds), None when the early span finished no goal. Unlike
    ``decay``, which compares one window with the best, it averages thousands of
    timesteps at both ends, so one lucky or unlucky window does not decide it."""
    goals = np.asarray(goals, dtype=np.float64)
    steps = goals.size
    early = goals[steps // 10 : 3 * steps // 10]
    late = goals[steps - steps // 5 :]
    if not (early.size and late.size) or early.sum() == 0:
        return None
    return float(late.mean() / early.mean())


def _verdict(goals: np.ndarray, moved: np.ndarray, window: int) -> tuple[str, int | None]:
    """The harder of the verdicts reached anywhere in the record, with the first timestep
    of its window-long run."""
    watch, found = StallWatch(window), {}
    for t, (m, g) in enumerate(zip(moved.tolist(), goals.tolist(), strict=True), start=1):
        seen = watch.update(m, g)
        if seen == "gridlock" and "gridlock" not in found:
            found["gridlock"] = t - window + 1
        if watch.dry >= window and "livelock" not in found:
            found["livelock"] = t - window + 1
    for verdict in ("gridlock", "livelock"):
        if verdict in found:
            return verdict, found[verdict]
    return "ok", None


def world_record(world: World) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(goals[T], moved[T], last_goal_t[N])`` of a world's history, for :func:`time_course`."""
    moved = world.moved
    log = np.array(world.task_log, dtype=np.int64).reshape(-1, 4)
    done = log[log[:, 3] > 0]
    goals = np.bincount(done[:, 3], minlength=world.t + 1)[1:]
    last_goal_t = np.zeros(world.num_agents, dtype=np.int64)
    np.maximum.at(last_goal_t, done[:, 0], done[:, 3])
    return goals, moved, last_goal_t


def plot_timeline(series: dict[str, list[float]], window: int, title: str, path) -> Path:
    """Throughput per window against time, one line per entry of ``series`` (a seed, a
    method); each window's value is drawn over its timesteps (PNG)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.5, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for label, windows in series.items():
        edges = np.arange(len(windows) + 1) * window
        ax.stairs(windows, edges, baseline=None, label=label, linewidth=1.6)
    ax.set_xlabel("timestep")
    ax.set_ylabel(f"goals per timestep (windows of {window})")
    ax.set_ylim(bottom=0)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path
