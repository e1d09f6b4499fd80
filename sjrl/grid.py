"""Maps: the Moving-AI .map reader, map generators and the free-cell index.

A :class:`Map` is immutable once built. Cells are ``(row, col)`` with row 0 at the top of
the .map text; inside the hot loops they are compact free-cell indices ``v in [0, V)`` in
row-major order, and ``nbr[V, 4]`` lists the neighbours of each vertex towards E, S, W, N
(-1 where blocked).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import ndimage

# Orientation deltas (row, col) for 0=E, 1=S, 2=W, 3=N.
DELTAS = np.array([(0, 1), (1, 0), (0, -1), (-1, 0)], dtype=np.int64)

FREE_CHARS = frozenset(".ES")
BLOCKED_CHARS = frozenset("@T")


class MapError(ValueError):
    """A map file or map specification that cannot be used; the message names where."""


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
                raise MapError(f"{source}:{first_line + i}: row has {len(row)} cells, expected {width}")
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
