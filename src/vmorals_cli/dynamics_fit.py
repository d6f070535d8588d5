"""The final fit of the latent dynamics alone on the trained encoder's latents (`train --dyn-refit E`).

The joint epochs fit LD to latents that move as the encoder learns; the graph stage iterates LD on the final latent
space only. This step freezes the encoder, encodes every stack once and fits LD for ``E`` more epochs on those fixed
latents of the training trajectories, with the joint objective's terms that involve LD alone: the dynamics term
(with ``--rollout m``, the mean over LD^1..LD^m), the denoising term (``--dyn-noise``) and the outcome term
(``--w-outcome``: LD^n(z_k), n the τ-steps to the trajectory's end, against the nearest last latent of a training
trajectory with the same outcome) and the hold term (``--w-hold``: LD^1..LD^J from each training trajectory's last
latent, moved by the denoising noise, against the nearest last latent of the same outcome, so that each outcome's set
of final latents is invariant under LD and attracts its neighbourhood). docs/training.md says why and what
it did. Pure functions on arrays: the Trainer builds the index arrays and stores the result in the checkpoint.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .dataset import PairData

__all__ = ["RefitData", "refit_data", "refit_dynamics", "refit_rate", "outcome_loss", "hold_loss", "REFIT_BATCH",
           "HOLD_BATCH", "REFIT_SCHEDULES", "REFIT_KEEPS", "starts_home"]

#: The refit's learning-rate schedules (the `train.refit_schedule` field; :func:`refit_rate`).
REFIT_SCHEDULES = ("constant", "cosine")
#: Which epoch's weights the refit keeps (`train --refit-keep`): the lowest mean total loss, or the most training
#: starts that LD carries to their own outcome's last latents (:func:`starts_home`), ties to the lower loss; each
#: with the words of the refit's settings (``kept``: a refit kept by another rule is redone).
REFIT_KEEPS = {"loss": "the epoch of the lowest total", "starts": "the epoch carrying the most training starts home"}
#: Rows per batch of the refit (latents only: much cheaper per row than the joint epochs' stacks).
REFIT_BATCH = 256
#: Last latents per batch that the hold term follows (each is followed about 10 times an epoch on the CartPole
#: preset's data: 140 batches, 800 last latents). 256 per batch doubled a refit epoch (a one-epoch micro-benchmark)
#: and, on the one model refit both ways (CartPole seed 4), gave no better graph (docs/training.md).
HOLD_BATCH = 64


@dataclass
class RefitData:
    """Latents of every stack; per training sample k the rows of z_k and z_{k+jτ} (j = 1..m), the number of
    τ-steps to its trajectory's end and its outcome; the rows and outcomes of the training trajectories' last
    stacks."""

    z: np.ndarray  # (N, d) float32
    rows: np.ndarray  # (P,) row of z_k
    targets: np.ndarray  # (P, m) rows of z_{k+τ} .. z_{k+mτ}
    steps: np.ndarray  # (P,) n: the whole τ-steps from k to its trajectory's last stack
    labels: np.ndarray  # (P,) the sample's trajectory's outcome (1 success)
    finals: np.ndarray  # (F,) rows of the last stacks of the training trajectories
    final_labels: np.ndarray  # (F,) their outcomes
    starts: np.ndarray | None = None  # (T,) per training trajectory its earliest sample (an index into rows)


def refit_data(data: PairData, z: np.ndarray, g_all: np.ndarray, train_g: np.ndarray, tau: int,
               rollout: int) -> RefitData:
    """Index arrays of the refit: ``z[i]`` is the latent of the stack ending at global frame ``g_all[i]``;
    ``train_g`` the training samples (pairs that reach ``rollout`` steps of τ)."""
    row_of = np.full(int(data.frame_traj.size), -1, dtype=np.int64)
    row_of[g_all] = np.arange(g_all.size)
    steps, _ = data.ends(train_g, tau)
    targets = np.stack([row_of[train_g + j * tau] for j in range(1, rollout + 1)], axis=1)
    last = np.unique(data.frame_last[train_g])  # the last frame of every training trajectory
    traj = data.frame_traj[train_g]
    by = np.lexsort((train_g, traj))  # by trajectory, then by frame
    ordered = traj[by]
    starts = by[np.r_[True, ordered[1:] != ordered[:-1]]]
    return RefitData(np.asarray(z, np.float32), row_of[train_g], targets, steps,
                     data.frame_label[train_g].astype(np.int64), row_of[last], data.frame_label[last].astype(np.int64),
                     starts)


def refit_dynamics(dynamics: Any, rd: RefitData, epochs: int, seed: int, lr: float, w_dynamics: float,
                   noise: float, w_outcome: float, device: str = "cpu",
                   batch: int = REFIT_BATCH, on_epoch: Callable[[dict[str, float]], None] | None = None,
                   clip: float | None = None, w_hold: float = 0.0, hold_steps: int = 12,
                   hold_batch: int = HOLD_BATCH, schedule: str = "constant",
                   keep: str = "loss") -> tuple[Any, list[dict[str, float]]]:
    """A copy of ``dynamics`` fitted for ``epochs`` epochs on the fixed latents (the original is not changed), and
    the per-epoch mean of each term (and ``total``). The weights returned are those after the epoch with the lowest
    mean total loss (the training objective: the gradient through a long rollout can spike an epoch, and the last
    one must not be such a spike), or with ``keep="starts"`` after the epoch whose LD carries the most training
    starts to their own outcome (:func:`starts_home`, each epoch's fraction in the history as ``starts_home``; ties
    to the lower total); the history marks it (``kept``) and has each epoch's largest gradient norm
    (``grad_norm_max``, before ``clip``: the gradient's norm is scaled down to ``clip`` where larger). With
    ``w_hold`` > 0 each batch adds the hold term (:func:`hold_loss`) on ``hold_batch`` last latents, drawn in turn
    from a seeded permutation. ``schedule="cosine"`` lowers the rate from ``lr`` to 0 along a cosine over the
    refit's steps (``"constant"`` keeps ``lr``). Seeded batches and noise (``seed``): the same inputs give the same
    weights."""
    import torch
    import torch.nn.functional as F

    from .model import rollout_to

    ld = copy.deepcopy(dynamics).to(device).train()
    opt = torch.optim.Adam(ld.parameters(), lr=lr)
    n_steps = epochs * -(-rd.rows.size // batch)
    refit_rate(lr, 0, n_steps, schedule)  # an unknown schedule: refused before any work
    if keep not in REFIT_KEEPS:
        raise ValueError(f"unknown refit keep rule {keep!r} ({' or '.join(REFIT_KEEPS)})")
    if keep == "starts" and rd.starts is None:
        raise ValueError("keep='starts' needs RefitData.starts (refit_data fills it)")
    step = 0
    z = torch.from_numpy(rd.z).to(device)
    finals = z[torch.from_numpy(rd.finals).to(device)]
    final_lab = torch.from_numpy(rd.final_labels).to(device)
    gen = torch.Generator(device="cpu").manual_seed(int(seed))
    if keep == "starts":  # the training starts, their steps and outcomes: the same every epoch
        start_sel = torch.from_numpy(rd.starts).to(device)
        start_z = z[torch.from_numpy(rd.rows).to(device)[start_sel]]
        start_steps = torch.from_numpy(rd.steps).to(device)[start_sel]
        start_lab = torch.from_numpy(rd.labels).to(device)[start_sel]
    history: list[dict[str, float]] = []
    best: tuple[tuple[float, float], dict[str, Any]] | None = None
    for epoch in range(1, epochs + 1):
        order = np.random.default_rng([int(seed), epoch]).permutation(rd.rows.size)
        sums = {"dynamics": 0.0, "denoise": 0.0, "outcome": 0.0, "hold": 0.0, "total": 0.0}
        fin_order = np.random.default_rng([int(seed), epoch, 1]).permutation(rd.finals.size)
        fin_at = 0
        grad_max = 0.0
        for s in range(0, order.size, batch):
            sel = order[s : s + batch]
            zk = z[torch.from_numpy(rd.rows[sel]).to(device)]
            tg = z[torch.from_numpy(rd.targets[sel]).to(device)]  # (B, m, d)
            roll, dyn = zk, zk.new_zeros(())
            for j in range(tg.shape[1]):
                roll = ld(roll)
                dyn = dyn + F.mse_loss(roll, tg[:, j])
            terms = {"dynamics": dyn / tg.shape[1]}
            if noise > 0:
                eps = torch.randn(zk.shape, generator=gen).to(device)
                terms["denoise"] = F.mse_loss(ld(zk + noise * eps), tg[:, 0])
            if w_outcome > 0:
                steps = torch.from_numpy(rd.steps[sel]).to(device)
                terms["outcome"] = outcome_loss(rollout_to(ld, zk, steps), torch.from_numpy(rd.labels[sel]).to(device),
                                                finals, final_lab)
            if w_hold > 0:
                pick = np.take(fin_order, np.arange(fin_at, fin_at + min(hold_batch, fin_order.size)), mode="wrap")
                fin_at += pick.size
                pick_t = torch.from_numpy(pick).to(device)
                f0 = finals[pick_t]
                if noise > 0:
                    f0 = f0 + noise * torch.randn(f0.shape, generator=gen).to(device)
                terms["hold"] = hold_loss(ld, f0, final_lab[pick_t], finals, final_lab, hold_steps)
            total = (w_dynamics * (terms["dynamics"] + terms.get("denoise", 0.0)) + w_outcome * terms.get("outcome", 0.0)
                     + w_hold * terms.get("hold", 0.0))
            opt.zero_grad(set_to_none=True)
            total.backward()
            grad_max = max(grad_max, float(torch.nn.utils.clip_grad_norm_(ld.parameters(), clip or float("inf"))))
            for group in opt.param_groups:
                group["lr"] = refit_rate(lr, step, n_steps, schedule)
            opt.step()
            step += 1
            for k, v in (*terms.items(), ("total", total)):
                sums[k] += float(v.detach()) * sel.size
        history.append({"epoch": epoch, **{k: v / order.size for k, v in sums.items()}, "grad_norm_max": grad_max,
                        "kept": 0})
        rank = (0.0, history[-1]["total"])
        if keep == "starts":
            history[-1]["starts_home"] = _home_fraction(ld, start_z, start_steps, start_lab, finals, final_lab)
            rank = (-history[-1]["starts_home"], history[-1]["total"])
        if best is None or rank < best[0]:
            best = (rank, copy.deepcopy(ld.state_dict()))
            for row in history:
                row["kept"] = int(row is history[-1])
        if on_epoch is not None:
            on_epoch(history[-1])
    if best is not None:
        ld.load_state_dict(best[1])
    return ld.eval(), history


def starts_home(ld: Any, rd: RefitData, device: str = "cpu") -> float:
    """The fraction of the training trajectories whose earliest sample LD carries, in its n τ-steps to the
    trajectory's end, nearer to a last latent of the trajectory's own outcome than to any of the other outcome: what
    the Morse graph's basins are asked to do for a start (the graph's attractors hold those last latents)."""
    import torch

    z = torch.from_numpy(rd.z).to(device)
    sel = torch.from_numpy(rd.starts).to(device)
    return _home_fraction(ld, z[torch.from_numpy(rd.rows).to(device)[sel]], torch.from_numpy(rd.steps).to(device)[sel],
                          torch.from_numpy(rd.labels).to(device)[sel], z[torch.from_numpy(rd.finals).to(device)],
                          torch.from_numpy(rd.final_labels).to(device))


def _home_fraction(ld: Any, z0: Any, steps: Any, labels: Any, finals: Any, final_labels: Any) -> float:
    """:func:`starts_home` on tensors: the fraction of rows whose LD^steps(z0) is nearest a final of its label."""
    import torch

    from .model import rollout_to

    was = ld.training
    ld.eval()
    with torch.no_grad():
        nearest = torch.cdist(rollout_to(ld, z0, steps), finals).argmin(dim=1)
        home = final_labels[nearest] == labels
    ld.train(was)
    return float(home.float().mean())


def refit_rate(lr: float, step: int, steps: int, schedule: str) -> float:
    """The learning rate of the refit's step ``step`` (0-based) of ``steps``: ``lr`` throughout (``"constant"``),
    or along half a cosine from ``lr`` at the first step towards 0 after the last (``"cosine"``; the last step is
    taken at about lr·(π/2·steps)², so the kept weights are not one full-rate step from a minimum)."""
    if schedule == "constant":
        return lr
    if schedule == "cosine":
        return lr * 0.5 * (1.0 + math.cos(math.pi * step / max(1, steps)))
    raise ValueError(f"unknown refit schedule {schedule!r} ({' or '.join(REFIT_SCHEDULES)})")


def outcome_loss(z_end: Any, labels: Any, finals: Any, final_labels: Any) -> Any:
    """The mean over rows of the squared distance (per latent dimension, as an MSE) from ``z_end[i]`` to the nearest
    of the ``finals`` whose outcome is ``labels[i]``: zero when LD carries each sample into the set of last latents
    of its outcome -- the attractor its basin must lead to -- whatever point of that set it reaches."""
    import torch

    d2 = torch.cdist(z_end, finals).square()
    d2 = torch.where(labels[:, None] == final_labels[None, :], d2, torch.full_like(d2, float("inf")))
    return d2.min(dim=1).values.mean() / z_end.shape[1]


def hold_loss(ld: Any, z0: Any, labels: Any, finals: Any, final_labels: Any, steps: int) -> Any:
    """The mean over j = 1..``steps`` of :func:`outcome_loss` of LD^j(``z0``): zero when LD keeps each of the
    points ``z0`` (last latents of an outcome, perhaps moved by noise) within the set of last latents of that outcome
    at every step. An attractor of the Morse graph is a set that F maps into itself; this term asks LD for that
    on each outcome's final latents, which the outcome term alone (LD^n for the n steps of the data) does not."""
    roll, total = z0, z0.new_zeros(())
    for _ in range(steps):
        roll = ld(roll)
        total = total + outcome_loss(roll, labels, finals, final_labels)
    return total / steps
