"""Stage ``train:<model>``: learn the latent space (encoder, decoder, latent dynamics) and encode every stack.

V-MORALS (``observations="image"``): a sample is the stack of ``h`` consecutive masks ending at frame ``k``; a pair
is (stack at k, stack at k+τ) with its trajectory's label. MORALS (``observations="state"``): the sample is the
true state at ``k`` (normalised with the training split's mean and std, kept in the checkpoint), ``h = 1``.

* The split by trajectory (seeded, stratified by label) is made once and stored in ``split.json``; every later
  train (and graph, score) reuses it. Batches are drawn only from training trajectories, class-balanced (half
  success, half failure pairs; the minority class is drawn again when it runs out within an epoch).
* Masks stay in memory as one uint8 array; stacks are gathered per batch from index arrays (never materialised).
* ``models/<model>/checkpoint.pt`` (written atomically after every epoch) holds the state_dicts of the networks
  and the optimiser, the config, the epoch, the RNG state, the loss history and library versions: an interrupted
  train resumes there, and a larger ``--epochs`` extends a finished run.
* After training: ``losses.csv``, ``loss_curve.png``, ``recon_preview.png`` and the encode step's
  ``latents.npz`` (format in docs/dev/CONTRACTS.md).
"""

from __future__ import annotations

import csv
import io
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .artifacts import CHECKPOINT_FORMAT, load_checkpoint, load_split, save_checkpoint, save_latents, save_split
from .data import load_masks, load_trajectory
from .errors import DataError, TrainingError, UsageError
from .fileio import atomic_write_bytes
from .project import Project, library_versions

__all__ = [
    "TrainConfig",
    "TrainHooks",
    "run",
    "angle_features",
    "make_split",
    "PairData",
    "balanced_batches",
    "encode_all",
]

#: Config fields that fix the architecture or the meaning of a sample: a checkpoint is resumed only when they match.
ARCH_FIELDS = ("observations", "latent_dim", "history", "tau", "width", "hidden", "dyn_layers")


@dataclass
class TrainConfig:
    model: str = ""  # model name (folder models/<model>/); "" = "vmorals" for images, "morals" for states
    observations: str = "image"  # "image" (V-MORALS, masks) or "state" (MORALS, true states)
    latent_dim: int = 3  # d, dimension of the latent space [-1, 1]^d
    history: int = 3  # h, masks per stack (forced to 1 for states)
    tau: int = 1  # τ, frames between the two stacks of a pair
    rollout: int = 1  # m: the dynamics loss also compares LD^j(z_k) with E(x_{k+jτ}) for j = 2..m (1 = the paper)
    epochs: int = 15  # epochs in total (a larger value extends a finished run)
    batch_size: int = 64  # pairs per batch (half success, half failure)
    lr: float = 1e-3  # Adam learning rate
    w_recon: float = 1.0  # λ1, reconstruction BCE (MSE for states)
    w_dynamics: float = 1.0  # λ2, latent dynamics MSE
    w_recon_pred: float = 1.0  # λ3, BCE of the decoded prediction against the stack at k+τ
    w_contrast: float = 0.1  # λ4, contrastive loss (means over pairs, paper eq. 4)
    margin: float = 1.0  # m, inter-class margin on the squared latent distance
    width: int = 16  # channels of the first conv layer (x2 per layer, max x8); MLP hidden units for states
    hidden: int = 128  # units of the encoder/decoder linear layer and of the latent dynamics MLP
    dyn_layers: int = 2  # hidden layers of the latent dynamics MLP
    seed: int = 0  # seed of the weights and the batches (and of a new split unless split_seed is given)
    val_fraction: float | None = None  # validation share of a new split (0.2 when None); must match a stored split
    split_seed: int | None = None  # seed of a new split (= seed when None); must match a stored split
    resplit: bool = False  # replace the stored split (implies fresh)
    fresh: bool = False  # ignore an existing checkpoint and start again
    device: str = "auto"  # "auto" (CUDA when available), "cpu" or "cuda"
    threads: int = 0  # CPU threads for torch (0: all cores, at most 8)
    max_minutes: float = 0.0  # stop cleanly after this much training time (0: no limit); the checkpoint is kept
    val_pairs: int = 2048  # at most this many validation pairs (evenly spaced) are scored per epoch
    preview: int = 6  # validation examples in recon_preview.png

    @property
    def weights(self) -> tuple[float, float, float, float]:
        return (self.w_recon, self.w_dynamics, self.w_recon_pred, self.w_contrast)


@dataclass
class TrainHooks:
    """Optional callbacks (used by tests and benchmarks): ``on_batch(epoch, traj_ids)`` sees the trajectory index
    of every pair of every training batch; ``on_epoch_end(epoch, row)`` runs after the epoch's checkpoint."""

    on_batch: Callable[[int, np.ndarray], None] | None = None
    on_epoch_end: Callable[[int, dict], None] | None = None


# ------------------------------------------------------------------------------------------------------ split
def make_split(labels: dict[int, int], val_fraction: float, seed: int) -> dict[str, Any]:
    """Split trajectory indices by label: within each class a seeded permutation, ``round(frac*n)`` to validation
    (at least one when the class has two or more trajectories and frac > 0)."""
    rng = np.random.default_rng(seed)
    train: list[int] = []
    val: list[int] = []
    for cls in (0, 1):
        members = np.array(sorted(i for i, y in labels.items() if y == cls), dtype=np.int64)
        if members.size == 0:
            continue
        perm = rng.permutation(members)
        n_val = int(round(val_fraction * members.size))
        if val_fraction > 0 and members.size >= 2:
            n_val = min(max(n_val, 1), members.size - 1)
        val += perm[:n_val].tolist()
        train += perm[n_val:].tolist()
    return {
        "seed": int(seed),
        "val_fraction": float(val_fraction),
        "train": sorted(int(i) for i in train),
        "val": sorted(int(i) for i in val),
        "labels": {str(i): int(y) for i, y in sorted(labels.items())},
    }


def _resolve_split(project: Project, cfg: TrainConfig, labels: dict[int, int]) -> tuple[dict[str, Any], bool]:
    """The split to use and whether it was made now."""
    frac = 0.2 if cfg.val_fraction is None else cfg.val_fraction
    seed = cfg.seed if cfg.split_seed is None else cfg.split_seed
    if not 0 <= frac < 1:
        raise UsageError(f"--val-fraction must be in [0, 1), got {frac}")
    if project.split_path.exists() and not cfg.resplit:
        split = load_split(project)
        if cfg.val_fraction is not None and not math.isclose(float(split.get("val_fraction", -1)), frac):
            raise UsageError(
                f"the stored split has val_fraction {split.get('val_fraction')}, not {frac}: "
                "drop --val-fraction to reuse it, or pass --resplit (other models must then be retrained)"
            )
        if cfg.split_seed is not None and int(split.get("seed", -1)) != seed:
            raise UsageError(
                f"the stored split has seed {split.get('seed')}, not {seed}: "
                "drop --split-seed to reuse it, or pass --resplit (other models must then be retrained)"
            )
        stored = {int(i) for i in split["train"]} | {int(i) for i in split["val"]}
        if stored != set(labels):
            raise UsageError(
                f"the stored split covers {len(stored)} trajectories but the data has {len(labels)} "
                "(the data changed): pass --resplit"
            )
        return split, False
    split = make_split(labels, frac, seed)
    save_split(project, split)
    return split, True


# ------------------------------------------------------------------------------------------------------- data
class PairData:
    """All trajectories of the project in memory, and the index arrays of their samples.

    Images: ``frames`` uint8 (total_frames, S, S); ``sample(g)`` is the stack ``frames[g-h+1 .. g]``.
    States: ``frames`` float32 (total_frames, n), normalised; ``sample(g)`` is the state at g.
    ``offsets[i]`` is the first global frame of trajectory ``ids[i]``.
    """

    def __init__(self, ids: list[int], arrays: list[np.ndarray], labels: list[int], observations: str, history: int):
        self.ids = np.asarray(ids, dtype=np.int64)
        self.labels = np.asarray(labels, dtype=np.int64)
        self.lengths = np.array([a.shape[0] for a in arrays], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(self.lengths)[:-1]]).astype(np.int64)
        self.observations = observations
        self.history = history
        self.frames = np.concatenate(arrays)
        self.frame_traj = np.repeat(self.ids, self.lengths)
        self.frame_label = np.repeat(self.labels, self.lengths)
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
        """Global frame index g of every pair start (k) of the given trajectories: k in [h-1, T-1-τ]."""
        pos = {int(t): i for i, t in enumerate(self.ids)}
        parts = []
        for t in traj_ids:
            i = pos[int(t)]
            first, last = self.history - 1, int(self.lengths[i]) - 1 - tau
            if last >= first:
                parts.append(self.offsets[i] + np.arange(first, last + 1))
        return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, np.int64)

    def stack_index(self, traj_pos: int) -> np.ndarray:
        """Global frame index of every stack (k = h-1 .. T-1) of the trajectory at position ``traj_pos``."""
        return self.offsets[traj_pos] + np.arange(self.history - 1, int(self.lengths[traj_pos]))

    def batch(self, g: np.ndarray) -> np.ndarray:
        """Samples ending at global frames ``g``: (B, 1, h, S, S) float32 for images, (B, n) for states."""
        if self.observations == "state":
            return self.frames[g]
        idx = g[:, None] + np.arange(-self.history + 1, 1)[None, :]
        return self.frames[idx][:, None].astype(np.float32)


def _load_data(project: Project, cfg: TrainConfig) -> tuple[PairData, str]:
    if cfg.observations == "image":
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
        return PairData(ids, arrays, labels, "image", cfg.history), "mask"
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
    """Which of the n state columns are hinge angles of the dataset's environment (as recorded by collect/import).

    MORALS feeds them to the encoder as (cos, sin): a wrapped angle jumps by 2π when the pole swings through ±π,
    a discontinuity the latent dynamics cannot learn (with raw angles MORALS found no success attractor at all on
    the pendulum, seed 1). Unknown env or layout: no column is treated as an angle.
    """
    from . import registry
    from .errors import PluginError

    mask = np.zeros(n, dtype=bool)
    env_name = ((project.record("data") or {}).get("params") or {}).get("env")
    if not env_name:
        return mask
    try:
        env = registry.load(registry.ENV_GROUP, env_name)(render_mode=None, size=16)
    except (PluginError, TypeError):
        return mask
    try:
        hinges = np.asarray(getattr(env, "_hinges", []), dtype=bool)
        model = getattr(env, "model", None)
        nq, nv = int(getattr(model, "nq", -1)), int(getattr(model, "nv", -1))
        if hinges.size == nq and nq + nv == n:  # the built-in layout: qpos then qvel
            mask[:nq] = hinges
    finally:
        env.close()
    return mask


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


# ------------------------------------------------------------------------------------------------- device etc.
def _pick_device(cfg: TrainConfig) -> str:
    import torch

    if cfg.device not in ("auto", "cpu", "cuda"):
        raise UsageError(f"--device must be auto, cpu or cuda, got {cfg.device!r}")
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise UsageError("--device cuda: no CUDA device is available here (use --device auto or cpu)")
    dev = "cuda" if cfg.device == "cuda" or (cfg.device == "auto" and torch.cuda.is_available()) else "cpu"
    if dev == "cpu":
        threads = cfg.threads if cfg.threads > 0 else min(os.cpu_count() or 1, 8)
        torch.set_num_threads(threads)
    return dev


def _spec(cfg: TrainConfig, data: PairData):
    from .model import ModelSpec

    return ModelSpec(
        observations=cfg.observations,
        latent_dim=cfg.latent_dim,
        history=cfg.history,
        size=data.size,
        state_dim=data.state_dim,
        width=cfg.width,
        hidden=cfg.hidden,
        dyn_layers=cfg.dyn_layers,
    )


def _validate(cfg: TrainConfig) -> None:
    if cfg.observations not in ("image", "state"):
        raise UsageError(f"--observations must be image or state, got {cfg.observations!r}")
    if not cfg.model:
        cfg.model = "morals" if cfg.observations == "state" else "vmorals"
    if cfg.observations == "state":
        cfg.history = 1
    checks = [
        (cfg.latent_dim >= 1, f"--latent-dim must be at least 1, got {cfg.latent_dim}"),
        (cfg.history >= 1, f"--history must be at least 1, got {cfg.history}"),
        (cfg.tau >= 1, f"--tau must be at least 1, got {cfg.tau}"),
        (cfg.rollout >= 1, f"--rollout must be at least 1, got {cfg.rollout}"),
        (cfg.epochs >= 1, f"--epochs must be at least 1, got {cfg.epochs}"),
        (cfg.batch_size >= 2, f"--batch-size must be at least 2 (half success, half failure), got {cfg.batch_size}"),
        (cfg.lr > 0 and math.isfinite(cfg.lr), f"--lr must be a positive number, got {cfg.lr}"),
        (cfg.width >= 1 and cfg.hidden >= 1, "--width and --hidden must be at least 1"),
        (cfg.dyn_layers >= 0, "--dyn-layers must be >= 0"),
        (all(w >= 0 and math.isfinite(w) for w in cfg.weights), "loss weights must be finite and >= 0"),
        (cfg.margin >= 0 and math.isfinite(cfg.margin), f"--margin must be >= 0, got {cfg.margin}"),
        (cfg.max_minutes >= 0, "--max-minutes must be >= 0"),
    ]
    for ok, msg in checks:
        if not ok:
            raise UsageError(msg)


# --------------------------------------------------------------------------------------------------- training
def _evaluate(model, data: PairData, val_g: np.ndarray, cfg: TrainConfig, device: str) -> dict[str, float]:
    import torch

    from .model import pair_losses

    if val_g.size == 0:
        return {}
    sums: dict[str, float] = {}
    n = 0
    model.eval()
    with torch.no_grad():
        for start in range(0, val_g.size, cfg.batch_size):
            g = val_g[start : start + cfg.batch_size]
            x = torch.from_numpy(data.batch(g)).to(device)
            xn = torch.from_numpy(data.batch(g + cfg.tau)).to(device)
            y = torch.from_numpy(data.frame_label[g]).to(device)
            terms = pair_losses(model, x, xn, y, cfg.weights, cfg.margin)
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + float(v) * g.size
            n += g.size
    model.train()
    return {k: v / n for k, v in sums.items()}


def _spaced(a: np.ndarray, n: int) -> np.ndarray:
    if a.size <= n:
        return a
    return a[np.linspace(0, a.size - 1, n).round().astype(np.int64)]


def run(project: Project, cfg: TrainConfig, progress: bool = True, hooks: TrainHooks | None = None) -> dict:
    """Train (or resume, or extend) model ``cfg.model``, then encode every stack and record the stage."""
    import torch

    from .model import LOSS_TERMS, build_model, pair_losses

    hooks = hooks or TrainHooks()
    _validate(cfg)
    project.model_dir(cfg.model)  # validates the name
    data, upstream = _load_data(project, cfg)
    min_len = int(data.lengths.min())
    reach = cfg.tau * cfg.rollout
    if cfg.history + reach > min_len:
        raise UsageError(
            f"--history {cfg.history} + --tau {cfg.tau} x --rollout {cfg.rollout} needs trajectories of at least "
            f"{cfg.history + reach} frames, the shortest has {min_len}: lower --history, --tau or --rollout"
        )
    labels = {int(i): int(y) for i, y in zip(data.ids, data.labels)}
    if len(set(labels.values())) < 2:
        only = "success" if next(iter(labels.values())) == 1 else "failure"
        raise TrainingError(
            f"all {len(labels)} trajectories are {only}s: the contrastive loss (and the regions of attraction) "
            "need both successes and failures; collect more varied initial states"
        )
    rec = project.start("train", cfg.model, params=asdict(cfg))
    split, split_new = _resolve_split(project, cfg, labels)
    train_ids, val_ids = [int(i) for i in split["train"]], [int(i) for i in split["val"]]
    if len({labels[i] for i in train_ids}) < 2:
        raise TrainingError("the training split holds a single class: the contrastive loss needs both (use more data)")

    ck_path = project.path("checkpoint", cfg.model)
    upstream_run = (project.record(upstream) or {}).get("run_id")
    ck = None
    if ck_path.exists() and not (cfg.fresh or cfg.resplit):
        ck = load_checkpoint(ck_path)
        if sorted(ck.get("split", {}).get("val", [])) != sorted(val_ids):
            raise UsageError(
                f"model '{cfg.model}' was trained on another split than {project.relpath(project.split_path)}: "
                "pass --fresh to retrain it"
            )
        old = ck["config"]
        changed = [f for f in ARCH_FIELDS if old.get(f) != getattr(cfg, f)]
        if changed:
            desc = ", ".join(f"{f} {old.get(f)} -> {getattr(cfg, f)}" for f in changed)
            raise UsageError(
                f"model '{cfg.model}' was trained with other settings ({desc}): pass --fresh to retrain it, "
                "or choose a new --model name"
            )
        if ck.get("upstream_run") != upstream_run:
            raise UsageError(
                f"the {upstream} stage was re-run since model '{cfg.model}' was trained: pass --fresh to retrain it"
            )
    data.normalise(train_ids, *(ck["norm"] if ck and ck.get("norm") else (None, None)))

    device = _pick_device(cfg)
    torch.manual_seed(cfg.seed)
    spec = _spec(cfg, data)
    model = build_model(spec).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    history: list[dict[str, Any]] = []
    epoch_done = 0
    if ck is not None:
        model.load_state_dict(ck["state"]["model"])
        opt.load_state_dict(ck["state"]["optimizer"])
        for group in opt.param_groups:
            group["lr"] = cfg.lr
        history = list(ck["history"])
        epoch_done = int(ck["epoch"])
        torch.set_rng_state(ck["rng"]["torch"])

    train_g = data.pair_index(train_ids, reach)
    train_lab = data.frame_label[train_g]
    val_g = _spaced(data.pair_index(val_ids, cfg.tau), cfg.val_pairs)

    def checkpoint(epoch: int) -> None:
        payload = {
            "format": CHECKPOINT_FORMAT,
            "config": asdict(cfg),
            "spec": asdict(spec),
            "epoch": epoch,
            "state": {
                "model": model.state_dict(),
                "encoder": model.encoder.state_dict(),
                "decoder": model.decoder.state_dict(),
                "dynamics": model.dynamics.state_dict(),
                "optimizer": opt.state_dict(),
            },
            "rng": {"torch": torch.get_rng_state(), "numpy_seed": [cfg.seed, epoch]},
            "history": history,
            "norm": (data.mean, data.std) if data.mean is not None else None,
            "upstream_run": upstream_run,
            "split": {"seed": split["seed"], "train": train_ids, "val": val_ids},
            "versions": library_versions(),
            "device": device,
        }
        save_checkpoint(ck_path, payload)

    budget_s = cfg.max_minutes * 60.0 if cfg.max_minutes > 0 else math.inf
    t_train0 = time.perf_counter()
    stop_reason = ""
    bar = _Bar(progress, cfg.epochs - epoch_done)
    try:
        for epoch in range(epoch_done + 1, cfg.epochs + 1):
            rng = np.random.default_rng([cfg.seed, epoch])
            batches = balanced_batches(train_g, train_lab, cfg.batch_size, rng)
            bar.start_epoch(epoch, cfg.epochs, len(batches))
            sums = {k: 0.0 for k in LOSS_TERMS}
            n_pairs = 0
            t0 = time.perf_counter()
            for g in batches:
                if hooks.on_batch:
                    hooks.on_batch(epoch, data.frame_traj[g])
                x = torch.from_numpy(data.batch(g)).to(device, non_blocking=True)
                xn = torch.from_numpy(data.batch(g + cfg.tau)).to(device, non_blocking=True)
                more = [torch.from_numpy(data.batch(g + j * cfg.tau)).to(device, non_blocking=True)
                        for j in range(2, cfg.rollout + 1)]
                y = torch.from_numpy(data.frame_label[g]).to(device)
                terms = pair_losses(model, x, xn, y, cfg.weights, cfg.margin, more)
                loss = terms["total"]
                if not torch.isfinite(loss):
                    kept = f"the last good checkpoint (epoch {epoch - 1}) is kept" if epoch > 1 else "no checkpoint yet"
                    raise TrainingError(
                        f"the loss became {float(loss.detach())} in epoch {epoch}: {kept}; "
                        "lower --lr or the loss weights and run again"
                    )
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                for k, v in terms.items():
                    sums[k] += float(v.detach()) * g.size
                n_pairs += g.size
                bar.advance({k: sums[k] / n_pairs for k in ("total", "recon", "dynamics", "contrast")})
                if time.perf_counter() - t_train0 > budget_s:
                    stop_reason = f"time budget of {cfg.max_minutes:g} min reached"
                    break
            seconds = time.perf_counter() - t0
            row: dict[str, Any] = {"epoch": epoch, "seconds": round(seconds, 3), "pairs": n_pairs}
            row["pairs_per_s"] = round(n_pairs / seconds, 1) if seconds > 0 else 0.0
            row["train"] = {k: v / max(n_pairs, 1) for k, v in sums.items()}
            row["val"] = _evaluate(model, data, val_g, cfg, device)
            if not all(math.isfinite(v) for part in ("train", "val") for v in row[part].values()):
                raise TrainingError(
                    f"the losses of epoch {epoch} are not finite: the last good checkpoint (epoch {epoch - 1}) is "
                    "kept; lower --lr or the loss weights and run again"
                )
            if stop_reason:
                row["partial"] = n_pairs / max(1, len(batches) * cfg.batch_size)
            history.append(row)
            checkpoint(epoch)
            epoch_done = epoch
            if hooks.on_epoch_end:
                hooks.on_epoch_end(epoch, row)
            if stop_reason:
                break
    finally:
        bar.close()

    # The outputs are rewritten from the checkpoint's history (resume/extend included).
    losses_csv = project.path("losses", cfg.model)
    _write_losses_csv(losses_csv, history)
    curve = project.path("loss_curve", cfg.model)
    _plot_curve(curve, history, cfg.model)
    preview = project.path("recon_preview", cfg.model)
    _plot_preview(preview, model, data, val_g if val_g.size else train_g, cfg, device)
    latents = save_latents(project, cfg.model, encode_all(model, data, device))

    last = history[-1] if history else {}
    figures: dict[str, Any] = {"epochs": epoch_done}
    for part in ("train", "val"):
        for k, v in (last.get(part) or {}).items():
            figures[f"{part}_{k}"] = round(float(v), 6)
    if history:
        figures["pairs_per_s"] = last.get("pairs_per_s")
    if stop_reason:
        figures["stopped"] = stop_reason
    rec.timings["train"] = time.perf_counter() - t_train0
    files = [ck_path, losses_csv, curve, preview, latents, project.split_path]
    inputs = [project.mask_path(i) for i in data.ids] if upstream == "mask" else [project.traj_path(i) for i in data.ids]
    return rec.finish(
        inputs=inputs,
        outputs=files,
        figures=figures,
        upstream=[upstream],
        device=device,
        command="train",
        extra={"split": {"train": len(train_ids), "val": len(val_ids), "new": split_new}},
    )


# ------------------------------------------------------------------------------------------------------ encode
def encode_all(model, data: PairData, device: str, batch: int = 512) -> dict[str, np.ndarray]:
    """Latent of every stack of every trajectory (CONTRACTS.md "Latents"), batched, without gradients."""
    import torch

    g_all = np.concatenate([data.stack_index(i) for i in range(len(data.ids))])
    traj = np.repeat(data.ids, data.lengths - (data.history - 1))
    k = g_all - np.repeat(data.offsets, data.lengths - (data.history - 1))
    z = np.empty((g_all.size, model.spec.latent_dim), dtype=np.float32)
    model.eval()
    with torch.no_grad():
        for s in range(0, g_all.size, batch):
            g = g_all[s : s + batch]
            z[s : s + g.size] = model.encode(torch.from_numpy(data.batch(g)).to(device)).cpu().numpy()
    model.train()
    counts = data.lengths - (data.history - 1)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    out = {
        "z": z,
        "traj": traj.astype(np.int64),
        "k": k.astype(np.int64),
        "z0": z[first],
        "zT": z[first + counts - 1],
        "traj_index": data.ids.astype(np.int64),
        "traj_label": data.labels.astype(np.int64),
    }
    return out


# ------------------------------------------------------------------------------------------------------ outputs
def _write_losses_csv(path: Path, history: list[dict[str, Any]]) -> None:
    from .model import LOSS_TERMS

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["epoch", "split", *LOSS_TERMS, "seconds", "pairs_per_s"])
    for row in history:
        for part in ("train", "val"):
            vals = row.get(part) or {}
            if vals:
                w.writerow([row["epoch"], part, *(f"{vals.get(k, float('nan')):.6g}" for k in LOSS_TERMS),
                            row.get("seconds", ""), row.get("pairs_per_s", "")])
    atomic_write_bytes(path, buf.getvalue().encode())


def _save_fig(fig, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    atomic_write_bytes(path, buf.getvalue())


def _plot_curve(path: Path, history: list[dict[str, Any]], name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .model import LOSS_TERMS

    fig, axes = plt.subplots(1, len(LOSS_TERMS), figsize=(3.2 * len(LOSS_TERMS), 3))
    ep = [r["epoch"] for r in history]
    for ax, term in zip(axes, LOSS_TERMS):
        for part, style in (("train", "-o"), ("val", "--s")):
            ys = [(r.get(part) or {}).get(term, np.nan) for r in history]
            if any(np.isfinite(ys)):
                ax.plot(ep, ys, style, ms=3, label=part)
        ax.set_title(term)
        ax.set_xlabel("epoch")
        if all(y > 0 for r in history for y in [(r.get("train") or {}).get(term, 1.0)]):
            ax.set_yscale("log")
        ax.legend(fontsize=7)
    fig.suptitle(f"model {name}: losses per epoch")
    fig.tight_layout()
    _save_fig(fig, path)
    plt.close(fig)


def _plot_preview(path: Path, model, data: PairData, g_pool: np.ndarray, cfg: TrainConfig, device: str) -> None:
    """Rows: validation examples. Images: x_k | D(E(x_k)) | x_{k+τ} | D(LD(E(x_k))), each h frames.
    States: per example the true, reconstructed and predicted (de-normalised) state components."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    g = _spaced(g_pool, max(1, cfg.preview))
    model.eval()
    with torch.no_grad():
        x = torch.from_numpy(data.batch(g)).to(device)
        z = model.encode(x)
        rec = model.decode(z).cpu().numpy()
        pred = model.decode(model.dynamics(z)).cpu().numpy()
    model.train()
    nxt = data.batch(g + cfg.tau)
    x = x.cpu().numpy()
    if data.observations == "image":
        h = data.history
        groups = [("stack at k", x), ("reconstruction", rec), ("stack at k+τ", nxt), ("decoded prediction", pred)]
        fig, axes = plt.subplots(len(g), 4 * h, figsize=(0.9 * 4 * h + 0.4, 0.9 * len(g) + 0.6), squeeze=False)
        for r in range(len(g)):
            for c, (title, arr) in enumerate(groups):
                for j in range(h):
                    ax = axes[r, c * h + j]
                    ax.imshow(arr[r, 0, j], cmap="gray", vmin=0, vmax=1, interpolation="nearest")
                    ax.set_xticks([])
                    ax.set_yticks([])
                    if r == 0 and j == 0:
                        ax.set_title(title, fontsize=7, loc="left")
        fig.suptitle(f"model {cfg.model}: validation stacks (traj {', '.join(map(str, data.frame_traj[g]))})", fontsize=8)
    else:
        mean, std = data.mean, data.std
        trues, recs, preds = (a * std + mean for a in (x, rec, pred))
        nxts = nxt * std + mean
        n = trues.shape[1]
        fig, axes = plt.subplots(1, n, figsize=(3 * n, 3), squeeze=False)
        for j in range(n):
            ax = axes[0, j]
            ax.plot(trues[:, j], recs[:, j], "o", label="reconstruction vs state at k")
            ax.plot(nxts[:, j], preds[:, j], "x", label="decoded prediction vs state at k+τ")
            lo, hi = float(min(trues[:, j].min(), nxts[:, j].min())), float(max(trues[:, j].max(), nxts[:, j].max()))
            ax.plot([lo, hi], [lo, hi], "k:", lw=1)
            ax.set_title(f"state[{j}]", fontsize=8)
        axes[0, 0].legend(fontsize=6)
        fig.suptitle(f"model {cfg.model}: validation states", fontsize=8)
    fig.tight_layout()
    _save_fig(fig, path)
    plt.close(fig)


# ------------------------------------------------------------------------------------------------------ progress
class _Bar:
    """A rich progress bar on stderr with the running losses (a no-op when progress is off)."""

    def __init__(self, enabled: bool, epochs_left: int):
        self.enabled = enabled and epochs_left > 0
        self.task = None
        self.progress = None
        if self.enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            from .cli.common import err_console

            self.progress = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TextColumn("{task.fields[losses]}"),
                console=err_console,
                transient=False,
            )
            self.progress.start()

    def start_epoch(self, epoch: int, epochs: int, n_batches: int) -> None:
        if not self.enabled:
            return
        if self.task is not None:
            self.progress.update(self.task, visible=True)
        self.task = self.progress.add_task(f"epoch {epoch}/{epochs}", total=n_batches, losses="")

    def advance(self, running: dict[str, float]) -> None:
        if not self.enabled:
            return
        text = " ".join(f"{k}={v:.4f}" for k, v in running.items())
        self.progress.update(self.task, advance=1, losses=text)

    def close(self) -> None:
        if self.enabled and self.progress is not None:
            self.progress.stop()
