"""`vmorals train` under torchrun on the CPU: 2 DistributedDataParallel processes (gloo) against 1, same data,
same settings, same global batch, one thread per process; and, as a control on the same cores, 1 process with 2
threads (intra-op parallelism instead of data parallelism; its sums are in another order too).

Both are run as commands (``python -m vmorals_cli train`` and ``torchrun --standalone --nproc-per-node 2 -m
vmorals_cli train``) on one synthetic project (bench_train's moving discs) as two models; the figures are the
trained pairs/s of the last epoch (the train record's ``pairs_per_s``: the first epoch is left out), the time per
global batch, the final losses of both (they must agree: the same objective) and the gradient all-reduced per step.

Usage: ``python benchmarks/bench_ddp.py [--trajectories 120] [--size 32] [--batch-size 64] [--epochs 2]``.
Needs 2 free cores to mean anything: on a shared machine the ratio is noisy (say so with the figures).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

from bench_train import synthetic_project

SRC = Path(__file__).resolve().parents[1] / "src"


def train(project: Path, model: str, nproc: int, args: argparse.Namespace, threads: int = 1) -> dict:
    """Run one train (1 process, or ``nproc`` under torchrun; ``threads`` each) and return its record."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]),
           "OMP_NUM_THREADS": str(threads)}
    launcher = [sys.executable, "-m", "vmorals_cli"]
    if nproc > 1:
        launcher[1:1] = ["-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={nproc}"]
    cmd = [*launcher, "-p", str(project), "train", "--model", model, "--epochs", str(args.epochs), "--threads",
           str(threads), "--batch-size", str(args.batch_size), "--history", str(args.history), "--fresh"]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if res.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{res.stderr[-2000:]}")
    return json.loads((project / "manifest.json").read_text())["stages"][f"train:{model}"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectories", type=int, default=120)
    ap.add_argument("--size", type=int, default=32)
    ap.add_argument("--history", type=int, default=3)
    ap.add_argument("--batch-size", type=int, default=64, help="the global batch (each of 2 processes takes half)")
    ap.add_argument("--epochs", type=int, default=2)
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "p"
        synthetic_project(root, args.trajectories, args.size)
        runs = {"1 x 1 thread": (1, 1), "2 x 1 thread": (2, 1), "1 x 2 threads": (1, 2)}
        recs = {name: train(root, f"ddp{n}t{t}", n, args, t) for name, (n, t) in runs.items()}
        ck = torch.load(root / "models" / "ddp1t1" / "checkpoint.pt", weights_only=False)
        n_params = sum(v.numel() for v in ck["state"]["model"].values())

    print(f"{'processes':>13} {'pairs/s':>9} {'ms/batch':>9} {'batch/process':>13} {'train_total':>12} "
          f"{'val_total':>10}")
    for name, rec in recs.items():
        fig = rec["figures"]
        rate = float(fig["pairs_per_s"])
        print(f"{name:>13} {rate:>9.0f} {1000 * args.batch_size / rate:>9.1f} {args.batch_size // runs[name][0]:>13} "
              f"{fig['train_total']:>12.6f} {fig['val_total']:>10.6f}")
    rate = {name: float(rec["figures"]["pairs_per_s"]) for name, rec in recs.items()}
    print(f"ratio 2 / 1 processes: {rate['2 x 1 thread'] / rate['1 x 1 thread']:.2f}, 1 process 2 / 1 threads: "
          f"{rate['1 x 2 threads'] / rate['1 x 1 thread']:.2f}  (global batch {args.batch_size}; "
          f"{args.trajectories} trajectories of 51 frames at {args.size} px, h {args.history}; last of {args.epochs} "
          f"epochs; {os.cpu_count()} cores)")
    print(f"gradient all-reduced per step: {n_params:,} parameters = {4 * n_params / 1e6:.2f} MB (float32)")


if __name__ == "__main__":
    main()
