"""`vmorals status`: which stages are done, stale or missing, and the stored split."""

from __future__ import annotations

import typer
from rich.table import Table

from .. import stages
from ..artifacts import load_split
from ..errors import DataError
from .common import command_errors, console, project_of


@command_errors
def status(ctx: typer.Context) -> None:
    """Show which stages of the project are done, stale (an upstream stage changed) or missing."""
    project = project_of(ctx)
    rows = project.status()
    table = Table(title=f"vmorals project {project.root}", title_justify="left")
    for col in ("stage", "state", "finished", "duration", "headline"):
        table.add_column(col)
    colours = {"done": "green", "stale": "yellow", "missing": "red"}
    for row in rows:
        rec = row["record"] or {}
        figures = rec.get("figures", {})
        headline = ", ".join(f"{k}={_short(v)}" for k, v in list(figures.items())[:4])
        state = row["state"]
        if state == "missing":
            headline = f"run `{stages.by_key(row['stage']).command}`"
        table.add_row(
            row["stage"],
            f"[{colours[state]}]{state}[/]",
            rec.get("ended", ""),
            f"{rec['duration_s']:.1f}s" if "duration_s" in rec else "",
            headline,
        )
    console.print(table)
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
