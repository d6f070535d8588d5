"""Segmentation masks vs colour masks on the built-in envs, and what recording them costs collect.

    MUJOCO_GL=egl python benchmarks/mask_iou.py [--envs pendulum,cartpole,acrobot] [-n 6] [--repeats 2]

Per env, at its preset's collect settings (controller, steps, collect size 64, seed 0) and mask size (32): collect
-n trajectories twice into temporary projects, with and without `--segmentation` (the frames must be the same
bytes), then mask them both ways: `mask --method colour` (today's default: threshold 40 from the border colour, 2x2
open/close, INTER_AREA resize) and `mask --method segmentation` (the recorded MuJoCo segmentation masks, the same
resize). Prints per env: the mean IoU of the two masks over all frames (and its minimum), the mean foreground
fraction of each, collect's frames/s with and without segmentation (best of --repeats, the runs alternated, one
worker; everything collect does per trajectory is in it: controller, the renders, compressing and writing the file)
and the time the two mask methods take (frames/s of mask_frames / mask_segmentation, the files already loaded).
At the collect size (colour masks made at 64 px): "outside" counts the segmentation pixels outside the colour mask,
"rim" is the share of the colour mask's pixels outside the segmentation mask.
"""

from __future__ import annotations

import argparse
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
from vmorals_cli.masking import MaskConfig, mask_frames, mask_segmentation
from vmorals_cli.project import Project


def preset(env: str) -> dict:
    return tomllib.loads(resources.files("vmorals_cli.presets").joinpath(f"{env}.toml").read_text())


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-frame IoU of (T, S, S) masks (1 where both are empty)."""
    inter = (a & b).reshape(len(a), -1).sum(axis=1)
    union = (a | b).reshape(len(a), -1).sum(axis=1)
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", default="pendulum,cartpole,acrobot")
    ap.add_argument("-n", type=int, default=6, help="trajectories per env")
    ap.add_argument("--repeats", type=int, default=2, help="collects per setting (the best frames/s is kept)")
    a = ap.parse_args()
    print(f"# {platform.node()}, {platform.processor() or platform.machine()}, MUJOCO_GL={os.environ['MUJOCO_GL']}")
    print(f"{'env':10s} {'frames':>6s} {'IoU mean':>8s} {'IoU min':>7s} {'fg colour':>9s} {'fg seg':>7s} "
          f"{'fps seg':>8s} {'fps none':>8s} {'slowdown':>8s} {'mask colour fps':>15s} {'mask seg fps':>12s} {'outside':>7s} {'rim':>5s}")
    with tempfile.TemporaryDirectory() as tmp:
        for env in a.envs.split(","):
            p = preset(env)
            c, m = p.get("collect", {}), p.get("mask", {})
            fps: dict[bool, float] = {True: 0.0, False: 0.0}
            roots = {}
            for r in range(a.repeats):
                for seg in ((True, False) if r % 2 == 0 else (False, True)):
                    root = Path(tmp) / f"{env}-{seg}-{r}"
                    cfg = CollectConfig(env=env, controller=c.get("controller"), n=a.n, steps=c.get("steps"),
                                        size=int(c.get("size", 64)), seed=int(c.get("seed", 0)), segmentation=seg)
                    rec = run(Project(root), cfg)
                    fps[seg] = max(fps[seg], float(rec["figures"]["frames_per_s"]))
                    roots[seg] = root
            mcfg = MaskConfig(size=int(m.get("size", 32)))
            ious, fg_c, fg_s, frames, t_colour, t_seg = [], [], [], 0, 0.0, 0.0
            outside, rim, colour_px = 0, 0, 0
            full = MaskConfig(size=int(c.get("size", 64)))
            for i in range(a.n):
                with_seg = load_trajectory(Project(roots[True]).traj_path(i))
                without = load_trajectory(Project(roots[False]).traj_path(i))
                assert without.segmentation is None and with_seg.segmentation is not None
                assert with_seg.frames.tobytes() == without.frames.tobytes(), "frames differ with segmentation"
                t0 = time.perf_counter()
                colour, _ = mask_frames(with_seg.frames, mcfg)
                t1 = time.perf_counter()
                exact, _ = mask_segmentation(with_seg.segmentation, with_seg.frames, mcfg)
                t_colour, t_seg = t_colour + t1 - t0, t_seg + time.perf_counter() - t1
                ious.append(iou(colour.astype(bool), exact.astype(bool)))
                fg_c.append(colour.mean())
                fg_s.append(exact.mean())
                frames += len(colour)
                big, _ = mask_frames(with_seg.frames, full)
                big = big.astype(bool)
                outside += int((with_seg.segmentation & ~big).sum())
                rim += int((big & ~with_seg.segmentation).sum())
                colour_px += int(big.sum())
            all_iou = np.concatenate(ious)
            print(f"{env:10s} {frames:6d} {all_iou.mean():8.3f} {all_iou.min():7.3f} {np.mean(fg_c):9.4f} "
                  f"{np.mean(fg_s):7.4f} {fps[True]:8.1f} {fps[False]:8.1f} {fps[False] / fps[True]:7.2f}x "
                  f"{frames / t_colour:15.0f} {frames / t_seg:12.0f} {outside:7d} {rim / colour_px:5.3f}")


if __name__ == "__main__":
    main()
