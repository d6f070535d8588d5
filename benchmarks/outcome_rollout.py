"""Does the learned latent dynamics carry each start to its outcome? (a trained model, no graph)

For a trained model of a project, on its validation trajectories:
- the F1 of a k-NN (k=5) and a logistic regression on the initial latent z0 (what the latent allows),
- the *LD-rollout F1*: LD iterated from z0 for the trajectory's own number of τ-steps (and 2x, 4x that), the end
  point classified by a k-NN on the training trajectories' final latents (the outcome LD's flow gives a start; the
  Morse graph's basins cannot be better than the flow they are computed from),
- how far the rollout ends from the trajectory's own final latent (median, per outcome), and LD's error along the
  data after j = 1, 4, 12, 24 steps,
- whether each outcome's final latents stay where they are under LD: how far LD^J (J = 200) carries every training
  trajectory's final latent (median, per outcome). A final set that LD carries away (a distance of the order of the
  latent's extent) cannot be an attractor of the Morse graph. (Some failed CartPole trajectories end near the
  success end, so "the nearest final latent of the outcome" would not show it.)
The model's LD is the one the graph stage loads (the refit one after `train --dyn-refit`). docs/training.md ("LD
refit") has what this measured.

    python benchmarks/outcome_rollout.py PROJECT [--model vmorals-d3]
"""

from __future__ import annotations

import argparse
import platform
from pathlib import Path

import numpy as np
import torch

from vmorals_cli import artifacts, metrics
from vmorals_cli.project import Project


HOLD_J = 200  # LD steps from the final latents for the invariance check


def _f1(y: np.ndarray, pred: np.ndarray) -> float:
    return float(metrics.binary_metrics(y, pred)["f1"])


def _iterate(ld, z0: np.ndarray, steps: int) -> np.ndarray:
    """(steps + 1, N, d): z0 and LD^1 .. LD^steps of it."""
    out = [z0.astype(np.float32)]
    with torch.no_grad():
        z = torch.from_numpy(out[0])
        for _ in range(steps):
            z = ld(z)
            out.append(z.numpy().copy())
    return np.stack(out)


def _data_errors(ld, lat: dict[str, np.ndarray], ids: np.ndarray, tau: int, horizons: tuple[int, ...]) -> dict[int, np.ndarray]:
    """LD^j(z_k) against z_{k+jτ} over the latents of the trajectories ``ids``: the errors for each j."""
    z, traj, k = lat["z"], lat["traj"], lat["k"]
    out = {}
    for j in horizons:
        src, dst = [], []
        for i in ids:
            rows = np.where(traj == i)[0]
            pos = {int(kk): r for kk, r in zip(k[rows], rows)}
            for kk, r in pos.items():
                if kk + j * tau in pos:
                    src.append(r)
                    dst.append(pos[kk + j * tau])
        if not src:
            continue
        with torch.no_grad():
            w = torch.from_numpy(z[src].astype(np.float32))
            for _ in range(j):
                w = ld(w)
        out[j] = np.linalg.norm(w.numpy() - z[dst], axis=1)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("project")
    ap.add_argument("--model", default="vmorals")
    ap.add_argument("--error-trajectories", type=int, default=80, help="validation trajectories for the j-step errors")
    a = ap.parse_args()
    proj = Project(Path(a.project))
    lat, split = artifacts.load_latents(proj, a.model, "outcome_rollout")
    net, meta = artifacts.load_model(proj, a.model)
    ld = net.dynamics.eval()
    tau = int(meta["config"].get("tau", 1))
    refit = bool((meta.get("config") or {}).get("dyn_refit"))
    ids, y = lat["traj_index"], lat["traj_label"].astype(np.int64)
    tr = np.isin(ids, np.asarray(split["train"])); va = np.isin(ids, np.asarray(split["val"]))
    z0, zT = lat["z0"].astype(np.float64), lat["zT"].astype(np.float64)
    kmax = np.array([lat["k"][lat["traj"] == i].max() - lat["k"][lat["traj"] == i].min() for i in ids])
    n = (kmax // tau).astype(np.int64)
    print(f"{proj} model {a.model} (LD {'refit' if refit else 'joint'}), tau {tau}, {int(va.sum())} validation "
          f"trajectories, median {int(np.median(n))} steps z0 -> zT; {platform.node()}")
    print(f"  k-NN on z0 F1 {_f1(y[va], metrics.knn_baseline(z0[tr], y[tr], z0[va])):.3f}   logistic on z0 F1 "
          f"{_f1(y[va], metrics.logistic_baseline(z0[tr], y[tr], z0[va])):.3f}")
    path = _iterate(ld, z0, int(n.max()) * 4)
    for mult in (1, 2, 4):
        end = path[np.minimum(n * mult, len(path) - 1), np.arange(ids.size)].astype(np.float64)
        f1 = _f1(y[va], metrics.knn_baseline(zT[tr], y[tr], end[va]))
        line = f"  LD-rollout F1 after {mult}x the trajectory's steps: {f1:.3f}"
        if mult == 1:
            err = np.linalg.norm(end - zT, axis=1)
            line += (f"   |LD^n(z0) - zT| median {np.median(err[va]):.3f} (successes {np.median(err[va & (y == 1)]):.3f}, "
                     f"failures {np.median(err[va & (y == 0)]):.3f})")
        print(line)
    moved = np.linalg.norm(_iterate(ld, zT[tr], HOLD_J)[-1] - zT[tr], axis=1)
    held = [f"{name} {np.median(moved[y[tr] == lab]):.3f}" for lab, name in ((1, "successes"), (0, "failures"))
            if np.any(y[tr] == lab)]
    print(f"  |LD^{HOLD_J}(zT) - zT| over the training trajectories, median: " + ", ".join(held))
    errs = _data_errors(ld, lat, np.asarray(split["val"])[: a.error_trajectories], tau, (1, 4, 12, 24))
    print("  LD^j error along the data: " + "   ".join(
        f"j={j} median {np.median(e):.4f} p90 {np.quantile(e, 0.9):.4f}" for j, e in errs.items()))


if __name__ == "__main__":
    main()
