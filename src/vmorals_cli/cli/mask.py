"""`vmorals mask`: binary masks of the system from the collected frames, plus masks/preview.png."""

from __future__ import annotations

import dataclasses

import typer

from ..masking import MaskConfig
from .collect import PROGRESS
from .common import callbacks_of, print_kv_table, project_of
from .options import config_command, extra_option

OTSU = extra_option("otsu", False, "--otsu", help="Choose the threshold per frame with Otsu's method instead "
                    "(threshold None).")


@config_command(MaskConfig, extra=(OTSU, PROGRESS))
def mask(ctx: typer.Context, cfg: MaskConfig, otsu: bool, progress: bool) -> None:
    """Segment the system from the background in every frame of data/ into masks/ (and masks/preview.png)."""
    from ..masking import run

    if otsu:
        cfg = dataclasses.replace(cfg, threshold=None)
    project = project_of(ctx)
    report(project, run(project, cfg, callbacks_of(ctx, progress=progress)))


def report(project, rec: dict) -> None:
    """Print the summary table of a mask record."""
    f = rec["figures"]
    print_kv_table(
        "mask",
        [
            ("method", f.get("method", "colour")),
            ("trajectories", f["trajectories"]),
            ("frames", f["frames"]),
            ("mean foreground fraction", f["mean_foreground_fraction"]),
            ("empty masks", f["empty_masks"]),
            ("preview", project.relpath(project.path("mask_preview"))),
        ],
    )
