"""Collect throughput (frames/s) with 1 and 2 workers beside a bare MuJoCo step+render loop, in one run.

    MUJOCO_GL=egl python benchmarks/bench_collect.py [--env pendulum] [-n 200] [--size 64]

Targets: 1 worker >= 80% of the bare loop; 2 workers >= 1.6x 1 worker (on 2 cores). The collect figures include
everything collect does per trajectory (controller, render, compressing and writing the file) and its start-up
(env, renderer and LQR set-up; worker processes for 2 workers), amortised over -n trajectories: measured here,
1 worker was at 74% of the bare loop with -n 60 and at 83% with -n 200.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np

from vmorals_cli import registry
from vmorals_cli.collect import CollectConfig, run
from vmorals_cli.project import Project


def bare_loop(env_name: str, frames: int, size: int) -> float:
    """Frames/s of mj_step (n_substeps) + render with a zero action: the floor any collect pays."""
    env = registry.load(registry.ENV_GROUP, env_name)(render_mode="rgb_array", size=size)
    env.reset(seed=0)
    out = np.empty((frames, size, size, 3), np.uint8)
    env.render()
    t0 = time.perf_counter()
    for t in range(frames):
        mujoco.mj_step(env.model, env.data, nstep=env.n_substeps)
        out[t] = env.render()
    dt = time.perf_counter() - t0
    env.close()
    return frames / dt


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="pendulum")
    ap.add_argument("-n", type=int, default=200)
    ap.add_argument("--size", type=int, default=64)
    args = ap.parse_args()
    cls = registry.load(registry.ENV_GROUP, args.env)
    frames = args.n * (cls.default_steps + 1)
    bare = bare_loop(args.env, frames, args.size)
    rates = {}
    for workers in (1, 2):
        root = tempfile.mkdtemp(prefix="bench-collect-")
        try:
            rec = run(Project(root), CollectConfig(env=args.env, n=args.n, size=args.size, workers=workers))
            rates[workers] = rec["figures"]["frames_per_s"]
        finally:
            shutil.rmtree(root, ignore_errors=True)
    print(f"env {args.env}, {args.n} trajectories x {cls.default_steps + 1} frames at {args.size}px, {os.cpu_count()} CPUs")
    print(f"bare step+render loop : {bare:8.1f} frames/s")
    print(f"collect, 1 worker     : {rates[1]:8.1f} frames/s  ({rates[1] / bare:.0%} of bare; target >= 80%)")
    print(f"collect, 2 workers    : {rates[2]:8.1f} frames/s  ({rates[2] / rates[1]:.2f}x 1 worker; target >= 1.6x)")


if __name__ == "__main__":
    main()
