"""The per-trajectory file formats shared by collect, import, mask, train, graph and score.

Trajectory file ``data/traj_NNNNN.npz`` (written by collect and import)::

    frames   uint8  (T, H, W, 3)   RGB frames (or (T, H, W) for already-binary imported frames)
    states   float64 (T, n)        true states (evaluation and MORALS only; may be (T, 0) for image-only imports)
    actions  float64 (T, m)        action applied after frame t (the last row repeats / is zero); may be (T, 0)
    label    int64   ()            1 = success, 0 = failure
    seed     int64   ()            the seed of its initial state (-1 for imports)
    name     str     ()            a name (collect: traj_NNNNN; import: the source name)
    terminated_at int64 ()         only for an env that can end early (gym:/dmc: ids): the index of the state the
                                   terminating step produced (after it states/frames repeat and the action rows are
                                   0), -1 when the env never terminated
    segmentation  bool (T, H, W)   only where collect recorded segmentation masks: True where the frame shows a geom
                                   of the system's bodies (MuJoCo segmentation rendering of the same view as the
                                   frame, collect --mask-bodies); the frames are the same with or without it
    plate    uint8 (H, W, 3)       only where collect recorded a background plate: the first frame's view with the
                                   system's geoms hidden (the empty scene a fixed camera sees; mask --method
                                   background); the frames are the same with or without it

Mask file ``masks/traj_NNNNN.npz`` (written by mask)::

    masks    uint8 (T, S, S) with values {0, 1}
    label    int64 ()
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import DataError
from .fileio import atomic_save_npz, atomic_write_bytes, load_npz, npz_bytes, open_regular

__all__ = ["Trajectory", "save_trajectory", "trajectory_bytes", "load_trajectory", "save_masks", "load_masks", "load_label", "load_states",
           "load_terminated_at", "has_segmentation", "has_plate"]

TRAJ_KEYS = ("frames", "states", "actions", "label", "seed", "name")
MASK_KEYS = ("masks", "label")


@dataclass
class Trajectory:
    frames: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    label: int
    seed: int
    name: str
    #: None: not recorded (an env that cannot end early); -1: it did not; t: state t came from the terminating step.
    terminated_at: int | None = None
    #: None: not recorded; else bool (T, H, W), the exact mask of the system in each frame.
    segmentation: np.ndarray | None = None
    #: None: not recorded; else uint8 (H, W, 3), the view of the first frame without the system.
    plate: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.frames.shape[0])


def save_trajectory(path: Path, traj: Trajectory) -> Path:
    """Write ``traj`` to ``path`` atomically (:func:`trajectory_bytes`)."""
    return atomic_write_bytes(path, trajectory_bytes(traj))


def trajectory_bytes(traj: Trajectory) -> bytes:
    """The content of ``traj``'s trajectory file (checked first: a malformed one is a one-line DataError), the same
    bytes wherever it is made (``fileio.npz_bytes``): a Ray worker returns them and the driver writes them."""
    if traj.frames.dtype != np.uint8:
        raise DataError(f"frames of {traj.name} must be uint8, got {traj.frames.dtype}")
    if traj.label not in (0, 1):
        raise DataError(f"label of {traj.name} must be 0 or 1, got {traj.label!r}")
    t = len(traj)
    for key, arr in (("states", traj.states), ("actions", traj.actions)):
        if arr.ndim != 2 or arr.shape[0] != t:
            raise DataError(f"{key} of {traj.name} must have shape ({t}, n), got {arr.shape}")
    extra = {} if traj.terminated_at is None else {"terminated_at": np.int64(traj.terminated_at)}
    if traj.segmentation is not None:
        seg = np.asarray(traj.segmentation)
        if seg.dtype != bool or seg.shape != traj.frames.shape[:3]:
            raise DataError(f"segmentation of {traj.name} must be bool {traj.frames.shape[:3]}, got {seg.dtype}{seg.shape}")
        extra["segmentation"] = seg
    if traj.plate is not None:
        plate = np.asarray(traj.plate)
        if traj.frames.ndim != 4 or plate.dtype != np.uint8 or plate.shape != traj.frames.shape[1:]:
            raise DataError(f"plate of {traj.name} must be uint8 {traj.frames.shape[1:]}, got {plate.dtype}{plate.shape}")
        extra["plate"] = plate
    return npz_bytes(
        frames=traj.frames,
        states=np.asarray(traj.states, dtype=np.float64),
        actions=np.asarray(traj.actions, dtype=np.float64),
        label=np.int64(traj.label),
        seed=np.int64(traj.seed),
        name=np.str_(traj.name),
        **extra,
    )


def load_trajectory(path: Path) -> Trajectory:
    d = load_npz(path, TRAJ_KEYS, "trajectory file")
    frames = d["frames"]
    if frames.dtype != np.uint8 or frames.ndim not in (3, 4) or frames.shape[0] == 0:
        raise DataError(f"trajectory file {path} has malformed frames {frames.dtype}{frames.shape}: delete it and re-run")
    label = int(d["label"])
    if label not in (0, 1):
        raise DataError(f"trajectory file {path} has label {label}, expected 0 or 1: delete it and re-run")
    term = int(d["terminated_at"]) if "terminated_at" in d else None
    seg = d.get("segmentation")
    if seg is not None and (seg.dtype != bool or seg.shape != frames.shape[:3]):
        raise DataError(f"trajectory file {path} has malformed segmentation masks {seg.dtype}{seg.shape} (frames "
                        f"{frames.shape}): delete it and re-run `vmorals collect`")
    plate = d.get("plate")
    if plate is not None and (plate.dtype != np.uint8 or plate.shape != frames.shape[1:]):
        raise DataError(f"trajectory file {path} has a malformed background plate {plate.dtype}{plate.shape} (frames "
                        f"{frames.shape}): delete it and re-run `vmorals collect`")
    return Trajectory(frames, d["states"], d["actions"], label, int(d["seed"]), str(d["name"]), term, seg, plate)


def save_masks(path: Path, masks: np.ndarray, label: int) -> Path:
    masks = np.asarray(masks)
    if masks.ndim != 3 or masks.dtype != np.uint8:
        raise DataError(f"masks must be uint8 (T, S, S), got {masks.dtype}{masks.shape}")
    return atomic_save_npz(path, masks=masks, label=np.int64(label))


def load_masks(path: Path) -> tuple[np.ndarray, int]:
    d = load_npz(path, MASK_KEYS, "mask file")
    masks = d["masks"]
    if masks.ndim != 3 or masks.dtype != np.uint8 or masks.shape[0] == 0:
        raise DataError(f"mask file {path} has malformed masks {masks.dtype}{masks.shape}: re-run `vmorals mask`")
    return masks, int(d["label"])


def _read(path: Path, fn: Any) -> Any:
    """``fn(npz)`` on a trajectory or mask file, opened without pickles; a corrupt file is a one-line DataError."""
    try:
        with open_regular(path, "file") as fh, np.load(fh, allow_pickle=False) as npz:
            return fn(npz)
    except DataError:
        raise
    except Exception as exc:
        raise DataError(f"file {path} is corrupt or truncated ({type(exc).__name__}): delete it and re-run") from exc


def load_label(path: Path) -> int:
    """The label of a trajectory or mask file, without decompressing its frames."""
    return _read(path, lambda npz: int(npz["label"]))


def load_terminated_at(path: Path) -> int | None:
    """A trajectory file's ``terminated_at`` (None when it has none), without decompressing its frames."""
    return _read(path, lambda npz: int(npz["terminated_at"]) if "terminated_at" in npz.files else None)


def load_states(path: Path) -> np.ndarray:
    """A trajectory file's states (T, n), without decompressing its frames."""
    return _read(path, lambda npz: np.asarray(npz["states"], dtype=np.float64))


def has_segmentation(path: Path, member: str = "segmentation") -> bool:
    """Whether a trajectory file holds segmentation masks (read from its member names, nothing decompressed)."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf:
            return f"{member}.npy" in zf.namelist()
    except Exception as exc:
        raise DataError(f"file {path} is corrupt or truncated ({type(exc).__name__}): delete it and re-run") from exc


def has_plate(path: Path) -> bool:
    """Whether a trajectory file holds a background plate (read from its member names, nothing decompressed)."""
    return has_segmentation(path, "plate")
