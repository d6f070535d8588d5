"""`vmorals collect`: roll out a controller in an environment into per-trajectory files (resumable)."""

from __future__ import annotations

from typing import List, Optional

import typer

from .common import callbacks_of, command_errors, console, print_kv_table, project_of


@command_errors
def collect(
    ctx: typer.Context,
    env: str = typer.Option("pendulum", "--env", "-e", help="Environment name (see `vmorals envs`) or package.module:Class."),
    controller: Optional[str] = typer.Option(
        None, "--controller", "-c", help="Controller name (see `vmorals controllers`) or package.module:attr.",
        show_default="the env's default",
    ),
    controller_option: Optional[List[str]] = typer.Option(
        None, "--controller-option", metavar="KEY=VALUE",
        help="An option of the controller (repeatable; the value is read as TOML: 0.5, [1, 0.8], false), e.g. "
        "cutoff=0.5. Part of the dataset's identity. See `vmorals controllers`.",
    ),
    n: int = typer.Option(200, "-n", "--n", help="Number of trajectories."),
    steps: Optional[int] = typer.Option(None, "--steps", help="Control steps per trajectory.", show_default="the env's default"),
    size: int = typer.Option(64, "--size", help="Frame size in pixels (square)."),
    workers: int = typer.Option(1, "--workers", "-w", help="Worker processes."),
    seed: int = typer.Option(0, "--seed", help="Base seed of the initial states."),
    force: bool = typer.Option(False, "--force", help="Replace an existing dataset made with other parameters."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar on stderr."),
) -> None:
    """Collect labelled image trajectories (frames, states, actions, label, seed) into data/."""
    from ..collect import CollectConfig, parse_controller_options, run

    cfg = CollectConfig(
        env=env, controller=controller, controller_options=parse_controller_options(controller_option or []), n=n,
        steps=steps, size=size, workers=workers, seed=seed, force=force,
    )
    project = project_of(ctx)
    report(project, run(project, cfg, progress_callbacks(ctx, progress)))
    console.print("next: vmorals mask", highlight=False)


def progress_callbacks(ctx: typer.Context, progress: bool):
    """The command's callbacks; ``--no-progress`` drops the bars and keeps the notes."""
    cb = callbacks_of(ctx)
    cb.progress = progress
    return cb


def report(project, rec: dict) -> None:
    """Print the summary table of a collect (or import) record."""
    f = rec["figures"]
    p = rec["params"]
    options = ", ".join(f"{k}={v}" for k, v in (p.get("controller_options") or {}).items())
    print_kv_table(
        f"collect {p['env']} / {p['controller']}" + (f" ({options})" if options else ""),
        [
            ("trajectories", f["trajectories"]),
            ("frames", f["frames"]),
            ("success fraction", f["success_fraction"]),
            ("collected now / resumed", f"{f['collected']} / {f['resumed']}"),
            ("frames/s", f["frames_per_s"] if f["frames_per_s"] is not None else "-"),
        ],
    )
