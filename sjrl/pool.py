"""The one process-pool helper: map a function over work units, in processes or in this one.

``sjrl run --jobs`` (seeds), ``sjrl compare --jobs`` (variants) and ``sjrl train``'s
``[train] workers`` (rollouts and scoring runs) all go through :func:`worker_map`.
Results come back in the order of the units whatever the number of processes, so every
figure is the same with any count; :func:`map_units` also hands each result to a callback
as it finishes (a results file appends it there, sjrl.results).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import sys
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

# On Linux workers are forked: they inherit the imported modules and numba's compiled
# planners instead of importing them again. Measured (2 seeds x 1 step, 2 jobs, total
# wall): fork 0.23-0.33 s, forkserver 1.1-2.4 s, spawn 1.3-2.6 s. Fork also spares library
# callers the `if __name__ == "__main__"` guard. It is safe here because the parent holds
# no threads when the pool starts (ProcessPoolExecutor forks all workers at the first
# submit, and progress bars are created after that). Elsewhere (macOS system frameworks
# are not fork-safe) the platform's default is used.
START_METHOD = "fork" if sys.platform.startswith("linux") else None

MapFn = Callable[[Callable[[Any], Any], Iterable[Any]], Iterable[Any]]


@contextlib.contextmanager
def worker_map(workers: int) -> Iterator[MapFn]:
    """A ``map`` over ``workers`` processes (the builtin ``map`` for one), kept open for
    the ``with`` block so that repeated calls reuse the same workers. Each unit must
    carry what it needs (it is pickled to a worker)."""
    if workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers}")
    if workers == 1:
        yield map
        return
    context = multiprocessing.get_context(START_METHOD)
    with ProcessPoolExecutor(workers, mp_context=context) as pool:
        yield pool.map


def map_units(
    fn: Callable[[Any], Any],
    units: list[Any],
    workers: int,
    progress: bool = False,
    desc: str | None = None,
    unit: str = "unit",
    on_result: Callable[[int, Any], None] | None = None,
) -> list[Any]:
    """``[fn(u) for u in units]`` in ``min(workers, len(units))`` processes, in order; with
    ``progress`` a bar over finished units on stderr (when it is a terminal).

    ``on_result(i, result)`` is called in this process as each unit finishes, in the
    order they finish (a results file appends there, sjrl.results); the list returned is
    in unit order whatever that order was."""
    workers = max(1, min(workers, len(units)))
    bar = None
    if progress and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=len(units), unit=unit, desc=desc, file=sys.stderr)
    results: list[Any] = [None] * len(units)

    def finished(i: int, result: Any) -> None:
        results[i] = result
        if on_result is not None:
            on_result(i, result)
        if bar is not None:
            bar.update()

    try:
        if workers == 1:
            for i, item in enumerate(units):
                finished(i, fn(item))
            return results
        context = multiprocessing.get_context(START_METHOD)
        with ProcessPoolExecutor(workers, mp_context=context) as pool:
            futures = {pool.submit(fn, item): i for i, item in enumerate(units)}
            try:
                for future in as_completed(futures):
                    finished(futures[future], future.result())
            except BaseException:
                pool.shutdown(cancel_futures=True)  # a unit failed: start no more
                raise
        return results
    finally:
        if bar is not None:
            bar.close()


def in_fresh_process(fn: Callable[[Any], Any], unit: Any) -> Any:
    """``fn(unit)`` in a process of its own (forked where that is the default above), so
    that what it measures about its process (peak memory) is its own."""
    context = multiprocessing.get_context(START_METHOD)
    with ProcessPoolExecutor(1, mp_context=context) as pool:
        return pool.submit(fn, unit).result()
