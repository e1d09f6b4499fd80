"""Trace export and import: the ``lmapf-trace/1`` JSON documents of docs/architecture.md section 6.

:meth:`sjrl.world.World.to_trace` builds the document; this module writes it to disk and
reads it back. A name ending in ``.gz`` is gzipped. Writing is deterministic (compact JSON,
no timestamp in the gzip header), so the same scenario and seed give the same file byte
for byte, and atomic (a reader never sees half a file).
"""

from __future__ import annotations

import gzip
import json
import os
from pathlib import Path
from typing import Any

TRACE_FORMAT = "lmapf-trace/1"

_GZIP_MAGIC = b"\x1f\x8b"


def write_trace(trace: dict[str, Any], path: str | Path) -> Path:
    """Write a trace document as compact JSON, gzipped when ``path`` ends in ``.gz``.

    Parent folders are created. Returns the path written.
    """
    path = Path(path)
    data = json.dumps(trace, separators=(",", ":"), allow_nan=False).encode()
    if path.name.endswith(".gz"):
        # mtime=0 and an empty name keep the gzip header free of run-dependent bytes.
        data = gzip.compress(data, compresslevel=6, mtime=0)
    _atomic_write(path, data)
    return path


def read_trace(path: str | Path) -> dict[str, Any]:
    """Read a trace written by :func:`write_trace` (gzip is detected from the content).

    Raises ValueError naming the file when it is missing, unreadable, not JSON, or not an
    ``lmapf-trace/1`` document. Only the envelope is checked here; use
    :func:`sjrl.validate.trace_violations` to check the content.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ValueError(f"trace file not found: {path}") from None
    except OSError as err:
        raise ValueError(f"{path}: cannot read trace file ({err.strerror})") from None
    if raw[:2] == _GZIP_MAGIC:
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as err:
            raise ValueError(f"{path}: corrupt gzip data ({err})") from None
    try:
        trace = json.loads(raw)
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a trace (neither JSON text nor gzipped JSON)") from None
    except json.JSONDecodeError as err:
        raise ValueError(
            f"{path}: not valid JSON ({err.msg} at line {err.lineno}, column {err.colno})"
        ) from None
    if not isinstance(trace, dict):
        raise ValueError(f"{path}: not a trace (expected a JSON object)")
    if trace.get("format") != TRACE_FORMAT:
        raise ValueError(
            f"{path}: not a trace (format {trace.get('format')!r}, expected {TRACE_FORMAT!r})"
        )
    return trace


def _atomic_write(path: Path, data: bytes) -> None:
    """Write to a temporary file beside ``path``, then rename it into place.

    ``open`` (not ``mkstemp``) so that the file gets the usual umask permissions.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
