"""The ``mask`` stage (psi in the paper): RGB frames -> binary masks of the system, resized to ``size``.

Method (``--method``): ``segmentation`` takes the exact masks collect recorded with the frames (the trajectory
files' ``segmentation`` arrays, MuJoCo segmentation rendering: collect.py), crops them (``--crop``) and resizes them
as below; ``colour`` segments the frames by colour (below); ``auto`` (the default) is ``segmentation`` when the data
record says collect recorded them (its ``segmentation`` entry) and no colour option is given (``--noise``,
``--denoise``, ``--background``, ``--hsv-range``, ``--threshold`` other than the default, ``--otsu``), else ``colour``:
data collected before the masks were recorded and imported videos mask by colour as before; a test-time shift
(``collect --appearance``, with plates) is ``background``, never the exact masks. ``background`` subtracts a static background per trajectory: the background plate collect recorded with it (or
``--plate FILE``, one image of the empty scene for every trajectory: imported footage of a fixed camera), or a model
learnt from the trajectory's frames (the per-pixel median, OpenCV's MOG2 / KNN); the distance to it over Otsu's
threshold (at least ``BG_FLOOR``) or ``--bg-threshold``; then the colour method's clean-up below.

Colour, per frame: crop (optional) -> Gaussian noise (optional, sigma in 0-255 intensity units, seeded per trajectory) ->
denoise (optional: median blur, and the threshold raised to at least Otsu's) -> foreground = pixels whose colour is farther than ``threshold`` (max channel
difference, 0-255) from the background colour (given, or the median of the frame border), or inside an HSV range
when ``hsv_range`` is set, or Otsu's threshold on that distance when ``threshold`` is None -> morphological open
(2x2 kernel) then close -> (denoise: keep the connected components of at least 10% of the largest one's area) -> resize with
INTER_AREA to ``size`` x ``size`` and binarise again at 0.5. Frames stored already binary ((T, H, W) of 0/1 or
0/255) skip the segmentation: they are cropped, resized and binarised.

Masks are ``uint8`` {0, 1}. Resuming: the parameters of the masks on disk are kept in ``masks/.mask.json`` with
the run id of the data they came from; when both match, existing whole mask files are kept. A set of other
parameters is built in ``masks.new/`` (resumed there after a kill) and swapped in for ``masks/`` when whole, so the
previous masks and their record stay as they were until then.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from . import callbacks as _callbacks
from .callbacks import Callbacks
from .config import check_finite, check_range, option
from .data import has_segmentation, load_trajectory, save_masks, load_masks
from .errors import DataError, UsageError
from .fileio import atomic_write_bytes, atomic_write_json, kill_point, read_json
from .project import Project

__all__ = ["MaskConfig", "run", "mask_frames", "mask_segmentation", "preview_image", "resolve_method", "frames_shape", "METHODS", "BG_MODELS",
           "MAX_EMPTY_FRACTION"]

#: A mask set with more empty masks than this (a share of all frames) is refused: nothing can be learnt from it.
MAX_EMPTY_FRACTION = 0.5
#: ``--method`` values.
METHODS = ("auto", "colour", "segmentation", "background")
#: ``--bg-model`` values: the static-background model of ``--method background``.
BG_MODELS = ("auto", "plate", "median", "mog2", "knn")
#: The lowest distance to the background (0-255) ``--method background`` counts as the system when Otsu's threshold
#: is used (``--bg-threshold`` left out): a frame without the system, or with noise only, is not split at noise level.
BG_FLOOR = 20.0


def _ints(n: int, flag: str) -> Callable[[str], tuple[int, ...]]:
    """The parser of a ``--flag a,b,...`` option of ``n`` comma-separated integers (a one-line UsageError else)."""

    def parse(text: str) -> tuple[int, ...]:
        try:
            vals = tuple(int(v) for v in text.replace(" ", "").split(","))
        except ValueError:
            vals = ()
        if len(vals) != n:
            raise UsageError(f"{flag} takes {n} comma-separated integers, got {text!r}")
        return vals

    return parse


@dataclass
class MaskConfig:
    size: int = option(32, "Output mask size in pixels (square).", "--size")
    method: str = option("auto", "How the masks are made: segmentation (the exact masks collect recorded from "
                         "MuJoCo's segmentation rendering), colour (the colour threshold: --threshold, --otsu, "
                         "--hsv-range, --background), background (a static background per trajectory, for a fixed "
                         "camera and any background: --bg-model, --bg-threshold, --plate; what a real camera gives) or "
                         "auto (colour when a colour option is given; else background for a `collect --appearance` "
                         "test set, segmentation where collect recorded it, else colour).",
                         "--method")
    bg_model: str = option("auto", "The background model of --method background, per trajectory: plate (the "
                           "background plate collect recorded: its view without the system), median (the per-pixel "
                           "median over its frames), each then --threshold on the max channel distance to it; mog2 or "
                           "knn (OpenCV's MOG2 / KNN subtractors learnt over its frames, then applied to each with "
                           "their own default thresholds); auto: plate where the trajectory has one, else median.",
                           "--bg-model")
    bg_threshold: float | None = option(None, "Distance (max over channels, 0-255) to the background model above "
                                        "which a pixel is the system, for --method background with --bg-model "
                                        "plate or median.", "--bg-threshold",
                                        show_default=f"Otsu's per frame, at least {BG_FLOOR:g}")
    noise: float = option(0.0, "Standard deviation of the Gaussian noise added to the RGB frames before masking, "
                          "in 0-255 units (0 = none).", "--noise")
    denoise: bool = option(False, "Median-filter before segmenting and keep only the large connected components "
                           "after.", "--denoise")
    threshold: float | None = option(40.0, "Colour distance (max over channels, 0-255) to the background above "
                                     "which a pixel is the system (None = Otsu: --otsu).", "--threshold")
    background: tuple[int, int, int] | None = option(
        None, "Background colour R,G,B (0-255).", "--background", show_default="median of the frame border",
        parse=_ints(3, "--background"))
    hsv_range: tuple[int, int, int, int, int, int] | None = option(
        None, "Foreground HSV range h0,s0,v0,h1,s1,v1 (OpenCV units, H 0-179); overrides the threshold.",
        "--hsv-range", parse=_ints(6, "--hsv-range"))
    plate: str | None = option(None, "An image file (PNG, JPEG) of the empty scene, the frames' size: the background "
                               "plate of every trajectory for --method background (imported footage of a fixed "
                               "camera); it replaces the plates collect recorded.", "--plate", metavar="FILE")
    crop: tuple[int, int, int, int] | None = option(
        None, "Crop box x0,y0,x1,y1 in frame pixels, applied first (default: the whole frame).", "--crop",
        parse=_ints(4, "--crop"))
    seed: int = option(0, "Seed of the image noise (trajectory i uses a seed derived from (seed, i)).", "--seed")

    def check(self) -> None:
        """Raise a one-line UsageError for a bad value, naming the allowed range (NaN refused); changes nothing."""
        check_finite(self)
        if self.size <= 0:
            raise UsageError(f"--size must be positive, got {self.size}")
        check_range(self, "size", 8, 1024, "masks below 8 px lose the system")
        if self.noise < 0:
            raise UsageError(f"--noise must be >= 0, got {self.noise}")
        check_range(self, "noise", 0, 255, "a standard deviation in 0-255 intensity units")
        check_range(self, "seed", 0, None)
        if self.method not in METHODS:
            raise UsageError(f"--method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if self.bg_model not in BG_MODELS:
            raise UsageError(f"--bg-model must be one of {', '.join(BG_MODELS)}, got {self.bg_model!r}")
        if self.method != "background" and self.bg_model != BG_MODELS[0]:
            raise UsageError(f"--bg-model {self.bg_model} is the background model of --method background: add "
                             "--method background, or leave it out")
        if self.bg_threshold is not None and not 0 <= self.bg_threshold < 255:
            raise UsageError(f"--bg-threshold must be in [0, 255), got {self.bg_threshold}")
        if self.method != "background" and self.plate is not None:
            raise UsageError("--plate is the background plate of --method background: add --method background, or "
                             "leave it out")
        if self.plate is not None and self.bg_model in ("median", "mog2", "knn"):
            raise UsageError(f"--plate is not used by --bg-model {self.bg_model}: use --bg-model plate or auto")
        if self.method != "background" and self.bg_threshold is not None:
            raise UsageError("--bg-threshold is the threshold of --method background: add --method background, or "
                             "use --threshold (the colour method's)")
        if self.method == "background":
            fixed = [f for f in colour_options(self) if f not in ("--noise", "--denoise")]
            if fixed:
                raise UsageError(f"--method background takes no {', '.join(fixed)}: options of the colour method (it "
                                 "models each trajectory's background from its plate or frames; its threshold is "
                                 "--bg-threshold)")
        if self.method == "segmentation" and colour_options(self):
            raise UsageError(f"--method segmentation takes no {', '.join(colour_options(self))}: options of the colour "
                             "method (the segmentation masks are exact); leave them out, or use --method colour")
        for flag, values, highs, what in (("--background", self.background, (255,) * 3, "R, G, B 0-255"),
                                          ("--hsv-range", self.hsv_range, (179, 255, 255) * 2,
                                           "H 0-179, S and V 0-255, OpenCV units")):
            if values is not None and not all(0 <= v <= h for v, h in zip(values, highs)):
                raise UsageError(f"{flag} {','.join(map(str, values))} is out of range ({what})")
        if self.threshold is not None and not 0 <= self.threshold < 255:
            raise UsageError(f"--threshold must be in [0, 255), got {self.threshold}")
        if self.crop is not None:
            x0, y0, x1, y1 = self.crop
            if x0 < 0 or y0 < 0 or x1 <= x0 or y1 <= y0:
                raise UsageError(f"--crop {self.crop} must be x0,y0,x1,y1 with 0 <= x0 < x1 and 0 <= y0 < y1")


def colour_options(cfg: MaskConfig) -> list[str]:
    """The options given that only the colour method uses (their flags): auto picks colour when there are any."""
    default = MaskConfig()
    out = [flag for flag, on in (("--noise", cfg.noise > 0), ("--denoise", cfg.denoise),
                                 ("--background", cfg.background is not None), ("--hsv-range", cfg.hsv_range is not None))
           if on]
    if cfg.threshold != default.threshold:
        out.append("--otsu" if cfg.threshold is None else "--threshold")
    return out


def shifted_test_set(data_rec: dict[str, Any]) -> bool:
    """Whether the data are a test-time shift (``collect --appearance``) with background plates: ``auto`` masks them
    with ``background`` (the plate), as a real camera could, not with the exact segmentation."""
    shift = data_rec.get("appearance")
    return isinstance(shift, dict) and shift.get("mode") == "shift" and data_rec.get("plates") is True


def resolve_method(cfg: MaskConfig, data_rec: dict[str, Any]) -> str:
    """``colour``, ``segmentation`` or ``background``: ``cfg.method``, with ``auto`` resolved against the data record
    (background for a shifted test set, ``shifted_test_set``); a
    segmentation request on data without recorded masks is a one-line UsageError saying why and what works."""
    recorded = isinstance(data_rec.get("segmentation"), dict)
    if cfg.method == "auto":
        if colour_options(cfg):
            return "colour"
        if shifted_test_set(data_rec):  # scored with the masks a real camera gives, never the exact ones
            return "background"
        return "segmentation" if recorded else "colour"
    if cfg.method == "background":
        return cfg.method
    if cfg.method == "segmentation" and not recorded:
        why = ("this data came from `vmorals import`" if data_rec.get("command") == "import" else
               "this dataset was collected without them (before they were recorded, with --no-segmentation, or from "
               "an env without segmentation rendering)")
        raise UsageError(f"--method segmentation needs the segmentation masks `vmorals collect` records from a MuJoCo "
                         f"env, and {why}: use --method colour or auto (--threshold, --otsu, --hsv-range, "
                         "--background)")
    return cfg.method


def _crop(frames: np.ndarray, cfg: MaskConfig) -> np.ndarray:
    if cfg.crop is None:
        return frames
    x0, y0, x1, y1 = cfg.crop
    if x1 > frames.shape[2] or y1 > frames.shape[1]:
        raise UsageError(f"--crop {cfg.crop} lies outside the {frames.shape[2]}x{frames.shape[1]} frames")
    return frames[:, y0:y1, x0:x1]


def _resize(fg: np.ndarray, size: int) -> np.ndarray:
    """Foreground images (T, H, W) of 0/255 -> uint8 (T, size, size) {0, 1}: INTER_AREA, then binarised at 0.5."""
    import cv2

    out = np.empty((fg.shape[0], size, size), dtype=np.uint8)
    for t in range(fg.shape[0]):
        out[t] = cv2.resize(fg[t], (size, size), interpolation=cv2.INTER_AREA) >= 128
    return out


def mask_segmentation(segmentation: np.ndarray, frames: np.ndarray, cfg: MaskConfig) -> tuple[np.ndarray, np.ndarray]:
    """(masks uint8 (T, size, size) in {0,1}, the frames cropped) from recorded segmentation masks (bool (T, H, W)):
    cropped and resized as the colour method's foreground is."""
    fg = _crop(np.asarray(segmentation, dtype=bool), cfg).astype(np.uint8) * 255
    return _resize(fg, cfg.size), _crop(np.asarray(frames), cfg)


def _background(frame: np.ndarray) -> np.ndarray:
    border = np.concatenate([frame[0], frame[-1], frame[:, 0], frame[:, -1]], axis=0)
    return np.median(border, axis=0)


def mask_frames(frames: np.ndarray, cfg: MaskConfig, rng: np.random.Generator | None = None,
                plate: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(masks uint8 (T, size, size) in {0,1}, the frames as segmented (after crop and noise), uint8). ``plate``: the
    trajectory's background plate (uint8 (H, W, 3)), for ``--method background``."""
    import cv2

    frames = _crop(np.asarray(frames), cfg)
    binary_input = frames.ndim == 3
    if plate is not None and cfg.method == "background" and not binary_input:
        plate = _crop(np.asarray(plate)[None], cfg)[0]
    else:
        plate = None
    if cfg.noise > 0:
        rng = rng or np.random.default_rng(cfg.seed)
        if plate is not None:  # a plate is shot by the same camera: as noisy as the frames
            noise = rng.normal(0.0, cfg.noise, plate.shape).astype(np.float32)
            plate = np.clip(plate.astype(np.float32) + noise, 0, 255).astype(np.uint8)
        noisy = frames.astype(np.float32) + rng.normal(0.0, cfg.noise, frames.shape).astype(np.float32)
        if binary_input:
            noisy = frames.astype(np.float32) * (255.0 if frames.max() <= 1 else 1.0) + (noisy - frames)
        frames = np.clip(noisy, 0, 255).astype(np.uint8)
    if binary_input and cfg.noise == 0:
        fg = (frames > 0).astype(np.uint8) * 255
        seen = fg
    elif cfg.method == "background" and not binary_input:
        seen = frames
        fg = _background_subtract(frames, cfg, plate)
    else:
        seen = frames
        bg = None if binary_input or cfg.background is None else np.asarray(cfg.background, dtype=np.float32)
        if bg is None and not binary_input and cfg.hsv_range is None:
            bg = _background(frames[0]).astype(np.float32)
        fg = np.empty(frames.shape[:3], dtype=np.uint8)
        for t in range(frames.shape[0]):
            img = frames[t]
            if cfg.denoise:
                img = cv2.medianBlur(img, 5)
            if cfg.hsv_range is not None and not binary_input:
                hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
                m = cv2.inRange(hsv, np.array(cfg.hsv_range[:3], np.uint8), np.array(cfg.hsv_range[3:], np.uint8))
            else:
                dist = img.astype(np.float32) if binary_input else np.abs(img.astype(np.float32) - bg).max(axis=2)
                d8 = np.clip(dist, 0, 255).astype(np.uint8)
                if cfg.threshold is None or binary_input:
                    _, m = cv2.threshold(d8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
                else:
                    th = cfg.threshold
                    if cfg.denoise:  # noisy background: never below Otsu's split of this frame
                        th = max(th, cv2.threshold(d8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)[0])
                    m = (dist > th).astype(np.uint8) * 255
            fg[t] = _clean(m, cfg.denoise)
    return _resize(fg, cfg.size), seen


def _clean(m: np.ndarray, denoise: bool) -> np.ndarray:
    """A foreground image (0/255) opened then closed with a 2x2 kernel (a 3x3 opening would erase the 2-3 px wide
    links of 64 px frames); with denoise, only the large connected components kept."""
    import cv2

    kernel = np.ones((2, 2), np.uint8)
    # the opposite anchors make the even kernel's erosion and dilation undo each other's half-pixel shift
    # (cv2.morphologyEx with a 2x2 kernel moves shapes by one pixel)
    m = cv2.dilate(cv2.erode(m, kernel, anchor=(0, 0)), kernel, anchor=(1, 1))
    m = cv2.erode(cv2.dilate(m, kernel, anchor=(0, 0)), kernel, anchor=(1, 1))
    return _keep_large_components(m) if denoise else m


def _background_subtract(frames: np.ndarray, cfg: MaskConfig, plate: np.ndarray | None = None) -> np.ndarray:
    """``--method background``: (T, H, W) foreground 0/255 of one trajectory's RGB frames (T, H, W, 3) against a
    static background (``--bg-model``): the plate (``plate``, the view without the system) or the per-pixel median
    over time, and the max channel distance to it over ``--threshold`` (Otsu's per frame with --otsu); or OpenCV's
    MOG2 / KNN subtractor learnt over all the frames and then applied to each with learning off; then the colour
    method's clean-up. ``auto`` is the plate when there is one, else the median."""
    import cv2

    model = cfg.bg_model if cfg.bg_model != "auto" else "plate" if plate is not None else "median"
    if model == "plate" and plate is None:
        raise DataError("--bg-model plate needs the background plates `vmorals collect` records (--plate, on by "
                        "default) and this trajectory has none: use --bg-model median, mog2 or knn, or auto")
    if cfg.denoise:
        frames = np.stack([cv2.medianBlur(f, 5) for f in frames])
        plate = None if plate is None else cv2.medianBlur(plate, 5)
    if model in ("plate", "median"):
        bg = (plate if model == "plate" else np.median(frames, axis=0)).astype(np.int16)
        dist = np.abs(frames.astype(np.int16) - bg).max(axis=3).astype(np.uint8)
        if cfg.bg_threshold is None:  # Otsu's split of each frame's distances: it halves the antialiased rim
            th = np.array([max(BG_FLOOR, cv2.threshold(d, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)[0])
                           for d in dist])
            raw = (dist > th[:, None, None]).astype(np.uint8) * 255
        else:
            raw = (dist > cfg.bg_threshold).astype(np.uint8) * 255
    else:
        make = (cv2.createBackgroundSubtractorMOG2 if cfg.bg_model == "mog2" else cv2.createBackgroundSubtractorKNN)
        sub = make(history=len(frames), detectShadows=False)
        for f in frames:
            sub.apply(f, learningRate=-1)
        raw = np.stack([sub.apply(f, learningRate=0) for f in frames])
        raw = np.where(raw > 127, 255, 0).astype(np.uint8)
    return np.stack([_clean(m, cfg.denoise) for m in raw])


def _keep_large_components(m: np.ndarray, fraction: float = 0.1) -> np.ndarray:
    import cv2

    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 2:
        return m
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.flatnonzero(areas >= fraction * areas.max()) + 1
    return np.isin(labels, keep).astype(np.uint8) * 255


def preview_image(rows: list[tuple[np.ndarray, np.ndarray]], cols: int = 5, cell: int = 96) -> np.ndarray:
    """A BGR grid: per row one trajectory, per column a time point, each cell the frame beside its mask."""
    import cv2

    tiles = []
    for seen, masks in rows:
        t_idx = np.linspace(0, len(masks) - 1, cols).round().astype(int)
        row = []
        for t in t_idx:
            f = seen[t]
            f = cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) if f.ndim == 2 else cv2.cvtColor(f, cv2.COLOR_RGB2BGR)
            f = cv2.resize(f, (cell, cell), interpolation=cv2.INTER_NEAREST)
            m = cv2.resize(masks[t] * 255, (cell, cell), interpolation=cv2.INTER_NEAREST)
            m = cv2.cvtColor(m, cv2.COLOR_GRAY2BGR)
            pair = np.concatenate([f, np.full((cell, 2, 3), 128, np.uint8), m], axis=1)
            row.append(np.pad(pair, ((3, 3), (3, 3), (0, 0)), constant_values=80))
        tiles.append(np.concatenate(row, axis=1))
    return np.concatenate(tiles, axis=0)


def frames_shape(path) -> tuple[int, ...]:
    """The shape of a trajectory file's frames, read from the header of its frames member (nothing decompressed
    beyond it); a file that cannot be read so raises a one-line DataError."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf, zf.open("frames.npy") as fh:
            fmt = np.lib.format
            major, _ = fmt.read_magic(fh)
            shape, _, _ = (fmt.read_array_header_1_0 if major == 1 else fmt.read_array_header_2_0)(fh)
        return tuple(int(v) for v in shape)
    except Exception as exc:  # BadZipFile, KeyError (no frames), ValueError, OSError, EOFError
        raise DataError(
            f"trajectory file {path} is corrupt or truncated ({type(exc).__name__}): re-run `vmorals collect` or "
            "`vmorals import`"
        ) from exc


def _check_frames(project: Project, indices: list[int], cfg: MaskConfig) -> None:
    """Before anything is written: every trajectory file has readable frames, and the crop box lies inside them."""
    for i in indices:
        path = project.traj_path(i)
        shape = frames_shape(path)
        if len(shape) not in (3, 4) or shape[0] == 0:
            raise DataError(f"trajectory file {path} has malformed frames {shape}: re-run `vmorals collect`")
        if cfg.crop is not None and (cfg.crop[2] > shape[2] or cfg.crop[3] > shape[1]):
            raise UsageError(f"--crop {cfg.crop} lies outside the {shape[2]}x{shape[1]} frames of {path.name}")


def _read_plate(project: Project, indices: list[int], path: str) -> np.ndarray:
    """``--plate FILE`` as RGB uint8 (H, W, 3), checked against every trajectory's frame size (one-line DataErrors)."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DataError(f"--plate {path}: not a readable image file (PNG, JPEG, ...)")
    img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    for i in indices:
        shape = frames_shape(project.traj_path(i))
        if len(shape) != 4 or tuple(shape[1:3]) != img.shape[:2]:
            raise DataError(f"--plate {path} is {img.shape[1]}x{img.shape[0]} px, the frames of "
                            f"{project.traj_path(i).name} are {'x'.join(map(str, shape[1:3][::-1]))}"
                            f"{'' if len(shape) == 4 else ' and binary'}: shoot the plate with the same camera setting")
    return img


def _read_ident(path) -> Any:
    if not path.exists():
        return None
    try:
        ident = read_json(path, "mask parameters")
    except DataError:
        return None
    if isinstance(ident, dict) and isinstance(ident.get("params"), dict):
        ident["params"].setdefault("method", "auto")  # masks made before --method: auto (colour) is what they were
        for key in ("bg_model", "bg_threshold", "plate"):  # made before --method background: its defaults
            ident["params"].setdefault(key, getattr(MaskConfig(), key))
    return ident


def run(project: Project, cfg: MaskConfig, callbacks: Callbacks | None = None) -> dict[str, Any]:
    """Mask every trajectory of ``data/`` into ``masks/``, write the preview, record stage ``mask``.

    Nothing of the existing masks is touched before everything is checked, and a set made with other parameters
    (or from other data) is built in ``masks.new/`` and swapped in for ``masks/`` only when whole: a failed or
    killed mask leaves the previous masks and their record as they were, and its next run resumes in masks.new/.
    A run with the parameters of the masks already there (masks/.mask.json) completes them in place."""
    import cv2

    cb = _callbacks.of(callbacks)
    cfg.check()
    data_rec = project.require("data")  # the data files are whole and those of the data record (hashes)
    indices = project.trajectory_indices()
    if not indices:
        raise DataError(f"no trajectory files in {project.data_dir}: run `vmorals collect` or `vmorals import` again")
    _check_frames(project, indices, cfg)
    method = resolve_method(cfg, data_rec)
    if method == "segmentation":
        lacking = [i for i in indices if not has_segmentation(project.traj_path(i))]
        if lacking:
            raise DataError(f"{len(lacking)} trajectory files (e.g. {project.traj_path(lacking[0]).name}) hold no "
                            "segmentation masks though the data record says they were recorded: re-run `vmorals "
                            "collect`, or use --method colour")
    plate = _read_plate(project, indices, cfg.plate) if cfg.plate is not None else None
    resolved = dataclasses.replace(cfg, method=method)  # what mask_frames runs
    project.recover_swap("masks")
    rec = project.start("mask", params=dataclasses.asdict(cfg))
    ident = {"params": dataclasses.asdict(cfg), "data_run_id": data_rec.get("run_id")}
    if cfg.plate is not None:  # the same path with another image makes other masks
        from .fileio import file_hash

        ident["plate_sha256"] = file_hash(cfg.plate)
    ident = json.loads(json.dumps(ident))  # as read back (tuples are lists)
    marker = project.path("mask_params")
    in_place = _read_ident(marker) == ident
    if in_place:
        where = lambda p: p  # noqa: E731
        existing = set(project.mask_indices())
    else:
        where = project.staged
        if _read_ident(where(marker)) != ident:  # an unfinished set of other parameters: not the live masks
            shutil.rmtree(project.staging_dir("masks"), ignore_errors=True)
        atomic_write_json(where(marker), ident)
        existing = set(project.mask_indices(staged=True))

    n_preview = min(6, len(indices))
    preview_ids = set(indices[:: max(1, len(indices) // n_preview)][:n_preview])
    preview_rows = []
    fg_fraction, empty, frames_total, skipped = [], 0, 0, 0
    with cb.task("mask", len(indices)) as task:
        for i in indices:
            mpath = where(project.mask_path(i))
            masks = None
            if i in existing:
                try:
                    masks, _ = load_masks(mpath)
                    skipped += 1
                except DataError as exc:
                    cb.note(f"{exc}; masking it again")
            if masks is None or i in preview_ids:
                traj = load_trajectory(project.traj_path(i))
                rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, i]))
                if method == "segmentation":
                    if traj.segmentation is None:
                        raise DataError(f"trajectory file {project.traj_path(i)} holds no segmentation masks: re-run "
                                        "`vmorals collect`, or use --method colour")
                    fresh, seen = mask_segmentation(traj.segmentation, traj.frames, cfg)
                else:
                    fresh, seen = mask_frames(traj.frames, resolved, rng, traj.plate if plate is None else plate)
                if masks is None:
                    masks = fresh
                    save_masks(mpath, masks, traj.label)
            frames_total += len(masks)
            fg_fraction.append(float(masks.mean()))
            empty += int((masks.reshape(len(masks), -1).max(axis=1) == 0).sum())
            if i in preview_ids:
                preview_rows.append((seen, masks))
            task.advance()
            kill_point("mask")
    if frames_total and empty > MAX_EMPTY_FRACTION * frames_total and method == "segmentation":
        raise DataError(
            f"{empty} of {frames_total} segmentation masks are empty (the system's bodies are out of view or too "
            "small at this --size / --crop): collect larger frames (collect --size), another --camera or other "
            "--mask-bodies, and run `vmorals mask` again"
        )
    if frames_total and empty > MAX_EMPTY_FRACTION * frames_total:
        raise DataError(
            f"{empty} of {frames_total} masks are empty (no pixel of the system): the frames are too small or "
            "--threshold / --background / --hsv-range / --crop do not separate the system from the background; "
            "change them (or collect larger frames, collect --size) and run `vmorals mask` again"
        )
    preview = project.path("mask_preview")
    ok, png = cv2.imencode(".png", preview_image(preview_rows))
    if not ok:
        raise DataError("could not encode the preview PNG")
    atomic_write_bytes(where(preview), png.tobytes())
    if not in_place:
        project.swap_in("masks")  # the whole new set replaces the old one; the record follows
    if skipped:
        cb.note(f"resumed: kept {skipped} masks already made with these parameters")
    figures = {
        "method": method,
        "trajectories": len(indices),
        "frames": frames_total,
        "mean_foreground_fraction": round(float(np.mean(fg_fraction)), 4),
        "empty_masks": empty,
        "kept": skipped,
    }
    outputs = [project.mask_path(i) for i in indices] + [preview]
    return rec.finish(
        inputs=[project.traj_path(i) for i in indices] + ([Path(cfg.plate)] if cfg.plate else []), outputs=outputs, figures=figures, upstream=["data"], command="mask"
    )
