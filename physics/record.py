"""Outputs of a physical run streamed to disk: the pose log and rerun recordings.

:class:`PoseLog` writes the pose log (docs/architecture.md section 7) as the run goes:
samples pass through a small buffer into temporary files beside the target, and
:meth:`PoseLog.close` assembles the ``.npz`` from them in chunks, so a run of any length
holds a few hundred samples at most.

Rerun recordings (:class:`Recorder`) are written to a .rrd file without a viewer.

Two timelines: ``sim`` (simulated seconds) carries the robots' poses and headings, their
goals, which robots wait on ADG dependencies, and the minimum clearance; ``timestep``
carries the discrete plan as the planner commits it. The map is logged once, as static
boxes. Coordinates are the physical frame of docs/architecture.md section 2 (x = col * cell,
y = -row * cell), so the picture is the map seen from above.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from sjrl.grid import Map

POSE_BUFFER = 256  # pose-log samples held in memory before they go to disk
_COPY_CHUNK = 1 << 22  # bytes per read while the .npz is assembled


class PoseLog:
    """The pose log of ``num_robots`` robots, streamed to ``path`` (an ``.npz``).

    :meth:`append` adds a sample (time, ``[N, 3]`` poses, stored as float32); :meth:`close`
    writes ``t[K]`` (float64), ``pose[K, N, 3]`` (float32) and the scalars ``radius`` and
    ``cell``, the arrays ``np.savez_compressed`` would write; :meth:`discard` drops the
    temporary files of a run that failed.
    """

    def __init__(self, path: str | Path, num_robots: int, radius: float, cell: float) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.num_robots, self.radius, self.cell = num_robots, float(radius), float(cell)
        self.count = 0
        self._t = np.empty(POSE_BUFFER)
        self._pose = np.empty((POSE_BUFFER, num_robots, 3), dtype=np.float32)
        self._held = 0
        self._files = []
        for name in ("t", "pose"):
            fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.{name}.", dir=self.path.parent)
            self._files.append((os.fdopen(fd, "w+b"), Path(tmp)))

    def append(self, t: float, poses: np.ndarray) -> None:
        self._t[self._held] = t
        self._pose[self._held] = poses
        self._held += 1
        self.count += 1
        if self._held == POSE_BUFFER:
            self._flush()

    def _flush(self) -> None:
        for (file, _), buffer in zip(self._files, (self._t, self._pose), strict=True):
            file.write(buffer[: self._held].tobytes())
        self._held = 0

    def close(self) -> None:
        """Write the ``.npz`` and remove the temporary files."""
        self._flush()
        shapes = {"t": (self.count,), "pose": (self.count, self.num_robots, 3)}
        dtypes = {"t": self._t.dtype, "pose": self._pose.dtype}
        tmp = self.path.with_name(f".{self.path.name}.npz.part")
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as z:
            for (file, _), name in zip(self._files, ("t", "pose"), strict=True):
                with z.open(f"{name}.npy", "w", force_zip64=True) as out:
                    header = {"descr": np.lib.format.dtype_to_descr(dtypes[name]),
                              "fortran_order": False, "shape": shapes[name]}  # fmt: skip
                    np.lib.format.write_array_header_1_0(out, header)
                    file.seek(0)
                    shutil.copyfileobj(file, out, _COPY_CHUNK)
            for name, value in (("radius", self.radius), ("cell", self.cell)):
                with z.open(f"{name}.npy", "w", force_zip64=True) as out:
                    np.lib.format.write_array(out, np.asarray(value))
        os.replace(tmp, self.path)
        self.discard()

    def discard(self) -> None:
        """Close and remove the temporary files (the ``.npz`` is not written)."""
        for file, tmp in self._files:
            file.close()
            tmp.unlink(missing_ok=True)
        self._files = []


ROBOT_COLOR = (40, 110, 220)
WAITING_COLOR = (240, 140, 20)
GOAL_COLOR = (30, 170, 60)


class Recorder:
    """Logs a run every ``every`` simulated seconds (and at every committed timestep)."""

    def __init__(self, path: str | Path, map_: Map, cell: float, radius: float, every=0.1):
        import rerun as rr

        self.rr = rr
        self.cell, self.radius, self.every = cell, radius, every
        self.next_log = 0.0
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream("sjrl")
        self.rec.save(path)
        rows, cols = np.nonzero(map_.blocked)
        self.rec.log(
            "world/obstacles",
            rr.Boxes2D(
                centers=np.stack([cols * cell, -rows * cell], axis=1),
                half_sizes=np.full((rows.size, 2), cell / 2),
                colors=(60, 60, 60),
            ),
            static=True,
        )
        self.cells = map_.cells

    def log_physics(self, t: float, poses, goals, waiting, clearance: float) -> None:
        """Robots ([N, 3] poses), goal vertices [N], ADG-waiting mask [N], min clearance."""
        if t < self.next_log:
            return
        self.next_log = t + self.every
        rr, rec = self.rr, self.rec
        rec.set_time("sim", duration=t)
        xy = poses[:, :2]
        colors = np.where(np.asarray(waiting)[:, None], WAITING_COLOR, ROBOT_COLOR)
        rec.log("world/robots", rr.Points2D(xy, radii=self.radius, colors=colors))
        heading = self.radius * np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], axis=1)
        rec.log("world/headings", rr.Arrows2D(origins=xy, vectors=heading))
        rec.log("world/goals", rr.Points2D(self._xy(goals), radii=0.08, colors=GOAL_COLOR))
        rec.log("metrics/min_clearance_m", rr.Scalars(float(clearance)))
        rec.log("metrics/adg_waiting_robots", rr.Scalars(float(np.count_nonzero(waiting))))

    def log_plan(self, timestep: int, vertices) -> None:
        """The discrete positions at a committed timestep."""
        self.rec.set_time("timestep", sequence=int(timestep))
        self.rec.log("plan/agents", self.rr.Points2D(self._xy(vertices), radii=0.15))

    def close(self) -> None:
        self.rec.flush()

    def _xy(self, vertices) -> np.ndarray:
        rc = self.cells[np.asarray(vertices)]
        return np.stack([rc[:, 1] * self.cell, -rc[:, 0] * self.cell], axis=1).astype(float)
