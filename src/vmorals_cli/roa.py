"""`vmorals roa`: basins of the attractors, which attractors mean success, and the plots.

Terminal sets and success (vmorals_cli.labelling): paths end at the attractors (``terminals="attractors"``, the
paper) or also at the Morse sets that hold more than 5 % of the final latents (``"data"``); ``"auto"`` (default)
takes the rule that `graph --select` chose, else "attractors". Every encoded FINAL stack of a training trajectory
is assigned to a terminal set — the one whose cells hold it, else the unique basin its cell lies in, else none
(counted as unassigned). An attractor with a trivial Conley index (a leaf whose paths leave the model) is no
terminal set (labelling.map_attractors). A terminal set means success when it holds strictly more final latents of successful
trajectories than of failed ones (a tie, 0 = 0 included, means failure). ``labels_from="val"`` is the paper's
variant: the same rule over the validation trajectories' final stacks.

The graph of a user's map (`graph --map`, no trajectories) is labelled by its ``--labels`` points instead, or not at
all: then the basins are named by attractor only (roa.json ``outcomes: false``).

Writes models/<model>/roa/: roa.npz (basin, reach), roa.json (attractors, counts, success), roa.png,
morse_graph.dot and morse_graph.png (through Graphviz's `dot` when installed).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .artifacts import load_graph, load_latents, load_map_labels, save_roa
from .dot import morse_graph_dot
from .callbacks import Callbacks, of
from .config import option
from .errors import DataError, UsageError
from .fileio import atomic_write_bytes, atomic_write_text
from .labelling import (TERMINAL_RULES, chosen_rule, drawn_morse_sets, label_graph, map_attractors, morse_sets_of,
                        passing_of, trivial_sets)
from .roa_plots import plot_roa
from .morse.grid import cell_positions
from .project import Project
from .stages import upstream_keys

__all__ = ["RoaConfig", "run", "render_dot"]


@dataclass
class RoaConfig:
    model: str = option("vmorals", "Trained model (models/<model>/).", "--model", "-m")
    labels_from: str = option("train", "Final stacks labelling the attractors: train (default) or val (the paper).")
    plot: bool = option(True, "Write roa.png and morse_graph.png.", "--plot/--no-plot")
    terminals: str = option("auto", "Where paths end: attractors, data (also Morse sets holding > 5% of the final "
                            "latents) or auto (graph --select's choice, else attractors).")

    def check(self) -> None:
        if self.labels_from not in ("train", "val"):
            raise UsageError(f"--labels-from must be 'train' or 'val' (got {self.labels_from!r})")
        if self.terminals not in TERMINAL_RULES + ("auto",):
            raise UsageError(f"--terminals must be attractors, data or auto (got {self.terminals!r})")


def render_dot(dot_text: str, path: Path) -> bool:
    """PNG of DOT text through the graphviz package (Graphviz's `dot`); False (nothing written) when `dot` is not
    installed."""
    import graphviz

    try:
        png = graphviz.Source(dot_text).pipe(format="png", quiet=True)
    except graphviz.ExecutableNotFound:
        return False
    except graphviz.CalledProcessError as exc:
        err = (exc.stderr or b"").decode(errors="replace").strip()[:200]
        raise DataError(f"graphviz `dot` failed: {err}") from exc
    atomic_write_bytes(path, png)
    return True


def _labelling_points(project: Project, cfg: RoaConfig, mg: dict[str, Any], dim: int) -> tuple[Any, ...]:
    """(the points labelling the terminal sets, their 0/1 outcomes, the plot's (initial, final, labels), whether
    there are outcomes, (latents.npz, the --labels-from trajectory ids) or None): the final latents of the
    --labels-from trajectories, the training ones in the plot; for the graph of a user's map (graph --map, no
    trajectories) its --labels points, or none."""
    if mg.get("map") is not None:
        pts, y = (load_map_labels(project, cfg.model) if mg["map"].get("labels")
                  else (np.zeros((0, dim)), np.zeros(0, dtype=np.int64)))
        return pts, y, (pts, pts[:0], y), bool(mg["map"].get("labels")), None
    lat, split = load_latents(project, cfg.model, "roa")
    ids = np.asarray(split[cfg.labels_from], dtype=np.int64)
    sel = np.isin(lat["traj_index"], ids)
    if not np.any(sel):
        raise DataError(f"split '{cfg.labels_from}' has no trajectory in latents.npz: re-run `vmorals train`")
    sel_all = np.isin(lat["traj_index"], np.asarray(split["train"], dtype=np.int64))
    plotted = (lat["z0"][sel_all].astype(np.float64), lat["zT"][sel_all].astype(np.float64), lat["traj_label"][sel_all])
    return lat["zT"][sel].astype(np.float64), lat["traj_label"][sel], plotted, True, (lat, ids)


def run(project: Project, cfg: RoaConfig, callbacks: Callbacks | None = None) -> dict[str, Any]:
    cfg.check()
    grid, arrs, mg = load_graph(project, cfg.model, "roa")
    zT, yT, plotted, outcomes, trajs = _labelling_points(project, cfg, mg, grid.dim)
    attractors = [int(a) for a in mg["attractors"]]
    if not attractors:
        raise DataError(
            "the Morse graph has no attractor (no Morse set at all): re-run `vmorals graph` with more --steps, "
            "a larger --delta or another --subdiv"
        )
    rec = project.start("roa", cfg.model, params=dataclasses.asdict(cfg))
    cells, morse_of_cell, adj = arrs["cells"], arrs["morse_of_cell"], arrs["adjacency"]
    final_pos = cell_positions(grid, cells, zT)
    rule = chosen_rule(mg, "terminals", cfg.terminals, "attractors")
    sets_pos = morse_sets_of(morse_of_cell, len(mg["morse_sets"]))
    trivial = trivial_sets(mg)
    ends, left_out = map_attractors(attractors, trivial)
    all_trivial = bool(trivial) and set(ends) <= trivial
    if all_trivial:
        of(callbacks).note(f"every attractor of the Morse graph has a trivial Conley index (paths leave the model): "
                           f"all {len(ends)} end paths, as leaves of the graph (roa.json all_attractors_trivial)")
    passing = (lambda: passing_of(grid, cells, *trajs)) if trajs is not None else None
    terminals, b, lab = label_graph(adj, sets_pos, ends, morse_of_cell, final_pos, yT, rule, passing)
    success = lab["success"] if outcomes else {}
    for t, (n_s, n_f) in lab["passing"].items():
        of(callbacks).note(f"M{t} is an attractor where no final latent lies (LD has a sink where the trajectories "
                           f"only pass): labelled {'success' if success.get(t) else 'failure'} by the {n_s + n_f} "
                           f"{cfg.labels_from} trajectories through its cells ({n_s} success, {n_f} failure; roa.json "
                           f"labelled_by_passing)")
    counts_arr = np.array([lab["votes"][t] for t in terminals], dtype=np.int64).reshape(len(terminals), 2)
    # terminal sets no final latent reaches, labelled by the trajectories that pass through them (labelling.py)
    by_passing = {str(a): {"success": c[0], "failure": c[1]} for a, c in lab["passing"].items()}
    counts = b.counts()
    info = {
        "attractors": attractors,
        # leaves of the Morse graph with a trivial Conley index: not attractors of the map, no basin, no outcome
        "trivial_attractors": left_out,
        "all_attractors_trivial": all_trivial,
        "terminals": terminals,
        "terminal_rule": rule,
        "success_terminals": [t for t in terminals if success.get(t)],
        "success_attractors": [a for a in attractors if success.get(a)],
        "final_latent_counts": {str(a): {"success": c[0], "failure": c[1]} for a, c in lab["counts"].items()},
        "unassigned_final_latents": lab["unassigned"],
        "labelled_by_passing": by_passing,
        "labels_from": cfg.labels_from,
        "rule": f"paths end at the terminal sets ({rule}: "
        + ("the attractors with a non-trivial Conley index" if rule == "attractors" else "those attractors and the "
           "Morse sets holding > 5 % of the final latents") + "); a terminal set means success when more final latents of successful than of "
        f"failed {cfg.labels_from} trajectories fall in it (its cells, else its unique basin); ties mean failure; a set "
        f"no final latent reaches by the {cfg.labels_from} trajectories passing through its cells",
        "cells": counts,
    }
    if mg.get("map") is not None:  # the graph of the user's own map (graph --map): its --labels points, if any
        info.update(outcomes=outcomes, labels_from="map labels" if outcomes else "none",
                    final_latent_counts=info["final_latent_counts"] if outcomes else {}, rule=info["rule"].replace(
            f"{cfg.labels_from} trajectories", "labelled points (graph --labels)") if outcomes else
            "your map without --labels: basins by attractor, no success or failure")
    outputs = save_roa(project, cfg.model, {"basin": b.basin, "reach": b.reach, "attractors": np.asarray(attractors),
                                            "terminals": np.asarray(terminals), "counts": counts_arr}, info)
    dot_text = morse_graph_dot(mg, success if outcomes else None, terminals=terminals, passing=set(lab["passing"]))
    outputs.append(atomic_write_text(project.path("morse_graph_dot", cfg.model), dot_text))
    if cfg.plot:
        shown = drawn_morse_sets(mg, morse_of_cell, terminals)
        plot_roa(project.path("roa_plot", cfg.model), grid, cells, b.basin, shown, terminals,
                 success if outcomes else None, *plotted)
        outputs.append(project.path("roa_plot", cfg.model))
        if render_dot(dot_text, project.path("morse_graph_png", cfg.model)):
            outputs.append(project.path("morse_graph_png", cfg.model))
    figures = {
        "attractors": len(attractors),
        "trivial_attractors": len(left_out),
        "terminals": len(terminals),
        "success_attractors": len(info["success_attractors"]),
        "success_terminals": len(info["success_terminals"]),
        "ambiguous_cells": counts["ambiguous"],
        "cells_without_attractor": counts["none"],
        "unassigned_final_latents": lab["unassigned"],
        "labelled_by_passing": by_passing,
    }
    return rec.finish(
        inputs=[project.path("graph", cfg.model)] + ([project.path("latents", cfg.model)] if "map" not in mg else []),
        outputs=outputs,
        figures=figures,
        upstream=upstream_keys("roa", cfg.model),
        command="roa",
    )
