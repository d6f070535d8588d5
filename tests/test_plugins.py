"""Plugins the way a user adds them: the example package installed (pip --target), and module:attr specs."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest
from typer.testing import CliRunner

from vmorals_cli.cli.app import app
from vmorals_cli.data import load_trajectory
from vmorals_cli.project import Project

runner = CliRunner()
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "plugin_controller"
SMALL = ["-n", "2", "--steps", "4", "--size", "16", "--no-progress"]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    target = tmp_path_factory.mktemp("site")
    build = tmp_path_factory.mktemp("src")
    import shutil

    shutil.copytree(EXAMPLE, build / "plugin")  # build outside the repository (no build/ or egg-info left there)
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target", str(target), str(build / "plugin")],
        check=True,
    )
    return target


def test_installed_plugin_is_listed_and_collects(installed, tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(installed))
    res = runner.invoke(app, ["controllers", "--env", "pendulum"])
    assert res.exit_code == 0 and "pd" in res.output and "vmorals-pd-plugin" in res.output, res.output
    assert "kp, kd" in res.output and "cutoff" in res.output, res.output  # the options of pd and of lqr
    res = runner.invoke(app, ["-p", str(tmp_path), "collect", "--env", "pendulum", "--controller", "pd", *SMALL])
    assert res.exit_code == 0, res.output
    assert Project(tmp_path).record("data")["params"]["controller"] == "pd"
    res = runner.invoke(app, ["-p", str(tmp_path), "mask", "--size", "8", "--no-progress"])
    assert res.exit_code == 0, res.output
    # qualified to pendulum: not offered for cartpole
    res = runner.invoke(app, ["-p", str(tmp_path / "c"), "collect", "--env", "cartpole", "--controller", "pd", *SMALL])
    assert res.exit_code != 0 and "unknown controller" in res.output


def test_module_attr_spec(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLE / "src"))
    res = runner.invoke(
        app, ["-p", str(tmp_path), "collect", "--env", "pendulum", "--controller", "vmorals_pd_plugin.pd:PendulumPD", *SMALL]
    )
    assert res.exit_code == 0, res.output
    assert load_trajectory(Project(tmp_path).traj_path(1)).frames.shape == (5, 16, 16, 3)
    # a plugin's own options: factory(env, kp=...)
    res = runner.invoke(app, ["-p", str(tmp_path / "kp"), "collect", "--env", "pendulum", "--controller",
                              "vmorals_pd_plugin.pd:PendulumPD", "--controller-option", "kp=0.5", *SMALL])
    assert res.exit_code == 0, res.output
    assert Project(tmp_path / "kp").record("data")["params"]["controller_options"] == {"kp": 0.5}
    a0 = load_trajectory(Project(tmp_path).traj_path(0))
    a1 = load_trajectory(Project(tmp_path / "kp").traj_path(0))
    np.testing.assert_allclose(a1.actions[0], np.clip(-0.5 * a1.states[0, 0] - 1.5 * a1.states[0, 1], -1, 1), atol=1e-6)
    assert not np.allclose(a0.actions, a1.actions)


def _module(tmp_path, monkeypatch, name, body):
    (tmp_path / f"{name}.py").write_text(textwrap.dedent(body))
    monkeypatch.syspath_prepend(str(tmp_path))


def test_plugin_env_by_spec_and_bad_plugins(tmp_path, monkeypatch):
    _module(tmp_path, monkeypatch, "my_plugins", """
        import numpy as np
        from vmorals_cli.envs.pendulum import PendulumEnv

        class NarrowPendulum(PendulumEnv):
            default_steps = 3
            def sample_initial_state(self, rng):
                return np.array([rng.uniform(-0.01, 0.01), 0.0])

        class Wild:
            def __init__(self, env):
                pass
            def reset(self, state):
                pass
            def act(self, obs, frame=None):
                return np.array([5.0])
    """)
    _module(tmp_path, monkeypatch, "broken_plugin", "import not_a_module_anywhere\n")
    proj = tmp_path / "p"
    res = runner.invoke(app, ["-p", str(proj), "collect", "--env", "my_plugins:NarrowPendulum", "-n", "2", "--size", "16", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert Project(proj).record("data")["figures"]["success_fraction"] == 1.0  # starts at the top: LQR holds it
    for ctrl, needle in (("my_plugins:Wild", "outside the action space"), ("broken_plugin:X", "failed to import"),
                         ("my_plugins:Nope", "no attribute")):
        res = runner.invoke(app, ["-p", str(tmp_path / "q"), "collect", "--controller", ctrl, *SMALL])
        assert res.exit_code != 0 and needle in res.output and "Traceback" not in res.output, res.output
        assert len(res.output.strip().splitlines()) == 1
        assert ctrl in res.output
        assert Project(tmp_path / "q").trajectory_indices() == []


def test_bad_controller_with_workers_fails_fast(tmp_path, monkeypatch):
    _module(tmp_path, monkeypatch, "boom_plugin", """
        class Boom:
            def __init__(self, env):
                raise RuntimeError("no gains")
    """)
    res = runner.invoke(app, ["-p", str(tmp_path / "q"), "collect", "--controller", "boom_plugin:Boom", "--workers", "2", *SMALL])
    assert res.exit_code != 0 and "failed to build" in res.output and "no gains" in res.output


def test_installed_encoder_plugin_trains_and_loads(installed, tmp_path, monkeypatch):
    """An encoder/decoder pair registered in the entry point group vmorals.encoders: `train --encoder flat`, and
    the checkpoint loads again by its name."""
    from test_train import FAST, make_project

    from vmorals_cli.artifacts import load_model

    monkeypatch.syspath_prepend(str(installed))
    proj = make_project(tmp_path / "p")
    res = runner.invoke(app, ["-p", str(proj.root), "train", "--encoder", "flat", "--latent-dim", "2", *FAST])
    assert res.exit_code == 0, res.output
    assert proj.record("train:vmorals")["params"]["encoder"] == "flat"
    net, meta = load_model(proj, "vmorals")
    assert meta["spec"]["encoder"] == "flat" and type(net.encoder).__name__ == "FlatEncoder"
    bad = runner.invoke(app, ["-p", str(proj.root), "train", "--encoder", "nosuch", "--model", "other", *FAST])
    assert bad.exit_code == 2 and "unknown encoder 'nosuch'" in bad.output and "flat" in bad.output
