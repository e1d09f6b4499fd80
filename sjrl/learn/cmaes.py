"""The GGO baseline: guidance graph optimisation by CMA-ES over the edge costs.

The search space is every real edge and wait of a guidance graph (the finite entries of
``w[V, 5]``, docs/architecture.md section 4), each a cost in ``bounds`` (default [1, 10], the range
of the learned environment policy). CMA-ES (the ``cma`` package) minimises, so the
optimiser hands it the negated throughput. ``cma``'s ``BoundTransform`` keeps every
sampled solution inside the bounds, and the best graph ever evaluated (the start graph
included) is what comes back, so the result never scores below the start on the same
``evaluate``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import cma
import numpy as np

from sjrl import guidance
from sjrl.episode import Episode
from sjrl.grid import Map
from sjrl.guidance import HeuristicTable
from sjrl.kinematics import Model, get_model

DEFAULT_BOUNDS = (1.0, 10.0)

DIAGONAL_ABOVE = 1000
"""Above this many variables the diagonal (separable, sep-) CMA-ES is used by default."""


def guidance_variables(map_: Map) -> np.ndarray:
    """``bool [V, 5]``: the entries of a guidance graph that CMA-ES optimises."""
    return np.isfinite(guidance.uniform(map_))


def optimise_guidance(
    map_: Map,
    evaluate: Callable[[np.ndarray], float],
    iterations: int,
    popsize: int | None = None,
    sigma0: float | None = None,
    seed: int = 0,
    x0: str | np.ndarray = "uniform",
    bounds: tuple[float, float] = DEFAULT_BOUNDS,
    progress: Callable[[dict[str, Any]], None] | None = None,
    diagonal: bool | None = None,
    map_fn: Callable = map,
    state: dict[str, Any] | None = None,
    save: Callable[[dict[str, Any]], None] | None = None,
) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """Maximise ``evaluate(w)`` (a throughput) over guidance graphs; ``(best_w, history)``.

    ``x0`` is ``"uniform"``, ``"expert"`` or a ``[V, 5]`` array (validated; its costs are
    clipped into ``bounds``). ``popsize`` defaults to cma's ``4 + 3 ln n`` for n
    variables, ``sigma0`` to a quarter of the bounds' width. ``seed`` fixes every random
    draw: samples come from ``numpy.random.default_rng(seed)`` handed to cma as its
    ``randn``, so the optimiser neither reads nor reseeds numpy's global generator.

    ``diagonal`` picks sep-CMA-ES (cma's ``CMA_diagonal``), default when there are more
    than :data:`DIAGONAL_ABOVE` variables: the full covariance costs O(n^2) memory and an
    O(n^3) eigendecomposition (a warehouse map has tens of thousands of edges), and its
    learning rate falls like 1/n^2, so within a budget of hundreds of iterations it barely
    learns; the diagonal one costs O(n) per sample and adapts its variances at a rate
    ~1/n.

    Exactly ``iterations`` generations run (cma's stopping rules are switched off: flat
    throughput on small maps would otherwise end the run). ``history`` has one dict per
    generation, entry 0 for the start graph: ``iteration``, ``best`` (best so far),
    ``mean`` / ``max`` / ``min`` (of that generation's throughputs), ``sigma``,
    ``evaluations`` (so far) and ``seconds`` (since the start); ``progress`` is called
    with each entry as it is made. ``best_w`` is ``[V, 5]`` float64 with inf on the
    edges that leave the map. ``map_fn(evaluate, graphs)`` scores a generation (e.g. a
    process pool's ``map``; the builtin ``map`` by default). ``save(state)`` is called
    after every generation with a picklable state; passing it back as ``state`` continues
    the run exactly where it stopped (up to ``iterations`` generations in all).
    """
    lo, hi, sigma0 = _checked_arguments(bounds, iterations, popsize, sigma0)
    variables = guidance_variables(map_)
    start = _start_graph(map_, x0, variables, lo, hi)
    n = int(variables.sum())
    diagonal = n > DIAGONAL_ABOVE if diagonal is None else bool(diagonal)
    options = _cma_options(lo, hi, seed, diagonal, iterations, popsize)

    t0 = time.perf_counter()
    es, best, best_w, evaluations, history = _start_or_resume(
        state, evaluate, start, variables, sigma0, options
    )

    def record(iteration: int, scores: np.ndarray) -> None:
        entry = _history_entry(iteration, best, scores, es, evaluations, t0)
        history.append(entry)
        if progress is not None:
            progress(entry)

    if state is None:
        record(0, np.array([best]))
    for iteration in range(len(history), iterations + 1):
        xs = es.ask()
        graphs = [_to_graph(np.asarray(x), variables, lo, hi) for x in xs]
        scores = _score_generation(evaluate, map_fn, graphs, iteration)
        evaluations += len(graphs)
        es.tell(xs, (-scores).tolist())  # cma minimises
        k = int(np.argmax(scores))
        if scores[k] > best:
            best, best_w = float(scores[k]), graphs[k]
        record(iteration, scores)
        if save is not None:
            save({"es": es, "best": best, "best_w": best_w, "evaluations": evaluations,
                  "history": history})  # fmt: skip
    return best_w.copy(), history


def _checked_arguments(
    bounds: tuple[float, float], iterations: int, popsize: int | None, sigma0: float | None
) -> tuple[float, float, float]:
    """``(low, high, sigma0)`` of :func:`optimise_guidance`, sigma0 defaulted; ValueError for
    bad bounds, iterations, popsize or sigma0."""
    lo, hi = (float(b) for b in bounds)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
        raise ValueError(f"bounds must be finite with 0 < low < high, got {bounds}")
    if not (isinstance(iterations, int) and iterations >= 0):
        raise ValueError(f"iterations must be an integer >= 0, got {iterations!r}")
    if popsize is not None and not (isinstance(popsize, int) and popsize >= 2):
        raise ValueError(f"popsize must be an integer >= 2 or None, got {popsize!r}")
    sigma0 = 0.25 * (hi - lo) if sigma0 is None else float(sigma0)
    if not (np.isfinite(sigma0) and sigma0 > 0):
        raise ValueError(f"sigma0 must be a positive number, got {sigma0}")
    return lo, hi, sigma0


def _cma_options(
    lo: float, hi: float, seed: int, diagonal: bool, iterations: int, popsize: int | None
) -> dict[str, Any]:
    """cma's options for a run of exactly ``iterations`` generations inside ``[lo, hi]``."""
    options: dict[str, Any] = {
        "bounds": [lo, hi],
        "BoundaryHandler": "BoundTransform",
        "seed": np.nan,  # "do nothing": our own generator below draws every sample
        "randn": _Normal(np.random.default_rng(seed)),
        "CMA_diagonal": diagonal,
        "verbose": -9,
        "verb_log": 0,
        "verb_disp": 0,
        "maxiter": max(iterations, 1),
        "tolfun": 0,
        "tolfunhist": 0,
        "tolx": 0,
        "tolflatfitness": np.inf,
        "tolstagnation": np.inf,
        "tolfacupx": np.inf,
        "tolconditioncov": np.inf,
    }
    if popsize is not None:
        options["popsize"] = popsize
    return options


def _start_or_resume(
    state: dict[str, Any] | None,
    evaluate: Callable[[np.ndarray], float],
    start: np.ndarray,
    variables: np.ndarray,
    sigma0: float,
    options: dict[str, Any],
) -> tuple[cma.CMAEvolutionStrategy, float, np.ndarray, int, list[dict[str, Any]]]:
    """``(es, best, best_w, evaluations, history)``: a new search around the scored start
    graph, or the one saved in ``state`` (its history copied: the run leaves ``state`` as is)."""
    if state is None:
        es = cma.CMAEvolutionStrategy(start[variables], sigma0, options)
        return es, _score(evaluate, start, 0), start, 1, []
    return state["es"], state["best"], state["best_w"], state["evaluations"], list(state["history"])


def _history_entry(
    iteration: int,
    best: float,
    scores: np.ndarray,
    es: cma.CMAEvolutionStrategy,
    evaluations: int,
    t0: float,
) -> dict[str, Any]:
    """One generation's entry of :func:`optimise_guidance`'s history."""
    return {
        "iteration": iteration,
        "best": best,
        "mean": float(scores.mean()),
        "max": float(scores.max()),
        "min": float(scores.min()),
        "sigma": float(es.sigma),
        "evaluations": evaluations,
        "seconds": time.perf_counter() - t0,
    }


def _to_graph(x: np.ndarray, variables: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """The ``[V, 5]`` guidance graph of a CMA-ES solution (inf off the variables)."""
    w = np.full(variables.shape, np.inf)
    # BoundTransform already keeps x inside; clipping guards against round-off.
    w[variables] = np.clip(x, lo, hi)
    return w


def _score_generation(
    evaluate: Callable[[np.ndarray], float],
    map_fn: Callable,
    graphs: list[np.ndarray],
    iteration: int,
) -> np.ndarray:
    """The checked throughputs of one generation's ``graphs``, scored through ``map_fn``."""
    # As in _score, every evaluation gets its own copy.
    return np.array([_checked(v, iteration) for v in map_fn(evaluate, [w.copy() for w in graphs])])


def evaluate_guidance(
    map_: Map,
    model: Model | str,
    planner: str,
    agents: int,
    steps: int,
    seeds: list[int] | tuple[int, ...],
    w: np.ndarray,
    policy=None,
) -> float:
    """Mean throughput of ``planner`` (e.g. ``"causal_pibt"``) over ``seeds`` with guidance w
    (and the agent ``policy`` proposing, if given).

    One heuristic table for w (no disk cache: every candidate graph is new), then per seed
    an episode (:class:`~sjrl.episode.Episode`: a fresh uniform-goal world and planner
    seeded alike) of ``steps`` timesteps, as :func:`sjrl.runner.run_seed` runs in grid mode.
    """
    w = guidance.validate(w, map_, source="candidate guidance")
    rotates = (get_model(model) if isinstance(model, str) else model).rotates
    table = HeuristicTable(map_, w, rotations=rotates)
    throughputs = [
        Episode.start(map_, model, agents, int(seed), planner, table, w, policy)
        .run(steps)
        .throughput
        for seed in seeds
    ]
    if not throughputs:
        raise ValueError("evaluate_guidance needs at least one seed")
    return float(np.mean(throughputs))


class _Normal:
    """cma's ``randn``, drawing from our generator (a class, so that a run's state pickles)."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def __call__(self, *shape: int) -> np.ndarray:
        return self.rng.standard_normal(shape)


def _start_graph(
    map_: Map, x0: str | np.ndarray, variables: np.ndarray, lo: float, hi: float
) -> np.ndarray:
    if isinstance(x0, str):
        if x0 not in ("uniform", "expert"):
            raise ValueError(f"x0 must be 'uniform', 'expert' or a [V, 5] array, got {x0!r}")
        w = guidance.resolve(x0, map_)
    else:
        w = guidance.validate(x0, map_, source="x0")
    w[variables] = np.clip(w[variables], lo, hi)
    return w


def _score(evaluate: Callable[[np.ndarray], float], w: np.ndarray, iteration: int) -> float:
    # The evaluator gets its own copy, so that it cannot alter what is recorded as best.
    return _checked(evaluate(w.copy()), iteration)


def _checked(value: Any, iteration: int) -> float:
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"evaluate returned {value} at iteration {iteration}; need a number")
    return value
