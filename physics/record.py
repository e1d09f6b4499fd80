"""Rerun recordings of a physical run, written to a .rrd file without a viewer.

Two timelines: ``sim`` (simulated seconds) carries the robots' poses and headings, their
goals, which robots wait on ADG dependencies, and the minimum clearance; ``timestep``
carries the discrete plan as the planner commits it. The map is logged once, as static
boxes. Coordinates are the physical frame of docs/architecture.md section 2 (x = col * cell,
y = -row * cell), so the picture is the map seen from above.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sjrl.grid import Map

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
