"""`vmorals mask`: binary masks of the system from the collected frames, plus masks/preview.png."""

from __future__ import annotations

from typing import Optional

import typer

from ..errors import UsageError
from .collect import progress_callbacks
from .common import command_errors, print_kv_table, project_of


def _ints(text: Optional[str], n: int, option: str) -> Optional[tuple[int, ...]]:
    if text is None:
        return None
    try:
        vals = tuple(int(v) for v in text.replace(" ", "").split(","))
    except ValueError:
        vals = ()
    if len(vals) != n:
        raise UsageError(f"{option} takes {n} comma-separated integers, got {text!r}")
    return vals


@command_errors
def mask(
    ctx: typer.Context,
    size: int = typer.Option(32, "--size", help="Mask size in pixels (square)."),
    noise: float = typer.Option(0.0, "--noise", help="Gaussian noise sigma added to the RGB frames first, 0-255 units."),
    denoise: bool = typer.Option(False, "--denoise", help="Median-filter before and keep large components after segmenting."),
    threshold: float = typer.Option(40.0, "--threshold", help="Colour distance to the background (0-255) above which a pixel is the system."),
    otsu: bool = typer.Option(False, "--otsu", help="Choose the threshold per frame with Otsu's method instead."),
    background: Optional[str] = typer.Option(None, "--background", help="Background colour R,G,B (0-255).", show_default="median of the frame border"),
    hsv_range: Optional[str] = typer.Option(None, "--hsv-range", help="Foreground HSV range h0,s0,v0,h1,s1,v1 (OpenCV units, H 0-179)."),
    crop: Optional[str] = typer.Option(None, "--crop", help="Crop box x0,y0,x1,y1 in frame pixels, applied first."),
    seed: int = typer.Option(0, "--seed", help="Seed of the image noise."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar on stderr."),
) -> None:
    """Segment the system from the background in every frame of data/ into masks/ (and masks/preview.png)."""
    from ..masking import MaskConfig, run

    cfg = MaskConfig(
        size=size, noise=noise, denoise=denoise, threshold=None if otsu else threshold,
        background=_ints(background, 3, "--background"), hsv_range=_ints(hsv_range, 6, "--hsv-range"),
        crop=_ints(crop, 4, "--crop"), seed=seed,
    )
    project = project_of(ctx)
    report(project, run(project, cfg, progress_callbacks(ctx, progress)))


def report(project, rec: dict) -> None:
    """Print the summary table of a mask record."""
    f = rec["figures"]
    print_kv_table(
        "mask",
        [
            ("trajectories", f["trajectories"]),
            ("frames", f["frames"]),
            ("mean foreground fraction", f["mean_foreground_fraction"]),
            ("empty masks", f["empty_masks"]),
            ("preview", project.relpath(project.path("mask_preview"))),
        ],
    )
