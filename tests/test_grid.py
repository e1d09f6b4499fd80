"""Map reader, preprocessing, neighbour table, generators and map specs."""

from __future__ import annotations

import re
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from sjrl.grid import (
    GENERATOR_NAMES,
    Map,
    MapError,
    empty,
    format_map,
    generate,
    load_map,
    random,
    shipped_maps,
    sortation,
    warehouse,
)


def write_map(tmp_path: Path, text: str, name: str = "m.map") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def connected(m: Map) -> bool:
    _, count = ndimage.label(~m.blocked)
    return count == 1


# Reader ------------------------------------------------------------------------------


def test_free_and_blocked_characters() -> None:
    m = Map.from_text(
        """
        .ES
        @T.
        """
    )
    assert m.grid_lines() == ["...", "@@."]
    assert m.num_vertices == 4


def test_largest_component_is_kept() -> None:
    m = Map.from_text(
        """
        ..@.
        ..@.
        @@@.
        """
    )
    # The 2x2 block at the top left (4 cells) beats the 3-cell column on the right.
    assert m.grid_lines() == ["..@@", "..@@", "@@@@"]
    assert m.num_vertices == 4


def test_endpoints_and_stations_remembered_and_filtered() -> None:
    m = Map.from_text(
        """
        E.S@E
        S..@.
        """
    )
    # The right column is a smaller component: its E is dropped with it.
    assert [tuple(m.cells[v]) for v in m.endpoints] == [(0, 0)]
    assert sorted(tuple(m.cells[v]) for v in m.stations) == [(0, 2), (1, 0)]
    assert m.render().splitlines() == ["E.S@@", "S..@@"]


def test_neighbour_table_on_hand_map() -> None:
    m = Map.from_text(
        """
        ...
        .@.
        """
    )
    # Vertices in row-major order: (0,0)=0 (0,1)=1 (0,2)=2 (1,0)=3 (1,2)=4.
    assert m.cells.tolist() == [[0, 0], [0, 1], [0, 2], [1, 0], [1, 2]]
    expected = [  # E, S, W, N
        [1, 3, -1, -1],
        [2, -1, 0, -1],
        [-1, 4, 1, -1],
        [-1, -1, -1, 0],
        [-1, -1, -1, 2],
    ]
    assert m.nbr.tolist() == expected
    assert m.vertex(1, 2) == 4
    with pytest.raises(MapError, match=r"cell \(1, 1\) is not a free cell"):
        m.vertex(1, 1)


def test_arrays_are_read_only() -> None:
    m = Map.from_text("..\n..")
    for array in (m.blocked, m.nbr, m.cells, m.index, m.endpoints):
        assert not array.flags.writeable


def test_from_file_round_trip(tmp_path: Path) -> None:
    m = warehouse(rows=2, cols=3)
    path = write_map(tmp_path, format_map(m), "wh.map")
    back = Map.from_file(path)
    assert back.name == "wh"
    assert np.array_equal(back.blocked, m.blocked)
    assert np.array_equal(back.endpoints, m.endpoints)
    assert np.array_equal(back.stations, m.stations)


# Reader errors -----------------------------------------------------------------------

HEADER = "type octile\nheight 2\nwidth 3\nmap\n"


def test_malformed_header(tmp_path: Path) -> None:
    path = write_map(tmp_path, "type octile\nheight two three\nwidth 3\nmap\n...\n...\n")
    with pytest.raises(MapError, match=r"m\.map:2: malformed header line"):
        Map.from_file(path)


def test_missing_map_line(tmp_path: Path) -> None:
    path = write_map(tmp_path, "type octile\nheight 2\nwidth 3\n...\n...\n")
    with pytest.raises(MapError, match=r"m\.map:4: expected 'map'"):
        Map.from_file(path)


def test_non_integer_size(tmp_path: Path) -> None:
    path = write_map(tmp_path, "type octile\nheight 2\nwidth x\nmap\n...\n...\n")
    with pytest.raises(MapError, match="must be integers"):
        Map.from_file(path)


def test_wrong_row_count(tmp_path: Path) -> None:
    path = write_map(tmp_path, HEADER + "...\n")
    with pytest.raises(MapError, match=r"m\.map:5: expected 2 rows, found 1"):
        Map.from_file(path)


def test_wrong_width_names_file_and_line(tmp_path: Path) -> None:
    path = write_map(tmp_path, HEADER + "...\n....\n")
    with pytest.raises(MapError, match=r"m\.map:6: row has 4 cells, expected 3"):
        Map.from_file(path)


def test_unknown_character(tmp_path: Path) -> None:
    path = write_map(tmp_path, HEADER + "...\n.X.\n")
    with pytest.raises(MapError, match=r"m\.map:6: unknown map character 'X'"):
        Map.from_file(path)


def test_no_free_cell(tmp_path: Path) -> None:
    path = write_map(tmp_path, HEADER + "@@@\nT@@\n")
    with pytest.raises(MapError, match="no free cell"):
        Map.from_file(path)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(MapError, match=r"nope\.map: cannot read map file"):
        Map.from_file(tmp_path / "nope.map")


def test_inline_text_errors() -> None:
    with pytest.raises(MapError, match="inline:2: row has 2 cells, expected 3"):
        Map.from_text("...\n..")
    with pytest.raises(MapError, match="no rows"):
        Map.from_text("   \n")


# Generators --------------------------------------------------------------------------


@pytest.mark.parametrize("make", [warehouse, sortation])
def test_structured_defaults_size_and_endpoints(make) -> None:
    m = make()
    assert (m.height, m.width) == (33, 57)
    assert m.name == f"{make.__name__}-33x57"
    assert connected(m)
    assert m.endpoints.size > 0 and m.stations.size > 0
    # Endpoints and stations are free vertices, and no cell is both.
    assert np.intersect1d(m.endpoints, m.stations).size == 0


def test_warehouse_default_counts() -> None:
    m = warehouse()
    assert (m.num_vertices, m.endpoints.size, m.stations.size) == (1277, 40, 342)


def test_sortation_default_counts() -> None:
    m = sortation()
    assert (m.num_vertices, m.endpoints.size, m.stations.size) == (1564, 72, 540)


def test_warehouse_shape_follows_parameters() -> None:
    m = warehouse(rows=2, cols=3, margin_right=2)
    assert (m.height, m.width) == (3 + 4 + 7 + 4 + 3, 3 + 4 + 13 + 2 + 3)
    lines = m.render().splitlines()
    # First shelf row: aisle stations either side of each 3-wide shelf.
    assert lines[8][7:20] == "S@@@S@@@S@@@S"
    # The aisle row above it: stations along shelves, plain cells at aisle crossings.
    assert lines[7][7:20] == ".SSS.SSS.SSS."
    assert connected(m)


def test_warehouse_without_frame_has_no_endpoints() -> None:
    m = warehouse(rows=1, cols=1, border=0)
    assert m.endpoints.size == 0
    assert m.stations.size == 3 * 2 + 2 * 2
    assert m.num_vertices == m.height * m.width - 6


def test_sortation_shape_follows_parameters() -> None:
    m = sortation(rows=2, cols=3, margin=3, corner=1)
    assert m.render().splitlines() == [
        "@.E.E.E.E.@",
        "...........",
        "E..S.S.S..E",
        "..S@S@S@S..",
        "E..S.S.S..E",
        "..S@S@S@S..",
        "E..S.S.S..E",
        "...........",
        "@.E.E.E.E.@",
    ]


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: warehouse(rows=0), "warehouse: rows must be >= 1"),
        (lambda: warehouse(dock_gap=1), "dock_gap must be >= 2"),
        (lambda: sortation(pitch=1), "sortation: pitch must be >= 2"),
        (lambda: sortation(corner=6), "corner .* must be smaller than margin"),
        (lambda: empty(0, 3), "empty: size must be positive"),
        (lambda: random(4, 4, 1.0, np.random.default_rng(0)), "obstacle_ratio must be in"),
    ],
)
def test_generator_parameter_errors(call, message: str) -> None:
    with pytest.raises(MapError, match=message):
        call()


def test_empty() -> None:
    m = empty(3, 5)
    assert m.num_vertices == 15 and m.name == "empty-3x5"
    assert m.endpoints.size == 0


@pytest.mark.parametrize(("size", "ratio"), [((32, 32), 0.2), ((32, 32), 0.1), ((17, 45), 0.3)])
def test_random_is_connected_with_exact_free_count(size: tuple[int, int], ratio: float) -> None:
    h, w = size
    m = random(h, w, ratio, np.random.default_rng(7))
    assert (m.height, m.width) == size
    assert connected(m)
    assert m.num_vertices == h * w - round(ratio * h * w)


def test_random_matches_moving_ai_free_counts() -> None:
    assert random(32, 32, 0.1, np.random.default_rng(0)).num_vertices == 922
    assert random(32, 32, 0.2, np.random.default_rng(0)).num_vertices == 819


def test_random_is_deterministic_for_a_seed() -> None:
    a = random(20, 20, 0.25, np.random.default_rng(3))
    b = random(20, 20, 0.25, np.random.default_rng(3))
    c = random(20, 20, 0.25, np.random.default_rng(4))
    assert np.array_equal(a.blocked, b.blocked)
    assert not np.array_equal(a.blocked, c.blocked)


def test_random_dense_ratio_stays_connected() -> None:
    m = random(24, 24, 0.6, np.random.default_rng(1))
    assert connected(m)
    assert m.num_vertices >= 24 * 24 - round(0.6 * 24 * 24)


# Specs -------------------------------------------------------------------------------


def test_generate_names_and_sizes() -> None:
    assert GENERATOR_NAMES == ("empty", "random", "sortation", "warehouse")
    assert generate("warehouse").num_vertices == 1277
    assert generate(" sortation ").name == "sortation-33x57"
    assert generate("empty:32x32").num_vertices == 1024
    assert generate("empty:height=4,width=6").name == "empty-4x6"
    assert generate("warehouse:rows=4,cols=10").name == "warehouse-27x57"


def test_generate_positional_and_keyword_agree() -> None:
    a = generate("warehouse:4x10")
    b = generate("warehouse:rows=4,cols=10")
    c = generate("warehouse:4,10")
    assert np.array_equal(a.blocked, b.blocked) and np.array_equal(a.blocked, c.blocked)


def test_generate_random_seed() -> None:
    a = generate("random:32x32,0.2,seed=3")
    assert a.name == "random-32x32-0.2-seed3"
    assert a.num_vertices == 819
    b = generate("random:height=32,width=32,obstacle_ratio=0.2,seed=3")
    assert np.array_equal(a.blocked, b.blocked)
    expected = random(32, 32, 0.2, np.random.default_rng(3))
    assert np.array_equal(a.blocked, expected.blocked)
    default_seed = generate("random:32x32,0.2")
    assert default_seed.name == "random-32x32-0.2-seed0"
    assert not np.array_equal(a.blocked, default_seed.blocked)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("maze", r"unknown generator 'maze'; valid generators: empty, random, sortation, "),
        ("warehouse:aisles=2", r"unknown key 'aisles' for warehouse; valid keys: rows, cols"),
        ("warehouse:seed=1", "unknown key 'seed'"),
        ("random:32x32,0.2,colour=1", r"valid keys: height, width, obstacle_ratio, seed"),
        ("empty:32", "empty needs width"),
        ("random:32x32", "random needs obstacle_ratio"),
        ("empty:3x3,4", "takes at most 2 positional values"),
        ("empty:width=3,4", "positional '4' after a key=value"),
        ("empty:3x3,width=4", "'width' given twice"),
        ("warehouse:rows=2.5", "rows must be an integer"),
        ("warehouse:rows=two", "'two' is not a number"),
        ("empty:3x3,", "empty argument"),
        ("random:8x8,0.2,seed=-1", "seed must be a non-negative integer"),
        ("warehouse:rows=0", "warehouse: rows must be >= 1"),
    ],
)
def test_generate_errors(spec: str, message: str) -> None:
    with pytest.raises(MapError, match=message):
        generate(spec)


def test_load_map_file_and_spec(tmp_path: Path) -> None:
    path = write_map(tmp_path, HEADER + ".E.\n.S.\n", "tiny.map")
    by_base = load_map("tiny.map", base_dir=tmp_path)
    by_path = load_map(str(path))
    assert by_base.name == by_path.name == "tiny"
    assert by_base.num_vertices == 6
    assert load_map("empty:2x2", base_dir=tmp_path).name == "empty-2x2"


def test_load_map_missing_file(tmp_path: Path) -> None:
    with pytest.raises(MapError, match=r"map file not found: .*missing\.map"):
        load_map("missing.map", base_dir=tmp_path)


def test_load_map_prefers_existing_file_without_suffix(tmp_path: Path) -> None:
    write_map(tmp_path, HEADER + "...\n...\n", "empty")
    assert load_map("empty", base_dir=tmp_path).name == "empty"
    with pytest.raises(MapError, match="empty needs height"):
        load_map("empty", base_dir=tmp_path / "elsewhere")


# Benchmark maps ----------------------------------------------------------------------


def sources_table() -> dict[str, tuple[int, int, int]]:
    """``{name: (height, width, free cells)}`` from the table in sjrl/maps/SOURCES.md."""
    text = (resources.files("sjrl.maps") / "SOURCES.md").read_text()
    rows = re.findall(r"^\| (\S+)\.map \| (\d+)x(\d+) \| (\d+) \|", text, re.MULTILINE)
    return {name: (int(h), int(w), int(free)) for name, h, w, free in rows}


SOURCES = sources_table()


def test_sources_table_lists_every_shipped_map() -> None:
    assert len(SOURCES) == 10  # the table parsed, one row per file
    assert sorted(shipped_maps()) == sorted(SOURCES)
    for name, path in shipped_maps().items():
        assert path.is_file() and path.name == f"{name}.map"


@pytest.mark.parametrize("name", sorted(SOURCES))
def test_shipped_map_loads_by_name_with_its_table_figures(name: str) -> None:
    height, width, free = SOURCES[name]
    m = load_map(name)
    assert m.name == name
    assert (m.height, m.width) == (height, width)
    assert m.num_vertices == free
    assert connected(m)
    by_path = Map.from_file(shipped_maps()[name])
    assert m.digest() == by_path.digest() and m.name == by_path.name
    assert np.array_equal(m.blocked, by_path.blocked)
    assert np.array_equal(m.endpoints, by_path.endpoints)
    assert np.array_equal(m.stations, by_path.stations)


UNTUNED = Path(__file__).resolve().parents[1] / "examples" / "untuned_maps"


def test_untuned_maps_load_with_their_readme_figures() -> None:
    """The maps of the steady suite's unseen-map check load, as the folder's table says."""
    text = (UNTUNED / "README.md").read_text()
    rows = re.findall(r"^\| (\S+\.map) \| (\d+)x(\d+) \| ([\d,]+) \|", text, re.MULTILINE)
    assert sorted(name for name, *_ in rows) == sorted(p.name for p in UNTUNED.glob("*.map"))
    assert len(rows) == 5
    for name, height, width, vertices in rows:
        m = load_map(str(UNTUNED / name))
        assert (m.height, m.width) == (int(height), int(width))
        assert m.num_vertices == int(vertices.replace(",", ""))


def test_generators_reproduce_benchmark_maps() -> None:
    wh = load_map("warehouse_small")
    gen = warehouse()
    assert gen.render() == wh.render()
    so = load_map("sortation_small")
    gen = sortation()
    assert np.array_equal(gen.blocked, so.blocked)
    assert np.array_equal(gen.endpoints, so.endpoints)
    # The file leaves out the stations below the last chute row (23 of them).
    assert np.setdiff1d(so.stations, gen.stations).size == 0
    assert gen.stations.size - so.stations.size == 23
