"""collect with the Ray backend on 2 local CPUs vs ``--workers 2``, in one run, on the same trajectories.

    MUJOCO_GL=egl python benchmarks/bench_ray.py [--env pendulum] [-n 200] [--size 64] [--workers 2] [--rounds 1]
        [--costs]

Target: Ray >= 0.9 of ``--workers 2``. Two figures each: frames/s of the collect record (from the first rollout on:
worker start-up included, the start of the local Ray not) and the wall time of the whole ``collect.run`` (the start
of a local Ray, a few seconds, included). Both collects make the same files (checked: their hashes). It also prints
the per-trajectory cost (worker-seconds per trajectory) that docs/scale.md scales to a cluster.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from vmorals_cli import registry  # noqa: E402
from vmorals_cli.collect import CollectConfig, run  # noqa: E402
from vmorals_cli.fileio import file_hash  # noqa: E402
from vmorals_cli.project import Project  # noqa: E402


def collect(backend: str, args: argparse.Namespace) -> tuple[dict, float, dict[str, str]]:
    """(the record, the wall time of collect.run, the trajectory files' hashes)."""
    root = tempfile.mkdtemp(prefix=f"bench-ray-{backend}-")
    try:
        cfg = CollectConfig(env=args.env, n=args.n, size=args.size, workers=args.workers, backend=backend)
        t0 = time.perf_counter()
        rec = run(Project(root), cfg)
        wall = time.perf_counter() - t0
        files = {p.name: file_hash(p) for p in sorted(Project(root).data_dir.glob("traj_*.npz"))}
        return rec, wall, files
    finally:
        shutil.rmtree(root, ignore_errors=True)


def costs(envs: list[str], size: int, k: int = 8, pending: int = 3200) -> None:
    """The per-trajectory costs docs/scale.md scales to 100 nodes, each measured alone in this process: a worker's
    (rollout, render, compress: ``collect._collect_one`` as a Ray actor runs it), the driver's (write the file
    atomically, fsync included), and the driver's ``ray.wait`` over ``pending`` results in flight (100 nodes x 16
    actors x 2)."""
    import dataclasses

    from vmorals_cli import collect as C
    from vmorals_cli.fileio import atomic_write_bytes

    print(f"per-trajectory costs at {size}px ({k} trajectories each, one process, after one to warm up):")
    for env in envs:
        cfg = CollectConfig(env=env, n=k + 1, size=size).resolved()
        C._worker_init(dataclasses.asdict(cfg), "", False)
        try:
            C._collect_one(0)
            t0 = time.perf_counter()
            out = [C._collect_one(i) for i in range(1, k + 1)]
            worker = (time.perf_counter() - t0) / k
        finally:
            C._worker_close()
        folder = tempfile.mkdtemp(prefix="bench-ray-write-")
        try:
            t0 = time.perf_counter()
            for i, *_, data in out:
                atomic_write_bytes(os.path.join(folder, f"traj_{i:05d}.npz"), data)
            driver = (time.perf_counter() - t0) / k
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        print(f"  {env:9s}: worker {worker * 1000:7.1f} ms ({cfg.steps + 1} frames), driver write {driver * 1000:5.2f} "
              f"ms, file {len(out[-1][-1]) / 1024:6.1f} KiB")
    import logging

    import ray

    started = not ray.is_initialized()
    if started:
        ray.init(address="local", num_cpus=1, include_dashboard=False, log_to_driver=False,
                 logging_level=logging.WARNING)
    try:
        refs = [ray.put(i) for i in range(pending)]
        ray.wait(refs, num_returns=1)
        t0 = time.perf_counter()
        for _ in range(20):
            ray.wait(refs, num_returns=1)
        print(f"  ray.wait over {pending} results in flight: {(time.perf_counter() - t0) / 20 * 1000:.2f} ms a call")
    finally:
        if started:
            ray.shutdown()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="pendulum")
    ap.add_argument("-n", type=int, default=200)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=1, help="local then ray, this many times")
    ap.add_argument("--costs", action="store_true", help="also measure the per-trajectory costs of docs/scale.md "
                    "(pendulum, cartpole, acrobot)")
    args = ap.parse_args()
    if args.costs:
        costs(["pendulum", "cartpole", "acrobot"], args.size)
    steps = registry.load(registry.ENV_GROUP, args.env).default_steps
    print(f"env {args.env}, {args.n} trajectories x {steps + 1} frames at {args.size}px, {args.workers} workers, "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} before")
    rates, walls = [], []
    for r in range(args.rounds):  # local then ray, alternately: the machine's load drifts
        local, local_wall, local_files = collect("local", args)
        ray, ray_wall, ray_files = collect("ray", args)
        rate_l, rate_r = local["figures"]["frames_per_s"], ray["figures"]["frames_per_s"]
        rates.append(rate_r / rate_l)
        walls.append(local_wall / ray_wall)
        print(f"round {r + 1}: same files: {ray_files == local_files} ({len(ray_files)} trajectories)")
        print(f"  --workers {args.workers} (local) : {rate_l:8.1f} frames/s, {local_wall:6.1f} s in all")
        print(f"  --backend ray       : {rate_r:8.1f} frames/s, {ray_wall:6.1f} s in all (a local Ray started for it)")
        print(f"  ray / local         : {rates[-1]:.2f} in frames/s, {walls[-1]:.2f} in wall time  (target >= 0.9)")
    if args.rounds > 1:
        print(f"median ray / local    : {sorted(rates)[len(rates) // 2]:.2f} in frames/s, "
              f"{sorted(walls)[len(walls) // 2]:.2f} in wall time  (target >= 0.9); load average "
              f"{os.getloadavg()[0]:.1f} after")
    print(f"per trajectory (last ray run): {args.workers * ray['timings_s']['rollout'] / args.n:.3f} worker-s "
          f"({args.workers} workers x rollout time / n, actor start-up included)")


if __name__ == "__main__":
    main()
