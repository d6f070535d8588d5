"""`vmorals roa`: basins of the attractors, success attractors, ROA and Morse graph plots."""

from __future__ import annotations

import typer

from ..roa import RoaConfig
from .common import callbacks_of, print_kv_table, project_of
from .options import config_command


@config_command(RoaConfig)
def roa(ctx: typer.Context, cfg: RoaConfig) -> None:
    """Regions of attraction of the Morse graph's attractors, and which of them mean success."""
    from ..roa import run

    project = project_of(ctx)
    report(project, run(project, cfg, callbacks_of(ctx)))


def report(project, rec: dict) -> None:
    """Print the summary table of a roa record."""
    f = rec["figures"]
    model = rec["params"]["model"]
    rows = [("attractors", f["attractors"]),
            ("of them trivial (no path ends there)", f.get("trivial_attractors", 0)),
            ("terminal sets", f.get("terminals", f["attractors"])),
            ("success terminal sets", f.get("success_terminals", f["success_attractors"])),
            ("ambiguous cells", f["ambiguous_cells"]), ("cells reaching no attractor", f["cells_without_attractor"]),
            ("final latents in no basin", f["unassigned_final_latents"])]
    rows += [("wrote", k) for k in rec["outputs"]]
    print_kv_table(f"Regions of attraction of model '{model}'", rows)
