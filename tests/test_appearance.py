"""Shifted renders (`collect --appearance` / `--randomize`, envs/appearance.py) and the masks a real camera can have
(`mask --method background`, background plates). Real MuJoCo rendering, tiny collects."""

from __future__ import annotations

import hashlib
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2
import numpy as np
import pytest

from vmorals_cli import collect, masking
from vmorals_cli.data import load_masks, load_trajectory
from vmorals_cli.envs import appearance
from vmorals_cli.envs.pendulum import PendulumEnv
from vmorals_cli.masking import MaskConfig, mask_frames, mask_segmentation
from vmorals_cli.project import Project

from test_segmentation import one_line_error


def small(env="pendulum", *more, n=2, steps=3, size=16):
    return ["collect", "--env", env, "-n", str(n), "--steps", str(steps), "--size", str(size), "--no-progress", *more]


def iou(a, b):
    a, b = a.astype(bool), b.astype(bool)
    return (a & b).sum() / max(1, (a | b).sum())


def _collect(root, env="pendulum", n=2, steps=3, size=16, **kw):
    proj = Project(root)
    rec = collect.run(proj, collect.CollectConfig(env=env, n=n, steps=steps, size=size, **kw))
    return proj, rec, [load_trajectory(proj.traj_path(i)) for i in range(n)]


@pytest.mark.parametrize("bad, needles", [
    ("{camera_jiter = 0.05}", ["unknown key 'camera_jiter'", "did you mean camera_jitter?"]),
    ("{light = \"bright\"}", ["light = 'bright' must be a number", "allowed: 0 to 1"]),
    ("{light = nan}", ["light must be a finite number", "allowed: 0 to 1"]),
    ("{camera_rotate = 2}", ["camera_rotate = 2 is out of range", "allowed: 0 to 0.3"]),
    ("{distractors = 1.5}", ["distractors = 1.5 must be a whole number", "allowed: 0 to 3"]),
    ("{distractors = 4}", ["distractors = 4 is out of range"]),
    ("{background = \"sky\"}", ["background = 'sky' must be one of none, colour, checker, gradient, texture"]),
    ("{body = true}", ["body = True must be a number"]),
    ("light = 0.5", ["must be a TOML table"]),
    ("{light = 0.5", ["is not a TOML table"]),
])
def test_bad_appearance_specs_are_one_line(cli, tmp_path, bad, needles):
    for flag in ("--appearance", "--randomize"):
        one_line_error(cli(*small("pendulum", flag, bad), project_dir=tmp_path / "p"), 2, flag, *needles)
    assert not (tmp_path / "p" / "data").exists()


def test_appearance_and_randomize_together_and_kinds_an_env_lacks_are_one_line(cli, tmp_path):
    res = cli(*small("pendulum", "--appearance", "{light = 0.2}", "--randomize", "{light = 0.2}"),
              project_dir=tmp_path / "a")
    one_line_error(res, 2, "give one of them")
    res = cli(*small("humanoid", "--appearance", "{distractors = 1}", size=32), project_dir=tmp_path / "b")
    one_line_error(res, 2, "distractors = 1", "has 0 distractor geoms")


def test_specs_resolve_sizes_and_keep_one_canonical_text():
    spec = appearance.parse('{light = "small", background = "large", camera_jitter = 0.05, body = 0, distractors = 2}')
    assert spec == {"light": 0.2, "background": "texture", "camera_jitter": 0.05, "distractors": 2}
    text = appearance.canonical(spec)
    assert text == '{camera_jitter = 0.05, light = 0.2, background = "texture", distractors = 2}'
    assert appearance.parse(text) == spec and appearance.canonical(appearance.parse("{}")) is None
    cfg = collect.CollectConfig(appearance='{distractors = "large", light = 0.5}').resolved()
    assert cfg.appearance == "{light = 0.5, distractors = 3}"
    table = collect.CollectConfig(appearance={"distractors": "large", "light": 0.5})  # a preset's table
    table.check()
    assert table.resolved().appearance == cfg.appearance


#: Per kind: whether the system's pixels move (the segmentation changes) and where the frames change.
KIND_EFFECTS = {
    "camera_jitter": ("large", True, None),
    "camera_rotate": ("large", True, None),
    "light": ("large", False, "system"),
    "body": ("large", False, "system"),
    "background": ("texture", False, "background"),
    "distractors": (3, False, "background"),
}


@pytest.mark.parametrize("kind", list(KIND_EFFECTS))
def test_each_shift_kind_changes_the_frames_as_it_should_and_not_the_states(tmp_path, kind):
    value, moves, where = KIND_EFFECTS[kind]
    spec = "{" + f"{kind} = {json.dumps(value)}" + "}"
    _, _, clean = _collect(tmp_path / "clean", size=32)
    _, rec, shifted = _collect(tmp_path / "shift", size=32, appearance=spec)
    assert rec["appearance"]["mode"] == "shift" and kind in rec["appearance"]["sizes"]
    for c, s in zip(clean, shifted):
        assert np.array_equal(c.states, s.states) and np.array_equal(c.actions, s.actions) and c.label == s.label
        assert not np.array_equal(c.frames, s.frames)
        assert np.array_equal(c.segmentation, s.segmentation) != moves
        if where is not None:
            changed = np.any(c.frames != s.frames, axis=-1)
            inside = changed & c.segmentation
            outside = changed & ~c.segmentation
            if where == "system":  # the black background stays black; the system's colours change
                assert inside.sum() > 0.3 * c.segmentation.sum() and outside.sum() <= 0.05 * (~c.segmentation).sum()
            else:  # the background changes; the system's pixels stay (the antialiased rim aside: its interior)
                interior = np.stack([cv2.erode(m.astype(np.uint8), np.ones((3, 3), np.uint8)) for m in c.segmentation])
                assert interior.sum() > 0 and (changed & interior.astype(bool)).sum() <= 0.05 * interior.sum()
                assert outside.sum() > (0.5 if kind == "background" else 0.001) * (~c.segmentation).sum()
    # the plates (the view without the system) show the shifted background, never the system
    for s in shifted:
        if where == "background":
            assert s.plate.max() > 0
        if kind in ("light", "body"):
            assert s.plate.max() == 0


def test_draws_are_seeded_per_trajectory_restored_and_randomize_draws_up_to_the_size():
    env = PendulumEnv(render_mode="rgb_array", size=16)
    try:
        env.reset(seed=1)
        clean = env.render()
        spec = appearance.parse('{camera_jitter = 0.05, camera_rotate = 0.05, light = 0.5, background = "texture", '
                                'body = 0.3, distractors = 3}')
        drawn = []
        for seed in range(8):
            d = appearance.apply(env, spec, "randomize", seed)
            assert all(0 <= d[k] <= spec[k] for k in ("camera_jitter", "camera_rotate", "light", "body", "distractors"))
            assert appearance.BACKGROUNDS.index(d["background"]) <= appearance.BACKGROUNDS.index("texture")
            drawn.append(d)
        assert len({json.dumps(d, sort_keys=True) for d in drawn}) == 8
        assert appearance.apply(env, spec, "shift", 3) == {**spec}
        env.reset(seed=1)
        first = env.render()
        appearance.apply(env, spec, "shift", 4)
        appearance.apply(env, spec, "shift", 3)  # the same draw again: nothing accumulated
        env.reset(seed=1)
        assert np.array_equal(env.render(), first) and not np.array_equal(first, clean)
        appearance.apply(env, None, "shift", 3)  # back to the original model
        env.reset(seed=1)
        assert np.array_equal(env.render(), clean)
    finally:
        env.close()


def _hashes(root, n):
    return [hashlib.sha256(Project(root).traj_path(i).read_bytes()).hexdigest() for i in range(n)]


def test_the_same_seed_gives_the_same_data_with_one_or_two_workers_and_the_spec_is_the_identity(cli, tmp_path):
    spec = "{camera_jitter = 0.05, light = 0.5, background = \"texture\", body = 0.3, distractors = 2}"
    one, two = tmp_path / "one", tmp_path / "two"
    assert cli(*small("cartpole", "--randomize", spec, n=4), project_dir=one).exit_code == 0
    res = cli(*small("cartpole", "--randomize", spec, "--workers", "2", n=4), project_dir=two)
    assert res.exit_code == 0, res.output
    assert _hashes(one, 4) == _hashes(two, 4)
    rec = Project(one).record("data")
    assert rec["params"]["randomize"] == appearance.canonical(appearance.parse(spec))
    assert rec["params"]["appearance"] is None and rec["appearance"]["mode"] == "randomize"
    assert rec["appearance"]["table"] == rec["params"]["randomize"] and rec["plates"] is True
    # another spec is another dataset; the same one (typed otherwise) resumes
    res = cli(*small("cartpole", "--appearance", spec, n=4), project_dir=one)
    one_line_error(res, 2, "made with other parameters", "randomize=")
    same = spec.replace("0.05", "0.050").replace("body = 0.3, ", "") + ""
    res = cli(*small("cartpole", "--randomize", same.replace("distractors = 2}", "body = 0.3, distractors = 2}"), n=4),
              project_dir=one)
    assert res.exit_code == 0 and "4 of 4 trajectories already collected" in res.output, res.output


def test_background_method_masks_a_shifted_background_like_the_segmentation(cli, tmp_path):
    proj, _, trajs = _collect(tmp_path, env="cartpole", n=2, steps=8, size=64,
                              appearance='{background = "texture", distractors = 3}')
    cfg = MaskConfig(size=32, method="background")
    for t in trajs:
        exact, _ = mask_segmentation(t.segmentation, t.frames, cfg)
        plate, _ = mask_frames(t.frames, cfg, plate=t.plate)
        colour, _ = mask_frames(t.frames, MaskConfig(size=32, method="colour"))
        assert iou(plate, exact) > 0.85 and iou(colour, exact) < 0.5  # the colour method sees the backdrop
        for model in ("median", "mog2", "knn"):  # per-trajectory models from the frames alone: they run
            got, _ = mask_frames(t.frames, MaskConfig(size=32, method="background", bg_model=model))
            assert got.shape == exact.shape and set(np.unique(got)) <= {0, 1}
    res = cli("mask", "--method", "background", "--size", "32", "--no-progress", project_dir=tmp_path)
    assert res.exit_code == 0, res.output
    rec = proj.record("mask")
    assert rec["figures"]["method"] == "background" and rec["params"]["bg_model"] == "auto"
    masks, _ = load_masks(proj.mask_path(0))
    assert np.array_equal(masks, mask_frames(trajs[0].frames, cfg, plate=trajs[0].plate)[0])
    preview = cv2.imread(str(proj.path("mask_preview")))
    assert preview is not None and preview[:, :, :].std() > 20  # the textured frames are in it


def test_plates_leave_the_frames_alone_and_bad_mask_options_are_one_line(cli, tmp_path):
    _, rec_on, on = _collect(tmp_path / "on", env="acrobot")
    _, rec_off, off = _collect(tmp_path / "off", env="acrobot", plate=False)
    assert rec_on["plates"] is True and "plates" not in rec_off
    for a, b in zip(on, off):
        assert np.array_equal(a.frames, b.frames) and b.plate is None and a.plate.shape == a.frames.shape[1:]
        assert a.plate.max() == 0  # the clean background: black
    p = tmp_path / "off"
    one_line_error(cli("mask", "--method", "background", "--bg-model", "plate", "--no-progress", project_dir=p), 1,
                   "--bg-model plate needs the background plates")
    auto = mask_frames(off[0].frames, MaskConfig(size=16, method="background"))[0]  # auto without a plate: median
    assert np.array_equal(auto, mask_frames(off[0].frames, MaskConfig(size=16, method="background",
                                                                      bg_model="median"))[0])
    for args, needle in ((["--bg-model", "nope"], "--bg-model must be one of auto, plate, median, mog2, knn"),
                         (["--bg-model", "mog2"], "add --method background"),
                         (["--bg-threshold", "30"], "--bg-threshold is the threshold of --method background"),
                         (["--method", "background", "--bg-threshold", "nan"], "--bg-threshold must be a finite number"),
                         (["--method", "background", "--bg-threshold", "300"], "--bg-threshold must be in [0, 255)"),
                         (["--method", "background", "--hsv-range", "0,0,0,10,10,10"], "takes no --hsv-range")):
        one_line_error(cli("mask", *args, "--no-progress", project_dir=p), 2, needle)


def test_one_plate_image_for_every_trajectory(cli, tmp_path):
    """`mask --method background --plate FILE`: an image of the empty scene (imported footage of a fixed camera)
    serves every trajectory; the same plate as collect recorded gives the same masks; a wrong size is one line."""
    proj, _, trajs = _collect(tmp_path, env="cartpole", n=2, steps=4, size=32)
    png = tmp_path / "empty.png"
    cv2.imwrite(str(png), cv2.cvtColor(trajs[0].plate, cv2.COLOR_RGB2BGR))
    res = cli("mask", "--method", "background", "--plate", str(png), "--size", "16", "--no-progress",
              project_dir=tmp_path)
    assert res.exit_code == 0, res.output
    for i, t in enumerate(trajs):
        want = mask_frames(t.frames, MaskConfig(size=16, method="background"), plate=t.plate)[0]
        assert np.array_equal(load_masks(proj.mask_path(i))[0], want)
    assert any(k.endswith("empty.png") for k in proj.record("mask")["inputs"])
    cv2.imwrite(str(png), np.zeros((8, 8, 3), np.uint8))
    one_line_error(cli("mask", "--method", "background", "--plate", str(png), "--no-progress", project_dir=tmp_path),
                   1, "is 8x8 px", "are 32x32")
    one_line_error(cli("mask", "--plate", str(png), "--no-progress", project_dir=tmp_path), 2, "add --method background")
    one_line_error(cli("mask", "--method", "background", "--plate", str(tmp_path / "none.png"), "--no-progress",
                       project_dir=tmp_path), 1, "not a readable image file")


def test_auto_masks_a_shifted_test_set_with_the_plate_and_randomized_data_with_the_segmentation(cli, tmp_path):
    shift, rand = tmp_path / "shift", tmp_path / "rand"
    assert cli(*small("pendulum", "--appearance", '{background = "texture"}', size=32), project_dir=shift).exit_code == 0
    assert cli(*small("pendulum", "--randomize", '{background = "texture"}', size=32), project_dir=rand).exit_code == 0
    for root, method in ((shift, "background"), (rand, "segmentation")):
        res = cli("mask", "--size", "16", "--no-progress", project_dir=root)
        assert res.exit_code == 0, res.output
        assert Project(root).record("mask")["figures"]["method"] == method
    masks, _ = load_masks(Project(shift).mask_path(1))
    t = load_trajectory(Project(shift).traj_path(1))
    assert np.array_equal(masks, mask_frames(t.frames, MaskConfig(size=16, method="background"), plate=t.plate)[0])


def test_the_humanoid_and_an_env_by_id_take_the_kinds_they_can_show():
    """The Humanoid: camera (its tracking view), light, body and background (its floor); dmc:cartpole-balance: a
    model camera, light, body, background (its floor). Each changes the frame; the state is the env's own."""
    from vmorals_cli.envs.humanoid import HumanoidEnv
    from vmorals_cli.envs.ids import env_class

    for env in (HumanoidEnv(render_mode="rgb_array", size=32), env_class("dmc:cartpole-balance")(render_mode="rgb_array", size=32)):
        try:
            env.reset(seed=2)
            clean, state = env.render(), env.get_state()
            for spec in ('{camera_jitter = 0.2}', '{camera_rotate = "large"}', '{light = "large"}', '{body = "large"}',
                         '{background = "colour"}', '{background = "checker"}'):
                appearance.apply(env, appearance.parse(spec), "shift", 5)
                env.reset(seed=2)
                assert not np.array_equal(env.render(), clean), spec
                assert np.array_equal(env.get_state(), state)
            appearance.apply(env, None, "shift", 5)
            env.reset(seed=2)
            assert np.array_equal(env.render(), clean)
        finally:
            env.close()


def test_masks_made_before_the_background_options_are_kept_and_not_stale(tmp_path):
    """A mask record and .mask.json without bg_model, bg_threshold, plate (made before them): the same mask command
    keeps the masks in place, and `vmorals run` plans neither collect nor mask again."""
    from vmorals_cli import pipeline

    from tiny_project import rehash

    proj, _, _ = _collect(tmp_path, n=2, steps=4, size=32)
    masking.run(proj, MaskConfig(size=16))
    marker = proj.path("mask_params")
    ident = json.loads(marker.read_text())
    manifest = json.loads(proj.manifest_path.read_text())
    for params in (ident["params"], manifest["stages"]["mask"]["params"]):
        for key in ("bg_model", "bg_threshold", "plate"):
            params.pop(key)
    for key in ("appearance", "randomize", "plate"):
        manifest["stages"]["data"]["params"].pop(key)
    marker.write_text(json.dumps(ident))
    proj.manifest_path.write_text(json.dumps(manifest, indent=2))
    rehash(tmp_path)
    preset = {"collect": {"env": "pendulum", "n": 2, "steps": 4, "size": 32}, "mask": {"size": 16}}
    steps = pipeline.plan(proj, preset, ["collect", "mask"], None)
    assert [s.skip_reason for s in steps] == ["done with these parameters"] * 2
    assert masking.run(proj, MaskConfig(size=16))["figures"]["kept"] == 2
