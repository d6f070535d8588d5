"""Stage ``train:<model>``: learn the latent space (encoder, decoder, latent dynamics) and encode every stack.

V-MORALS (``observations="image"``): a sample is the stack of ``h`` consecutive masks ending at frame ``k``; a pair
is (stack at k, stack at k+τ) with its trajectory's label. MORALS (``observations="state"``): the sample is the
true state at ``k`` (normalised with the training split's mean and std, kept in the checkpoint), ``h = 1``.

* The split by trajectory is made once and stored (:mod:`vmorals_cli.split`); the data, its class-balanced
  batches and the samples' index arrays are :mod:`vmorals_cli.dataset`'s; the networks and losses
  :mod:`vmorals_cli.model`'s.
* :class:`Trainer` is the loop: ``learn()`` sets up, resumes, runs the epochs and writes the outputs.
  ``models/<model>/checkpoint.pt`` (written atomically after every epoch) holds the state_dicts of the networks
  and the optimiser, the config, the epoch, the RNG state, the loss history and library versions: an interrupted
  train resumes there, and a larger ``--epochs`` extends a finished run.
* After training: ``losses.csv``, ``loss_curve.png``, ``recon_preview.png`` (:mod:`vmorals_cli.train_plots`) and
  the encode step's ``latents.npz`` (format in docs/dev/CONTRACTS.md).
* Progress and hooks go through the injected :class:`~vmorals_cli.callbacks.Callbacks`: a task per epoch (with
  the running losses as its ``status``), ``on_batch(epoch, traj_ids)`` and ``on_epoch_end(epoch, row)``
  (returning False stops after that epoch's checkpoint, recorded like the time budget as ``figures["stopped"]``).
* Under torchrun (:mod:`vmorals_cli.distributed`): DistributedDataParallel over the processes; ``batch_size`` is the
  global batch and each rank computes its ``batch_size / world`` rows, with the global batch's contrastive loss and
  noise (``model.BatchShard``), so the losses are the single process's up to the order of float sums. Rank 0
  alone writes files and reports; the record's ``distributed`` and ``params["ddp"]`` say how it ran.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from . import callbacks as cbs
from . import distributed
from .artifacts import CHECKPOINT_FORMAT, load_checkpoint, save_checkpoint, save_latents
from .config import check_finite, check_range, flag_of, option
from .dataset import PairData, balanced_batches, load_pair_data, spaced
from .dynamics_fit import HOLD_BATCH, REFIT_BATCH, REFIT_KEEPS, REFIT_SCHEDULES
from .errors import TrainingError, UsageError
from .fileio import kill_point
from .project import Project, library_versions
from .split import resolve_split

__all__ = ["TrainConfig", "Trainer", "run", "encode_all", "ARCH_FIELDS"]

#: Config fields that fix the architecture or the meaning of a sample: a checkpoint is resumed only when they match.
ARCH_FIELDS = ("observations", "latent_dim", "history", "history_stride", "tau", "width", "hidden", "dyn_layers",
               "encoder")
OBSERVATIONS = ("image", "state")
DEVICES = ("auto", "cpu", "cuda")
#: The loss terms the progress line shows, by a short name (the line fits 80 columns; losses.csv has them all).
STATUS_TERMS = (("loss", "total"), ("rec", "recon"), ("dyn", "dynamics"), ("con", "contrast"))
REFIT_STATUS_TERMS = (("dyn", "dynamics"), ("noise", "denoise"), ("out", "outcome"), ("hold", "hold"))
#: The largest latent dimension: the grid of `vmorals graph` has 2^(subdiv*d) cells (and 3^d neighbours per cell).
MAX_LATENT_DIM = 16


@dataclass
class TrainConfig:
    model: str = option("", "Model name (folder models/NAME).", "--model",
                        show_default="vmorals for images, morals for states")
    observations: str = option("image", "image (V-MORALS, masks) or state (MORALS, true states).", "--observations")
    latent_dim: int = option(3, "Latent dimension d (the latent space is [-1, 1]^d).", "--latent-dim", "-d")
    history: int = option(3, "Masks per stack h (forced to 1 for states).", "--history")
    history_stride: int = option(1, "s: frames between the masks of a stack, which spans (h-1)s+1 frames (1 = "
                                 "consecutive masks, the paper; a wider stack shows the velocities as larger "
                                 "motions, docs/training.md).", "--history-stride")
    tau: int = option(1, "τ: frames between the two stacks of a pair.", "--tau")
    rollout: int = option(1, "m: the dynamics loss over LD^1..LD^m against the stacks at k+τ..k+mτ (1 = the "
                          "paper).", "--rollout")
    epochs: int = option(15, "Epochs in total (more than done extends a finished run).", "--epochs")
    batch_size: int = option(64, "Pairs per batch (half success, half failure).", "--batch-size")
    lr: float = option(1e-3, "Adam learning rate.", "--lr")
    w_recon: float = option(1.0, "λ1: reconstruction loss weight (BCE; MSE for states).", "--w-recon")
    w_dynamics: float = option(1.0, "λ2: latent dynamics loss weight (MSE).", "--w-dynamics")
    w_recon_pred: float = option(1.0, "λ3: reconstruction-of-prediction weight (BCE of the decoded prediction "
                                 "against the stack at k+τ).", "--w-recon-pred")
    dyn_noise: float = option(0.03, "σ of the denoising dynamics term: LD(z + σε) is fitted to the next latent, "
                              "so the data attract LD's neighbourhood (0 = off, the paper's objective; see "
                              "docs/training.md).", "--dyn-noise")
    w_contrast: float = option(0.1, "λ4: contrastive loss weight (means over pairs, paper eq. 4).", "--w-contrast")
    # Experimental (measured, not adopted by any preset; docs/training.md): no `train` flag, set with
    # `vmorals run --set train.FIELD=VALUE` or in a preset's [train] table; the record keeps them.
    contrast_intra: float = option(1.0, "The share of the contrastive term's within-class pull (1 = the paper's eq. "
                                   "4; 0 = the inter-class margin alone, as in MORALS).", cli=False)
    intra_ramp: bool = option(False, "Weigh the within-class pull of each latent by its progress along its "
                              "trajectory (0 at the first stack, 1 at the last).", cli=False)
    recon_rollout: bool = option(False, "The reconstruction-of-prediction term over the whole rollout: the decoded "
                                 "LD^j(z_k) against the stack at k+jτ for j = 1..m (off = j = 1 only, the paper).",
                                 cli=False)
    dyn_refit: int = option(0, "E: after the epochs, fit LD alone for E epochs on the trained encoder's fixed "
                            "latents (0 = off; see docs/training.md).", "--dyn-refit")
    w_outcome: float = option(1.0, "λ5: weight of the refit's outcome term: LD rolled from z_k to its trajectory's "
                              "end, against the last latents of its outcome (with --dyn-refit; docs/training.md).",
                              "--w-outcome")
    w_hold: float = option(0.0, "λ6: weight of the refit's hold term: LD^1..LD^J from the training trajectories' "
                           "last latents (plus the --dyn-noise noise) against the last latents of their outcome, "
                           "so each outcome's final set is invariant under LD (with --dyn-refit; 0 = off; "
                           "docs/training.md).", "--w-hold")
    hold_steps: int = option(12, "J: the steps of LD the hold term follows from each last latent.", "--hold-steps")
    refit_lr: float = option(0.0, "The refit's Adam learning rate (0 = --lr).", "--refit-lr",
                             show_default="0: --lr")
    refit_schedule: str = option("constant", "The refit's learning rate over its epochs: constant, or cosine (from "
                                 "the refit's rate down to 0 at its last step). Experimental: no `train` flag, "
                                 "docs/training.md.", cli=False)
    refit_keep: str = option("starts", "Which refit epoch's LD is kept: loss (the lowest mean total loss) or starts "
                             "(the most training starts LD carries to their own outcome's last latents, ties to the "
                             "lower loss; docs/training.md).", "--refit-keep")
    refit_clip: float = option(1.0, "The refit's gradient-norm clip (0 = none): the gradient through LD's long "
                               "rollouts can explode in one step and spoil the epochs after it (docs/training.md).",
                               "--refit-clip")
    margin: float = option(1.0, "m: inter-class margin (on the squared latent distance).", "--margin")
    width: int = option(16, "First conv layer channels (x2 per layer, max x8; MLP hidden units for states).",
                        "--width")
    hidden: int = option(128, "Units of the encoder/decoder linear layer and of the latent dynamics MLP.", "--hidden")
    dyn_layers: int = option(2, "Hidden layers of the latent dynamics MLP.", "--dyn-layers")
    encoder: str = option("", "Encoder/decoder pair (model.ENCODERS, e.g. conv3d, mlp).", "--encoder",
                          show_default="conv3d for images, mlp for states")
    seed: int = option(0, "Seed of the weights and the batches (and of a new split unless --split-seed is given).",
                       "--seed")
    val_fraction: float | None = option(None, "Validation share of a new split; must match a stored split.",
                                        "--val-fraction", show_default="0.2, or the stored split's")
    split_seed: int | None = option(None, "Seed of a new split; must match a stored split.", "--split-seed",
                                    show_default="--seed, or the stored split's")
    resplit: bool = option(False, "Replace the stored split (retrains from scratch).", "--resplit")
    fresh: bool = option(False, "Ignore an existing checkpoint and start again.", "--fresh")
    device: str = option("auto", "auto (CUDA when available), cpu or cuda.", "--device")
    threads: int = option(0, "CPU threads for torch (0: all cores, at most 8).", "--threads")
    max_minutes: float = option(0.0, "Stop cleanly after this much training time (0: none); the checkpoint is kept.",
                                "--max-minutes")
    val_pairs: int = option(2048, "At most this many validation pairs (evenly spaced) are scored per epoch.",
                            "--val-pairs")
    preview: int = option(6, "Validation examples in recon_preview.png.", "--preview")
    ddp: bool = option(False, "Distributed data parallel over the processes torchrun started (`torchrun "
                       "--nproc-per-node N -m vmorals_cli train ...` sets it; refused without torchrun); "
                       "--batch-size is the global batch.", "--ddp")
    ddp_backend: str = option("auto", "Under torchrun: auto (nccl on CUDA, gloo on the CPU), gloo or nccl.",
                              "--ddp-backend")

    @property
    def weights(self) -> tuple[float, float, float, float]:
        return (self.w_recon, self.w_dynamics, self.w_recon_pred, self.w_contrast)

    @staticmethod
    def record_defaults(recorded: dict[str, Any]) -> dict[str, Any]:
        """What a train record made before an option existed ran with, where the option's default would not
        reproduce it (`vmorals run` compares a record with the planned parameters, a field the record lacks counting
        as its default otherwise): no denoising term before --dyn-noise, no clip in a refit before --refit-clip, a
        refit kept by its lowest total before --refit-keep."""
        out: dict[str, Any] = {"dyn_noise": 0.0}
        if recorded.get("dyn_refit"):
            out["refit_clip"] = 0.0
            out["refit_keep"] = "loss"
        return out

    def resolved(self) -> TrainConfig:
        """A copy with the defaults that depend on the observations filled in: the model name ("vmorals" for
        images, "morals" for states), the encoder (model.DEFAULT_ENCODERS) and h = 1 for states."""
        from .model import encoder_or_default

        state = self.observations == "state"
        return replace(
            self,
            model=self.model or ("morals" if state else "vmorals"),
            history=1 if state else self.history,
            history_stride=1 if state else self.history_stride,
            encoder=encoder_or_default(self.encoder, self.observations),
        )

    def check(self) -> None:
        """Raise a one-line UsageError for a bad value (of the resolved config), naming the allowed range; changes
        nothing. The size of the networks is checked when they are built (model.check_size)."""
        check_finite(self)
        if self.observations not in OBSERVATIONS:
            raise UsageError(f"--observations must be image or state, got {self.observations!r}")
        if self.refit_schedule not in REFIT_SCHEDULES:
            raise UsageError(f"{flag_of(self, 'refit_schedule')} must be {' or '.join(REFIT_SCHEDULES)}, "
                             f"got {self.refit_schedule!r}")
        if self.refit_keep not in REFIT_KEEPS:
            raise UsageError(f"--refit-keep must be {' or '.join(REFIT_KEEPS)}, got {self.refit_keep!r}")
        c = self.resolved()
        for name, low, high, why in (
            ("latent_dim", 1, MAX_LATENT_DIM, "the Morse graph's grid has 2^(subdiv*d) cells"),
            ("history", 1, 64, ""),
            ("history_stride", 1, 64, "1 = consecutive masks"),
            ("tau", 1, 10_000, ""),
            ("rollout", 1, 64, ""),
            ("dyn_refit", 0, 100_000, "0 = off"),
            ("epochs", 1, 100_000, ""),
            ("batch_size", 2, 65_536, "half success, half failure"),
            ("width", 1, 1024, ""),
            ("hidden", 1, 65_536, ""),
            ("dyn_layers", 0, 64, ""),
            ("threads", 0, 1024, "0 = all cores up to 8"),
            ("val_pairs", 1, None, ""),
            ("preview", 0, 64, ""),
            ("seed", 0, None, ""),
            ("split_seed", 0, None, ""),
            ("max_minutes", 0, None, "0 = no limit"),
            ("margin", 0, None, ""),
            ("dyn_noise", 0, 2, "in latent units; the latent space is [-1, 1]^d"),
            ("refit_clip", 0, None, "0 = no clip"),
            ("refit_lr", 0, None, "0 = --lr"),
            ("hold_steps", 1, 256, "LD steps from each last latent"),
            ("contrast_intra", 0, None, "a share of the within-class pull"),
        ):
            check_range(c, name, low, high, why)
        for name in ("w_recon", "w_dynamics", "w_recon_pred", "w_contrast", "w_outcome", "w_hold"):
            check_range(c, name, 0, None, "a loss weight")
        checks = [
            (c.lr > 0, f"--lr must be a positive number, got {c.lr}"),
            (c.val_fraction is None or 0 <= c.val_fraction < 1,
             f"--val-fraction must be in [0, 1), got {c.val_fraction}"),
            (c.device in DEVICES, f"--device must be auto, cpu or cuda, got {c.device!r}"),
            (c.ddp_backend in distributed.BACKENDS,
             f"--ddp-backend must be auto, gloo or nccl, got {c.ddp_backend!r}"),
        ]
        for ok, msg in checks:
            if not ok:
                raise UsageError(msg)
        if self.encoder:
            from .model import encoder_classes

            encoder_classes(self.encoder)  # an unknown name: the one-line error listing the known ones


class Trainer:
    """One train run of ``cfg.model`` (like stable-baselines3's ``learn``): :meth:`learn` does the bookkeeping and
    calls the steps, each a protected method a subclass may override -- :meth:`_setup` (data, split, device,
    model, optimiser), :meth:`_resume` (the checkpoint's checks and state), :meth:`_train_epoch`,
    :meth:`_save_checkpoint` and :meth:`_outputs` (losses.csv, plots, latents, the record)."""

    def __init__(self, project: Project, cfg: TrainConfig, callbacks: cbs.Callbacks | None = None):
        cfg.check()
        self.project = project
        self.cfg = cfg.resolved()
        self.callbacks = cbs.of(callbacks)
        self.history: list[dict[str, Any]] = []
        self.epoch_done = 0
        self.stop_reason = ""
        self.refit: dict[str, Any] | None = None  # `--dyn-refit`: the refit LD and how it was made
        self._disk_refit: dict[str, Any] | None = None  # the refit the checkpoint file holds (rank 0's is right)
        self._encoded: dict[str, np.ndarray] | None = None
        self.dist = distributed.SINGLE

    # ----------------------------------------------------------------------------------------------- learn
    def learn(self) -> dict[str, Any]:
        """Train (or resume, or extend), then encode every stack and record the stage; returns the record. Under
        torchrun (or ``--ddp``) every process runs this; see :meth:`_join` for who does what."""
        self._join()
        rec = self._learn()
        self.dist.close()  # on success only: leaving the group while another rank raises aborts that one (SIGABRT)
        return rec

    def _join(self) -> None:
        """Under torchrun: join the process group before anything else (the checks that can fail come first, so
        that no process waits for one that stopped). Rank 0 alone writes files and reports progress; every rank
        reads the same data and checkpoint and takes ``batch_size / world`` rows of each global batch; what decides
        the course of the run (the validation losses, a time stop, a callback's stop) is rank 0's, broadcast."""
        cfg = self.cfg
        if not distributed.requested(cfg.ddp):
            return
        distributed.check_batch(cfg.batch_size, distributed.env_world_size())
        self.dist = distributed.start(cfg.ddp_backend, _pick_device(cfg))
        self.cfg = replace(cfg, ddp=True)  # recorded: this run was distributed (the record says how: "distributed")
        if not self.dist.is_main:
            self.callbacks = cbs.Callbacks()  # silent: no progress bars or notes from the other ranks

    def _learn(self) -> dict[str, Any]:
        cfg, dist = self.cfg, self.dist
        self._setup()
        self._resume()
        self.step = self._step_module()
        budget_s = cfg.max_minutes * 60.0 if cfg.max_minutes > 0 else math.inf
        self._t_train0 = time.perf_counter()
        self._deadline = self._t_train0 + budget_s
        for epoch in range(self.epoch_done + 1, cfg.epochs + 1):
            row = self._train_epoch(epoch)
            if row is None:  # the time budget ran out inside the epoch: it is not kept (a rerun redoes it whole)
                self._back_to_last_epoch(epoch)
                break
            self.history.append(row)
            dist.on_main(lambda: self._save_checkpoint(epoch))
            self.epoch_done = epoch
            kill_point("train.epoch")
            reason = ""
            if self.callbacks.on_epoch_end(epoch, row) is False:
                reason = f"{epoch} of {cfg.epochs} epochs done: stopped by a callback"
            elif time.perf_counter() > self._deadline and epoch < cfg.epochs:
                reason = f"{epoch} of {cfg.epochs} epochs done: the {cfg.max_minutes:g} min time budget ran out"
            self.stop_reason = dist.agree(reason)
            if self.stop_reason:
                break
        if cfg.dyn_refit > 0 and not self.stop_reason and self.epoch_done == cfg.epochs:
            dist.on_main(self._refit)
        elif self.epoch_done and dist.on_main(lambda: self._disk_refit is not None):
            # a refit made earlier that this run does not make (--dyn-refit 0, or a stop before the last epoch):
            # the checkpoint is written again without it, so that the graph reads the LD of this run
            dist.on_main(lambda: self._save_checkpoint(self.epoch_done))
        return dist.on_main(self._outputs)

    def _step_module(self):
        """What a training step calls: the loss module of the networks, wrapped in DistributedDataParallel under
        torchrun (its construction broadcasts rank 0's parameters; every rank loaded the same ones anyway)."""
        from .model import PairLoss

        module = PairLoss(self.model)
        if not self.dist.active:
            return module
        from torch.nn.parallel import DistributedDataParallel

        ids = [self.dist.local_rank] if self.device == "cuda" else None
        return DistributedDataParallel(module, device_ids=ids)

    def _back_to_last_epoch(self, epoch: int) -> None:
        """After a time stop inside ``epoch``: the networks, optimiser and history of the last whole epoch (its
        checkpoint), so that the outputs are those of the checkpoint and a rerun continues exactly."""
        cfg = self.cfg
        if self.epoch_done == 0:
            raise TrainingError(
                f"the time budget of {cfg.max_minutes:g} min ran out during epoch 1, before a first epoch finished: "
                "raise --max-minutes (0 = no limit)"
            )
        self._restore(load_checkpoint(self.ck_path))
        self.stop_reason = (f"{self.epoch_done} of {cfg.epochs} epochs done: the {cfg.max_minutes:g} min time budget "
                            f"ran out in epoch {epoch} (not kept)")

    # ----------------------------------------------------------------------------------------------- steps
    def _setup(self) -> None:
        import torch

        from .model import build_model

        cfg, project = self.cfg, self.project
        project.model_dir(cfg.model)  # validates the name
        self.data, self.upstream = load_pair_data(project, cfg.observations, cfg.history, cfg.history_stride)
        data = self.data
        min_len = int(data.lengths.min())
        reach = cfg.tau * cfg.rollout
        if data.lead + 1 + reach > min_len:
            span = f"--history {cfg.history}" + (f" at --history-stride {cfg.history_stride}"
                                                 if cfg.history_stride > 1 else "")
            raise UsageError(
                f"{span} + --tau {cfg.tau} x --rollout {cfg.rollout} needs trajectories of at least "
                f"{data.lead + 1 + reach} frames, the shortest has {min_len}: lower --history, --history-stride, "
                "--tau or --rollout"
            )
        labels = {int(i): int(y) for i, y in zip(data.ids, data.labels)}
        if len(set(labels.values())) < 2:
            only = "success" if next(iter(labels.values())) == 1 else "failure"
            raise TrainingError(
                f"all {len(labels)} trajectories are {only}s: the contrastive loss (and the regions of attraction) "
                "need both successes and failures; collect more varied initial states"
            )
        self.rec = None

        def start_and_split() -> tuple[dict[str, Any], bool]:  # rank 0 alone writes (the split, the temporaries)
            self.rec = project.start("train", cfg.model, params=asdict(cfg))
            return resolve_split(project, labels, val_fraction=cfg.val_fraction, split_seed=cfg.split_seed,
                                 seed=cfg.seed, resplit=cfg.resplit)

        self.split, self.split_new = self.dist.on_main(start_and_split)
        self.train_ids = [int(i) for i in self.split["train"]]
        self.val_ids = [int(i) for i in self.split["val"]]
        if len({labels[i] for i in self.train_ids}) < 2:
            raise TrainingError(
                "the training split holds a single class: the contrastive loss needs both (use more data)"
            )
        self.ck_path = project.path("checkpoint", cfg.model)
        self.upstream_run = (project.record(self.upstream) or {}).get("run_id")

        self.device = _pick_device(cfg)
        torch.manual_seed(cfg.seed)
        self.spec = _spec(cfg, data)
        self.model = build_model(self.spec).to(self.device)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=cfg.lr)
        self.train_g = data.pair_index(self.train_ids, reach)
        self.train_lab = data.frame_label[self.train_g]
        self.val_g = spaced(data.pair_index(self.val_ids, cfg.tau), cfg.val_pairs)

    def _resume(self) -> None:
        """Continue from the checkpoint when there is one to resume (else normalise the states afresh)."""
        ck = self._checkpoint_to_resume()
        self.data.normalise(self.train_ids, *(ck["norm"] if ck and ck.get("norm") else (None, None)))
        if ck is None:
            return
        self._disk_refit = ck.get("refit")
        self._restore(ck)

    def _restore(self, ck: dict[str, Any]) -> None:
        """The networks, optimiser, history, epoch and torch RNG of a checkpoint."""
        import torch

        self.model.load_state_dict(ck["state"]["model"])
        self.opt.load_state_dict(ck["state"]["optimizer"])
        for group in self.opt.param_groups:
            group["lr"] = self.cfg.lr
        self.history = list(ck["history"])
        self.epoch_done = int(ck["epoch"])
        torch.set_rng_state(ck["rng"]["torch"])

    def _checkpoint_to_resume(self) -> dict[str, Any] | None:
        """The existing checkpoint, checked against this run (split, architecture, upstream), or None."""
        cfg = self.cfg
        if not self.ck_path.exists() or cfg.fresh or cfg.resplit:
            return None
        ck = load_checkpoint(self.ck_path)
        if sorted(ck.get("split", {}).get("val", [])) != sorted(self.val_ids):
            raise UsageError(
                f"model '{cfg.model}' was trained on another split than "
                f"{self.project.relpath(self.project.split_path)}: pass --fresh to retrain it"
            )
        from .model import encoder_or_default

        old = dict(ck["config"])
        old["encoder"] = encoder_or_default(old.get("encoder"), old.get("observations", ""))
        old.setdefault("history_stride", 1)  # a checkpoint made before --history-stride: consecutive masks
        changed = [f for f in ARCH_FIELDS if old.get(f) != getattr(cfg, f)]
        if changed:
            desc = ", ".join(f"{f} {old.get(f)} -> {getattr(cfg, f)}" for f in changed)
            raise UsageError(
                f"model '{cfg.model}' was trained with other settings ({desc}): pass --fresh to retrain it, "
                "or choose a new --model name"
            )
        if ck.get("upstream_run") != self.upstream_run:
            raise UsageError(
                f"the {self.upstream} stage was re-run since model '{cfg.model}' was trained: "
                "pass --fresh to retrain it"
            )
        return ck

    def _train_epoch(self, epoch: int) -> dict[str, Any] | None:
        """One epoch of class-balanced batches; returns its row of the loss history, or None when the time budget
        ran out before its last batch. Under torchrun every rank draws the same global batches and takes its
        ``batch_size / world`` rows of each (``on_batch`` sees those); the losses are the global batch's."""
        import torch

        from .model import LOSS_TERMS

        cfg, data, device, cb, dist = self.cfg, self.data, self.device, self.callbacks, self.dist
        rng = np.random.default_rng([cfg.seed, epoch])
        batches = balanced_batches(self.train_g, self.train_lab, cfg.batch_size, rng)
        share = cfg.batch_size // dist.world
        shard = dist.shard()
        timed = self._deadline < math.inf  # a time budget (every rank has one, or none)
        sums = {k: 0.0 for k in LOSS_TERMS}
        n_pairs = 0
        t0 = time.perf_counter()
        with cb.task(f"epoch {epoch}/{cfg.epochs}", total=len(batches), status="") as task:
            for g_all in batches:
                g = g_all[dist.rank * share : (dist.rank + 1) * share]
                cb.on_batch(epoch, data.frame_traj[g])
                x = torch.from_numpy(data.batch(g)).to(device, non_blocking=True)
                xn = torch.from_numpy(data.batch(g + cfg.tau)).to(device, non_blocking=True)
                more = [torch.from_numpy(data.batch(g + j * cfg.tau)).to(device, non_blocking=True)
                        for j in range(2, cfg.rollout + 1)]
                y = torch.from_numpy(data.frame_label[g]).to(device)
                pull = self._pull(g)
                terms = self.step(x, xn, y, cfg.weights, cfg.margin, more, cfg.dyn_noise, shard=shard,
                                  recon_rollout=cfg.recon_rollout, intra=cfg.contrast_intra, pull=pull)
                # the global batch's terms (every rank the same numbers, so the same decisions)
                batch_sums = dist.all_sum(torch.stack([terms[k].detach() for k in LOSS_TERMS]).double() * g.size)
                if not math.isfinite(batch_sums[LOSS_TERMS.index("total")]):
                    kept = f"the last good checkpoint (epoch {epoch - 1}) is kept" if epoch > 1 else "no checkpoint yet"
                    raise TrainingError(
                        f"the loss became {batch_sums[LOSS_TERMS.index('total')] / g_all.size} in epoch {epoch}: "
                        f"{kept}; lower --lr or the loss weights and run again"
                    )
                self.opt.zero_grad(set_to_none=True)
                terms["total"].backward()
                self.opt.step()
                for k, v in zip(LOSS_TERMS, batch_sums):
                    sums[k] += v
                n_pairs += g_all.size
                task.advance(status=" ".join(f"{short} {sums[k] / n_pairs:.4f}" for short, k in STATUS_TERMS))
                kill_point("train.batch")
                late = time.perf_counter() > self._deadline and n_pairs < len(batches) * cfg.batch_size
                if timed and dist.agree(late):
                    return None  # the epoch is cut short: learn() goes back to the last whole one
        seconds = time.perf_counter() - t0
        row: dict[str, Any] = {"epoch": epoch, "seconds": round(seconds, 3), "pairs": n_pairs}
        row["pairs_per_s"] = round(n_pairs / seconds, 1) if seconds > 0 else 0.0
        if dist.active:  # the epochs of a history resumed across engines each say how they ran
            row["world_size"] = dist.world
        row["train"] = {k: v / max(n_pairs, 1) for k, v in sums.items()}
        row["val"] = dist.agree(self._evaluate())  # every rank computes it (the RNG stays in step), rank 0's counts
        if not all(math.isfinite(v) for part in ("train", "val") for v in row[part].values()):
            raise TrainingError(
                f"the losses of epoch {epoch} are not finite: the last good checkpoint (epoch {epoch - 1}) is "
                "kept; lower --lr or the loss weights and run again"
            )
        return row

    def _evaluate(self) -> dict[str, float]:
        """The mean losses over the (at most ``val_pairs``) validation pairs; {} without validation pairs."""
        import torch

        from .model import pair_losses

        cfg, data, device, model, val_g = self.cfg, self.data, self.device, self.model, self.val_g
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
                pull = self._pull(g)
                terms = pair_losses(model, x, xn, y, cfg.weights, cfg.margin, noise=cfg.dyn_noise,
                                    intra=cfg.contrast_intra, pull=pull)
                for k, v in terms.items():
                    sums[k] = sums.get(k, 0.0) + float(v) * g.size
                n += g.size
        model.train()
        return {k: v / n for k, v in sums.items()}

    def _pull(self, g: np.ndarray):
        """The `intra_ramp` field's weights of a batch's latents (the stacks at g, then at g + τ), or None when off."""
        if not self.cfg.intra_ramp:
            return None
        import torch

        w = np.concatenate([self.data.progress(g), self.data.progress(g + self.cfg.tau)])
        return torch.from_numpy(w).to(self.device)

    def _refit_settings(self) -> dict[str, Any]:
        cfg = self.cfg
        return {"after_epoch": self.epoch_done, "epochs": cfg.dyn_refit, "seed": cfg.seed, "lr": cfg.refit_lr or cfg.lr,
                "w_dynamics": cfg.w_dynamics, "rollout": cfg.rollout, "dyn_noise": cfg.dyn_noise,
                "w_outcome": cfg.w_outcome, "batch": REFIT_BATCH, "clip": cfg.refit_clip or None,
                "outcome": "nearest last latent of the outcome", "kept": REFIT_KEEPS[cfg.refit_keep],
                # only when on: the refits made before the hold term keep their settings (and are not redone)
                **({"w_hold": cfg.w_hold, "hold_steps": cfg.hold_steps, "hold_batch": HOLD_BATCH} if cfg.w_hold > 0 else {}),
                # likewise: a constant-rate refit made before the schedule existed keeps its settings
                **({"schedule": cfg.refit_schedule} if cfg.refit_schedule != "constant" else {})}

    def _refit(self) -> None:
        """`--dyn-refit E`: LD alone fitted on the final encoder's latents (dynamics_fit), kept in the checkpoint
        beside the joint networks (which resume and extend continue from) and used for the outputs; a checkpoint
        that holds the refit of these settings already is reused."""
        from .dynamics_fit import refit_data, refit_dynamics

        cfg, data = self.cfg, self.data
        settings = self._refit_settings()
        stored = self._disk_refit
        if not (stored and stored.get("settings") == settings):
            t0 = time.perf_counter()
            g_all = all_stacks(data)
            self._encoded = encode_all(self.model, data, self.device)
            rd = refit_data(data, self._encoded["z"], g_all, self.train_g, cfg.tau, cfg.rollout)
            with self.callbacks.task("LD refit", total=cfg.dyn_refit, status="") as task:
                ld, hist = refit_dynamics(
                    self.model.dynamics, rd, cfg.dyn_refit, cfg.seed, cfg.refit_lr or cfg.lr, cfg.w_dynamics,
                    cfg.dyn_noise, cfg.w_outcome, self.device, clip=cfg.refit_clip or None, w_hold=cfg.w_hold,
                    hold_steps=cfg.hold_steps, schedule=cfg.refit_schedule, keep=cfg.refit_keep,
                    on_epoch=lambda row: task.advance(status=" ".join(
                        f"{short} {row[k]:.4f}" for short, k in REFIT_STATUS_TERMS)))
            self.refit = {"settings": settings, "dynamics": ld.state_dict(), "history": hist,
                          "seconds": round(time.perf_counter() - t0, 3)}
            self._save_checkpoint(self.epoch_done)  # the joint networks as they were, and the refit beside them
        else:
            self.refit = stored
        self.model.dynamics.load_state_dict(self.refit["dynamics"])

    def _save_checkpoint(self, epoch: int) -> None:
        """Tensors, numbers, strings, lists and dicts only: artifacts.load_checkpoint reads it back with
        ``torch.load(weights_only=True)`` and refuses anything else."""
        import torch

        cfg, model, data = self.cfg, self.model, self.data
        payload = {
            "format": CHECKPOINT_FORMAT,
            "config": asdict(cfg),
            "spec": asdict(self.spec),
            "epoch": epoch,
            "state": {
                "model": model.state_dict(),
                "encoder": model.encoder.state_dict(),
                "decoder": model.decoder.state_dict(),
                "dynamics": model.dynamics.state_dict(),
                "optimizer": self.opt.state_dict(),
            },
            "rng": {"torch": torch.get_rng_state(), "numpy_seed": [cfg.seed, epoch]},
            "history": self.history,
            # plain lists (float64 round-trips exactly): the checkpoint loads with weights_only=True
            "norm": [data.mean.tolist(), data.std.tolist()] if data.mean is not None else None,
            "upstream_run": self.upstream_run,
            "split": {"seed": self.split["seed"], "train": self.train_ids, "val": self.val_ids},
            "versions": library_versions(),
            "device": self.device,
        }
        if self.dist.active:
            payload["distributed"] = self.dist.describe(cfg.batch_size)
        if self.refit is not None:
            payload["refit"] = self.refit
        save_checkpoint(self.ck_path, payload)
        self._disk_refit = self.refit

    def _outputs(self) -> dict[str, Any]:
        """losses.csv, the plots and latents.npz (rewritten from the whole history: resume and extend included),
        then the stage record."""
        from . import train_plots

        cfg, project, data, history = self.cfg, self.project, self.data, self.history
        losses_csv = project.path("losses", cfg.model)
        train_plots.write_losses_csv(losses_csv, history)
        curve = project.path("loss_curve", cfg.model)
        train_plots.plot_curve(curve, history, cfg.model)
        preview = project.path("recon_preview", cfg.model)
        train_plots.plot_preview(preview, self.model, data, self.val_g if self.val_g.size else self.train_g,
                                 tau=cfg.tau, examples=cfg.preview, name=cfg.model, device=self.device)
        latents = save_latents(project, cfg.model, self._encoded or encode_all(self.model, data, self.device))

        last = history[-1] if history else {}
        figures: dict[str, Any] = {"epochs": self.epoch_done}
        for part in ("train", "val"):
            for k, v in (last.get(part) or {}).items():
                figures[f"{part}_{k}"] = round(float(v), 6)
        if history:
            figures["pairs_per_s"] = last.get("pairs_per_s")
        if self.stop_reason:
            figures["stopped"] = self.stop_reason
        if self.refit is not None:
            figures["refit_epochs"] = self.refit["settings"]["epochs"]
            figures["refit_seconds"] = self.refit["seconds"]
            kept = next(r for r in self.refit["history"] if r.get("kept"))
            figures["refit_kept_epoch"] = kept["epoch"]
            for k in ("dynamics", "denoise", "outcome", "hold", "total", "starts_home"):
                if k in kept:
                    figures[f"refit_{k}"] = round(float(kept[k]), 6)
        elif cfg.dyn_refit > 0:
            figures["refit_epochs"] = 0  # not made: the joint training stopped before its last epoch
        self.rec.timings["train"] = time.perf_counter() - self._t_train0
        files = [self.ck_path, losses_csv, curve, preview, latents, project.split_path]
        paths = project.mask_path if self.upstream == "mask" else project.traj_path
        split = {"train": len(self.train_ids), "val": len(self.val_ids), "new": self.split_new}
        extra: dict[str, Any] = {"split": split}
        if self.dist.active:
            extra["distributed"] = self.dist.describe(cfg.batch_size)
        return self.rec.finish(
            inputs=[paths(i) for i in data.ids],
            outputs=files,
            figures=figures,
            upstream=[self.upstream],
            device=self.device,
            command="train",
            extra=extra,
        )


def run(project: Project, cfg: TrainConfig, callbacks: cbs.Callbacks | None = None) -> dict[str, Any]:
    """The train stage: train (or resume, or extend) model ``cfg.model``, encode every stack, record the stage."""
    return Trainer(project, cfg, callbacks).learn()


# ------------------------------------------------------------------------------------------------- helpers
def _pick_device(cfg: TrainConfig) -> str:
    import torch

    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise UsageError("--device cuda: no CUDA device is available here (use --device auto or cpu)")
    dev = "cuda" if cfg.device == "cuda" or (cfg.device == "auto" and torch.cuda.is_available()) else "cpu"
    if dev == "cpu":  # under torchrun the processes of a node share its cores
        cores = (os.cpu_count() or 1) // distributed.local_world_size()
        threads = cfg.threads if cfg.threads > 0 else max(1, min(cores, 8))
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
        encoder=cfg.encoder,
    )


# ------------------------------------------------------------------------------------------------------ encode
def all_stacks(data: PairData) -> np.ndarray:
    """The global frame index of every stack of every trajectory, in the order of latents.npz's rows."""
    return np.concatenate([data.stack_index(i) for i in range(len(data.ids))])


def encode_all(model, data: PairData, device: str, batch: int = 512) -> dict[str, np.ndarray]:
    """Latent of every stack of every trajectory (CONTRACTS.md "Latents"), batched, without gradients."""
    import torch

    g_all = all_stacks(data)
    counts = data.lengths - data.lead  # stacks per trajectory
    traj = np.repeat(data.ids, counts)
    k = g_all - np.repeat(data.offsets, counts)
    z = np.empty((g_all.size, model.spec.latent_dim), dtype=np.float32)
    model.eval()
    with torch.no_grad():
        for s in range(0, g_all.size, batch):
            g = g_all[s : s + batch]
            z[s : s + g.size] = model.encode(torch.from_numpy(data.batch(g)).to(device)).cpu().numpy()
    model.train()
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
