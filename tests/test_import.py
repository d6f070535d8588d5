"""`vmorals import`: PNG folders, videos and state CSVs (rendered through the pendulum env), through the CLI.

The tests make their own tiny datasets: a few trajectories of ~10 frames at 24-32 px.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from vmorals_cli.data import load_trajectory
from vmorals_cli.project import Project

SIZE = 24


def bar_frame(angle: float, size: int = SIZE, colour=(40, 200, 230)) -> np.ndarray:
    """An RGB frame: a thick bar from the centre at ``angle`` on a black background."""
    img = np.zeros((size, size, 3), np.uint8)
    c = size // 2
    tip = (int(round(c + 0.4 * size * np.sin(angle))), int(round(c - 0.4 * size * np.cos(angle))))
    cv2.line(img, (c, c), tip, colour, 2)
    return img


def write_labels(path: Path, labels: dict[str, int], header: bool = True) -> Path:
    lines = (["name,label"] if header else []) + [f"{k},{v}" for k, v in labels.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def make_png_dataset(root: Path, n: int = 4, frames: int = 10) -> dict[str, int]:
    """DIR/<name>/frame_K.png (unpadded numbers, so string order would be wrong) + DIR/labels.csv."""
    labels = {}
    for i in range(n):
        d = root / f"run{i}"
        d.mkdir(parents=True)
        for k in range(frames):
            rgb = bar_frame(0.4 * i + 0.15 * k)
            cv2.imwrite(str(d / f"frame_{k}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        labels[f"run{i}"] = i % 2
    write_labels(root / "labels.csv", labels)
    return labels


def make_video_dataset(root: Path, n: int = 4, frames: int = 10, size: int = 32) -> dict[str, int]:
    root.mkdir(parents=True)
    labels = {}
    for i in range(n):
        path = root / f"clip{i}.avi"
        vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (size, size))
        assert vw.isOpened()
        for k in range(frames):
            vw.write(cv2.cvtColor(bar_frame(0.3 * i + 0.2 * k, size), cv2.COLOR_RGB2BGR))
        vw.release()
        labels[f"clip{i}"] = int(i >= n // 2)
    write_labels(root / "labels.csv", labels, header=False)
    return labels


def make_state_dataset(root: Path, n: int = 4, rows: int = 10, extra_column: bool = False) -> dict[str, int]:
    """Pendulum (theta, omega) rows, one CSV per trajectory (MORALS layout), labels.txt whitespace-separated."""
    root.mkdir(parents=True)
    labels = {}
    for i in range(n):
        t = np.arange(rows) * 0.1
        theta = (-0.6 + 0.4 * i) * np.exp(-t) + (2 * np.pi if i == 0 else 0.0)  # one unwrapped angle
        omega = -theta * 0.5
        cols = [theta, omega] + ([np.full(rows, 7.0)] if extra_column else [])
        np.savetxt(root / f"traj{i}.csv", np.c_[tuple(cols)], delimiter=",", header="theta,omega", comments="")
        labels[f"traj{i}"] = int(i in (1, 2))
    (root / "labels.txt").write_text("".join(f"traj{i} {v}\n" for i, v in enumerate(labels.values())))
    return labels


def trajs(project: Path) -> list:
    proj = Project(project)
    return [load_trajectory(proj.traj_path(i)) for i in proj.trajectory_indices()]


def one_line_error(res, *needles: str) -> str:
    assert res.exit_code != 0, res.output
    assert "Traceback" not in res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    err = [ln for ln in lines if ln.startswith("error:")]
    assert len(err) == 1, res.output
    msg = " ".join(lines[lines.index(err[0]):])  # rich may soft-wrap nothing; keep the rest just in case
    for n in needles:
        assert n in msg, (n, res.output)
    return msg


# ------------------------------------------------------------------------------------------ image folders
def test_png_folders_end_to_end_layout(cli, tmp_path):
    src = tmp_path / "pngs"
    labels = make_png_dataset(src)
    res = cli("import", str(src))
    assert res.exit_code == 0, res.output
    loaded = trajs(cli.project)
    assert [t.name for t in loaded] == list(labels)
    assert [t.label for t in loaded] == list(labels.values())
    for i, t in enumerate(loaded):
        assert t.frames.dtype == np.uint8 and t.frames.shape == (10, SIZE, SIZE, 3)
        assert t.states.shape == (10, 0) and t.actions.shape == (10, 0) and t.seed == -1
        # RGB, not BGR, and in numeric frame order (frame_2 before frame_10 is checked below)
        np.testing.assert_array_equal(t.frames[3], bar_frame(0.4 * i + 0.15 * 3))
    rec = Project(cli.project).record("data")
    assert rec["command"] == "import" and rec["state_names"] == [] and rec["angles"] == []
    assert rec["inputs"]["source"] == str(src.resolve()) and rec["inputs"]["source_hash"].startswith("sha256:")
    assert rec["figures"]["trajectories"] == 4 and rec["figures"]["frames"] == 40
    assert rec["figures"]["success_fraction"] == 0.5
    assert rec["outputs"]["data/traj_*.npz"]["files"] == 4
    assert rec["params"]["source"] == str(src)


def test_frames_are_ordered_by_number_not_string(cli, tmp_path):
    src = tmp_path / "src"
    for name, ext in (("a", "png"), ("b", "jpg")):
        d = src / name
        d.mkdir(parents=True)
        for k in (0, 1, 2, 10, 11):  # string order would put frame_10 before frame_2
            cv2.imwrite(str(d / f"frame_{k}.{ext}"), np.full((16, 16, 3), (10 * k + 5, 0, 200), np.uint8))
    write_labels(src / "labels.csv", {"a": 1, "b": 0})
    res = cli("import", str(src))
    assert res.exit_code == 0, res.output
    png, jpg = trajs(cli.project)
    assert png.frames[:, 0, 0, 2].tolist() == [5, 15, 25, 105, 115]  # BGR written, RGB stored
    assert png.frames[:, 0, 0, 0].tolist() == [200] * 5
    assert np.abs(jpg.frames[:, 0, 0, 2].astype(int) - [5, 15, 25, 105, 115]).max() <= 4


def make_binary_dataset(src: Path, n: int, frames: int) -> None:
    """Grey 0/255 PNG masks: in trajectory i, frame k, a 6x5 block at rows 4+2k.., columns 4i.."""
    for i in range(n):
        d = src / f"m{i}"
        d.mkdir(parents=True)
        for k in range(frames):
            m = np.zeros((24, 24), np.uint8)
            m[4 + 2 * k : 10 + 2 * k, 4 * i : 4 * i + 5] = 255
            cv2.imwrite(str(d / f"frame_{k:04d}.png"), m)
    write_labels(src / "labels.csv", {f"m{i}": i % 2 for i in range(n)})


def test_binary_grey_frames_and_subsample(cli, tmp_path):
    make_binary_dataset(tmp_path / "src", n=2, frames=6)
    res = cli("import", str(tmp_path / "src"), "--subsample", "2")
    assert res.exit_code == 0, res.output
    t = trajs(cli.project)[1]
    assert t.frames.shape == (3, 24, 24)  # binary frames stay (T, H, W)
    assert set(np.unique(t.frames).tolist()) == {0, 255}
    assert t.frames[1, 8:14, 4:9].all() and not t.frames[1, 6:8].any()  # frame 2 of 0..5


def test_max_trajectories_then_resume_to_all(cli, tmp_path):
    src = tmp_path / "pngs"
    make_png_dataset(src, n=6)
    res = cli("import", str(src), "--max-trajectories", "3")
    assert res.exit_code == 0, res.output
    assert Project(cli.project).trajectory_indices() == [0, 1, 2]
    first = Project(cli.project).traj_path(0).stat().st_mtime_ns
    res = cli("import", str(src))
    assert res.exit_code == 0, res.output
    rec = Project(cli.project).record("data")
    assert rec["figures"]["skipped"] == 3 and rec["figures"]["imported"] == 3
    assert Project(cli.project).traj_path(0).stat().st_mtime_ns == first


# ------------------------------------------------------------------------------------------------ videos
def test_videos_round_trip(cli, tmp_path):
    src = tmp_path / "vids"
    labels = make_video_dataset(src)
    res = cli("import", str(src), "--labels", str(src / "labels.csv"))
    assert res.exit_code == 0, res.output
    loaded = trajs(cli.project)
    assert [t.name for t in loaded] == list(labels)
    assert all(t.frames.shape == (10, 32, 32, 3) for t in loaded)
    # MJPG is lossy: compare against the drawn frame loosely, but the colour channels must be RGB
    want = bar_frame(0.3 * 2 + 0.2 * 4, 32).astype(float)
    got = loaded[2].frames[4].astype(float)
    assert np.abs(got - want).mean() < 12
    bar = want[..., 2] > 100
    assert got[bar, 2].mean() > got[bar, 0].mean() + 80  # blue-ish channel stays in position 2


def test_video_subsample(cli, tmp_path):
    src = tmp_path / "vids"
    make_video_dataset(src, n=2, frames=9)
    res = cli("import", str(src), "--format", "video", "--subsample", "4")
    assert res.exit_code == 0, res.output
    assert [len(t) for t in trajs(cli.project)] == [3, 3]


# ------------------------------------------------------------------------------------------- state files
def test_states_rendered_through_pendulum(cli, tmp_path):
    from vmorals_cli.envs.pendulum import PendulumEnv

    src = tmp_path / "states"
    labels = make_state_dataset(src)
    res = cli("import", str(src), "--states", "--env", "pendulum", "--size", "32")
    assert res.exit_code == 0, res.output
    loaded = trajs(cli.project)
    assert [t.label for t in loaded] == list(labels.values())
    raw = np.loadtxt(src / "traj0.csv", delimiter=",", skiprows=1)
    t0 = loaded[0]
    assert t0.frames.shape == (10, 32, 32, 3) and t0.states.shape == (10, 2)
    np.testing.assert_allclose(t0.states[:, 0], (raw[:, 0] + np.pi) % (2 * np.pi) - np.pi)  # wrapped
    np.testing.assert_allclose(t0.states[:, 1], raw[:, 1])
    rec = Project(cli.project).record("data")
    assert rec["state_names"] == ["theta", "omega"] and rec["angles"] == [True, False]
    env = PendulumEnv(render_mode="rgb_array", size=32)
    env.reset(seed=0)
    env.set_state(raw[5])
    np.testing.assert_array_equal(t0.frames[5], env.render())
    env.close()
    assert not np.array_equal(t0.frames[0], t0.frames[9])  # the pendulum moved


def test_states_column_selection_and_no_wrap(cli, tmp_path):
    src = tmp_path / "states"
    make_state_dataset(src, n=2, extra_column=True)  # columns: theta, omega, 7.0
    res = cli("import", str(src), "--env", "pendulum")
    one_line_error(res, "traj0.csv", "3 columns", "theta, omega", "--columns")
    res = cli("import", str(src), "--env", "pendulum", "--columns", "0,1", "--size", "16", "--no-wrap-angles")
    assert res.exit_code == 0, res.output
    raw = np.loadtxt(src / "traj0.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(trajs(cli.project)[0].states, raw[:, :2])


# ---------------------------------------------------------------- state files rendered by worker processes
STATES_SMALL = ("--env", "pendulum", "--size", "16")


def traj_hashes(project: Path) -> dict[str, str]:
    """file name -> sha256 of every trajectory file of the project."""
    from vmorals_cli.fileio import file_hash

    return {p.name: file_hash(p) for p in sorted((project / "data").glob("traj_*.npz"))}


def test_states_workers_2_write_the_files_of_workers_1_and_resume_a_deleted_one(cli, tmp_path):
    src = tmp_path / "states"
    make_state_dataset(src, n=4, rows=5)
    one, two = tmp_path / "one", tmp_path / "two"
    assert cli("import", str(src), *STATES_SMALL, project_dir=one).exit_code == 0
    res = cli("import", str(src), *STATES_SMALL, "--workers", "2", project_dir=two)
    assert res.exit_code == 0, res.output
    reference = traj_hashes(one)
    assert len(reference) == 4 and traj_hashes(two) == reference  # byte for byte
    assert Project(two).record("data")["inputs"]["source_hash"] == Project(one).record("data")["inputs"]["source_hash"]
    # delete one file: the same command renders only that one again; the others stay as they were
    kept = {p.name: p.stat().st_mtime_ns for p in (two / "data").glob("traj_*.npz")}
    Project(two).traj_path(2).unlink()
    res = cli("import", str(src), *STATES_SMALL, "--workers", "2", project_dir=two)
    assert res.exit_code == 0, res.output
    fig = Project(two).record("data")["figures"]
    assert (fig["imported"], fig["skipped"], fig["frames"]) == (1, 3, 20)
    assert traj_hashes(two) == reference
    assert {p.name: p.stat().st_mtime_ns for p in (two / "data").glob("traj_*.npz") if p.name != "traj_00002.npz"} \
        == {k: v for k, v in kept.items() if k != "traj_00002.npz"}
    # --workers is not a setting of the dataset: one worker resumes it (nothing to do)
    res = cli("import", str(src), *STATES_SMALL, project_dir=two)
    assert res.exit_code == 0, res.output
    assert Project(two).record("data")["figures"]["skipped"] == 4


@pytest.mark.parametrize("args, needles", [
    (("--workers", "2"), ("--workers/--backend render state files", "frames")),
    (("--address", "127.0.0.1:6379"), ("pass --backend ray with it",)),
    (("--backend", "spark"), ("--backend must be one of local, ray",)),
])
def test_backend_options_of_an_image_import_are_one_line(cli, tmp_path, args, needles):
    src = tmp_path / "pngs"
    make_png_dataset(src, n=2)
    one_line_error(cli("import", str(src), *args), *needles)
    assert not Project(cli.project).trajectory_indices()


# -------------------------------------------------------------------------------------- refuse / resume
def test_refuses_a_different_dataset_unless_force(cli, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    make_png_dataset(a, n=2)
    make_video_dataset(b, n=2)
    assert cli("import", str(a)).exit_code == 0
    before = Project(cli.project).record("data")
    res = cli("import", str(b))
    one_line_error(res, "different dataset", "--project", "--force", str(a.resolve()))
    assert Project(cli.project).record("data") == before
    assert [t.name for t in trajs(cli.project)] == ["run0", "run1"]
    # other settings are another dataset too
    one_line_error(cli("import", str(a), "--subsample", "2"), "different dataset", "other settings", "subsample 1")
    res = cli("import", str(b), "--force")
    assert res.exit_code == 0, res.output
    assert [t.name for t in trajs(cli.project)] == ["clip0", "clip1"]
    # a collect --force replaces the imported dataset, its import log included
    proj = Project(cli.project)
    assert proj.import_log_path.exists()
    res = cli("collect", "-n", "2", "--steps", "3", "--size", "16", "--no-progress")
    one_line_error(res, "vmorals import", "--force")
    res = cli("collect", "-n", "2", "--steps", "3", "--size", "16", "--no-progress", "--force")
    assert res.exit_code == 0, res.output
    assert not proj.import_log_path.exists() and proj.record("data")["command"] == "collect"


def test_failed_import_keeps_what_was_done_and_resumes(cli, tmp_path):
    src = tmp_path / "pngs"
    make_png_dataset(src, n=4)
    bad = src / "run2" / "frame_5.png"
    good = bad.read_bytes()
    bad.write_bytes(b"\x89PNG not really")
    res = cli("import", str(src))
    one_line_error(res, str(bad), "not a readable")
    proj = Project(cli.project)
    assert proj.trajectory_indices() == [0, 1]  # what was imported before the bad file is kept
    assert proj.record("data") is None  # no record claims an incomplete dataset
    bad.write_bytes(good)
    res = cli("import", str(src))
    assert res.exit_code == 0, res.output
    fig = proj.record("data")["figures"]
    assert (fig["skipped"], fig["imported"], fig["trajectories"]) == (2, 2, 4)
    # a changed source file is re-imported (and only that one)
    cv2.imwrite(str(src / "run1" / "frame_0.png"), np.zeros((SIZE, SIZE, 3), np.uint8))
    res = cli("import", str(src))
    assert res.exit_code == 0, res.output
    assert proj.record("data")["figures"]["imported"] == 1
    assert not trajs(cli.project)[1].frames[0].any()


# ------------------------------------------------------------------------------------------- bad input
def test_labels_naming_missing_trajectories(cli, tmp_path):
    src = tmp_path / "pngs"
    make_png_dataset(src, n=2)
    write_labels(src / "labels.csv", {"run0": 0, "run1": 1, "run7": 1})
    one_line_error(cli("import", str(src)), "labels.csv", "not in", "run7")


def test_labels_missing_some_trajectories(cli, tmp_path):
    src = tmp_path / "pngs"
    make_png_dataset(src, n=3)
    write_labels(src / "labels.csv", {"run0": 0, "run1": 1})
    one_line_error(cli("import", str(src)), "labels.csv", "no label", "run2")


def test_bad_label_value_and_missing_labels_file(cli, tmp_path):
    src = tmp_path / "pngs"
    make_png_dataset(src, n=2)
    (src / "labels.csv").write_text("name,label\nrun0,1\nrun1,yes\n")
    one_line_error(cli("import", str(src)), "labels.csv", "line 3", "'yes'")
    (src / "labels.csv").unlink()
    one_line_error(cli("import", str(src)), "no labels file", "--labels")


def test_frames_of_different_sizes(cli, tmp_path):
    src = tmp_path / "pngs"
    make_png_dataset(src, n=2)
    odd = src / "run1" / "frame_4.png"
    cv2.imwrite(str(odd), np.zeros((SIZE, SIZE + 6, 3), np.uint8))
    one_line_error(cli("import", str(src)), str(odd), "one size")


def test_empty_frame(cli, tmp_path):
    src = tmp_path / "pngs"
    make_png_dataset(src, n=2)
    (src / "run0" / "frame_3.png").write_bytes(b"")
    one_line_error(cli("import", str(src)), "frame_3.png", "empty")


@pytest.mark.parametrize("content", [b"", b"RIFF garbage that is not a video"])
def test_empty_or_unreadable_video(cli, tmp_path, content):
    src = tmp_path / "vids"
    make_video_dataset(src, n=2)
    (src / "clip1.avi").write_bytes(content)
    one_line_error(cli("import", str(src)), "clip1.avi")
    assert Project(cli.project).trajectory_indices() == [0]


def test_non_numeric_csv_row(cli, tmp_path):
    src = tmp_path / "states"
    make_state_dataset(src, n=2)
    path = src / "traj1.csv"
    lines = path.read_text().splitlines()
    lines[4] = "0.1,abc"
    path.write_text("\n".join(lines) + "\n")
    one_line_error(cli("import", str(src), "--env", "pendulum", "--size", "16"), "traj1.csv", "row 5", "'abc'")


def test_one_class_only(cli, tmp_path):
    src = tmp_path / "pngs"
    make_png_dataset(src, n=2)
    write_labels(src / "labels.csv", {"run0": 1, "run1": 1})
    one_line_error(cli("import", str(src)), "labels.csv", "contrastive loss", "score", "both")
    assert not Project(cli.project).trajectory_indices()


def test_missing_or_unknown_env(cli, tmp_path):
    src = tmp_path / "states"
    make_state_dataset(src, n=2)
    one_line_error(cli("import", str(src), "--states"), "--env", "pendulum")
    one_line_error(cli("import", str(src), "--env", "pendulm"), "pendulm", "Did you mean 'pendulum'")


def test_empty_source_and_mixed_layouts(cli, tmp_path):
    src = tmp_path / "empty"
    src.mkdir()
    write_labels(src / "labels.csv", {"a": 0, "b": 1})
    one_line_error(cli("import", str(src)), str(src.resolve()), "no trajectories")
    one_line_error(cli("import", str(tmp_path / "nope")), "does not exist")
    mixed = tmp_path / "mixed"
    make_png_dataset(mixed, n=2)
    (mixed / "run0.avi").write_bytes(b"x")
    one_line_error(cli("import", str(mixed)), "--format")


def test_bad_input_after_a_good_import_loses_nothing(cli, tmp_path):
    src = tmp_path / "pngs"
    make_png_dataset(src, n=2)
    assert cli("import", str(src)).exit_code == 0
    proj = Project(cli.project)
    before = (proj.record("data"), [proj.traj_path(i).read_bytes() for i in (0, 1)])
    write_labels(src / "labels.csv", {"run0": 0})
    one_line_error(cli("import", str(src)), "no label", "run1")
    assert (proj.record("data"), [proj.traj_path(i).read_bytes() for i in (0, 1)]) == before
    assert json.loads(proj.import_log_path.read_text())["items"].keys() == {"0", "1"}


# ------------------------------------------------------------------------ end to end: later stages on imports
TRAIN_FAST = ("--epochs", "1", "--latent-dim", "2", "--threads", "1", "--batch-size", "16")


def downstream(cli, model: str, train_args: tuple[str, ...]) -> dict:
    """The stages after import, exactly as after collect; each must succeed. -> the score record."""
    steps = [
        ("train", *TRAIN_FAST, *train_args),
        ("graph", "--model", model, "--subdiv", "3"),
        ("roa", "--model", model, "--no-plot"),
        ("score", "--model", model),
        ("export-dot", "--model", model),
    ]
    for args in steps:
        res = cli(*args)
        assert res.exit_code == 0, (args, res.output)
    assert res.output.startswith("digraph")
    proj = Project(cli.project)
    for stage in ("data", f"train:{model}", f"graph:{model}", f"roa:{model}", f"score:{model}"):
        assert proj.is_fresh(stage), stage
    return proj.record(f"score:{model}")


def mask_ok(cli, n: int) -> None:
    res = cli("mask", "--size", "16", "--no-progress")
    assert res.exit_code == 0, res.output
    proj = Project(cli.project)
    assert proj.mask_indices() == list(range(n)) and proj.is_fresh("mask")


@pytest.mark.parametrize("layout", ["frames", "video"])
def test_image_imports_through_score(cli, tmp_path, layout):
    src = tmp_path / layout
    (make_png_dataset if layout == "frames" else make_video_dataset)(src, n=8)
    assert cli("import", str(src)).exit_code == 0
    mask_ok(cli, 8)
    score = downstream(cli, "vmorals", ("--history", "2"))
    split = json.loads(Project(cli.project).split_path.read_text())
    assert sorted(split["train"] + split["val"]) == list(range(8))
    assert score["figures"]["split"] == "val"


def test_states_import_through_score_both_models(cli, tmp_path):
    """V-MORALS on the rendered frames and MORALS on the stored states, on the same imported trajectories."""
    src = tmp_path / "states"
    make_state_dataset(src, n=8)
    assert cli("import", str(src), "--env", "pendulum", "--size", "16").exit_code == 0
    mask_ok(cli, 8)
    downstream(cli, "vmorals", ("--history", "2"))
    downstream(cli, "morals", ("--observations", "state"))


def test_binary_frames_go_through_mask(cli, tmp_path):
    make_binary_dataset(tmp_path / "src", n=4, frames=5)
    assert cli("import", str(tmp_path / "src")).exit_code == 0
    assert trajs(cli.project)[0].frames.ndim == 3
    mask_ok(cli, 4)
    from vmorals_cli.data import load_masks

    masks, label = load_masks(Project(cli.project).mask_path(1))
    assert label == 1 and masks.shape == (5, 16, 16)
    fg = masks.reshape(5, -1).mean(axis=1)
    assert (fg > 0.02).all() and (fg < 0.3).all()  # the bar, not the background
