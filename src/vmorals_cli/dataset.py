"""The training data of `vmorals train`: every trajectory in memory and the index arrays of its samples.

V-MORALS (images): the masks stay in memory as one uint8 array; a sample (the stack of ``h`` masks ending at frame
k) is gathered per batch from index arrays, never materialised. MORALS (states): the true states, hinge angles as
(cos, sin) (:func:`angle_columns`), normalised with the training split's mean and std. Batches are drawn from the
training trajectories only, class-balanced (:func:`balanced_batches`).
"""

from __future__ import annotations

import math

import numpy as np

from .data import load_masks, load_trajectory
from .errors import DataError
from .project import Project

__all__ = [
    "PairData",
    "load_pair_data",
    "angle_features",
    "angle_columns",
    "balanced_batches",
    "spaced",
]


class PairData:
    """All trajectories of the project in memory, and the index arrays of their samples.

    Images: ``frames`` uint8 (total_frames, S, S); ``sample(g)`` is the stack of ``h`` masks ``frames[g-(h-1)s],
    ..., frames[g-s], frames[g]``, ``s`` the stride (1: consecutive masks, the paper).
    States: ``frames`` float32 (total_frames, n), normalised; ``sample(g)`` is the state at g.
    ``offsets[i]`` is the first global frame of trajectory ``ids[i]``.
    """

    def __init__(self, ids: list[int], arrays: list[np.ndarray], labels: list[int], observations: str, history: int,
                 stride: int = 1):
        self.ids = np.asarray(ids, dtype=np.int64)
        self.labels = np.asarray(labels, dtype=np.int64)
        self.lengths = np.array([a.shape[0] for a in arrays], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(self.lengths)[:-1]]).astype(np.int64)
        self.observations = observations
        self.history = history
        self.stride = stride if observations == "image" else 1
        #: frames of a trajectory before the first stack's last one: the first stack ends at k = lead
        self.lead = (history - 1) * self.stride
        self.frames = np.concatenate(arrays)
        self.frame_traj = np.repeat(self.ids, self.lengths)
        self.frame_label = np.repeat(self.labels, self.lengths)
        self.frame_last = np.repeat(self.offsets + self.lengths - 1, self.lengths)  # the trajectory's last frame
        self.frame_len = np.repeat(self.lengths, self.lengths)
        self.mean: np.ndarray | None = None
        self.std: np.ndarray | None = None

    @property
    def size(self) -> int:
        return int(self.frames.shape[1]) if self.observations == "image" else 0

    @property
    def state_dim(self) -> int:
        return int(self.frames.shape[1]) if self.observations == "state" else 0

    def normalise(self, train_ids: list[int], mean: np.ndarray | None = None, std: np.ndarray | None = None) -> None:
        """States only: subtract/divide by the training split's mean/std (or the given ones)."""
        if self.observations != "state":
            return
        if mean is None or std is None:
            sel = np.isin(self.frame_traj, np.asarray(train_ids))
            mean = self.frames[sel].mean(axis=0)
            std = self.frames[sel].std(axis=0)
            std = np.where(std > 1e-8, std, 1.0)
        self.mean, self.std = np.asarray(mean, np.float64), np.asarray(std, np.float64)
        self.frames = ((self.frames - self.mean) / self.std).astype(np.float32)

    def pair_index(self, traj_ids: list[int] | np.ndarray, tau: int) -> np.ndarray:
        """Global frame index g of every pair start (k) of the given trajectories: k in [lead, T-1-τ]."""
        pos = {int(t): i for i, t in enumerate(self.ids)}
        parts = []
        for t in traj_ids:
            i = pos[int(t)]
            first, last = self.lead, int(self.lengths[i]) - 1 - tau
            if last >= first:
                parts.append(self.offsets[i] + np.arange(first, last + 1))
        return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, np.int64)

    def progress(self, g: np.ndarray) -> np.ndarray:
        """Where the stacks at global frames ``g`` lie along their trajectories: 0 at the first stack (k = lead),
        1 at the last (float32; 0 for a trajectory of a single stack)."""
        first = self.frame_last[g] - self.frame_len[g] + 1 + self.lead  # the global frame of the first stack
        span = np.maximum(self.frame_last[g] - first, 1)
        return np.clip((g - first) / span, 0.0, 1.0).astype(np.float32)

    def stack_index(self, traj_pos: int) -> np.ndarray:
        """Global frame index of every stack (k = lead .. T-1) of the trajectory at position ``traj_pos``."""
        return self.offsets[traj_pos] + np.arange(self.lead, int(self.lengths[traj_pos]))

    def ends(self, g: np.ndarray, tau: int) -> tuple[np.ndarray, np.ndarray]:
        """For samples ending at global frames ``g``: the number n of whole τ-steps to the trajectory's last frame
        and the frame k + n·τ they reach (the last sample of the trajectory on k's τ-lattice)."""
        n = (self.frame_last[g] - g) // tau
        return n.astype(np.int64), (g + n * tau).astype(np.int64)

    def batch(self, g: np.ndarray) -> np.ndarray:
        """Samples ending at global frames ``g``: (B, 1, h, S, S) float32 for images, (B, n) for states."""
        if self.observations == "state":
            return self.frames[g]
        idx = g[:, None] + np.arange(-self.lead, 1, self.stride)[None, :]
        return self.frames[idx][:, None].astype(np.float32)


def load_pair_data(project: Project, observations: str, history: int, stride: int = 1) -> tuple[PairData, str]:
    """Every trajectory of the project in memory and the manifest key it was read from: for
    ``observations="image"`` the masks ("mask"), stacks of ``history`` masks ``stride`` frames apart; for "state" the
    true states ("data", hinge angles as (cos, sin)), one state per sample."""
    if observations == "image":
        project.require("mask")
        ids = project.mask_indices()
        if not ids:
            raise DataError(f"no mask files in {project.masks_dir}: run `vmorals mask` first")
        arrays, labels = [], []
        for i in ids:
            masks, label = load_masks(project.mask_path(i))
            if arrays and masks.shape[1:] != arrays[0].shape[1:]:
                raise DataError(
                    f"mask file {project.mask_path(i)} has size {masks.shape[1:]}, others {arrays[0].shape[1:]}: "
                    "re-run `vmorals mask`"
                )
            arrays.append(masks)
            labels.append(label)
        if arrays[0].shape[1] != arrays[0].shape[2]:
            raise DataError(f"masks must be square, got {arrays[0].shape[1:]}: re-run `vmorals mask`")
        return PairData(ids, arrays, labels, "image", history, stride), "mask"
    project.require("data")
    ids = project.trajectory_indices()
    if not ids:
        raise DataError(f"no trajectory files in {project.data_dir}: run `vmorals collect` first")
    arrays, labels = [], []
    for i in ids:
        traj = load_trajectory(project.traj_path(i))
        if traj.states.shape[1] == 0:
            raise DataError(
                f"trajectory {project.traj_path(i)} has no true states (an image-only import): "
                "MORALS (--observations state) needs them"
            )
        arrays.append(np.asarray(traj.states, dtype=np.float64))
        labels.append(traj.label)
    if len({a.shape[1] for a in arrays}) != 1:
        raise DataError("trajectories have different state dimensions: re-collect them")
    angles = angle_columns(project, arrays[0].shape[1])
    if angles.any():
        arrays = [angle_features(a, angles) for a in arrays]
    return PairData(ids, arrays, labels, "state", 1), "data"


def angle_features(states: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(cos, sin) of the angle columns (boolean mask ``angles``), then the other columns; (..., n) -> (..., n + k)."""
    states = np.asarray(states, dtype=np.float64)
    return np.concatenate([np.cos(states[..., angles]), np.sin(states[..., angles]), states[..., ~angles]], axis=-1)


def angle_columns(project: Project, n: int) -> np.ndarray:
    """Which of the n state columns are hinge angles of the dataset's environment.

    MORALS feeds them to the encoder as (cos, sin): a wrapped angle jumps by 2π when the pole swings through ±π,
    a discontinuity the latent dynamics cannot learn (with raw angles MORALS found no success attractor at all on
    the pendulum, seed 1). The ``data`` record's ``"angles"`` (one bool per state column, written by collect and
    import) says which; a project recorded before that field builds its environment and reads the hinge joints of
    its qpos (the built-in layout: qpos then qvel). Unknown env or layout: no column is treated as an angle.
    """
    record = project.record("data") or {}
    recorded = record.get("angles")
    if recorded is not None:
        angles = np.asarray(recorded, dtype=bool).reshape(-1)
        return angles if angles.size == n else np.zeros(n, dtype=bool)
    return _env_hinge_columns((record.get("params") or {}).get("env"), n, str(project.manifest_path))


def _env_hinge_columns(env_name: str | None, n: int, source: str) -> np.ndarray:
    """Projects recorded before ``"angles"``: the env's own angle mask (envs.base.env_angle_mask) when it covers n
    columns, else none. The name comes from the manifest: only a registered env is built (a module:attr spec
    recorded there is never imported; it counts as an unknown env)."""
    from . import registry
    from .envs.base import env_angle_mask
    from .errors import PluginError

    if not env_name:
        return np.zeros(n, dtype=bool)
    try:
        env = registry.load_recorded(registry.ENV_GROUP, env_name, source)(render_mode=None, size=16)
    except (PluginError, TypeError):
        return np.zeros(n, dtype=bool)
    try:
        mask = env_angle_mask(env)
    finally:
        env.close()
    return mask if mask.size == n else np.zeros(n, dtype=bool)


def balanced_batches(
    pair_g: np.ndarray, pair_label: np.ndarray, batch_size: int, rng: np.random.Generator
) -> list[np.ndarray]:
    """One epoch of batches (as many pairs as there are): each half success, half failure pairs. Each class is
    drawn in a fresh permutation, cycled when it runs out (so the minority class is seen more than once)."""
    n_batches = max(1, int(math.ceil(pair_g.size / batch_size)))
    half = batch_size // 2
    out_parts = []
    for cls, n_take in ((1, half), (0, batch_size - half)):
        members = pair_g[pair_label == cls]
        need = n_batches * n_take
        reps = int(math.ceil(need / members.size))
        seq = np.concatenate([rng.permutation(members) for _ in range(reps)])[:need]
        out_parts.append(seq.reshape(n_batches, n_take))
    batches = np.concatenate(out_parts, axis=1)
    return [rng.permutation(b) for b in batches]


def spaced(a: np.ndarray, n: int) -> np.ndarray:
    """At most ``n`` elements of ``a``, evenly spaced (the first and the last included)."""
    if a.size <= n:
        return a
    return a[np.linspace(0, a.size - 1, n).round().astype(np.int64)]
