"""Where a stage's tasks run: this process, a local process pool, or Dask distributed.

A stage cuts its work into :class:`Task` s (a module-level function, its arguments: names and
paths, never image arrays) and iterates their results as they complete::

    spec = executor_spec("dask", None, workers=2)       # a LocalCluster of 2 processes
    with open_executor(spec, WorkerSetup("loc", build, (ctx,))) as ex:
        for task, result in ex.completed(tasks):
            ...                                          # write, checkpoint, progress bar

``fn(state, *args)`` gets the worker's state: what :class:`WorkerSetup` builds once per worker
process (the loaded maps, a renderer) and keeps for every later task there. In a local pool
the pool's initializer builds it; on Dask a :class:`distributed.WorkerPlugin` holds it (built
on the worker's first task, so a worker Dask replaces after a crash builds its own). Workers
read their inputs from storage they share by path (or an fsspec URL the stage opens).

Faults are Dask's: a worker that dies loses only its in-flight tasks, which the scheduler
runs elsewhere (``distributed.scheduler.allowed-failures``); a task that raises is run
``RETRIES`` more times (a storage hiccup), then its error reaches the caller. An error that is
not a :class:`~placecam.errors.PlacecamError` is raised as a ``StageError`` naming the task
(its images), so the command line prints the usual one ``error:`` line.
"""

from __future__ import annotations

import logging
import threading
import uuid
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from ..errors import InputError, PlacecamError, StageError
from .parallel import THREAD_VARS

log = logging.getLogger(__name__)

EXECUTORS = ("local", "dask")
RETRIES = 1  # extra runs of a task that raised (a worker that dies is the scheduler's)
# Dask's nanny starts each worker with MALLOC_TRIM_THRESHOLD_=65536 (memory handed back to the
# OS at every free of 64 kB): localization, many small numpy arrays per image, then ran 25 %
# slower in the worker than in this process (benchmarks/results/executor.md). Our own
# LocalCluster leaves glibc's default (a dynamic threshold); docs/scaling.md says how to do the
# same on a cluster of one's own.
LOCAL_CLUSTER_CONFIG = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}


@dataclass(frozen=True)
class ExecutorSpec:
    """``kind`` "local" (this process, or a pool of ``workers`` processes) or "dask"
    (``scheduler`` "tcp://host:8786", or None: a LocalCluster of ``workers`` processes of one
    thread each, started for the stage and closed after it)."""

    kind: str = "local"
    scheduler: str | None = None
    workers: int = 1


def check_scheduler_address(address) -> str:
    """``address`` when it is a Dask scheduler's address another process can reach: a known
    scheme (tcp, tls, ws, wss, ucx; not inproc) and a host and a port 1-65535; else an
    ``InputError`` naming the ``scheduler`` option."""
    from distributed.comm import parse_address
    from distributed.comm.addressing import parse_host_port
    from distributed.comm.registry import get_backend

    if not isinstance(address, str) or "://" not in address:
        raise InputError(f"must be an address like tcp://host:8786, got {address!r}",
                         "scheduler")
    try:
        scheme, loc = parse_address(address)
        get_backend(scheme)
        if scheme == "inproc":
            raise ValueError("an inproc address is reachable only from its own process")
        host, port = parse_host_port(loc)
        if not host or not 1 <= int(port) <= 65535:
            raise ValueError("it needs a host and a port 1-65535")
    except ValueError as exc:
        raise InputError(f"not a Dask scheduler address like tcp://host:8786, got "
                         f"{address!r}: {exc}", "scheduler") from exc
    return address


def executor_spec(executor: str | None = None, scheduler: str | None = None,
                  workers: int = 1) -> ExecutorSpec:
    """A checked :class:`ExecutorSpec` (None: local); an ``InputError`` names the option."""
    kind = executor or "local"
    if kind not in EXECUTORS:
        raise InputError(f"must be 'local' or 'dask', got {kind!r}", "executor")
    if scheduler is not None:
        if kind != "dask":
            raise InputError("a scheduler address needs executor = 'dask'", "scheduler")
        check_scheduler_address(scheduler)
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise InputError(f"must be a positive integer, got {workers!r}", "workers")
    return ExecutorSpec(kind, scheduler, workers)


@dataclass
class Task:
    """One unit of work: ``fn(state, *args)``; ``name`` (its images or frames) and ``path``
    (the file it reads) name it in errors; ``size`` is how many items it advances a progress
    bar by."""

    name: str
    fn: Callable
    args: tuple = ()
    path: str | None = None
    size: int = 1


@dataclass
class WorkerSetup:
    """What each worker builds once: ``build(*args)``. ``shared_args`` (default ``args``) are
    used where the workers share this process's memory (this process, a forked pool), e.g.
    maps already loaded; Dask's workers get ``args`` (paths) and load for themselves."""

    key: str
    build: Callable
    args: tuple = ()
    shared_args: tuple | None = None
    close: str | None = "close"  # the state's method that frees it, if any

    def make(self, shared: bool):
        return self.build(*(self.shared_args if shared and self.shared_args is not None
                            else self.args))


# This process's worker states (a pool worker's, by setup key); set only by a pool's
# initializer, in the worker.
_STATE: dict[str, object] = {}


def _init_local(setup: WorkerSetup | None) -> None:
    if setup is not None:
        _STATE[setup.key] = setup.make(shared=True)


def _call_local(key: str | None, fn: Callable, args: tuple):
    return fn(None if key is None else _STATE[key], *args)


def _task_error(task: Task, exc: BaseException) -> BaseException:
    """A task's error as the caller raises it: placecam's own unchanged, others naming it."""
    if isinstance(exc, PlacecamError):
        return exc
    return StageError(f"failed on a worker: {type(exc).__name__}: {exc}", task.path, task.name)


class _Here:
    """Tasks in this process, one after the other (``workers`` = 1 or a single task)."""

    def __init__(self, setup: WorkerSetup | None):
        self.setup, self.state = setup, None

    def completed(self, tasks: Iterable[Task]) -> Iterator[tuple[Task, object]]:
        for t in tasks:
            if self.state is None and self.setup is not None:
                self.state = self.setup.make(shared=True)
            yield t, t.fn(self.state, *t.args)

    def close(self) -> None:
        if self.state is not None and self.setup and self.setup.close:
            getattr(self.state, self.setup.close)()
        self.state = None


class _Pool:
    """Tasks in a local process pool (:func:`placecam.utils.parallel.process_pool`)."""

    def __init__(self, setup: WorkerSetup | None, workers: int, context: str | None,
                 env: dict[str, str] | None):
        from .parallel import process_pool

        self.key = None if setup is None else setup.key
        self.pool = process_pool(workers, _init_local, (setup,), context=context, env=env)

    def completed(self, tasks: Iterable[Task]) -> Iterator[tuple[Task, object]]:
        from concurrent.futures import as_completed

        futs = {self.pool.submit(_call_local, self.key, t.fn, t.args): t for t in tasks}
        for fu in as_completed(futs):
            t = futs.pop(fu)
            try:
                res = fu.result()
            except Exception as exc:
                for f in futs:
                    f.cancel()
                raise _task_error(t, exc) from exc
            yield t, res

    def close(self) -> None:  # close and join, never terminate: glog would dump stacks
        self.pool.shutdown(wait=True, cancel_futures=True)


def _state_plugin_class():
    from distributed import WorkerPlugin

    class StatePlugin(WorkerPlugin):
        """A worker's state of one stage run: built on its first task, freed on teardown."""

        def __init__(self, spec: WorkerSetup):
            self.spec = spec
            self.state = None
            self.lock = None

        def setup(self, worker) -> None:
            from .parallel import limit_blas_threads

            self.lock = threading.Lock()  # made here: a plugin travels pickled
            limit_blas_threads(1)

        def get(self):
            with self.lock:
                if self.state is None:
                    self.state = self.spec.make(shared=False)
                return self.state

        def teardown(self, worker) -> None:
            if self.state is not None and self.spec.close:
                getattr(self.state, self.spec.close)()
            self.state = None

    return StatePlugin


def _call_dask(key: str | None, fn: Callable, args: tuple):
    if key is None:
        return fn(None, *args)
    from distributed import get_worker

    return fn(get_worker().plugins[key].get(), *args)


class _Dask:
    """Tasks on Dask distributed: a scheduler's cluster, or a LocalCluster of our own."""

    def __init__(self, spec: ExecutorSpec, setup: WorkerSetup | None, env: dict[str, str]):
        self.cluster = None
        self.client = _connect(spec, env)
        self.key = None
        if setup is not None:  # one plugin name per run: a shared cluster keeps others'
            self.key = f"placecam-{setup.key}-{uuid.uuid4().hex[:8]}"
            self.client.register_plugin(_state_plugin_class()(setup), name=self.key)

    def completed(self, tasks: Iterable[Task]) -> Iterator[tuple[Task, object]]:
        from distributed import as_completed

        tasks = list(tasks)
        run = uuid.uuid4().hex[:8]
        futs = {}
        for i, t in enumerate(tasks):
            fu = self.client.submit(_call_dask, self.key, t.fn, t.args, pure=False,
                                    retries=RETRIES, key=f"{t.fn.__name__}-{i}-{run}")
            futs[fu] = t
        for fu in as_completed(list(futs)):
            t = futs.pop(fu)
            try:
                res = fu.result()
            except Exception as exc:
                self.client.cancel(list(futs))
                raise _task_error(t, exc) from exc
            fu.release()
            yield t, res

    def close(self) -> None:
        try:
            if self.key is not None:
                self.client.unregister_worker_plugin(self.key)
        except Exception as exc:  # noqa: BLE001 (a cluster going away: nothing to free)
            log.debug("unregistering %s: %s", self.key, exc)
        finally:
            cluster = getattr(self.client, "_placecam_cluster", None)
            self.client.close()
            if cluster is not None:
                cluster.close()


def _connect(spec: ExecutorSpec, env: dict[str, str]):
    """A Client of ``spec.scheduler``, or of a LocalCluster of ``spec.workers`` processes."""
    import dask
    from distributed import Client, LocalCluster

    if spec.scheduler is not None:
        try:
            return Client(spec.scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"cannot reach the Dask scheduler: {exc}",
                             f"scheduler {spec.scheduler}") from exc
    with dask.config.set(LOCAL_CLUSTER_CONFIG):
        cluster = LocalCluster(n_workers=spec.workers, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR,
                               env={k: "1" for k in THREAD_VARS} | env)
    client = Client(cluster)
    client._placecam_cluster = cluster
    return client


@contextmanager
def open_executor(spec: ExecutorSpec, setup: WorkerSetup | None = None, n_tasks: int = 2,
                  context: str | None = None, env: dict[str, str] | None = None):
    """An executor with ``completed(tasks)`` (an iterator of ``(task, result)`` in completion
    order): this process when local with one worker (or fewer than 2 tasks), a local
    process pool (``context``: its start method), or Dask. ``env``: set in the workers."""
    if spec.kind == "dask":
        ex = _Dask(spec, setup, dict(env or {}))
    elif spec.workers > 1 and n_tasks >= 2:
        ex = _Pool(setup, spec.workers, context, env)
    else:
        ex = _Here(setup)
    try:
        yield ex
    finally:
        ex.close()


def chunks(items: list, size: int) -> list[list]:
    """``items`` in consecutive chunks of at most ``size``."""
    size = max(1, int(size))
    return [items[k:k + size] for k in range(0, len(items), size)]
