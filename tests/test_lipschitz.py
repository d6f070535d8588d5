"""The Lipschitz estimate behind δ: the max is the global constant, a quantile ignores a few steep pairs."""

from __future__ import annotations

import numpy as np

from vmorals_cli.graph import GraphConfig, build, cell_vertices
from vmorals_cli.morse import cellgraph as cg
from vmorals_cli.morse.grid import unit_grid


def _ratios(f, subdiv=4, dim=2):
    grid = unit_grid(dim, subdiv)
    cells = np.arange(grid.num_cells)
    verts, _ = cell_vertices(grid, cells)
    images = f(grid.vertex_coords(verts))
    return grid, verts, images


def test_linear_map_every_quantile_is_the_constant():
    grid, verts, images = _ratios(lambda x: 0.3 * x)
    for q in (0.1, 0.5, 1.0):
        assert np.isclose(cg.lipschitz_estimate(grid, verts, images, q), 0.3)


def test_a_steep_separatrix_sets_the_max_but_not_the_median():
    # flat (contracting to ±0.5 per axis) away from 0, with a jump across 0: the max ratio is the jump
    f = lambda x: 0.5 * np.tanh(20 * x)  # noqa: E731
    grid, verts, images = _ratios(f)
    lmax = cg.lipschitz_estimate(grid, verts, images, 1.0)
    lmed = cg.lipschitz_estimate(grid, verts, images, 0.5)
    assert lmax > 3.0 and lmed < 0.01
    # so δ from the max pads by several cells and merges the four attractors; δ from the median keeps them apart
    cells = np.arange(grid.num_cells)
    merged = build(grid, cells, f, lipschitz_factor=2.0, lipschitz_quantile=1.0)
    kept = build(grid, cells, f, lipschitz_factor=2.0, lipschitz_quantile=0.5)
    assert len(merged.morse.attractors) < len(kept.morse.attractors) == 4


def test_config_rejects_a_quantile_outside_0_1():
    import pytest

    from vmorals_cli.errors import UsageError

    with pytest.raises(UsageError, match="lipschitz-quantile"):
        GraphConfig(lipschitz_quantile=0.0).check()


def _old_estimate(grid, verts, images, q):
    """The estimate as it was before the lattice path: the gathered ratios, np.quantile on them."""
    r = cg._gathered_ratios(grid, verts, images)
    if r.size == 0:
        return 0.0
    return float(r.max()) if q >= 1.0 else float(np.quantile(r, q))


def test_the_lattice_path_gives_the_gathered_ratios_bit_for_bit():
    # every vertex (the all-valid grid) and valid subsets that fill at least half the lattice take the lattice
    # path; the ratios (values and order) and every quantile must be exactly those of the gathered path
    from vmorals_cli.morse.grid import Grid

    rng = np.random.default_rng(7)
    taken = 0
    for dim, subdiv in [(1, 5), (2, 4), (2, 6), (3, 3), (3, 4), (4, 2)]:
        lower = rng.uniform(-2, 0, dim)
        grid = Grid(lower, lower + rng.uniform(0.5, 3, dim), subdiv)  # a different h on each axis
        for keep in (1.0, 0.97, 0.8):
            cells = np.flatnonzero(rng.random(grid.num_cells) < keep) if keep < 1 else np.arange(grid.num_cells)
            verts, _ = cell_vertices(grid, cells)
            taken += 2 * verts.size >= grid.num_lattice_vertices
            x = grid.vertex_coords(verts)
            for images in (np.tanh(x @ rng.normal(size=(dim, dim)) * 3) + 1e-3 * rng.normal(size=x.shape),
                           rng.normal(size=x.shape).astype(np.float32)):
                new, old = cg.lipschitz_ratios(grid, verts, images), cg._gathered_ratios(grid, verts, images)
                assert new.dtype == old.dtype and np.array_equal(new, old)
                for q in (0.5, 0.37, 0.9, 1.0, 1e-9):
                    assert cg.lipschitz_estimate(grid, verts, images, q) == _old_estimate(grid, verts, images, q)
    assert taken >= 12  # the lattice path was exercised, not only the fallback
