"""roa.png: the regions of attraction as a person can read them (no project I/O beyond the one PNG).

``morse_of_cell`` holds the Morse sets to draw dark (roa passes -1 for the cells of trivial Morse sets that are not
terminal sets: those are drawn in their basin's colour, as the drawn Morse graph hides them).

- d = 1, 2: the line / plane of the grid (for d = 2 the box that holds every valid cell and latent, padded by 5 %),
  each valid cell in its basin's colour (Morse sets darker), the
  initial latents of the training trajectories as dots, their final latents as rings, green (success) / red (failure)
  by the true outcome.
- d >= 3: top row, the basins in 3D from two viewpoints (every valid cell as a cube-sized point in its basin's
  colour, light; Morse sets dark and opaque; initial latents coloured by their TRUE outcome, green success / red
  failure); bottom row, the three projections onto (z1, z2), (z1, z3), (z2, z3): a pixel takes the colour of the
  basin that most of the valid cells above it belong to (ties and mixtures: ambiguous grey), with the initial
  latents on top. Axes beyond z3 are projected away.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .dot import AMBIGUOUS_COLOUR, NONE_COLOUR, attractor_colours
from .fileio import atomic_path
from .morse import morse as ms
from .morse.grid import Grid

__all__ = ["plot_roa", "view_box"]

SUCCESS_COLOUR, FAILURE_COLOUR = "#2ca02c", "#d62728"


def _cell_rgb(basin: np.ndarray, attractors: list[int], success: dict[int, bool] | None) -> np.ndarray:
    from matplotlib.colors import to_rgb

    rgb = np.empty((basin.size, 3))
    rgb[:] = to_rgb(AMBIGUOUS_COLOUR)
    rgb[basin == ms.NO_BASIN] = to_rgb(NONE_COLOUR)
    for a, c in attractor_colours(attractors, success).items():
        rgb[basin == a] = to_rgb(c)
    return rgb


def _legend(fig, attractors: list[int], success: dict[int, bool], extra: list) -> None:
    from matplotlib.patches import Patch

    handles = [Patch(color=c, label=f"basin of M{a}" + ("" if success is None else
                                                          f" ({'success' if success.get(a) else 'failure'})"))
               for a, c in attractor_colours(attractors, success).items()]
    handles += [Patch(color=AMBIGUOUS_COLOUR, label="ambiguous"), Patch(color=NONE_COLOUR, label="no attractor")]
    handles += extra
    fig.legend(handles, [h.get_label() for h in handles], loc="lower center", ncol=4, fontsize=8)


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)


def plot_roa(
    path: Path,
    grid: Grid,
    cells: np.ndarray,
    basin: np.ndarray,
    morse_of_cell: np.ndarray,
    attractors: list[int],
    success: dict[int, bool] | None,
    z0: np.ndarray,
    zT: np.ndarray,
    labels: np.ndarray,
    starts: str = "training trajectories' initial latents",
    title: str = "Regions of attraction",
) -> None:
    """The ROA picture (module doc) of one labelled cell graph; ``attractors`` are the terminal sets; ``success``
    None: no outcomes (the graph of a user's map without labels), basins named by attractor only. ``starts`` says
    what the points ``z0`` are (coloured by ``labels``), ``title`` heads the figure."""
    import matplotlib

    matplotlib.use("Agg")
    if grid.dim <= 2:
        _plot_plane(path, grid, cells, basin, morse_of_cell, attractors, success, z0, zT, labels, title)
    else:
        _plot_3d(path, grid, cells, basin, morse_of_cell, attractors, success, z0, labels, starts, title)


def _plot_plane(path, grid, cells, basin, morse_of_cell, attractors, success, z0, zT, labels, title) -> None:
    import matplotlib.pyplot as plt

    d, n = grid.dim, grid.n
    rgb = _cell_rgb(basin, attractors, success)
    rgb[morse_of_cell >= 0] *= 0.45  # Morse sets drawn darker in their basin's colour
    full = np.ones((grid.num_cells, 3))
    full[cells] = rgb
    img = np.transpose(full.reshape(n, n, 3), (1, 0, 2)) if d == 2 else full.reshape(1, n, 3)
    ext_y = (grid.lower[1], grid.upper[1]) if d == 2 else (0, 1)
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.imshow(img, origin="lower", extent=(grid.lower[0], grid.upper[0], *ext_y), interpolation="nearest")
    y0 = z0[:, 1] if d == 2 else np.full(len(z0), 0.3)
    yT = zT[:, 1] if d == 2 else np.full(len(zT), 0.7)
    # the true outcome in the colours of the 3D picture: initial latents filled, final latents as rings
    for lab, colour, name in ((1, SUCCESS_COLOUR, "success"), (0, FAILURE_COLOUR, "failure")):
        m = labels == lab
        if len(z0):  # the graph of a user's map may have no labelled points
            ax.scatter(z0[m, 0], y0[m], marker="o", s=14, c=colour, edgecolors="k", linewidths=0.4,
                       label=f"initial latent ({name})")
        if len(zT):
            ax.scatter(zT[m, 0], yT[m], marker="o", s=16, facecolors="none", edgecolors=colour, linewidths=0.9,
                       label=f"final latent ({name})")
    ax.set_xlabel("z1")
    ax.set_ylabel("z2" if d == 2 else "")
    if d == 2:  # the part of the plane the valid cells and the latents fill (often a thin band of it)
        lo, hi = view_box(grid, cells, np.concatenate([z0, zT]) if len(zT) else z0)
        zoom_axes(ax, lo, hi, (0, 1))
    h2, _ = ax.get_legend_handles_labels()
    _legend(fig, attractors, success, h2)
    fig.suptitle(f"{title} (Morse sets darker)")
    fig.tight_layout(rect=(0, 0.12, 1, 0.95))
    _save(fig, path)


#: Past this ratio of the two extents a zoomed plane is drawn stretched to fill its panel, not to scale: the latents
#: often fill a thin band (one axis 5-10x the other), which to scale is a strip of a few pixels.
MAX_ASPECT = 2.0


def zoom_axes(ax, lo: np.ndarray, hi: np.ndarray, axes: tuple[int, int]) -> bool:
    """Limit ``ax`` to the box (lo, hi) on the latent ``axes``; a box whose extents differ by more than
    :data:`MAX_ASPECT` fills the panel instead of keeping the scale, and its axis labels say by how much the shorter
    axis is stretched. Whether it was stretched."""
    (a, b) = axes
    ax.set_xlim(lo[a], hi[a])
    ax.set_ylim(lo[b], hi[b])
    wx, wy = float(hi[a] - lo[a]), float(hi[b] - lo[b])
    ratio = max(wx, wy) / max(min(wx, wy), 1e-12)
    if ratio <= MAX_ASPECT:
        ax.set_aspect("equal")
        return False
    ax.set_aspect("auto")
    short = ax.yaxis if wy < wx else ax.xaxis
    short.set_label_text(f"{short.get_label_text()} (stretched {ratio:.0f}x: not to scale)")
    return True


def view_box(grid: Grid, cells: np.ndarray, points: np.ndarray, pad: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) corner of the box holding every valid cell and every point, padded by ``pad`` of its size (at
    least one cell) and clipped to the grid; the whole grid when there is neither."""
    lo_c, hi_c = grid.cell_boxes(np.asarray(cells, dtype=np.int64))
    pts = np.asarray(points, dtype=np.float64).reshape(-1, grid.dim)
    lows, highs = np.vstack([lo_c, pts]), np.vstack([hi_c, pts])
    if not len(lows):
        return np.asarray(grid.lower, dtype=np.float64), np.asarray(grid.upper, dtype=np.float64)
    lo, hi = lows.min(axis=0), highs.max(axis=0)
    margin = np.maximum(pad * (hi - lo), grid.h)
    return np.maximum(lo - margin, grid.lower), np.minimum(hi + margin, grid.upper)


def _projection(grid: Grid, cells: np.ndarray, basin: np.ndarray, attractors: list[int], keep: tuple[int, int],
                success: dict[int, bool] | None = None):
    """(n, n, 4) RGBA: per pixel of the (keep[0], keep[1]) plane, the basin most of the valid cells above it are
    in (a tie or a mixture of basins with no majority: ambiguous grey); transparent where no valid cell is."""
    from matplotlib.colors import to_rgba

    n, d = grid.n, grid.dim
    idx = np.stack(np.unravel_index(np.asarray(cells, dtype=np.int64), (n,) * d), axis=1)
    pix = idx[:, keep[0]] * n + idx[:, keep[1]]
    labels = np.asarray(basin, dtype=np.int64)
    codes, inverse = np.unique(labels, return_inverse=True)
    counts = np.zeros((n * n, codes.size), dtype=np.int64)
    np.add.at(counts, (pix, inverse), 1)
    total = counts.sum(axis=1)
    top = counts.argmax(axis=1)
    majority = counts[np.arange(n * n), top] * 2 > total
    out = np.zeros((n * n, 4))
    colours = {int(a): to_rgba(c) for a, c in attractor_colours(attractors, success).items()}
    for j, code in enumerate(codes):
        sel = (total > 0) & (top == j) & majority
        out[sel] = colours.get(int(code), to_rgba(NONE_COLOUR if code == ms.NO_BASIN else AMBIGUOUS_COLOUR))
    out[(total > 0) & ~majority] = to_rgba(AMBIGUOUS_COLOUR)
    return np.transpose(out.reshape(n, n, 4), (1, 0, 2))


def _plot_3d(path, grid, cells, basin, morse_of_cell, attractors, success, z0, labels, starts, title) -> None:
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    d = grid.dim
    centres = grid.cell_centers(cells)[:, :3]
    rgb = _cell_rgb(basin, attractors, success)
    in_morse = morse_of_cell >= 0
    truth = np.where(labels == 1, SUCCESS_COLOUR, FAILURE_COLOUR)
    fig = plt.figure(figsize=(15, 10))
    # zoom to where the valid cells are (a few cells of margin), not the whole grid box
    pts = np.vstack([centres, z0[:, :3]])
    lo = np.maximum(grid.lower[:3], pts.min(axis=0) - 2 * grid.h[:3])
    hi = np.minimum(grid.upper[:3], pts.max(axis=0) + 2 * grid.h[:3])
    zoom = float(np.max((grid.upper[:3] - grid.lower[:3]) / (hi - lo)))
    size = max(2.0, 4000.0 * zoom ** 2 / grid.n ** 1.5)
    # the basin cells' opacity: faint where many cells overlap along a line of sight, stronger where few do (so a
    # basin stays visible when its Morse set is a single cell)
    alpha = float(np.clip(2000.0 / max(1, int((~in_morse).sum())), 0.08, 0.3))
    for k, (elev, azim) in enumerate(((25, -60), (25, 30))):
        ax = fig.add_subplot(2, 3, k + 1, projection="3d")
        ax.scatter(*centres[~in_morse].T, c=rgb[~in_morse], s=size, alpha=alpha, marker="s", linewidths=0)
        ax.scatter(*centres[in_morse].T, c=rgb[in_morse] * 0.5, s=size, alpha=0.9, marker="s", linewidths=0)
        ax.scatter(z0[:, 0], z0[:, 1], z0[:, 2], c=truth, s=10, depthshade=False, edgecolors="k", linewidths=0.3)
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel("z1")
        ax.set_ylabel("z2")
        ax.set_zlabel("z3")
        for setter, j in ((ax.set_xlim, 0), (ax.set_ylim, 1), (ax.set_zlim, 2)):
            setter(lo[j], hi[j])
        ax.set_title("basins light, non-trivial Morse sets dark, starts by outcome", fontsize=9)
    ax = fig.add_subplot(2, 3, 3)
    ax.axis("off")
    ax.text(0, 0.5, f"{cells.size} valid cells of a {grid.n}^{d} grid\n"
                    f"{int(in_morse.sum())} cells in the Morse sets drawn (not the trivial ones)\n"
                    f"{len(z0)} {starts}:\n"
                    f"  green = success, red = failure (true outcome)", fontsize=10, va="center")
    for k, (a, b) in enumerate(((0, 1), (0, 2), (1, 2))):
        ax = fig.add_subplot(2, 3, 4 + k)
        ax.imshow(_projection(grid, cells, basin, attractors, (a, b), success), origin="lower", interpolation="nearest",
                  extent=(grid.lower[a], grid.upper[a], grid.lower[b], grid.upper[b]))
        ax.scatter(z0[:, a], z0[:, b], c=truth, s=8, edgecolors="k", linewidths=0.3)
        ax.set_xlabel(f"z{a + 1}")
        ax.set_ylabel(f"z{b + 1}")
        zoom_axes(ax, lo, hi, (a, b))
        ax.set_title(f"projection onto (z{a + 1}, z{b + 1}): majority basin", fontsize=9)
    extra = [Line2D([], [], marker="o", ls="", color=SUCCESS_COLOUR, label="initial latent (success)"),
             Line2D([], [], marker="o", ls="", color=FAILURE_COLOUR, label="initial latent (failure)")]
    _legend(fig, attractors, success, extra)
    fig.suptitle(title + (f" (axes z4..z{d} projected away)" if d > 3 else ""))
    fig.tight_layout(rect=(0, 0.06, 1, 0.96))
    _save(fig, path)
