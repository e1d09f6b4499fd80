"""A results file: every finished unit of a sweep, one JSON line each, so that nothing is lost.

``sjrl run`` (seeds), ``sjrl compare`` (variants) and ``sjrl eval`` (evaluation points)
append each unit's result to a JSON-lines file as soon as it finishes, in the parent
process, flushed and fsynced. A line is ``{"key": KEY, "config": DIGEST, "result": {...}}``:
``KEY`` names the unit (a seed, a variant, a point), ``DIGEST`` the sweep's configuration
(:func:`config_digest` of everything but the units). ``--resume`` reads the finished units
of the same configuration back (:func:`load_done`) and runs only the rest; a unit's result
is the same whether it was run now or read back, so the summaries are too.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sjrl.errors import UsageError


def config_digest(config: dict[str, Any]) -> str:
    """A short digest of a sweep's configuration (any JSON-able data; key order ignored)."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def unit_id(key: Any) -> str:
    """A unit key as one canonical string (dict key order ignored, tuples as lists)."""
    return json.dumps(key, sort_keys=True, separators=(",", ":"))


def _read(path: Path, config: str) -> tuple[dict[str, Any], int]:
    """(unit id -> result of the finished units, bytes of the file that hold whole lines).

    A last line without its newline is a write cut short by a killed process: left out,
    with a warning. Any other bad line, or a line of another configuration, is
    a UsageError naming the file and line.
    """
    if not path.exists():
        return {}, 0
    *lines, tail = path.read_bytes().split(b"\n")
    done: dict[str, Any] = {}
    for number, raw in enumerate(lines, start=1):
        if not raw.strip():
            continue
        try:
            line = json.loads(raw)
        except json.JSONDecodeError:
            line = None
        if not isinstance(line, dict) or not {"key", "config", "result"} <= line.keys():
            raise UsageError(f"{path} line {number}: not a results line (JSON with key, config "
                             "and result); remove the line or the file")  # fmt: skip
        if line["config"] != config:
            raise UsageError(f"{path} line {number}: results of another configuration "
                             f"({line['config']}, this one is {config}); remove the file or "
                             "give another --results")  # fmt: skip
        done.setdefault(unit_id(line["key"]), line["result"])
    if tail.strip():  # every line is written with its newline: this one was cut short
        print(f"sjrl: warning: {path} line {len(lines) + 1}: an unfinished line (a killed "
              "run?), ignored; its unit runs again", file=sys.stderr)  # fmt: skip
    return done, sum(len(raw) + 1 for raw in lines)


def load_done(path: str | Path, config: str) -> dict[str, Any]:
    """The finished units in the results file ``path`` of configuration ``config`` (a
    :func:`config_digest`): unit id (:func:`unit_id`) -> result; empty when there is no
    file. UsageError for a line of another configuration."""
    return _read(Path(path), config)[0]


class ResultsFile:
    """An open results file of one configuration.

    With ``resume`` the finished units are read back into :attr:`done` (a torn last line
    is cut off the file, so that appends start on a line of their own); without it the
    file starts empty.
    """

    def __init__(self, path: str | Path, config: str, resume: bool = False) -> None:
        self.path = Path(path)
        self.config = config
        self.done: dict[str, Any] = {}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if resume:
            self.done, good = _read(self.path, config)
            if self.path.exists() and self.path.stat().st_size > good:
                os.truncate(self.path, good)
        else:
            self.path.write_bytes(b"")

    def get(self, key: Any) -> Any | None:
        """The result of unit ``key`` if it is finished, else None."""
        return self.done.get(unit_id(key))

    def append(self, key: Any, result: Any) -> None:
        """Write one finished unit and make sure it is on disk before going on (a line is
        a few kilobytes and a unit takes seconds: the fsync costs nothing visible)."""
        line = json.dumps({"key": key, "config": self.config, "result": result})
        with self.path.open("a") as f:
            f.write(line + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.done[unit_id(key)] = result


def already_done(results: ResultsFile | None, keys: list[Any]) -> dict[int, Any]:
    """The results of the units ``keys`` that ``results`` holds already, by index (none
    without a results file): a sweep runs only the others."""
    if results is None:
        return {}
    found = {i: results.get(key) for i, key in enumerate(keys)}
    return {i: result for i, result in found.items() if result is not None}


def appender(results: ResultsFile | None, keys: list[Any]) -> Callable[[int, Any], None] | None:
    """An ``on_result`` for ``pool.map_units`` over the units ``keys``: appends each
    finished unit's result as it comes (None without a results file)."""
    if results is None:
        return None
    return lambda i, result: results.append(keys[i], result)
