"""What the first stack's latent z0 keeps of the outcome and of the true state, beside what its masks hold.

    python benchmarks/latent_info.py PROJECT [--model vmorals-d3] [--k 5]

Prints, on the stored train -> validation split (nothing is trained):
  * the k-NN F1 on the raw masks of each trajectory's first stack (the h masks, flattened): how much of the outcome
    the model's input holds at all;
  * the k-NN F1 on the true state at the stack's last frame, on all components and on its first half only (the
    positions of the built-in envs, whose states are positions then velocities; standardised, angles as they are);
  * the k-NN F1 on z0 (the model's latents.npz), and each latent axis's standard deviation over the starts;
  * R^2 of each true state component from z0 (k-NN regression, train -> val): which components the latent keeps.
It reads the model's checkpoint config for h; docs/training.md ("Within-class pull") shows what it found.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))


def _knn_idx(x_train: np.ndarray, x: np.ndarray, k: int) -> np.ndarray:
    from scipy.spatial import cKDTree

    return np.asarray(cKDTree(np.asarray(x_train, np.float64)).query(np.asarray(x, np.float64), k=k)[1]).reshape(
        len(x), k)


def main() -> None:
    from vmorals_cli.artifacts import load_checkpoint
    from vmorals_cli.metrics import binary_metrics

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("project", type=Path)
    ap.add_argument("--model", default="vmorals")
    ap.add_argument("--k", type=int, default=5)
    a = ap.parse_args()
    proj, k = a.project, a.k
    split = json.loads((proj / "split.json").read_text())
    lab = {int(i): int(v) for i, v in split["labels"].items()}
    config = load_checkpoint(proj / "models" / a.model / "checkpoint.pt")["config"]
    h, stride = int(config["history"]), int(config.get("history_stride", 1))
    frames = np.arange(h) * stride  # the first stack's masks; it ends at frame lead
    lead = int(frames[-1])
    lat = np.load(proj / "models" / a.model / "latents.npz")
    row = {int(t): i for i, t in enumerate(lat["traj_index"])}
    tr, va = [int(i) for i in split["train"]], [int(i) for i in split["val"]]
    ytr, yva = np.array([lab[i] for i in tr]), np.array([lab[i] for i in va])

    def f1(x_train, x_val) -> float:
        return binary_metrics(yva, ytr[_knn_idx(x_train, x_val, k)].mean(1) >= 0.5)["f1"]

    def masks(ids):
        return np.stack([np.load(proj / "masks" / f"traj_{i:05d}.npz")["masks"][frames].reshape(-1) > 0 for i in ids])

    def states(ids):
        return np.stack([np.load(proj / "data" / f"traj_{i:05d}.npz")["states"][lead] for i in ids])

    s_tr, s_va = states(tr), states(va)
    mu, sd = s_tr.mean(0), s_tr.std(0) + 1e-12
    n_pos = s_tr.shape[1] // 2
    z_tr, z_va = lat["z0"][[row[i] for i in tr]], lat["z0"][[row[i] for i in va]]
    r2 = 1 - ((s_tr[_knn_idx(z_tr, z_va, k)].mean(1) - s_va) ** 2).mean(0) / s_va.var(0)
    print(f"{proj} model {a.model}: {len(tr)} train / {len(va)} val trajectories, first stack = masks {frames.tolist()}, k = {k}")
    print(f"  k-NN F1 on the first stack's raw masks: {f1(masks(tr).astype(np.float32), masks(va).astype(np.float32)):.3f}")
    print(f"  k-NN F1 on the true state at frame {lead}: all {f1((s_tr - mu) / sd, (s_va - mu) / sd):.3f}, "
          f"positions only {f1(((s_tr - mu) / sd)[:, :n_pos], ((s_va - mu) / sd)[:, :n_pos]):.3f}")
    print(f"  k-NN F1 on z0: {f1(z_tr, z_va):.3f}; z0 std per axis {np.round(lat['z0'].astype(np.float64).std(0), 3).tolist()}")
    print(f"  R^2 of each state component from z0: {np.round(r2, 3).tolist()}")


if __name__ == "__main__":
    main()
