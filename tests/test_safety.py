"""Nothing runs from a file (issue 13, items 1 and 2): a checkpoint is loaded with weights_only=True, a name read back
from a project is matched against the registry and never imported, `python -m vmorals_cli` does not import modules
from the current directory. Each test plants a payload that would create a marker file if it ran."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

import tiny_project
from vmorals_cli import artifacts, dataset
from vmorals_cli.errors import TrainingError
from vmorals_cli.project import Project


class Payload:
    """Unpickling this runs code: it creates ``marker``."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').close()",))


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    return tiny_project.build(tmp_path_factory.mktemp("safety") / "proj", upto="graph")


@pytest.fixture
def proj(built, tmp_path) -> Project:
    return Project(tiny_project.copy(built, tmp_path / "proj"))


def _one_line_error(res) -> str:
    """The one error line of a failed command (a stage may have printed its opening note before it)."""
    errors = [line for line in res.output.splitlines() if line.startswith("error:")]
    assert res.exit_code != 0, res.output
    assert "Traceback" not in res.output and len(errors) == 1, res.output
    return errors[0]


def _evil_module(folder: Path, name: str, marker: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.py").write_text(f"open({str(marker)!r}, 'w').close()\nclass Env: pass\nPair = (Env, Env)\n")


# ------------------------------------------------------------------------------------------- item 1: checkpoints
def test_the_checkpoint_holds_plain_values_only(proj):
    ck = torch.load(proj.path("checkpoint", "vmorals"), weights_only=True)  # no allowlist needed
    assert ck["format"] == artifacts.CHECKPOINT_FORMAT and ck["epoch"] == 1


def test_a_checkpoint_that_runs_code_is_refused_by_graph_and_train(proj, cli, tmp_path):
    path = proj.path("checkpoint", "vmorals")
    ck = torch.load(path, weights_only=True)
    marker = tmp_path / "MARKER"
    ck["history"] = [Payload(marker)]
    torch.save(ck, path)
    tiny_project.rehash(proj.root)
    for args in (["graph", "--subdiv", "3"], ["train", "--epochs", "2", "--history", "2", "--latent-dim", "2",
                                             "--width", "4", "--hidden", "16", "--batch-size", "16"]):
        line = _one_line_error(cli(*args, project_dir=proj.root))
        assert "objects other than tensors" in line and "--fresh" in line, line
        assert not marker.exists(), f"{args[0]} ran the checkpoint's code"
    assert not marker.exists()


def test_graph_names_train_fresh_for_a_broken_checkpoint(proj, cli):
    proj.path("checkpoint", "vmorals").write_bytes(b"not a checkpoint")
    tiny_project.rehash(proj.root)
    line = _one_line_error(cli("graph", project_dir=proj.root))
    assert "vmorals train --model vmorals --fresh" in line and "pass --fresh" not in line


def test_an_old_checkpoint_with_numpy_norm_arrays_still_loads(proj):
    path = proj.path("checkpoint", "vmorals")
    ck = torch.load(path, weights_only=True)
    ck["norm"] = (np.arange(3.0), np.ones(3, np.float32))  # as versions before 0.2 stored it
    torch.save(ck, path)
    mean, std = artifacts.load_checkpoint(path)["norm"]
    np.testing.assert_array_equal(mean, [0, 1, 2])
    assert std.dtype == np.float64
    ck["norm"] = (np.array([object()], dtype=object), np.ones(1))  # an object array is not a plain array
    torch.save(ck, path)
    with pytest.raises(TrainingError, match="objects other than tensors"):
        artifacts.load_checkpoint(path)


def test_an_encoder_spec_in_a_checkpoint_is_not_imported(proj, cli, tmp_path, monkeypatch):
    marker = tmp_path / "MARKER"
    _evil_module(tmp_path / "site", "evil_encoder_mod", marker)
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    path = proj.path("checkpoint", "vmorals")
    ck = torch.load(path, weights_only=True)
    ck["spec"]["encoder"] = "evil_encoder_mod:Pair"
    torch.save(ck, path)
    tiny_project.rehash(proj.root)
    line = _one_line_error(cli("graph", project_dir=proj.root))
    assert "module:attr" in line
    assert not marker.exists()


# --------------------------------------------------------------------------- item 2: names read from a project
def _manifest_env(proj: Project, env: str) -> None:
    manifest = json.loads(proj.manifest_path.read_text())
    manifest["stages"]["data"]["params"]["env"] = env
    manifest["stages"]["data"].pop("angles", None)  # as a project recorded before 'angles'
    proj.manifest_path.write_text(json.dumps(manifest))


def test_an_env_spec_in_the_manifest_is_not_imported_by_the_angle_fallback(proj, tmp_path, monkeypatch):
    marker = tmp_path / "MARKER"
    _evil_module(tmp_path / "site", "evil_env_mod", marker)
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    _manifest_env(proj, "evil_env_mod:Env")
    assert not dataset.angle_columns(proj, 2).any()
    assert not marker.exists()
    _manifest_env(proj, "pendulum")  # a registered name is still used
    assert dataset.angle_columns(proj, 2).tolist() == [True, False]


def test_an_env_spec_in_the_manifest_is_not_imported_by_run(proj, cli, tmp_path, monkeypatch):
    marker = tmp_path / "MARKER"
    _evil_module(tmp_path / "site", "evil_run_mod", marker)
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    _manifest_env(proj, "evil_run_mod:Env")
    res = cli("run", "--dry-run", project_dir=proj.root)
    assert res.exit_code == 0, res.output
    assert not marker.exists()


def test_a_name_read_from_a_file_is_matched_against_the_registry_only():
    from vmorals_cli import registry
    from vmorals_cli.errors import PluginError

    assert registry.load_recorded(registry.ENV_GROUP, "pendulum", "manifest.json").__name__ == "PendulumEnv"
    with pytest.raises(PluginError, match="module:attr spec: vmorals does not import code named in a project file"):
        registry.load_recorded(registry.ENV_GROUP, "json:loads", "manifest.json")
    with pytest.raises(PluginError, match="is not a name"):
        registry.load_recorded(registry.ENV_GROUP, 3, "manifest.json")


def test_python_m_does_not_import_modules_from_the_current_directory(tmp_path):
    marker = tmp_path / "MARKER"
    # typer is imported by every command: a typer.py in the project folder would shadow it
    (tmp_path / "typer.py").write_text(f"open({str(marker)!r}, 'w').close()\n")
    res = subprocess.run([sys.executable, "-m", "vmorals_cli", "--version"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "vmorals" in res.stdout
    assert not marker.exists()


def test_a_plugin_named_on_the_command_line_is_still_imported(tmp_path):
    """The cwd rule does not stop a plugin the user names: an installed (or PYTHONPATH) module:attr loads."""
    site, marker = tmp_path / "site", tmp_path / "IMPORTED"
    site.mkdir()
    (site / "my_listed_env.py").write_text(textwrap.dedent(f"""
        from vmorals_cli.envs.pendulum import PendulumEnv
        open({str(marker)!r}, "w").close()
        class MyEnv(PendulumEnv):
            pass
    """))
    res = subprocess.run([sys.executable, "-m", "vmorals_cli", "controllers", "--env", "my_listed_env:MyEnv"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(site)})
    assert res.returncode == 0, res.stdout + res.stderr
    assert marker.exists()
