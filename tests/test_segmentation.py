"""Exact masks from MuJoCo's segmentation rendering: recorded by collect beside unchanged frames, made by
`mask --method segmentation` (the default `auto` for collected data), refused on imports; old datasets keep
masking by colour and are not stale. Real MuJoCo rendering, tiny collects."""

from __future__ import annotations

import json
import os
import zipfile

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2
import numpy as np
import pytest

from vmorals_cli import collect, masking, pipeline
from vmorals_cli.data import load_masks, load_trajectory
from vmorals_cli.envs.base import body_names, segmentation_mask, system_geoms
from vmorals_cli.fileio import atomic_save_npz
from vmorals_cli.masking import MaskConfig, mask_frames, mask_segmentation
from vmorals_cli.project import Project

from tiny_project import rehash

#: The lowest mean IoU of segmentation vs colour masks (collect 64 px, mask 32 px) a built-in may show here:
#: benchmarks/mask_iou.py measured 0.804 (pendulum), 0.888 (cartpole), 0.865 (acrobot) on 40 preset trajectories
#: each (lowest single frame 0.578); the one trajectory of each here: 0.867, 0.837, 0.858.
MIN_IOU = 0.65


def small(env="pendulum", *more, n=2, steps=5, size=64):
    return ["collect", "--env", env, "-n", str(n), "--steps", str(steps), "--size", str(size), "--no-progress", *more]


def one_line_error(res, code, *needles):
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert res.exit_code == code, res.output
    assert len(lines) == 1 and "Traceback" not in res.output, res.output
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


@pytest.mark.parametrize("env", ["pendulum", "cartpole", "acrobot"])
def test_segmentation_masks_are_the_system_and_agree_with_colour(tmp_path, env):
    proj = Project(tmp_path)
    rec = collect.run(proj, collect.CollectConfig(env=env, n=1, steps=8, size=64))
    assert rec["segmentation"]["bodies"] and "world" not in rec["segmentation"]["bodies"]
    traj = load_trajectory(proj.traj_path(0))
    seg = traj.segmentation
    assert seg.dtype == bool and seg.shape == traj.frames.shape[:3]
    assert seg.reshape(len(seg), -1).any(axis=1).all()  # the system is in every frame
    assert seg.mean() < 0.2  # ... and not the background
    assert (traj.frames[~seg].max(axis=-1) == 0).mean() > 0.97  # outside the mask: the black background
    assert (traj.frames[seg].max(axis=-1) > 40).all()  # inside it: the system's colours, no background pixel
    colour, _ = mask_frames(traj.frames, MaskConfig(size=32))
    exact, _ = mask_segmentation(seg, traj.frames, MaskConfig(size=32))
    assert exact.dtype == np.uint8 and set(np.unique(exact)) <= {0, 1}
    assert np.mean([iou(c.astype(bool), e.astype(bool)) for c, e in zip(colour, exact)]) > MIN_IOU
    # the mask stage: auto picks segmentation here and writes exactly those masks
    mrec = masking.run(proj, MaskConfig(size=32))
    assert mrec["figures"]["method"] == "segmentation"
    assert np.array_equal(load_masks(proj.mask_path(0))[0], exact)


def test_floor_sky_and_fixed_geoms_are_left_out_and_bodies_are_chosen():
    from vmorals_cli.envs.ids import env_class

    env = env_class("dmc:cartpole-balance")(render_mode="rgb_array", size=48)
    try:
        env.reset(seed=0)
        frame, seg, again = env.render(), env.render_segmentation(), env.render()
        assert np.array_equal(frame, again)  # the segmentation pass leaves the frames alone
        names = body_names(env.model)
        world_geoms = np.flatnonzero(np.asarray(env.model.geom_bodyid) == 0)
        shown = np.isin(seg[..., 0], world_geoms) & (seg[..., 1] == 5)  # mjOBJ_GEOM
        assert shown.mean() > 0.1  # the floor and rails are in view...
        mask = segmentation_mask(seg, system_geoms(env.model))
        assert not (mask & shown).any() and not (mask & (seg[..., 0] < 0)).any()  # ...not in the mask, nor the sky
        assert 0 < mask.mean() < 0.2
        cart = segmentation_mask(seg, system_geoms(env.model, ["cart"]))
        assert cart.any() and (cart <= mask).all() and cart.sum() < mask.sum()
        with pytest.raises(ValueError, match="no body named 'nope'"):
            system_geoms(env.model, ["nope"])
        assert names[0] == "world"
    finally:
        env.close()


def test_frames_are_the_same_with_and_without_the_segmentation_array(cli, tmp_path):
    on, off = tmp_path / "on", tmp_path / "off"
    assert cli(*small("cartpole"), project_dir=on).exit_code == 0
    res = cli(*small("cartpole", "--no-segmentation"), project_dir=off)
    assert res.exit_code == 0 and "not recorded" in res.output, res.output
    for i in range(2):
        a, b = Project(on).traj_path(i), Project(off).traj_path(i)
        with zipfile.ZipFile(a) as za, zipfile.ZipFile(b) as zb:
            assert sorted(za.namelist()) == sorted(zb.namelist() + ["segmentation.npy"])
            for member in zb.namelist():  # every member but the new one byte for byte, frames included
                assert za.read(member) == zb.read(member), member
    assert "segmentation" in Project(on).record("data") and "segmentation" not in Project(off).record("data")
    res = cli("mask", "--no-progress", project_dir=off)  # auto: colour, as without segmentation
    assert res.exit_code == 0 and "colour" in res.output, res.output


def _make_old(root):
    """Turn a fresh collect + mask into what the code before segmentation wrote: no segmentation array in the
    trajectory files, no segmentation/mask_bodies in the data record and .collect.json, no method in the mask
    record and .mask.json; hashes recorded for the files as they now are."""
    proj = Project(root)
    for i in proj.trajectory_indices():
        path = proj.traj_path(i)
        with np.load(path) as npz:
            members = {k: npz[k] for k in npz.files if k != "segmentation"}
        atomic_save_npz(path, **members)
    marker = proj.path("collect_params")
    ident = json.loads(marker.read_text())
    ident.pop("mask_bodies")
    marker.write_text(json.dumps(ident))
    mfile = proj.manifest_path
    manifest = json.loads(mfile.read_text())
    data = manifest["stages"]["data"]
    data.pop("segmentation", None)
    for k in ("segmentation", "mask_bodies"):
        data["params"].pop(k)
    if "mask" in manifest["stages"]:
        manifest["stages"]["mask"]["params"].pop("method")
        manifest["stages"]["mask"]["figures"].pop("method")
        mk = proj.path("mask_params")
        mident = json.loads(mk.read_text())
        mident["params"].pop("method")
        mk.write_text(json.dumps(mident))
    mfile.write_text(json.dumps(manifest, indent=2))
    rehash(root)


def test_auto_picks_segmentation_for_new_data_and_colour_for_old_data_which_stays_fresh(tmp_path):
    new, old = Project(tmp_path / "new"), Project(tmp_path / "old")
    cfg = collect.CollectConfig(env="pendulum", n=2, steps=6, size=32)
    for p in (new, old):
        collect.run(p, cfg)
    assert masking.run(new, MaskConfig(size=16))["figures"]["method"] == "segmentation"
    colour = masking.run(new, MaskConfig(size=16, method="colour"))
    assert colour["figures"]["method"] == "colour"
    colour_masks = [load_masks(new.mask_path(i))[0] for i in range(2)]

    masking.run(old, MaskConfig(size=16, method="colour"))
    _make_old(old.root)
    preset = {"collect": {"env": "pendulum", "n": 2, "steps": 6, "size": 32}, "mask": {"size": 16}}
    steps = pipeline.plan(old, preset, ["collect", "mask"], None)  # an old dataset and its masks: not redone
    assert [s.skip_reason for s in steps] == ["done with these parameters"] * 2
    assert old.state_of("data") == "done" and old.state_of("mask") == "done"
    # the same collect command resumes the old dataset instead of refusing it as another one
    rec = collect.run(old, cfg)
    assert rec["figures"]["resumed"] == 2 and "segmentation" not in rec
    rec = masking.run(old, MaskConfig(size=16))  # auto on old data: the colour masks of before
    assert rec["figures"]["method"] == "colour"
    assert all(np.array_equal(load_masks(old.mask_path(i))[0], colour_masks[i]) for i in range(2))


def test_segmentation_on_imported_or_unrecorded_data_is_one_line(cli, tmp_path):
    src = tmp_path / "src"
    for i in range(2):
        (src / f"run{i}").mkdir(parents=True)
        for k in range(4):
            img = np.zeros((24, 24, 3), np.uint8)
            cv2.line(img, (12, 12), (12 + 2 * k, 3), (40, 200, 230), 2)
            cv2.imwrite(str(src / f"run{i}" / f"frame_{k}.png"), img)
    (src / "labels.csv").write_text("name,label\nrun0,0\nrun1,1\n")
    assert cli("import", str(src)).exit_code == 0
    line = one_line_error(cli("mask", "--method", "segmentation", "--size", "16"), 2, "vmorals import", "--method colour")
    assert "segmentation" in line
    res = cli("mask", "--size", "16", "--no-progress")
    assert res.exit_code == 0 and "colour" in res.output, res.output

    off = tmp_path / "off"
    assert cli(*small("pendulum", "--no-segmentation", size=32), project_dir=off).exit_code == 0
    one_line_error(cli("mask", "--method", "segmentation", project_dir=off), 2, "collected without them")


def test_bad_segmentation_options_are_one_line(cli, tmp_path):
    p = tmp_path / "p"
    one_line_error(cli(*small("cartpole", "--mask-bodies", "cart,nope", size=32), project_dir=p), 2,
                   "no body named 'nope'", "cart", "pole_1")
    one_line_error(cli(*small("cartpole", "--mask-bodies", "cart", "--no-segmentation", size=32), project_dir=p), 2,
                   "--no-segmentation")
    one_line_error(cli(*small("cartpole", "--mask-bodies", "world", size=32), project_dir=p), 2, "no geoms")
    assert not (p / "data").exists() or not list((p / "data").glob("traj_*.npz"))
    assert cli(*small("cartpole", "--mask-bodies", "cart", size=32), project_dir=p).exit_code == 0
    assert Project(p).record("data")["segmentation"]["bodies"] == ["cart"]
    # the bodies are part of the dataset's identity
    one_line_error(cli(*small("cartpole", size=32), project_dir=p), 2, "made with other parameters", "mask_bodies=cart")
    one_line_error(cli("mask", "--method", "segmentation", "--noise", "5", project_dir=p), 2, "--noise", "--method colour")
    one_line_error(cli("mask", "--method", "exact", project_dir=p), 2, "auto, colour, segmentation")
    res = cli("mask", "--noise", "5", "--no-progress", project_dir=p)  # a colour option under auto: colour
    assert res.exit_code == 0 and "colour" in res.output, res.output


def test_gym_env_records_segmentation_masks_of_its_moving_bodies(cli, tmp_path):
    from vmorals_cli.envs.ids import env_class

    env = env_class("gym:InvertedPendulum-v5")(render_mode="rgb_array", size=48)
    try:
        env.reset(seed=0)
        frame = env.render()
        seg = env.render_segmentation()
        assert seg.shape == (48, 48, 2) and seg.dtype == np.int32
        assert set(np.unique(seg[..., 1])) <= {-1, 5}  # (id, type) in that order: types are geoms or nothing
        assert np.array_equal(frame, env.render())
        world = np.isin(seg[..., 0], np.flatnonzero(np.asarray(env.model.geom_bodyid) == 0))
        mask = segmentation_mask(seg, system_geoms(env.model))
        assert world.any() and mask.any() and not (mask & world).any()  # the rail is in view, not in the mask
    finally:
        env.close()
    res = cli(*small("gym:InvertedPendulum-v5", "-c", "zero", "--success", "alive", steps=3, size=32))
    assert res.exit_code == 0, res.output
    assert Project(cli.project).record("data")["segmentation"]["bodies"] == ["cart", "pole"]
    res = cli("mask", "--size", "16", "--no-progress")
    assert res.exit_code == 0 and "segmentation" in res.output, res.output
