"""The quickstart's trace is a fixed point: restructuring code must not change behaviour.

The digest is that of the first seed's trace of ``sjrl run scenarios/quickstart.toml``
(the embedded default scenario). It changes only with a deliberate change of behaviour:
then say so in the commit and update it from ``sha256sum`` of a fresh ``--trace``.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from sjrl.cli import main

ROOT = Path(__file__).resolve().parents[1]
QUICKSTART_TRACE_SHA256 = "549e8fe74a902469a6ce1eefd9a32ce152a1a89bc4a62b2872b5f3a27c5e48f3"


def test_quickstart_trace_is_byte_identical(tmp_path: Path) -> None:
    trace = tmp_path / "quickstart.json"
    assert main(["run", str(ROOT / "scenarios/quickstart.toml"), "--trace", str(trace), "-q"]) == 0
    assert hashlib.sha256(trace.read_bytes()).hexdigest() == QUICKSTART_TRACE_SHA256


def test_the_embedded_default_gives_the_same_trace(tmp_path: Path) -> None:
    trace = tmp_path / "default.json"
    assert main(["run", "--trace", str(trace), "-q"]) == 0
    assert hashlib.sha256(trace.read_bytes()).hexdigest() == QUICKSTART_TRACE_SHA256
