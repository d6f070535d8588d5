"""Issue 13, items 3, 4, 5, 8, 9, 11, 12: nothing of a project is lost on a failure, stale or partial inputs are
refused with the command to run, `status` looks at the files, the graph's memory guard allocates nothing big,
temporaries of killed writes are cleaned, a train cut short stops `vmorals run`, the presets train
deterministically. (Item 10, the workers of a killed collect, and the kill points are in test_reliability_kills.)"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from vmorals_cli.cli.app import app
from vmorals_cli.errors import DataError, ResourceError, TrainingError
from vmorals_cli.fileio import file_hash
from vmorals_cli.project import Project

runner = CliRunner()

COLLECT = ["collect", "-n", "8", "--steps", "12", "--size", "32", "--no-progress"]
TRAIN = ["train", "--epochs", "2", "--history", "2", "--threads", "1", "--width", "4", "--hidden", "16"]


def cli(project: Path, *args: str, code: int | None = 0, env: dict | None = None):
    res = runner.invoke(app, ["-p", str(project), *args], env=env)
    if code is not None:
        assert res.exit_code == code, res.output
    return res


def hashes(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): file_hash(p) for p in sorted(folder.rglob("*")) if p.is_file()}


def killed(project: Path, point: str, *args: str) -> None:
    env = {**os.environ, "VMORALS_KILL_AT": point, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run([sys.executable, "-m", "vmorals_cli", "-p", str(project), *args], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-500:]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """{"masked": a project with data and 16 px masks, "trained": the same trained 2 epochs}."""
    root = tmp_path_factory.mktemp("base")
    masked = root / "masked"
    cli(masked, *COLLECT)
    cli(masked, "mask", "--size", "16", "--no-progress")
    trained = root / "trained"
    shutil.copytree(masked, trained)
    cli(trained, *TRAIN)
    return {"masked": masked, "trained": trained}


@pytest.fixture
def masked(base, tmp_path):
    shutil.copytree(base["masked"], tmp_path / "p")
    return tmp_path / "p"


@pytest.fixture
def trained(base, tmp_path):
    shutil.copytree(base["trained"], tmp_path / "p")
    return tmp_path / "p"


def one_line(res) -> str:
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in res.output, res.output
    return lines[0]


# ---------------------------------------------------------------------------------------------- item 3
@pytest.mark.parametrize("bad", [["--crop", "0,0,1000,1000"], ["--crop", "0,0,20,1000"]])
def test_a_refused_mask_leaves_the_masks_and_their_record(masked, bad):
    before, rec = hashes(masked / "masks"), Project(masked).record("mask")
    res = cli(masked, "mask", "--size", "8", *bad, "--no-progress", code=None)
    assert res.exit_code != 0 and "--crop" in one_line(res)
    assert hashes(masked / "masks") == before and Project(masked).record("mask") == rec
    assert not (masked / "masks.new").exists()
    assert {r["stage"]: r["state"] for r in Project(masked).status(verify=True)}["mask"] == "done"


def test_a_truncated_data_file_is_refused_before_any_mask_is_touched(masked):
    before = hashes(masked / "masks")
    path = masked / "data" / "traj_00003.npz"
    path.write_bytes(path.read_bytes()[:200])
    res = cli(masked, "mask", "--size", "8", "--no-progress", code=1)
    line = one_line(res)
    assert "traj_00003.npz" in line and "vmorals collect" in line
    assert hashes(masked / "masks") == before


def test_a_mask_failing_midway_keeps_the_old_set_and_the_next_run_resumes(masked, monkeypatch):
    from vmorals_cli import masking

    before, rec = hashes(masked / "masks"), Project(masked).record("mask")
    real, calls = masking._resize, []  # both methods (colour, segmentation) resize through it

    def failing(fg, size):
        calls.append(1)
        if len(calls) > 3:
            raise DataError("simulated failure")
        return real(fg, size)

    monkeypatch.setattr(masking, "_resize", failing)
    cli(masked, "mask", "--size", "8", "--no-progress", code=1)
    assert hashes(masked / "masks") == before and Project(masked).record("mask") == rec
    assert (masked / "masks.new").is_dir()
    monkeypatch.setattr(masking, "_resize", real)
    cli(masked, "mask", "--size", "8", "--no-progress")
    proj = Project(masked)
    assert proj.record("mask")["figures"]["kept"] >= 2 and proj.record("mask")["params"]["size"] == 8
    assert not (masked / "masks.new").exists() and not (masked / "masks.old").exists()
    from vmorals_cli.data import load_masks

    assert load_masks(proj.mask_path(0))[0].shape[1:] == (8, 8)


# ---------------------------------------------------------------------------------------------- item 4
def test_a_killed_collect_of_another_dataset_leaves_the_data_and_the_masks(masked):
    """`collect --force` builds the new dataset in data.new/ (issue 35): killed, the old data and masks are whole and
    recorded, mask has nothing to redo; the same collect again resumes in data.new/ and swaps it in."""
    before, data = hashes(masked / "masks"), hashes(masked / "data")
    force = ["collect", "--force", "-n", "6", "--steps", "14", "--seed", "5", "--size", "32", "--no-progress"]
    killed(masked, "collect:2", *force)
    assert hashes(masked / "data") == data and (masked / "data.new").is_dir()
    assert not any(r["problems"] for r in Project(masked).status(verify=True))
    cli(masked, "mask", "--size", "16", "--no-progress")
    assert hashes(masked / "masks") == before
    res = cli(masked, *force)
    assert "resuming: 2 of 6" in res.output and not (masked / "data.new").exists()
    assert Project(masked).record("data")["params"]["seed"] == 5 and len(Project(masked).trajectory_indices()) == 6
    assert "`vmorals mask` again" in one_line(cli(masked, *TRAIN, code=1))  # the masks are of the old data


def test_train_refuses_missing_extra_or_stale_masks(masked):
    proj = Project(masked)
    extra = masked / "masks" / "traj_00099.npz"
    shutil.copy(proj.mask_path(1), extra)
    line = one_line(cli(masked, *TRAIN, code=1))
    assert "1 files more" in line and "`vmorals mask` again" in line
    extra.unlink()
    proj.mask_path(2).unlink()
    line = one_line(cli(masked, *TRAIN, code=1))
    assert "masks/ lost 1 of its 8 files (traj_00002.npz)" in line and "`vmorals mask` again" in line
    # the data made again (another dataset): the masks are those of an earlier data run
    cli(masked, "collect", "--force", "-n", "8", "--steps", "12", "--size", "32", "--seed", "3", "--no-progress")
    line = one_line(cli(masked, *TRAIN, code=1))
    assert "data stage was re-run" in line and "`vmorals mask` again" in line


def test_graph_refuses_a_checkpoint_newer_than_the_train_record(trained):
    killed(trained, "train.epoch:1", *TRAIN[:2], "3", *TRAIN[3:])  # epoch 3 written, the record still says 2
    res = cli(trained, "graph", "--subdiv", "3", "--steps", "2", code=1)
    line = [ln for ln in res.output.splitlines() if ln.startswith("error:")][0]
    assert "models/vmorals/checkpoint.pt changed" in line and "`vmorals train` again" in line


# ---------------------------------------------------------------------------------------------- item 5
def test_status_looks_at_the_files_and_verify_at_their_content(masked):
    proj = Project(masked)
    proj.mask_path(4).unlink()
    res = cli(masked, "status")
    assert "missing files" in res.output and "traj_00004.npz" in res.output and "vmorals mask" in res.output
    shutil.copy(proj.mask_path(3), proj.mask_path(4))  # there again, with another trajectory's content
    res = cli(masked, "status")
    assert "missing files" not in res.output
    res = cli(masked, "status", "--verify", code=1)
    assert "changed files" in res.output and "the files of masks/ changed" in res.output
    cli(masked, "mask", "--size", "16", "--no-progress")  # the mask of the same parameters repairs it
    res = cli(masked, "status", "--verify")
    assert "verified" in res.output and "changed" not in res.output


# ---------------------------------------------------------------------------------------------- item 8
def test_the_memory_guard_refuses_before_allocating():
    import tracemalloc

    from vmorals_cli.graph import GraphConfig, check_memory

    z = np.random.default_rng(0).uniform(-0.9, 0.9, (2000, 3))
    tracemalloc.start()
    try:
        with pytest.raises(ResourceError, match="more than the 0.50 GB allowed: use --subdiv"):
            check_memory(GraphConfig(subdiv=9, max_memory_gb=0.5), z)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 50e6, f"{peak / 1e6:.0f} MB allocated before refusing"
    grid, cells = check_memory(GraphConfig(subdiv=4, max_memory_gb=0.5), z)
    from vmorals_cli.morse.grid import count_valid_cells, valid_cells

    assert np.array_equal(cells, valid_cells(grid, z)) and count_valid_cells(grid, z) == cells.size


# ---------------------------------------------------------------------------------------------- item 9
def test_temporaries_of_killed_writes_are_cleaned_by_the_next_run_of_the_stage(masked):
    leftovers = [masked / "data" / "..collect.json.ab12cd_9.tmp", masked / "data" / ".import.json.zz99yy00.tmp",
                 masked / "data" / ".traj_00001.npz.k3j4h5g6.tmp", masked / ".manifest.json.q1w2e3r4.tmp",
                 masked / "masks" / ".traj_00002.npz.a1b2c3d4.tmp"]
    kept = [masked / "data" / "notes.tmp", masked / "data" / ".mine.tmp", masked / "masks" / "x.abcdefgh.tmp",
            masked / "data" / "sub" / ".traj_00001.npz.k3j4h5g6.tmp"]
    for p in leftovers + kept:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"partial")
    cli(masked, *COLLECT)
    assert [p.exists() for p in leftovers] == [False, False, False, False, True]  # masks/ is the mask stage's
    cli(masked, "mask", "--size", "16", "--no-progress")
    assert not leftovers[-1].exists() and all(p.exists() for p in kept)


# --------------------------------------------------------------------------------------------- item 11
def _cut_in_epoch(monkeypatch, epoch: int, times: int = 1):
    """Make the time budget run out inside ``epoch`` (the first ``times`` times it is trained)."""
    from vmorals_cli import train

    real, left = train.Trainer._train_epoch, [times]

    def cut(self, e):
        if e == epoch and left[0] > 0:
            left[0] -= 1
            self._deadline = -float("inf")
        return real(self, e)

    monkeypatch.setattr(train.Trainer, "_train_epoch", cut)


def test_a_time_stop_inside_an_epoch_keeps_the_last_whole_one_and_resumes_exactly(base, tmp_path, monkeypatch):
    from vmorals_cli.artifacts import load_checkpoint
    from vmorals_cli.train import TrainConfig, run

    cfg = dict(epochs=3, history=2, threads=1, width=4, hidden=16, max_minutes=60)
    straight, cut = tmp_path / "straight", tmp_path / "cut"
    shutil.copytree(base["masked"], straight)
    shutil.copytree(base["masked"], cut)
    want = run(Project(straight), TrainConfig(**cfg))
    _cut_in_epoch(monkeypatch, 2)
    rec = run(Project(cut), TrainConfig(**cfg))
    assert rec["figures"]["epochs"] == 1 and "1 of 3 epochs done" in rec["figures"]["stopped"]
    assert "in epoch 2 (not kept)" in rec["figures"]["stopped"]
    assert load_checkpoint(Project(cut).path("checkpoint"))["epoch"] == 1
    assert Project(cut).state_of("train:vmorals") == "stopped"
    got = run(Project(cut), TrainConfig(**cfg))  # the same command continues
    assert "stopped" not in got["figures"] and got["figures"]["epochs"] == 3
    a, b = (np.load(Project(p).path("latents")) for p in (straight, cut))
    assert np.array_equal(a["z"], b["z"])
    assert got["outputs"]["models/vmorals/latents.npz"] == want["outputs"]["models/vmorals/latents.npz"]


RUN = ["run", "--preset", "pendulum", "--latent-dim", "2",
       "--set", "collect.n=8", "--set", "collect.steps=12", "--set", "collect.size=32", "--set", "collect.workers=1",
       "--set", "mask.size=16", "--set", "train.epochs=2", "--set", "train.history=2", "--set", "train.width=4",
       "--set", "train.hidden=16", "--set", "graph.subdiv=3", "--set", "graph.steps=2",
       "--set", "graph.select_subdiv=3,2", "--set", "graph.select_steps=1,2"]


def test_run_stops_when_train_is_cut_short_and_the_next_run_resumes(tmp_path, monkeypatch):
    proj = tmp_path / "p"
    _cut_in_epoch(monkeypatch, 2)
    res = cli(proj, *RUN, code=1, env={"COLUMNS": "80"})
    err = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert err == ["error: train stopped before its last epoch: run the same `vmorals run` again to go on"]
    stopped = Project(proj).record("train:vmorals")["figures"]["stopped"]
    # the note: short lines, cut (if at all) between words
    notes = [ln for ln in res.output.splitlines() if ln.startswith("note:")]
    assert notes[0] == f"note: {stopped}" and all(len(ln) <= 80 for ln in notes)
    assert Project(proj).record("graph:vmorals") is None  # the later stages did not run
    status = cli(proj, "status").output
    assert "stopped" in status
    res = cli(proj, *RUN)
    rec = Project(proj).record("train:vmorals")
    assert rec["figures"]["epochs"] == 2 and "stopped" not in rec["figures"]
    assert Project(proj).state_of("score:vmorals") == "done"


# --------------------------------------------------------------------------------------------- item 12
def test_the_presets_train_on_one_thread():
    """2-thread training is not bit-for-bit repeatable; the presets fix one thread (docs/reliability.md)."""
    folder = resources.files("vmorals_cli.presets")
    names = [p.name for p in folder.iterdir() if p.name.endswith(".toml")]
    assert names
    for name in names:
        table = tomllib.loads(folder.joinpath(name).read_text())
        assert table["train"].get("threads") == 1, name


def test_run_stopping_is_a_training_error():
    from vmorals_cli.pipeline import StagePlan, _stop_if_unfinished

    with pytest.raises(TrainingError, match="stopped before its last epoch"):
        _stop_if_unfinished(StagePlan("train", None), {"figures": {"stopped": "1 of 2 epochs done"}})
    _stop_if_unfinished(StagePlan("train", None), {"figures": {"epochs": 2}})
