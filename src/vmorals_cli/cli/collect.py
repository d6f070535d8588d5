"""`vmorals collect`: roll out a controller in an environment into per-trajectory files (resumable)."""

from __future__ import annotations

import typer

from ..collect import CollectConfig
from .common import callbacks_of, console, print_kv_table, project_of
from .options import config_command, extra_option

#: --progress/--no-progress of the commands that show a progress bar (not a config field: it changes no result).
PROGRESS = extra_option("progress", True, "--progress/--no-progress", help="Show a progress bar on stderr.")


@config_command(CollectConfig, extra=(PROGRESS,))
def collect(ctx: typer.Context, cfg: CollectConfig, progress: bool) -> None:
    """Collect labelled image trajectories (frames, states, actions, label, seed) into data/."""
    from ..collect import run

    project = project_of(ctx)
    report(project, run(project, cfg, callbacks_of(ctx, progress=progress)))
    console.print("next: vmorals mask", highlight=False)


def report(project, rec: dict) -> None:
    """Print the summary table of a collect (or import) record."""
    f = rec["figures"]
    p = rec["params"]
    options = ", ".join(f"{k}={v}" for k, v in (p.get("controller_options") or {}).items())
    rows = [
        ("trajectories", f["trajectories"]),
        ("frames", f["frames"]),
        ("success fraction", f["success_fraction"]),
    ]
    if p.get("success"):
        rows.append(("success rule", p["success"]))
    if f.get("terminated_early") is not None:
        rows.append(("terminated early", f["terminated_early"]))
    if p.get("segmentation") is not None:  # a collect (an import has no such option)
        seg = rec.get("segmentation")
        rows.append(("segmentation masks", f"recorded ({', '.join(seg['bodies'])})" if isinstance(seg, dict) else "not recorded"))
    shift = rec.get("appearance")
    if isinstance(shift, dict):  # collect --appearance / --randomize
        rows.append(("appearance", f"{shift.get('mode')} {shift.get('table')}"))
    rows += [
        ("collected now / resumed", f"{f['collected']} / {f['resumed']}"),
        ("frames/s", f["frames_per_s"] if f["frames_per_s"] is not None else "-"),
    ]
    print_kv_table(f"collect {p['env']} / {p['controller']}" + (f" ({options})" if options else ""), rows)
