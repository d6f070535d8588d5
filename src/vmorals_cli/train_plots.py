"""The outputs of `vmorals train` that are for people: ``losses.csv``, ``loss_curve.png``, ``recon_preview.png``.

Rewritten after every train from the checkpoint's loss history (resume and extend included).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import numpy as np

from .dataset import PairData, spaced
from .fileio import atomic_write_bytes
from .model import LOSS_TERMS

__all__ = ["write_losses_csv", "plot_curve", "plot_preview", "save_figure"]


def write_losses_csv(path: Path, history: list[dict[str, Any]]) -> None:
    """losses.csv: a row per epoch and split (train, val) with every loss term, the seconds and the pairs/s."""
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


def save_figure(fig, path: Path) -> None:
    """A matplotlib figure as a PNG, written atomically."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    atomic_write_bytes(path, buf.getvalue())


def plot_curve(path: Path, history: list[dict[str, Any]], name: str) -> None:
    """loss_curve.png: every loss term per epoch, train and val."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    save_figure(fig, path)
    plt.close(fig)


def plot_preview(
    path: Path, model, data: PairData, g_pool: np.ndarray, *, tau: int, examples: int, name: str, device: str
) -> None:
    """recon_preview.png of model ``name`` on ``examples`` samples of ``g_pool`` (evenly spaced), pairs τ = ``tau``.
    Rows: the examples. Images: x_k | D(E(x_k)) | x_{k+τ} | D(LD(E(x_k))), each h frames.
    States: per example the true, reconstructed and predicted (de-normalised) state components."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    g = spaced(g_pool, max(1, examples))
    model.eval()
    with torch.no_grad():
        x = torch.from_numpy(data.batch(g)).to(device)
        z = model.encode(x)
        rec = model.decode(z).cpu().numpy()
        pred = model.decode(model.dynamics(z)).cpu().numpy()
    model.train()
    nxt = data.batch(g + tau)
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
        fig.suptitle(f"model {name}: validation stacks (traj {', '.join(map(str, data.frame_traj[g]))})", fontsize=8)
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
        fig.suptitle(f"model {name}: validation states", fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
