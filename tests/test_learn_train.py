"""End to end: sjrl train (sarl, cmaes), checkpoints, learned planners in sjrl run."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from sjrl import cli
from sjrl.grid import Map, generate
from sjrl.guidance import HeuristicTable, uniform
from sjrl.guidance import expert as guidance_expert
from sjrl.learn import checkpoint as ckpt
from sjrl.learn.policy import AgentPolicy, load_trained
from sjrl.learn.train import train
from sjrl.planners import make_planner
from sjrl.scenario import load_scenario
from sjrl.validate import joint_move_violations, trace_violations
from sjrl.world import World

SCENARIO = """
[map]
generator = "warehouse:rows=1,cols=2"
[agents]
count = 6
[run]
steps = 12
seeds = 2
[train]
method = "{method}"
iterations = 2
rollout_steps = 8
lr = 1e-3
popsize = 4
"""


def write(tmp_path: Path, method: str = "sarl") -> Path:
    path = tmp_path / "t.toml"
    path.write_text(SCENARIO.format(method=method))
    return path


@pytest.fixture(scope="module")
def sarl(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sarl")
    scenario = load_scenario(write(tmp))
    out = tmp / "ck" / "s"
    result = train(scenario, out, progress=False)
    return {"tmp": tmp, "out": out, "result": result, "scenario": scenario}


def test_sarl_writes_checkpoint_and_log(sarl):
    out = sarl["out"]
    assert out.with_suffix(".pt").is_file() and out.with_suffix(".json").is_file()
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["method"] == "sarl" and meta["model"] == "r2" and meta["agents"] == 6
    with out.with_suffix(".csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == [1, 2]
    assert {"losses/policy", "losses/value", "charts/throughput"} <= rows[0].keys()
    assert all(np.isfinite(float(r["losses/value"])) for r in rows)


def test_sarl_resume_continues_where_it_stopped(sarl):
    scenario, out = sarl["scenario"], sarl["out"]
    result = train(scenario, out, iterations=3, resume=True, progress=False)
    assert [row["iteration"] for row in result["log"]] == [1, 2, 3]
    # The first two rows come from the state file, unchanged.
    assert result["log"][:2] == sarl["result"]["log"][:2]
    # The metadata records the iterations that ran, not the scenario's 2.
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["iterations"] == meta["train"]["iterations"] == 3


def test_sarl_is_deterministic_by_seed(tmp_path, sarl):
    again = train(sarl["scenario"], tmp_path / "again", progress=False)
    for a, b in zip(again["log"], sarl["result"]["log"], strict=True):
        assert a["charts/throughput"] == b["charts/throughput"]
        assert a["losses/policy"] == pytest.approx(b["losses/policy"], rel=1e-5, abs=1e-7)


def test_checkpoint_mismatch_is_a_clear_error(sarl):
    other_map = generate("warehouse:rows=1,cols=3")
    with pytest.raises(ckpt.CheckpointError, match="trained on map"):
        load_trained(sarl["out"], other_map, "r2")
    same_map = generate("warehouse:rows=1,cols=2")
    with pytest.raises(ckpt.CheckpointError, match="trained for model 'r2', not 'robust'"):
        load_trained(sarl["out"], same_map, "robust")
    with pytest.raises(ckpt.CheckpointError, match="not found"):
        load_trained(sarl["tmp"] / "nope", same_map, "r2")
    guidance, policy = load_trained(sarl["out"], same_map, "r2")
    assert guidance is None and isinstance(policy, AgentPolicy)


def _stay_checkpoint(sarl, folder: Path) -> Path:
    """The sarl checkpoint with its actor rewired to propose "stay" (choice 4) for every agent,
    by a margin no heuristic prior can undo."""
    import torch

    trained = ckpt.load(sarl["out"])
    _, policy = load_trained(sarl["out"], generate("warehouse:rows=1,cols=2"), "r2")
    last = policy.actor.head[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([0.0, 0.0, 0.0, 0.0, 1e4]))
    stem = folder / "stay"
    ckpt.save(stem, ckpt.Checkpoint(trained.meta, agent_state=policy.actor.state_dict()))
    return stem


def test_learned_planner_runs_from_the_cli(sarl, capsys, tmp_path):
    def run(name: str, checkpoint: Path | None, out: str) -> dict:
        scen = tmp_path / f"{out}.toml"
        table = f'[planner]\nname = "{name}"\n'
        if checkpoint is not None:
            table += f'checkpoint = "{checkpoint}"\n'
        scen.write_text(SCENARIO.format(method="sarl") + table)
        path = tmp_path / f"{out}.json"
        assert cli.main(["run", str(scen), "--quiet", "--json", str(path)]) == 0, (
            capsys.readouterr().err
        )
        return json.loads(path.read_text())

    def figures(summary: dict) -> dict:
        return {k: summary[k]["per_seed"] for k in ("throughput", "finished", "mpd")}

    trained = run("sarl", sarl["out"], "trained")
    assert trained["planner"] == "sarl" and trained["seeds"] == [0, 1]
    assert figures(run("sarl", sarl["out"], "again")) == figures(trained)  # deterministic
    # The checkpoint's policy drives the run: one that proposes "stay" everywhere keeps every
    # agent in place (no goal, all waiting), where the policy-free causal_pibt finishes goals
    # on the same seeds.
    stay = run("sarl", _stay_checkpoint(sarl, tmp_path), "stay")
    plain = run("causal_pibt", None, "plain")
    assert stay["finished"]["per_seed"] == [0, 0]
    assert stay["wait_fraction"]["per_seed"] == [1.0, 1.0]
    assert all(n > 0 for n in plain["finished"]["per_seed"])
    assert all(n > 0 for n in trained["finished"]["per_seed"])
    assert plain["wait_fraction"]["mean"] < 1.0


class RecordingPolicy(AgentPolicy):
    """An untrained agent policy that remembers what it proposed, and to whom."""

    def __init__(self, map_: Map):
        super().__init__(map_)
        self.calls: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def greedy(self, world, planner):
        proposals = super().greedy(world, planner)
        self.calls.append((world.pos.copy(), planner.free(world).copy(), proposals.copy()))
        return proposals


def test_untrained_policy_inside_causal_pibt_stays_legal():
    m = Map.from_text("......\n.@@.@.\n......\n.@..@.\n......")
    world = World(m, "r2", 8, seed=3)
    w = uniform(m)
    policy = RecordingPolicy(m)
    planner = make_planner("sarl", world, HeuristicTable(m, w, rotations=True), w, 3, policy)
    taken = 0
    for t in range(20):
        actions = planner.plan(world)
        v0, o0 = world.pos.copy(), world.ori.copy()
        v1, o1 = world.next_states(actions)
        assert joint_move_violations(world.model, m, v0, o0, v1, o1, t) == []
        world.step(actions)
        assert len(policy.calls) == t + 1  # the planner asked the policy every timestep
        pos, free, proposals = policy.calls[-1]
        # A FREE agent that was proposed another vertex and stands on it now took it.
        taken += int(np.sum(free & (proposals != pos) & (world.pos == proposals)))
    assert trace_violations(world.to_trace()) == []
    assert world.finished > 0
    assert taken > 0


def test_cmaes_checkpoint_carries_a_guidance_graph(tmp_path):
    scenario = load_scenario(write(tmp_path, "cmaes"))
    out = tmp_path / "c"
    result = train(scenario, out, progress=False)
    assert [e["iteration"] for e in result["log"]] == [0, 1, 2]
    m = generate("warehouse:rows=1,cols=2")
    guidance, policy = load_trained(out, m, "r2")
    assert policy is None and guidance.shape == (m.num_vertices, 5)
    finite = guidance[np.isfinite(guidance)]
    assert finite.min() >= 1.0 and finite.max() <= 10.0


def test_train_cli_errors(tmp_path, capsys):
    scen = write(tmp_path)
    assert cli.main(["train", str(scen), "--device", "cuda", "--quiet"]) == 2
    assert cli.main(["train", str(scen), "--iterations", "0", "--quiet"]) == 2
    assert cli.main(["train", str(tmp_path / "missing.toml")]) == 2
    err = capsys.readouterr().err
    assert err.count("sjrl: error:") == 3


def test_serl_checkpoint_carries_the_mean_guidance_graph(tmp_path):
    scenario = load_scenario(write(tmp_path, "serl"))
    out = tmp_path / "g"
    result = train(scenario, out, progress=False)
    assert [row["iteration"] for row in result["log"]] == [1, 2]
    assert all("losses/policy" in row for row in result["log"])
    m = generate("warehouse:rows=1,cols=2")
    guidance, policy = load_trained(out, m, "r2")
    assert policy is None
    finite = guidance[np.isfinite(guidance)]
    assert finite.min() >= 1.0 and finite.max() <= 10.0
    # Invalid edges (into obstacles) stay infinite, exactly where the map has no edge.
    assert (np.isinf(guidance[:, :4]) == (m.nbr < 0)).all()


def test_eval_curve_finds_checkpoints_by_map_and_model(sarl, capsys, tmp_path):
    scen = write(tmp_path)
    doc, png, maps = tmp_path / "e.json", tmp_path / "e.png", tmp_path / "heat"
    folder = sarl["out"].parent
    code = cli.main(["eval", str(scen), "--checkpoints", str(folder), "--agents", "4", "6",
                     "--num-seeds", "1", "--json", str(doc), "--png", str(png),
                     "--heatmaps", str(maps), "--quiet"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    document = json.loads(doc.read_text())
    assert list(document["curves"]) == ["norl", "sarl"]
    assert [p["agents"] for p in document["curves"]["sarl"]] == [4, 6]
    assert "serl" in document["skipped_methods"]
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in maps.glob("*.png")) == ["t-norl-6.png", "t-sarl-6.png"]
    gain = document["curves"]["sarl"][0]["gain_over_norl"]
    sarl_t, norl_t = (document["curves"][m][0]["throughput"]["mean"] for m in ("sarl", "norl"))
    assert gain == {"mean": pytest.approx(sarl_t - norl_t), "sem": None}  # one seed
    assert "gain_over_norl" not in document["curves"]["norl"][0]


def test_eval_runs_the_seeds_it_is_given(capsys, tmp_path):
    scen, doc = write(tmp_path), tmp_path / "s.json"
    code = cli.main(["eval", str(scen), "--methods", "norl", "--agents", "4",
                     "--seeds", "7", "3", "--json", str(doc), "--quiet"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    document = json.loads(doc.read_text())
    assert document["seeds"] == [7, 3]
    assert len(document["curves"]["norl"][0]["throughput"]["per_seed"]) == 2
    # One way to name the seeds, not two.
    assert cli.main(["eval", str(scen), "--seeds", "1", "--num-seeds", "2"]) != 0
    assert "not allowed with" in capsys.readouterr().err


def test_paired_gain_is_the_mean_and_standard_error_of_per_seed_differences():
    from sjrl.evaluate import format_table, paired_gain

    def point(*per_seed):
        throughput = {"mean": np.mean(per_seed), "std": np.std(per_seed), "per_seed": per_seed}
        return {"agents": 8, "throughput": throughput, "steady_throughput": throughput,
                "verdict": "ok", "mpd": {"mean": 1.0}}  # fmt: skip

    # Differences 0.1, 0.3, 0.2: mean 0.2, sample std 0.1, s.e.m. 0.1 / sqrt(3).
    base, better = point(1.0, 2.0, 1.5), point(1.1, 2.3, 1.7)
    gain = paired_gain(better["throughput"]["per_seed"], base["throughput"]["per_seed"])
    assert gain["mean"] == pytest.approx(0.2) and gain["sem"] == pytest.approx(0.1 / np.sqrt(3))
    better["gain_over_norl"] = gain
    table = format_table({"curves": {"norl": [base], "serl": [better]}})
    assert "8 agents: serl +0.200 ± 0.058" in table


def test_eval_errors(sarl, capsys, tmp_path):
    scen = write(tmp_path)
    folder = str(sarl["out"].parent)
    assert cli.main(["eval", str(scen), "--checkpoints", folder, "--methods", "dqn"]) == 2
    assert cli.main(["eval", str(scen), "--checkpoints", folder, "--methods", "serl"]) == 2
    assert cli.main(["eval", str(scen), "--checkpoint", "sarl", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("sjrl: error:") == 3 and "no serl checkpoint" in err


def test_sjrl_checkpoint_carries_policy_and_guidance(tmp_path):
    scenario = load_scenario(write(tmp_path, "sjrl"))
    out = tmp_path / "j"
    result = train(scenario, out, iterations=2, progress=False)
    assert [row["charts/phase"] for row in result["log"]] == ["warmup", "joint"]
    assert "guidance/losses/policy" in result["log"][1]
    m = generate("warehouse:rows=1,cols=2")
    guidance, policy = load_trained(out, m, "r2")
    assert isinstance(policy, AgentPolicy) and guidance.shape == (m.num_vertices, 5)


def test_guidance_update_moves_each_vertex_towards_the_better_samples():
    import torch

    from sjrl.learn.networks import GuidanceNet
    from sjrl.learn.ppo import GUIDANCE_PPO, make_optimizer
    from sjrl.learn.train import guidance_update

    map_ = generate("warehouse:rows=1,cols=2")
    features = torch.zeros(3, map_.height, map_.width)
    features[0] = torch.from_numpy(map_.blocked.astype(np.float32))
    net = GuidanceNet(in_channels=3)
    optimizer = make_optimizer(net.parameters(), GUIDANCE_PPO)
    gen = torch.Generator().manual_seed(0)
    x = torch.stack([net.sample(features, map_, gen, return_raw=True)[1] for _ in range(8)])
    returns = -x[:, :, 4].mean(1)  # cheaper waits everywhere score higher
    before = net.distribution(features, map_)[0][:, 4].mean().item()
    metrics = guidance_update(net, optimizer, features, map_, x, returns, gen)
    after = net.distribution(features, map_)[0][:, 4].mean().item()
    assert after < before
    # Per-vertex ratios: the KL is per vertex, small, and within the clip range.
    assert 0 <= metrics["losses/approx_kl"] < 0.1 and metrics["charts/gradient_steps"] >= 1


@pytest.mark.parametrize("method", ["serl", "sjrl"])
def test_resume_continues_exactly_where_it_stopped(tmp_path, method):
    scenario = load_scenario(write(tmp_path, method))
    straight = train(scenario, tmp_path / "straight", iterations=3, progress=False)
    train(scenario, tmp_path / "split", iterations=2, progress=False)
    resumed = train(scenario, tmp_path / "split", iterations=3, resume=True, progress=False)
    assert [row["iteration"] for row in resumed["log"]] == [1, 2, 3]
    for a, b in zip(resumed["log"], straight["log"], strict=True):
        assert a["charts/throughput"] == b["charts/throughput"]
        assert a.get("charts/phase") == b.get("charts/phase")
        assert a["losses/policy"] == pytest.approx(b["losses/policy"], rel=1e-5, abs=1e-7)


def test_resume_refuses_another_methods_state(sarl, tmp_path):
    scenario = load_scenario(write(tmp_path, "serl"))
    with pytest.raises(ValueError, match="state of a sarl run, not serl"):
        train(scenario, sarl["out"], iterations=3, resume=True, progress=False)


def test_untrained_action_policy_proposes_the_heuristic_action():
    from sjrl.learn.policy import ActionPolicy
    from sjrl.planners.shields import action_keys

    m = Map.from_text("......\n.@@.@.\n......\n.@..@.\n......")
    world = World(m, "r2", 8, seed=3)
    w = uniform(m)
    heuristic = HeuristicTable(m, w, rotations=True)
    policy = ActionPolicy(m)
    planner = make_planner("nacs", world, heuristic, w, 3, policy)
    for _ in range(10):
        keys = np.sort(action_keys(world, heuristic, w), axis=1)
        clear = keys[:, 1] - keys[:, 0] > 1.0  # a unique best action, by a whole edge
        greedy = policy.greedy(world, planner)
        best = np.argmin(action_keys(world, heuristic, w), axis=1)
        assert np.array_equal(greedy[clear], best[clear])
        world.step(planner.plan(world))  # raises IllegalMove on an illegal joint move


@pytest.mark.parametrize("shield", ["nvcs", "nacs"])
def test_sarl_within_a_naive_shield_runs_in_that_shield_only(tmp_path, capsys, shield):
    path = tmp_path / "t.toml"
    path.write_text(SCENARIO.format(method="sarl") + f'shield = "{shield}"\n')
    out = tmp_path / "n"
    train(load_scenario(path), out, progress=False)
    assert json.loads(out.with_suffix(".json").read_text())["shield"] == shield
    _, policy = load_trained(out, generate("warehouse:rows=1,cols=2"), "r2")
    assert policy.proposes == ("actions" if shield == "nacs" else "vertices")
    scen = tmp_path / "e.toml"
    for planner in (shield, "sarl"):
        table = f'[planner]\nname = "{planner}"\ncheckpoint = "{out}"\n'
        scen.write_text(SCENARIO.format(method="sarl") + table)
        code = cli.main(["run", str(scen), "--quiet", "--json", str(tmp_path / "e.json")])
        if planner == shield or shield == "nvcs":  # a vertex policy runs in either
            assert code == 0
            assert json.loads((tmp_path / "e.json").read_text())["planner"] == planner
        else:
            assert code == 2
            assert "policy proposes actions, planner sarl takes vertices" in capsys.readouterr().err


@pytest.mark.parametrize("method", ["serl", "cmaes", "sarl", "sjrl"])
def test_workers_do_not_change_the_training(tmp_path, method):
    path = tmp_path / "t.toml"
    several = SCENARIO.format(method=method) + "rollouts = 2\nwarmup = 1\n"
    path.write_text(several)
    one = train(load_scenario(path), tmp_path / "one", progress=False)
    path.write_text(several + "workers = 2\n")
    two = train(load_scenario(path), tmp_path / "two", progress=False)
    figures = ["best"] if method == "cmaes" else ["charts/throughput"]
    if method in ("sarl", "sjrl"):
        figures.append("losses/policy")
    for figure in figures:
        assert [r[figure] for r in one["log"]] == [r[figure] for r in two["log"]]


def test_several_rollouts_make_one_batch(tmp_path):
    path = tmp_path / "t.toml"
    single = SCENARIO.format(method="sarl").replace("iterations = 2", "iterations = 1")
    path.write_text(single)
    one = train(load_scenario(path), tmp_path / "one", progress=False)["log"][0]
    path.write_text(single + "rollouts = 3\n")
    three = train(load_scenario(path), tmp_path / "three", progress=False)["log"][0]
    # Three worlds' decisions (seeds 0, 1, 2) in one PPO batch.
    assert three["charts/decisions"] > 2 * one["charts/decisions"]


def test_cmaes_resume_continues_exactly_where_it_stopped(tmp_path):
    scenario = load_scenario(write(tmp_path, "cmaes"))
    straight = train(scenario, tmp_path / "straight", iterations=3, progress=False)
    train(scenario, tmp_path / "split", iterations=2, progress=False)
    resumed = train(scenario, tmp_path / "split", iterations=3, resume=True, progress=False)
    assert [e["iteration"] for e in resumed["log"]] == [0, 1, 2, 3]
    for a, b in zip(resumed["log"], straight["log"], strict=True):
        assert (a["best"], a["mean"], a["sigma"]) == (b["best"], b["mean"], b["sigma"])
    m = generate("warehouse:rows=1,cols=2")
    assert np.array_equal(load_trained(tmp_path / "split", m, "r2")[0],
                          load_trained(tmp_path / "straight", m, "r2")[0])  # fmt: skip


def test_own_reward_leaves_out_the_neighbours():
    import torch

    from sjrl.learn.train import rollout

    m = Map.from_text("......\n.@@.@.\n......\n.@..@.\n......")
    w = uniform(m)
    policy = AgentPolicy(m)
    rolls = {
        reward: rollout(m, "r2", 8, 10, 4, policy, w, torch.Generator().manual_seed(0),
                        reward=reward)  # fmt: skip
        for reward in ("shared", "own")
    }
    shared, own = rolls["shared"], rolls["own"]
    assert np.array_equal(shared.actions, own.actions)  # the same run, rewarded otherwise
    # -1 plus whole timesteps of progress; the shared reward adds means over neighbours.
    assert np.array_equal(own.rewards, np.round(own.rewards)) and own.rewards.max() <= 0
    assert not np.array_equal(shared.rewards, np.round(shared.rewards))


def _graph_checkpoint(folder: Path, map_: Map, method: str = "serl", agent_state=None) -> Path:
    """A checkpoint with a guidance graph of random costs (and an agent policy if given)."""
    meta = {"method": method, "map": map_.name, "map_digest": map_.digest(), "model": "r2"}
    costs = np.random.default_rng(1).uniform(1.0, 10.0, (map_.num_vertices, 5))
    graph = np.where(np.isinf(uniform(map_)), np.inf, costs)
    stem = folder / f"{method}-graph"
    ckpt.save(stem, ckpt.Checkpoint(meta, agent_state=agent_state, guidance=graph))
    return stem


def test_guidance_may_name_a_checkpoints_graph(sarl, tmp_path):
    from sjrl.guidance import GuidanceError
    from sjrl.runner import prepare, resolve_guidance

    m = generate("warehouse:rows=1,cols=2")
    stem = _graph_checkpoint(tmp_path, m)
    graph = ckpt.load(stem).guidance
    assert np.array_equal(resolve_guidance(stem, m, "r2"), graph)
    assert np.array_equal(resolve_guidance("uniform", m, "r2"), uniform(m))
    with pytest.raises(GuidanceError, match="holds no guidance graph"):
        resolve_guidance(sarl["out"], m, "r2")  # an agent policy only
    with pytest.raises(GuidanceError, match="trained for model 'r2', not 'robust'"):
        resolve_guidance(stem, m, "robust")
    scen = tmp_path / "g.toml"
    scen.write_text(SCENARIO.format(method="sarl") + f'[planner]\nguidance = "{stem}"\n')
    assert load_scenario(scen).planner.guidance == stem
    assert np.array_equal(prepare(load_scenario(scen), warm_up=False).guidance, graph)


def test_checkpoint_graph_false_keeps_the_scenarios_guidance(tmp_path):
    from sjrl.learn.networks import AgentNet
    from sjrl.runner import prepare

    m = generate("warehouse:rows=1,cols=2")
    stem = _graph_checkpoint(tmp_path, m, "sjrl", AgentNet().state_dict())
    scen = tmp_path / "j.toml"
    planner = f'[planner]\nname = "sjrl"\nguidance = "expert"\ncheckpoint = "{stem}"\n'
    cases = ((True, ckpt.load(stem).guidance, str(stem)), (False, guidance_expert(m), "expert"))
    for own_graph, expected, source in cases:
        scen.write_text(SCENARIO.format(method="sjrl") + planner +
                        f"checkpoint_graph = {str(own_graph).lower()}\n")  # fmt: skip
        setup = prepare(load_scenario(scen), warm_up=False)
        assert np.array_equal(setup.guidance, expected) and setup.policy is not None
        assert setup.guidance_source == source  # what the run summary's "guidance" names


def test_eval_under_one_graph(sarl, capsys, tmp_path):
    m = generate("warehouse:rows=1,cols=2")
    folder = sarl["out"].parent
    stem = _graph_checkpoint(tmp_path, m)
    scen, own, under = write(tmp_path), tmp_path / "own.json", tmp_path / "under.json"
    common = ["eval", str(scen), "--checkpoints", str(folder), "--checkpoint", f"serl={stem}",
              "--agents", "6", "--num-seeds", "2", "--quiet"]  # fmt: skip
    assert cli.main([*common, "--json", str(own)]) == 0, capsys.readouterr().err
    assert cli.main([*common, "--graph", str(stem), "--json", str(under)]) == 0
    own_doc, under_doc = (json.loads(p.read_text()) for p in (own, under))

    def per_seed(document, method):
        return document["curves"][method][0]["throughput"]["per_seed"]

    assert own_doc["graph"] is None and under_doc["graph"] == str(stem)
    # Under SERL's graph NORL is SERL, and SERL (no agent policy) is NORL: gain 0.
    assert per_seed(under_doc, "norl") == per_seed(own_doc, "serl")
    assert under_doc["curves"]["serl"][0]["gain_over_norl"] == {"mean": 0.0, "sem": 0.0}
    assert cli.main(["eval", str(scen), "--graph", str(tmp_path), "--quiet"]) == 2
    assert f"--graph: not a checkpoint: {tmp_path}" in capsys.readouterr().err


@pytest.mark.parametrize("method", ["sarl", "sjrl"])
def test_skip_connections_off_and_expert_initial_guidance_train_and_load(tmp_path, method):
    # The seed paper's ablations: skip connections off, guidance starting from the expert's.
    path = tmp_path / "t.toml"
    path.write_text(SCENARIO.format(method=method) + "warmup = 1\nskip = false\n"
                    '[planner]\nguidance = "expert"\n')  # fmt: skip
    out = tmp_path / "a"
    train(load_scenario(path), out, progress=False)
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["actor_config"]["skip"] is False and meta["guidance_init"] == "expert"
    graph, policy = load_trained(out, generate("warehouse:rows=1,cols=2"), "r2")
    assert policy.actor.body.skip is False
    if method == "sjrl":  # one warm-up and one joint iteration from the expert's graph
        assert graph is not None and np.isfinite(graph[graph < np.inf]).all()


def test_skip_must_be_a_boolean_for_an_agent_policy(tmp_path, capsys):
    cases = (('skip = "no"\n', "must be true or false"),
             ("skip = false\n", "only sarl and sjrl train without skip"))  # fmt: skip
    for extra, message in cases:
        path = tmp_path / "t.toml"
        path.write_text(SCENARIO.format(method="serl") + extra)
        assert cli.main(["train", str(path), "--out", str(tmp_path / "x")]) == 2
        assert message in capsys.readouterr().err


def test_train_takes_scenario_settings(tmp_path):
    out = tmp_path / "s"
    assert cli.main(["train", str(write(tmp_path)), "--set", "train.shield=nvcs",
                     "--set", "train.iterations=1", "--out", str(out), "--quiet"]) == 0  # fmt: skip
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["shield"] == "nvcs" and meta["iterations"] == 1


def test_eval_adds_a_labelled_curve_in_the_planner_its_checkpoint_was_trained_for(
    sarl, capsys, tmp_path
):
    path = tmp_path / "t.toml"
    path.write_text(SCENARIO.format(method="sarl") + 'shield = "nacs"\n')
    out = tmp_path / "nacs-policy"
    train(load_scenario(path), out, progress=False)
    doc_path = tmp_path / "e.json"
    args = ["eval", str(write(tmp_path)), "--methods", "norl", "--agents", "4", "--steps", "6",
            "--checkpoint", f"shielded={out}", "--checkpoint", f"vertices={sarl['out']}",
            "--json", str(doc_path), "--quiet"]  # fmt: skip
    assert cli.main(args) == 0
    document = json.loads(doc_path.read_text())
    assert list(document["curves"]) == ["norl", "shielded", "vertices"]
    assert document["planners"] == {"norl": "causal_pibt", "shielded": "nacs", "vertices": "sarl"}
    assert "gain_over_norl" in document["curves"]["shielded"][0]
    missing = ["eval", str(write(tmp_path)), "--checkpoint", f"x={tmp_path / 'none'}"]
    assert cli.main(missing) == 2
    assert "--checkpoint: cannot read" in capsys.readouterr().err
