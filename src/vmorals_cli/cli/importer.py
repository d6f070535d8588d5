"""`vmorals import`: bring recorded frames, videos or state logs into a project (as `collect` would write them)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .common import callbacks_of, command_errors, err_console, print_kv_table, project_of


@command_errors
def import_data(
    ctx: typer.Context,
    source: Path = typer.Argument(..., help="Folder of trajectories: sub-folders of frames, videos, or state CSVs."),
    labels: Optional[Path] = typer.Option(
        None, "--labels", "-l", help="Labels file of 'name,label' lines (1 = success).",
        show_default="SOURCE/labels.csv or labels.txt",
    ),
    fmt: str = typer.Option("auto", "--format", help="Source layout: auto, frames, video or states."),
    states: bool = typer.Option(False, "--states", help="State files rendered through --env (= --format states)."),
    env: Optional[str] = typer.Option(None, "--env", help="Environment that renders state files (e.g. pendulum)."),
    size: int = typer.Option(64, "--size", help="Rendered frame size in pixels (state files)."),
    columns: Optional[str] = typer.Option(
        None, "--columns", help="CSV columns in the env's state order, e.g. 0,1 (state files)."
    ),
    wrap_angles: bool = typer.Option(
        True, "--wrap-angles/--no-wrap-angles", help="Store states with the env's angles wrapped to [-pi, pi)."
    ),
    subsample: int = typer.Option(1, "--subsample", help="Keep every N-th frame / state row."),
    max_trajectories: Optional[int] = typer.Option(
        None, "--max-trajectories", help="Import at most N trajectories (the first in natural name order)."
    ),
    force: bool = typer.Option(False, "--force", help="Replace a different dataset already in the project."),
) -> None:
    """Import your own recordings or a published dataset (see docs/import.md for the layouts)."""
    from ..errors import UsageError
    from ..importer import ImportConfig, run

    if states:
        if fmt not in ("auto", "states"):
            raise UsageError(f"--states contradicts --format {fmt}")
        fmt = "states"
    cfg = ImportConfig(
        source=str(source),
        labels=str(labels) if labels is not None else None,
        format=fmt,
        env=env,
        size=size,
        columns=columns,
        wrap_angles=wrap_angles,
        subsample=subsample,
        max_trajectories=max_trajectories,
        force=force,
    )
    project = project_of(ctx)
    rec = run(project, cfg, callbacks_of(ctx))
    fig = rec["figures"]
    print_kv_table(
        f"import ({fig['format']}) -> {project.relpath(project.data_dir)}",
        [
            ("trajectories", fig["trajectories"]),
            ("frames", fig["frames"]),
            ("success fraction", fig["success_fraction"]),
            ("imported now", fig["imported"]),
            ("already there (skipped)", fig["skipped"]),
        ],
    )
    err_console.print("next: vmorals mask", highlight=False)
