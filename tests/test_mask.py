"""Masking: segmentation on hand-made frames with known answers, noise + denoise, binary input, crop, HSV; the CLI."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2
import numpy as np
from typer.testing import CliRunner

from vmorals_cli.cli.app import app
from vmorals_cli.data import load_masks
from vmorals_cli.masking import MaskConfig, mask_frames
from vmorals_cli.project import Project

runner = CliRunner()


def frames_with_box(t=3, h=64, colour=(255, 140, 25)):
    f = np.zeros((t, h, h, 3), np.uint8)
    f[:, 16:48, 24:40] = colour  # 32 x 16 box
    truth = np.zeros((h, h), np.uint8)
    truth[16:48, 24:40] = 1
    return f, truth


def iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


def test_box_is_segmented_and_resized():
    f, truth = frames_with_box()
    masks, _ = mask_frames(f, MaskConfig(size=32))
    assert masks.shape == (3, 32, 32) and set(np.unique(masks)) <= {0, 1}
    small = cv2.resize(truth, (32, 32), interpolation=cv2.INTER_NEAREST)
    assert (masks[0] == small).all()
    otsu, _ = mask_frames(f, MaskConfig(size=32, threshold=None))
    assert (otsu[0] == small).all()


def test_noise_hurts_and_denoise_repairs():
    f, truth = frames_with_box(t=2)
    small = cv2.resize(truth, (32, 32), interpolation=cv2.INTER_NEAREST)
    noisy, seen = mask_frames(f, MaskConfig(size=32, noise=60.0), np.random.default_rng(0))
    fixed, _ = mask_frames(f, MaskConfig(size=32, noise=60.0, denoise=True), np.random.default_rng(0))
    assert not np.array_equal(seen, f)  # the noise reached the frames
    assert iou(noisy[0], small) < 0.9
    assert iou(fixed[0], small) > 0.9
    assert iou(fixed[0], small) > iou(noisy[0], small)


def test_binary_input_crop_and_hsv():
    _, truth = frames_with_box()
    for scale in (1, 255):
        b = np.stack([truth * scale] * 2).astype(np.uint8)
        m, _ = mask_frames(b, MaskConfig(size=16))
        assert (m[0] == cv2.resize(truth, (16, 16), interpolation=cv2.INTER_AREA)).all()
    f, _ = frames_with_box()
    m, _ = mask_frames(f, MaskConfig(size=16, crop=(0, 0, 20, 64)))  # box starts at x=24: outside
    assert m.sum() == 0
    two = f.copy()
    two[:, 50:60, 2:12] = (40, 80, 255)  # a blue patch beside the orange box
    orange = MaskConfig(size=64, hsv_range=(5, 100, 100, 25, 255, 255))
    m, _ = mask_frames(two, orange)
    assert (m[0] == truth).all()


def test_mask_cli_preview_resume_and_errors(tmp_path):
    res = runner.invoke(app, ["-p", str(tmp_path), "mask", "--no-progress"])
    assert res.exit_code != 0 and "vmorals collect" in res.output and len(res.output.strip().splitlines()) == 1
    args = ["-p", str(tmp_path), "collect", "-n", "3", "--steps", "5", "--size", "32", "--no-progress"]
    assert runner.invoke(app, args).exit_code == 0
    res = runner.invoke(app, ["-p", str(tmp_path), "mask", "--size", "16", "--no-progress"])
    assert res.exit_code == 0, res.output
    proj = Project(tmp_path)
    masks, label = load_masks(proj.mask_path(0))
    assert masks.shape == (6, 16, 16) and 0 < masks.mean() < 0.5
    png = cv2.imread(str(proj.masks_dir / "preview.png"))
    assert png is not None and png.shape[0] > 50
    # same parameters: kept; other parameters: all redone
    res = runner.invoke(app, ["-p", str(tmp_path), "mask", "--size", "16", "--no-progress"])
    assert proj.record("mask")["figures"]["kept"] >= 1
    res = runner.invoke(app, ["-p", str(tmp_path), "mask", "--size", "8", "--no-progress"])
    assert res.exit_code == 0 and load_masks(proj.mask_path(2))[0].shape == (6, 8, 8)
    # bad options and a corrupt trajectory file: one line naming the problem
    for bad, needle in ((["--size", "-1"], "--size"), (["--crop", "1,2"], "--crop"), (["--noise", "-3"], "--noise")):
        res = runner.invoke(app, ["-p", str(tmp_path), "mask", *bad, "--no-progress"])
        assert res.exit_code != 0 and needle in res.output and "Traceback" not in res.output
    proj.traj_path(1).write_bytes(b"garbage")
    res = runner.invoke(app, ["-p", str(tmp_path), "mask", "--size", "12", "--no-progress"])
    assert res.exit_code == 1 and "traj_00001.npz" in res.output and len(res.output.strip().splitlines()) == 1
    assert proj.traj_path(0).exists() and proj.traj_path(2).exists()
