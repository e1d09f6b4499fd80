"""The Ray backend (sjrl.pool): the figures of the process pool, and nothing lost when a
Ray worker dies mid-sweep.

One local Ray instance (2 CPUs) serves the whole module; its workers find this folder
(the plug-in planner below) on PYTHONPATH and the heuristic cache in a temporary folder.
Without Ray installed only the missing-Ray error is tested.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import PHYSICS, assert_one_line_error, run_cli
from test_results import figures, keys

from sjrl import runner
from sjrl.errors import UsageError
from sjrl.planners import make_planner
from sjrl.pool import RAY_MISSING, Backend, map_units, worker_map
from sjrl.results import ResultsFile, config_digest
from sjrl.scenario import load_scenario

# Set for the Ray workers only: where KillOnce leaves its marker.
MARKER_ENV = "SJRL_TEST_KILL_MARKER"
KILLED_SEED, KILL_AT = 2, 10
FOUR_SEEDS = ("--seeds", 0, 1, 2, 3)


class KillOnce:
    """A plug-in planner: causal_pibt, except that in a Ray worker seed 2 kills its own
    process at timestep 10, the first time only (it leaves a marker file first)."""

    models = ("r2",)

    def __init__(self, world, heuristic, guidance, seed):
        self.seed = seed
        self.inner = make_planner("causal_pibt", world, heuristic, guidance, seed)

    def plan(self, world, proposals):
        marker = os.environ.get(MARKER_ENV)
        now = self.seed == KILLED_SEED and world.t == KILL_AT
        if now and marker and not Path(marker).exists():
            Path(marker).touch()
            os.kill(os.getpid(), signal.SIGKILL)
        return self.inner.plan(world)


KILL_ONCE = f"{__name__}:KillOnce"


@pytest.fixture(scope="module")
def ray_session(tmp_path_factory):
    """A local Ray instance for the module; yields the kill marker's path."""
    ray = pytest.importorskip("ray")
    base = tmp_path_factory.mktemp("ray")
    path = os.pathsep.join(p for p in (str(Path(__file__).parent),
                                       os.environ.get("PYTHONPATH")) if p)  # fmt: skip
    env = {"PYTHONPATH": path, "SJRL_CACHE_DIR": str(base / "cache"),
           MARKER_ENV: str(base / "killed")}  # fmt: skip
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             logging_level=logging.WARNING, runtime_env={"env_vars": env})  # fmt: skip
    yield base / "killed"
    ray.shutdown()


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("SJRL_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


def summary(capsys, *argv) -> dict:
    code, _, err = run_cli(capsys, *argv, "-q")
    assert code == 0, err
    json_path = Path(argv[argv.index("--json") + 1])
    return json.loads(json_path.read_text())


# Without Ray ----------------------------------------------------------------------------


def test_ray_missing_is_a_one_line_error(capsys, tiny, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` fails as if not installed
    code, _, err = run_cli(capsys, "run", tiny, "--ray", "-q")
    assert_one_line_error(code, err, RAY_MISSING)
    assert "pip install 'sjrl[ray]'" in RAY_MISSING
    code, _, err = run_cli(capsys, "run", tiny, "--set", 'run.backend="ray"', "-q")
    assert_one_line_error(code, err, "needs Ray")


def test_a_backend_must_be_known(capsys, tiny):
    code, _, err = run_cli(capsys, "run", tiny, "--set", 'run.backend="dask"', "-q")
    assert_one_line_error(code, err, "run.backend", "local, ray", "dask")
    with pytest.raises(ValueError, match="backend must be one of local, ray"):
        Backend("dask")


# The pool on Ray ------------------------------------------------------------------------


def _tenfold(unit: int) -> int:
    if unit < 0:
        raise UsageError(f"unit {unit} is negative")
    return unit * 10


def test_map_units_on_ray_returns_units_in_order_and_reports_each_once(ray_session):
    finished = []
    results = map_units(_tenfold, [3, 1, 2, 0], 2, on_result=lambda i, r: finished.append(i),
                        backend=Backend("ray"))  # fmt: skip
    assert results == [30, 10, 20, 0]
    assert sorted(finished) == [0, 1, 2, 3]
    with worker_map(2, Backend("ray")) as map_fn:
        assert map_fn(_tenfold, [2, 1]) == [20, 10]
        assert map_fn(_tenfold, range(3)) == [0, 10, 20]


def test_a_units_own_error_comes_back_as_itself(ray_session):
    with pytest.raises(UsageError, match="unit -1 is negative"):
        map_units(_tenfold, [1, -1, 2], 2, backend=Backend("ray"))


def test_an_address_where_nothing_listens_is_a_one_line_error(ray_session, tiny):
    # A process of its own: this one's Ray session would be used whatever the address.
    command = [sys.executable, "-m", "sjrl", "run", str(tiny), "--ray", "127.0.0.1:1", "-q"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert_one_line_error(done.returncode, done.stderr, "127.0.0.1:1", "no Ray cluster answers")


# The same figures -------------------------------------------------------------------------


def test_a_ray_sweep_gives_the_figures_of_the_process_pool(ray_session, capsys, tiny, tmp_path):
    run = ["run", tiny, *FOUR_SEEDS]
    local = summary(capsys, *run, "--jobs", 2, "--json", tmp_path / "local.json")
    on_ray = summary(capsys, *run, "--ray", "--json", tmp_path / "ray.json")
    assert figures(on_ray) == figures(local)
    assert on_ray["seeds"] == [0, 1, 2, 3] and len(on_ray["throughput"]["per_seed"]) == 4
    assert sorted(keys(tmp_path / "ray.jsonl")) == [0, 1, 2, 3]


def test_the_scenario_key_runs_on_ray_and_jobs_do_not_change_the_figures(
    ray_session, capsys, tiny, tmp_path
):
    tiny.write_text(tiny.read_text() + 'backend = "ray"\njobs = 2\n')
    assert load_scenario(tiny).run.pool == Backend("ray")
    one = summary(capsys, "run", tiny, "--jobs", 1, "--json", tmp_path / "one.json")
    two = summary(capsys, "run", tiny, "--json", tmp_path / "two.json")
    assert figures(one) == figures(two)


def test_eval_and_compare_on_ray_give_their_local_documents(ray_session, capsys, tiny, tmp_path):
    sweep = ["eval", tiny, "--methods", "norl", "--agents", 8, 4, "--num-seeds", 2]
    local = summary(capsys, *sweep, "--json", tmp_path / "el.json")
    on_ray = summary(capsys, *sweep, "--ray", "--jobs", 2, "--json", tmp_path / "er.json")
    assert figures(on_ray) == figures(local)
    points = sorted((k["method"], k["agents"]) for k in keys(tmp_path / "er.jsonl"))
    assert points == [("norl", 4), ("norl", 8)]
    scen = tmp_path / "s.toml"
    scen.write_text(PHYSICS)
    sweep = ["compare", scen, "--pairs", "r2", "--modes", "adg", "timed", "--levels", "none",
             "--set", "robot.fidelity=ticks"]  # fmt: skip
    local = summary(capsys, *sweep, "--json", tmp_path / "cl.json")
    on_ray = summary(capsys, *sweep, "--ray", "--json", tmp_path / "cr.json")
    assert figures(on_ray) == figures(local)
    assert len(on_ray["variants"]) == 2


TRAIN = """
[map]
generator = "warehouse:rows=1,cols=2"
[agents]
count = 6
[train]
method = "serl"
iterations = 2
rollout_steps = 8
lr = 1e-3
popsize = 4
workers = 2
"""


def test_training_scores_graphs_as_ray_tasks_with_the_same_log(ray_session, tmp_path):
    from sjrl.learn.train import train

    path = tmp_path / "t.toml"
    path.write_text(TRAIN)
    local = train(load_scenario(path), tmp_path / "local", progress=False)
    path.write_text(TRAIN + 'backend = "ray"\n')
    assert load_scenario(path).train.pool == Backend("ray")
    on_ray = train(load_scenario(path), tmp_path / "ray", progress=False)
    for figure in ("charts/throughput", "charts/throughput_best_sample"):
        assert [r[figure] for r in on_ray["log"]] == [r[figure] for r in local["log"]]


def test_bench_large_runs_each_case_as_a_ray_task(ray_session, tmp_path, capsys):
    from sjrl import bench, cli

    for name in bench.LARGE_MAPS:
        (tmp_path / f"{name}.map").write_text(
            "type octile\nheight 6\nwidth 8\nmap\n" + "........\n" * 6
        )
    out = tmp_path / "large.json"
    args = ["--maps", str(tmp_path), "--large-agents", "4", "--large-steps", "5", "--ray"]
    assert cli.main(["bench", "--suite", "large", *args, "--cpu", "-1", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["large"]
    assert [(r["map"], r["agents"]) for r in rows] == [(name, 4) for name in bench.LARGE_MAPS]
    assert all(r["steps"] == 5 and r["peak_rss_mb"] > 0 for r in rows)
    assert "first step" in capsys.readouterr().out


# Nothing lost -----------------------------------------------------------------------------


def test_a_killed_ray_worker_is_retried_and_every_seed_is_kept_once(
    ray_session, capsys, tiny, tmp_path
):
    ray_session.unlink(missing_ok=True)
    run = ["run", tiny, "--planner", KILL_ONCE, *FOUR_SEEDS]
    local = summary(capsys, *run, "--jobs", 2, "--json", tmp_path / "local.json")
    on_ray = summary(capsys, *run, "--ray", "--json", tmp_path / "ray.json")
    assert ray_session.exists()  # seed 2's worker was killed ...
    assert sorted(keys(tmp_path / "ray.jsonl")) == [0, 1, 2, 3]  # ... and ran again, once
    assert figures(on_ray) == figures(local)


def test_without_retries_a_killed_worker_fails_the_sweep_and_resume_completes_it(
    ray_session, capsys, tiny, tmp_path
):
    ray_session.unlink(missing_ok=True)
    scenario = load_scenario(tiny).with_overrides(planner=KILL_ONCE, seeds=[0, 1, 2, 3])
    setup = runner.prepare(scenario)
    path = tmp_path / "r.jsonl"
    results = ResultsFile(path, config_digest(runner.results_config(scenario, setup)))
    with pytest.raises(UsageError, match="Ray worker died running a seed.*--resume"):
        runner.run_scenario(scenario, setup=setup, results=results,
                            backend=Backend("ray", max_retries=0))  # fmt: skip
    assert ray_session.exists()
    kept = keys(path)
    assert kept and KILLED_SEED not in kept and len(set(kept)) == len(kept)
    run = ["run", tiny, "--planner", KILL_ONCE, *FOUR_SEEDS]
    resumed = summary(capsys, *run, "--ray", "--results", path, "--resume",
                      "--json", tmp_path / "resumed.json")  # fmt: skip
    assert sorted(keys(path)) == [0, 1, 2, 3]  # every seed once: none ran twice
    local = summary(capsys, *run, "--jobs", 2, "--json", tmp_path / "local.json")
    assert figures(resumed) == figures(local)
