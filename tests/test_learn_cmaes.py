"""The GGO baseline: CMA-ES over edge costs on a tiny map."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest

from sjrl import guidance
from sjrl.grid import Map
from sjrl.learn.cmaes import evaluate_guidance, guidance_variables, optimise_guidance

TINY = """
......
.@..@.
.@..@.
......
"""


@pytest.fixture(scope="module")
def tiny():
    return Map.from_text(TINY)


def recording(evaluate, seen):
    def wrapped(w):
        seen.append(w.copy())
        return evaluate(w)

    return wrapped


def test_optimiser_on_tiny_map(tiny):
    evaluate = partial(evaluate_guidance, tiny, "r2", "causal_pibt", 4, 16, [0, 1])
    seen: list[np.ndarray] = []
    best_w, history = optimise_guidance(
        tiny, recording(evaluate, seen), iterations=2, popsize=4, seed=3
    )
    variables = guidance_variables(tiny)
    assert len(seen) == 1 + 2 * 4 and len(history) == 3
    assert [h["iteration"] for h in history] == [0, 1, 2]
    assert [h["evaluations"] for h in history] == [1, 5, 9]
    for w in [*seen, best_w]:
        assert np.all((w[variables] >= 1.0) & (w[variables] <= 10.0))
        assert np.all(np.isinf(w[~variables]))
    # The start graph is evaluated first, and the best never scores below it.
    np.testing.assert_array_equal(seen[0], guidance.uniform(tiny))
    initial = evaluate(guidance.uniform(tiny))
    assert history[0]["best"] == initial
    assert evaluate(best_w) >= initial
    assert history[-1]["best"] == evaluate(best_w)
    assert all(a["best"] <= b["best"] for a, b in zip(history, history[1:], strict=False))


def test_optimiser_is_deterministic_by_seed(tiny):
    target = guidance.expert(tiny)

    def evaluate(w):
        v = np.isfinite(w)
        return -float(np.square(w[v] - target[v]).sum())

    runs = []
    for disturb in (0, 99):
        np.random.seed(disturb)  # the optimiser must not depend on numpy's global state
        runs.append(optimise_guidance(tiny, evaluate, iterations=3, popsize=5, seed=7))
    (w1, h1), (w2, h2) = runs
    np.testing.assert_array_equal(w1, w2)
    def timeless(history):
        return [{k: v for k, v in h.items() if k != "seconds"} for h in history]

    assert timeless(h1) == timeless(h2)
    _, h3 = optimise_guidance(tiny, evaluate, iterations=3, popsize=5, seed=8)
    assert [h["mean"] for h in h1[1:]] != [h["mean"] for h in h3[1:]]


@pytest.mark.parametrize("diagonal", [False, True])
def test_optimiser_improves_a_smooth_objective(tiny, diagonal):
    # Reaching the expert costs from uniform ones: far more improvement than chance.
    target = guidance.expert(tiny)
    v = guidance_variables(tiny)

    def evaluate(w):
        return -float(np.square(w[v] - target[v]).sum())

    progress = []
    best_w, history = optimise_guidance(
        tiny, evaluate, iterations=40, seed=0, diagonal=diagonal, progress=progress.append
    )
    assert progress == history
    assert history[-1]["best"] > 0.5 * history[0]["best"]
    assert evaluate(best_w) == history[-1]["best"]


def test_start_graph_choices(tiny):
    seen: list[np.ndarray] = []
    optimise_guidance(tiny, recording(lambda w: 0.0, seen), iterations=0, x0="expert")
    np.testing.assert_array_equal(seen[0], guidance.expert(tiny))
    w0 = guidance.uniform(tiny, cost=20.0)  # outside the bounds: clipped to 10
    best, history = optimise_guidance(tiny, lambda w: 0.0, iterations=0, x0=w0)
    assert len(history) == 1 and np.all(best[guidance_variables(tiny)] == 10.0)
    with pytest.raises(ValueError, match="x0 must be"):
        optimise_guidance(tiny, lambda w: 0.0, iterations=0, x0="random")
    with pytest.raises(ValueError, match="bounds"):
        optimise_guidance(tiny, lambda w: 0.0, iterations=0, bounds=(0.0, 10.0))


def test_evaluate_guidance_matches_a_plain_run(tiny):
    from sjrl.guidance import HeuristicTable
    from sjrl.planners import make_planner
    from sjrl.world import World

    w = guidance.expert(tiny)
    world = World(tiny, "robust", 3, seed=5)
    planner = make_planner("causal_pibt", world, HeuristicTable(tiny, w, False), w, 5)
    for _ in range(12):
        world.step(planner.plan(world))
    assert evaluate_guidance(tiny, "robust", "causal_pibt", 3, 12, [5], w) == world.throughput
