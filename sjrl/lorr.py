"""League of Robot Runners (LoRR) files: problems in, output files out and back in.

:func:`load_problem` reads a LoRR problem JSON of the 2023 start kit or of the current kit
(v3, "2026 LoRR") with its map, agent and task files; :meth:`Problem.world` builds a World
with its start states and its task assignment (sjrl.tasks: :class:`RevealedTasks` for
2023, :class:`TaskPool` for v3). :func:`write_output` writes a run of the ``rotation`` or
``r2`` model as the kit's output file, which PlanViz opens; :func:`read_output` reads
such a file (of either kit) back as an lmapf-trace/1 document for sjrl.validate and
``sjrl execute``. docs/lorr.md describes the formats, the rules and every choice made here.

``python -m sjrl.lorr make-examples DIR`` writes the example problems of examples/lorr.
"""

from __future__ import annotations

import json
import numbers
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sjrl.errors import MapError, ProblemError
from sjrl.grid import Map
from sjrl.kinematics import get_model
from sjrl.registry import LORR_DURATIONS, LORR_EVENTS, LORR_MODELS, LORR_STRATEGIES
from sjrl.tasks import GoalStream, RevealedTasks, TaskPool, TaskRecord
from sjrl.trace import TRACE_FORMAT
from sjrl.world import World

V2023, V2026 = "2023", "2026"
VERSION_NAMES = {V2023: "2023 LoRR", V2026: "2026 LoRR"}  # the output files' "version"
# Problem keys that only the current kit (v3, and the 2024 kit before it) knows.
V3_KEYS = ("agentCounter", "agentSize", "delayConfig")
DEFAULT_AGENT_COUNTER = 10  # the kit's agentCounter when a problem gives none
DEFAULT_SEGMENT = 1000  # the kit's --outputActionWindow: ticks per path segment
ORIENTATION_LETTERS = "ESWN"  # sjrl's 0..3, as the kit writes starts
ACTION_LETTERS = "FRCW"  # the kit's FW, CR, CCR, W (codes 0..3, sjrl's rotation actions)
FW, CR, CCR, WAIT, NA = 0, 1, 2, 3, 4  # the kit's Action enum
# delayConfig field -> ([disturbance] key, the kind of value the kit reads)
DELAY_KEYS: dict[str, tuple[str, str]] = {
    "seed": ("lorr_seed", "seed"),
    "minDelay": ("lorr_min", "ticks"),
    "maxDelay": ("lorr_max", "ticks"),
    "eventModel": ("lorr_event", "event"),
    "pDelay": ("lorr_p", "probability"),
    "durationModel": ("lorr_duration", "duration"),
    "gaussMeanRatio": ("lorr_mean_ratio", "number"),
    "gaussStdRatio": ("lorr_std_ratio", "number"),
}
_SEGMENT = re.compile(r"\[\(([^)]*)\):\(([^)]*)\)\]")  # PlanViz's segmented-RLE pattern


# Problems --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Header:
    """What the problem JSON itself says (no agent, task or map file read yet)."""

    path: Path
    version: str  # "2023" or "2026" (V2023, V2026)
    map_file: Path
    agent_file: Path
    task_file: Path
    team_size: int
    reveal: float  # numTasksReveal: per agent (2023) or a multiple of teamSize (v3)
    strategy: str | None  # 2023 taskAssignmentStrategy
    agent_counter: int | None  # v3: ticks per action (the kit's default 10 when absent)
    agent_size: float | None  # v3: recorded only; sjrl's grid rules ignore it
    delay: dict[str, Any] | None  # v3 delayConfig, checked as the kit checks it

    def scenario_keys(self) -> dict[str, dict[str, Any]]:
        """The scenario keys the problem sets: ``[robot] ticks_per_action`` from
        agentCounter and the ``[disturbance] lorr_*`` keys from delayConfig (v3 only)."""
        if self.version != V2026:
            return {}
        keys: dict[str, dict[str, Any]] = {"robot": {"ticks_per_action": self.agent_counter}}
        if self.delay is not None:
            keys["disturbance"] = {key: self.delay[name] for name, (key, _) in DELAY_KEYS.items()}
        return keys


def read_header(path: str | Path) -> Header:
    """Read and check a LoRR problem JSON; the files it names are only located.

    The version is the kit's whose keys the file uses: ``taskAssignmentStrategy`` is
    2023's (the 2023 kit requires it), ``agentCounter``, ``agentSize``, ``delayConfig`` or
    a ``version`` of "2024 LoRR" / "2026 LoRR" the current kit's; a file with neither is
    taken as the current kit's (a task file line with several cells says so too).
    """
    path = Path(path)
    data = _read_json(path, "problem")
    if not isinstance(data, dict):
        raise ProblemError(f"{path}: a LoRR problem must be a JSON object")

    def need(key: str, kind: type | tuple[type, ...], what: str) -> Any:
        if key not in data:
            raise ProblemError(f"{path}: missing key {key!r} ({what})")
        value = data[key]
        if isinstance(value, bool) or not isinstance(value, kind):
            raise ProblemError(f"{path}: {key} must be {what}, got {value!r}")
        return value

    files = {}
    for key in ("mapFile", "agentFile", "taskFile"):
        name = need(key, str, "a path relative to the problem file")
        files[key] = path.parent / name
        if not files[key].is_file():
            raise ProblemError(f"{path}: {key} {name!r}: file not found ({files[key]})")
    team = need("teamSize", int, "a positive integer")
    if team <= 0:
        raise ProblemError(f"{path}: teamSize must be a positive integer, got {team}")
    version = _version(path, data)
    reveal = data.get("numTasksReveal", 1)
    if isinstance(reveal, bool) or not isinstance(reveal, numbers.Real) or reveal <= 0:
        raise ProblemError(f"{path}: numTasksReveal must be a positive number, got {reveal!r}")
    strategy = counter = size = delay = None
    if version == V2023:
        if not float(reveal).is_integer():
            raise ProblemError(f"{path}: numTasksReveal of a 2023 problem (tasks revealed per "
                               f"agent) must be an integer, got {reveal}")  # fmt: skip
        strategy = need("taskAssignmentStrategy", str, "roundrobin or greedy")
        if strategy not in LORR_STRATEGIES:
            finite = (
                " (a finite assignment; sjrl's runs are lifelong)" if "fixed" in strategy else ""
            )
            raise ProblemError(f"{path}: taskAssignmentStrategy {strategy!r}{finite}: sjrl runs "
                               f"{' or '.join(LORR_STRATEGIES)}")  # fmt: skip
    else:
        if int(reveal * team) < team:
            raise ProblemError(f"{path}: numTasksReveal {reveal} reveals fewer tasks than "
                               "agents; sjrl needs one for every agent (use >= 1)")  # fmt: skip
        counter = data.get("agentCounter", DEFAULT_AGENT_COUNTER)
        if isinstance(counter, bool) or not isinstance(counter, int) or counter <= 0:
            raise ProblemError(f"{path}: agentCounter must be a positive integer, got {counter!r}")
        size = data.get("agentSize", 1.0)
        if isinstance(size, bool) or not isinstance(size, numbers.Real) or not size > 0:
            raise ProblemError(f"{path}: agentSize must be a positive number, got {size!r}")
        if "delayConfig" in data:
            delay = _delay_config(path, data["delayConfig"])
    return Header(path, version, files["mapFile"], files["agentFile"], files["taskFile"],
                  team, float(reveal), strategy, counter, size, delay)  # fmt: skip


def _version(path: Path, data: dict[str, Any]) -> str:
    v3 = [key for key in V3_KEYS if key in data]
    stated = data.get("version")
    if stated is not None:
        if stated in ("2024 LoRR", VERSION_NAMES[V2026]):
            v3.append(f"version {stated!r}")
        elif stated != VERSION_NAMES[V2023]:
            raise ProblemError(f"{path}: version {stated!r}: expected '2023 LoRR', '2024 LoRR' "
                               "or '2026 LoRR'")  # fmt: skip
    if "taskAssignmentStrategy" in data or stated == VERSION_NAMES[V2023]:
        if v3:
            raise ProblemError(f"{path}: mixes the 2023 kit's taskAssignmentStrategy with the "
                               f"current kit's {v3[0]}; keep the keys of one kit")  # fmt: skip
        return V2023
    return V2026


def _delay_config(path: Path, config: Any) -> dict[str, Any]:
    """delayConfig with every field the kit requires, checked as the kit checks it."""
    if not isinstance(config, dict):
        raise ProblemError(f"{path}: delayConfig must be a JSON object")
    out: dict[str, Any] = {}
    for name, (_, kind) in DELAY_KEYS.items():
        where = f"{path}: delayConfig.{name}"
        if name not in config:
            raise ProblemError(f"{where}: missing (the kit requires every delayConfig field)")
        value = config[name]
        if kind in ("event", "duration"):
            choices = [c for c in (LORR_EVENTS if kind == "event" else LORR_DURATIONS)
                       if c != "none"]  # fmt: skip
            if value not in choices:
                raise ProblemError(f"{where}: must be {' or '.join(choices)}, got {value!r}")
        elif isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ProblemError(f"{where}: must be a number, got {value!r}")
        elif kind in ("seed", "ticks"):
            least = 1 if kind == "ticks" else 0  # the kit: minDelay > 0, an unsigned seed
            if not float(value).is_integer() or value < least:
                raise ProblemError(f"{where}: must be an integer >= {least}, got {value}")
        elif kind == "probability" and not 0 <= value <= 1:
            raise ProblemError(f"{where}: must be in [0, 1], got {value}")
        out[name] = int(value) if kind in ("seed", "ticks") else value
    if out["maxDelay"] < out["minDelay"]:
        raise ProblemError(f"{path}: delayConfig.maxDelay ({out['maxDelay']}) must be >= "
                           f"minDelay ({out['minDelay']})")  # fmt: skip
    return out


@dataclass(frozen=True, eq=False)
class Problem:
    """A LoRR problem: its map, the agent file's start vertices and the task file.

    ``starts`` holds every start of the agent file (vertices); ``tasks`` every line of the
    task file as a tuple of vertices (one per 2023 line, the errands in order for v3).
    Every agent starts facing East, as both kits start them.
    """

    header: Header
    map: Map
    starts: np.ndarray
    tasks: tuple[tuple[int, ...], ...]

    @property
    def version(self) -> str:
        return self.header.version

    @property
    def team_size(self) -> int:
        return self.header.team_size

    def start_states(self, agents: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Start vertices and orientations (all East) of the first ``agents`` agents
        (default teamSize); ProblemError where the agent file has fewer or repeats one."""
        n = self.team_size if agents is None else agents
        where = f"{self.header.path}: agentFile {self.header.agent_file.name}"
        if n > len(self.starts):
            raise ProblemError(f"{where} lists {len(self.starts)} agents, fewer than the "
                               f"{n} asked for (teamSize {self.team_size})")  # fmt: skip
        pos = self.starts[:n]
        values, first, counts = np.unique(pos, return_index=True, return_counts=True)
        if (counts > 1).any():
            v = values[counts > 1][0]
            agents_at = np.flatnonzero(pos == v)[:2]
            r, c = self.map.cells[v]
            raise ProblemError(f"{where}: agents {agents_at[0]} and {agents_at[1]} both start "
                               f"at cell {r * self.map.width + c} ({r}, {c})")  # fmt: skip
        return pos.copy(), np.zeros(n, dtype=np.int64)

    def goal_factory(
        self, agents: int | None = None
    ) -> Callable[[np.random.Generator], GoalStream]:
        """``make(rng)`` for World's ``tasks``: the problem's task assignment for
        ``agents`` agents (default teamSize). Deterministic: the generator is unused."""
        n = self.team_size if agents is None else agents
        h, cells = self.header, self.map.cells

        def make(rng: np.random.Generator) -> GoalStream:
            if h.version == V2023:
                goals = [task[0] for task in self.tasks]
                return RevealedTasks(goals, n, cells, int(h.reveal), h.strategy or "roundrobin")
            return TaskPool(self.tasks, n, cells, h.reveal)

        return make

    def world(self, model: str = "rotation", seed: int = 0, agents: int | None = None) -> World:
        """A World of ``agents`` agents (default teamSize) with the problem's starts and
        tasks."""
        n = self.team_size if agents is None else agents
        return World(self.map, model, n, seed, self.goal_factory(n), self.start_states(n))


def load_problem(path: str | Path, map_: Map | None = None) -> Problem:
    """Read a LoRR problem of either kit with its map, agent and task files.

    ``map_``: the map to use, which must be the problem's (the runner passes the
    scenario's). ProblemError (or MapError for the map file) names the file and line of
    every fault: a missing file, bad JSON, a start or task cell off the map or on an
    obstacle, a teamSize larger than the agent file, two agents on one start.
    """
    header = read_header(path)
    own = Map.from_file(header.map_file)
    if map_ is not None and map_.digest() != own.digest():
        raise ProblemError(f"{header.path}: mapFile {header.map_file} is not the map given "
                           f"({map_.name}, {map_.height}x{map_.width})")  # fmt: skip
    grid = own if map_ is None else map_
    agents = _read_cells(header.agent_file, grid, "agent", one_per_line=True)
    if header.team_size > len(agents):
        raise ProblemError(f"{header.path}: teamSize {header.team_size} is larger than the "
                           f"{len(agents)} agents of {header.agent_file}")  # fmt: skip
    lines = _read_cells(header.task_file, grid, "task", one_per_line=header.version == V2023)
    if len({v for line in lines for v in line}) < 2:
        raise ProblemError(f"{header.task_file}: the tasks need at least two distinct cells")
    problem = Problem(header, grid, np.array([a[0] for a in agents], dtype=np.int64),
                      tuple(lines))  # fmt: skip
    problem.start_states()  # duplicates among the teamSize starts fail here
    return problem


def _read_cells(path: Path, map_: Map, what: str, one_per_line: bool) -> list[tuple[int, ...]]:
    """The kit's agent/task file: a count, then that many lines of comma-separated
    linearised cells (row * width + col); '#' lines and blank lines are skipped."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise ProblemError(f"{path}: cannot read the {what} file ({err})") from None
    rows = [(n, line.strip()) for n, line in enumerate(text.splitlines(), 1)]
    rows = [(n, line) for n, line in rows if line and not line.startswith("#")]
    if not rows:
        raise ProblemError(f"{path}: empty {what} file (expected a count, then one line each)")
    n0, head = rows[0]
    try:
        count = int(head.rstrip(","))
    except ValueError:
        raise ProblemError(f"{path}:{n0}: expected the number of {what}s, got {head!r}") from None
    if count <= 0 or len(rows) - 1 < count:
        raise ProblemError(f"{path}:{n0}: the file says {count} {what}s but lists "
                           f"{len(rows) - 1}")  # fmt: skip
    out = []
    height, width, index = map_.height, map_.width, map_.index
    size = height * width
    for lineno, line in rows[1 : count + 1]:
        try:
            cells = tuple(int(tok) for tok in line.split(",") if tok.strip())
        except ValueError:
            raise ProblemError(f"{path}:{lineno}: expected comma-separated cells, got "
                               f"{line!r}") from None  # fmt: skip
        if not cells or (one_per_line and len(cells) != 1):
            need = "one cell" if one_per_line else "one or more cells"
            raise ProblemError(f"{path}:{lineno}: expected {need}, got {line!r}")
        vertices = []
        for cell in cells:
            if not 0 <= cell < size:
                raise ProblemError(f"{path}:{lineno}: {what} cell {cell} is off the "
                                   f"{height}x{width} map")  # fmt: skip
            r, c = divmod(cell, width)
            v = int(index[r, c])
            if v < 0:
                raise ProblemError(f"{path}:{lineno}: {what} cell {cell} ({r}, {c}) is blocked "
                                   "(an obstacle, or cut off from the map's largest free "
                                   "region)")  # fmt: skip
            vertices.append(v)
        out.append(tuple(vertices))
    return out


def _read_json(path: Path, what: str) -> Any:
    try:
        raw = path.read_text()
    except FileNotFoundError:
        raise ProblemError(f"LoRR {what} file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ProblemError(f"{path}: cannot read the LoRR {what} file ({err})") from None
    try:
        return json.loads(raw)
    except json.JSONDecodeError as err:
        raise ProblemError(f"{path}: not valid JSON ({err.msg} at line {err.lineno}, column "
                           f"{err.colno})") from None  # fmt: skip


# Output files ----------------------------------------------------------------------------
def task_records(world: World) -> list[TaskRecord]:
    """The world's tasks as LoRR tasks: a LoRR stream's own bookkeeping, or else (uniform
    goals, a task file) one single-errand task per goal of ``world.task_log``."""
    stream = world.goal_stream
    if isinstance(stream, RevealedTasks | TaskPool):
        return stream.records(world.task_log)
    return [TaskRecord(k, (goal,), t, agent, t, t, [done])
            for k, (agent, goal, t, done) in enumerate(world.task_log)]  # fmt: skip


def output_document(
    world: World,
    problem: Problem | None = None,
    *,
    planner_times: Sequence[float] = (),
    delay_intervals: Sequence[Sequence[Sequence[int]]] | None = None,
    version: str | None = None,
    ticks_per_action: int = 1,
    segment: int = DEFAULT_SEGMENT,
) -> dict[str, Any]:
    """The LoRR output document of a run; the arguments are :func:`write_output`'s."""
    if world.model.name not in LORR_MODELS:
        raise ValueError(
            f"a LoRR output file holds MAPF_T plans (with rotations): model "
            f"{world.model.name} cannot be written; run {' or '.join(LORR_MODELS)}"
        )
    if version is None:
        version = default_version(problem, delay_intervals)
    if version not in VERSION_NAMES:
        raise ValueError(f"unknown LoRR version {version!r}: {' or '.join(VERSION_NAMES)}")
    if version == V2023 and (ticks_per_action != 1 or delay_intervals is not None):
        raise ValueError("2023 LoRR output has one action per timestep and no delays")
    if ticks_per_action < 1 or segment < 1:
        raise ValueError("ticks_per_action and segment must be positive")
    pos, ori = world.history
    cells = world.map.cells
    letters = _actions(pos, ori)  # [T, N] codes 0..3
    records = task_records(world)
    k, n, steps = ticks_per_action, world.num_agents, world.t
    start = [[int(r), int(c), ORIENTATION_LETTERS[o]]
             for (r, c), o in zip(cells[pos[0]], ori[0], strict=True)]  # fmt: skip
    head: dict[str, Any] = {"actionModel": "MAPF_T", "version": VERSION_NAMES[version]}
    if version == V2023:
        paths = [",".join(ACTION_LETTERS[a] for a in letters[:, i]) for i in range(n)]
        tasks, events, finished = _tasks_2023(records, cells, n)
        return {**head, "AllValid": "Yes", "teamSize": n, "start": start,
                "numTaskFinished": finished, "sumOfCost": n * steps, "makespan": steps,
                "actualPaths": paths, "plannerPaths": paths,
                "plannerTimes": [float(s) for s in planner_times], "errors": [],
                "events": events, "tasks": tasks}  # fmt: skip
    paths = [_segmented(letters[:, i], pos[:, i], ori[:, i], cells, k, segment) for i in range(n)]
    events = sorted(
        ([done * k, r.agent, r.id, e + 1] for r in records for e, done in enumerate(r.done)
         if done >= 0),
        key=lambda ev: (ev[0], ev[1]),
    )  # fmt: skip
    schedule = [[] for _ in range(n)]
    for r in sorted((r for r in records if r.agent >= 0), key=lambda r: (r.started, r.id)):
        schedule[r.agent].append(f"{r.started * k}:{r.id}")
    schedules = [",".join(s) for s in schedule]
    doc = {**head, "teamSize": n,
           "numTaskFinished": sum(r.finished >= 0 for r in records),
           "sumOfCost": n * steps * k, "makespan": steps * k,
           "numPlannerErrors": 0, "numScheduleErrors": 0, "numEntryTimeouts": 0,
           "agentMaxCounter": k, "outputSegmentSize": segment}  # fmt: skip
    if delay_intervals is not None:
        if len(delay_intervals) != n:
            raise ValueError(f"delay_intervals has {len(delay_intervals)} robots, not {n}")
        doc["delayIntervals"] = [[[int(a), int(b)] for a, b in robot] for robot in delay_intervals]
    doc.update({
        "start": start, "actualPaths": paths, "events": events,
        "tasks": [[r.id, r.release * k, [int(x) for v in r.errands for x in cells[v]]]
                  for r in records],
        "plannerPaths": paths, "plannerTimes": [float(s) for s in planner_times],
        "errors": [], "actualSchedule": schedules, "plannerSchedule": schedules,
        "scheduleErrors": [],
    })  # fmt: skip
    return doc


def default_version(problem: Problem | None, delay_intervals: Any = None) -> str:
    """The version :func:`write_output` writes by default: the problem's, or "2026"
    without a problem or with delays (a 2023 file has no ticks and no delays)."""
    if problem is None or delay_intervals is not None:
        return V2026
    return problem.version


def write_output(
    world: World,
    problem: Problem | None,
    path: str | Path,
    *,
    planner_times: Sequence[float] = (),
    delay_intervals: Sequence[Sequence[Sequence[int]]] | None = None,
    version: str | None = None,
    ticks_per_action: int = 1,
    segment: int = DEFAULT_SEGMENT,
) -> Path:
    """Write a run of the ``rotation`` or ``r2`` model as a LoRR output file (docs/lorr.md).

    ``planner_times``: seconds per planning call. ``delay_intervals``: per robot
    ``[[start_tick, end_tick], ...]``, written as ``delayIntervals``. ``version``: "2023"
    or "2026" (default :func:`default_version`). ``ticks_per_action``: ticks per timestep
    in a 2026 file, its ``agentMaxCounter``. ``segment``: ticks per path segment (the
    kit's default 1000). The planned and the executed paths of a grid run are the same;
    ``errors`` is empty, sjrl's moves being legal. Returns the path.
    """
    document = output_document(world, problem, planner_times=planner_times,
                               delay_intervals=delay_intervals, version=version,
                               ticks_per_action=ticks_per_action, segment=segment)  # fmt: skip
    return write_document(document, path)


def write_document(document: dict[str, Any], path: str | Path) -> Path:
    """Write a LoRR output document as one line of JSON, as the kit does; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(document, separators=(",", ":")) + "\n")
    return path


def _actions(pos: np.ndarray, ori: np.ndarray) -> np.ndarray:
    """The rotation action of every agent at every step: [T, N] codes FW CR CCR W."""
    turn = (ori[1:] - ori[:-1]) % 4
    codes = np.full(turn.shape, WAIT, dtype=np.int64)
    codes[turn == 1] = CR
    codes[turn == 3] = CCR
    codes[pos[1:] != pos[:-1]] = FW
    return codes


def _segmented(codes, pos, ori, cells, k: int, segment: int) -> str:
    """One agent's path in the kit's segmented run-length form, ``k`` ticks per action:
    ``[(tick,row,col,ori,counter):(F 10,W 20)]...``, a segment every ``segment`` ticks
    with the agent's state at its first tick (an action in progress: its counter)."""
    ticks = len(codes) * k
    out = []
    for s in range(0, ticks, segment):
        t, into = divmod(s, k)
        r, c = cells[pos[t]]
        counter = into if codes[t] != WAIT else 0
        runs: list[list[Any]] = []
        tick = s
        while tick < min(s + segment, ticks):
            t, into = divmod(tick, k)
            # The rest of this action, then whole actions alike, up to the segment's end.
            end = (t + 1) * k
            while end < ticks and codes[end // k] == codes[t]:
                end += k
            end = min(end, s + segment, ticks)
            letter = ACTION_LETTERS[codes[t]]
            if runs and runs[-1][0] == letter:
                runs[-1][1] += end - tick
            else:
                runs.append([letter, end - tick])
            tick = end
        actions = ",".join(f"{a} {d}" for a, d in runs)
        out.append(f"[({s},{r},{c},{ori[s // k]},{counter}):({actions})]")
    return "".join(out)


def _tasks_2023(records: list[TaskRecord], cells: np.ndarray, n: int):
    """2023 tasks ``[id, row, col]`` (one per errand that reached its agent, renumbered)
    and per-agent events ``[task_id, timestep, "assigned"|"finished"]``."""
    tasks, events, finished = [], [[] for _ in range(n)], 0
    for r in records:
        if r.agent < 0:
            continue
        for e, vertex in enumerate(r.errands):
            given = r.assigned if e == 0 else r.done[e - 1]
            if given < 0:
                break
            tid = len(tasks)
            tasks.append([tid, *(int(x) for x in cells[vertex])])
            events[r.agent].append([tid, given, "assigned"])
            if r.done[e] >= 0:
                events[r.agent].append([tid, r.done[e], "finished"])
                finished += 1
    for agent_events in events:
        agent_events.sort(key=lambda ev: ev[1])
    return tasks, events, finished


# Reading output files --------------------------------------------------------------------
def read_output(path: str | Path, map_: Map, model: str = "rotation") -> dict[str, Any]:
    """A LoRR output file (either kit) as an lmapf-trace/1 document on ``map_``.

    States are rebuilt from ``start`` and ``actualPaths`` by the kit's own action rules
    (an action lasts ``agentMaxCounter`` ticks; a wait pauses one in progress). When every
    action starts and ends on a multiple of ``agentMaxCounter`` ticks (sjrl's files, and
    kit runs without delays or timeouts), a trace timestep is one action; otherwise it is
    one tick. Tasks are rebuilt from ``events`` (and ``tasks``, ``actualSchedule``) as the
    goals each agent reached in turn, the next one open. ``model`` is ``rotation`` (LoRR's
    rules: no vertex conflicts, no swaps) or ``r2``. ProblemError for a bad file.
    """
    path = Path(path)
    if model not in LORR_MODELS:
        raise ProblemError(f"{path}: a LoRR plan has rotations: read it under "
                           f"{' or '.join(LORR_MODELS)}, not {model}")  # fmt: skip
    data = _read_json(path, "output")
    if not isinstance(data, dict) or data.get("actionModel") != "MAPF_T":
        found = data.get("actionModel") if isinstance(data, dict) else None
        raise ProblemError(f"{path}: not a LoRR output file of rotation plans (actionModel "
                           f"{found!r}, expected 'MAPF_T')")  # fmt: skip
    try:
        return _read_output(path, data, map_, model)
    except (KeyError, TypeError, IndexError, ValueError) as err:
        if isinstance(err, ProblemError):
            raise
        what = f"missing key {err}" if isinstance(err, KeyError) else f"{type(err).__name__}: {err}"
        raise ProblemError(f"{path}: malformed LoRR output file ({what})") from None


def _read_output(path: Path, data: dict[str, Any], map_: Map, model: str) -> dict[str, Any]:
    n = data["teamSize"]
    if isinstance(n, bool) or not isinstance(n, int) or n <= 0 or len(data["start"]) < n:
        raise ProblemError(f"{path}: teamSize {n!r} and {len(data['start'])} starts do not fit")
    v = np.zeros(n, dtype=np.int64)
    o = np.zeros(n, dtype=np.int64)
    for i, (r, c, letter) in enumerate(data["start"][:n]):
        try:
            v[i] = map_.vertex(int(r), int(c))
        except MapError:
            raise ProblemError(f"{path}: start of agent {i} ({r}, {c}) is not a free cell of "
                               f"{map_.name}; is this the file's map?") from None  # fmt: skip
        if letter not in ORIENTATION_LETTERS:
            raise ProblemError(f"{path}: start of agent {i}: orientation {letter!r} is not "
                               "E, S, W or N")  # fmt: skip
        o[i] = ORIENTATION_LETTERS.index(letter)
    paths = data["actualPaths"]
    if len(paths) < n:
        raise ProblemError(f"{path}: actualPaths has {len(paths)} paths for {n} agents")
    segmented = any(isinstance(p, str) and p.lstrip().startswith("[(") for p in paths[:n])
    k = int(data.get("agentMaxCounter", DEFAULT_AGENT_COUNTER if segmented else 1))
    if k < 1:
        raise ProblemError(f"{path}: agentMaxCounter must be positive, got {k}")
    codes = [_decode(path, i, p, segmented) for i, p in enumerate(paths[:n])]
    ticks = len(codes[0])
    for i, c in enumerate(codes):
        if len(c) != ticks:
            raise ProblemError(f"{path}: actualPaths[{i}] lasts {len(c)} ticks, "
                               f"actualPaths[0] {ticks}")  # fmt: skip
    pos, ori, aligned = _replay(path, map_, np.stack(codes, axis=1), v, o, k)
    scale = k if aligned else 1
    if aligned:
        pos, ori = pos[::k], ori[::k]
    goals = _goals(data, n, scale, map_, pos)
    steps = pos.shape[0] - 1
    states = np.concatenate([map_.cells[pos], ori[..., None]], axis=2).tolist()
    finished = sum(g["finished"] is not None for g in goals)
    return {"format": TRACE_FORMAT, "model": get_model(model).name,
            "map": {"name": map_.name, "height": map_.height, "width": map_.width,
                    "grid": map_.grid_lines()},
            "num_agents": n, "steps": steps, "states": states, "tasks": goals,
            "throughput": finished / steps if steps else 0.0}  # fmt: skip


def _decode(path: Path, agent: int, text: Any, segmented: bool) -> np.ndarray:
    """One path string as action codes per tick (T, the kit's timeout mark, is NA)."""
    where = f"{path}: actualPaths[{agent}]"
    if not isinstance(text, str):
        raise ProblemError(f"{where} must be a string")
    code = {"F": FW, "R": CR, "C": CCR, "W": WAIT, "T": NA}
    runs: list[tuple[int, int]] = []
    if not segmented:
        for token in (t.strip() for t in text.split(",")):
            if token:
                if token not in code:
                    raise ProblemError(f"{where}: unknown action {token!r}")
                runs.append((code[token], 1))
    else:
        cursor = tick = 0
        for match in _SEGMENT.finditer(text):
            state = match.group(1).split(",")
            if text[cursor : match.start()].strip() or len(state) != 5:
                raise ProblemError(f"{where}: malformed segment at character {match.start()}")
            if int(state[0]) != tick:
                raise ProblemError(f"{where}: a segment starts at tick {state[0]}, expected {tick}")
            for token in (t.strip() for t in match.group(2).split(",")):
                if not token:
                    continue
                parts = token.split()
                if len(parts) != 2 or parts[0] not in code or not parts[1].isdigit():
                    raise ProblemError(f"{where}: bad run {token!r} (expected 'ACTION TICKS')")
                runs.append((code[parts[0]], int(parts[1])))
                tick += int(parts[1])
            cursor = match.end()
        if text[cursor:].strip():
            raise ProblemError(f"{where}: malformed text after the last segment")
    if not runs:
        return np.zeros(0, dtype=np.int64)
    kinds, lengths = zip(*runs, strict=True)
    return np.repeat(np.array(kinds, dtype=np.int64), np.array(lengths, dtype=np.int64))


def _replay(path: Path, map_: Map, codes: np.ndarray, v: np.ndarray, o: np.ndarray, k: int):
    """Vertices and orientations at every tick [ticks+1, N] by the kit's result_state
    (ActionModelWithRotate): an action ticks a counter and takes effect when it reaches
    ``k``; once started only a wait pauses it. Also whether every action was aligned to
    multiples of ``k`` ticks."""
    ticks, n = codes.shape
    pos, ori = [v.copy()], [o.copy()]
    count = np.zeros(n, dtype=np.int64)
    doing = np.full(n, NA, dtype=np.int64)  # the action in progress
    aligned = ticks % k == 0
    agents = np.arange(n)
    for tick in range(ticks):
        if tick % k == 0 and count.any():
            aligned = False
        a = codes[tick]
        busy = (count > 0) & (doing != NA)
        act = np.where(busy, doing, a)
        acting = ((act == FW) | (act == CR) | (act == CCR)) & ~(busy & (a == WAIT))
        count = np.where(acting, count + 1, count)
        done = acting & (count >= k)
        count[done] = 0
        doing = np.where(acting & ~done, act, np.where(busy, doing, NA))
        v, o = v.copy(), o.copy()
        forward = done & (act == FW)
        ahead = map_.nbr[v[forward], o[forward]]
        if (ahead < 0).any():
            i = agents[forward][np.flatnonzero(ahead < 0)[0]]
            r, c = map_.cells[v[i]]
            raise ProblemError(f"{path}: agent {i} moves forward from ({r}, {c}) facing "
                               f"{ORIENTATION_LETTERS[o[i]]} into a blocked cell at tick "
                               f"{tick}")  # fmt: skip
        v[forward] = ahead
        o[done & (act == CR)] = (o[done & (act == CR)] + 1) % 4
        o[done & (act == CCR)] = (o[done & (act == CCR)] + 3) % 4
        if done.any() and (tick + 1) % k:
            aligned = False
        pos.append(v)
        ori.append(o)
    return np.stack(pos), np.stack(ori), aligned and not count.any()


def _goals(
    data: dict[str, Any], n: int, scale: int, map_: Map, pos: np.ndarray
) -> list[dict[str, Any]]:
    """The trace's tasks: per agent the errands it finished in turn (each given when the
    one before was finished), then its open one, ordered as World.task_log orders them."""
    finished: list[list[tuple[int, tuple[int, int]]]] = [[] for _ in range(n)]
    open_goal: list[tuple[int, int] | None] = [None] * n
    events = data.get("events", [])
    if (
        events
        and isinstance(events[0], list)
        and len(events[0]) == 4
        and not any(isinstance(x, str) for x in events[0])
    ):
        errands = {int(t[0]): [tuple(t[2][j : j + 2]) for j in range(0, len(t[2]), 2)]
                   for t in data.get("tasks", [])}  # fmt: skip
        done_count: dict[int, int] = {}
        last_task = [-1] * n
        for t, agent, tid, seq in sorted(events, key=lambda e: (e[0], e[1])):
            finished[agent].append((t, errands[tid][seq - 1]))
            done_count[tid] = max(done_count.get(tid, 0), seq)
            last_task[agent] = tid
        schedule = data.get("actualSchedule")
        for agent in range(n):
            tid = last_task[agent]
            if schedule is not None and agent < len(schedule) and schedule[agent]:
                tid = int(schedule[agent].split(",")[-1].split(":")[1])
            if tid >= 0 and done_count.get(tid, 0) < len(errands[tid]):
                open_goal[agent] = errands[tid][done_count.get(tid, 0)]
    else:  # the 2023 kit: per agent [task_id, timestep, "assigned" | "finished"]
        where = {int(t[0]): (t[1], t[2]) for t in data.get("tasks", [])}
        for agent, agent_events in enumerate(events[:n]):
            assigned = {tid: t for tid, t, kind in agent_events if kind == "assigned"}
            done = {tid: t for tid, t, kind in agent_events if kind == "finished"}
            finished[agent] = sorted((t, where[tid]) for tid, t in done.items())
            waiting = sorted((t, tid) for tid, t in assigned.items() if tid not in done)
            if waiting:
                open_goal[agent] = where[waiting[0][1]]
    goals = []
    for agent in range(n):
        t_free = 0
        for t, cell in sorted(finished[agent], key=lambda item: item[0]):
            t //= scale
            # No goal of the world: an errand done on the spot (sjrl's files), or one the
            # kit gave on the agent's own cell and counted one timestep later.
            here = pos[t_free, agent] == map_.vertex(*cell)
            if t > t_free and not (here and t == t_free + 1):
                goals.append(_goal(agent, cell, t_free, t))
                t_free = t
        if open_goal[agent] is not None:
            map_.vertex(*open_goal[agent])  # MapError (a ValueError) for a goal off the map
            goals.append(_goal(agent, open_goal[agent], t_free, None))
    goals.sort(key=lambda g: (g["assigned"], g["agent"]))
    return goals


def _goal(agent: int, cell, assigned: int, finished: int | None) -> dict[str, Any]:
    return {"agent": agent, "goal": [int(cell[0]), int(cell[1])], "assigned": assigned,
            "finished": finished}  # fmt: skip


# Example problems -----------------------------------------------------------------------
def make_problem(
    out: str | Path,
    map_file: str | Path,
    agents: int,
    tasks: int,
    version: str = V2026,
    seed: int = 0,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write a problem JSON ``out`` with its ``.agents`` and ``.tasks`` files beside it.

    Starts are distinct free cells drawn uniformly (seeded). Tasks use the map's ``S``
    (service) and ``E`` (emitter) cells where it has both: a v3 task goes to an S cell,
    then an E cell; 2023 tasks alternate between the two. Without them tasks are uniform
    free cells. ``extra`` adds keys to the JSON (agentCounter, delayConfig, ...).
    """
    out, map_file = Path(out), Path(map_file)
    map_ = Map.from_file(map_file)
    rng = np.random.default_rng(seed)
    flat = map_.cells[:, 0] * map_.width + map_.cells[:, 1]
    starts = flat[rng.choice(map_.num_vertices, size=agents, replace=False)]
    kinds = [map_.stations, map_.endpoints] if map_.stations.size and map_.endpoints.size else []
    if not kinds:
        kinds = [np.arange(map_.num_vertices)] * 2
    draw = [flat[rng.choice(kind, size=tasks)] for kind in kinds]
    if version == V2026:
        lines = [f"{a},{b}" for a, b in zip(*draw, strict=True)]
    else:
        lines = [str(draw[j % 2][j]) for j in range(tasks)]
    stem = out.with_suffix("")
    agent_file, task_file = stem.with_suffix(".agents"), stem.with_suffix(".tasks")
    agent_file.write_text("\n".join(map(str, [agents, *starts])) + "\n")
    task_file.write_text("\n".join([str(tasks), *lines]) + "\n")
    rel = Path(_relative(map_file, out.parent))
    problem = {"mapFile": str(rel), "agentFile": agent_file.name, "teamSize": agents,
               "taskFile": task_file.name, "numTasksReveal": 1}  # fmt: skip
    if version == V2023:
        problem["taskAssignmentStrategy"] = "roundrobin"
    problem.update(extra or {})
    out.write_text(json.dumps(problem, indent=4) + "\n")
    return out


def _relative(target: Path, base: Path) -> str:
    import os

    return os.path.relpath(target.resolve(), base.resolve())


def make_examples(folder: str | Path) -> list[Path]:
    """The problems of examples/lorr: a small 2023 and a small v3 problem on
    warehouse_small, and a v3 problem with 10,000 agents on warehouse_large with LoRR
    delays (Bernoulli pDelay 0.001, 1..10 ticks). The maps are referenced in sjrl/maps."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    maps = Path(__file__).resolve().parent / "maps"
    delays = {"seed": 0, "minDelay": 1, "maxDelay": 10, "eventModel": "bernoulli",
              "pDelay": 0.001, "durationModel": "uniform", "gaussMeanRatio": 0.5,
              "gaussStdRatio": 0.0}  # fmt: skip
    v3 = {"version": VERSION_NAMES[V2026], "agentCounter": 10, "agentSize": 1.0}
    small_delays = {**delays, "pDelay": 0.01, "maxDelay": 4}
    return [
        make_problem(folder / "warehouse_small_2023.json", maps / "warehouse_small.map", 32,
                     200, V2023, seed=1),
        make_problem(folder / "warehouse_small_v3.json", maps / "warehouse_small.map", 32,
                     200, V2026, seed=2, extra={**v3, "delayConfig": small_delays}),
        make_problem(folder / "warehouse_large_10000.json", maps / "warehouse_large.map",
                     10000, 10000, V2026, seed=3, extra={**v3, "delayConfig": delays}),
    ]  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sjrl.lorr make-examples [DIR]`` (default examples/lorr)."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m sjrl.lorr", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    make = sub.add_parser("make-examples", help="write the example problems of examples/lorr")
    make.add_argument("folder", nargs="?", default="examples/lorr")
    args = parser.parse_args(argv)
    for path in make_examples(args.folder):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
