"""stable-baselines3 policies: collect through ``sb3:`` beside the bare loop, and ``policy train`` beside bare SB3
``learn``, in one run (printed figures, not a test).

    MUJOCO_GL=egl python benchmarks/bench_policy.py [--env pendulum] [--algo sac] [-n 40] [--size 64]
        [--timesteps 2000] [--threads 1]

1. Collect: ``collect --controller sb3:POLICY --no-segmentation`` (1 worker) frames/s vs a bare loop of
   ``env.step`` + ``env.render``
   + ``model.predict(obs, deterministic=True)`` over the same number of frames (target ratio >= 0.8). The collect
   figure includes everything collect does (building the controller from the zip, the frames, compressing and writing
   each trajectory file).
2. Training: ``policy train`` steps/s (its learn time: the progress callback and the checkpoints included) vs bare
   SB3 ``learn`` of the same algorithm and settings (``policy_train.build_model``) on the same env (the shaped reward,
   the same episode length), same torch threads, run before and after ours (the mean of the two; the machine's
   load drifts) (target ratio >= 0.9).
The policy is whatever the training made (its speed does not depend on its weights).
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import torch

from vmorals_cli import policy_train
from vmorals_cli.collect import CollectConfig, make_env, run as collect_run, trajectory_seed
from vmorals_cli.project import Project


def bare_collect(cfg: policy_train.PolicyTrainConfig, model_zip: str, n: int, steps: int, size: int) -> float:
    """Frames/s of env.step + render + SB3's own model.predict (deterministic), no files."""
    import stable_baselines3

    from vmorals_cli.controllers.sb3 import ALGOS

    model = getattr(stable_baselines3, ALGOS[cfg.algo]).load(model_zip, device="cpu")  # our own file: trusted here
    env = make_env(cfg.env, size)
    frames = np.empty((steps + 1, size, size, 3), np.uint8)
    t0 = time.perf_counter()
    for i in range(n):
        obs, _ = env.reset(seed=trajectory_seed(0, i))
        for t in range(steps + 1):
            frames[t] = env.render()
            if t == steps:
                break
            action, _ = model.predict(obs.astype(np.float32), deterministic=True)
            obs, *_ = env.step(action)
    dt = time.perf_counter() - t0
    env.close()
    return n * (steps + 1) / dt


def bare_learn(cfg: policy_train.PolicyTrainConfig) -> float:
    """Steps/s of SB3's learn with the same algorithm, settings and env as policy train, no callback."""
    env = policy_train.make_train_env(cfg)
    venv = policy_train._vec_env(cfg, env)
    model = policy_train.build_model(cfg, venv)
    t0 = time.perf_counter()
    model.learn(cfg.timesteps)
    dt = time.perf_counter() - t0
    venv.close()
    return cfg.timesteps / dt


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="pendulum")
    ap.add_argument("--algo", default="sac")
    ap.add_argument("-n", type=int, default=40)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--timesteps", type=int, default=2000)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    root = tempfile.mkdtemp(prefix="bench-policy-")
    try:
        project = Project(root)
        cfg = policy_train.PolicyTrainConfig(env=args.env, algo=args.algo, timesteps=args.timesteps, eval_episodes=0,
                                             threads=args.threads)
        before = bare_learn(cfg.resolved())
        rec = policy_train.run(project, cfg)
        ours_train = rec["figures"]["steps_per_s"]
        after = bare_learn(cfg.resolved())  # before and after ours: the machine's load drifts
        bare_train = (before + after) / 2
        model_zip = str(project.path("policy", rec["params"]["name"]))
        steps = int(rec["params"]["steps"])
        bare = bare_collect(cfg.resolved(), model_zip, args.n, steps, args.size)
        # no segmentation masks: the bare loop renders the RGB frame only (collect's default also renders MuJoCo's
        # segmentation of every frame, 1.5-2x the render cost: docs/environments.md)
        crec = collect_run(project, CollectConfig(env=args.env, controller=f"sb3:{model_zip}", n=args.n, steps=steps,
                                                  size=args.size, segmentation=False))
        ours = crec["figures"]["frames_per_s"]
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print(f"env {args.env}, algo {args.algo}, torch threads {args.threads}")
    print(f"collect sb3: {ours:.1f} frames/s (1 worker, -n {args.n}, {steps} steps, {args.size} px, no "
          f"segmentation); bare step + "
          f"render + predict {bare:.1f} frames/s; ratio {ours / bare:.2f} (target >= 0.8)")
    print(f"policy train {ours_train:.1f} steps/s; bare SB3 learn {bare_train:.1f} steps/s (mean of {before:.1f} "
          f"before and {after:.1f} after; {args.timesteps} timesteps); ratio {ours_train / bare_train:.2f} "
          "(target >= 0.9)")


if __name__ == "__main__":
    main()
