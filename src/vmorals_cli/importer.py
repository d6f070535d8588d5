"""`vmorals import`: the user's own recordings and published datasets, written exactly as `collect` writes.

Three source layouts (see docs/import.md)::

    frames   DIR/<name>/frame_0000.png ...   one folder of PNG/JPEG frames per trajectory (ordered by the number
                                             in the file name: frame_2 before frame_10)
    video    DIR/<name>.mp4 | .avi ...       one video per trajectory (read with OpenCV)
    states   DIR/<name>.csv | .txt ...       one state per row (the MORALS layout), rendered through an env

plus a labels file of ``name,label`` lines (optional header; 1 = success, 0 = failure). Every trajectory becomes
``data/traj_NNNNN.npz`` (index = position of its name in natural order), written atomically by this process
(``data.trajectory_bytes``, ``fileio.atomic_write_bytes``).

Resuming: ``data/import.json`` (the import log, written after each trajectory) records per index the source name
and a hash of what was read for it (its files' contents, its label) and the settings used. A re-run with the same
source and settings skips every trajectory whose hash is unchanged, so an interrupted or failed import continues
where it stopped. A project that holds another dataset (collected, imported from another folder or with other
settings) is refused unless ``force``; with ``force`` the new dataset is built in ``data.new/`` (resumed there)
and swapped in for ``data/`` only when whole, so a failed or killed import leaves the old dataset as it was.

Where it runs: frames and videos are read in this process. State files are read and their columns mapped here (a
bad file stops the import before anything is rendered); the rows are rendered through an executor
(``executors.make_executor(workers, backend, address)``, as collect's rollouts): ``--workers N`` processes, or
``--backend ray`` actors, each building its env once (``_render_init``). A worker gets a trajectory's states and
returns its file's bytes (``_render_one``), and this process writes every file atomically, then the import log,
so the files are the same bytes whoever rendered them and no shared file system is needed. ``workers``, ``backend``
and ``address`` are not settings of the dataset: an import resumes one made with others.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import re
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from . import callbacks as _callbacks
from .callbacks import Callbacks
from .config import check_range, option
from .data import Trajectory, trajectory_bytes
from .errors import DataError, PluginError, UsageError
from .executors import address_option, backend_option, check_backend, make_executor
from .fileio import atomic_write_bytes, atomic_write_json, file_hash, kill_point, read_json, read_text
from .project import Project

__all__ = ["ImportConfig", "run", "read_labels", "read_state_file", "natural_key", "discover", "FORMATS"]

FORMATS = ("auto", "frames", "video", "states")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm")
STATE_SUFFIXES = (".csv", ".txt")
LABEL_FILE_NAMES = ("labels.csv", "labels.txt")
LOG_FORMAT = 1


@dataclass
class ImportConfig:
    source: str = option(".", "Folder of trajectories: sub-folders of frames, videos, or state CSVs/TXTs.",
                         parse=str, typed=Path, argument=True)
    labels: str | None = option(None, "Labels file of 'name,label' lines (1 = success).", "--labels", "-l",
                                show_default="SOURCE/labels.csv or labels.txt", parse=str, typed=Path)
    format: str = option("auto", "Source layout: auto (detected), frames, video or states.", "--format")
    env: str | None = option(None, "Environment whose renderer draws the state files (e.g. pendulum; format states "
                             "only).", "--env")
    size: int = option(64, "Rendered frame size in pixels (format states only).", "--size")
    columns: str | None = option(None, "CSV columns in the env's state order, e.g. 0,1 (format states only; "
                                 "default: all columns, which must match the env).", "--columns")
    wrap_angles: bool = option(True, "Store the states as the env's get_state() reports them: angles wrapped to "
                               "[-pi, pi), as collect stores them.", "--wrap-angles/--no-wrap-angles")
    subsample: int = option(1, "Keep every N-th frame / state row, starting with the first.", "--subsample")
    max_trajectories: int | None = option(None, "Import at most N trajectories (the first in natural order of "
                                          "their names).", "--max-trajectories")
    workers: int = option(1, "Processes that render the state files (each builds its env once); with --backend ray, "
                          "Ray actors (one CPU each). Format states only.", "--workers", "-w")
    backend: str = backend_option()
    address: str | None = address_option()
    force: bool = option(False, "Replace a different dataset already in the project.", "--force")

    def check(self) -> None:
        """Raise a one-line UsageError for a bad value; changes nothing."""
        if self.subsample < 1:
            raise UsageError(f"--subsample must be >= 1, got {self.subsample}")
        if self.max_trajectories is not None and self.max_trajectories < 1:
            raise UsageError(f"--max-trajectories must be >= 1, got {self.max_trajectories}")
        if self.size < 8:
            raise UsageError(f"--size must be >= 8 pixels, got {self.size}")
        check_range(self, "size", 8, 1024)
        check_range(self, "subsample", 1, 100_000)
        if self.format not in FORMATS:
            raise UsageError(f"--format {self.format!r} is not one of {', '.join(FORMATS)}")
        check_backend(self)


# ------------------------------------------------------------------------------------------------- helpers
def natural_key(name: str) -> tuple:
    """Sort key that orders the numbers inside a name numerically: 'traj_2' before 'traj_10'."""
    return tuple((0, int(t), "") if t.isdigit() else (1, 0, t) for t in re.split(r"(\d+)", name) if t != "")


def _names(items: list[str], n: int = 5) -> str:
    shown = ", ".join(items[:n])
    return shown + (f", ... ({len(items)} in all)" if len(items) > n else "")


def _count(items: list) -> str:
    return f"{len(items)} trajectory" if len(items) == 1 else f"{len(items)} trajectories"


def _split_fields(line: str) -> list[str]:
    parts = line.split(",") if "," in line else line.split()
    return [p.strip().strip('"').strip("'").strip() for p in parts]


def _content_lines(path: Path, what: str) -> Iterator[tuple[int, str, list[str], bool]]:
    """(line number, line, fields, whether it may be a header) for each non-blank, non-'#' line."""
    first = True
    for lineno, raw in enumerate(read_text(path, what, "utf-8-sig").splitlines(), 1):
        line = raw.strip()
        if line and not line.startswith("#"):
            yield lineno, line, _split_fields(line), first
            first = False


def read_labels(path: Path) -> dict[str, int]:
    """Parse a labels file: `name,label` (or whitespace-separated) lines, an optional header, '#' comments."""
    labels: dict[str, int] = {}
    first_line: dict[str, int] = {}
    for lineno, line, parts, header_allowed in _content_lines(path, "labels file"):
        if len(parts) != 2:
            if header_allowed:
                continue
            raise DataError(f"labels file {path} line {lineno}: expected 'name,label', got {len(parts)} fields")
        name, lab = parts
        try:
            value = float(lab)
        except ValueError:
            if header_allowed:
                continue
            raise DataError(f"labels file {path} line {lineno}: label {lab!r} of {name!r} is not 0 or 1") from None
        if value not in (0.0, 1.0) or not name:
            raise DataError(f"labels file {path} line {lineno}: label {lab!r} of {name!r} is not 0 or 1")
        if name in labels:
            raise DataError(f"labels file {path} line {lineno}: {name!r} is labelled twice (line {first_line[name]})")
        labels[name] = int(value)
        first_line[name] = lineno
    if not labels:
        raise DataError(f"labels file {path} holds no 'name,label' lines")
    return labels


def read_state_file(path: Path) -> np.ndarray:
    """Rows of numbers (comma or whitespace separated, optional header, '#' comments) -> float64 (T, n)."""
    rows: list[list[float]] = []
    width_line = 0
    for lineno, _line, parts, header_allowed in _content_lines(path, "state file"):
        try:
            row = [float(p) for p in parts]
        except ValueError:
            if header_allowed:
                continue
            column, bad = next((i, p) for i, p in enumerate(parts, 1) if not _is_float(p))
            # a link's target is not quoted: it may be a file whose content is not to be printed
            shown = "" if Path(path).is_symlink() else f": {bad[:40]!r}"
            raise DataError(f"state file {path} row {lineno}, column {column} is not a number{shown}") from None
        if not all(np.isfinite(row)):
            raise DataError(f"state file {path} row {lineno}: holds a non-finite value (nan or inf)")
        if rows and len(row) != len(rows[0]):
            raise DataError(
                f"state file {path} row {lineno} has {len(row)} columns, row {width_line} has {len(rows[0])}"
            )
        if not rows:
            width_line = lineno
        rows.append(row)
    if not rows:
        raise DataError(f"state file {path} holds no rows of numbers")
    return np.asarray(rows, dtype=np.float64)


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _frame_files(folder: Path) -> list[Path]:
    """The image files of a trajectory folder, ordered by the (last) number in their names."""
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
    numbered: dict[int, Path] = {}
    for p in files:
        nums = re.findall(r"\d+", p.stem)
        if not nums:
            raise DataError(f"frame file {p} has no frame number in its name (expected e.g. frame_0000.png)")
        n = int(nums[-1])
        if n in numbered:
            raise DataError(f"frame files {numbered[n]} and {p} have the same frame number {n}")
        numbered[n] = p
    return [numbered[n] for n in sorted(numbered)]


# ----------------------------------------------------------------------------------------------- discovery
@dataclass
class Item:
    name: str
    label: int
    files: list[Path]  # frame files (frames), or the one video / state file


def _kinds(source: Path, labels_path: Path) -> dict[str, dict[str, Path]]:
    """name -> path for each layout found in ``source``."""
    out: dict[str, dict[str, Path]] = {"frames": {}, "video": {}, "states": {}}
    for p in sorted(source.iterdir()):
        if p.name.startswith("."):
            continue
        kind, name = None, p.stem
        if p.is_dir():
            if any(c.is_file() and c.suffix.lower() in IMAGE_SUFFIXES for c in p.iterdir()):
                kind, name = "frames", p.name
        elif p.suffix.lower() in VIDEO_SUFFIXES:
            kind = "video"
        elif p.suffix.lower() in STATE_SUFFIXES and p.resolve() != labels_path.resolve():
            kind = "states"
        if kind is None:
            continue
        if name in out[kind]:  # a.txt and a.csv: one trajectory name, two files
            raise DataError(f"{out[kind][name].name} and {p.name} in {source} would both import as trajectory "
                            f"{name!r}: rename or move one of them")
        out[kind][name] = p
    return out


def discover(cfg: ImportConfig) -> tuple[str, Path, Path, list[Item]]:
    """Check the source folder and its labels file (of a checked config); -> (format, source, labels path, items in
    natural order)."""
    source = Path(cfg.source).expanduser().resolve()
    if not source.is_dir():
        raise DataError(f"source folder {source} does not exist or is not a folder")
    if cfg.labels:
        labels_path = Path(cfg.labels).expanduser().resolve()
    else:
        found = [source / n for n in LABEL_FILE_NAMES if (source / n).is_file()]
        if not found:
            raise UsageError(f"no labels file in {source}: pass --labels FILE (lines 'name,label', 1 = success)")
        labels_path = found[0]
    labels = read_labels(labels_path)
    kinds = _kinds(source, labels_path)
    fmt = cfg.format
    if fmt == "auto":
        present = [k for k, v in kinds.items() if v]
        if cfg.env and "states" in present:
            present = ["states"]
        if not present:
            raise DataError(
                f"source folder {source} holds no trajectories: expected sub-folders of frames, video files "
                f"({'/'.join(VIDEO_SUFFIXES)}) or state files (.csv/.txt); see docs/import.md"
            )
        if len(present) > 1:
            raise UsageError(f"source folder {source} holds {' and '.join(present)} trajectories: choose with --format")
        fmt = present[0]
    found = kinds[fmt]
    if not found:
        what = {"frames": "sub-folders of frames", "video": "video files", "states": "state files (.csv/.txt)"}[fmt]
        raise DataError(f"source folder {source} holds no {what} (--format {fmt})")
    # a labels file may name a file with its extension
    by_label: dict[str, int] = {}
    given: dict[str, str] = {}
    for name, lab in labels.items():
        if "/" in name or "\\" in name or name in (".", ".."):
            raise DataError(f"labels file {labels_path} names {name!r}, a path: name each trajectory by its file or "
                            f"folder name in {source}")
        key = name if name in found else Path(name).stem if fmt != "frames" and Path(name).stem in found else name
        if key in by_label:  # "a" and "a.txt": one trajectory labelled twice
            raise DataError(f"labels file {labels_path} labels trajectory {key!r} twice (as {given[key]!r} and "
                            f"{name!r}): keep one line")
        by_label[key], given[key] = lab, name
    unknown = sorted(set(by_label) - set(found), key=natural_key)
    if unknown:
        raise DataError(
            f"labels file {labels_path} names {_count(unknown)} that {'is' if len(unknown) == 1 else 'are'} not in "
            f"{source}: {_names(unknown)}"
        )
    unlabelled = sorted(set(found) - set(by_label), key=natural_key)
    if unlabelled:
        raise DataError(
            f"labels file {labels_path} has no label for {_count(unlabelled)} found in {source}: "
            f"{_names(unlabelled)}"
        )
    items = []
    for name in sorted(found, key=natural_key):
        p = found[name]
        files = _frame_files(p) if fmt == "frames" else [p]
        items.append(Item(name, by_label[name], files))
    return fmt, source, labels_path, items


# ------------------------------------------------------------------------------------------------- readers
def _quiet_cv2() -> Any:
    """cv2 with OpenCV's and FFmpeg's own logging off (a user's setting of OPENCV_LOG_LEVEL or
    OPENCV_FFMPEG_LOGLEVEL is kept): a file it cannot read is reported by our one error line, not by `[ WARN ]` or
    FFmpeg lines before it."""
    import os

    os.environ.setdefault("OPENCV_LOG_LEVEL", "OFF")  # read when cv2 is first imported
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # read when a capture opens (AV_LOG_QUIET)
    import cv2

    if "OPENCV_LOG_LEVEL" not in os.environ or os.environ["OPENCV_LOG_LEVEL"] == "OFF":
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # cv2 was imported before
    return cv2


#: The most pixels a frame file may hold (checked in its header before it is decoded).
MAX_FRAME_PIXELS = 4096 * 4096


def image_size(raw: bytes) -> tuple[int, int] | None:
    """(width, height) a PNG or JPEG declares in its header, read without decoding; None when not found."""
    import struct

    if raw[:8] == b"\x89PNG\r\n\x1a\n" and len(raw) >= 24 and raw[12:16] == b"IHDR":
        return struct.unpack(">II", raw[16:24])
    if raw[:2] == b"\xff\xd8":
        i = 2
        while i + 9 <= len(raw):
            if raw[i] != 0xFF:
                return None
            marker = raw[i + 1]
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                i += 2
                continue
            length = struct.unpack(">H", raw[i + 2:i + 4])[0]
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # a start of frame
                height, width = struct.unpack(">HH", raw[i + 5:i + 9])
                return width, height
            i += 2 + length
    return None


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    """The process's stderr (file descriptor 2) sent to /dev/null for the body: a C library's own lines."""
    import os
    import sys

    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _decode_image(path: Path) -> np.ndarray:
    """One frame file -> uint8 (H, W) grey or (H, W, 3) RGB."""
    cv2 = _quiet_cv2()

    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DataError(f"frame file {path} cannot be read: {exc.strerror}") from exc
    if not raw:
        raise DataError(f"frame file {path} is empty")
    size = image_size(raw)
    if size is not None and (size[0] * size[1] > MAX_FRAME_PIXELS or min(size) <= 0):
        raise DataError(f"frame file {path} declares {size[0]} x {size[1]} pixels, more than the "
                        f"{MAX_FRAME_PIXELS:,} vmorals decodes (or none): not a frame to import")
    try:
        with _quiet_stderr():  # libpng / libjpeg print their own warning lines for a damaged file
            img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error:
        img = None
    if img is None or img.size == 0:
        raise DataError(f"frame file {path} is not a readable PNG/JPEG image")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise DataError(f"frame file {path} has {img.dtype} pixels: expected 8- or 16-bit")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[:, :, :3]
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


def _binary_frames(frames: list[np.ndarray]) -> np.ndarray | None:
    """(T, H, W) with values {0, 255} when every frame is grey (or grey stored as RGB) with two levels only."""
    out = []
    for f in frames:
        if f.ndim == 3:
            if not (np.array_equal(f[..., 0], f[..., 1]) and np.array_equal(f[..., 0], f[..., 2])):
                return None
            f = f[..., 0]
        vals = np.unique(f)
        if not (set(vals.tolist()) <= {0, 255} or set(vals.tolist()) <= {0, 1}):
            return None
        out.append(np.where(f > 0, 255, 0).astype(np.uint8))
    return np.stack(out)


def _check_size(path: Path, shape: tuple, first: tuple, first_path: Path) -> None:
    if shape[:2] != first[:2]:
        raise DataError(
            f"frame {path} is {shape[1]}x{shape[0]} but {first_path.name} of the same trajectory is "
            f"{first[1]}x{first[0]}: all frames of a trajectory must have one size"
        )


def read_frames(item: Item, subsample: int) -> np.ndarray:
    files = item.files[::subsample]
    frames = []
    for p in files:
        img = _decode_image(p)
        if frames:
            _check_size(p, img.shape, frames[0].shape, files[0])
        frames.append(img)
    binary = _binary_frames(frames)
    if binary is not None:
        return binary
    return np.stack([np.repeat(f[:, :, None], 3, axis=2) if f.ndim == 2 else f for f in frames])


def read_video(item: Item, subsample: int) -> np.ndarray:
    cv2 = _quiet_cv2()

    path = item.files[0]
    if path.stat().st_size == 0:
        raise DataError(f"video {path} is empty")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise DataError(f"video {path} cannot be opened (unreadable, or a codec OpenCV lacks)")
        frames: list[np.ndarray] = []
        k = 0
        while True:
            ok, img = cap.read()
            if not ok or img is None:
                break
            if k % subsample == 0:
                if frames and img.shape != frames[0].shape:
                    raise DataError(f"video {path} frame {k} is {img.shape[1]}x{img.shape[0]}, frame 0 is "
                                    f"{frames[0].shape[1]}x{frames[0].shape[0]}: all frames must have one size")
                frames.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if img.ndim == 3 else img)
            k += 1
    finally:
        cap.release()
    if not frames:
        raise DataError(f"video {path} has no readable frames (empty, truncated or a codec OpenCV lacks)")
    arr = np.stack(frames)
    return arr if arr.ndim == 4 else np.repeat(arr[..., None], 3, axis=3)


# ---------------------------------------------------------------------------------------------- state path
class StateRenderer:
    """Maps CSV columns onto an env's state and renders each row through ``set_state`` + ``render``."""

    def __init__(self, cfg: ImportConfig):
        from . import registry
        
        if not cfg.env:
            names = ", ".join(sorted(registry.entries(registry.ENV_GROUP))) or "none"
            raise UsageError(f"state trajectories need --env NAME to render them (available: {names})")
        cls = registry.load(registry.ENV_GROUP, cfg.env)
        try:
            self.env = cls(render_mode="rgb_array", size=cfg.size)
        except Exception as exc:
            raise PluginError(f"environment {cfg.env!r} failed to start: {type(exc).__name__}: {exc}".splitlines()[0])
        self.name = cfg.env
        self.state_names = tuple(getattr(self.env, "state_names", ()))
        from .envs.base import env_angle_mask

        self.angles = [bool(a) for a in env_angle_mask(self.env)]
        if not self.state_names:
            raise PluginError(f"environment {cfg.env!r} has no state_names: it cannot render state files")
        self.columns = _parse_columns(cfg.columns)
        if self.columns is not None and len(self.columns) != len(self.state_names):
            raise UsageError(
                f"--columns {cfg.columns} picks {len(self.columns)} columns but env {cfg.env!r} has "
                f"{len(self.state_names)} state variables ({', '.join(self.state_names)})"
            )
        self.wrap = cfg.wrap_angles
        self.env.reset(seed=0)

    def map_states(self, path: Path, raw: np.ndarray) -> np.ndarray:
        n = len(self.state_names)
        if self.columns is None:
            if raw.shape[1] != n:
                raise DataError(
                    f"state file {path} has {raw.shape[1]} columns but env {self.name!r} expects {n} "
                    f"({', '.join(self.state_names)}): pick them with --columns"
                )
            states = raw.copy()
        else:
            if max(self.columns) >= raw.shape[1]:
                raise DataError(
                    f"state file {path} has {raw.shape[1]} columns; --columns asks for column {max(self.columns)} "
                    f"(env {self.name!r} expects {', '.join(self.state_names)})"
                )
            states = raw[:, list(self.columns)].copy()
        return states

    def render(self, path: Path, states: np.ndarray) -> np.ndarray:
        """Frames of the rows of ``states``; with wrap_angles the rows become the env's own ``get_state()`` (which
        wraps its angles, as collect stores them)."""
        frames = []
        for k, s in enumerate(states):
            try:
                self.env.set_state(s)
                frames.append(np.asarray(self.env.render(), dtype=np.uint8))
                if self.wrap:
                    states[k] = self.env.get_state()
            except Exception as exc:
                raise DataError(
                    f"state file {path} row {k + 1}: env {self.name!r} cannot render it: {type(exc).__name__}: {exc}"
                    .splitlines()[0]
                ) from exc
            kill_point("import.render")
        return np.stack(frames)

    def close(self) -> None:
        close = getattr(self.env, "close", None)
        if close is not None:
            close()


def _parse_columns(spec: str | None) -> tuple[int, ...] | None:
    if spec is None or spec == "":
        return None
    try:
        cols = tuple(int(c) for c in spec.split(","))
    except ValueError:
        raise UsageError(f"--columns {spec!r} must be comma-separated column numbers, e.g. 0,1") from None
    if any(c < 0 for c in cols) or len(set(cols)) != len(cols):
        raise UsageError(f"--columns {spec!r} must be distinct column numbers >= 0")
    return cols


# --------------------------------------------------------------------------------------------- bookkeeping
def _settings(cfg: ImportConfig, fmt: str, source: Path) -> dict[str, Any]:
    """What, beside the source files, decides the imported data (a change makes it a different dataset)."""
    s: dict[str, Any] = {"source": str(source), "format": fmt, "subsample": cfg.subsample}
    if fmt == "states":
        s.update(env=cfg.env, size=cfg.size, columns=cfg.columns, wrap_angles=cfg.wrap_angles)
    return s


def _item_hash(item: Item, fmt: str) -> str:
    h = hashlib.sha256()
    h.update(json.dumps([item.name, item.label, fmt]).encode())
    base = item.files[0].parent
    for p in item.files:
        h.update(str(p.relative_to(base)).encode())
        try:
            h.update(file_hash(p).encode())
        except OSError as exc:
            raise DataError(f"file {p} cannot be read: {exc.strerror}") from exc
    return "sha256:" + h.hexdigest()


def _describe_existing(project: Project, log: dict[str, Any] | None, settings: dict[str, Any]) -> str:
    old = (log or {}).get("settings") or {}
    if old.get("source") == settings["source"]:
        diff = [f"{k} {old.get(k)!r}" for k in sorted(set(old) | set(settings)) if old.get(k) != settings.get(k)]
        return f"imported from the same folder with other settings: {', '.join(diff)}"
    if old.get("source"):
        return f"imported from {old['source']}"
    rec = project.record("data")
    if rec:
        return f"written by `vmorals {rec.get('command', 'collect')}`"
    return "of unknown origin"


def _load_log(project: Project, staged: bool = False) -> dict[str, Any] | None:
    path = project.staged(project.import_log_path, "data") if staged else project.import_log_path
    if not path.exists():
        return None
    try:
        log = read_json(path, "import log")
    except DataError:
        return None
    return log if isinstance(log, dict) and log.get("format") == LOG_FORMAT else None


def _check_target(project: Project, settings: dict, planned: dict[int, str], force: bool
                  ) -> tuple[dict[str, dict], bool]:
    """-> (the log's {index: {"hash", "frames"}} of trajectories that can be kept, whether the new dataset is built
    in data.new/ to replace the one in data/); refuses another dataset unless force. Nothing is removed here: a
    replaced dataset goes only when the new one is whole (Project.swap_in)."""
    existing = project.trajectory_indices()
    log = _load_log(project)
    same = log is not None and log.get("settings") == settings
    extra = [i for i in existing if i not in planned]
    if existing and (not same or extra):
        if not force:
            why = "" if same else f" ({_describe_existing(project, log, settings)})"
            if same and extra:
                why = f" ({len(existing)} trajectories, more than the {len(planned)} asked for now)"
            raise UsageError(
                f"project {project.root} already holds a different dataset of {len(existing)} trajectories{why}: "
                "use a new --project or --force to replace it"
            )
        return _kept(project, settings, staged=True), True
    if not same:
        return {}, False
    return _kept(project, settings), False


def _kept(project: Project, settings: dict, staged: bool = False) -> dict[str, dict]:
    """The log's items whose trajectory files are there (in data.new/ when ``staged``: a set of other settings
    there is an unfinished replacement, removed)."""
    log = _load_log(project, staged)
    if log is None or log.get("settings") != settings:
        if staged:
            shutil.rmtree(project.staging_dir("data"), ignore_errors=True)
        return {}
    existing = project.trajectory_indices(staged=staged)
    kept = {int(k): v for k, v in (log.get("items") or {}).items() if isinstance(v, dict) and str(k).isdigit()}
    return {str(i): kept[i] for i in existing if i in kept}


def _write_log(project: Project, settings: dict, items: dict[str, dict], staged: bool = False) -> None:
    path = project.staged(project.import_log_path, "data") if staged else project.import_log_path
    atomic_write_json(path, {"format": LOG_FORMAT, "settings": settings, "items": items})


# ---------------------------------------------------------------------------------------------------- run
def run(project: Project, cfg: ImportConfig, callbacks: Callbacks | None = None) -> dict[str, Any]:
    """Import the trajectories of ``cfg.source`` into ``project``'s data/ and record the ``data`` stage."""
    cfg.check()
    fmt, source, labels_path, items = discover(cfg)
    if cfg.max_trajectories is not None:
        items = items[: cfg.max_trajectories]
    classes = {it.label for it in items}
    if len(classes) < 2:
        only = items[0].label
        raise DataError(
            f"labels file {labels_path} labels all {len(items)} imported trajectories {only} "
            f"({'success' if only else 'failure'}): the contrastive loss and the score need both success (1) "
            "and failure (0) trajectories"
        )
    if fmt != "states" and (cfg.env or cfg.columns):
        raise UsageError(f"--env/--columns apply to state files only, but {source} holds {fmt} trajectories")
    if fmt != "states" and (cfg.workers > 1 or cfg.backend != "local"):
        raise UsageError(f"--workers/--backend render state files; {source} holds {fmt} trajectories, which are "
                         "read in this process: leave them out")
    probe = None
    if fmt == "states":  # checks --env and --columns here, maps the columns; the executor's workers render
        probe = StateRenderer(cfg)
        probe.close()
    with contextlib.ExitStack() as stack:  # closes a Ray executor whatever happens
        # --backend ray connects now: a cluster that does not answer stops the import before anything is written
        remote = None
        if cfg.backend != "local":
            remote = stack.enter_context(make_executor(cfg.workers, cfg.backend, cfg.address))
        return _import(project, cfg, fmt, source, labels_path, items, probe, remote, _callbacks.of(callbacks), stack)


def _import(
    project: Project,
    cfg: ImportConfig,
    fmt: str,
    source: Path,
    labels_path: Path,
    items: list[Item],
    probe: StateRenderer | None,
    remote: Any,
    cb: Callbacks,
    stack: contextlib.ExitStack,
) -> dict[str, Any]:
    """Write the trajectories that are not there yet (or changed), then the manifest record."""
    settings = _settings(cfg, fmt, source)
    hashes = {i: _item_hash(it, fmt) for i, it in enumerate(items)}
    rec = project.start("data", params=asdict(cfg))
    project.recover_swap("data")
    done, staged = _check_target(project, settings, dict(hashes), cfg.force)
    where = (lambda p: project.staged(p, "data")) if staged else (lambda p: p)  # noqa: E731
    skip = [i for i in range(len(items))
            if done.get(str(i), {}).get("hash") == hashes[i] and where(project.traj_path(i)).exists()]
    todo = sorted(set(range(len(items))) - set(skip))
    frames_total = sum(int(done[str(i)].get("frames", 0)) for i in skip)
    executor = None
    if probe is not None and todo:
        executor = stack.enter_context(remote or make_executor(min(cfg.workers, len(todo))))
    log_items = dict(done)
    with cb.task(f"importing {fmt}", len(items)) as task:
        task.advance(len(skip))
        for i, n_frames, data in _trajectories(cfg, fmt, items, todo, probe, executor):
            atomic_write_bytes(where(project.traj_path(i)), data)
            log_items[str(i)] = {"hash": hashes[i], "frames": n_frames, "name": items[i].name}
            frames_total += n_frames
            _write_log(project, settings, log_items, staged)
            task.advance()
            kill_point("import")
    if staged:
        project.swap_in("data")  # the whole new dataset replaces the old one; the record follows
    outputs = [project.traj_path(i) for i in range(len(items))]
    source_hash = "sha256:" + hashlib.sha256(
        json.dumps({"settings": settings, "items": [hashes[i] for i in range(len(items))]}).encode()
    ).hexdigest()
    figures = {
        "trajectories": len(items),
        "frames": frames_total,
        "success_fraction": round(sum(it.label for it in items) / len(items), 4),
        "format": fmt,
        "imported": len(todo),
        "skipped": len(skip),
    }
    return rec.finish(
        inputs={"source": str(source), "source_hash": source_hash, "labels": str(labels_path)},
        outputs=outputs,
        figures=figures,
        command="import",
        extra={
            "state_names": list(probe.state_names) if probe is not None else [],
            "angles": probe.angles if probe is not None else [],
        },
    )


def _trajectories(cfg: ImportConfig, fmt: str, items: list[Item], todo: list[int], probe: StateRenderer | None,
                  executor: Any) -> Iterator[tuple[int, int, bytes]]:
    """(index, frames, the trajectory file's bytes) of each trajectory of ``todo``, as each is made: frames and
    videos are read here, in order; state files are all read and mapped here first, then rendered by the
    executor's workers (in the order they finish)."""
    if probe is None:
        read = read_frames if fmt == "frames" else read_video
        for i in todo:
            yield _trajectory(i, items[i], read(items[i], cfg.subsample), None)
        return
    tasks = [(i, items[i], probe.map_states(items[i].files[0], read_state_file(items[i].files[0])[:: cfg.subsample]))
             for i in todo]
    if tasks:
        yield from executor.map_unordered(_render_init, (asdict(cfg),), _render_one, tasks, _render_close)


def _trajectory(index: int, item: Item, frames: np.ndarray, states: np.ndarray | None) -> tuple[int, int, bytes]:
    """(index, frames, file bytes) of an imported trajectory (no states: (T, 0); no actions, seed -1)."""
    if states is None:
        states = np.zeros((len(frames), 0), dtype=np.float64)
    traj = Trajectory(frames, states, np.zeros((len(frames), 0)), item.label, -1, item.name)
    return index, len(frames), trajectory_bytes(traj)


# ---------------------------------------------------------------------------------- the render workers
#: a render worker's StateRenderer, built once per worker by _render_init
_WORKER: dict[str, StateRenderer] = {}


def _render_init(cfg_dict: dict[str, Any]) -> None:
    """Build the worker's env (a StateRenderer of the import's config)."""
    _WORKER["renderer"] = StateRenderer(ImportConfig(**cfg_dict))


def _render_close() -> None:
    renderer = _WORKER.pop("renderer", None)
    if renderer is not None:
        renderer.close()


def _render_one(task: tuple[int, Item, np.ndarray]) -> tuple[int, int, bytes]:
    """Render one trajectory's (mapped) states: (index, frames, its file's bytes, which the driver writes)."""
    index, item, states = task
    states = np.array(states, dtype=np.float64)  # writable (render wraps it in place); Ray's arrays are read-only
    frames = _WORKER["renderer"].render(item.files[0], states)
    return _trajectory(index, item, frames, states)

