"""The Python API's answer time against the bare encoder forward pass on the same input, side by side in one run.

On a trained project (default: demo-pendulum, made by `make demo`):
- one sequence, 1 torch thread: raw frames (the start's (h - 1)s + 1 RGB frames and their recorded segmentation) to
  the answer (`Predictor.predict`), against `model.encode` of the same stack of masks: p50 / p90 over ``--calls``;
- a batch of ``--batch`` sequences on ``--threads`` threads: `Predictor.predict_batch` from raw frames and from masks,
  against `model.encode` of the same stacks: sequences per second.
The two of each pair alternate ``--repeat`` times and the fastest of each is kept (other load on a shared machine
only slows a run down). Usage:
    python benchmarks/bench_predict.py [--project demo-pendulum] [--model vmorals] [--batch 10000] [--threads 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np


def _p(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values) * 1e3, q))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--project", default="demo-pendulum")
    ap.add_argument("--model", default="vmorals")
    ap.add_argument("--calls", type=int, default=300)
    ap.add_argument("--batch", type=int, default=10_000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    if not os.path.isdir(os.path.join(args.project, "models", args.model)):
        print(f"bench_predict: no trained model {args.model!r} in {args.project}: run `make demo` first (or pass "
              "--project DIR)", file=sys.stderr)
        return 2
    import torch

    from vmorals_cli import Predictor
    from vmorals_cli.data import load_trajectory

    torch.set_num_threads(1)
    pred = Predictor.load(args.project, args.model)
    ids = pred.project.trajectory_indices()
    trajs = [load_trajectory(pred.project.traj_path(i)) for i in ids[:50]]
    span = pred.span
    frames = np.stack([t.frames[:span] for t in trajs])
    seg = None if trajs[0].segmentation is None else np.stack([t.segmentation[:span] for t in trajs])
    masks = np.stack([pred.masks_of(f, None if seg is None else seg[i]) for i, f in enumerate(frames)])
    stacks = masks[:, ::pred.stride].astype(np.float32)[:, None]
    net = pred.net

    def bare_one(k: int) -> None:
        with torch.inference_mode():
            net.encode(torch.from_numpy(stacks[k % len(stacks)][None]))

    def api_one(k: int) -> None:
        j = k % len(frames)
        pred.predict(frames[j], None if seg is None else seg[j])

    print(f"model {args.model!r} of {args.project}: frames {pred.frame_shape[0]}x{pred.frame_shape[1]} px -> masks "
          f"{pred.size} px ({pred.mask_method}), stack of {pred.history} (stride {pred.stride}), d = {net.spec.latent_dim}")
    best = {"bare": [], "api": []}
    for _ in range(args.repeat):
        for name, fn in (("bare", bare_one), ("api", api_one)):
            fn(0)
            times = []
            for k in range(args.calls):
                t0 = time.perf_counter()
                fn(k)
                times.append(time.perf_counter() - t0)
            if not best[name] or _p(times, 50) < _p(best[name], 50):
                best[name] = times
    b50, a50 = _p(best["bare"], 50), _p(best["api"], 50)
    print(f"one sequence, 1 thread: raw frames -> answer p50 {a50:.2f} ms (p90 {_p(best['api'], 90):.2f}); bare "
          f"encoder p50 {b50:.2f} ms (p90 {_p(best['bare'], 90):.2f}); ratio {a50 / b50:.2f}")

    torch.set_num_threads(args.threads)
    reps = -(-args.batch // len(frames))
    big_frames = np.concatenate([frames] * reps)[: args.batch]
    big_seg = None if seg is None else np.concatenate([seg] * reps)[: args.batch]
    big_masks = np.concatenate([masks] * reps)[: args.batch]
    big_stacks = np.concatenate([stacks] * reps)[: args.batch]

    def bare_batch() -> None:
        with torch.inference_mode():
            for s in range(0, len(big_stacks), 512):
                net.encode(torch.from_numpy(big_stacks[s:s + 512]))

    runs = {"bare": bare_batch, "api_masks": lambda: pred.predict_batch(big_masks),
            "api_frames": lambda: pred.predict_batch(big_frames, big_seg)}
    fastest = {k: float("inf") for k in runs}
    for _ in range(args.repeat):
        for name, fn in runs.items():
            t0 = time.perf_counter()
            fn()
            fastest[name] = min(fastest[name], time.perf_counter() - t0)
    n = args.batch
    rate = {k: n / v for k, v in fastest.items()}
    print(f"batch of {n}, {args.threads} threads: from masks {rate['api_masks']:.0f} seq/s, from raw frames "
          f"{rate['api_frames']:.0f} seq/s; bare encoder {rate['bare']:.0f} seq/s; time ratios masks "
          f"{fastest['api_masks'] / fastest['bare']:.2f}, frames {fastest['api_frames'] / fastest['bare']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
