"""`vmorals roa`: basins of the attractors, success attractors, ROA and Morse graph plots."""

from __future__ import annotations

import typer

from .common import command_errors, print_kv_table, project_of


@command_errors
def roa(
    ctx: typer.Context,
    model: str = typer.Option("vmorals", "--model", "-m", help="Trained model (models/<model>/)."),
    labels_from: str = typer.Option("train", "--labels-from", help="Final stacks labelling the attractors: train|val."),
    plot: bool = typer.Option(True, "--plot/--no-plot", help="Write roa.png and morse_graph.png."),
    terminals: str = typer.Option(
        "auto", "--terminals", help="Where paths end: attractors, data (also Morse sets holding > 5% of the final "
        "latents) or auto (graph --select's choice, else attractors)."),
) -> None:
    """Regions of attraction of the Morse graph's attractors, and which of them mean success."""
    from ..roa import RoaConfig, run

    project = project_of(ctx)
    report(project, run(project, RoaConfig(model=model, labels_from=labels_from, plot=plot, terminals=terminals)))


def report(project, rec: dict) -> None:
    """Print the summary table of a roa record."""
    f = rec["figures"]
    model = rec["params"]["model"]
    rows = [("attractors", f["attractors"]), ("terminal sets", f.get("terminals", f["attractors"])),
            ("success terminal sets", f.get("success_terminals", f["success_attractors"])),
            ("ambiguous cells", f["ambiguous_cells"]), ("cells reaching no attractor", f["cells_without_attractor"]),
            ("final latents in no basin", f["unassigned_final_latents"])]
    rows += [("wrote", k) for k in rec["outputs"]]
    print_kv_table(f"Regions of attraction of model '{model}'", rows)
