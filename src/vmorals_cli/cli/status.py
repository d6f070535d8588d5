"""`vmorals status`: which stages are done, stale or missing, whether their recorded files are there (with
``--verify``: with the recorded content), and the stored split."""

from __future__ import annotations

import typer
from rich.table import Table
from rich.text import Text

from .. import stages
from ..artifacts import load_split
from ..errors import DataError
from .common import command_errors, console, project_of


@command_errors
def status(
    ctx: typer.Context,
    verify: bool = typer.Option(False, "--verify", help="Also hash every recorded output and compare it with the "
                                "manifest (exit 1 when one differs)."),
) -> None:
    """Show which stages of the project are done, stale (an upstream stage changed) or missing, and whether the
    files they recorded are still there (missing files: the command to run again)."""
    project = project_of(ctx)
    rows = project.status(verify=verify)
    table = Table(title=f"vmorals project {project.root}", title_justify="left")
    for col in ("stage", "state", "finished", "duration", "headline"):
        table.add_column(col)
    colours = {"done": "green", "stale": "yellow", "missing": "red", "missing files": "red", "changed files": "red",
               "stopped": "yellow"}
    for row in rows:
        rec = row["record"] or {}
        figures = rec.get("figures", {})
        headline = ", ".join(f"{k}={_short(v)}" for k, v in list(figures.items())[:4])
        state = row["state"]
        if state == "missing":
            headline = f"run `{stages.by_key(row['stage']).command}`"
        elif state == "stopped":
            headline = f"{figures.get('stopped')}: run `{row['command']}` again to continue"
        elif row["problems"]:
            more = f" (+{len(row['problems']) - 1} more)" if len(row["problems"]) > 1 else ""
            headline = f"{row['problems'][0]}{more}: run `{row['command']}` again"
        table.add_row(
            row["stage"],
            Text(state, style=colours[state]),
            rec.get("ended", ""),
            f"{rec['duration_s']:.1f}s" if "duration_s" in rec else "",
            headline,
        )
    console.print(table)
    for folder in project.interrupted():
        by = "`vmorals mask`" if folder.startswith("masks") else "`vmorals collect --force`, `vmorals import --force`"
        console.print(f"{folder} was left by an interrupted or failed run ({by}): run the same command again to finish "
                      "it", highlight=False, soft_wrap=True)
    for row in rows:
        for problem in row["problems"]:
            console.print(f"{row['stage']}: {problem}: run `{row['command']}` again", highlight=False, soft_wrap=True)
    bad = any(row["problems"] for row in rows)
    if verify and not bad:
        console.print("verified: every recorded output has its recorded content", highlight=False)
    _print_split(project)
    if verify and bad:
        raise typer.Exit(1)


def _print_split(project) -> None:
    if project.split_path.exists():
        try:
            split = load_split(project)
        except DataError as exc:
            console.print(f"split: {exc}", highlight=False)
            return
        tr, va = split.get("train", []), split.get("val", [])
        console.print(
            f"split (by trajectory, seed {split.get('seed')}): {len(tr)} train, {len(va)} validation "
            f"[{project.relpath(project.split_path)}]"
        )
    else:
        console.print("split: not made yet (the first `vmorals train` makes and stores it)")


def _short(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    s = str(v)
    return s if len(s) < 24 else s[:21] + "..."
