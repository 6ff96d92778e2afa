"""Where the work units of a stage run: a local process pool (default) or Ray tasks.

Both stages that fan out (``dataset generate``: one unit per object; ``evaluate``:
one unit per (set, object)) call :func:`map_unordered` and get ``(item, result)``
pairs in completion order.  Results never depend on the executor, the worker
count or the order: each unit is seeded from its own id.

Failure semantics.  A unit that raises does not stop the others: every other
unit still runs and is yielded, and the first error is raised after the last
one.  A caller that writes each result as it arrives therefore loses only the
failed units, and a rerun fills the gaps.  A dying worker process (a segfault,
an OOM kill) differs: Ray retries its unit (``max_retries``, Ray's default 3)
and the other units go on; a local pool is then broken and fails every unit not
yet finished, as :mod:`concurrent.futures` does (a rerun still skips the
finished ones).  Ctrl-C (or
closing the generator) cancels what has not finished.  A dying parent (SIGTERM,
SIGKILL, an OOM kill: no ``finally`` runs to shut the pool down) takes its local
pool workers with it: each exits as soon as the parent is gone, mid-unit if need
be, rather than running on as an orphan.

Ray is optional (``pip install -e '.[ray]'``) and imported only by the Ray executor.
A local Ray instance started here runs its workers at the caller's priority, not at
Ray's default niceness 15 (:func:`init_local_ray`).
"""

from __future__ import annotations

import concurrent.futures as cf
import math
import multiprocessing as mp
import os
import threading
import uuid
from collections.abc import Callable, Iterable, Iterator
from multiprocessing.connection import wait
from typing import Any

EXECUTORS = ("local", "ray")


def map_unordered(fn: Callable[[Any], Any], items: Iterable[Any], workers: int, executor: str = "local",
                  address: str | None = None, initializer: Callable[..., None] | None = None,
                  initargs: tuple = (), cpus_per_unit: float = 1.0) -> Iterator[tuple[Any, Any]]:
    """Run ``fn(item)`` for every item; yield ``(item, result)`` as units complete.

    Args:
        fn: a picklable module-level function (or ``functools.partial`` of one) of one item.
        items: the work units (picklable).
        workers: units at a time.  Local: pool processes (1 runs inline, in this process).
            Ray: the local instance this call starts gets ``workers * cpus_per_unit`` CPUs;
            ignored on a cluster (``address``) or an instance the caller started.
        executor: ``"local"`` (spawned process pool) or ``"ray"`` (one Ray task per item).
        address: Ray only: the cluster to join, as for ``ray.init`` (``"auto"``: the cluster
            this machine is a node of).  None starts a local instance.  When Ray is already
            initialised (``ray.init`` by the caller) that instance is used and left running.
        initializer, initargs: called once in each worker process before its first unit.
        cpus_per_unit: Ray only: CPUs reserved per task (e.g. torch threads per unit).
    Raises:
        ValueError: an unknown executor, or ``address`` with the local executor.
        ImportError: Ray requested but not installed (names ``pip install -e '.[ray]'``).
        Exception: the first unit's error, after every other unit has finished.
    """
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    if address is not None and executor != "ray":
        raise ValueError(f"address={address!r} needs executor='ray'")
    items = list(items)
    if executor == "ray":
        yield from _map_ray(fn, items, workers, address, initializer, initargs, cpus_per_unit)
    elif workers == 1:
        if initializer is not None:
            initializer(*initargs)
        yield from _drain((item, _Result.of(fn, item)) for item in items)
    else:
        yield from _map_pool(fn, items, workers, initializer, initargs)


class _Result:
    """A unit's value or its exception."""

    def __init__(self, value: Any = None, error: BaseException | None = None):
        self.value, self.error = value, error

    @classmethod
    def of(cls, fn: Callable, item: Any) -> "_Result":
        try:
            return cls(fn(item))
        except Exception as exc:
            return cls(error=exc)


def _drain(results: Iterator[tuple[Any, _Result]]) -> Iterator[tuple[Any, Any]]:
    """Yield the successes; raise the first error once every unit has finished."""
    first = None
    for item, r in results:
        if r.error is None:
            yield item, r.value
        elif first is None:
            first = r.error
    if first is not None:
        raise first


def _pool_worker_start(initializer: Callable[..., None] | None, initargs: tuple) -> None:
    """First call in a pool worker: start watching the parent, then the caller's initializer."""
    threading.Thread(target=_exit_with_parent, args=(mp.parent_process().sentinel,),
                     name="exit-with-parent", daemon=True).start()
    if initializer is not None:
        initializer(*initargs)


def _exit_with_parent(sentinel: int) -> None:
    """Block until the parent process is gone (its end of the spawn pipe closes), then exit.

    A pool whose parent was killed gets no shutdown: its idle workers would wait on the call
    queue for ever and its busy ones finish a unit nobody will read.  ``os._exit`` skips
    clean-up that could block on the dead parent (the queues' feeder threads).
    """
    wait([sentinel])
    os._exit(1)


def _map_pool(fn, items, workers, initializer, initargs):
    pool = cf.ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"),
                                  initializer=_pool_worker_start, initargs=(initializer, initargs))
    futures = {pool.submit(fn, item): item for item in items}

    def completed():
        for f in cf.as_completed(futures):
            exc = f.exception()
            yield futures[f], _Result(None if exc else f.result(), exc)

    try:
        yield from _drain(completed())
    finally:  # normal end, error, Ctrl-C or an abandoned generator: do not wait for the rest
        pool.shutdown(wait=False, cancel_futures=True)


# ---------------------------------------------------------------- Ray
_INITIALISED: set[str] = set()   # per Ray worker process: the map calls whose initializer has run


def _ray_unit(setup: tuple, item: Any) -> Any:
    """Body of a Ray task: the driver's working directory, the map call's initializer once
    per worker process, then ``fn(item)``.

    A worker of a ``ray start`` node starts where ``ray start`` ran; moving to the driver's
    directory (when this node has it: the same checkout path everywhere) makes relative
    paths in configs mean what they mean to the local pool, whose processes inherit it.
    """
    fn, key, cwd, initializer, initargs = setup
    if os.getcwd() != cwd and os.path.isdir(cwd):
        os.chdir(cwd)
    if initializer is not None and key not in _INITIALISED:
        initializer(*initargs)
        _INITIALISED.add(key)
    return fn(item)


def _import_ray():
    try:
        import ray
    except ImportError as exc:
        raise ImportError("executor 'ray' needs Ray: pip install -e '.[ray]'") from exc
    return ray


def init_local_ray(num_cpus: int) -> None:
    """Start a local Ray instance whose workers run at the caller's priority.

    Ray starts workers at niceness 15 so that they yield to its own daemons; here the
    workers *are* the job, and at 15 any other busy process starves them (beside an
    evaluation on both cores they got ~4 % of a core each and a Ray test stalled past
    10 minutes).  At niceness 0 they share the CPU as the local pool's processes do.
    A cluster (``ray start``) keeps its own setting: start it with ``RAY_worker_niceness=0``
    in the environment for the same.
    """
    _import_ray().init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False,
                       _system_config={"worker_niceness": 0})


def _map_ray(fn, items, workers, address, initializer, initargs, cpus_per_unit):
    ray = _import_ray()
    owned = not ray.is_initialized()
    if owned:
        if address is None:
            init_local_ray(math.ceil(workers * cpus_per_unit))
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=cpus_per_unit)(_ray_unit)
        setup = ray.put((fn, uuid.uuid4().hex, os.getcwd(), initializer, initargs))  # once, not per task
        pending = {task.remote(setup, item): item for item in items}

        def completed():
            while pending:
                [ref], _ = ray.wait(list(pending), num_returns=1)
                item = pending.pop(ref)
                try:
                    yield item, _Result(ray.get(ref))
                except Exception as exc:  # the unit's error, or its worker died past the retries
                    yield item, _Result(error=exc)

        try:
            yield from _drain(completed())
        finally:
            for ref in pending:  # left only after Ctrl-C or an abandoned generator
                ray.cancel(ref, force=True)
    finally:
        if owned:
            ray.shutdown()
