"""`vmorals train`: learn the latent space (V-MORALS on masks, or MORALS on states) and encode every stack."""

from __future__ import annotations

import typer

from ..distributed import env_rank, launched, leave
from ..errors import VmoralsError
from ..train import TrainConfig
from .common import callbacks_of, err_console, print_kv_table, project_of
from .options import config_command


@config_command(TrainConfig)
def train(ctx: typer.Context, cfg: TrainConfig) -> None:
    """Train the encoder, decoder and latent dynamics on (stack at k, stack at k+τ) pairs; resumes from the
    checkpoint; writes losses, plots, the checkpoint and the latents of every stack. Under `torchrun
    --nproc-per-node N -m vmorals_cli train ...`: distributed data parallel, --batch-size the global batch."""
    from ..train import run

    project = project_of(ctx)
    if env_rank() != 0:  # under torchrun rank 0 alone prints (progress, the table, the error line)
        try:
            run(project, cfg, None)
        except VmoralsError as exc:
            if getattr(ctx.find_root().obj, "verbose", False):
                err_console.print(f"rank {env_rank()}: {exc}", highlight=False, markup=False, soft_wrap=True)
            raise typer.Exit(exc.exit_code)
        leave(0)
    report(project, run(project, cfg, callbacks_of(ctx)))
    if launched():
        leave(0)


def report(project, rec: dict) -> None:
    """Print the summary table of a train record."""
    fig = rec["figures"]
    model = rec["params"]["model"]
    if "stopped" in fig:
        # two short lines, word-wrapped by rich when the terminal is narrower (never cut inside a word)
        err_console.print(f"note: {fig['stopped']}", highlight=False, markup=False)
        err_console.print("note: run the same command to continue training", highlight=False, markup=False)
    rows = [("model", model), ("epochs", fig.get("epochs")), ("device", rec["device"])]
    if rec.get("distributed"):
        d = rec["distributed"]
        rows += [("ddp", f"{d['world_size']} processes ({d['backend']}), global batch {d['global_batch']} = "
                         f"{d['batch_per_process']} per process")]
    rows += [(k, v) for k, v in fig.items() if k.startswith(("train_", "val_"))]
    rows += [("pairs/s", fig.get("pairs_per_s")), ("split", f"{rec['split']['train']} train / {rec['split']['val']} val")]
    rows += [("outputs", project.relpath(project.model_dir(model)))]
    print_kv_table("train", rows)
