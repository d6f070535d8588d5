"""`vmorals graph`: the cell graph of g = LD^R, its Morse sets and Morse graph."""

from __future__ import annotations

import typer

from ..user_map import MapGraphConfig
from .common import callbacks_of, err_console, print_kv_table, project_of
from .options import config_command


@config_command(MapGraphConfig)
def graph(ctx: typer.Context, cfg: MapGraphConfig) -> None:
    """Build the cell graph over the valid cells and its Morse graph (of a trained model, or of your own map with
    --map: docs/graph.md, "your own map")."""
    if cfg.map is not None:
        from ..user_map import run as run_map

        report(project_of(ctx), run_map(project_of(ctx), cfg, callbacks_of(ctx)))
        return
    from ..graph import run

    cfg.check_map()  # the --map options without --map are refused
    report(project_of(ctx), run(project_of(ctx), cfg.graph_config(), callbacks_of(ctx)))


def report(project, rec: dict) -> None:
    """Print the summary table of a graph record."""
    f = rec["figures"]
    model = rec["params"]["model"]
    rows = [("your map", rec["params"]["map"])] if rec["params"].get("map") else []
    rows += [("cells", f["cells"]), ("valid cells", f["valid_cells"]), ("vertices", f["vertices"]),
            ("edges", f["edges"]), ("Morse sets", f["morse_sets"]),
            ("non-trivial Morse sets", f.get("nontrivial_morse_sets", "-")), ("attractors", f["attractors"]),
            ("L (estimate)", f["lipschitz"]), ("δ", f["delta"]), ("cells leaving the grid", f["cells_leaving_grid"]),
            ("cells leaving the valid cells", f["cells_leaving_valid"])]
    if "selected_subdiv" in f:
        rows += [("selected subdiv / steps / δ", f"{f['selected_subdiv']} / {f['selected_steps']} / {f['selected_delta']}"),
                 ("selected on train: F1", f["selected_train_f1"]),
                 ("selected by", f.get("selected_rank", "score"))]
        if f.get("selected_metric", "f1") != "f1":
            rows.append((f"selected on train: {f['selected_metric']}", f["selected_train_score"]))
    rows += [(f"time {k} (s)", v) for k, v in rec["timings_s"].items()]
    print_kv_table(f"Morse graph of model '{model}'", rows)
    if f["attractors"] == 0:
        err_console.print("warning: no attractor; `vmorals roa` will refuse: try more --steps or a larger --delta")
