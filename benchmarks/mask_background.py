"""The masks a real camera can have (colour, background) against the exact segmentation, clean and under a shift.

    MUJOCO_GL=egl python benchmarks/mask_background.py [--envs pendulum,cartpole,acrobot-balance] [-n 6]
        [--shifts clean,large] [--methods colour,median,mog2,knn]

Per env, at its preset's collect settings (controller, steps, collect size 64, seed 0; `acrobot-balance` is the
`acrobot` preset's env) and mask size (32): collect -n trajectories per shift into temporary projects (`clean`: no
--appearance; `large`: `--appearance "{background = \\"texture\\"}"`, the photo-like noise backdrop, one draw per
trajectory; `all`: the large size of every kind), then mask them with `mask --method colour` (threshold 40 from the
border colour) and `mask --method background` with each --bg-model (median: the per-pixel median over the trajectory
and threshold 40; mog2, knn: OpenCV's subtractors), and print the mean IoU of each against the recorded segmentation
masks over all frames (and the lowest per-trajectory mean), and each method's frames/s (mask_frames on the loaded
frames, one process; the first call of each method is not timed).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import tempfile
import time
import tomllib
from importlib import resources
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from vmorals_cli.collect import CollectConfig, run
from vmorals_cli.data import load_trajectory
from vmorals_cli.envs.appearance import KINDS
from vmorals_cli.masking import MaskConfig, mask_frames, mask_segmentation
from vmorals_cli.project import Project

from mask_iou import iou  # benchmarks/ is on the path when this script runs

SHIFTS = {"clean": None, "large": '{background = "texture"}',
          "all": "{" + ", ".join(f'{k} = "large"' for k in KINDS) + "}"}
PRESET_OF = {"acrobot-balance": "acrobot"}


def preset(env: str) -> dict:
    name = PRESET_OF.get(env, env)
    return tomllib.loads(resources.files("vmorals_cli.presets").joinpath(f"{name}.toml").read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", default="pendulum,cartpole,acrobot-balance")
    ap.add_argument("-n", type=int, default=6, help="trajectories per env and shift")
    ap.add_argument("--shifts", default="clean,large", help=f"of {', '.join(SHIFTS)}")
    ap.add_argument("--methods", default="colour,plate,median,mog2,knn")
    a = ap.parse_args()
    methods = a.methods.split(",")
    print(f"# {platform.node()}, {os.cpu_count()} cpus, {platform.processor() or platform.machine()}, "
          f"MUJOCO_GL={os.environ['MUJOCO_GL']}, n = {a.n}")
    print(f"{'env':16s} {'shift':6s} {'frames':>6s} " + " ".join(f"{m + ' IoU':>11s} {'min':>5s} {'fps':>6s}"
                                                                  for m in methods))
    with tempfile.TemporaryDirectory() as tmp:
        for env in a.envs.split(","):
            p = preset(env)
            c, m = p.get("collect", {}), p.get("mask", {})
            for shift in a.shifts.split(","):
                root = Path(tmp) / f"{env}-{shift}"
                cfg = CollectConfig(env=env, controller=c.get("controller"), n=a.n, steps=c.get("steps"),
                                    size=int(c.get("size", 64)), seed=int(c.get("seed", 0)), appearance=SHIFTS[shift])
                run(Project(root), cfg)
                trajs = [load_trajectory(Project(root).traj_path(i)) for i in range(a.n)]
                base = MaskConfig(size=int(m.get("size", 32)))
                frames = sum(len(t.frames) for t in trajs)
                cells = []
                for meth in methods:
                    mcfg = (dataclasses.replace(base, method="colour") if meth == "colour"
                            else dataclasses.replace(base, method="background", bg_model=meth))
                    mask_frames(trajs[0].frames, mcfg, plate=trajs[0].plate)  # warm-up (imports, OpenCV's first calls)
                    per, elapsed = [], 0.0
                    for t in trajs:
                        t0 = time.perf_counter()
                        got, _ = mask_frames(t.frames, mcfg, plate=t.plate)
                        elapsed += time.perf_counter() - t0
                        exact, _ = mask_segmentation(t.segmentation, t.frames, base)
                        per.append(iou(got.astype(bool), exact.astype(bool)))
                    means = [float(x.mean()) for x in per]
                    cells.append(f"{float(np.concatenate(per).mean()):11.3f} {min(means):5.3f} {frames / elapsed:6.0f}")
                print(f"{env:16s} {shift:6s} {frames:6d} " + " ".join(cells), flush=True)


if __name__ == "__main__":
    main()
