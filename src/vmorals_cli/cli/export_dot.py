"""`vmorals export-dot`: the Morse graph as Graphviz DOT on stdout (notes on stderr)."""

from __future__ import annotations

import sys

import typer

from .common import command_errors, err_console, project_of


@command_errors
def export_dot(
    ctx: typer.Context,
    model: str = typer.Option("vmorals", "--model", "-m", help="Trained model (models/<model>/)."),
) -> None:
    """Write the Morse graph as DOT to stdout: `vmorals export-dot > mg.dot; dot -Tpng mg.dot -o mg.png`."""
    from ..dot import morse_graph_dot
    from ..fileio import read_json

    project = project_of(ctx)
    project.require("graph", model)
    mg = read_json(project.stage_dir("graph", model) / "morse_graph.json", "Morse graph")
    success, terminals = None, None
    roa_json = project.stage_dir("roa", model) / "roa.json"
    if project.record(f"roa:{model}") is not None and roa_json.exists():
        info = read_json(roa_json, "regions of attraction")
        terminals = [int(t) for t in info.get("terminals", info["attractors"])]
        good = set(info.get("success_terminals", info["success_attractors"]))
        success = {t: t in good for t in terminals}
    else:
        err_console.print("note: no `vmorals roa` yet, attractors are not marked success/failure")
    sys.stdout.write(morse_graph_dot(mg, success, terminals=terminals))
    sys.stdout.flush()
