"""Where a stage's independent work items run: in this process, in a pool of worker processes, or on Ray actors.

An :class:`Executor` maps ``fn`` over ``items`` and yields the results as they finish (in any order). Each worker
first runs ``fn_init(*init_args)`` once (to build what every item needs: an env, a renderer, a controller, kept
in module-level state of the caller's module) and, where the worker is this process, ``fn_close()`` once at the end.
``fn``, ``fn_init`` and ``fn_close`` must be module-level functions and the arguments and results picklable, so that
the same call works in every executor. A result must not depend on the executor: whatever is random in an item is
seeded from the item itself (collect seeds trajectory ``i`` from ``(seed, i)``).

:func:`make_executor` picks one from a worker count and a backend: ``local`` (this process, or a process pool) or
``ray`` (``executors_ray.RayExecutor``: one Ray actor per worker, on a local Ray or a cluster; imported only then).
An executor's ``shared_files`` says whether its workers see this machine's files: where they do not (Ray), a worker
function returns what it made and the caller writes it.

A stage that runs through an executor (collect, ``import --format states``) has the config fields ``workers``,
``backend`` (:func:`backend_option`) and ``address`` (:func:`address_option`), checked by :func:`check_backend`.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
import sys
import threading
from typing import Any, Callable, Iterable, Iterator

from .config import check_range, option
from .errors import ResourceError, UsageError

__all__ = ["Executor", "SerialExecutor", "ProcessPoolExecutor", "make_executor", "die_with", "alive", "BACKENDS",
           "backend_option", "address_option", "check_backend", "MAX_LOCAL_WORKERS", "MAX_RAY_WORKERS"]

#: the values of a stage's --backend -> where the executor of a distributed one is (module:Class, imported only
#: when that backend is asked for: executors_ray subclasses Executor, so this module does not import it)
BACKENDS = {"local": None, "ray": "vmorals_cli.executors_ray:RayExecutor"}
#: The most --workers: local processes, and Ray actors (on a cluster)
MAX_LOCAL_WORKERS = 256
MAX_RAY_WORKERS = 100_000


def backend_option() -> Any:
    """The ``backend`` field of a stage's config (``--backend local|ray``)."""
    return option("local", "Where the workers run: local (processes on this machine) or ray (Ray actors, on a local "
                  "Ray started for the run or on the cluster at --address; pip install 'vmorals-cli[ray]'). The data "
                  "are the same.", "--backend")


def address_option() -> Any:
    """The ``address`` field of a stage's config (``--address``, with ``--backend ray``)."""
    return option(None, "The Ray cluster to run on (--backend ray): its head's HOST:PORT, ray://HOST:PORT or auto; "
                  "one that does not answer within VMORALS_RAY_TIMEOUT_S (20 s) is an error.", "--address",
                  show_default="a local Ray started for the run")


def check_backend(cfg: Any) -> None:
    """One-line UsageErrors for a config's ``workers``, ``backend`` and ``address``: workers in range, a known
    backend, ``--address`` only with ``--backend ray`` and of a valid form, Ray installed (else the pip command)."""
    if cfg.workers <= 0:
        raise UsageError(f"--workers must be positive, got {cfg.workers}")
    if cfg.backend not in BACKENDS:
        raise UsageError(f"--backend must be one of {', '.join(BACKENDS)}, got {cfg.backend!r}")
    check_range(cfg, "workers", 1, MAX_RAY_WORKERS if cfg.backend == "ray" else MAX_LOCAL_WORKERS)
    if cfg.address is not None and cfg.backend != "ray":
        raise UsageError(f"--address {cfg.address} names a Ray cluster: pass --backend ray with it")
    if BACKENDS[cfg.backend] is not None:
        _backend_class(cfg.backend).check_options(cfg.address)


def _backend_class(backend: str) -> type:
    """The executor class of a distributed backend (its module imported now)."""
    import importlib

    module, _, name = BACKENDS[backend].partition(":")
    return getattr(importlib.import_module(module), name)


class Executor:
    """Base class. Use as a context manager (``close`` frees what the executor holds)."""

    #: the number of items it works on at once
    workers: int = 1
    #: whether its workers write to this machine's file system (False: they return what they made)
    shared_files: bool = True

    @classmethod
    def check_options(cls, address: str | None) -> None:
        """One-line UsageErrors for the options of this backend, before anything starts (a distributed one's)."""

    def map_unordered(
        self,
        fn_init: Callable[..., None] | None,
        init_args: tuple[Any, ...],
        fn: Callable[[Any], Any],
        items: Iterable[Any],
        fn_close: Callable[[], None] | None = None,
    ) -> Iterator[Any]:
        """``fn(item)`` for every item, yielded as each finishes; ``fn_init(*init_args)`` first in each worker.
        What is left of it when the executor closes (an error, Ctrl-C) is stopped then."""
        run = self._map(fn_init, tuple(init_args), fn, list(items), fn_close)
        self._running = [*getattr(self, "_running", []), run]
        return run

    def _map(self, fn_init, init_args, fn, items, fn_close) -> Iterator[Any]:
        """The work of map_unordered, a generator: subclasses implement this."""
        raise NotImplementedError

    def close(self) -> None:
        for run in getattr(self, "_running", []):
            run.close()
        self._running = []

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class SerialExecutor(Executor):
    """Everything in this process, in the order of ``items``."""

    def _map(self, fn_init, init_args, fn, items, fn_close):
        if fn_init is not None:
            fn_init(*init_args)
        try:
            for item in items:
                yield fn(item)
        finally:
            if fn_close is not None:
                fn_close()


class ProcessPoolExecutor(Executor):
    """A pool of ``workers`` processes (``concurrent.futures``; forkserver where the platform has it, else spawn;
    not fork), each initialised once; one item per task. A worker that dies (killed, out of memory) stops the map
    at once with a one-line ResourceError: the pool notices the lost process, where ``multiprocessing.Pool`` would
    wait for its task forever."""

    def __init__(self, workers: int):
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = int(workers)

    def _map(self, fn_init, init_args, fn, items, fn_close):
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures import ProcessPoolExecutor as Pool
        from concurrent.futures.process import BrokenProcessPool

        ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
        # closing the map (an error, Ctrl-C) terminates the workers; they end without fn_close. A parent killed
        # outright (kill -9) cannot do that: each worker then dies with its parent (_worker_start).
        main = _process_id(os.getpid())
        pool = Pool(self.workers, mp_context=ctx, initializer=_worker_start, initargs=(main, fn_init, init_args))
        try:
            pending = {pool.submit(_worker_call, fn, item) for item in items}
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in finished:
                    try:
                        result = future.result()
                    except BrokenProcessPool:
                        raise ResourceError("a worker process died (killed, or out of memory): what was finished "
                                            "is kept; run the same command again to resume (with fewer --workers "
                                            "if memory is short)") from None
                    yield result
        finally:
            processes = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for proc in processes:  # a worker still rolling out stops now, as the Pool's terminate() did
                with contextlib.suppress(Exception):
                    proc.terminate()
            for proc in processes:
                with contextlib.suppress(Exception):
                    proc.join(5)


#: A pool worker's fn_init failure, raised by its first item (not logged with a traceback by the pool)
_INIT_ERROR: list[BaseException] = []


def _worker_start(main: tuple[int, str | None], fn_init: Callable[..., None] | None, init_args: tuple[Any, ...]) -> None:
    """A pool worker's first step: make it die with the process that made the pool, then ``fn_init(*init_args)``
    (an error is kept for the first item to raise, as the item's error)."""
    die_with(main)
    if fn_init is not None:
        try:
            fn_init(*init_args)
        except (Exception, SystemExit) as exc:
            _INIT_ERROR.append(exc)


def _worker_call(fn: Callable[[Any], Any], item: Any) -> Any:
    if _INIT_ERROR:
        raise _INIT_ERROR[0]
    try:
        return fn(item)
    except SystemExit as exc:  # sys.exit() in the user's code: the item's failure, not the worker's end
        raise RuntimeError(f"SystemExit({exc.code})") from None


def _process_id(pid: int) -> tuple[int, str | None]:
    """(pid, its start time) -- the start time tells a reused pid apart (Linux /proc; None elsewhere)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return pid, fh.read().rsplit(b")", 1)[1].split()[19].decode()
    except (OSError, IndexError):
        return pid, None


def alive(process: tuple[int, str | None]) -> bool:
    """Whether the process (from :func:`_process_id`) still runs: not ended, not a zombie, not a reused pid."""
    pid, started = process
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            fields = fh.read().rsplit(b")", 1)[1].split()
        return fields[0] not in (b"Z", b"X") and (started is None or fields[19].decode() == started)
    except FileNotFoundError:
        return False
    except (OSError, IndexError):
        try:
            os.kill(pid, 0)
            return True
        except OSError:
            return False


def die_with(main: tuple[int, str | None], poll_s: float = 0.05) -> None:
    """End this worker as soon as ``main`` (the stage's process) ends, so that no worker goes on writing after a
    ``kill -9`` of the stage: on Linux the kernel sends it SIGKILL when its parent exits
    (``prctl(PR_SET_PDEATHSIG)``; a forkserver worker's parent is the forkserver, which can take a second to exit
    after the main process), and a daemon thread checks every ``poll_s`` seconds that ``main`` still runs."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if not alive(main):
        os._exit(1)

    def watch() -> None:
        while alive(main):
            threading.Event().wait(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="die-with-main", daemon=True).start()


def make_executor(workers: int, backend: str = "local", address: str | None = None) -> Executor:
    """``local``: in this process for one worker, a process pool for more. ``ray``: ``workers`` Ray actors, on the
    cluster at ``address`` (None: a local Ray started for the run); it connects here (a one-line error when Ray is
    not installed or the cluster does not answer)."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r} (backends: {', '.join(BACKENDS)})")
    if BACKENDS[backend] is not None:
        return _backend_class(backend)(workers, address)
    return SerialExecutor() if workers <= 1 else ProcessPoolExecutor(workers)
