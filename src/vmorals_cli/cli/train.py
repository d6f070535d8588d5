"""`vmorals train`: learn the latent space (V-MORALS on masks, or MORALS on states) and encode every stack."""

from __future__ import annotations

import typer

from ..train import TrainConfig
from .common import callbacks_of, err_console, print_kv_table, project_of
from .options import config_command


@config_command(TrainConfig)
def train(ctx: typer.Context, cfg: TrainConfig) -> None:
    """Train the encoder, decoder and latent dynamics on (stack at k, stack at k+τ) pairs; resumes from the
    checkpoint; writes losses, plots, the checkpoint and the latents of every stack."""
    from ..train import run

    project = project_of(ctx)
    report(project, run(project, cfg, callbacks_of(ctx)))


def report(project, rec: dict) -> None:
    """Print the summary table of a train record."""
    fig = rec["figures"]
    model = rec["params"]["model"]
    if "stopped" in fig:
        # two short lines, word-wrapped by rich when the terminal is narrower (never cut inside a word)
        err_console.print(f"note: {fig['stopped']}", highlight=False, markup=False)
        err_console.print("note: run the same command to continue training", highlight=False, markup=False)
    rows = [("model", model), ("epochs", fig.get("epochs")), ("device", rec["device"])]
    rows += [(k, v) for k, v in fig.items() if k.startswith(("train_", "val_"))]
    rows += [("pairs/s", fig.get("pairs_per_s")), ("split", f"{rec['split']['train']} train / {rec['split']['val']} val")]
    rows += [("outputs", project.relpath(project.model_dir(model)))]
    print_kv_table("train", rows)
