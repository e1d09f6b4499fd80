"""The one helper that maps work units over a backend: this machine's processes, or Ray.

``sjrl run`` (seeds), ``sjrl compare`` (variants), ``sjrl eval`` (evaluation points),
``sjrl bench --suite large`` (cases) and ``sjrl train`` (rollouts and the scoring of
guidance graphs) all go through :func:`map_units` or :func:`worker_map`. A
:class:`Backend` says where the units run: ``local`` (the default) is a process pool on
this machine, ``ray`` makes every unit a Ray task, on a cluster at an address or on a Ray
instance of its own. Results come back in the order of the units whatever the backend
and the number of processes, so every figure is the same with any of them;
:func:`map_units` also hands each result to a callback in this process as it finishes (a
results file appends it there, sjrl.results).

Ray is optional (``pip install 'sjrl[ray]'``) and imported only when a Ray backend is
used, so that the quickstart never needs it.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import socket
import sys
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any

from sjrl.errors import UsageError
from sjrl.registry import BACKENDS

# On Linux workers are forked: they inherit the imported modules and numba's compiled
# planners instead of importing them again. Measured (2 seeds x 1 step, 2 jobs, total
# wall): fork 0.23-0.33 s, forkserver 1.1-2.4 s, spawn 1.3-2.6 s. Fork also spares library
# callers the `if __name__ == "__main__"` guard. It is safe here because the parent holds
# no threads when the pool starts (ProcessPoolExecutor forks all workers at the first
# submit, and progress bars are created after that). Elsewhere (macOS system frameworks
# are not fork-safe) the platform's default is used.
START_METHOD = "fork" if sys.platform.startswith("linux") else None

# Ray's own default for tasks: a unit whose worker process dies (killed, out of memory,
# its node lost) runs again up to this many times. Exceptions raised by a unit are never
# retried: they are the same every time.
RAY_MAX_RETRIES = 3
RAY_MISSING = "--ray (or backend = \"ray\") needs Ray: pip install 'sjrl[ray]'"

MapFn = Callable[[Callable[[Any], Any], Iterable[Any]], Iterable[Any]]


@dataclass(frozen=True)
class Backend:
    """Where work units run. ``kind`` "local": processes on this machine. ``kind``
    "ray": Ray tasks on the cluster at ``address`` (anything ``ray.init(address=...)``
    takes: "auto", "HOST:6379", "ray://HOST:10001"); without one, the cluster of
    ``$RAY_ADDRESS`` if set, else a Ray instance started for the sweep with as many CPUs
    as the sweep has workers. A Ray session that the caller has already opened in this
    process (``ray.init``) is used as it is. ``max_retries``: runs of a unit whose Ray
    worker died, after the first."""

    kind: str = "local"
    address: str | None = None
    max_retries: int = RAY_MAX_RETRIES

    def __post_init__(self) -> None:
        if self.kind not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {self.kind!r}")
        if self.max_retries < 0:
            raise ValueError(f"max_retries must be >= 0, got {self.max_retries}")


LOCAL = Backend()


@contextlib.contextmanager
def worker_map(workers: int, backend: Backend = LOCAL) -> Iterator[MapFn]:
    """A ``map`` over ``workers`` processes (the builtin ``map`` for one, locally), kept
    open for the ``with`` block so that repeated calls reuse the same workers. Each unit
    must carry what it needs (it is pickled to a worker). On Ray every unit of every call
    is a task and the results come back in order; a worker that died more than
    ``backend.max_retries`` times is a UsageError."""
    if workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers}")
    if backend.kind == "ray":
        with contextlib.ExitStack() as stack:
            session = []  # Ray starts at the first call: a block may never map anything

            def ray_map(fn: Callable[[Any], Any], units: Iterable[Any]) -> list[Any]:
                if not session:
                    session.append(stack.enter_context(_ray_session(backend, workers)))
                results: dict[int, Any] = {}
                _ray_run(session[0], backend, fn, list(units), results.__setitem__, "unit")
                return [results[i] for i in range(len(results))]

            yield ray_map
        return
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
    backend: Backend = LOCAL,
    fresh: bool = False,
) -> list[Any]:
    """``[fn(u) for u in units]`` on ``backend`` with ``min(workers, len(units))``
    processes (a local Ray instance gets that many CPUs; a Ray cluster runs as many as it
    has room for), in order; with ``progress`` a bar over finished units on stderr (when it
    is a terminal).

    ``on_result(i, result)`` is called in this process as each unit finishes, in the
    order they finish (a results file appends there, sjrl.results); the list returned is
    in unit order whatever that order was. When a unit fails, the units that finished
    before are reported first, no new unit starts, and its exception is raised. On Ray, a
    unit whose worker died is run again up to ``backend.max_retries`` times, then a
    UsageError says so. ``fresh`` (Ray only) runs every unit in a worker process of its
    own, so that what it measures about its process (peak memory) is its own; locally,
    :func:`in_fresh_process` does that."""
    if not units:
        return []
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
        if backend.kind == "ray":
            with _ray_session(backend, workers) as ray:
                _ray_run(ray, backend, fn, units, finished, unit, fresh)
            return results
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


# Ray ------------------------------------------------------------------------------------


def _import_ray():
    try:
        import ray
    except ModuleNotFoundError as err:
        if err.name != "ray":
            raise  # Ray is there but broken: worth a traceback
        raise UsageError(RAY_MISSING) from None
    return ray


@contextlib.contextmanager
def _ray_session(backend: Backend, cpus: int):
    """Ray, initialised for the block: the caller's session if one is open (left open),
    else a connection to ``backend.address`` (or ``$RAY_ADDRESS``), else a local instance
    of ``cpus`` CPUs; the last two are shut down after the block."""
    ray = _import_ray()
    if ray.is_initialized():
        yield ray
        return
    address = backend.address or os.environ.get("RAY_ADDRESS") or None
    # No dashboard, Ray's own messages only from warnings up, and the workers' output
    # kept in Ray's log files: the sweep's table stays what it is without Ray.
    quiet = {"include_dashboard": False, "logging_level": logging.WARNING, "log_to_driver": False}
    hint = "start one with `ray start --head` or give another address"
    try:
        if address is None:
            ray.init(num_cpus=cpus, **quiet)
        else:
            _check_listening(address, hint)
            ray.init(address=address, **quiet)
    except ConnectionError as err:
        raise UsageError(f"Ray address {address}: no Ray cluster to connect to there "
                         f"({' '.join(str(err).split())}); {hint}") from None  # fmt: skip
    try:
        yield ray
    finally:
        ray.shutdown()


def _check_listening(address: str, hint: str) -> None:
    """A UsageError unless something listens at a ``HOST:PORT`` address: Ray itself
    would try to reach a wrong one for minutes, printing warnings."""
    host, _, port = address.rpartition(":")
    if "://" in address or not host or not port.isdigit():
        return  # "auto" and ray:// addresses fail fast in Ray itself
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as err:
        raise UsageError(f"Ray address {address}: no Ray cluster answers there "
                         f"({err.strerror or err}); {hint}") from None  # fmt: skip


def _call(fn: Callable[[Any], Any], unit: Any) -> Any:
    """A unit of work as a Ray task (``fn`` travels once per sweep, as an object ref)."""
    return fn(unit)


def _ray_run(ray, backend: Backend, fn, units: list[Any], finished, unit: str,
             fresh: bool = False) -> None:  # fmt: skip
    """Run every unit as a Ray task, calling ``finished(i, result)`` as each finishes."""
    options = {"max_retries": backend.max_retries, "num_cpus": 1}
    if fresh:
        options["max_calls"] = 1  # the worker exits after its task
    task = ray.remote(**options)(_call)
    fn_ref = ray.put(fn)
    index = {task.remote(fn_ref, item): i for i, item in enumerate(units)}
    pending = list(index)
    failure: BaseException | None = None
    try:
        while pending and failure is None:
            ready, pending = ray.wait(pending, num_returns=1)
            failure = _collect(ray, backend, ready, index, finished, unit)
        if failure is not None and pending:
            # Keep every other unit that has finished by now (a results file gets them).
            ready, pending = ray.wait(pending, num_returns=len(pending), timeout=0)
            _collect(ray, backend, ready, index, finished, unit)
    finally:
        for ref in pending:  # a unit failed or this process was interrupted: start no more
            ray.cancel(ref, force=True)
    if failure is not None:
        raise failure


def _collect(ray, backend: Backend, refs, index, finished, unit: str) -> BaseException | None:
    """Report the finished tasks ``refs``; the error of the first that failed, if any."""
    failure = None
    for ref in refs:
        try:
            result = ray.get(ref)
        except ray.exceptions.RayTaskError as err:
            # The unit's own exception (a ScenarioError stays one); Ray's text, with the
            # worker's traceback, stays attached as its cause.
            failure = failure or _with_cause(err.cause, err)
        except ray.exceptions.RayError as err:
            failure = failure or UsageError(
                f"a Ray worker died running a {unit} ({type(err).__name__}; retries: "
                f"{backend.max_retries}); the finished {unit}s are kept: rerun with --resume "
                "to run only the others"
            )
        else:
            finished(index[ref], result)
    return failure


def _with_cause(error: BaseException | None, cause: BaseException) -> BaseException:
    if not isinstance(error, BaseException):  # Ray could not rebuild the unit's exception
        return cause
    error.__cause__ = cause
    return error
