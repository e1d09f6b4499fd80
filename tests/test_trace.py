"""Trace files: lmapf-trace/1 written and read back, plain and gzipped."""

from __future__ import annotations

import gzip
import json

import pytest

from sjrl.grid import Map
from sjrl.guidance import HeuristicTable, uniform
from sjrl.planners import make_planner
from sjrl.trace import read_trace, write_trace
from sjrl.validate import trace_violations
from sjrl.world import World

GRID = """
.....
.@.@.
.....
"""


@pytest.fixture(scope="module")
def trace() -> dict:
    m = Map.from_text(GRID)
    world = World(m, "r2", 3, seed=1)
    w = uniform(m)
    planner = make_planner("causal_pibt", world, HeuristicTable(m, w, True), w, seed=1)
    for _ in range(20):
        world.step(planner.plan(world))
    return world.to_trace()


@pytest.mark.parametrize("name", ["t.json", "t.json.gz", "sub/dir/t.trace.json.gz"])
def test_round_trip(tmp_path, trace, name):
    path = write_trace(trace, tmp_path / name)
    assert path == tmp_path / name
    back = read_trace(path)
    assert back == trace
    assert trace_violations(back) == []


def test_gzip_only_for_gz_names_and_compact(tmp_path, trace):
    plain = write_trace(trace, tmp_path / "t.json").read_bytes()
    packed = write_trace(trace, tmp_path / "t.json.gz").read_bytes()
    assert packed[:2] == b"\x1f\x8b" and plain[:1] == b"{"
    assert gzip.decompress(packed) == plain
    assert b" " not in plain  # compact separators (no space in any value of a trace)
    assert json.loads(plain)["format"] == "lmapf-trace/1"


def test_writing_is_byte_for_byte_deterministic(tmp_path, trace):
    a = write_trace(trace, tmp_path / "a.json.gz").read_bytes()
    b = write_trace(trace, tmp_path / "b.json.gz").read_bytes()
    assert a == b  # no timestamp or file name in the gzip header


def test_gzip_is_detected_from_content(tmp_path, trace):
    # A gzipped trace under a plain name still reads (and vice versa).
    path = tmp_path / "t.json"
    path.write_bytes(gzip.compress(json.dumps(trace).encode()))
    assert read_trace(path) == trace


def test_no_temporary_files_left(tmp_path, trace):
    write_trace(trace, tmp_path / "t.json.gz")
    assert [p.name for p in tmp_path.iterdir()] == ["t.json.gz"]


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"{not json", "not valid JSON"),
        (b"[1, 2]", "expected a JSON object"),
        (b'{"format": "other/1"}', "format 'other/1'"),
        (b"\xff\xfe\x00garbage", "not valid JSON|not a trace"),
        (b"\x1f\x8b\x08broken", "corrupt gzip"),
    ],
)
def test_read_errors_name_the_file(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=message) as info:
        read_trace(path)
    assert str(path) in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(ValueError, match="trace file not found"):
        read_trace(tmp_path / "nope.json")
