"""Training throughput of `vmorals train` beside the bare model step, measured side by side in one run.

* bare step: forward, backward and Adam step of the same model on one batch of pairs already in memory (as torch
  tensors), repeated;
* train: the pairs/s of one epoch of ``vmorals_cli.train.run`` (batch sampling, stack gathering from the uint8
  masks, the same step, the running losses), as recorded in its loss history.

Usage: ``python benchmarks/bench_train.py [--size 32] [--history 3] [--threads 1 2] [--project DIR]``; without
``--project`` it writes a synthetic project (moving discs, 51 frames per trajectory) in a temporary folder.
The target: train >= 90% of the bare step (the data pipeline must not be the bottleneck).

Then the convolution path: the bare step as the model runs it (each Conv3d / ConvTranspose3d, which never moves
along time, as a 2D convolution of its own weights: model._conv2d_of) against torch's 3D layers called as they
are, the same weights, alternated over ``--rounds`` rounds on one thread; the medians and their ratio.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from vmorals_cli.data import save_masks
from vmorals_cli.model import ModelSpec, build_model, pair_losses
from vmorals_cli.project import Project
from vmorals_cli.train import TrainConfig, run


def synthetic_project(root: Path, n: int, size: int, frames: int = 51) -> Project:
    rng = np.random.default_rng(0)
    proj = Project(root).ensure()
    yy, xx = np.mgrid[0:size, 0:size]
    for i in range(n):
        label = int(rng.random() < 0.3)
        x0, y0 = rng.uniform(0.3, 0.7, size=2) * size
        v = (1 if label else -1) * size / (3 * frames)
        t = np.arange(frames)[:, None, None]
        masks = ((xx - x0 - v * t) ** 2 + (yy - y0) ** 2 < (size / 6) ** 2).astype(np.uint8)
        save_masks(proj.mask_path(i), masks, label)
    proj.start("mask").finish(outputs=[proj.mask_path(i) for i in range(n)])
    return proj


def with_3d_layers(model) -> None:
    """Make ``model``'s conv encoder and decoder call torch's 3D layers as they are (the path before the 2D one)."""
    enc, dec = model.encoder, model.decoder
    enc.forward = lambda x: torch.tanh(enc.head(enc.conv(x)))
    dec.forward = lambda z: dec.deconv(dec.head(z).view(z.shape[0], *dec.in_shape))


def bare_step(cfg: TrainConfig, size: int, steps: int, conv3d: bool = False) -> float:
    torch.manual_seed(0)
    spec = ModelSpec(observations="image", latent_dim=cfg.latent_dim, history=cfg.history, size=size, state_dim=0,
                     width=cfg.width, hidden=cfg.hidden, dyn_layers=cfg.dyn_layers, encoder="conv3d")
    model = build_model(spec)
    if conv3d:
        with_3d_layers(model)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    b = cfg.batch_size
    x = (torch.rand(b, 1, cfg.history, size, size) > 0.85).float()
    xn = (torch.rand(b, 1, cfg.history, size, size) > 0.85).float()
    y = torch.arange(b) % 2
    for i in range(steps + 3):
        if i == 3:
            t0 = time.perf_counter()
        loss = pair_losses(model, x, xn, y, cfg.weights, cfg.margin)["total"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return steps * b / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=32)
    ap.add_argument("--history", type=int, default=3)
    ap.add_argument("--trajectories", type=int, default=120)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--project", type=Path, default=None, help="an existing project with masks (copied nowhere)")
    ap.add_argument("--rounds", type=int, default=5, help="alternated rounds of the convolution-path comparison")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        proj = Project(args.project) if args.project else synthetic_project(Path(tmp) / "p", args.trajectories, args.size)
        print(f"{'threads':>7} {'bare pairs/s':>13} {'train pairs/s':>14} {'ratio':>6}")
        for threads in args.threads:
            cfg = TrainConfig(epochs=1, history=args.history, threads=threads, fresh=True, model=f"bench{threads}")
            torch.set_num_threads(threads)
            bare = bare_step(cfg, args.size, steps=40)
            rec = run(proj, cfg)
            train = float(rec["figures"]["pairs_per_s"])
            print(f"{threads:>7} {bare:>13.0f} {train:>14.0f} {train / bare:>6.2f}", flush=True)
        print(f"(size {args.size}, h {args.history}, batch {cfg.batch_size}, width {cfg.width}, hidden {cfg.hidden})")
    torch.set_num_threads(1)
    cfg = TrainConfig(history=args.history)
    runs: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(args.rounds):
        for conv3d in (True, False):
            runs[conv3d].append(bare_step(cfg, args.size, steps=20, conv3d=conv3d))
    two, three = float(np.median(runs[False])), float(np.median(runs[True]))
    print(f"conv path, 1 thread, median of {args.rounds} alternated rounds: 2D of the 3D weights {two:.0f} pairs/s, "
          f"torch's 3D layers {three:.0f} pairs/s, ratio {two / three:.2f}")


if __name__ == "__main__":
    main()
