"""`vmorals import`: bring recorded frames, videos or state logs into a project (as `collect` would write them)."""

from __future__ import annotations

import dataclasses

import typer

from ..errors import UsageError
from ..importer import ImportConfig
from .common import callbacks_of, err_console, print_kv_table, project_of
from .options import config_command, extra_option

STATES = extra_option("states", False, "--states", help="State files rendered through --env (= --format states).")


@config_command(ImportConfig, extra=(STATES,))
def import_data(ctx: typer.Context, cfg: ImportConfig, states: bool) -> None:
    """Import your own recordings or a published dataset (see docs/import.md for the layouts)."""
    from ..importer import run

    if states:
        if cfg.format not in ("auto", "states"):
            raise UsageError(f"--states contradicts --format {cfg.format}")
        cfg = dataclasses.replace(cfg, format="states")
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
