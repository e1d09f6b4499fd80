"""The ``sjrl`` command line: run scenarios, gate on throughput, show maps, check traces.

Commands (docs/cli.md documents every flag and the output files)::

    sjrl run [SCENARIO.toml] [flags]   run a scenario headlessly, print a summary table
    sjrl map FILE_OR_GENERATOR         print a map and its size
    sjrl validate TRACE                re-check a trace file from its content alone
    sjrl execute PLAN [flags]          execute a trace or LoRR plan physically
    sjrl bench ...                     benchmarks (when sjrl.bench is installed)

Exit codes: 0 ok, 1 trace validation failed, 2 usage or input error (one line on stderr,
``sjrl: error: ...``), 3 throughput gate failed. Unexpected exceptions keep their
traceback: they are bugs, not input errors.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import os
import platform
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import sjrl
from sjrl.errors import (
    BaselineError,
    GuidanceError,
    MapError,
    PluginError,
    ProblemError,
    ScenarioError,
    UsageError,
)
from sjrl.registry import EVAL_METHODS, LEARNED_PLANNERS, LORR_MODELS, MODELS, PLANNERS

EXIT_OK, EXIT_INVALID, EXIT_USAGE, EXIT_GATE, EXIT_PLUGIN = 0, 1, 2, 3, 4

# The scenario `sjrl run` uses without a scenario file: the content of
# scenarios/quickstart.toml (tests check that the two agree).
DEFAULT_SCENARIO: dict[str, dict[str, Any]] = {
    "map": {"generator": "warehouse"},
    "agents": {"count": 128},
    "model": {"name": "r2"},
    "planner": {"name": "causal_pibt", "guidance": "expert"},
    "run": {"steps": 512, "seeds": 3},
}
DEFAULT_SCENARIO_NAME = "quickstart"


def default_scenario():
    """The embedded default scenario (:data:`DEFAULT_SCENARIO`), named ``quickstart``."""
    import dataclasses

    from sjrl.scenario import parse_scenario

    scenario = parse_scenario(DEFAULT_SCENARIO, None, Path.cwd())
    return dataclasses.replace(scenario, name=DEFAULT_SCENARIO_NAME)


def problem_scenario(path: str | Path):
    """``sjrl run PROBLEM.json``: the embedded default scenario with ``[agents] problem``
    set to a LoRR problem (its map, teamSize as the agent count, its v3 keys), named
    after the file."""
    import dataclasses

    from sjrl.scenario import parse_scenario

    data = {table: keys for table, keys in DEFAULT_SCENARIO.items() if table not in ("map",
            "agents")}  # fmt: skip
    data["agents"] = {"problem": str(path)}
    scenario = parse_scenario(data, None, Path.cwd())
    return dataclasses.replace(scenario, path=Path(path), name=Path(path).stem)


class _Parser(argparse.ArgumentParser):
    """argparse that reports errors as one line (no usage block) with exit code 2."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see '{self.prog} --help')")


# Parser ---------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="sjrl",
        description="Lifelong multi-agent path finding with rotations: run scenarios "
        "headlessly, gate on throughput, inspect maps and traces.",
        epilog="Exit codes: 0 ok, 1 trace validation failed, 2 usage or input error, "
        "3 throughput gate failed. See docs/cli.md.",
    )
    parser.add_argument("--version", action="version", version=f"sjrl {sjrl.__version__}")
    sub = parser.add_subparsers(
        dest="command", metavar="COMMAND", parser_class=_Parser, help="the command to run"
    )
    _add_run(sub)
    _add_map(sub)
    _add_validate(sub)
    _add_execute(sub)
    _add_compare(sub)
    _add_train(sub)
    _add_eval(sub)
    _add_bench(sub)
    return parser


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="run a scenario and print per-seed and mean figures",
        description="Run every seed of a scenario on the grid and print a summary table "
        "(throughput, finished goals, planner time, wait fraction, mean pairwise distance). "
        "Flags override the scenario file; paths given as flags are relative to the "
        "working directory, paths in the scenario file relative to that file.",
    )
    p.add_argument(
        "scenario",
        nargs="?",
        metavar="SCENARIO.toml",
        help="scenario file; without it an embedded default (the content of "
        "scenarios/quickstart.toml: warehouse, 128 agents, r2, causal_pibt) is used. A "
        "League of Robot Runners problem PROBLEM.json runs as that default with [agents] "
        "problem = PROBLEM.json: its map, teamSize agents, starts and tasks (docs/lorr.md)",
    )
    _add_overrides(p.add_argument_group("scenario overrides"))
    outputs = p.add_argument_group("outputs (default: the scenario's [output] table; '' "
                                   "disables)")  # fmt: skip
    _add_outputs(outputs)
    _add_results(outputs, "seed")
    _add_gate(p.add_argument_group("throughput gate"))
    _add_quiet(p, "no progress bar and no table; errors and the gate's PASS/FAIL line still print")
    p.set_defaults(func=cmd_run)


def _add_overrides(g: argparse._ArgumentGroup) -> None:
    """The flags of ``sjrl run`` that override scenario keys (Scenario.with_overrides and,
    for any key, Scenario.with_settings)."""
    _add_set(g, "e.g. robot.fidelity=ticks, disturbance.lorr_event=bernoulli or run.jobs=2")
    g.add_argument("--agents", type=int, metavar="N", help="number of agents ([agents] count)")
    _add_seed_flags(g, "e.g. --seeds 0 1 2 ([run] seeds)")
    g.add_argument("--steps", type=int, metavar="T", help="timesteps per seed ([run] steps)")
    g.add_argument(
        "--map",
        metavar="FILE_OR_NAME_OR_GENERATOR",
        help="a .map file, a shipped map's name (warehouse_small, random-32-32-20, ...) or a "
        "generator spec such as warehouse, empty:32x32 or random:32x32,0.2,seed=1 ([map])",
    )
    g.add_argument("--model", metavar="M", help=f"motion model: {_either(MODELS)} ([model] name)")
    g.add_argument(
        "--planner",
        metavar="P",
        help=f"planner: {_either(PLANNERS)}, or a plug-in package.module:Class or the name "
        "of an sjrl.planners entry point (docs/bring_your_own.md) ([planner] name); with "
        "--model alone a default planner follows the model",
    )
    g.add_argument(
        "--guidance",
        metavar="G",
        help="guidance graph: uniform, expert, a .npy file or a checkpoint (its trained "
        "graph) ([planner] guidance)",
    )
    g.add_argument(
        "--checkpoint",
        metavar="PATH",
        help="trained checkpoint of a learned planner, e.g. models/policies/NAME "
        "([planner] checkpoint)",
    )
    g.add_argument(
        "--online-guidance",
        type=int,
        metavar="PERIOD",
        help="adapt the guidance graph to congestion every PERIOD timesteps "
        "([planner] online_guidance; default 0: off)",
    )
    g.add_argument(
        "--online-guidance-weight",
        type=float,
        metavar="C",
        help="cost added per agent waiting at an edge's target ([planner] "
        "online_guidance_weight; default 10)",
    )
    g.add_argument(
        "--flow-guidance",
        type=int,
        metavar="PERIOD",
        help="every PERIOD timesteps make edges dearer that agents plan to travel the other "
        "way ([planner] flow_guidance; default 0: off)",
    )
    g.add_argument(
        "--flow-guidance-weight",
        type=float,
        metavar="C",
        help="cost added per agent planning an edge's reverse move ([planner] "
        "flow_guidance_weight; default 2.5)",
    )
    g.add_argument(
        "--online-guidance-memory",
        type=float,
        metavar="M",
        help="share of the last congestion estimate kept at each update, waits and flow "
        "([planner] online_guidance_memory; default 0.5)",
    )
    g.add_argument(
        "--restart-after",
        type=int,
        metavar="K",
        help="agents stuck on their vertex K timesteps try their candidates in random order "
        "([planner] restart_after; default 0: off)",
    )
    g.add_argument(
        "--jobs",
        type=int,
        metavar="J",
        help="parallel processes over seeds ([run] jobs; default 1); results are the same "
        "for any J",
    )
    _add_ray(g, "seed")
    _add_time_course(g)


def _add_time_course(g: argparse._ActionsContainer, stop: bool = True) -> None:
    """How a run's time course is read ([run] window, warmup; stop_on_gridlock for grid
    runs)."""
    g.add_argument(
        "--window",
        type=int,
        metavar="W",
        help="timesteps per throughput window and stall verdict ([run] window; default 256)",
    )
    g.add_argument(
        "--warmup",
        type=int,
        metavar="T",
        help="timesteps before the steady state ([run] warmup; default half the run)",
    )
    if not stop:
        return
    g.add_argument(
        "--stop-on-gridlock",
        action="store_const",
        const=True,
        help="end a seed at its first gridlock or livelock verdict ([run] stop_on_gridlock)",
    )


def _add_outputs(o: argparse._ArgumentGroup) -> None:
    o.add_argument(
        "--trace",
        metavar="PATH",
        help="write the FIRST seed's trace (lmapf-trace/1 JSON; gzipped if PATH ends in .gz)",
    )
    o.add_argument("--json", metavar="PATH", help="write the run summary as JSON")
    o.add_argument(
        "--heatmap", metavar="PATH.png", help="draw the FIRST seed's per-vertex wait heatmap"
    )
    o.add_argument(
        "--poses",
        metavar="PATH.npz",
        help="physics: write the FIRST seed's pose log (t[K], pose[K, N, 3], radius, cell)",
    )
    o.add_argument(
        "--timeline",
        metavar="PATH.png",
        help="draw throughput per window against time, one line per seed",
    )
    o.add_argument(
        "--record",
        metavar="PATH.rrd",
        help="physics: write the FIRST seed's rerun recording (open it with `rerun PATH.rrd`)",
    )
    o.add_argument(
        "--lorr",
        metavar="PATH.json",
        help="write the FIRST seed as a League of Robot Runners output file (PlanViz opens "
        "it; models rotation and r2; docs/lorr.md)",
    )


def _add_gate(gate: argparse._ArgumentGroup) -> None:
    gate.add_argument(
        "--baseline",
        metavar="FILE",
        help="compare the mean throughput with this baseline; exit 3 if it dropped by more "
        "than the tolerance (relative AND in std over seeds), exit 2 if the baseline is "
        "for another configuration",
    )
    gate.add_argument(
        "--save-baseline",
        metavar="FILE",
        help="write this run's throughput as a baseline file (after any --baseline check)",
    )
    gate.add_argument(
        "--tolerance",
        type=float,
        metavar="REL",
        help="relative tolerance of the gate, e.g. 0.05 for 5%% (overrides the baseline's "
        "stored value; stored by --save-baseline; default 0.05)",
    )
    gate.add_argument(
        "--sigmas",
        type=float,
        metavar="K",
        help="tolerance in baseline standard deviations over seeds (overrides the stored "
        "value; stored by --save-baseline; default 3)",
    )


def _add_results(parser: argparse._ActionsContainer, unit: str) -> None:
    """``--results`` and ``--resume`` (sjrl.results), on run, compare and eval."""
    parser.add_argument(
        "--results",
        metavar="PATH.jsonl",
        help=f"append every finished {unit} to this JSON-lines file as it finishes (default "
        "with --json X.json: X.jsonl; '' disables); without --resume it starts empty",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help=f"read the finished {unit}s back from the results file (same configuration) "
        "and run only the rest; the outputs cover all of them",
    )


def _add_ray(parser: argparse._ActionsContainer, unit: str, cpus: str = "--jobs",
             table: str = "run") -> None:  # fmt: skip
    """``--ray [ADDRESS]`` (sjrl.pool), on run, compare, eval, bench and train."""
    parser.add_argument(
        "--ray",
        nargs="?",
        const="",
        metavar="ADDRESS",
        help=f"run every {unit} as a Ray task (needs pip install 'sjrl[ray]'): on the cluster "
        f"at ADDRESS (auto, HOST:6379, ray://HOST:10001), else at [{table}] ray_address or "
        f"$RAY_ADDRESS, else on a local Ray instance with {cpus} CPUs ([{table}] backend); "
        "the figures are the same as without Ray",
    )


def _ray_overrides(args: argparse.Namespace) -> dict[str, str | None]:
    """``--ray [ADDRESS]`` as scenario overrides: backend and ray_address (None keeps the
    scenario's)."""
    if args.ray is None:
        return {"backend": None, "ray_address": None}
    return {"backend": "ray", "ray_address": args.ray or None}


def _add_quiet(parser: argparse.ArgumentParser, what: str) -> None:
    """``-q/--quiet``, on every command."""
    parser.add_argument("--quiet", "-q", action="store_true", help=what)


def _either(names) -> str:
    """'a, b or c' of a list of names from sjrl.registry."""
    names = list(names)
    return ", ".join(names[:-1]) + f" or {names[-1]}" if len(names) > 1 else names[0]


def _add_map(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "map",
        help="print a map and its size",
        description="Print a map (after preprocessing: only the largest 4-connected free "
        "component is free) with its endpoints E and stations S, then a line with its name, "
        "size HxW and free-cell count.",
    )
    p.add_argument(
        "spec",
        metavar="FILE_OR_GENERATOR",
        help="a Moving-AI .map file or a generator spec (warehouse, sortation, "
        "random:32x32,0.2,seed=1, empty:32x32, ...)",
    )
    p.add_argument("--plain", action="store_true", help="print only '.' and '@' (no E/S marks)")
    _add_quiet(p, "print only the line with name, size and free cells, not the map")
    p.set_defaults(func=cmd_map)


def _add_validate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "validate",
        help="re-check a trace file (exit 1 if it breaks a rule)",
        description="Re-check an lmapf-trace/1 file from its content alone: map, model, "
        "every transition and collision rule, every goal event and the stated throughput. "
        "A League of Robot Runners output file (with --map) is checked for its motion under "
        "the rotation model (LoRR's rules) or --model.",
    )
    p.add_argument("trace", metavar="TRACE", help="trace file (.json or .json.gz) or LoRR output")
    p.add_argument("--map", metavar="NAME_OR_PATH", help="the map of a LoRR output file")
    p.add_argument("--model", metavar="M", help="check under this model (same kind as the file's)")
    p.add_argument(
        "--limit",
        type=int,
        default=10,
        metavar="K",
        help="print at most K violations (default 10)",
    )
    _add_quiet(p, "print nothing when the trace is valid (the exit code says it)")
    p.set_defaults(func=cmd_validate)


def _add_execute(sub: argparse._SubParsersAction) -> None:
    from sjrl.registry import DISPATCH_MODES, DISTURBANCE_LEVELS, FIDELITIES

    p = sub.add_parser(
        "execute",
        help="execute a finished plan (lmapf-trace/1 or LoRR output) physically",
        description="Check a plan under its model, then execute it with MuJoCo robots "
        "through the ADG, once per seed (seeds vary the disturbances only), and print its "
        "grid and physical figures. Physical settings: the embedded default scenario's (or "
        "--scenario's), changed by --fidelity, --dispatch, --disturbance and --set.",
    )
    p.add_argument("plan", metavar="PLAN", help="an lmapf-trace/1 file (.json or .json.gz, "
                   "e.g. from sjrl run --trace) or a LoRR output file")  # fmt: skip
    p.add_argument(
        "--map",
        metavar="NAME_OR_PATH",
        help="the plan's map: needed for LoRR output files; replaces a trace's own map",
    )
    p.add_argument(
        "--model",
        metavar="M",
        help="check and execute under this model of the plan's kind (r2 or rotation for "
        "rotation plans, robust or standard for vertex plans; default: the plan's)",
    )
    p.add_argument(
        "--scenario",
        metavar="SCENARIO.toml",
        help="take the physical settings ([execution], [robot], [disturbance]) and the "
        "seeds, window and warm-up from this scenario",
    )
    p.add_argument("--fidelity", metavar="F", help=f"{_either(FIDELITIES)} ([robot] fidelity)")
    p.add_argument(
        "--dispatch", metavar="D", help=f"{_either(DISPATCH_MODES)} ([execution] dispatch)"
    )
    p.add_argument(
        "--disturbance",
        metavar="LEVEL",
        help=f"{_either(DISTURBANCE_LEVELS)} ([disturbance] level)",
    )
    _add_set(p, "a key of [execution], [robot] or [disturbance], e.g. robot.v_max=0.5 or "
             "execution.lead=5; applied before --fidelity, --dispatch, --disturbance")  # fmt: skip
    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument("--seed", "--seeds", dest="seeds", type=int, nargs="+", metavar="S",
                       help="the disturbances' seeds, one run each (default 0)")  # fmt: skip
    seeds.add_argument("--num-seeds", type=int, metavar="N", help="seeds 0..N-1")
    p.add_argument(
        "--steps", type=int, metavar="T", help="execute the first T timesteps (default: all)"
    )
    _add_time_course(p, stop=False)
    p.add_argument("--json", metavar="PATH", help="write the execution summary as JSON")
    p.add_argument("--poses", metavar="PATH.npz", help="write the first seed's pose log")
    p.add_argument("--record", metavar="PATH.rrd", help="write the first seed's rerun recording")
    _add_quiet(p, "no progress bar, no table and no 'wrote' lines")
    p.set_defaults(func=cmd_execute)


def _add_compare(sub: argparse._SubParsersAction) -> None:
    from sjrl.compare import DEFAULT_LEVELS, DEFAULT_PAIRS
    from sjrl.registry import DISPATCH_MODES, DISTURBANCE_LEVELS

    p = sub.add_parser(
        "compare",
        help="sweep model x dispatch mode x disturbance level under physical execution",
        description="Run a scenario physically for every (model, planner) pair, dispatch "
        "mode (adg, timed) and disturbance level; print a table, write JSON and a PNG of "
        "physical throughput and minimum clearance against the disturbance level.",
    )
    p.add_argument("scenario", metavar="SCENARIO.toml", help="the base scenario")
    p.add_argument(
        "--pairs",
        nargs="+",
        metavar="MODEL:PLANNER",
        help="models and planners to sweep; a plug-in as MODEL:package.module:Class, a "
        "learned planner with its own checkpoint as MODEL:PLANNER@CHECKPOINT "
        f"(default: {' '.join(map(str, DEFAULT_PAIRS))}; none with --plan alone)",
    )
    p.add_argument(
        "--plan",
        action="append",
        default=[],
        metavar="PATH",
        help="also execute this plan (lmapf-trace/1, or LoRR output on the scenario's map) "
        "at every mode and level; seeds vary its disturbances only (repeatable)",
    )
    p.add_argument(
        "--modes",
        nargs="+",
        default=list(DISPATCH_MODES),
        help=f"dispatch modes: {_either(DISPATCH_MODES)} (default: %(default)s)",
    )
    p.add_argument(
        "--levels",
        nargs="+",
        default=list(DEFAULT_LEVELS),
        help=f"disturbance levels: {_either(DISTURBANCE_LEVELS)} (default: %(default)s)",
    )
    p.add_argument("--agents", type=int, metavar="N", help="override [agents] count")
    p.add_argument("--steps", type=int, metavar="T", help="override [run] steps")
    _add_set(p, "e.g. robot.fidelity=ticks; the variants' own model, planner, dispatch "
             "and level win")  # fmt: skip
    _add_seed_flags(p, "e.g. --seeds 0 1 2 ([run] seeds)")
    _add_time_course(p, stop=False)
    p.add_argument("--jobs", type=int, default=1, help="variants run in parallel processes")
    _add_ray(p, "variant")
    p.add_argument("--json", metavar="PATH", help="write the comparison as JSON")
    _add_results(p, "variant")
    p.add_argument("--png", metavar="PATH.png", help="draw throughput and clearance curves")
    _add_quiet(p, "no progress bar and no table")
    p.set_defaults(func=cmd_compare)


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train a learned planner (sarl: agent policy; serl: guidance network; sjrl: both; "
        "cmaes: GGO)",
        description="Train on the scenario's map, model and agent count with its [train] "
        "table; writes NAME.pt + NAME.json (checkpoint), NAME.csv (one row per iteration: "
        "losses/*, charts/*) and NAME.state.pt (to resume). See docs/learning.md.",
    )
    p.add_argument("scenario", metavar="SCENARIO.toml", help="the training scenario")
    p.add_argument("--method", choices=LEARNED_PLANNERS, help="override [train] method")
    p.add_argument("--iterations", type=int, metavar="N", help="override [train] iterations")
    p.add_argument(
        "--out",
        metavar="PATH",
        help="checkpoint path stem (default: [train] out, else models/policies/SCENARIO-METHOD)",
    )
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="torch device")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue from NAME.state.pt if it exists",
    )
    _add_set(p, "e.g. train.shield=nvcs, train.skip=false, planner.guidance=expert")
    _add_ray(p, "rollout and scoring run", cpus="[train] workers", table="train")
    _add_quiet(p, "no progress bar and no closing lines")
    p.set_defaults(func=cmd_train)


def _add_set(parser: argparse._ActionsContainer, what: str) -> None:
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="TABLE.KEY=VALUE",
        help=f"set a scenario key, as in a scenario file ({what}; repeatable; the value is "
        "read as TOML, else as a string; applied before the other flags)",
    )


def _add_seed_flags(parser: argparse._ActionsContainer, example: str) -> None:
    """``--seeds S ...`` or ``--num-seeds N`` (seeds 0..N-1), not both; read by _seeds."""
    seeds = parser.add_mutually_exclusive_group()
    seeds.add_argument("--seeds", type=int, nargs="+", metavar="S",
                       help=f"the seeds to run, {example}")  # fmt: skip
    seeds.add_argument(
        "--num-seeds", type=int, metavar="N", help="run seeds 0..N-1 (instead of --seeds)"
    )


def _seeds(args: argparse.Namespace) -> list[int] | int | None:
    """The seeds override of _add_seed_flags: a list, a count, or None for the scenario's."""
    if args.num_seeds is not None and args.num_seeds < 1:
        raise UsageError(f"--num-seeds: must be a positive integer, got {args.num_seeds}")
    return args.seeds if args.seeds is not None else args.num_seeds


def _add_eval(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="throughput against agents for NORL and the learned planners",
        description="Run the scenario for every method (norl = causal_pibt, and each "
        "learned planner with a checkpoint for this map and model) at every agent count; "
        "print a table, write JSON, a PNG curve and per-method wait heatmaps.",
    )
    p.add_argument("scenario", metavar="SCENARIO.toml", help="map, model, steps and seeds")
    p.add_argument("--methods", nargs="+", help=f"{' '.join(EVAL_METHODS)} (default: all found)")
    p.add_argument(
        "--agents", type=int, nargs="+", help="agent counts (default: 32 to 320 in steps of 32)"
    )
    p.add_argument(
        "--checkpoints",
        metavar="DIR",
        default="models/policies",
        help="where to look for checkpoints (default: %(default)s)",
    )
    p.add_argument(
        "--checkpoint",
        action="append",
        default=[],
        metavar="METHOD=PATH",
        help="use this checkpoint for a method, or add a curve LABEL=PATH that runs the "
        "checkpoint in the planner it was trained for (e.g. "
        "nvcs=models/policies/ablations/small_warehouse-nvcs; repeatable)",
    )
    p.add_argument(
        "--graph",
        metavar="GUIDANCE",
        help="run every method under this graph instead of its own: uniform, expert, a .npy "
        "file or a checkpoint (its graph); learned methods keep their agent policies",
    )
    p.add_argument("--steps", type=int, metavar="T", help="override [run] steps")
    _add_set(p, "e.g. planner.guidance=expert")
    _add_seed_flags(p, "e.g. --seeds $(seq 5000 5127), seeds no training used")
    p.add_argument("--json", metavar="PATH", help="write the curves as JSON")
    _add_results(p, "point")
    p.add_argument("--jobs", type=int, metavar="J",
                   help="points run in parallel processes ([run] jobs; default 1)")  # fmt: skip
    _add_ray(p, "point")
    p.add_argument("--png", metavar="PATH.png", help="draw throughput against agents")
    p.add_argument(
        "--timeline",
        metavar="PATH.png",
        help="draw throughput per window against time per method, at the scenario's agents",
    )
    _add_time_course(p)
    p.add_argument("--heatmaps", metavar="DIR", help="wait heatmap per method (scenario agents)")
    _add_quiet(p, "no progress bar and no table")
    p.set_defaults(func=cmd_eval)


def _add_bench(sub: argparse._SubParsersAction) -> None:
    try:
        from sjrl import bench
    except ModuleNotFoundError as err:
        if err.name != "sjrl.bench":
            raise  # a dependency of bench is missing: that is a bug worth seeing
        return
    p = sub.add_parser("bench", help="benchmarks (see BENCHMARKS.md)", description=bench.__doc__)
    bench.add_arguments(p)
    _add_quiet(p, "print nothing but errors (the figures go to --json)")
    p.set_defaults(func=bench.main)


# Commands -------------------------------------------------------------------------------


def cmd_run(args: argparse.Namespace) -> int:
    from sjrl import gate, runner

    scenario = _run_scenario(args)
    # Read everything that can be wrong before spending minutes on a run.
    baseline = _read_baseline(args)
    outputs = list(vars(scenario.output).values())  # every [output] file
    for path in [*outputs, Path(args.save_baseline) if args.save_baseline else None]:
        if path is not None:
            _check_writable(path)
    results_path = _results_path(args)
    setup = _prepare_run(scenario, args, baseline)
    out = scenario.output
    # The first seed writes the per-run files; it keeps its grid history (memory that
    # grows with the run) only for the trace and the LoRR document.
    keep_trace = out.trace is not None or out.lorr is not None
    writes = keep_trace or out.poses is not None or out.record is not None
    results = _open_results(results_path, runner.results_config(scenario, setup), args.resume)
    summary = runner.run_scenario(
        scenario, progress=not args.quiet, keep_trace_of_first_seed=keep_trace, setup=setup,
        results=results, outputs_of_first_seed=writes,
    )  # fmt: skip
    if not args.quiet:
        print(runner.format_summary(summary))
    written = _write_run_outputs(scenario, setup, summary)
    if results is not None:
        written.append(("results", results.path))
    code = EXIT_OK
    if baseline is not None:
        result = gate.check_baseline(summary, baseline, args.tolerance, args.sigmas)
        print(result.line)
        code = EXIT_OK if result.passed else EXIT_GATE
    if args.save_baseline:
        document = gate.make_baseline(
            summary,
            relative=gate.DEFAULT_RELATIVE if args.tolerance is None else args.tolerance,
            sigmas=gate.DEFAULT_SIGMAS if args.sigmas is None else args.sigmas,
        )
        _write_json(Path(args.save_baseline), document)
        written.append(("baseline", Path(args.save_baseline)))
    if not args.quiet:
        for what, path in written:
            print(f"wrote {what}: {path}")
    return code


def _run_scenario(args: argparse.Namespace):
    """The scenario of ``sjrl run`` (the file or the embedded default) with its flags."""
    from sjrl.scenario import FLAG_KEYS, load_scenario, parse_setting

    if args.scenario is None:
        scenario = default_scenario()
    elif Path(args.scenario).suffix.lower() == ".json":
        scenario = problem_scenario(args.scenario)
    else:
        scenario = load_scenario(args.scenario)
    flags = {flag: getattr(args, flag) for flag in FLAG_KEYS
             if flag not in ("seeds", "backend", "ray_address")}  # fmt: skip
    flags.update(_ray_overrides(args))
    settings = [parse_setting(text) for text in args.set]
    return scenario.with_settings(settings).with_overrides(seeds=_seeds(args), **flags)


def _read_baseline(args: argparse.Namespace) -> dict[str, Any] | None:
    """The ``--baseline`` file (None without one), after checking the gate's tolerances."""
    from sjrl import gate

    for value, what in ((args.tolerance, "--tolerance"), (args.sigmas, "--sigmas")):
        if value is not None and not value >= 0:
            raise UsageError(f"{what}: must be a non-negative number, got {value}")
    if args.tolerance is not None and args.tolerance >= 1:
        raise UsageError(f"--tolerance: must be below 1 (a fraction), got {args.tolerance}")
    return gate.read_baseline(args.baseline) if args.baseline else None


def _prepare_run(scenario, args: argparse.Namespace, baseline: dict[str, Any] | None):
    """``runner.prepare`` with errors that name the flag which caused them."""
    from sjrl import gate, runner

    try:
        with _input_stage():
            setup = runner.prepare(scenario)
    except ScenarioError as err:
        # Too many agents for the map: blame the flag that made it so, if any.
        flag = "--agents" if args.agents is not None else "--map" if args.map else None
        if err.table == "agents" and flag is not None:
            raise UsageError(f"{flag}: {err.reason}") from None
        raise
    if baseline is not None:
        reason = gate.baseline_mismatch(runner.describe(scenario, setup), baseline)
        if reason is not None:
            raise UsageError(f"--baseline {args.baseline}: {reason}")
    if scenario.execution.mode != "physics" and (scenario.output.poses or scenario.output.record):
        raise UsageError('--poses and --record need [execution] mode = "physics"')
    if scenario.output.lorr is not None and scenario.model not in LORR_MODELS:
        raise UsageError(f"--lorr: a LoRR output file holds rotation plans (MAPF_T); run "
                         f"--model {' or '.join(LORR_MODELS)}, not {scenario.model}")  # fmt: skip
    return setup


def _write_run_outputs(scenario, setup, summary: dict[str, Any]) -> list[tuple[str, Path]]:
    """Write the run's trace, JSON summary and heatmap; (what, path) of every file."""
    from sjrl import runner

    out, first = scenario.output, summary["first_seed"]
    written = []
    if out.trace is not None:
        from sjrl.trace import write_trace

        written.append(("trace", write_trace(first["trace"], out.trace)))
    if out.json is not None:
        _write_json(out.json, runner.summary_json(summary))
        written.append(("summary", out.json))
    if out.heatmap is not None:
        from sjrl.metrics import wait_heatmap

        path = wait_heatmap(setup.map, first["wait_count"], out.heatmap, model=scenario.model,
                            planner=scenario.planner.name)  # fmt: skip
        written.append(("heatmap", path))
    if out.timeline is not None:
        from sjrl.timecourse import plot_timeline

        per_seed = summary["time_course"]["windows"]["per_seed"]
        series = {f"seed {s}": w for s, w in zip(summary["seeds"], per_seed, strict=True)}
        title = (f"{summary['scenario']}: {summary['model']} + {summary['planner']}, "
                 f"{summary['agents']} agents")  # fmt: skip
        path = plot_timeline(series, summary["time_course"]["window"], title, out.timeline)
        written.append(("timeline", path))
    if out.lorr is not None:
        from sjrl.lorr import write_document

        written.append(("LoRR output", write_document(first["lorr"], out.lorr)))
    # The executor wrote these while it ran.
    written += [(what, getattr(out, what)) for what in ("poses", "record") if getattr(out, what)]
    return written


def cmd_execute(args: argparse.Namespace) -> int:
    from sjrl import execute
    from sjrl.scenario import load_scenario, parse_setting

    settings = [parse_setting(text, execute.PHYSICS_TABLES) for text in args.set]
    for flag, table, key, value in (
        ("--fidelity", "robot", "fidelity", args.fidelity),
        ("--dispatch", "execution", "dispatch", args.dispatch),
        ("--disturbance", "disturbance", "level", args.disturbance),
    ):
        if value is not None:
            settings.append((f"{flag} {value}", table, key, value))
    base = default_scenario() if args.scenario is None else load_scenario(args.scenario)
    seeds = _seeds(args)
    if seeds is None and args.scenario is None:
        seeds = [0]  # one run, not the default scenario's three seeds
    outputs = {"summary": args.json, "poses": args.poses, "record": args.record}
    for path in outputs.values():
        if path:
            _check_writable(Path(path))
    with _input_stage():
        plan = execute.load_plan(args.plan, args.map, args.model)
    try:
        scenario = execute.plan_scenario(base, plan, settings, seeds, args.steps, args.window,
                                         args.warmup)  # fmt: skip
    except ScenarioError as err:
        if err.table == "run" and err.key in ("steps", "seeds", "window", "warmup"):
            raise UsageError(f"--{err.key}: {err.reason}") from None
        raise
    summary = execute.run_plan(
        plan,
        scenario,
        progress=not args.quiet,
        poses_path=Path(args.poses) if args.poses else None,
        record_path=Path(args.record) if args.record else None,
    )
    if args.json:
        _write_json(Path(args.json), summary)
    if not args.quiet:
        print(execute.format_summary(summary))
        for what, path in outputs.items():
            if path:
                print(f"wrote {what}: {path}")
    return EXIT_OK


def cmd_compare(args: argparse.Namespace) -> int:
    from sjrl import compare
    from sjrl.scenario import load_scenario, parse_setting

    if args.jobs < 1:
        raise UsageError(f"--jobs: must be a positive integer, got {args.jobs}")
    settings = [parse_setting(text) for text in args.set]
    scenario = load_scenario(args.scenario).with_settings(settings).with_overrides(
        agents=args.agents, steps=args.steps, seeds=_seeds(args), window=args.window,
        warmup=args.warmup, **_ray_overrides(args),
    )  # fmt: skip
    if args.pairs is None:  # the default pairs, unless only plans are compared
        pairs = () if args.plan else compare.DEFAULT_PAIRS
    else:
        pairs = tuple(compare.parse_pair(text) for text in args.pairs)
    sweep = compare.variants(scenario, pairs, tuple(args.modes), tuple(args.levels))
    with _input_stage():
        plans = [compare.load_plan(path, scenario) for path in args.plan]
    sweep += compare.plan_variants(scenario, plans, tuple(args.modes), tuple(args.levels))
    for path in (args.json, args.png):
        if path is not None:
            _check_writable(Path(path))
    results_path = _results_path(args)
    with _input_stage():
        from sjrl import runner

        if pairs:  # bad maps and too many agents fail here
            runner.prepare(sweep[0], warm_up=False)
    results = _open_results(results_path, compare.results_config(scenario), args.resume)
    document = compare.run_compare(scenario, sweep, jobs=args.jobs, progress=not args.quiet,
                                   results=results)  # fmt: skip
    if not args.quiet:
        print(compare.format_table(document))
    if args.json:
        _write_json(Path(args.json), document)
    if args.png:
        compare.plot(document, args.png)
    return EXIT_OK


def cmd_train(args: argparse.Namespace) -> int:
    import dataclasses

    from sjrl.scenario import load_scenario, parse_setting

    settings = [parse_setting(text) for text in args.set]
    scenario = load_scenario(args.scenario).with_settings(settings)
    if args.method:
        scenario = dataclasses.replace(
            scenario, train=dataclasses.replace(scenario.train, method=args.method)
        )
    ray = {k: v for k, v in _ray_overrides(args).items() if v is not None}
    if ray:
        scenario = dataclasses.replace(scenario, train=dataclasses.replace(scenario.train, **ray))
    if args.iterations is not None and args.iterations < 1:
        raise UsageError(f"--iterations: must be a positive integer, got {args.iterations}")
    if args.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise UsageError("--device cuda: no CUDA device on this machine")
        raise UsageError("--device cuda: training runs on the CPU in this version")
    method = scenario.train.method
    out = Path(args.out) if args.out else scenario.train.out
    if out is None:
        out = Path("models/policies") / f"{scenario.name}-{method}"
    _check_writable(out.with_suffix(".json"))
    from sjrl.learn.train import train

    with _input_stage():
        result = train(scenario, out, args.iterations, args.resume, progress=not args.quiet)
    if not args.quiet:
        last = result["log"][-1] if result["log"] else {}
        figure = last.get("charts/throughput", last.get("best"))
        print(f"trained {method}: {len(result['log'])} log rows, last throughput {figure}")
        print(f"wrote checkpoint: {out}.pt, {out}.json; log: {out}.csv")
    return EXIT_OK


def cmd_eval(args: argparse.Namespace) -> int:
    from sjrl import evaluate
    from sjrl.scenario import load_scenario, parse_setting

    settings = [parse_setting(text) for text in args.set]
    scenario = load_scenario(args.scenario).with_settings(settings).with_overrides(
        steps=args.steps, seeds=_seeds(args), window=args.window, warmup=args.warmup,
        stop_on_gridlock=args.stop_on_gridlock, jobs=args.jobs, **_ray_overrides(args),
    )  # fmt: skip
    if args.graph is not None:
        try:
            scenario = evaluate.under_graph(scenario.with_overrides(guidance=args.graph))
        except ScenarioError as err:
            raise UsageError(f"--graph: {err.reason}") from None
    explicit = {}
    for item in args.checkpoint:
        method, sep, path = item.partition("=")
        if not sep or not path:
            raise UsageError(f"--checkpoint: expected METHOD=PATH or LABEL=PATH, got {item!r}")
        explicit[method] = Path(path)
    agents = tuple(args.agents) if args.agents else evaluate.DEFAULT_AGENTS
    if min(agents) < 1:
        raise UsageError(f"--agents: counts must be positive, got {min(agents)}")
    with _input_stage():
        methods, skipped = evaluate.choose_methods(
            scenario, tuple(args.methods) if args.methods else None, Path(args.checkpoints),
            explicit,
        )  # fmt: skip
    for path in (args.json, args.png, args.timeline):
        if path is not None:
            _check_writable(Path(path))
    results_path = _results_path(args)
    results = _open_results(results_path, evaluate.results_config(scenario), args.resume)
    with _input_stage():
        document = evaluate.run_eval(
            scenario, methods, agents, Path(args.heatmaps) if args.heatmaps else None,
            progress=not args.quiet, results=results,
        )  # fmt: skip
    document["skipped_methods"] = skipped
    if not args.quiet:
        print(evaluate.format_table(document))
        if skipped:
            print(f"no checkpoint for this map and model: {', '.join(skipped)}")
        if document["skipped_agents"]:
            print(f"more agents than free cells, skipped: {document['skipped_agents']}")
    if args.json:
        _write_json(Path(args.json), document)
    if args.png:
        evaluate.plot(document, args.png)
    if args.timeline:
        evaluate.plot_timelines(document, scenario.agents.count, args.timeline)
    return EXIT_OK


def cmd_map(args: argparse.Namespace) -> int:
    from sjrl.grid import load_map

    with _input_stage():
        m = load_map(args.spec)
    if not args.quiet:
        print("\n".join(m.grid_lines()) if args.plain else m.render())
    print(
        f"{m.name}: {m.height}x{m.width}, {m.num_vertices} free cells, "
        f"{m.endpoints.size} endpoints (E), {m.stations.size} stations (S)"
    )
    return EXIT_OK


def cmd_validate(args: argparse.Namespace) -> int:
    from sjrl.execute import LORR_FORMAT, read_plan
    from sjrl.validate import trace_violations

    if args.limit < 1:
        raise UsageError(f"--limit: must be a positive integer, got {args.limit}")
    with _input_stage():
        trace = read_plan(args.trace, args.map, args.model)
    # LoRR's task rules are its scheduler's (docs/lorr.md): only the motion is sjrl's to check.
    tasks = trace.get("source_format") != LORR_FORMAT
    # One more than printed, so that "and more" is honest.
    try:
        violations = trace_violations(trace, limit=args.limit + 1, tasks=tasks)
    except (TypeError, KeyError, IndexError) as err:
        # Content of the wrong type or out of range that the checker did not anticipate:
        # the trace is invalid either way, and a CI job needs exit 1, not a traceback.
        violations = [f"malformed trace: {type(err).__name__}: {err}"]
    if not violations:
        if args.quiet:
            return EXIT_OK
        print(
            f"OK: {trace['num_agents']} agents, {trace['steps']} steps, "
            f"throughput {float(trace['throughput']):.4f}"
        )
        return EXIT_OK
    more = " (and more)" if len(violations) > args.limit else ""
    print(f"INVALID: {args.trace}: first {min(len(violations), args.limit)} violations{more}:")
    for line in violations[: args.limit]:
        print(f"  {line}")
    return EXIT_INVALID


# Output helpers -------------------------------------------------------------------------


def _results_path(args: argparse.Namespace) -> Path | None:
    """The results file: ``--results``, else X.jsonl next to ``--json X.json``; None
    without either. ``--resume`` needs one."""
    if args.results is not None:
        path = Path(args.results) if args.results else None
    else:
        path = Path(args.json).with_suffix(".jsonl") if args.json else None
    if args.resume and path is None:
        raise UsageError("--resume: no results file to resume from; give --results PATH.jsonl "
                         "(or --json X.json, whose results file is X.jsonl)")  # fmt: skip
    if path is not None:
        if args.json and path == Path(args.json):
            raise UsageError(f"--results {path}: the same file as --json; give another")
        _check_writable(path)
    return path


def _open_results(path: Path | None, config: dict[str, Any], resume: bool):
    """The results file of a sweep of configuration ``config`` (None without a path)."""
    from sjrl.results import ResultsFile, config_digest

    return None if path is None else ResultsFile(path, config_digest(config), resume)


def _check_writable(path: Path) -> None:
    """Fail early (before the run) when an output cannot be written."""
    if path.is_dir():
        raise UsageError(f"output path is a directory: {path}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(f"cannot create folder for {path}: {err.strerror}") from None


def _write_json(path: Path, document: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(document, indent=2) + "\n")


# Entry point ----------------------------------------------------------------------------

# glibc's mallopt parameters and the values the command line sets (see keep_freed_memory).
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
KEEP_MMAP_BELOW, KEEP_TRIM_BELOW = 32 << 20, 64 << 20


def keep_freed_memory() -> bool:
    """Have glibc keep freed memory for reuse instead of handing it back to the OS; True
    where it was set. The agent network frees and re-allocates megabytes of activations
    every timestep, and faulting them in again cost 1.5-2 of 11 ms per timestep at 256
    agents (BENCHMARKS.md). The command line owns its process, so it sets this once
    (forked workers inherit it); the user's own ``MALLOC_MMAP_THRESHOLD_`` or
    ``MALLOC_TRIM_THRESHOLD_``, and any platform without glibc, are left alone."""
    if platform.libc_ver()[0] != "glibc" or any(
        name in os.environ for name in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")
    ):
        return False
    libc = ctypes.CDLL("libc.so.6")
    return bool(libc.mallopt(M_MMAP_THRESHOLD, KEEP_MMAP_BELOW)) and bool(
        libc.mallopt(M_TRIM_THRESHOLD, KEEP_TRIM_BELOW)
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (the console script exits with it)."""

    keep_freed_memory()
    parser = build_parser()
    try:
        args, unknown = parser.parse_known_args(argv)
    except UsageError as err:
        return _fail(str(err))
    except SystemExit as exit_:  # --help and --version
        return int(exit_.code or 0)
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    if unknown:  # point at the command's own help, which lists its flags
        flags = " ".join(unknown)
        return _fail(f"unrecognized arguments: {flags} (see 'sjrl {args.command} --help')")
    try:
        return int(args.func(args))
    except (UsageError, ScenarioError, MapError, GuidanceError, BaselineError, ProblemError) as err:
        return _fail(str(err))
    except PluginError as err:
        return _fail(str(err), code=EXIT_PLUGIN)
    except OSError as err:
        # Files that cannot be read or written: the environment, not a bug.
        where = f": {err.filename}" if err.filename else ""
        return _fail(f"{err.strerror or err}{where}")
    except KeyboardInterrupt:
        return _fail("interrupted", code=130)


@contextlib.contextmanager
def _input_stage():
    """Turn ValueErrors of input handling (reading maps, traces, guidance) into UsageError.

    Only around code that reads user input: a ValueError elsewhere (e.g. an IllegalMove
    from a planner) is a bug and keeps its traceback.
    """

    try:
        yield
    except (ScenarioError, MapError, GuidanceError, PluginError):
        raise  # already reported by main()
    except ValueError as err:
        raise UsageError(str(err)) from None


def _fail(message: str, code: int = EXIT_USAGE) -> int:
    print(f"sjrl: error: {' '.join(message.split())}", file=sys.stderr)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
