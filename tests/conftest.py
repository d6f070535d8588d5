"""Shared fixtures. MuJoCo renders headless through EGL."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402
from typer.testing import CliRunner  # noqa: E402


@pytest.fixture
def runner() -> CliRunner:
    return CliRunner()


@pytest.fixture
def cli(runner, tmp_path):
    """Invoke `vmorals -p <tmp project> ARGS...`; returns the click Result."""
    from vmorals_cli.cli.app import app

    project = tmp_path / "proj"

    def invoke(*args: str, project_dir=None):
        return runner.invoke(app, ["--project", str(project_dir or project), *args])

    invoke.project = project
    return invoke
