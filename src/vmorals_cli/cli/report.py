"""`vmorals report`: one self-contained HTML page per model."""

from __future__ import annotations

import typer

from .common import command_errors, console, lock_project


@command_errors
def report(
    ctx: typer.Context,
    model: str = typer.Option("vmorals", "--model", "-m", help="Trained model (models/<model>/)."),
) -> None:
    """Write models/<model>/report.html: score beside the baselines, Morse graph, ROA views, losses, previews."""
    from ..report import write_report

    project = lock_project(ctx)  # it writes report.html, from files a running stage may be replacing
    console.print(f"report: {project.relpath(write_report(project, model))}", highlight=False)
