"""`vmorals report`: one self-contained HTML page per model, rendered in headless Chromium (its images load)."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from test_graph_stage import make_project, patched  # noqa: F401  (the bistable dynamics fixture)


def _chromium() -> str | None:
    return shutil.which("chromium-headless-shell") or shutil.which("chromium")


def test_report_shows_the_score_the_graph_and_its_images(cli, patched):  # noqa: F811
    make_project(cli.project)
    assert cli("graph", "--subdiv", "4", "--steps", "3", "--delta", "0.01").exit_code == 0
    assert cli("roa").exit_code == 0
    assert cli("score").exit_code == 0
    r = cli("report")
    assert r.exit_code == 0, r.output
    page = cli.project / "models/vmorals/report.html"
    text = page.read_text()
    for part in ("Score on the val split", "morse_graph_basin_only", "logistic", "knn_5",
                 "Both outcomes are attractors", "Regions of attraction", "data:image/png;base64,"):
        assert part in text, part
    # the fixture has no trained networks: those figures are named with the command that makes them
    assert "not made yet (run <code>vmorals train</code>)" in text
    exe = _chromium()
    if exe is None:
        pytest.skip("no headless Chromium (scripts/setup.sh installs chromium-headless-shell)")
    dom = subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu", "--dump-dom", page.as_uri()],
                         capture_output=True, text=True, timeout=120).stdout
    n = text.count("<img ")
    assert n == 2 and f'data-images-ok="{n}/{n}"' in dom  # the Morse graph and the ROA picture, both decoded


def test_report_before_training_names_the_command(cli):
    r = cli("report")
    assert r.exit_code != 0 and "vmorals train" in r.output and "Traceback" not in r.output
