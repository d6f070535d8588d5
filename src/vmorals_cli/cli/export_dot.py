"""`vmorals export-dot`: the Morse graph as Graphviz DOT on stdout (notes on stderr)."""

from __future__ import annotations

import sys

import typer

from .common import command_errors, err_console, project_of


@command_errors
def export_dot(
    ctx: typer.Context,
    model: str = typer.Option("vmorals", "--model", "-m", help="Trained model (models/<model>/)."),
    full: bool = typer.Option(False, "--full", help="Every Morse set, the trivial ones too (hidden by default)."),
) -> None:
    """Write the Morse graph as DOT to stdout: `vmorals export-dot > mg.dot; dot -Tpng mg.dot -o mg.png`."""
    from ..artifacts import load_morse_graph, load_roa_info
    from ..dot import morse_graph_dot

    project = project_of(ctx)
    project.require("graph", model)
    mg = load_morse_graph(project, model, "export-dot")
    success, terminals, passing = None, None, set()
    info, key = None, f"roa:{model}"
    if project.record(key) is not None and project.state_of(key) == "stale":  # made from an earlier graph
        err_console.print(f"note: the regions of attraction are of an earlier graph, attractors are not marked "
                          f"success/failure: run `{project.rerun_command(key)}` first", markup=False,
                          highlight=False, soft_wrap=True)
    elif project.record(key) is not None:
        project.require("roa", model)  # roa.json as recorded (its hash), else one line
        info = load_roa_info(project, model)
    if info is not None:
        terminals = [int(t) for t in info.get("terminals", info["attractors"])]
        good = set(info.get("success_terminals", info["success_attractors"]))
        success = {t: t in good for t in terminals} if info.get("outcomes", True) else None  # a map, no labels
        passing = {int(t) for t in info.get("labelled_by_passing", {})}
    elif project.record(f"roa:{model}") is None:
        err_console.print("note: no `vmorals roa` yet, attractors are not marked success/failure")
    sys.stdout.write(morse_graph_dot(mg, success, terminals=terminals, full=full, passing=passing))
    sys.stdout.flush()
