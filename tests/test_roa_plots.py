"""roa.png: the plane for d = 2, 3D views plus majority-basin projections for d >= 3."""

from __future__ import annotations

import numpy as np
import pytest

from vmorals_cli.morse import morse as ms
from vmorals_cli.morse.grid import unit_grid
from vmorals_cli.roa_plots import _projection, plot_roa, view_box, zoom_axes


def _case(d: int, k: int = 3):
    grid = unit_grid(d, k)
    cells = np.arange(grid.num_cells, dtype=np.int64)
    first = np.unravel_index(cells, (grid.n,) * d)[0]
    basin = np.where(first < grid.n // 2, 0, 1).astype(np.int32)  # two basins split along z1
    morse_of_cell = np.full(cells.size, -1, dtype=np.int32)
    morse_of_cell[[0, cells.size - 1]] = [0, 1]
    rng = np.random.default_rng(0)
    z0 = rng.uniform(-0.9, 0.9, size=(20, d))
    return grid, cells, basin, morse_of_cell, z0, (z0[:, 0] > 0).astype(int)


@pytest.mark.parametrize("d", [2, 3, 4])
def test_plot_roa_writes_a_png(tmp_path, d):
    grid, cells, basin, moc, z0, y = _case(d)
    out = tmp_path / "roa.png"
    plot_roa(out, grid, cells, basin, moc, [0, 1], {0: False, 1: True}, z0, z0 * 0.5, y)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000


def test_the_plane_is_drawn_over_the_box_its_cells_and_latents_fill():
    grid = unit_grid(2, 3)  # 8 x 8 cells of 0.25 over [-1, 1]^2
    cells = grid.cell_of(np.array([[0.6, 0.6], [0.9, 0.9]]))  # two cells in the upper right corner
    lo, hi = view_box(grid, cells, np.array([[0.3, 0.55]]))
    # the cells span [0.5, 1]^2, the point reaches x = 0.3; padded by one cell (0.25), clipped to the grid
    np.testing.assert_allclose(lo, [0.05, 0.25])
    np.testing.assert_allclose(hi, [1.0, 1.0])
    lo, hi = view_box(grid, np.zeros(0, dtype=np.int64), np.zeros((0, 2)))
    np.testing.assert_allclose(lo, [-1, -1])
    np.testing.assert_allclose(hi, [1, 1])


def test_projection_takes_the_majority_basin_and_greys_mixtures():
    from matplotlib.colors import to_rgba

    from vmorals_cli.dot import AMBIGUOUS_COLOUR, attractor_colours

    grid = unit_grid(3, 1)  # 2 x 2 x 2 cells
    cells = np.arange(8, dtype=np.int64)
    # column (0, 0): basins 0, 0 -> 0; column (0, 1): 0, 1 -> a tie, ambiguous; columns (1, *): no valid cell
    basin = np.array([0, 0, 0, 1, ms.AMBIGUOUS, ms.AMBIGUOUS, 1, 1], dtype=np.int32)
    keep = np.array([0, 1, 2, 3], dtype=np.int64)
    img = _projection(grid, cells[keep], basin[keep], [0, 1], (0, 1))  # image rows = axis 1, columns = axis 0
    colour = attractor_colours([0, 1])
    assert np.allclose(img[0, 0], to_rgba(colour[0]))
    assert np.allclose(img[1, 0], to_rgba(AMBIGUOUS_COLOUR))
    assert img[0, 1, 3] == 0 and img[1, 1, 3] == 0  # nothing there: transparent


def test_basin_colours_follow_the_outcome_in_every_picture():
    """With outcomes known, a success attractor is drawn in a blue and a failure attractor in an orange/brown,
    whatever the attractors' order (one run's success basin must not take the colour of another run's failure),
    in the ROA picture and the DOT alike."""
    from vmorals_cli.dot import FAILURE_PALETTE, SUCCESS_PALETTE, attractor_colours, morse_graph_dot

    for order in ([3, 7], [7, 3]):
        colours = attractor_colours(order, {3: False, 7: True})
        assert colours[7] == SUCCESS_PALETTE[0] and colours[3] == FAILURE_PALETTE[0]
    two_failures = attractor_colours([1, 2, 5], {1: False, 2: True, 5: False})
    assert two_failures[2] == SUCCESS_PALETTE[0] and two_failures[1] != two_failures[5]
    assert {two_failures[1], two_failures[5]} <= set(FAILURE_PALETTE)
    mg = {"morse_sets": [{"id": 0, "size": 4}, {"id": 1, "size": 1}, {"id": 2, "size": 3}],
          "edges": [[0, 1], [0, 2]], "attractors": [1, 2]}
    dot = morse_graph_dot(mg, success={1: False, 2: True})
    line = {int(ln.split()[0]): ln for ln in dot.splitlines() if ln.strip()[:1].isdigit() and "->" not in ln}
    assert f'fillcolor="{SUCCESS_PALETTE[0]}"' in line[2] and f'fillcolor="{FAILURE_PALETTE[0]}"' in line[1]


def test_a_thin_band_is_stretched_to_fill_its_panel_and_says_so():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (thin, square) = plt.subplots(1, 2)
    thin.set_xlabel("z1")
    thin.set_ylabel("z2")
    # a band 1.2 wide and 0.2 tall: to scale it would be a strip of a sixth of the panel's height
    assert zoom_axes(thin, np.array([-1.0, -0.2]), np.array([0.2, 0.0]), (0, 1))
    assert thin.get_aspect() == "auto"
    assert thin.get_ylabel() == "z2 (stretched 6x: not to scale)" and thin.get_xlabel() == "z1"
    assert thin.get_xlim() == (-1.0, 0.2) and thin.get_ylim() == (-0.2, 0.0)
    square.set_xlabel("z1")
    square.set_ylabel("z3")
    # axes (0, 2) of a 3D box: only those two extents count, and 1.5 : 1 keeps the scale and the labels
    assert not zoom_axes(square, np.array([0.0, -5.0, 0.0]), np.array([1.5, 5.0, 1.0]), (0, 2))
    assert square.get_aspect() == 1.0 and square.get_ylabel() == "z3"
    assert square.get_xlim() == (0.0, 1.5) and square.get_ylim() == (0.0, 1.0)
    plt.close(fig)
