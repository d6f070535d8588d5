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
