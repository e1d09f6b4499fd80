"""The throughput gate: does a run hold what a stored baseline held?

A baseline (``sjrl-baseline/2``, written by ``sjrl run --save-baseline``) keeps a run's
configuration and its steady-state throughput, decay ratio and stall verdicts
(sjrl.timecourse). A later run of the same configuration fails the gate when any seed
gridlocks or livelocks, or when its mean steady-state throughput or mean decay ratio
falls below the baseline's by more than the tolerance. A mean over the whole run is not
gated: a planner that collapses late can keep it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sjrl.errors import BaselineError

DEFAULT_RELATIVE = 0.05
DEFAULT_SIGMAS = 3.0
BASELINE_FORMAT = "sjrl-baseline/2"
OLD_FORMATS = ("sjrl-baseline/1",)

# What must agree between a run and its baseline for the comparison to mean anything.
# Map and guidance are compared by content, so that moving a file changes nothing.
BASELINE_KEYS = (
    "map_digest", "model", "planner", "guidance_digest", "agents", "steps", "seeds",
    "window", "warmup",
)  # fmt: skip
# The gated figures: (summary key, name in the PASS/FAIL line).
GATED = (("steady_throughput", "steady throughput"), ("decay_ratio", "decay ratio"))


def make_baseline(
    summary: dict[str, Any], relative: float = DEFAULT_RELATIVE, sigmas: float = DEFAULT_SIGMAS
) -> dict[str, Any]:
    """The baseline document for a run summary, with its gate tolerance."""
    _check_tolerance(relative, sigmas, "tolerance")
    course = summary["time_course"]
    return {
        "format": BASELINE_FORMAT,
        "sjrl_version": summary["sjrl_version"],
        "scenario": summary["scenario"],
        "map": summary["map"],
        "guidance": summary["guidance"],
        **{key: summary[key] for key in BASELINE_KEYS},
        "seeds": list(summary["seeds"]),
        "throughput": dict(summary["throughput"]),  # for the record; not gated
        **{key: dict(summary[key]) for key, _ in GATED},
        "verdicts": list(course["verdicts"]),
        "tolerance": {"relative": float(relative), "sigmas": float(sigmas)},
    }


def read_baseline(path: str | Path) -> dict[str, Any]:
    """Read a baseline file; BaselineError naming the file if it is not one."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise BaselineError(f"baseline file not found: {path}") from None
    except OSError as err:
        raise BaselineError(f"{path}: cannot read baseline ({err.strerror})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise BaselineError(f"{path}: not a JSON baseline file ({err})") from None
    if isinstance(data, dict) and data.get("format") in OLD_FORMATS:
        raise BaselineError(
            f"{path}: format {data['format']!r} holds the mean throughput only, and the gate "
            f"now checks the steady state, the decay ratio and stalls ({BASELINE_FORMAT!r}): "
            f"save the baseline anew with `sjrl run SCENARIO --save-baseline {path}`"
        )
    try:
        if data["format"] != BASELINE_FORMAT:
            raise BaselineError(f"{path}: format {data['format']!r}, expected {BASELINE_FORMAT!r}")
        for key in BASELINE_KEYS:
            data[key]  # noqa: B018 - presence check
        figures = [(float(data[key]["mean"]), float(data[key]["std"])) for key, _ in GATED]
        relative = float(data["tolerance"]["relative"])
        sigmas = float(data["tolerance"]["sigmas"])
    except (KeyError, TypeError, ValueError) as err:
        if isinstance(err, BaselineError):
            raise
        raise BaselineError(f"{path}: not a baseline file (missing or bad {err})") from None
    if not all(np.isfinite(mean) and np.isfinite(std) and std >= 0 for mean, std in figures):
        raise BaselineError(f"{path}: gated figures' mean/std must be finite, std >= 0")
    _check_tolerance(relative, sigmas, f"{path}: tolerance")
    return data


def _check_tolerance(relative: float, sigmas: float, where: str) -> None:
    if not (np.isfinite(relative) and 0 <= relative < 1):
        raise BaselineError(f"{where}: relative tolerance must be in [0, 1), got {relative}")
    if not (np.isfinite(sigmas) and sigmas >= 0):
        raise BaselineError(f"{where}: sigmas must be a non-negative number, got {sigmas}")


def baseline_mismatch(summary: dict[str, Any], baseline: dict[str, Any]) -> str | None:
    """Why a run cannot be compared with a baseline (a one-line reason), or None."""
    differ = []
    for key in BASELINE_KEYS:
        ours, theirs = summary[key], baseline[key]
        if key == "seeds":
            ours, theirs = list(ours), list(theirs)
        if ours != theirs:
            if key == "map_digest":
                differ.append(f"map {summary['map']} vs {baseline.get('map', '?')} (other cells)")
            elif key == "guidance_digest":
                differ.append(
                    f"guidance {summary['guidance']} vs {baseline.get('guidance', '?')} "
                    "(other edge costs)"
                )
            else:
                differ.append(f"{key} {ours} vs {theirs}")
    if not differ:
        return None
    return "run and baseline differ in configuration: " + "; ".join(differ)


@dataclass(frozen=True)
class FigureCheck:
    """One gated figure: the run's mean against the baseline's, and the threshold."""

    name: str
    mean: float
    baseline_mean: float
    threshold: float

    @property
    def passed(self) -> bool:
        # A hair of slack so that float round-off of an identical run never fails.
        return self.mean >= self.threshold - 1e-9

    def text(self) -> str:
        base = self.baseline_mean
        change = (self.mean - base) / base * 100 if base else 0.0
        return (f"{self.name} {self.mean:.4f} vs baseline {base:.4f} ({change:+.2f}%, fails "
                f"below {self.threshold:.4f})")  # fmt: skip


def figure_check(
    name: str, run: dict[str, Any], baseline: dict[str, Any], relative: float, sigmas: float
) -> FigureCheck:
    """The run fails a figure when its mean falls below the baseline mean by more than the
    relative tolerance AND by more than ``sigmas`` baseline standard deviations over
    seeds: ``mean < baseline_mean - max(relative * baseline_mean, sigmas * baseline_std)``.
    Both must be exceeded so that neither seed-to-seed noise (large std) nor a tiny
    relative wobble on a very stable run trips the gate; with one seed (std 0) the
    relative tolerance alone decides."""
    base_mean, base_std = float(baseline["mean"]), float(baseline["std"])
    allowed = max(relative * base_mean, sigmas * base_std)
    return FigureCheck(name, float(run["mean"]), base_mean, base_mean - allowed)


@dataclass(frozen=True)
class GateResult:
    """The outcome of the gate; ``line`` is the one-line PASS/FAIL report."""

    passed: bool
    checks: tuple[FigureCheck, ...]
    stalls: tuple[str, ...]  # "seed 3 gridlocks at timestep 301", one per stalled seed
    line: str


def check_baseline(
    summary: dict[str, Any],
    baseline: dict[str, Any],
    relative: float | None = None,
    sigmas: float | None = None,
) -> GateResult:
    """Gate a run against a baseline of the same configuration: no seed may stall, and
    each gated figure must pass :func:`figure_check`. ``relative`` and ``sigmas``
    override the stored tolerance."""
    tol = baseline["tolerance"]
    relative = float(tol["relative"] if relative is None else relative)
    sigmas = float(tol["sigmas"] if sigmas is None else sigmas)
    _check_tolerance(relative, sigmas, "tolerance")
    checks = tuple(
        figure_check(name, summary[key], baseline[key], relative, sigmas) for key, name in GATED
    )
    course = summary["time_course"]
    stalls = tuple(
        f"seed {seed} {verdict}s at timestep {t}"
        for seed, verdict, t in zip(
            summary["seeds"], course["verdicts"], course["verdict_t"], strict=True
        )  # fmt: skip
        if verdict != "ok"
    )
    passed = not stalls and all(check.passed for check in checks)
    failed = [c.text() for c in checks if not c.passed]
    tolerance = f" (a drop must exceed both {relative:.1%} and {sigmas:g} std to fail)"
    if passed:
        line = "PASS: " + "; ".join(c.text() for c in checks) + "; no seed stalls" + tolerance
    else:
        line = "FAIL: " + "; ".join([*stalls, *failed]) + (tolerance if failed else "")
    return GateResult(passed, checks, stalls, line)
