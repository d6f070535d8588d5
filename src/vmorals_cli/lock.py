"""The project lock: one process at a time writes a project (``Project.lock``; docs/reliability.md).

An advisory ``flock`` on a lock file at the project root (``project.FILES["lock"]``, ``.vmorals.lock``). The kernel
releases it when the process that holds it ends, however it ends (``kill -9`` included), so a lock file a killed
process left behind blocks nothing: the next process takes the lock and writes its own details over the old ones.
The holder writes into the file its pid, host, command and start time, which a process that is refused names in
its one line (:class:`~vmorals_cli.errors.LockedError`). The holder removes the file when it lets go.

* Re-entrant per process: a process that holds the lock takes it again at once (a depth count) and lets it go when
  the outermost holder ends, so that nested holders (a script that holds it around commands or calls that take it
  too) never wait for themselves.
* A child made by ``fork`` (vmorals forks none itself, its pools start by forkserver or spawn; a plugin or a library
  may) closes its copy of the descriptor at once (``os.register_at_fork``): the lock stays the parent's alone, and
  goes when the parent is killed even if such a child lives on. A program started by ``exec`` never gets it (the
  descriptor is close-on-exec). Workers never take the lock (only the driver, or rank 0 under torchrun, writes the
  project).
* Without ``fcntl`` (Windows, which vmorals does not support) there is no lock: :func:`hold` only counts.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import json
import os
import platform
import stat
import threading
from pathlib import Path
from typing import Any, Iterator

from .errors import DataError, LockedError, ResourceError

try:
    import fcntl
except ImportError:  # Windows: no advisory locks (see the module docstring)
    fcntl = None  # type: ignore[assignment]

__all__ = ["hold", "holder"]

#: lock file path -> [file descriptor (None without fcntl), depth] of the locks this process holds
_HELD: dict[str, list[Any]] = {}
_GUARD = threading.Lock()


@contextlib.contextmanager
def hold(path: str | os.PathLike, command: str, what: str = "") -> Iterator[None]:
    """Hold the lock file ``path`` for the body (re-entrant in one process); ``command`` (e.g. "vmorals train") is
    written into it for the message of a process that is refused. Another process holding it: a one-line LockedError
    naming that process and ``what`` it locks ("project /path/p"). Never waits."""
    key = str(Path(path).absolute())
    with _GUARD:
        entry = _HELD.get(key)
        if entry is None:
            entry = _HELD[key] = [_acquire(Path(key), command, what), 0]
        entry[1] += 1
    try:
        yield
    finally:
        with _GUARD:
            entry[1] -= 1
            if entry[1] == 0 and _HELD.get(key) is entry:  # not in a forked child (it holds nothing)
                del _HELD[key]
                _release(Path(key), entry[0])


def holder(path: str | os.PathLike) -> dict[str, Any] | None:
    """The details the holder wrote into the lock file ``path`` (pid, host, command, started), or None when there
    are none to read (no file, empty, or not ours). Reading says nothing about whether the lock is held."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
    except OSError:
        return None
    try:
        info = json.loads(os.read(fd, 4096)) if stat.S_ISREG(os.fstat(fd).st_mode) else None
    except (OSError, ValueError):
        return None
    finally:
        os.close(fd)
    return info if isinstance(info, dict) else None


def _acquire(path: Path, command: str, what: str) -> int | None:
    if fcntl is None:
        return None
    while True:
        fd = _open(path)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise LockedError(_busy_message(path, what)) from None  # the errno says no more
            raise ResourceError(f"cannot lock {path}: {exc.strerror} (the filesystem may not support file locks: "
                                "put the project on a local disk)") from exc
        if _same_file(fd, path):
            break
        os.close(fd)  # removed (its holder let go) or replaced between the open and the lock: lock the new file
    info = {"pid": os.getpid(), "host": platform.node(), "command": command,
            "started": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
    os.ftruncate(fd, 0)  # a killed holder's details are overwritten
    os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
    return fd


def _open(path: Path) -> int:
    """Open the lock file without following a link (a link's target, inside the project or not, is never written)
    and without waiting on a FIFO; anything but a regular file is refused in one line."""
    flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
    try:
        fd = os.open(path, flags, 0o666)
    except IsADirectoryError as exc:
        raise DataError(f"{path} is a directory, not a lock file: move it away (vmorals keeps its lock there)") from exc
    except OSError as exc:  # the folder is writable (Project.ensure): another user's lock file, say
        if exc.errno == errno.ELOOP or path.is_symlink():
            raise DataError(f"{path} is a symbolic link, not a lock file: remove the link (vmorals keeps its lock "
                            "there and never writes through a link)") from exc
        raise ResourceError(f"cannot open the lock file {path}: {exc.strerror}") from exc
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise DataError(f"{path} is not a regular file (a FIFO, socket or device): move it away (vmorals keeps its lock "
                        "file there)")
    return fd


def _same_file(fd: int, path: Path) -> bool:
    try:
        st = os.stat(path)
    except OSError:
        return False
    mine = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (mine.st_dev, mine.st_ino)


def _release(path: Path, fd: int | None) -> None:
    if fd is None:
        return
    if _same_file(fd, path):  # removed while still held: a process that opened it before retries on a new file
        with contextlib.suppress(OSError):
            os.unlink(path)
    os.close(fd)  # the last descriptor of the lock closed: the kernel releases it


def _busy_message(path: Path, what: str) -> str:
    info = holder(path) or {}
    parts = []
    if info.get("pid") is not None:
        parts.append(f"pid {info['pid']}" + (f" on host {info['host']}" if info.get("host") else ""))
    if info.get("command"):
        parts.append(f"`{info['command']}`")
    if info.get("started"):
        parts.append(f"since {_since(str(info['started']))}")
    who = f" ({', '.join(parts)})" if parts else ""
    return (f"{what or path.parent} is in use by another vmorals process{who}; wait for it to finish, or if that "
            f"process is gone delete {path}")


def _since(started: str) -> str:
    """'12:01:02 UTC' for a time today (UTC), '2026-12-24 12:01:02 UTC' otherwise; the text itself if unreadable."""
    try:
        t = _dt.datetime.fromisoformat(started).astimezone(_dt.timezone.utc)
    except ValueError:
        return started
    today = _dt.datetime.now(_dt.timezone.utc).date()
    return t.strftime("%H:%M:%S UTC" if t.date() == today else "%Y-%m-%d %H:%M:%S UTC")


def _forget_in_child() -> None:
    """In a forked child: close the copies of the held locks' descriptors (closing is not unlocking: the lock stays
    the parent's) and hold nothing."""
    global _GUARD
    _GUARD = threading.Lock()  # another thread of the parent may have held it at the fork
    for fd, _depth in _HELD.values():
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)
    _HELD.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_in_child)
