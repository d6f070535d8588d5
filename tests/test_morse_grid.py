"""The grid, valid cells, shared vertices, the Lipschitz estimate and the edge rule."""

from __future__ import annotations

import numpy as np
import pytest

from vmorals_cli.morse import cellgraph as cg
from vmorals_cli.morse.grid import Grid, cell_vertices, unit_grid, valid_cells


def test_cell_of_and_boundaries():
    g = unit_grid(2, 2)  # 4x4 cells of width 0.5
    ids = g.cell_of(np.array([[-1.0, -1.0], [1.0, 1.0], [0.1, -0.6], [1.2, 0.0]]))
    assert ids.tolist() == [0, 15, 2 * 4 + 0, -1]
    assert np.allclose(g.cell_centers(np.array([0, 15])), [[-0.75, -0.75], [0.75, 0.75]])


def test_valid_cells_are_occupied_plus_neighbours():
    g = unit_grid(2, 2)
    assert valid_cells(g, np.array([[0.1, 0.1]])).size == 9  # interior cell + 8 neighbours
    assert valid_cells(g, np.array([[-0.99, -0.99]])).tolist() == [0, 1, 4, 5]  # corner: 4
    assert valid_cells(unit_grid(3, 2), np.array([[0.1, 0.1, 0.1]])).size == 27
    assert valid_cells(g, np.array([[5.0, 5.0]])).size == 0


def test_vertices_are_shared_and_corners_consistent():
    g = unit_grid(2, 2)
    cells = np.array([0, 1, 4, 5])  # a 2x2 block
    verts, corners = cell_vertices(g, cells)
    assert verts.size == 9 and corners.shape == (4, 4)
    lo, hi = g.cell_boxes(cells)
    coords = g.vertex_coords(verts)[corners]  # (4, 4, 2)
    assert np.allclose(coords.min(axis=1), lo) and np.allclose(coords.max(axis=1), hi)


def test_lipschitz_estimate_of_a_linear_map():
    g = Grid(np.array([-1.0, -1.0]), np.array([1.0, 1.0]), 3)
    verts, _ = cell_vertices(g, np.arange(g.num_cells))
    pts = g.vertex_coords(verts)
    imgs = pts * np.array([2.0, 0.5])
    assert cg.lipschitz_estimate(g, verts, imgs) == pytest.approx(2.0)
    assert cg.delta_from_lipschitz(g, 2.0, 1.5) == pytest.approx(1.5 * 2.0 * 0.5 * np.hypot(0.25, 0.25))


def _cell_graph(grid, cells, f, delta):
    verts, corners = cell_vertices(grid, cells)
    imgs = cg.evaluate_vertices(f, grid.vertex_coords(verts))
    return cg.build_cell_graph(grid, cells, corners, imgs, delta)


def test_edges_of_a_contraction_to_an_interior_point():
    g = Grid(np.array([0.0, 0.0]), np.array([1.0, 1.0]), 2)
    cells = np.arange(16)
    p = np.array([0.6, 0.35])  # inside cell (2, 1) = 9
    res = _cell_graph(g, cells, lambda x: p + 0.01 * (x - p), 0.001)
    assert res.adjacency.indices.tolist() == [9] * 16
    assert not res.leaves_grid.any() and res.dropped_targets == 0


def test_padding_reaches_neighbours_and_touching_counts():
    g = Grid(np.array([0.0]), np.array([1.0]), 2)  # cells [0,.25] [.25,.5] [.5,.75] [.75,1]
    res = _cell_graph(g, np.arange(4), lambda x: np.full_like(x, 0.375), 0.2)  # box [0.175, 0.575]
    assert res.adjacency[0].indices.tolist() == [0, 1, 2]
    res = _cell_graph(g, np.arange(4), lambda x: np.full_like(x, 0.375), 0.125)  # [0.25, 0.5]: closed, touches 0 and 2
    assert res.adjacency[0].indices.tolist() == [0, 1, 2]


def test_images_leaving_the_grid_and_the_valid_cells():
    g = unit_grid(2, 2)
    res = _cell_graph(g, np.arange(16), lambda x: x + 10.0, 0.01)
    assert res.num_edges == 0 and res.leaves_grid.all()
    cells = np.array([0, 1, 4, 5])
    res = _cell_graph(g, cells, lambda x: np.full_like(x, 0.75), 0.01)  # lands in cell 15, not valid
    assert res.num_edges == 0 and res.dropped_targets == 4 and res.outside_valid.all()
    assert not res.leaves_grid.any()


@pytest.mark.parametrize("scale", [0.02, 0.3])
def test_edges_match_a_brute_force_box_check(scale):
    """Small boxes (mostly one target: the fast path) and large ones (enumeration), against a direct check."""
    rng = np.random.default_rng(3)
    grid = unit_grid(2, 3)
    cells = np.sort(rng.choice(grid.num_cells, 40, replace=False))
    verts, corners = cell_vertices(grid, cells)
    images = np.clip(grid.vertex_coords(verts) * 0.5 + rng.normal(0, scale, (verts.size, 2)), -1, 1)
    g = cg.build_cell_graph(grid, cells, corners, images, 0.0)
    lo, hi = cg.image_boxes(images, corners, 0.0)
    centers = grid.cell_centers(cells)
    for i in range(cells.size):
        meets = np.all((centers - grid.h / 2 <= hi[i]) & (centers + grid.h / 2 >= lo[i]), axis=1)
        row = g.adjacency.indices[g.adjacency.indptr[i]:g.adjacency.indptr[i + 1]]
        assert sorted(row) == list(np.flatnonzero(meets)), i


@pytest.mark.parametrize("dim,subdiv", [(1, 4), (2, 3), (3, 2), (4, 1)])
def test_the_every_cell_paths_give_the_general_vertices_and_boxes(dim, subdiv, monkeypatch):
    """Every cell valid: cell_vertices' identity positions, the broadcast vertex coordinates and the lattice-slice
    boxes of build_cell_graph are exactly the general paths' (the marked-lattice ranks; the per-vertex coordinates;
    the corner gathers of image_boxes, and the same graph from them)."""
    from vmorals_cli.morse import grid as grid_module

    rng = np.random.default_rng(dim)
    lower = rng.uniform(-2, 0, dim) if dim != 2 else np.zeros(dim)  # 2D: images ±0 on the grid's lower face
    grid = Grid(lower, lower + rng.uniform(0.5, 3, dim), subdiv)
    every = np.arange(grid.num_cells)
    verts, corners = cell_vertices(grid, every)
    one_less_v, one_less_c = cell_vertices(grid, every[1:])  # the marked-lattice path, same cells but the first
    assert np.array_equal(verts, np.arange(grid.num_lattice_vertices)) and corners.dtype == one_less_c.dtype
    assert np.array_equal(verts[corners[1:]], one_less_v[one_less_c])  # the same corner vertices
    monkeypatch.setattr(grid_module, "DENSE_LIMIT", 0)  # the sorted (compact_ids) path on every cell
    sv, sc = cell_vertices(grid, every)
    assert np.array_equal(sv, verts) and np.array_equal(sc, corners)
    # every vertex in order: broadcast coordinates, bit for bit the per-vertex ones (reversed ids take that path)
    assert grid.vertex_coords(verts).tobytes() == grid.vertex_coords(verts[::-1])[::-1].tobytes()
    images = np.tanh(grid.vertex_coords(verts) @ rng.normal(size=(dim, dim)))
    images[rng.random(images.shape) < 0.1] = 0.0
    images[rng.random(images.shape) < 0.1] = -0.0
    images[rng.random(images.shape) < 0.2] = 0.25  # ties
    for imgs in (images, images.astype(np.float32)):
        for delta in (0.0, 0.07):
            lo, hi = cg._lattice_boxes(grid, imgs, delta)
            glo, ghi = cg.image_boxes(imgs, corners, delta)
            assert lo.dtype == glo.dtype and lo.shape == glo.shape
            assert np.array_equal(lo, glo) and np.array_equal(hi, ghi)  # equal values (a zero's sign may differ)
            graphs = [cg.build_cell_graph(grid, every, corners, imgs, delta)]  # the lattice boxes
            with monkeypatch.context() as m:
                m.setattr(cg, "_lattice_boxes", lambda grid, images, delta: cg.image_boxes(images, corners, delta))
                graphs.append(cg.build_cell_graph(grid, every, corners, imgs, delta))  # the gathered ones
            (a, b), (fa, fb) = [x.adjacency for x in graphs], graphs
            assert all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ("indptr", "indices", "data"))
            assert np.array_equal(fa.leaves_grid, fb.leaves_grid) and fa.dropped_targets == fb.dropped_targets
