"""`vmorals roa`: basins of the attractors, which attractors mean success, and the plots.

Terminal sets and success (vmorals_cli.labelling): paths end at the attractors (``terminals="attractors"``, the
paper) or also at the Morse sets that hold more than 5 % of the final latents (``"data"``); ``"auto"`` (default)
takes the rule that `graph --select` chose, else "attractors". Every encoded FINAL stack of a training trajectory
is assigned to a terminal set — the one whose cells hold it, else the unique basin its cell lies in, else none
(counted as unassigned). A terminal set means success when it holds strictly more final latents of successful
trajectories than of failed ones (a tie, 0 = 0 included, means failure). ``labels_from="val"`` is the paper's
variant: the same rule over the validation trajectories' final stacks.

Writes models/<model>/roa/: roa.npz (basin, reach), roa.json (attractors, counts, success), roa.png,
morse_graph.dot and morse_graph.png (through Graphviz's `dot` when installed).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .artifacts import load_graph, load_latents, save_roa
from .dot import AMBIGUOUS_COLOUR, NONE_COLOUR, attractor_colours, morse_graph_dot
from .callbacks import Callbacks
from .config import option
from .errors import DataError, UsageError
from .fileio import atomic_path, atomic_write_bytes, atomic_write_text
from .labelling import TERMINAL_RULES, chosen_rule, label_graph
from .morse import morse as ms
from .morse.grid import Grid, cell_positions
from .project import Project
from .stages import upstream_keys

__all__ = ["RoaConfig", "run", "plot_roa", "render_dot"]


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


def _cell_rgb(basin: np.ndarray, attractors: list[int]) -> np.ndarray:
    from matplotlib.colors import to_rgb

    col = attractor_colours(attractors)
    rgb = np.empty((basin.size, 3))
    rgb[:] = to_rgb(AMBIGUOUS_COLOUR)
    rgb[basin == ms.NO_BASIN] = to_rgb(NONE_COLOUR)
    for a, c in col.items():
        rgb[basin == a] = to_rgb(c)
    return rgb


def plot_roa(
    path: Path,
    grid: Grid,
    cells: np.ndarray,
    basin: np.ndarray,
    morse_of_cell: np.ndarray,
    attractors: list[int],
    success: dict[int, bool],
    z0: np.ndarray,
    zT: np.ndarray,
    labels: np.ndarray,
) -> None:
    """ROA partition (2D map; 3D: 4 slices along z3 through the valid cells) with Morse sets and the data overlaid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    d, n = grid.dim, grid.n
    rgb = _cell_rgb(basin, attractors)
    rgb[morse_of_cell >= 0] *= 0.45  # Morse sets drawn darker in their basin's colour
    full = np.ones((grid.num_cells, 3))
    full[cells] = rgb
    img = full.reshape((n,) * d + (3,)) if d >= 2 else full.reshape(1, n, 3)
    if d <= 2:
        slices: list = [None]
    else:  # 4 slices where the valid cells are (quantiles of their z3 index), not evenly over the whole grid
        z3_index = (np.asarray(cells) // n ** (d - 3)) % n
        slices = sorted(set(np.quantile(z3_index, [0.125, 0.375, 0.625, 0.875]).round().astype(int)))
    fig, axes = plt.subplots(1, len(slices), figsize=(5 * len(slices), 5), squeeze=False)
    ext_y = (grid.lower[1], grid.upper[1]) if d >= 2 else (0, 1)
    for ax, s in zip(axes[0], slices):
        if d >= 3:
            sl = img[:, :, s, :] if d == 3 else img[(slice(None), slice(None), s) + (0,) * (d - 3)]
            lo3 = grid.lower[2] + s * grid.h[2]
            ax.set_title(f"z3 in [{lo3:.2f}, {lo3 + grid.h[2]:.2f}]")
            sel0 = (z0[:, 2] >= lo3 - 2 * grid.h[2]) & (z0[:, 2] <= lo3 + 3 * grid.h[2])
            selT = (zT[:, 2] >= lo3 - 2 * grid.h[2]) & (zT[:, 2] <= lo3 + 3 * grid.h[2])
        else:
            sl = img
            sel0 = np.ones(len(z0), dtype=bool)
            selT = np.ones(len(zT), dtype=bool)
        # img axes are (axis0, axis1): show axis0 horizontally.
        show = np.transpose(sl, (1, 0, 2)) if d >= 2 else sl
        ax.imshow(show, origin="lower", extent=(grid.lower[0], grid.upper[0], *ext_y), interpolation="nearest")
        y0 = z0[:, 1] if d >= 2 else np.full(len(z0), 0.3)
        yT = zT[:, 1] if d >= 2 else np.full(len(zT), 0.7)
        for lab, mk, name in ((1, "o", "success"), (0, "x", "failure")):
            m0 = sel0 & (labels == lab)
            ax.scatter(z0[m0, 0], y0[m0], marker=mk, s=14, c="k", linewidths=0.8, label=f"initial ({name})")
            mT = selT & (labels == lab)
            edge = {"edgecolors": "k"} if mk == "o" else {}
            ax.scatter(zT[mT, 0], yT[mT], marker=mk, s=14, c="w", linewidths=0.8, label=f"final ({name})", **edge)
        ax.set_xlabel("z1")
        ax.set_ylabel("z2" if d >= 2 else "")
    col = attractor_colours(attractors)
    handles = [Patch(color=c, label=f"basin of M{a} ({'success' if success.get(a) else 'failure'})")
               for a, c in col.items()]
    handles += [Patch(color=AMBIGUOUS_COLOUR, label="ambiguous"), Patch(color=NONE_COLOUR, label="no attractor")]
    h2, l2 = axes[0][0].get_legend_handles_labels()
    fig.legend(handles + h2, [h.get_label() for h in handles] + l2, loc="lower center", ncol=3, fontsize=8)
    fig.suptitle("Regions of attraction (Morse sets darker)")
    fig.tight_layout(rect=(0, 0.12, 1, 0.95))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)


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


def run(project: Project, cfg: RoaConfig, callbacks: Callbacks | None = None) -> dict[str, Any]:
    cfg.check()
    grid, arrs, mg = load_graph(project, cfg.model, "roa")
    lat, split = load_latents(project, cfg.model, "roa")
    attractors = [int(a) for a in mg["attractors"]]
    if not attractors:
        raise DataError(
            "the Morse graph has no attractor (no Morse set at all): re-run `vmorals graph` with more --steps, "
            "a larger --delta or another --subdiv"
        )
    rec = project.start("roa", cfg.model, params=dataclasses.asdict(cfg))
    cells, morse_of_cell, adj = arrs["cells"], arrs["morse_of_cell"], arrs["adjacency"]
    ids = np.asarray(split[cfg.labels_from], dtype=np.int64)
    sel = np.isin(lat["traj_index"], ids)
    if not np.any(sel):
        raise DataError(f"split '{cfg.labels_from}' has no trajectory in latents.npz: re-run `vmorals train`")
    zT, yT = lat["zT"][sel].astype(np.float64), lat["traj_label"][sel]
    final_pos = cell_positions(grid, cells, zT)
    rule = chosen_rule(mg, "terminals", cfg.terminals, "attractors")
    sets_pos = [np.flatnonzero(morse_of_cell == i) for i in range(len(mg["morse_sets"]))]
    terminals, b, lab = label_graph(adj, sets_pos, attractors, morse_of_cell, final_pos, yT, rule)
    success = lab["success"]
    counts_arr = np.array([lab["counts"][t] for t in terminals], dtype=np.int64).reshape(len(terminals), 2)
    counts = b.counts()
    info = {
        "attractors": attractors,
        "terminals": terminals,
        "terminal_rule": rule,
        "success_terminals": [t for t in terminals if success[t]],
        "success_attractors": [a for a in attractors if success[a]],
        "final_latent_counts": {str(a): {"success": c[0], "failure": c[1]} for a, c in lab["counts"].items()},
        "unassigned_final_latents": lab["unassigned"],
        "labels_from": cfg.labels_from,
        "rule": f"paths end at the terminal sets ({rule}: "
        + ("the attractors" if rule == "attractors" else "the attractors and the Morse sets holding > 5 % of the "
           "final latents") + "); a terminal set means success when more final latents of successful than of "
        f"failed {cfg.labels_from} trajectories fall in it (its cells, else its unique basin); ties mean failure",
        "cells": counts,
    }
    outputs = save_roa(project, cfg.model, {"basin": b.basin, "reach": b.reach, "attractors": np.asarray(attractors),
                                            "terminals": np.asarray(terminals), "counts": counts_arr}, info)
    dot_text = morse_graph_dot(mg, success, terminals=terminals)
    outputs.append(atomic_write_text(project.path("morse_graph_dot", cfg.model), dot_text))
    if cfg.plot:
        sel_all = np.isin(lat["traj_index"], np.asarray(split["train"], dtype=np.int64))
        plot_roa(project.path("roa_plot", cfg.model), grid, cells, b.basin, morse_of_cell, terminals, success,
                 lat["z0"][sel_all].astype(np.float64), lat["zT"][sel_all].astype(np.float64),
                 lat["traj_label"][sel_all])
        outputs.append(project.path("roa_plot", cfg.model))
        if render_dot(dot_text, project.path("morse_graph_png", cfg.model)):
            outputs.append(project.path("morse_graph_png", cfg.model))
    figures = {
        "attractors": len(attractors),
        "terminals": len(terminals),
        "success_attractors": len(info["success_attractors"]),
        "success_terminals": len(info["success_terminals"]),
        "ambiguous_cells": counts["ambiguous"],
        "cells_without_attractor": counts["none"],
        "unassigned_final_latents": lab["unassigned"],
    }
    return rec.finish(
        inputs=[project.path("graph", cfg.model), project.path("latents", cfg.model)],
        outputs=outputs,
        figures=figures,
        upstream=upstream_keys("roa", cfg.model),
        command="roa",
    )
