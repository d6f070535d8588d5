"""The Ray backend of the executors (``--backend ray``): one Ray actor per worker, on a local Ray or a cluster.

Imported only when the backend is asked for (``executors.make_executor(workers, "ray", address)``), so vmorals runs
without Ray installed; without it, asking for the backend is one line with the pip command (:data:`INSTALL`).

- Where: ``address`` None starts a local Ray for the run (``num_cpus=workers``, no dashboard, its workers at nice
  0 like local workers instead of Ray's 15) and stops it at the end; ``HOST:PORT`` (the head's GCS port, 6379 by
  default), ``ray://HOST:PORT`` (Ray Client) or ``auto`` joins a running cluster. A process already connected to
  Ray (``ray.init`` called before, as the tests do) uses that one. Joining is bounded: a TCP connect to
  ``HOST:PORT`` and an HTTP/2 greeting first (a Ray head's ports speak gRPC), then ``ray.init`` in a thread, each
  waited for at most :func:`connect_timeout_s` seconds (``VMORALS_RAY_TIMEOUT_S``, default 20); past that it is a
  one-line ResourceError (``ray.init`` on an address where no Ray answers would otherwise retry for minutes), and
  what Ray's client logged to stderr meanwhile is dropped (shown when it joins).
- Workers: ``workers`` actors (one CPU each), each running ``fn_init(*init_args)`` once when it starts; items are
  sent to the actors that have started, as they free up (two in flight per actor; an actor the cluster has no CPU
  for yet gets none), and results come back through the object store in the order they finish. The actors'
  environment variables are set through the runtime env (:func:`worker_env`: ``MUJOCO_GL``, egl unless set, and
  the test hooks of ``fileio.kill_point``).
- A lost worker (its process or its node died): Ray restarts the actor (``fn_init`` again) and retries its items,
  :data:`RETRIES` times per actor; past that, a one-line ResourceError. An exception raised by ``fn`` or ``fn_init``
  is raised here as itself (a VmoralsError stays one line), not retried.
- The workers share no file system with this process (``shared_files = False``): a worker function returns what it
  made and the caller writes it.
- ``close()`` kills the actors and stops the Ray this executor started (a driver killed with ``kill -9`` takes its
  actors with it: Ray ends the actors of a dead owner).
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import re
import socket
import sys
import tempfile
import threading
from typing import Any, Callable, Iterator

from .errors import ResourceError, UsageError
from .executors import Executor

__all__ = ["RayExecutor", "import_ray", "check_address", "connect", "connect_timeout_s", "worker_env", "INSTALL",
           "RETRIES"]

#: how to install what --backend ray needs
INSTALL = "pip install 'vmorals-cli[ray]'"
#: restarts of a lost actor, and retries of the items it was running, before the run fails
RETRIES = 3
#: items sent to an actor ahead of its results (hides the round trip)
IN_FLIGHT = 2
#: environment variables of this process that the actors get (when set here)
FORWARDED_ENV = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "VMORALS_KILL_AT", "VMORALS_KILL_ONCE")
#: the default of connect_timeout_s
DEFAULT_TIMEOUT_S = 20.0
#: no item left
_NONE = object()


def import_ray() -> Any:
    """The ``ray`` module; not installed: a one-line UsageError with the pip command."""
    try:
        import ray
    except ImportError as exc:
        raise UsageError(f"--backend ray needs Ray, which is not installed: {INSTALL}") from exc
    return ray


def connect_timeout_s() -> float:
    """How long joining a cluster may take: ``VMORALS_RAY_TIMEOUT_S`` seconds, else 20."""
    text = os.environ.get("VMORALS_RAY_TIMEOUT_S", "").strip()
    if not text:
        return DEFAULT_TIMEOUT_S
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0 or value == float("inf"):
        raise UsageError(f"VMORALS_RAY_TIMEOUT_S must be a positive number of seconds, got {text!r}")
    return value


def worker_env() -> dict[str, str]:
    """The environment variables the actors get through the runtime env: MUJOCO_GL (this process's, else egl) and
    those of :data:`FORWARDED_ENV` that are set here."""
    env = {k: os.environ[k] for k in FORWARDED_ENV if os.environ.get(k)}
    env.setdefault("MUJOCO_GL", "egl")
    return env


def check_address(address: str | None) -> None:
    """A one-line UsageError for an ``--address`` that is not ``HOST:PORT``, ``ray://HOST:PORT`` or ``auto``."""
    if address is not None:
        _host_port(address)


def _host_port(address: Any) -> tuple[str, int] | None:
    """(host, port) of ``HOST:PORT`` or ``ray://HOST:PORT``; None for ``auto``; a malformed one is a UsageError."""
    if address == "auto":
        return None
    if not isinstance(address, str):
        address = repr(address)
    m = re.fullmatch(r"(?:ray://)?(\[[^\]]+\]|[^:/\s]+):(\d{1,5})", address)
    if m is None or not 0 < int(m.group(2)) < 65536:
        raise UsageError(f"--address {address!r} must look like HOST:PORT (the head's GCS port, 6379 by default), "
                         "ray://HOST:PORT or auto")
    return m.group(1).strip("[]"), int(m.group(2))


def connect(address: str | None, workers: int) -> bool:
    """Connect this process to Ray (module docstring); True when it did (and so should disconnect at the end),
    False when it was connected already."""
    ray = import_ray()
    _quiet_worker_deaths(ray)
    if ray.is_initialized():
        return False
    quiet = {"log_to_driver": False, "logging_level": logging.WARNING, "runtime_env": {"env_vars": worker_env()}}
    if address is None:
        try:
            # its workers at nice 0, as --workers' processes are (Ray's default, 15, puts them below every other
            # job of a shared machine: measured here, 0.78 of --workers 2 in frames/s, and about the same at 0)
            ray.init(address="local", num_cpus=int(workers), include_dashboard=False,
                     _system_config={"worker_niceness": 0}, **quiet)
        except Exception as exc:
            raise ResourceError(f"could not start a local Ray: {_first_line(exc)}") from exc
        return True
    timeout = connect_timeout_s()
    target = _host_port(address)
    if target is not None:
        _probe(address, target, timeout)
    box: dict[str, BaseException] = {}

    def join() -> None:
        try:
            ray.init(address=address, **quiet)
        except BaseException as exc:  # handed to the caller below
            box["error"] = exc

    thread = threading.Thread(target=join, name="ray-connect", daemon=True)
    with _stderr_held() as held:  # Ray's C++ client logs its retries to stderr: shown only if it joins
        thread.start()
        thread.join(timeout)
        if thread.is_alive():
            held.keep()
    if "error" not in box and not thread.is_alive():
        held.replay()
    if thread.is_alive():
        raise ResourceError(f"no Ray cluster answered at {address} within {timeout:g} s (something listens there, "
                            "but not a Ray head's GCS port?): check --address, or raise VMORALS_RAY_TIMEOUT_S")
    if "error" in box:
        error = box["error"]
        raise ResourceError(f"could not join the Ray cluster at {address}: {_first_line(error)}") from error
    return True


#: what an HTTP/2 client sends first (RFC 9113 3.4: the preface, then an empty SETTINGS frame)
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"


def _probe(address: str, target: tuple[str, int], timeout: float) -> None:
    """Check that a gRPC server (a Ray head's GCS or Ray Client port) answers at ``target`` within ``timeout``
    seconds: it takes the connection and sends an HTTP/2 SETTINGS frame. Else a one-line ResourceError (nothing
    listening, no route, or something that is not Ray: ``ray.init`` would wait there for minutes)."""
    try:
        conn = socket.create_connection(target, timeout=timeout)
    except OSError as exc:
        why = "timed out" if isinstance(exc, socket.timeout) else (exc.strerror or type(exc).__name__)
        raise ResourceError(f"cannot reach a Ray cluster at {address} ({why}; waited up to {timeout:g} s): check "
                            "--address (the head's HOST:PORT) or start one with `ray start --head`") from exc
    try:
        with conn:
            conn.settimeout(timeout)
            conn.sendall(_H2_PREFACE)
            head = conn.recv(9)
    except OSError:
        head = b""
    if len(head) < 4 or head[3] != 0x04:
        raise ResourceError(f"no Ray cluster answers at {address} within {timeout:g} s (something listens there, but "
                            "not a Ray head's GCS port, 6379 by default; the dashboard's 8265 is not it): check "
                            "--address")


def _quiet_worker_deaths(ray: Any) -> None:
    """Keep the messages Ray prints on the driver about a worker that died and a task it retries (a paragraph
    each, printed by a background thread whatever log_to_driver says) off the console: a lost worker is retried,
    and one lost too often is the executor's one-line error. Ray's other messages pass. (A private hook of Ray's:
    left alone where it is not there.)"""
    module = getattr(getattr(ray, "_private", None), "worker", None)
    original = getattr(module, "print_to_stdstream", None)
    if original is None or getattr(original, "_vmorals_quiet", False):
        return

    def print_to_stdstream(data: dict, *args: Any, **kwargs: Any) -> None:
        lines = [ln for ln in data.get("lines", ()) if not _WORKER_DEATH.search(str(ln))]
        if lines:
            original({**data, "lines": lines}, *args, **kwargs)

    print_to_stdstream._vmorals_quiet = True
    module.print_to_stdstream = print_to_stdstream


#: Ray's messages about a lost worker and the retry of its task
_WORKER_DEATH = re.compile(r"worker died or was killed|Worker unexpectedly exits|retries remaining|actor is dead|"
                           r"temporarily unavailable", re.IGNORECASE)


class _Held:
    """What went to stderr (file descriptor 2) while held; ``replay()`` writes it to stderr after all."""

    def __init__(self) -> None:
        self.file = tempfile.TemporaryFile()
        self.kept = False

    def keep(self) -> None:
        """Leave file descriptor 2 on the file after the hold, for the rest of the process, and give Python's
        ``sys.stderr`` the console instead: a connect left running in a thread (it timed out) goes on logging its
        retries from C++ ("Failed to connect to GCS ... within 5 seconds"), which would follow the one-line error."""
        self.kept = True

    def replay(self) -> None:
        self.file.seek(0)
        text = self.file.read().decode(errors="replace")
        kept = [ln for ln in text.splitlines(keepends=True) if "SIGTERM handler is not set" not in ln]
        if kept:
            sys.stderr.write("".join(kept))
            sys.stderr.flush()


@contextlib.contextmanager
def _stderr_held() -> Iterator[_Held]:
    """Send file descriptor 2 (Python's stderr and C++ logs alike) to a temporary file meanwhile."""
    held = _Held()
    sys.stderr.flush()
    saved = os.dup(2)
    os.dup2(held.file.fileno(), 2)
    try:
        yield held
    finally:
        sys.stderr.flush()
        if held.kept:
            sys.stderr = io.TextIOWrapper(os.fdopen(saved, "wb", buffering=0), encoding=sys.stderr.encoding,
                                          errors="backslashreplace", line_buffering=True)
        else:
            os.dup2(saved, 2)
            os.close(saved)


def _first_line(exc: BaseException) -> str:
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}".rstrip(": ")


def _last_line(text: str) -> str:
    lines = [ln.strip() for ln in re.sub(r"\x1b\[[0-9;]*m", "", text or "").splitlines() if ln.strip()]
    return lines[-1] if lines else "unknown error"


class _Worker:
    """The actor: ``fn_init(*init_args)`` once, then ``fn(item)`` per call. An error of ``fn_init`` is kept and
    raised by each call, so that it reaches the driver as itself (a failed actor constructor would not)."""

    def __init__(self, fn_init: Callable[..., None] | None, init_args: tuple[Any, ...], fn: Callable[[Any], Any]):
        self._fn, self._error = fn, None
        try:
            if fn_init is not None:
                fn_init(*init_args)
        except Exception as exc:  # raised by run()
            self._error = exc

    def ready(self) -> bool:
        return True

    def run(self, item: Any) -> Any:
        if self._error is not None:
            raise self._error
        return self._fn(item)


class RayExecutor(Executor):
    """``workers`` Ray actors (module docstring); connects to Ray when made."""

    shared_files = False

    @classmethod
    def check_options(cls, address: str | None) -> None:
        """A valid ``--address`` (:func:`check_address`) and Ray installed (:func:`import_ray`)."""
        check_address(address)
        import_ray()

    def __init__(self, workers: int, address: str | None = None):
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers, self.address = int(workers), address
        self._ray = import_ray()
        self._owns = connect(address, self.workers)

    def _map(self, fn_init, init_args, fn, items, fn_close):
        ray = self._ray
        if not items:
            return
        options = {"num_cpus": 1, "max_restarts": RETRIES, "max_task_retries": RETRIES,
                   "runtime_env": {"env_vars": worker_env()}}
        actor_class = ray.remote(_Worker)
        actors = [actor_class.options(**options).remote(fn_init, init_args, fn)
                  for _ in range(min(self.workers, len(items)))]
        # an actor gets items once it has started: one the cluster has no CPU for yet (more --workers than CPUs,
        # or nodes an autoscaler is still adding) holds none back meanwhile
        starting = {actor.ready.remote(): a for a, actor in enumerate(actors)}
        queue = iter(items)
        pending: dict[Any, tuple[int, Any]] = {}
        left = len(items)

        def submit(a: int) -> None:
            """Send actor ``a`` the next item, if one is left."""
            item = next(queue, _NONE)
            if item is not _NONE:
                pending[actors[a].run.remote(item)] = (a, item)

        try:
            while left:
                refs = [*pending, *starting]
                ready, rest = ray.wait(refs, num_returns=1)
                if rest:  # and every other one finished by now: one pass over the refs in flight per batch
                    ready += ray.wait(rest, num_returns=len(rest), timeout=0)[0]
                for ref in ready:
                    if ref in starting:
                        a = starting.pop(ref)
                        self._result(ref, "(starting)")
                        for _ in range(IN_FLIGHT):
                            submit(a)
                        continue
                    a, item = pending.pop(ref)
                    left -= 1
                    yield self._result(ref, item)
                    submit(a)
        finally:
            for actor in actors:
                try:
                    ray.kill(actor, no_restart=True)
                except Exception:  # already gone
                    pass

    def _result(self, ref: Any, item: Any) -> Any:
        """``ray.get(ref)``, a worker's exception raised as itself, a lost worker as one line."""
        ray = self._ray
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError as exc:
            cause = getattr(exc, "cause", None)
            if isinstance(cause, Exception):
                raise cause from None
            raise ResourceError(f"a Ray worker failed on item {item!r}: {_last_line(str(exc))}") from exc
        except ray.exceptions.RayActorError as exc:
            if getattr(exc, "_actor_init_failed", False):
                raise ResourceError(f"a Ray worker could not start: {_last_line(getattr(exc, 'error_msg', str(exc)))}"
                                    " (every node needs vmorals-cli installed: " + INSTALL + ")") from exc
            detail = re.search(r"Worker exit type: (\w+)", getattr(exc, "error_msg", "") or str(exc))
            raise ResourceError(f"a Ray worker was lost {RETRIES + 1} times, the last time on item {item!r}"
                                f"{f' (exit type {detail.group(1)})' if detail else ''}: its process or node died; "
                                "see the Ray logs (/tmp/ray/session_latest/logs on its node)") from exc

    def close(self) -> None:
        super().close()
        if self._owns:
            self._owns = False
            self._ray.shutdown()
