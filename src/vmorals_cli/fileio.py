"""Atomic writes and content hashes. Every file vmorals writes goes through here.

A write goes to a temporary file in the target's directory and is then renamed over the target, so a reader (or
a resumed stage) sees either the old file or the whole new one, never a truncated one.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import signal
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from .errors import DataError, ResourceError

__all__ = [
    "read_text",
    "open_regular",
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_save_npz",
    "npz_bytes",
    "load_npz",
    "file_hash",
    "hash_files",
    "read_json",
    "TEMP_RE",
    "remove_temp_files",
    "kill_point",
]

#: The name of a temporary file of :func:`atomic_path`: ".<target name>.<8 random characters>.tmp"
#: (``tempfile.mkstemp``'s random part). Only files with such names are ever removed by :func:`remove_temp_files`.
TEMP_RE = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp$")


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _current_umask()


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; on success rename it over ``target``, on failure remove it."""
    target = Path(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except PermissionError as exc:
        raise ResourceError(f"cannot write in {target.parent}: permission denied; choose a writable --project") from exc
    except OSError as exc:
        raise ResourceError(f"cannot write in {target.parent}: {exc.strerror}") from exc
    os.close(fd)
    tmp_path = Path(tmp)
    os.chmod(tmp_path, 0o666 & ~_UMASK)  # mkstemp makes 0600 files; give them the usual permissions
    try:
        yield tmp_path
        kill_point("write")
        os.replace(tmp_path, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def atomic_write_bytes(target: str | os.PathLike, data: bytes) -> Path:
    with atomic_path(target) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    return Path(target)


def atomic_write_text(target: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(target, text.encode("utf-8"))


def atomic_write_json(target: str | os.PathLike, obj: Any) -> Path:
    """Strict JSON (``allow_nan=False``): a NaN or infinity is refused before anything is written (the configs'
    ``check()`` refuse them first), so no project file holds what strict readers reject."""
    try:
        text = json.dumps(obj, indent=2, sort_keys=False, default=_json_default, allow_nan=False)
    except ValueError as exc:
        raise DataError(f"refusing to write {target}: it would hold NaN or infinity (nothing was written); "
                        "a finite value is needed where one came from") from exc
    return atomic_write_text(target, text + "\n")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def open_regular(path: str | os.PathLike, what: str = "file") -> io.BufferedReader:
    """``path`` opened for reading, refused in one line unless it is a regular file: a FIFO (which would block
    the reader, holding the project lock, forever), a socket or a device is a DataError, as is a file that cannot be
    read (permissions, a directory). A missing file raises FileNotFoundError, for the caller to word."""
    import stat

    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise
    except IsADirectoryError as exc:
        raise DataError(f"{what} {path} is a directory, not a file: move it away (or restore the file)") from exc
    except OSError as exc:
        raise DataError(f"{what} {path} cannot be read: {exc.strerror}") from exc
    mode = os.fstat(fd).st_mode
    if stat.S_ISDIR(mode):
        os.close(fd)
        raise DataError(f"{what} {path} is a directory, not a file: move it away (or restore the file)")
    if not stat.S_ISREG(mode):
        os.close(fd)
        raise DataError(f"{what} {path} is not a regular file (a FIFO, socket or device): move it away")
    return os.fdopen(fd, "rb")


def read_text(path: str | os.PathLike, what: str = "file", encoding: str = "utf-8", fix: str = "") -> str:
    """A text file's content; a missing, unreadable or undecodable one raises a one-line DataError naming it
    (``fix`` is appended to the message of a file whose content is wrong, e.g. "restore or delete it")."""
    path = Path(path)
    hint = f": {fix}" if fix else ""
    try:
        with open_regular(path, what) as fh:
            return fh.read().decode(encoding)
    except IsADirectoryError as exc:
        raise DataError(f"{what} {path} is a directory, not a file: move it away (or restore the file)") from exc
    except FileNotFoundError as exc:
        raise DataError(f"{what} {path} does not exist") from exc
    except PermissionError as exc:
        raise DataError(f"{what} {path} cannot be read: permission denied") from exc
    except UnicodeDecodeError as exc:
        raise DataError(f"{what} {path} is not UTF-8 text{hint}") from exc
    except OSError as exc:
        raise DataError(f"{what} {path} cannot be read: {exc.strerror}") from exc


def read_json(path: str | os.PathLike, what: str = "file") -> Any:
    """Read a JSON file; a corrupt one raises DataError naming the file."""
    text = read_text(path, what, fix="restore or delete it")
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(f"{what} {path} is not valid JSON (line {exc.lineno}): restore or delete it") from exc


def npz_bytes(compress: bool = True, **arrays: Any) -> bytes:
    """The bytes of an .npz of ``arrays`` (what ``np.savez[_compressed]`` writes), the same for the same arrays: the
    members' zip timestamps are fixed (1980-01-01) instead of the time of writing, so that a file's hash depends only
    on its content (a trajectory written by a Ray worker's driver or a local worker hashes the same)."""
    buf = io.BytesIO()
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, mode="w", compression=method, allowZip64=True) as zf:
        for key, value in arrays.items():
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = method
            with zf.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(value), allow_pickle=False)
    return buf.getvalue()


def atomic_save_npz(target: str | os.PathLike, compress: bool = True, **arrays: Any) -> Path:
    """Save arrays as one .npz atomically (:func:`npz_bytes`)."""
    return atomic_write_bytes(target, npz_bytes(compress, **arrays))


def load_npz(path: str | os.PathLike, keys: tuple[str, ...] = (), what: str = "file") -> dict[str, np.ndarray]:
    """Load a whole .npz into memory; a truncated/corrupt file or a missing key raises a one-line DataError."""
    path = Path(path)
    try:
        with open_regular(path, what) as fh, np.load(fh, allow_pickle=False) as npz:
            out = {k: npz[k] for k in npz.files}
    except FileNotFoundError as exc:
        raise DataError(f"{what} {path} does not exist") from exc
    except DataError:
        raise
    except Exception as exc:  # zipfile.BadZipFile, ValueError, EOFError, OSError, zlib.error ...
        raise DataError(
            f"{what} {path} is corrupt or truncated ({type(exc).__name__}): delete it and re-run the stage that wrote it"
        ) from exc
    missing = [k for k in keys if k not in out]
    if missing:
        raise DataError(f"{what} {path} lacks {', '.join(missing)}: delete it and re-run the stage that wrote it")
    return out


def file_hash(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """SHA-256 of a file's content, as 'sha256:<hex>'."""
    h = hashlib.sha256()
    with open_regular(path) as fh:
        while True:
            block = fh.read(chunk)
            if not block:
                break
            h.update(block)
    return "sha256:" + h.hexdigest()


def hash_files(paths: list[Path]) -> str:
    """One digest over several files (their names relative to their common folder and their contents)."""
    h = hashlib.sha256()
    for p in sorted(paths):
        h.update(p.name.encode())
        h.update(file_hash(p).encode())
    return "sha256:" + h.hexdigest()


def remove_temp_files(folder: str | os.PathLike, targets: tuple[str, ...] | None = None) -> list[Path]:
    """Remove what a killed writer left in ``folder`` (not its sub-folders): the files whose names match
    :data:`TEMP_RE`, the temporaries of :func:`atomic_path` (only those of the files named ``targets`` when given).
    A stage calls it (through ``Project.start``) on its own folders before it writes, so a run after a kill leaves
    no temporary behind. Returns the removed paths."""
    folder = Path(folder)
    removed = []
    try:
        names = os.listdir(folder)
    except (FileNotFoundError, NotADirectoryError):
        return removed
    for name in names:
        p = folder / name
        if targets is not None and not any(name.startswith(f".{t}.") for t in targets):
            continue
        if TEMP_RE.match(name) and p.is_file() and not p.is_symlink():
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
                removed.append(p)
    return removed


#: calls of kill_point per point name in this process (the test hook below)
_KILL_COUNTS: dict[str, int] = {}


def kill_point(name: str) -> None:
    """A test hook, inert unless the environment variable ``VMORALS_KILL_AT`` is set: with
    ``VMORALS_KILL_AT=<name>:<k>`` the k-th call of ``kill_point(name)`` in this process kills it with SIGKILL
    (as ``kill -9`` would), so that tests/test_reliability_kills.py can stop a stage at a known moment. Points:
    ``write`` (every atomic write, after the temporary file is written and before it is renamed), ``collect``,
    ``import``, ``mask`` (after each trajectory), ``swap`` (between the two renames of Project.swap_in),
    ``train.batch``, ``train.epoch`` (after each batch, each epoch's checkpoint), ``stage`` (`vmorals run`, after
    each stage), ``rollout`` (after each step of a collect rollout, in the worker that runs it), ``import.render``
    (after each state row an import renders, in the worker that renders it). With ``VMORALS_KILL_ONCE=<path>`` too,
    only the first process to get there dies (it creates ``path`` first; one that finds ``path`` there goes on): a
    Ray worker restarted after the kill does not die again. See docs/reliability.md."""
    spec = os.environ.get("VMORALS_KILL_AT")
    if not spec:
        return
    point, _, k = spec.rpartition(":")
    if point != name:
        return
    _KILL_COUNTS[name] = _KILL_COUNTS.get(name, 0) + 1
    if str(_KILL_COUNTS[name]) == k.strip():
        once = os.environ.get("VMORALS_KILL_ONCE")
        if once:
            try:
                os.close(os.open(once, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
            except FileExistsError:
                return
        os.kill(os.getpid(), signal.SIGKILL)
