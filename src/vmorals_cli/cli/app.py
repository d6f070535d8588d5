"""The `vmorals` Typer application: global options in the callback, one module per command."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .. import __version__
from ..project import Project
from . import collect, export_dot, graph, importer, listing, mask, policy, predict, report, roa, run, score, status, train
from ..distributed import launched
from .common import AppState, fail

app = typer.Typer(
    name="vmorals",
    help="Regions of attraction of a controlled system from camera images alone (V-MORALS), "
    "with the state-based MORALS as a reference.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"vmorals {__version__}")
        raise typer.Exit()


@app.callback()
def main_callback(
    ctx: typer.Context,
    project: Path = typer.Option(
        Path("."), "--project", "-p", help="Project directory (created if needed).", show_default="current directory"
    ),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="More detail in the output."),
    version: Optional[bool] = typer.Option(
        None, "--version", callback=_version, is_eager=True, help="Show the version and exit."
    ),
) -> None:
    if launched() and ctx.invoked_subcommand != "train":  # N copies of another stage would write the same files
        fail(f"only `vmorals train` runs under torchrun (RANK, WORLD_SIZE and LOCAL_RANK are set here): run "
             f"`vmorals {ctx.invoked_subcommand}` without torchrun", 2)
    ctx.obj = AppState(project=Project(project), verbose=verbose)


app.command("collect")(collect.collect)
app.command("import")(importer.import_data)
app.command("mask")(mask.mask)
app.command("train")(train.train)
app.command("graph")(graph.graph)
app.command("roa")(roa.roa)
app.command("score")(score.score)
app.command("predict")(predict.predict)
app.command("export-dot")(export_dot.export_dot)
app.command("report")(report.report)
app.command("run")(run.run)
app.command("status")(status.status)
app.command("envs")(listing.envs)
app.command("controllers")(listing.controllers)
app.add_typer(policy.app, name="policy")


def main() -> None:
    app()
