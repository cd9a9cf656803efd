"""A process pool for per-image work, with one BLAS/OpenMP thread per worker.

Each worker runs single-threaded numerical code (SIFT, matching, RANSAC); letting every
worker's OpenBLAS start its own threads oversubscribes the cores and made 2 workers slower
than 1. Stop the pool with ``shutdown(wait=True)`` (close and join): terminating pycolmap
workers makes glog dump stacks.
"""

from __future__ import annotations

import functools
import os
import signal
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager

PR_SET_PDEATHSIG = 1  # prctl(2)
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
_BLAS_SETTERS = ("openblas_set_num_threads", "scipy_openblas_set_num_threads64_",
                 "scipy_openblas_set_num_threads", "openblas_set_num_threads64_")


def _blas_libs():
    import ctypes

    import numpy  # noqa: F401  (loads numpy's OpenBLAS)

    try:
        with open("/proc/self/maps", encoding="utf-8") as fh:
            paths = {ln.split()[-1] for ln in fh if "openblas" in ln.lower() and "/" in ln}
    except OSError:
        return []
    out = []
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for sym in _BLAS_SETTERS:
            if hasattr(lib, sym):
                get = sym.replace("set_num_threads", "get_num_threads")
                out.append((getattr(lib, sym), getattr(lib, get, None)))
                break
    return out


@contextmanager
def single_blas_thread():
    """Run the block with one OpenBLAS thread, restoring the previous count afterwards."""
    libs = _blas_libs()
    old = [g() if g is not None else None for _, g in libs]
    for s, _ in libs:
        s(1)
    try:
        yield
    finally:
        for (s, _), n in zip(libs, old, strict=True):
            if n is not None:
                s(int(n))


def one_blas_thread(fn):
    """Decorator: run ``fn`` under :func:`single_blas_thread`."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with single_blas_thread():
            return fn(*args, **kwargs)

    return wrapper


def limit_blas_threads(n: int = 1) -> bool:
    """Set the thread count of the OpenBLAS libraries loaded in this process (numpy's, scipy's).

    The per-image matrices are small (a few hundred rows): with several BLAS threads on a busy
    machine one 400 x 400 descriptor product took 13 ms instead of 0.5 ms. Returns whether a
    library was found. Linux only (reads /proc/self/maps); elsewhere a no-op.
    """
    libs = _blas_libs()
    for s, _ in libs:
        s(int(n))
    return bool(libs)


def die_with_parent(parent_pid: int | None = None, sig: int = signal.SIGKILL) -> None:
    """Linux: end this process with ``sig`` when the process that started it dies, however it
    dies (SIGKILL included); a parent already gone (``parent_pid`` no longer the parent) ends
    it now. Elsewhere a no-op."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, int(sig))
    except (OSError, AttributeError):
        return
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)


def _init(parent_pid, initializer, initargs):
    die_with_parent(parent_pid)
    limit_blas_threads(1)
    if initializer is not None:
        initializer(*initargs)


def process_pool(workers: int, initializer=None, initargs=(), context: str | None = None,
                 env: dict[str, str] | None = None) -> ProcessPoolExecutor:
    """A ``ProcessPoolExecutor`` of ``workers`` single-threaded (BLAS/OpenMP) processes.

    ``context``: the start method (None: the platform's default, fork on Linux, where scripts
    need no ``__main__`` guard; "spawn" starts fresh interpreters, which need one). Each
    worker ends when this process ends, however it ends (:func:`die_with_parent`), and sets
    its OpenBLAS thread count to 1 before ``initializer`` runs; the thread
    environment variables are 1, and ``env`` is set, while the workers start.
    """
    import multiprocessing

    extra = {k: "1" for k in THREAD_VARS} | dict(env or {})
    old = {k: os.environ.get(k) for k in extra}
    try:
        os.environ.update(extra)
        ctx = multiprocessing.get_context(context) if context else None
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init,
                                   initargs=(os.getpid(), initializer, tuple(initargs)))
        for _ in range(workers):  # start the workers now, while the variables are set
            pool.submit(os.getpid)
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return pool
