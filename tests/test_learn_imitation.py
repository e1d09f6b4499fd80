"""The SILLM-style standard-model baseline: imitation of PIBT, the sillm planner (CS-PIBT)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from sjrl import cli
from sjrl.episode import Episode
from sjrl.errors import ScenarioError
from sjrl.grid import generate
from sjrl.guidance import HeuristicTable
from sjrl.guidance import expert as guidance_expert
from sjrl.learn import imitation
from sjrl.learn.policy import AgentPolicy, load_trained
from sjrl.learn.train import train
from sjrl.scenario import load_scenario, parse_scenario
from sjrl.validate import trace_violations

# One thread, as sjrl train uses: on a busy 2-core machine torch's own threads make these
# tiny updates ten times slower.
torch.set_num_threads(1)

SCENARIO = """
[map]
generator = "warehouse:rows=1,cols=2"
[agents]
count = 8
[model]
name = "{model}"
[planner]
name = "{planner}"
guidance = "expert"
[run]
steps = 16
seeds = [100, 101]
[train]
method = "sillm"
iterations = 2
rollout_steps = 12
rollouts = 2
lr = 1e-3
"""


def write(tmp_path: Path, model: str = "standard") -> Path:
    path = tmp_path / "t.toml"
    planner = "pibt" if model == "standard" else "causal_pibt"
    path.write_text(SCENARIO.format(model=model, planner=planner))
    return path


@pytest.fixture(scope="module")
def tiny():
    """A tiny warehouse, its expert graph and table, and one expert rollout's data."""
    torch.manual_seed(0)
    map_ = generate("warehouse:rows=1,cols=2")
    w = guidance_expert(map_)
    heuristic = HeuristicTable(map_, w, rotations=False)
    policy = AgentPolicy(map_)
    policy.actor.eval()
    roll = imitation.rollout(map_, 8, 24, 0, policy, w, heuristic, learner_acts=False)
    return {"map": map_, "w": w, "heuristic": heuristic, "roll": roll}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sillm")
    scenario = load_scenario(write(tmp))
    out = tmp / "ck" / "s"
    result = train(scenario, out, progress=False)
    return {"tmp": tmp, "out": out, "result": result, "scenario": scenario}


def test_expert_labels_are_the_actions_pibt_took(tiny):
    map_, roll = tiny["map"], tiny["roll"]
    data = roll.data
    assert len(data) == 24 and data.samples == 24 * 8
    labels = np.stack(data.labels)
    assert labels.min() >= 0 and labels.max() <= 4
    # A label is always a valid candidate, and the expert moved (not only waited).
    mask = np.stack(data.mask)
    assert np.take_along_axis(mask, labels[..., None], axis=-1).all()
    assert (labels != 4).mean() > 0.3
    # The expert's rollout is PIBT's own run: same throughput as PIBT alone.
    pibt = Episode.start(map_, "standard", 8, 0, "pibt", tiny["heuristic"], tiny["w"]).run(24)
    assert roll.throughput == pibt.world.throughput


def test_imitation_learns_the_expert(tiny):
    """Trained on expert demonstrations, the net agrees with the expert on most of them,
    more often than the untrained policy (the heuristic prior alone) does."""
    torch.manual_seed(1)
    map_, data = tiny["map"], tiny["roll"].data
    policy = AgentPolicy(map_)
    policy.actor.eval()
    before = imitation.accuracy(policy, data)
    optimizer = torch.optim.Adam(policy.actor.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(0)
    metrics = imitation.imitation_update(policy, optimizer, data, gen, epochs=30, batch_steps=8)
    after = imitation.accuracy(policy, data)
    assert after >= 0.95, (before, after)
    assert after > before
    assert metrics["losses/cross_entropy"] < 0.3


def test_sillm_planner_is_legal_and_deterministic(tiny):
    map_, w, heuristic = tiny["map"], tiny["w"], tiny["heuristic"]
    torch.manual_seed(2)
    policy = AgentPolicy(map_)
    policy.actor.eval()

    def trace():
        episode = Episode.start(map_, "standard", 8, 3, "sillm", heuristic, w, policy)
        assert episode.planner.name == "sillm"
        return episode.run(30).world.to_trace()

    first = trace()
    assert trace_violations(first) == []
    assert first == trace()
    assert first["throughput"] > 0


def test_sillm_is_for_the_standard_model_only(tmp_path):
    with pytest.raises(ScenarioError, match="sillm learns the standard model"):
        train(load_scenario(write(tmp_path, model="r2")), tmp_path / "x", progress=False)
    (tmp_path / "p.json").write_text("{}")
    data = {
        "map": {"generator": "warehouse:rows=1,cols=2"},
        "agents": {"count": 4},
        "model": {"name": "r2"},
        "planner": {"name": "sillm", "checkpoint": str(tmp_path / "p")},
    }
    with pytest.raises(ScenarioError, match="sillm"):
        parse_scenario(data, None, Path("."))


def test_train_writes_checkpoint_metadata_and_log(trained):
    out, scenario = trained["out"], trained["scenario"]
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["method"] == "sillm" and meta["model"] == "standard" and meta["agents"] == 8
    assert meta["expert"] == "pibt" and meta["expert_guidance"] == "expert"
    assert meta["training_seeds"] == [0, 1, 2, 3]
    assert meta["samples"] == 2 * 2 * 12 * 8
    assert meta["command"].startswith("sjrl")
    with out.with_suffix(".csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["charts/actor"] for r in rows] == ["expert", "learner"]
    assert all(0 <= float(r["charts/train_accuracy"]) <= 1 for r in rows)
    # The checkpoint carries the expert's graph and a policy for this map and model.
    graph, policy = load_trained(out, load_map_of(scenario), "standard")
    assert np.array_equal(graph, guidance_expert(load_map_of(scenario)))
    assert isinstance(policy, AgentPolicy)


def load_map_of(scenario):
    from sjrl.grid import load_map

    return load_map(scenario.map.spec())


def test_train_resumes_where_it_stopped(trained, tmp_path):
    scenario = trained["scenario"]
    out = tmp_path / "r"
    train(scenario, out, iterations=1, progress=False)
    resumed = train(scenario, out, iterations=2, resume=True, progress=False)
    straight = trained["result"]["log"]
    assert [row["iteration"] for row in resumed["log"]] == [1, 2]
    for a, b in zip(resumed["log"], straight, strict=True):
        assert a["charts/throughput"] == b["charts/throughput"]
        assert a["charts/agreement"] == b["charts/agreement"]
        assert a["losses/cross_entropy"] == pytest.approx(b["losses/cross_entropy"], rel=1e-5)


def test_sillm_runs_from_the_cli_with_its_checkpoint(trained, capsys):
    scen, out = trained["tmp"] / "t.toml", trained["out"]
    summary = trained["tmp"] / "run.json"
    code = cli.main(["run", str(scen), "--planner", "sillm", "--checkpoint", str(out),
                     "--quiet", "--json", str(summary)])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    document = json.loads(summary.read_text())
    assert document["planner"] == "sillm" and document["model"] == "standard"
    assert document["seeds"] == [100, 101]
    assert document["guidance"] == str(out)  # the checkpoint's graph: the expert's
    # Under the r2 model the checkpoint (standard) is refused in one line.
    code = cli.main(["run", str(scen), "--planner", "sillm", "--model", "r2",
                     "--checkpoint", str(out), "--quiet"])  # fmt: skip
    assert code == 2
