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
    assert rec["state_names"] == ["theta", "omega"] and rec["angles"] == [True, False]
    assert rec["params"]["controller_options"] == {}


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
    stages = json.loads((tmp_path / "manifest.json").read_text())["stages"]
    assert stages["mask"]["upstream"]["data"]
    assert stages["data"]["angles"] == {"cartpole": [False, True, False, False], "acrobot": [True, True, False, False]}[env]


# ------------------------------------------------------------------------------------------ controller options
def _actions(root):
    proj = Project(root)
    return np.stack([load_trajectory(proj.traj_path(i)).actions for i in proj.trajectory_indices()])


def test_controller_option_reaches_the_controller_and_is_another_dataset(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    assert cli("-p", a, "collect", *SMALL).exit_code == 0
    res = cli("-p", b, "collect", *SMALL, "--controller-option", "r_diag=[100.0]")
    assert res.exit_code == 0, res.output
    assert "r_diag=[100.0]" in res.output  # the summary names the options
    assert not np.allclose(_actions(a), _actions(b))  # a costlier action: another controller
    res = cli("-p", c, "collect", *SMALL, "--controller-option", "r_diag=[100.0]", "--workers", "2")
    assert res.exit_code == 0, res.output
    np.testing.assert_array_equal(_actions(b), _actions(c))  # the workers get the options too
    rec = Project(b).record("data")
    assert rec["params"]["controller_options"] == {"r_diag": [100.0]}
    assert json.loads((b / "data" / ".collect.json").read_text())["controller_options"] == {"r_diag": [100.0]}
    # the same collect resumes; another option value (or none) is another dataset, refused without --force
    res = cli("-p", b, "collect", *SMALL, "--controller-option", "r_diag=[100.0]")
    assert res.exit_code == 0 and Project(b).record("data")["figures"]["resumed"] == 3, res.output
    for other in (["--controller-option", "r_diag=[10.0]"], []):
        res = cli("-p", b, "collect", *SMALL, *other)
        assert "controller_options" in one_line_error(res, 2) and "--force" in res.output
    res = cli("-p", b, "collect", *SMALL, "--force")
    assert res.exit_code == 0, res.output
    np.testing.assert_array_equal(_actions(a), _actions(b))


@pytest.mark.parametrize(
    "option,code,needles",
    [
        ("nope=1", 1, ["'nope'", "q_diag, r_diag, cutoff"]),
        ("q_diag=[1.0]", 1, ["failed to build", "q_diag must be a list of 2 numbers"]),
        ("cutoff", 2, ["KEY=VALUE"]),
    ],
)
def test_bad_controller_option_is_one_line(tmp_path, option, code, needles):
    res = cli("-p", tmp_path, "collect", *SMALL, "--controller-option", option)
    out = one_line_error(res, code)
    assert all(n in out for n in needles), out
    assert Project(tmp_path).trajectory_indices() == []


def test_controller_options_as_the_controller_sees_them():
    from vmorals_cli.collect import make_controller
    from vmorals_cli.envs.cartpole import CartPoleEnv

    pend, cart = PendulumEnv(), CartPoleEnv()
    assert make_controller("lqr", "pendulum", pend).cutoff is None
    assert make_controller("lqr", "pendulum", pend, {"cutoff": 0.5}).cutoff == (0, 0.5)  # the first angle
    assert make_controller("lqr", "cartpole", cart).cutoff == (1, 0.8)
    assert make_controller("lqr", "cartpole", cart, {"cutoff": 0.3}).cutoff == (1, 0.3)  # the class's index
    assert make_controller("lqr", "cartpole", cart, {"cutoff": False}).cutoff is None
    assert make_controller("lqr", "cartpole", cart, {"cutoff": [0, 2.0]}).cutoff == (0, 2.0)
    default = make_controller("lqr", "cartpole", cart)
    same = make_controller("lqr", "cartpole", cart, {"q_diag": [1.0, 10.0, 0.1, 0.5], "r_diag": [1.0]})
    np.testing.assert_array_equal(default.K, same.K)  # the class's values are the defaults


def test_a_type_error_inside_the_factory_is_not_an_unknown_option(tmp_path, monkeypatch):
    (tmp_path / "typeerr_plugin.py").write_text(
        "def make(env, gain=1.0):\n    return len(gain)  # TypeError for a number\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    res = cli("-p", tmp_path / "p", "collect", *SMALL, "-c", "typeerr_plugin:make", "--controller-option", "gain=2")
    out = one_line_error(res, 1)
    assert "failed to build: TypeError" in out and "has no option" not in out


def test_preset_table_gives_controller_options(tmp_path):
    from vmorals_cli.pipeline import plan

    steps = plan(Project(tmp_path), {"collect": {"controller_options": {"cutoff": 0.5}}}, ["collect"], None)
    assert steps[0].config.controller_options == {"cutoff": 0.5}


# ----------------------------------------------------------------------------------- callbacks and executors
def test_library_run_is_silent_and_reports_through_callbacks(tmp_path, capsys):
    from vmorals_cli.callbacks import Callbacks
    from vmorals_cli.collect import CollectConfig, run

    class Recorder(Callbacks):
        def __init__(self):
            self.notes, self.tasks, self.advanced = [], [], 0

        def note(self, message):
            self.notes.append(message)

        def task(self, description, total, **fields):
            import contextlib

            from vmorals_cli.callbacks import Task

            rec = self
            self.tasks.append((description, total))

            class T(Task):
                def advance(self, n=1, **f):
                    rec.advanced += n

            return contextlib.nullcontext(T())

    cfg = CollectConfig(env="pendulum", n=3, steps=4, size=16)
    run(Project(tmp_path), cfg)
    assert capsys.readouterr().err == ""
    Project(tmp_path).traj_path(2).unlink()
    cb = Recorder()
    run(Project(tmp_path), cfg, cb)
    assert cb.notes == ["resuming: 2 of 3 trajectories already collected"]
    assert cb.tasks == [("collect pendulum/lqr", 1)] and cb.advanced == 1


def _square(x):
    return x * x


_CLOSED = []


def _closed():
    _CLOSED.append(True)


def test_executors():
    from vmorals_cli.executors import ProcessPoolExecutor, SerialExecutor, make_executor

    assert isinstance(make_executor(1), SerialExecutor)
    assert isinstance(make_executor(2), ProcessPoolExecutor) and make_executor(2).workers == 2
    with SerialExecutor() as ex:
        assert list(ex.map_unordered(None, (), _square, [1, 2, 3], _closed)) == [1, 4, 9]
    assert _CLOSED == [True]
    with SerialExecutor() as ex:  # left unfinished: closing the executor ends it (and runs fn_close)
        it = ex.map_unordered(None, (), _square, [1, 2, 3], _closed)
        assert next(it) == 1
    assert _CLOSED == [True, True]


def test_success_held_marks_a_label_that_is_only_the_phase_of_a_spin(tmp_path, monkeypatch):
    """A pendulum spinning freely through the top: `upright:theta:0.3` of the final state is a success by phase
    only (no two consecutive states of a success are both in the window), so success_held is 0 and collect says so in
    one line; the LQR holding the pendulum at the top keeps every success held; `alive` has no such figure."""
    (tmp_path / "spin_env.py").write_text(
        "import numpy as np\nfrom vmorals_cli.envs.pendulum import PendulumEnv\n\n"
        "class Spinning(PendulumEnv):\n    default_steps = 10\n"
        "    def sample_initial_state(self, rng):\n        return np.array([0.0, rng.uniform(10.0, 14.0)])\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    res = cli("-p", tmp_path / "spin", "collect", "--env", "spin_env:Spinning", "--controller", "zero", "--success",
              "upright:theta:0.3", "-n", 30, "--size", 16, "--no-progress")
    assert res.exit_code == 0, res.output
    figures = Project(tmp_path / "spin").record("data")["figures"]
    assert 0 < figures["success_fraction"] < 1 and figures["success_held"] == 0.0
    assert "0% of the successes stay" in res.output and "fewer than their last 2 states" in " ".join(res.output.split())
    res = cli("-p", tmp_path / "lqr", "collect", "--env", "pendulum", "-n", 6, "--steps", 20, "--size", 16,
              "--no-progress")
    assert res.exit_code == 0, res.output
    figures = Project(tmp_path / "lqr").record("data")["figures"]
    assert figures["success_fraction"] > 0 and figures["success_held"] == 1.0
    assert "successes stay" not in res.output


def test_held_fraction_counts_the_last_states_of_successes_only():
    from vmorals_cli.success import held_fraction, held_steps, held_warning

    assert held_steps(100) == 20 and held_steps(3) == 2
    up = lambda s: abs(s[0]) < 0.1  # noqa: E731
    held = np.zeros((11, 1))  # in the goal all along
    passing = np.zeros((11, 1))
    passing[3:-1, 0] = 1.0  # in the goal, out, and back for the last state only: a pass through the goal
    late = np.ones((11, 1))
    late[-1, 0] = 0.0  # reaches the goal on the last state, for the first time: held
    never = np.ones((11, 1))  # a failure: not counted
    assert held_fraction([held, passing, late, never], [1, 1, 1, 0], up, 10) == round(2 / 3, 4)
    assert held_fraction([never], [0], up, 10) is None
    assert held_warning(0.5, 10) is not None and held_warning(0.95, 10) is None and held_warning(None, 10) is None


def test_phase_hint_only_when_the_successes_are_not_held():
    from vmorals_cli.success import phase_hint

    assert phase_hint({"success_held": 0.009}).startswith("; only 1% of the data's successes stay in the goal")
    assert phase_hint({"success_held": 0.95}) == "" and phase_hint({"success_held": None}) == "" and phase_hint({}) == ""
