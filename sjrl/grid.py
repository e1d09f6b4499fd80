"""Maps: the Moving-AI .map reader, map generators and the free-cell index.

A :class:`Map` is immutable once built. Cells are ``(row, col)`` with row 0 at the top of
the .map text; inside the hot loops they are compact free-cell indices ``v in [0, V)`` in
row-major order, and ``nbr[V, 4]`` lists the neighbours of each vertex towards E, S, W, N
(-1 where blocked).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any, get_type_hints

import numpy as np
from scipy import ndimage

from sjrl.errors import MapError

# Orientation deltas (row, col) for 0=E, 1=S, 2=W, 3=N.
DELTAS = np.array([(0, 1), (1, 0), (0, -1), (-1, 0)], dtype=np.int64)

FREE_CHARS = frozenset(".ES")
BLOCKED_CHARS = frozenset("@T")


@dataclass(frozen=True, eq=False)
class Map:
    """A 4-connected grid reduced to its largest free component.

    ``blocked[H, W]`` is True for obstacles (after preprocessing: cells outside the largest
    4-connected free component are blocked too). ``endpoints`` and ``stations`` are the
    vertex indices of the .map file's ``E`` and ``S`` cells that survived preprocessing.
    """

    name: str
    blocked: np.ndarray
    endpoints: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    stations: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))

    def __post_init__(self) -> None:
        blocked = np.asarray(self.blocked, dtype=bool)
        if blocked.ndim != 2 or blocked.size == 0:
            raise MapError(f"{self.name}: a map must be a non-empty 2-D grid")
        blocked = _keep_largest_component(blocked)
        if blocked.all():
            raise MapError(f"{self.name}: the map has no free cell")
        blocked.setflags(write=False)
        object.__setattr__(self, "blocked", blocked)

        index = np.full(blocked.shape, -1, dtype=np.int32)
        rows, cols = np.nonzero(~blocked)
        index[rows, cols] = np.arange(rows.size, dtype=np.int32)
        cells = np.stack([rows, cols], axis=1).astype(np.int32)

        padded = np.pad(index, 1, constant_values=-1)
        nbr = np.stack(
            [padded[rows + 1 + dr, cols + 1 + dc] for dr, dc in DELTAS], axis=1
        ).astype(np.int32)

        for name, value in (("index", index), ("cells", cells), ("nbr", nbr)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        for name in ("endpoints", "stations"):
            object.__setattr__(self, name, self._surviving(getattr(self, name)))

    def _surviving(self, vertices: np.ndarray) -> np.ndarray:
        """Vertex indices are given before preprocessing as flat cell ids; keep free ones."""
        flat = np.asarray(vertices, dtype=np.int64).ravel()
        v = self.index.ravel()[flat] if flat.size else np.zeros(0, np.int32)
        v = np.unique(v[v >= 0]).astype(np.int32)
        v.setflags(write=False)
        return v

    # Sizes ---------------------------------------------------------------------------
    @property
    def height(self) -> int:
        return int(self.blocked.shape[0])

    @property
    def width(self) -> int:
        return int(self.blocked.shape[1])

    @property
    def num_vertices(self) -> int:
        """V, the number of free cells."""
        return int(self.cells.shape[0])

    # Conversions -----------------------------------------------------------------------
    def vertex(self, row: int, col: int) -> int:
        """The vertex index of a free cell; MapError for a blocked or outside cell."""
        if not (0 <= row < self.height and 0 <= col < self.width) or self.index[row, col] < 0:
            raise MapError(f"{self.name}: cell ({row}, {col}) is not a free cell")
        return int(self.index[row, col])

    def grid_lines(self) -> list[str]:
        """Rows of the preprocessed grid: '.' free, '@' blocked (the trace format)."""
        return ["".join("@" if b else "." for b in row) for row in self.blocked]

    def render(self, marks: dict[int, str] | None = None) -> str:
        """Text picture of the map, with optional characters at some vertices."""
        chars = np.where(self.blocked, "@", ".").astype("<U1")
        for v in self.endpoints:
            chars[tuple(self.cells[v])] = "E"
        for v in self.stations:
            chars[tuple(self.cells[v])] = "S"
        for v, ch in (marks or {}).items():
            chars[tuple(self.cells[v])] = ch
        return "\n".join("".join(row) for row in chars)

    def digest(self) -> str:
        """A short content hash of the preprocessed grid (cache keys, checkpoints)."""
        import hashlib

        h = hashlib.sha256(np.packbits(self.blocked).tobytes())
        h.update(f"{self.height}x{self.width}".encode())
        return h.hexdigest()[:16]

    # Construction ----------------------------------------------------------------------
    @classmethod
    def from_text(cls, text: str, name: str = "inline") -> Map:
        """A map from rows of characters (no header), for tests and generators."""
        rows = [line.strip() for line in text.strip().splitlines() if line.strip()]
        return cls._from_rows(rows, name, source=name, first_line=1)

    @classmethod
    def from_file(cls, path: str | Path) -> Map:
        """Read a Moving-AI octile .map file."""
        path = Path(path)
        try:
            lines = path.read_text().splitlines()
        except OSError as err:
            raise MapError(f"{path}: cannot read map file ({err.strerror})") from None
        except UnicodeDecodeError:
            raise MapError(f"{path}: not a text file") from None
        header: dict[str, str] = {}
        body_start = None
        for i, line in enumerate(lines[:4]):
            words = line.split()
            if i == 3 or (words and words[0] == "map"):
                if words != ["map"]:
                    raise MapError(f"{path}:{i + 1}: expected 'map', found {line!r}")
                body_start = i + 1
                break
            if len(words) != 2 or words[0] not in ("type", "height", "width"):
                raise MapError(f"{path}:{i + 1}: malformed header line {line!r}")
            header[words[0]] = words[1]
        if body_start is None or not {"height", "width"} <= header.keys():
            raise MapError(f"{path}:1: header must give type, height, width and 'map'")
        try:
            height, width = int(header["height"]), int(header["width"])
        except ValueError:
            raise MapError(f"{path}:1: height and width must be integers") from None
        if height <= 0 or width <= 0:
            raise MapError(f"{path}:1: height and width must be positive")
        body = [line.rstrip("\r\n") for line in lines[body_start:]]
        while body and not body[-1].strip():
            body.pop()
        if len(body) != height:
            raise MapError(f"{path}:{body_start + 1}: expected {height} rows, found {len(body)}")
        for i, row in enumerate(body):
            if len(row) != width:
                raise MapError(
                    f"{path}:{body_start + i + 1}: row has {len(row)} cells, expected {width}"
                )
        return cls._from_rows(body, path.stem, source=str(path), first_line=body_start + 1)

    @classmethod
    def _from_rows(cls, rows: list[str], name: str, source: str, first_line: int) -> Map:
        if not rows:
            raise MapError(f"{source}: the map has no rows")
        width = len(rows[0])
        for i, row in enumerate(rows):
            if len(row) != width:
                raise MapError(
                    f"{source}:{first_line + i}: row has {len(row)} cells, expected {width}"
                )
            bad = set(row) - FREE_CHARS - BLOCKED_CHARS
            if bad:
                raise MapError(
                    f"{source}:{first_line + i}: unknown map character {sorted(bad)[0]!r}"
                )
        chars = np.array([list(row) for row in rows])
        blocked = np.isin(chars, list(BLOCKED_CHARS))
        if blocked.all():
            raise MapError(f"{source}: the map has no free cell")
        return cls(
            name=name,
            blocked=blocked,
            endpoints=np.flatnonzero(chars == "E"),
            stations=np.flatnonzero(chars == "S"),
        )


def _keep_largest_component(blocked: np.ndarray) -> np.ndarray:
    labels, count = ndimage.label(~blocked)  # 4-connectivity by default
    if count <= 1:
        return blocked.copy()
    sizes = np.bincount(labels.ravel())[1:]
    return labels != (1 + int(np.argmax(sizes)))


# Generators ----------------------------------------------------------------------------
# Seeded builders for the paper's map families, so that scenarios can run on a machine
# without the benchmark files. Each returns a preprocessed Map; E cells become
# `Map.endpoints` and S cells `Map.stations`, exactly as if the text had been read.

Chars = np.ndarray  # [H, W] array of single characters from ".ES@"


def _chars_to_map(chars: Chars, name: str) -> Map:
    return Map(
        name=name,
        blocked=chars == "@",
        endpoints=np.flatnonzero(chars == "E"),
        stations=np.flatnonzero(chars == "S"),
    )


def _require(ok: bool, generator: str, message: str) -> None:
    if not ok:
        raise MapError(f"{generator}: {message}")


def _dock_strip(length: int, depth: int, dock_length: int, dock_gap: int) -> Chars:
    """One side of the warehouse frame, ``[depth, length]``, row 0 facing the outside.

    Obstacle blocks of ``dock_length`` cells alternate with openings of ``dock_gap``
    cells, starting and ending with half an opening; the cells of an opening next to a
    block are work stations (E) in the middle row of the strip.
    """
    strip = np.full((depth, length), ".", dtype="<U1")
    lead = dock_gap // 2
    start = lead
    while start + dock_length + lead <= length:
        strip[:, start : start + dock_length] = "@"
        for col in (start - 1, start + dock_length):
            if 0 <= col < length:
                strip[depth // 2, col] = "E"
        start += dock_length + dock_gap
    return strip


def warehouse(
    rows: int = 6,
    cols: int = 10,
    shelf_width: int = 3,
    shelf_height: int = 2,
    margin_top: int = 4,
    margin_bottom: int = 4,
    margin_left: int = 4,
    margin_right: int = 6,
    border: int = 3,
    dock_length: int = 3,
    dock_gap: int = 4,
    name: str | None = None,
) -> Map:
    """A warehouse like ``warehouse_small.map``: shelf blocks, aisles and a docking frame.

    The defaults reproduce ``warehouse_small.map`` cell for cell (33x57, 1277 free cells,
    40 endpoints, 342 stations). Deterministic, so it takes no random generator.

    Layout, from the outside in: a frame of ``border`` cells on every side, made of
    obstacle blocks (``dock_length`` long) separated by openings (``dock_gap`` long) whose
    cells beside a block are work stations ``E`` (endpoints); the frame's corners are
    solid squares of ``border + 1`` cells, and the bottom and right sides are the top and
    left sides turned by 180 degrees. Inside the frame an open corridor of ``margin_*``
    cells surrounds the shelf block. The shelf block has ``rows x cols`` shelves of
    ``shelf_height x shelf_width`` obstacle cells, separated and surrounded by one-cell
    aisles; every aisle cell beside a shelf is a station ``S``, so the aisle segments
    between aisle crossings have the length of the shelf side.

    Args:
        rows: number of shelf rows (>= 1).
        cols: number of shelf columns (>= 1).
        shelf_width: columns per shelf (>= 1).
        shelf_height: rows per shelf (>= 1).
        margin_top, margin_bottom, margin_left, margin_right: free corridor cells between
            the frame and the shelf block's outer aisle on each side (>= 1).
        border: depth of the docking frame; 0 leaves no frame and no endpoints.
        dock_length: length of each obstacle block of the frame (>= 1).
        dock_gap: length of each opening between frame blocks (>= 2).
        name: map name; default ``warehouse-HxW``.
    """
    g = "warehouse"
    for key, value, low in (
        ("rows", rows, 1), ("cols", cols, 1), ("shelf_width", shelf_width, 1),
        ("shelf_height", shelf_height, 1), ("margin_top", margin_top, 1),
        ("margin_bottom", margin_bottom, 1), ("margin_left", margin_left, 1),
        ("margin_right", margin_right, 1), ("border", border, 0),
        ("dock_length", dock_length, 1), ("dock_gap", dock_gap, 2),
    ):  # fmt: skip
        _require(value >= low, g, f"{key} must be >= {low}, got {value}")
    block_h = rows * (shelf_height + 1) + 1
    block_w = cols * (shelf_width + 1) + 1
    height = 2 * border + margin_top + block_h + margin_bottom
    width = 2 * border + margin_left + block_w + margin_right
    chars = np.full((height, width), ".", dtype="<U1")

    # Shelf block: shelves, then stations on the aisle cells that touch a shelf.
    top, left = border + margin_top, border + margin_left
    shelf = np.zeros((height, width), dtype=bool)
    for i in range(rows):
        r = top + 1 + i * (shelf_height + 1)
        for j in range(cols):
            c = left + 1 + j * (shelf_width + 1)
            shelf[r : r + shelf_height, c : c + shelf_width] = True
    touches = np.zeros_like(shelf)
    touches[1:] |= shelf[:-1]
    touches[:-1] |= shelf[1:]
    touches[:, 1:] |= shelf[:, :-1]
    touches[:, :-1] |= shelf[:, 1:]
    chars[touches & ~shelf] = "S"
    chars[shelf] = "@"

    if border > 0:
        frame = np.full((height, width), "", dtype="<U1")
        span_w, span_h = width - 2 * (border + 1), height - 2 * (border + 1)
        _require(span_w > 0 and span_h > 0, g, "the map is too small for its frame")
        for rs in (slice(0, border + 1), slice(height - border - 1, height)):
            for cs in (slice(0, border + 1), slice(width - border - 1, width)):
                frame[rs, cs] = "@"
        frame[:border, border + 1 : width - border - 1] = _dock_strip(
            span_w, border, dock_length, dock_gap
        )
        frame[border + 1 : height - border - 1, :border] = _dock_strip(
            span_h, border, dock_length, dock_gap
        ).T
        turned = frame[::-1, ::-1]
        frame = np.where(frame != "", frame, turned)
        chars = np.where(frame != "", frame, chars)
    return _chars_to_map(chars, name or f"warehouse-{height}x{width}")


def sortation(
    rows: int = 11,
    cols: int = 23,
    pitch: int = 2,
    margin: int = 6,
    corner: int = 4,
    endpoint_pitch: int = 2,
    name: str | None = None,
) -> Map:
    """A sortation centre like ``sortation_small.map``: an open floor with chutes.

    The defaults reproduce the obstacles and endpoints of ``sortation_small.map`` cell for
    cell (33x57, 1564 free cells, 72 endpoints); that file has no stations below the last
    chute row, whereas here every chute has stations on all four sides (540, not 517).
    Deterministic, so it takes no random generator.

    A regular grid of ``rows x cols`` single-cell obstacles (chutes), ``pitch`` cells
    apart; every free cell beside a chute is a station ``S``. The chute grid sits
    ``margin`` cells from each map edge. Along the outermost row and column of every side
    every ``endpoint_pitch``-th cell is an endpoint ``E``, except in the solid
    ``corner x corner`` squares at the four corners.

    Args:
        rows: number of chute rows (>= 1).
        cols: number of chute columns (>= 1).
        pitch: distance between neighbouring chutes (>= 2, so that chutes stay apart).
        margin: cells from each map edge to the first chute (>= 2).
        corner: side of the blocked corner squares (>= 0, < margin).
        endpoint_pitch: distance between endpoints along the border (>= 1).
        name: map name; default ``sortation-HxW``.
    """
    g = "sortation"
    for key, value, low in (
        ("rows", rows, 1), ("cols", cols, 1), ("pitch", pitch, 2), ("margin", margin, 2),
        ("corner", corner, 0), ("endpoint_pitch", endpoint_pitch, 1),
    ):  # fmt: skip
        _require(value >= low, g, f"{key} must be >= {low}, got {value}")
    _require(corner < margin, g, f"corner ({corner}) must be smaller than margin ({margin})")
    height = 2 * margin + (rows - 1) * pitch + 1
    width = 2 * margin + (cols - 1) * pitch + 1
    chars = np.full((height, width), ".", dtype="<U1")

    chute = np.zeros((height, width), dtype=bool)
    chute[margin : height - margin : pitch, margin : width - margin : pitch] = True
    touches = np.zeros_like(chute)
    touches[1:] |= chute[:-1]
    touches[:-1] |= chute[1:]
    touches[:, 1:] |= chute[:, :-1]
    touches[:, :-1] |= chute[:, 1:]
    chars[touches] = "S"
    chars[chute] = "@"

    # Border endpoints, counted from the first cell after the corner square.
    first = endpoint_pitch // 2
    cols_e = np.arange(corner + first, width - corner, endpoint_pitch)
    rows_e = np.arange(corner + first, height - corner, endpoint_pitch)
    chars[0, cols_e] = chars[-1, cols_e] = "E"
    chars[rows_e, 0] = chars[rows_e, -1] = "E"
    if corner:
        for rs in (slice(0, corner), slice(height - corner, height)):
            for cs in (slice(0, corner), slice(width - corner, width)):
                chars[rs, cs] = "@"
    return _chars_to_map(chars, name or f"sortation-{height}x{width}")


def empty(height: int, width: int, name: str | None = None) -> Map:
    """An obstacle-free ``height x width`` grid (like ``empty-32-32.map``).

    Args:
        height: rows (>= 1).
        width: columns (>= 1).
        name: map name; default ``empty-HxW``.
    """
    _require(height >= 1 and width >= 1, "empty", f"size must be positive, got {height}x{width}")
    return Map(name=name or f"empty-{height}x{width}", blocked=np.zeros((height, width), bool))


def _removable_table() -> np.ndarray:
    """For each 8-bit pattern of free ring cells around a cell, whether blocking that cell
    keeps its free 4-neighbours connected through the ring.

    Bit k is ring position k in the order N, NE, E, SE, S, SW, W, NW; consecutive ring
    positions are 4-adjacent, so free runs of the ring are connected paths. Blocking is
    allowed when there is at least one free 4-neighbour (even positions) and all of them
    lie on one run. This is sufficient (not necessary) for global connectivity.
    """
    table = np.zeros(256, dtype=bool)
    for mask in range(256):
        free = [(mask >> k) & 1 == 1 for k in range(8)]
        if not any(free[0::2]):
            continue
        if all(free):
            table[mask] = True
            continue
        start = free.index(False)
        runs_with_neighbour = 0
        in_run = has_neighbour = False
        for step in range(1, 9):
            k = (start + step) % 8
            if free[k]:
                in_run = True
                has_neighbour |= k % 2 == 0
            elif in_run:
                runs_with_neighbour += has_neighbour
                in_run = has_neighbour = False
        table[mask] = runs_with_neighbour == 1
    return table


_REMOVABLE = _removable_table()
_RING = ((-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1))


def random(
    height: int,
    width: int,
    obstacle_ratio: float,
    rng: np.random.Generator,
    name: str | None = None,
) -> Map:
    """Random single-cell obstacles that never disconnect the free space.

    Cells are visited in a random order (drawn from ``rng``) and blocked when a local test
    shows that their free neighbours stay connected, until ``round(obstacle_ratio * H * W)``
    cells are blocked. The result is one 4-connected component with exactly
    ``H * W - round(obstacle_ratio * H * W)`` free cells, as in the Moving-AI random maps
    (random-32-32-20: 819 free cells). The local test is conservative, so for very dense
    ratios (above about 0.4) fewer obstacles may fit; then the map has more free cells.

    Args:
        height: rows (>= 1).
        width: columns (>= 1).
        obstacle_ratio: fraction of cells to block, in [0, 1).
        rng: the random generator; the same generator state gives the same map.
        name: map name; default ``random-HxW-RATIO``.
    """
    g = "random"
    _require(height >= 1 and width >= 1, g, f"size must be positive, got {height}x{width}")
    _require(
        0.0 <= obstacle_ratio < 1.0, g, f"obstacle_ratio must be in [0, 1), got {obstacle_ratio}"
    )
    target = round(obstacle_ratio * height * width)
    # Padded with a blocked rim so that ring lookups never leave the grid.
    free = np.ones((height + 2, width + 2), dtype=bool)
    free[[0, -1], :] = free[:, [0, -1]] = False
    grid = free.tolist()
    order = rng.permutation(height * width)
    candidates = [(int(c) // width + 1, int(c) % width + 1) for c in order]
    placed = 0
    while placed < target and candidates:
        kept = []
        for r, c in candidates:
            if placed == target:
                break
            mask = 0
            for k, (dr, dc) in enumerate(_RING):
                if grid[r + dr][c + dc]:
                    mask |= 1 << k
            if _REMOVABLE[mask]:
                grid[r][c] = False
                placed += 1
            else:
                kept.append((r, c))
        if len(kept) == len(candidates):
            break  # no cell can be blocked any more without risking connectivity
        candidates = kept
    blocked = ~np.array(grid, dtype=bool)[1:-1, 1:-1]
    return Map(name=name or f"random-{height}x{width}-{obstacle_ratio:g}", blocked=blocked)


# Specs ---------------------------------------------------------------------------------
# A generator spec names a generator and its parameters on one line, for the command line
# and for scenario files:
#
#     spec   := NAME | NAME ":" arg ("," arg)*
#     arg    := KEY "=" VALUE | VALUE | INT "x" INT
#
# Positional values fill the generator's parameters in order; "AxB" fills two at once
# (height and width, or shelf rows and columns). Values are integers or decimals; a
# parameter declared int must get an integer. Seeded generators (random) also take
# "seed=INT" (default 0), turned into numpy.random.default_rng(seed). Examples:
#
#     warehouse                      warehouse:rows=4,cols=10       warehouse:4x10
#     sortation:margin=5             empty:32x32                    random:32x32,0.2,seed=3


@dataclass(frozen=True)
class _Generator:
    func: Callable[..., Map]
    params: tuple[tuple[str, type, Any], ...]  # (name, int or float, default or _REQUIRED)
    seeded: bool


_REQUIRED = object()


def _describe(func: Callable[..., Map]) -> _Generator:
    hints = get_type_hints(func)
    params = []
    seeded = False
    for p in inspect.signature(func).parameters.values():
        if p.name == "name":
            continue
        if p.name == "rng":
            seeded = True
            continue
        default = _REQUIRED if p.default is inspect.Parameter.empty else p.default
        params.append((p.name, hints[p.name], default))
    return _Generator(func, tuple(params), seeded)


_GENERATORS: Mapping[str, _Generator] = MappingProxyType(
    {f.__name__: _describe(f) for f in (warehouse, sortation, random, empty)}
)
GENERATOR_NAMES: tuple[str, ...] = tuple(sorted(_GENERATORS))
"""Names accepted by :func:`generate`."""


def _parse_value(text: str, spec: str) -> int | float:
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        raise MapError(f"map spec {spec!r}: {text!r} is not a number") from None


def generate(spec: str) -> Map:
    """Build a map from a generator spec such as ``"random:32x32,0.2,seed=3"``.

    Grammar: ``NAME`` or ``NAME:arg,arg,...`` where each arg is ``key=value``, a
    positional value, or ``AxB`` (two positional integers); keys are the generator's
    parameter names, plus ``seed`` for seeded generators (default 0). Generators:
    ``warehouse``, ``sortation``, ``random``, ``empty``. MapError for an unknown
    generator, key or value, naming the valid ones.
    """
    name, _, rest = spec.strip().partition(":")
    name = name.strip()
    if name not in _GENERATORS:
        raise MapError(
            f"map spec {spec!r}: unknown generator {name!r}; "
            f"valid generators: {', '.join(GENERATOR_NAMES)}"
        )
    gen = _GENERATORS[name]
    names = [p[0] for p in gen.params]
    valid_keys = names + (["seed"] if gen.seeded else [])
    given: dict[str, int | float] = {}
    positional: list[int | float] = []
    for raw in (a.strip() for a in rest.split(",")) if rest.strip() else ():
        if not raw:
            raise MapError(f"map spec {spec!r}: empty argument")
        if "=" in raw:
            key, _, value = (s.strip() for s in raw.partition("="))
            if key not in valid_keys:
                raise MapError(
                    f"map spec {spec!r}: unknown key {key!r} for {name}; "
                    f"valid keys: {', '.join(valid_keys)}"
                )
            if key in given:
                raise MapError(f"map spec {spec!r}: {key!r} given twice")
            given[key] = _parse_value(value, spec)
            continue
        if given:
            raise MapError(f"map spec {spec!r}: positional {raw!r} after a key=value")
        parts = raw.lower().split("x")
        if len(parts) == 2 and all(p.strip().isdigit() for p in parts):
            positional.extend(int(p) for p in parts)
        else:
            positional.append(_parse_value(raw, spec))
    if len(positional) > len(names):
        raise MapError(
            f"map spec {spec!r}: {name} takes at most {len(names)} positional values "
            f"({', '.join(names)}), got {len(positional)}"
        )
    for key, value in zip(names, positional, strict=False):
        if key in given:
            raise MapError(f"map spec {spec!r}: {key!r} given twice")
        given[key] = value

    kwargs: dict[str, Any] = {}
    missing = []
    for key, kind, default in gen.params:
        if key not in given:
            if default is _REQUIRED:
                missing.append(key)
            continue
        value = given[key]
        if kind is int and not isinstance(value, int):
            raise MapError(f"map spec {spec!r}: {key} must be an integer, got {value!r}")
        kwargs[key] = kind(value)
    if missing:
        raise MapError(f"map spec {spec!r}: {name} needs {', '.join(missing)}")
    seed = None
    if gen.seeded:
        seed = given.get("seed", 0)
        if not isinstance(seed, int) or seed < 0:
            raise MapError(f"map spec {spec!r}: seed must be a non-negative integer")
        kwargs["rng"] = np.random.default_rng(seed)
    made = gen.func(**kwargs)
    if seed is not None:
        # Two seeds must never share a name; the map is fresh, so renaming it is safe
        # (dataclasses.replace would re-run __post_init__ on vertex ids as cell ids).
        object.__setattr__(made, "name", f"{made.name}-seed{seed}")
    return made


def shipped_maps() -> dict[str, Path]:
    """The benchmark maps that ship with sjrl (``sjrl/maps``, sources and licences in its
    SOURCES.md), by name: ``{"warehouse_small": PATH, ...}``."""
    folder = resources.files("sjrl.maps")
    return {
        Path(entry.name).stem: Path(str(entry))
        for entry in sorted(folder.iterdir(), key=lambda e: e.name)
        if entry.name.endswith(".map")
    }


def map_path(spec: str, base_dir: Path | None = None) -> Path | None:
    """The file a map spec names, or None for a generator spec.

    An existing file (relative to ``base_dir`` when given, e.g. the scenario's folder)
    comes first, then the name of a shipped map (``warehouse_small``); any other spec
    ending in ``.map`` is a missing file (MapError "map file not found: PATH").
    """
    path = Path(spec).expanduser()
    if base_dir is not None and not path.is_absolute():
        path = Path(base_dir) / path
    if path.is_file():
        return path
    shipped = shipped_maps().get(spec.strip())
    if shipped is not None:
        return shipped
    if spec.strip().lower().endswith(".map"):
        raise MapError(f"map file not found: {path}")
    return None


def load_map(spec: str, base_dir: Path | None = None) -> Map:
    """A map from a .map file, a shipped map's name or a generator spec (:func:`generate`);
    see :func:`map_path` for which it is."""
    path = map_path(spec, base_dir)
    if path is not None:
        return Map.from_file(path)
    if spec.strip().partition(":")[0].strip() not in GENERATOR_NAMES:
        raise MapError(
            f"unknown generator or map {spec!r}: not a file, a shipped map "
            f"({', '.join(shipped_maps())}) or a generator ({', '.join(GENERATOR_NAMES)})"
        )
    return generate(spec)


def format_map(m: Map) -> str:
    """The Moving-AI octile text of a map (E/S cells kept), readable by Map.from_file."""
    header = f"type octile\nheight {m.height}\nwidth {m.width}\nmap\n"
    return header + m.render() + "\n"
