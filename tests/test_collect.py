"""`vmorals collect` through the CLI: files, labels, resume, worker independence, refusals, bad input."""

from __future__ import annotations

import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest
from typer.testing import CliRunner

from vmorals_cli.cli.app import app
from vmorals_cli.collect import trajectory_seed
from vmorals_cli.data import load_trajectory
from vmorals_cli.envs.pendulum import PendulumEnv
from vmorals_cli.project import Project

runner = CliRunner()
SMALL = ["--env", "pendulum", "-n", "3", "--steps", "6", "--size", "16", "--no-progress"]


def cli(*args):
    return runner.invoke(app, [str(a) for a in args])


def one_line_error(res, code=None):
    assert res.exit_code != 0 and (code is None or res.exit_code == code), res.output
    assert "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) == 1, res.output
    return res.output


def test_collect_writes_trajectories_and_record(tmp_path):
    res = cli("-p", tmp_path, "collect", *SMALL)
    assert res.exit_code == 0, res.output
    assert "success fraction" in res.output and "frames/s" in res.output
    proj = Project(tmp_path)
    assert proj.trajectory_indices() == [0, 1, 2]
    env = PendulumEnv()
    for i in range(3):
        t = load_trajectory(proj.traj_path(i))
        assert t.frames.shape == (7, 16, 16, 3) and t.states.shape == (7, 2) and t.actions.shape == (7, 1)
        assert t.seed == trajectory_seed(0, i)
        assert t.label == int(env.is_success(t.states[-1]))
        env.reset(seed=t.seed)
        np.testing.assert_allclose(t.states[0], env.get_state())
        assert np.all(np.abs(t.actions) <= 1.0) and np.all(t.actions[-1] == 0)
    rec = proj.record("data")
    assert rec["command"] == "collect" and rec["params"]["controller"] == "lqr"
    assert rec["figures"]["trajectories"] == 3 and rec["figures"]["frames"] == 21


def test_workers_do_not_change_the_data(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert cli("-p", a, "collect", *SMALL, "--workers", "1").exit_code == 0
    res = cli("-p", b, "collect", *SMALL, "--workers", "2")
    assert res.exit_code == 0, res.output
    for i in range(3):
        ta, tb = load_trajectory(Project(a).traj_path(i)), load_trajectory(Project(b).traj_path(i))
        np.testing.assert_array_equal(ta.states, tb.states)
        np.testing.assert_array_equal(ta.frames, tb.frames)


def test_resume_recollects_missing_and_corrupt(tmp_path):
    assert cli("-p", tmp_path, "collect", *SMALL).exit_code == 0
    proj = Project(tmp_path)
    keep = proj.traj_path(0).read_bytes()
    good1 = load_trajectory(proj.traj_path(1)).states
    proj.traj_path(1).write_bytes(proj.traj_path(1).read_bytes()[:100])  # truncated
    proj.traj_path(2).unlink()
    res = cli("-p", tmp_path, "collect", *SMALL)
    assert res.exit_code == 0, res.output
    assert "traj_00001.npz" in res.output and "corrupt" in res.output
    assert proj.traj_path(0).read_bytes() == keep  # untouched
    np.testing.assert_array_equal(load_trajectory(proj.traj_path(1)).states, good1)
    assert proj.record("data")["figures"]["resumed"] == 1


def test_other_dataset_refused_then_forced(tmp_path):
    assert cli("-p", tmp_path, "collect", *SMALL).exit_code == 0
    before = Project(tmp_path).traj_path(0).read_bytes()
    res = cli("-p", tmp_path, "collect", "--env", "cartpole", "-n", "2", "--steps", "4", "--size", "16", "--no-progress")
    assert "--force" in one_line_error(res, 2)
    assert Project(tmp_path).traj_path(0).read_bytes() == before
    res = cli("-p", tmp_path, "collect", "--env", "cartpole", "-n", "2", "--steps", "4", "--size", "16", "--no-progress", "--force")
    assert res.exit_code == 0, res.output
    assert Project(tmp_path).trajectory_indices() == [0, 1]
    assert load_trajectory(Project(tmp_path).traj_path(0)).states.shape == (5, 4)


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--steps", "0"], "--steps"),
        (["--size", "-4"], "--size"),
        (["-n", "0"], "-n"),
        (["--env", "pendulm"], "Did you mean 'pendulum'"),
        (["--controller", "lqq"], "Did you mean 'lqr'"),
        (["--env", "cartpole", "--controller", "swingup"], "unknown controller"),
    ],
)
def test_bad_options(tmp_path, args, needle):
    base = ["collect", "-n", "2", "--steps", "3", "--size", "16", "--no-progress"]
    res = cli("-p", tmp_path, *base, *args)
    assert needle in one_line_error(res)
    assert Project(tmp_path).trajectory_indices() == []


def test_invalid_manifest_and_unwritable_dir(tmp_path):
    assert cli("-p", tmp_path, "collect", *SMALL).exit_code == 0
    before = Project(tmp_path).traj_path(0).read_bytes()
    (tmp_path / "manifest.json").write_text("{not json")
    assert "manifest" in one_line_error(cli("-p", tmp_path, "collect", *SMALL))
    assert Project(tmp_path).traj_path(0).read_bytes() == before
    # a project directory that cannot be created (its parent is a file): works even as root
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    assert "cannot create project directory" in one_line_error(cli("-p", blocker / "proj", "collect", *SMALL))
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            assert "permission denied" in one_line_error(cli("-p", ro / "proj", "collect", *SMALL))
        finally:
            ro.chmod(0o700)


@pytest.mark.parametrize("env", ["cartpole", "acrobot"])
def test_collect_and_mask_other_envs(tmp_path, env):
    res = cli("-p", tmp_path, "collect", "--env", env, "-n", "2", "--steps", "4", "--size", "24", "--no-progress")
    assert res.exit_code == 0, res.output
    res = cli("-p", tmp_path, "mask", "--size", "16", "--no-progress")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "masks" / "preview.png").stat().st_size > 0
    assert json.loads((tmp_path / "manifest.json").read_text())["stages"]["mask"]["upstream"]["data"]
