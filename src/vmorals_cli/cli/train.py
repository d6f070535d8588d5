"""`vmorals train`: learn the latent space (V-MORALS on masks, or MORALS on states) and encode every stack."""

from __future__ import annotations

from typing import Optional

import typer

from .common import callbacks_of, command_errors, err_console, print_kv_table, project_of


@command_errors
def train(
    ctx: typer.Context,
    observations: str = typer.Option("image", "--observations", help="image (V-MORALS, masks) or state (MORALS)."),
    model: Optional[str] = typer.Option(
        None, "--model", help="Model name (folder models/NAME).", show_default="vmorals for images, morals for states"
    ),
    latent_dim: int = typer.Option(3, "--latent-dim", "-d", help="Latent dimension d."),
    history: int = typer.Option(3, "--history", help="Masks per stack h (1 for states)."),
    tau: int = typer.Option(1, "--tau", help="Frames between the two stacks of a pair."),
    rollout: int = typer.Option(
        1, "--rollout", help="Dynamics loss over LD^1..LD^m against the stacks at k+τ..k+mτ (1 = the paper)."),
    epochs: int = typer.Option(15, "--epochs", help="Epochs in total (more than done extends a run)."),
    batch_size: int = typer.Option(64, "--batch-size", help="Pairs per batch (half success, half failure)."),
    lr: float = typer.Option(1e-3, "--lr", help="Adam learning rate."),
    w_recon: float = typer.Option(1.0, "--w-recon", help="λ1: reconstruction loss weight."),
    w_dynamics: float = typer.Option(1.0, "--w-dynamics", help="λ2: latent dynamics loss weight."),
    w_recon_pred: float = typer.Option(1.0, "--w-recon-pred", help="λ3: reconstruction-of-prediction weight."),
    w_contrast: float = typer.Option(0.1, "--w-contrast", help="λ4: contrastive loss weight."),
    margin: float = typer.Option(1.0, "--margin", help="m: inter-class margin (squared latent distance)."),
    width: int = typer.Option(16, "--width", help="First conv layer channels (MLP units for states)."),
    hidden: int = typer.Option(128, "--hidden", help="Units of the linear layers and the dynamics MLP."),
    dyn_layers: int = typer.Option(2, "--dyn-layers", help="Hidden layers of the latent dynamics MLP."),
    seed: int = typer.Option(0, "--seed", help="Seed of weights and batches (and of a new split)."),
    val_fraction: Optional[float] = typer.Option(
        None, "--val-fraction", help="Validation share of a new split.", show_default="0.2, or the stored split's"
    ),
    split_seed: Optional[int] = typer.Option(
        None, "--split-seed", help="Seed of a new split.", show_default="--seed, or the stored split's"
    ),
    resplit: bool = typer.Option(False, "--resplit", help="Replace the stored split (retrains from scratch)."),
    fresh: bool = typer.Option(False, "--fresh", help="Ignore an existing checkpoint and start again."),
    device: str = typer.Option("auto", "--device", help="auto, cpu or cuda."),
    threads: int = typer.Option(0, "--threads", help="CPU threads (0: all cores, at most 8)."),
    max_minutes: float = typer.Option(0.0, "--max-minutes", help="Stop cleanly after this much training (0: none)."),
) -> None:
    """Train the encoder, decoder and latent dynamics on (stack at k, stack at k+τ) pairs; resumes from the
    checkpoint; writes losses, plots, the checkpoint and the latents of every stack."""
    from .. import train as stage

    project = project_of(ctx)
    cfg = stage.TrainConfig(
        model=model or "",
        observations=observations,
        latent_dim=latent_dim,
        history=history,
        tau=tau,
        rollout=rollout,
        epochs=epochs,
        batch_size=batch_size,
        lr=lr,
        w_recon=w_recon,
        w_dynamics=w_dynamics,
        w_recon_pred=w_recon_pred,
        w_contrast=w_contrast,
        margin=margin,
        width=width,
        hidden=hidden,
        dyn_layers=dyn_layers,
        seed=seed,
        val_fraction=val_fraction,
        split_seed=split_seed,
        resplit=resplit,
        fresh=fresh,
        device=device,
        threads=threads,
        max_minutes=max_minutes,
    )
    report(project, stage.run(project, cfg, callbacks_of(ctx)))


def report(project, rec: dict) -> None:
    """Print the summary table of a train record."""
    fig = rec["figures"]
    model = rec["params"]["model"]
    if "stopped" in fig:
        err_console.print(f"note: {fig['stopped']}; run the same command to continue training")
    rows = [("model", model), ("epochs", fig.get("epochs")), ("device", rec["device"])]
    rows += [(k, v) for k, v in fig.items() if k.startswith(("train_", "val_"))]
    rows += [("pairs/s", fig.get("pairs_per_s")), ("split", f"{rec['split']['train']} train / {rec['split']['val']} val")]
    rows += [("outputs", project.relpath(project.model_dir(model)))]
    print_kv_table("train", rows)
