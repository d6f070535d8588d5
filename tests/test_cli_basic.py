"""The CLI frame: help, version, global --project, status, one-line errors."""

from __future__ import annotations

from vmorals_cli import __version__


def test_help_lists_every_stage(cli):
    res = cli("--help")
    assert res.exit_code == 0
    for cmd in ("collect", "import", "mask", "train", "graph", "roa", "score", "export-dot", "status", "run"):
        assert cmd in res.output


def test_version(runner):
    from vmorals_cli.cli.app import app

    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0 and __version__ in res.output


def test_status_of_empty_project(cli):
    res = cli("status")
    assert res.exit_code == 0, res.output
    assert "missing" in res.output and "vmorals collect" in res.output


def test_status_with_invalid_manifest_is_one_line(cli):
    cli.project.mkdir(parents=True)
    (cli.project / "manifest.json").write_text("{oops")
    res = cli("status")
    assert res.exit_code != 0
    assert "not valid JSON" in res.output
    assert "Traceback" not in res.output
