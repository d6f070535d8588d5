"""`vmorals graph`: the cell graph of g = LD^R, its Morse sets and Morse graph."""

from __future__ import annotations

from typing import Optional

import typer

from .common import callbacks_of, command_errors, err_console, print_kv_table, project_of


@command_errors
def graph(
    ctx: typer.Context,
    model: str = typer.Option("vmorals", "--model", "-m", help="Trained model (models/<model>/)."),
    subdiv: int = typer.Option(6, "--subdiv", "-k", help="K: 2^K cells per axis."),
    steps: int = typer.Option(12, "--steps", "-r", help="R: the map is g = LD^R."),
    delta: Optional[float] = typer.Option(None, "--delta", help="Padding δ by hand (else from the Lipschitz estimate)."),
    lipschitz_factor: float = typer.Option(1.0, "--lipschitz-factor", help="δ = factor · L · half cell diagonal."),
    lipschitz_quantile: float = typer.Option(
        0.5, "--lipschitz-quantile", help="L = this quantile of the adjacent-vertex ratios (1 = max, conservative)."),
    domain: str = typer.Option("unit", "--domain", help="'unit' = [-1,1]^d, 'data' = the latents' box + margin."),
    batch_size: int = typer.Option(65536, "--batch-size", help="Vertices per call of LD."),
    device: str = typer.Option("cpu", "--device", help="Torch device for LD."),
    engine: str = typer.Option("vmorals", "--engine", help="'vmorals' (numpy + scipy) or 'cmgdb'."),
    max_memory_gb: Optional[float] = typer.Option(None, "--max-memory-gb", help="Refuse grids needing more."),
    select: bool = typer.Option(
        False, "--select/--no-select", help="Choose subdiv, steps, δ and the labelling rules by F1 on the TRAINING "
        "trajectories (every candidate is built; see docs/graph.md)."),
    select_subdiv: str = typer.Option("", "--select-subdiv", help="Candidates, e.g. 4,5,6 (default K+1 .. K-3)."),
    select_steps: str = typer.Option("", "--select-steps", help="Candidates, e.g. 3,6,12,24 (default 1, 2, R/4, R/2, R, 2R, 4R)."),
    select_metric: str = typer.Option(
        "f1", "--select-metric", help="What ranks the candidates on the training split: f1, mcc (Matthews) or "
        "balanced (balanced accuracy)."),
) -> None:
    """Build the cell graph over the valid cells and its Morse graph."""
    from ..graph import GraphConfig, run

    cfg = GraphConfig(model=model, subdiv=subdiv, steps=steps, delta=delta, lipschitz_factor=lipschitz_factor,
                      lipschitz_quantile=lipschitz_quantile,
                      domain=domain, batch_size=batch_size, device=device, engine=engine, max_memory_gb=max_memory_gb,
                      select=select, select_subdiv=select_subdiv, select_steps=select_steps,
                      select_metric=select_metric)
    cfg.check()
    if select:
        err_console.print("graph: choosing subdiv, steps, δ and the labelling rules on the training trajectories")
    else:
        err_console.print(f"graph: {2 ** subdiv} cells per axis, g = LD^{steps}, engine {engine}")
    report(project_of(ctx), run(project_of(ctx), cfg, callbacks_of(ctx)))


def report(project, rec: dict) -> None:
    """Print the summary table of a graph record."""
    f = rec["figures"]
    model = rec["params"]["model"]
    rows = [("cells", f["cells"]), ("valid cells", f["valid_cells"]), ("vertices", f["vertices"]),
            ("edges", f["edges"]), ("Morse sets", f["morse_sets"]), ("attractors", f["attractors"]),
            ("L (estimate)", f["lipschitz"]), ("δ", f["delta"]), ("cells leaving the grid", f["cells_leaving_grid"]),
            ("cells leaving the valid cells", f["cells_leaving_valid"])]
    if "selected_subdiv" in f:
        rows += [("selected subdiv / steps / δ", f"{f['selected_subdiv']} / {f['selected_steps']} / {f['selected_delta']}"),
                 ("selected on train: F1", f["selected_train_f1"])]
        if f.get("selected_metric", "f1") != "f1":
            rows.append((f"selected on train: {f['selected_metric']}", f["selected_train_score"]))
    rows += [(f"time {k} (s)", v) for k, v in rec["timings_s"].items()]
    print_kv_table(f"Morse graph of model '{model}'", rows)
    if f["attractors"] == 0:
        err_console.print("warning: no attractor; `vmorals roa` will refuse: try more --steps or a larger --delta")
