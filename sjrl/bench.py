"""``sjrl bench``: the project's own timings and throughput tables (see BENCHMARKS.md).

Suites, each printing a table and optionally adding to one JSON file:

- ``speed``: heuristic tables for warehouse_small, then causal_pibt (r2) and pibt
  (standard, rotation) at 256 agents for 512 steps on warehouse_small, and on
  random-32-32-20 for comparison with other implementations;
- ``large``: causal_pibt (r2) on warehouse_large and sortation_large at
  ``--large-agents`` (1,000 and 10,000) agents for ``--large-steps`` (1,000) timesteps
  with on-demand tables, each case in a process of its own (with ``--ray``, a Ray task
  in a fresh worker): planner time per timestep, the first timestep (every agent's first
  table), heuristic seconds and peak memory;
- ``throughput``: mean and std over seeds of every planner/model pair with uniform and
  expert guidance on warehouse_small and sortation_small;
- ``steady``: ``--steady-pairs`` (default every pair of the throughput table; learned
  planners too, each map with its checkpoint from ``--steady-checkpoints``) on the six
  paper maps at ``--agents`` for ``--steady-steps`` (10,000) timesteps over
  ``--steady-seeds`` seeds, with the online guidance and restarts of the ``--steady-*``
  options: first-512 mean, steady state, decay, late/early (the last fifth's throughput
  over the second and third tenths', mean and smallest over seeds), verdicts and
  planner time (does the throughput hold?);
- ``learning``: agent-policy inference per timestep at ``--agents`` on warehouse_small
  (observations and network, one thread), and the training rollout speed and PPO update
  time of ``sjrl train`` on the small training warehouse (32 agents x 64 steps);
- ``headroom``: NORL against the one-step lookahead oracle of :mod:`sjrl.headroom` on
  ``--headroom-map`` (default the small training warehouse) at ``--headroom-agents``
  agents, both under ``--headroom-guidance`` (default uniform; a checkpoint's graph, e.g.
  SERL's, asks what an agent policy could add on top of it): how much any agent policy
  could gain there (paired over ``--seeds`` seeds; minutes);
- ``physics``: physical execution of 256 robots on the generated warehouse (the
  warehouse_small layout): real-time factor of both fidelities, merged forward moves on
  and off (smart preset), and r2 + causal_pibt against standard + pibt under ADG
  dispatch at delay levels 0%, 10% and 30% (``--physics-steps`` timesteps; minutes).
  Each row also gives the raw MuJoCo rate of the same fleet (map, robots, fidelity and
  physics step; measured just before and after the run) and the pipeline's share of it;
- ``memory``: resident memory over a long run of ``--agents`` agents for
  ``--memory-steps`` (10,000) timesteps, grid (warehouse_small, r2 + causal_pibt) and
  physical (the physics suite's planar r2 case, its pose log streamed to a temporary
  file), each in a process of its own: VmRSS after timesteps 1,000, 2,000, 5,000 and the
  last, and the last against 1,000 (issue 17 asks for at most +10%; an hour or more).

Maps are the benchmark maps that ship with sjrl (``sjrl/maps``), or those of ``--maps
DIR``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import resource
import time
from pathlib import Path

import numpy as np

from sjrl import grid
from sjrl.episode import Episode
from sjrl.errors import GuidanceError, UsageError
from sjrl.evaluate import checkpoints_for
from sjrl.guidance import HeuristicTable, resolve
from sjrl.kinematics import get_model
from sjrl.planners.online import MEMORY, OnlineGuidance
from sjrl.pool import Backend, in_fresh_process, map_units
from sjrl.registry import LEARNED_PLANNERS, PLANNERS
from sjrl.runner import resolve_guidance
from sjrl.timecourse import DEFAULT_WINDOW, late_over_early, time_course, world_record

TRAIN_MAP = "warehouse:rows=2,cols=4"  # scenarios/train_small_warehouse.toml's map
# (planner, model) pairs of the throughput table, in the order of the issue.
PAIRS = (
    ("causal_pibt", "r2"),
    ("nvcs", "r2"),
    ("nacs", "r2"),
    ("causal_pibt", "robust"),
    ("pibt", "standard"),
    ("pibt", "rotation"),
)


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--suite",
        choices=list(SUITES),
        action="append",
        help="suite to run (repeatable; default: speed and large)",
    )
    parser.add_argument("--agents", type=int, default=256, help="agents on the small maps")
    parser.add_argument("--steps", type=int, default=512, help="timesteps per run")
    parser.add_argument("--seeds", type=int, default=8, help="seeds in the throughput suite")
    parser.add_argument(
        "--steady-steps", type=_positive_int, default=10_000, help="timesteps per steady run"
    )
    parser.add_argument(
        "--steady-seeds", type=_positive_int, default=4, help="seeds in the steady suite"
    )
    parser.add_argument(
        "--steady-first-seed", type=int, default=0, metavar="S",
        help="the steady suite's first seed (seeds S..S+steady-seeds-1; default 0): report "
        "options on seeds that no screen used",
    )  # fmt: skip
    parser.add_argument(
        "--steady-online", type=int, default=0, metavar="PERIOD",
        help="run the steady suite with online guidance from waits of this period "
        "(default 0: off)",
    )  # fmt: skip
    parser.add_argument(
        "--steady-flow", type=int, default=0, metavar="PERIOD",
        help="run the steady suite with online guidance from planned contraflow of this "
        "period (default 0: off)",
    )  # fmt: skip
    parser.add_argument(
        "--steady-memory", type=float, default=MEMORY, metavar="M",
        help=f"the share of the last congestion estimate its online guidance keeps at an "
        f"update (default {MEMORY})",
    )  # fmt: skip
    parser.add_argument(
        "--steady-restart", type=int, default=0, metavar="K",
        help="run the steady suite with random restarts after K stuck timesteps (default 0)",
    )  # fmt: skip
    parser.add_argument(
        "--steady-pairs", nargs="+", metavar="MODEL:PLANNER",
        help="model and planner pairs of the steady suite (default: every pair of the "
        "throughput suite); a learned planner (e.g. r2:serl) runs on each map with that map's "
        "checkpoint in --steady-checkpoints, and maps without one are skipped",
    )  # fmt: skip
    parser.add_argument(
        "--steady-checkpoints", type=Path, default=Path("models/policies"), metavar="DIR",
        help="where the steady suite's learned planners find their checkpoints, by map "
        "content and model (default: models/policies)",
    )  # fmt: skip
    parser.add_argument(
        "--steady-maps", nargs="+", default=list(PAPER_MAPS), metavar="MAP",
        help="maps of the steady suite: names, files or generators (default: the paper's six)",
    )  # fmt: skip
    parser.add_argument("--large-agents", type=_positive_int, nargs="+", default=[1000, 10_000],
                        help="agent counts on the large maps")  # fmt: skip
    parser.add_argument("--large-steps", type=_positive_int, default=1000,
                        help="timesteps on the large maps")  # fmt: skip
    parser.add_argument(
        "--ray", nargs="?", const="", metavar="ADDRESS",
        help="run each case of --suite large as a Ray task in a fresh worker (needs pip "
        "install 'sjrl[ray]'): on the cluster at ADDRESS (auto, HOST:6379) or $RAY_ADDRESS, "
        "else on a local Ray instance of one CPU, one case at a time",
    )  # fmt: skip
    parser.add_argument(
        "--maps",
        type=Path,
        default=None,
        help="folder of benchmark .map files (default: the maps that ship in sjrl/maps)",
    )
    parser.add_argument(
        "--cpu",
        type=int,
        default=0,
        help="pin the process to this CPU core (-1: do not pin); timings are per core",
    )
    parser.add_argument(
        "--policy-steps", type=int, default=32, help="timed timesteps of policy inference"
    )
    parser.add_argument(
        "--headroom-map", default=TRAIN_MAP,
        help="benchmark map name or generator of the headroom suite (default: the training map)",
    )  # fmt: skip
    parser.add_argument(
        "--headroom-agents", type=_positive_int, nargs="+", default=[32, 96],
        help="agent counts of the headroom suite",
    )  # fmt: skip
    parser.add_argument(
        "--headroom-steps", type=_positive_int, default=128, help="timesteps per headroom episode"
    )
    parser.add_argument(
        "--headroom-guidance", default="uniform",
        help="guidance graph of the headroom suite: uniform, expert, a .npy file or a "
        "checkpoint (its graph, e.g. models/policies/small_warehouse-serl)",
    )  # fmt: skip
    parser.add_argument(
        "--horizon", type=_positive_int, default=16, help="lookahead timesteps of the oracle"
    )
    parser.add_argument(
        "--per-step", type=_positive_int, default=2,
        help="FREE agents the oracle tries alternatives for each timestep",
    )  # fmt: skip
    parser.add_argument(
        "--draws", type=_positive_int, default=2,
        help="independent futures under which an alternative must gain to be taken",
    )  # fmt: skip
    parser.add_argument(
        "--physics-steps", type=int, default=512, help="planned timesteps in the physics suite"
    )
    parser.add_argument(
        "--wheels-steps", type=int, default=16, help="planned timesteps of the wheels fidelity"
    )
    parser.add_argument(
        "--memory-steps", type=_positive_int, default=10_000,
        help="timesteps of the memory suite's runs",
    )  # fmt: skip
    parser.add_argument("--json", type=Path, default=None, help="write all figures as JSON")


def find_map(name: str, maps_dir: Path | None) -> grid.Map:
    """The benchmark map ``name``: from ``--maps DIR`` when given, else the shipped one;
    any other name is a generator spec (e.g. the training warehouse's)."""
    if maps_dir is not None:
        path = maps_dir / f"{name}.map"
        if not path.is_file():
            raise UsageError(f"--maps {maps_dir}: no {name}.map there")
        return grid.Map.from_file(path)
    return grid.load_map(name)


def timed_run(map_, model, planner_name, agents, steps, seed=0, guidance="uniform", table=None,
              window=DEFAULT_WINDOW, online=None, restart_after=0, policy=None,
              w=None):  # fmt: skip
    """Run one episode (with ``online`` guidance, random restarts after ``restart_after``
    timesteps and a learned planner's agent ``policy``, if given); ``guidance`` names a
    graph as ``[planner] guidance`` does (a checkpoint's too), ``w`` is that graph if the
    caller has read it already. Planner and world-step times are measured separately, and
    the time course (sjrl.timecourse) is read with ``window``."""
    if w is None:
        w = resolve_guidance(guidance, map_, model)
    if table is None:
        table = HeuristicTable(map_, w, rotations=get_model(model).rotates)
    episode = Episode.start(map_, model, agents, seed, planner_name, table, w, policy,
                            online=online, restart_after=restart_after,
                            keep_history=False)  # fmt: skip
    episode.run(steps)
    plan_s, step_s = np.array(episode.plan_s), np.array(episode.world_s)
    goals, moved, last_goal_t = world_record(episode.world)
    course = time_course(goals, moved, last_goal_t, window)
    return {
        "map": map_.name,
        "model": model,
        "planner": planner_name,
        "guidance": str(guidance),
        "agents": agents,
        "steps": steps,
        "seed": seed,
        "throughput": episode.throughput,
        # The first step computes every agent's first table where tables are on demand.
        "planner_ms_first_step": 1e3 * plan_s[0],
        "planner_ms_per_step": 1e3 * plan_s[1:].mean(),
        "planner_ms_p95": 1e3 * float(np.percentile(plan_s[1:], 95)),
        "world_ms_per_step": 1e3 * step_s.mean(),
        "heuristic_s": table.build_seconds,
        "first_512": float(goals[:512].mean()),
        "late_over_early": late_over_early(goals),
        **course.figures(),
    }


def warm_up(map_) -> None:
    """Compile the numba kernels once so that no timing includes compilation."""
    for planner, model in PAIRS:
        timed_run(map_, model, planner, 8, 2)


def speed_suite(args) -> list[dict]:
    rows = []
    small = find_map("warehouse_small", args.maps)
    for rotations in (True, False):
        for guidance in ("uniform", "expert"):
            w = resolve(guidance, small)
            table = HeuristicTable(small, w, rotations=rotations)
            states = "(v,o) states" if rotations else "vertices"
            rows.append(
                {
                    "case": f"heuristic tables, all goals, {states}",
                    "map": small.name,
                    "guidance": guidance,
                    "seconds": table.build_seconds,
                    "megabytes": table.nbytes / 2**20,
                }
            )
    for map_name in ("warehouse_small", "random-32-32-20"):
        map_ = find_map(map_name, args.maps)
        for planner, model in (("causal_pibt", "r2"), ("pibt", "standard"), ("pibt", "rotation")):
            r = timed_run(map_, model, planner, args.agents, args.steps)
            rows.append({"case": f"{planner} ({model})", **r})
    return rows


LARGE_MAPS = ("warehouse_large", "sortation_large")


def large_suite(args) -> list[dict]:
    units = [(map_name, args.maps, agents, args.large_steps)
             for map_name in LARGE_MAPS for agents in args.large_agents]  # fmt: skip

    def report(_: int, row: dict) -> None:
        print(f"  {row['map']} N={row['agents']}: first step {row['planner_ms_first_step']:.0f} "
              f"ms, {row['planner_ms_per_step']:.1f} ms/step", flush=True)  # fmt: skip

    if args.ray is not None:
        # One CPU on a local instance: one case at a time, as without Ray, so that no case
        # shares the machine with another. A cluster runs cases side by side where it has
        # free CPUs, and then their timings share the nodes.
        backend = Backend("ray", args.ray or None)
        return map_units(_large_case, units, 1, on_result=report, backend=backend, fresh=True)
    rows = []
    for unit in units:
        rows.append(in_fresh_process(_large_case, unit))
        report(len(rows) - 1, rows[-1])
    return rows


def _large_case(unit) -> dict:
    """One large case, run in a process of its own (its peak memory is the case's)."""
    map_name, maps_dir, agents, steps = unit
    map_ = find_map(map_name, maps_dir)
    t0 = time.perf_counter()
    r = timed_run(map_, "r2", "causal_pibt", agents, steps)
    r["wall_s"] = time.perf_counter() - t0
    # ru_maxrss is in KiB on Linux.
    r["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"case": "causal_pibt (r2), on-demand tables", **r}


def _seed_runs(map_, tables, planner, model, guidance, agents, steps, seeds, first_seed=0,
               **options):  # fmt: skip
    """``timed_run`` on seeds first_seed..first_seed+seeds-1, sharing one graph and its
    heuristic table per guidance and state graph (with or without orientations) in
    ``tables``: a checkpoint's graph is read once, not once per seed."""
    rotates = get_model(model).rotates
    key = (str(guidance), rotates)
    if key not in tables:
        w = resolve_guidance(guidance, map_, model)
        tables[key] = w, HeuristicTable(map_, w, rotations=rotates)
    w, table = tables[key]
    return [
        timed_run(map_, model, planner, agents, steps, seed, guidance, table, w=w, **options)
        for seed in range(first_seed, first_seed + seeds)
    ]


def throughput_suite(args) -> list[dict]:
    rows = []
    for map_name in ("warehouse_small", "sortation_small"):
        map_ = find_map(map_name, args.maps)
        for guidance in ("uniform", "expert"):
            tables = {}
            for planner, model in PAIRS:
                runs = _seed_runs(map_, tables, planner, model, guidance, args.agents,
                                  args.steps, args.seeds)  # fmt: skip
                per_seed = [r["throughput"] for r in runs]
                steady = _mean_std([r["steady_throughput"] for r in runs])
                verdicts = [r["verdict"] for r in runs]
                rows.append(
                    {
                        "map": map_.name,
                        "guidance": guidance,
                        "planner": planner,
                        "model": model,
                        "agents": args.agents,
                        "steps": args.steps,
                        "seeds": args.seeds,
                        "mean": float(np.mean(per_seed)),
                        "std": float(np.std(per_seed)),
                        "per_seed": per_seed,
                        "steady_throughput": steady,
                        "decay_ratio": _mean_std([r["decay_ratio"] for r in runs]),
                        "verdicts": verdicts,
                    }
                )
                stalls = sum(v != "ok" for v in verdicts)
                print(
                    f"  {map_.name:18} {guidance:8} {planner:12} {model:9} "
                    f"{rows[-1]['mean']:6.3f} ± {rows[-1]['std']:.3f}  steady "
                    f"{steady['mean']:6.3f}  {stalls} of {len(runs)} seeds stall",
                    flush=True,
                )
    return rows


PAPER_MAPS = ("warehouse_small", "sortation_small", "Paris_1_256_small", "empty-32-32",
              "random-32-32-10", "random-32-32-20")  # fmt: skip


def steady_suite(args) -> list[dict]:
    """Every planner on ``--steady-maps`` (the six paper maps) for ``--steady-steps``
    timesteps over ``--steady-seeds`` seeds: does the throughput hold?"""
    online = None
    if args.steady_online or args.steady_flow:
        try:
            online = OnlineGuidance(args.steady_online, flow_period=args.steady_flow,
                                    memory=args.steady_memory)  # fmt: skip
        except ValueError as err:  # "online guidance period must be ...": name the flags
            raise UsageError(f"--steady-online, --steady-flow, --steady-memory: {err}") from None
    rows = []
    for map_name in args.steady_maps:
        map_ = find_map(map_name, args.maps)
        tables = {}
        for planner, model in _steady_pairs(args.steady_pairs):
            guidance, policy = "uniform", None
            if planner in LEARNED_PLANNERS:
                checkpoint = checkpoints_for(args.steady_checkpoints, map_.digest(), model)
                if planner not in checkpoint:
                    print(f"  {map_.name:18} {planner:12} {model:9} no checkpoint in "
                          f"{args.steady_checkpoints}: skipped", flush=True)  # fmt: skip
                    continue
                from sjrl.learn.policy import load_trained  # torch only for learned planners

                guidance = checkpoint[planner]
                policy = load_trained(guidance, map_, model)[1]
            runs = _seed_runs(map_, tables, planner, model, guidance, args.agents,
                              args.steady_steps, args.steady_seeds, args.steady_first_seed,
                              online=online, restart_after=args.steady_restart,
                              policy=policy)  # fmt: skip
            row = {
                "case": "steady state",
                "map": map_.name,
                "planner": planner,
                "model": model,
                "guidance": str(guidance),
                "agents": args.agents,
                "steps": args.steady_steps,
                "seeds": args.steady_seeds,
                "first_seed": args.steady_first_seed,
                "online_guidance": args.steady_online,
                "flow_guidance": args.steady_flow,
                "online_guidance_memory": args.steady_memory,
                "restart_after": args.steady_restart,
                **{key: _mean_std([r[key] for r in runs]) for key in STEADY_FIGURES},
                "late_over_early": _late_over_early(runs),
                "verdicts": [r["verdict"] for r in runs],
                "verdict_t": [r["verdict_t"] for r in runs],
                "windows": [r["windows"] for r in runs],
            }
            rows.append(row)
            print(f"  {_steady_line(row)}", flush=True)
    return rows


def _steady_pairs(texts: list[str] | None) -> list[tuple[str, str]]:
    """``--steady-pairs MODEL:PLANNER ...`` as (planner, model) pairs: those of the
    throughput table and the learned planners with each model they plan for; default the
    throughput table's."""
    if not texts:
        return list(PAIRS)
    valid = [*PAIRS, *((p, m) for p in LEARNED_PLANNERS for m in PLANNERS[p])]
    pairs = []
    for text in texts:
        model, _, planner = text.partition(":")
        if (planner, model) not in valid:
            raise UsageError(f"--steady-pairs: {text!r} is not one of "
                             f"{', '.join(f'{m}:{p}' for p, m in valid)}")  # fmt: skip
        pairs.append((planner, model))
    return pairs


STEADY_FIGURES = ("first_512", "steady_throughput", "decay_ratio", "stuck_agents",
                  "planner_ms_per_step")  # fmt: skip


def _mean_std(values: list[float]) -> dict[str, float]:
    return {"mean": float(np.mean(values)), "std": float(np.std(values))}


def _late_over_early(runs: list[dict]) -> dict | None:
    """Mean, std and smallest late/early over the seeds that have one (None: no seed has),
    and every seed's (None where it has none, for paired comparisons): the issue's target
    is on the mean, the smallest says whether a seed still decays."""
    per_seed = [r["late_over_early"] for r in runs]
    values = [v for v in per_seed if v is not None]
    if not values:
        return None
    return {**_mean_std(values), "min": float(min(values)), "per_seed": per_seed}


def _late_text(figure: dict[str, float] | None) -> str:
    return "-" if figure is None else f"{figure['mean']:4.2f} (min {figure['min']:4.2f})"


def _steady_line(r: dict) -> str:
    """One steady-suite row as a line: as each row is done, and in the closing table."""
    return (
        f"{r['map']:18} {r['planner']:12} {r['model']:9} first 512 "
        f"{r['first_512']['mean']:5.2f}  steady {r['steady_throughput']['mean']:5.2f} ± "
        f"{r['steady_throughput']['std']:4.2f}  decay {r['decay_ratio']['mean']:4.2f}  "
        f"late/early {_late_text(r['late_over_early'])}  "
        f"{r['planner_ms_per_step']['mean']:6.3f} ms/step  {'/'.join(r['verdicts'])}"
    )


def learning_suite(args) -> list[dict]:
    import torch

    from sjrl.learn.policy import measure_inference
    from sjrl.learn.train import measure_training_speed

    torch.set_num_threads(1)  # as sjrl train; the budget is per CPU core
    torch.manual_seed(0)
    map_ = find_map("warehouse_small", args.maps)
    inference = measure_inference(map_, args.agents, args.policy_steps)
    train_map = grid.generate(TRAIN_MAP)
    training = measure_training_speed(train_map, agents=32, steps=64)
    return [
        {"case": "agent policy inference (obs + AgentNet)", "map": map_.name,
         "agents": args.agents, **inference},
        {"case": "sjrl train rollout + PPO update", "map": train_map.name, "agents": 32,
         **training},
    ]  # fmt: skip


def _headroom_guidance(spec: str, map_: grid.Map) -> np.ndarray:
    """``--headroom-guidance``: a guidance string as in a scenario (a checkpoint too)."""
    from sjrl.runner import resolve_guidance

    try:
        return resolve_guidance(spec, map_, "r2")
    except GuidanceError as err:
        raise UsageError(f"--headroom-guidance: {err}") from None


def headroom_suite(args) -> list[dict]:
    from sjrl.evaluate import paired_gain
    from sjrl.headroom import lookahead_headroom

    map_ = find_map(args.headroom_map, args.maps) or grid.generate(args.headroom_map)
    if max(args.headroom_agents) > map_.num_vertices:
        raise UsageError(f"--headroom-agents: {max(args.headroom_agents)} agents do not fit "
                         f"on {map_.name} ({map_.num_vertices} free cells)")  # fmt: skip
    w = _headroom_guidance(args.headroom_guidance, map_)
    table = HeuristicTable(map_, w, rotations=True)
    rows = []
    for agents in args.headroom_agents:
        runs = [
            lookahead_headroom(
                map_,
                table,
                w,
                agents,
                seed,
                args.headroom_steps,
                args.horizon,
                args.per_step,
                args.draws,
            )  # fmt: skip
            for seed in range(args.seeds)
        ]
        gain = paired_gain([r.oracle for r in runs], [r.norl for r in runs])
        rows.append(
            {
                "case": "lookahead oracle against NORL",
                "map": map_.name,
                "agents": agents,
                "guidance": args.headroom_guidance,
                "horizon": args.horizon,
                "per_step": args.per_step,
                "draws": args.draws,
                "seeds": args.seeds,
                "norl": float(np.mean([r.norl for r in runs])),
                "oracle": float(np.mean([r.oracle for r in runs])),
                "gain_mean": gain["mean"],
                "gain_sem": gain["sem"],  # None for one seed
                "deviation_rate": sum(r.deviations for r in runs)
                / max(1, sum(r.decisions for r in runs)),
            }
        )
    return rows


def physics_scenario(agents, steps, model="r2", planner="causal_pibt", level="none",
                     output=None, **robot):  # fmt: skip
    """The physics suite's scenario: ``agents`` robots on the generated warehouse, expert
    guidance, ADG dispatch, planar by default, one seed; ``output`` its [output] table."""
    from sjrl.scenario import parse_scenario

    data = {
        "map": {"generator": "warehouse"},
        "agents": {"count": agents},
        "model": {"name": model},
        "planner": {"name": planner, "guidance": "expert"},
        "run": {"steps": steps, "seeds": [0]},
        "execution": {"mode": "physics", "dispatch": "adg", "lead": 10},
        "robot": {"preset": "default", "fidelity": "planar", **robot},
        "disturbance": {"level": level},
        "output": output or {},
    }
    return parse_scenario(data, None, Path.cwd())


def physics_suite(args) -> list[dict]:
    from sjrl.physics.robot import bench_step
    from sjrl.runner import prepare, run_scenario, summary_json

    def raw_rate(scenario) -> float:
        """Real-time factor of MuJoCo's step alone for the run's fleet: the same map, number
        of robots, fidelity and physics step, every robot spinning in place."""
        params = scenario.robot.params()
        seconds = 10.0 if params.fidelity == "planar" else 2.0
        map_ = prepare(scenario, warm_up=False).map
        return 1000.0 / bench_step(map_, scenario.agents.count, params, seconds)["ms_per_sim_s"]

    def run(label, model="r2", planner="causal_pibt", steps=None, level="none", **robot):
        steps = steps or args.physics_steps
        scenario = physics_scenario(args.agents, steps, model, planner, level, **robot)
        # The raw rate just before and just after the run: the machine may be shared.
        raw_before = raw_rate(scenario)
        summary = summary_json(run_scenario(scenario, jobs=1))
        raw = (raw_before + raw_rate(scenario)) / 2
        phys = {
            k: (v["mean"] if isinstance(v, dict) else v) for k, v in summary["physical"].items()
        }
        row = {
            "case": label,
            "model": model,
            "planner": planner,
            "level": level,
            "agents": args.agents,
            "steps": steps,
            **robot,
            **phys,
            "raw_realtime_factor": raw,
            "pipeline_over_raw": phys["realtime_factor"] / raw,
        }
        print(
            f"  {label:40} {model:9} {level:8} grid {phys['grid_throughput']:.3f} "
            f"phys {phys['throughput_per_nominal_step']:.3f} exec/plan "
            f"{phys['executed_over_planned']:.3f} clearance {phys['min_clearance_m']:.3f} "
            f"contacts {phys['contacts']:.0f}  x{phys['realtime_factor']:.1f} real time, "
            f"raw MuJoCo x{raw:.1f}, ratio {row['pipeline_over_raw']:.2f}",
            flush=True,
        )
        return row

    rows = [run("planar fidelity, r2 + causal_pibt")]
    rows.append(
        run("wheels fidelity, r2 + causal_pibt", steps=args.wheels_steps, fidelity="wheels")
    )
    for merge in (False, True):
        rows.append(
            run(f"smart preset, merge_forward={merge}", preset="smart", merge_forward=merge)
        )
    for model, planner in (("r2", "causal_pibt"), ("standard", "pibt")):
        for level in ("none", "delay10", "delay30"):
            rows.append(run("robust vs standard", model, planner, level=level))
    return rows


MEMORY_AT = (1000, 2000, 5000)  # timesteps after which the memory suite reads VmRSS


def memory_suite(args) -> list[dict]:
    rows = []
    for case in ("grid", "physical"):
        print(f"  memory, {case}: {args.memory_steps:,} timesteps ...", flush=True)
        rows.append(in_fresh_process(_memory_case, (case, args.agents, args.memory_steps)))
    return rows


def _resident_mb() -> float:
    with open("/proc/self/status") as status:
        line = next(line for line in status if line.startswith("VmRSS"))
    return int(line.split()[1]) / 1024


def _memory_case(unit) -> dict:
    """One long run in a process of its own, reading VmRSS as it goes."""
    import tempfile

    from sjrl.runner import run_seed
    from sjrl.scenario import parse_scenario

    case, agents, steps = unit
    at = sorted({t for t in MEMORY_AT if t < steps} | {steps})
    rss: dict[int, float] = {}
    done = [0]

    def on_step() -> None:
        done[0] += 1
        if done[0] in at:
            rss[done[0]] = _resident_mb()

    with tempfile.TemporaryDirectory() as tmp:
        if case == "grid":
            data = {"map": {"file": str(grid.map_path("warehouse_small"))},
                    "agents": {"count": agents}, "planner": {"guidance": "uniform"},
                    "run": {"steps": steps, "seeds": [0]}}  # fmt: skip
            scenario = parse_scenario(data, None, Path.cwd())
        else:
            scenario = physics_scenario(agents, steps, output={"poses": f"{tmp}/poses.npz"})
        t0 = time.perf_counter()
        r = run_seed(scenario, 0, on_step=on_step, write_outputs=True)
        wall = time.perf_counter() - t0
    return {"case": f"memory, {case}", "agents": agents, "steps": steps, "wall_s": wall,
            "rss_mb": {str(t): v for t, v in rss.items()},
            "last_over_first": rss[at[-1]] / rss[at[0]],
            "throughput": r["throughput"], "verdict": r["verdict"]}  # fmt: skip


def print_rows(suite: str, rows: list[dict]) -> None:
    print(f"\n== {suite} ==")
    for r in rows:
        if "rss_mb" in r:
            course = ", ".join(f"{int(t):,}: {mb:.1f}" for t, mb in r["rss_mb"].items())
            first = next(iter(r["rss_mb"]))
            print(
                f"{r['case']:18} N={r['agents']:<5} {r['steps']:,} timesteps, VmRSS MB after "
                f"{course}; last/{int(first):,} {r['last_over_first']:.3f}  ({r['wall_s']:.0f} s)"
            )
        elif r.get("case") == "steady state":
            print(_steady_line(r))
        elif "seconds" in r:
            print(
                f"{r['case']:44} {r['map']:18} {r['guidance']:8} "
                f"{r['seconds']:7.3f} s  {r['megabytes']:6.1f} MB"
            )
        elif "inference_ms" in r:
            print(
                f"{r['case']:44} {r['map']:18} N={r['agents']:<5} {r['inference_ms']:.2f} ms/step "
                f"(observations {r['obs_ms']:.2f}, network {r['network_ms']:.2f})"
            )
        elif "oracle" in r:
            print(
                f"{r['case']:44} {r['map']:18} N={r['agents']:<5} NORL {r['norl']:.3f}  "
                f"oracle {r['oracle']:.3f}  paired gain {r['gain_mean']:+.3f} ± "
                f"{r['gain_sem'] or 0:.3f} ({r['guidance']}, H={r['horizon']}, "
                f"{r['per_step']} agents x {r['draws']} draws, {r['seeds']} seeds, "
                f"{r['deviation_rate']:.1%} of its decisions off NORL)"
            )
        elif "agent_steps_per_s" in r:
            print(
                f"{r['case']:44} {r['map']:18} N={r['agents']:<5} "
                f"{r['agent_steps_per_s']:.0f} agent-steps/s, PPO update {r['update_s']:.2f} s"
            )
        elif "planner_ms_per_step" in r:
            extra = f"  first step {r['planner_ms_first_step']:.0f} ms"
            if "peak_rss_mb" in r:
                extra += f"  peak RSS {r['peak_rss_mb']:.0f} MB"
            print(
                f"{r['case']:36} {r['map']:18} N={r['agents']:<5} "
                f"plan {r['planner_ms_per_step']:7.3f} ms/step (p95 {r['planner_ms_p95']:.3f}) "
                f"world {r['world_ms_per_step']:.3f} ms/step  throughput {r['throughput']:.3f}"
                f"{extra}"
            )


SUITES = {
    "speed": speed_suite,
    "large": large_suite,
    "throughput": throughput_suite,
    "steady": steady_suite,
    "learning": learning_suite,
    "headroom": headroom_suite,
    "physics": physics_suite,
    "memory": memory_suite,
}


def main(args: argparse.Namespace) -> int:
    if args.cpu >= 0 and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {args.cpu})
    suites = args.suite or ["speed", "large"]
    warm_up(grid.Map.from_text("....\n.@..\n....\n..@.\n...."))
    results = {
        "date": time.strftime("%Y-%m-%d"),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "python": platform.python_version(),
    }
    with contextlib.redirect_stdout(io.StringIO()) if args.quiet else contextlib.nullcontext():
        for suite in suites:
            rows = SUITES[suite](args)
            print_rows(suite, rows)
            results[suite] = rows
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0
