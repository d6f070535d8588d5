"""Maps whose Morse decomposition is known, and agreement with CMGDB (the reference engine) at the same padding."""

from __future__ import annotations

import numpy as np
import pytest

from vmorals_cli.graph import build
from vmorals_cli.morse import morse as ms
from vmorals_cli.morse.grid import Grid, valid_cells

# Bounds chosen off the fixed points so that no image falls exactly on a cell face.
GRID = Grid(np.array([-1.53, -1.47]), np.array([1.49, 1.51]), 4)


def bistable(x):
    """x -> x + dt x (1 - x^2) (attractors at +-1, repeller at 0) times a contraction in y."""
    x = np.asarray(x, dtype=np.float64)
    return np.stack([x[:, 0] + 0.3 * x[:, 0] * (1 - x[:, 0] ** 2), 0.5 * x[:, 1]], axis=1)


def limit_cycle(x):
    """r -> r + dt r (1 - r^2), theta -> theta + 0.4: an attracting circle r = 1 around a repelling origin."""
    x = np.asarray(x, dtype=np.float64)
    r = np.hypot(x[:, 0], x[:, 1])
    th = np.arctan2(x[:, 1], x[:, 0]) + 0.4
    r = r + 0.4 * r * (1 - r**2)
    return np.stack([r * np.cos(th), r * np.sin(th)], axis=1)


def _all(grid):
    return np.arange(grid.num_cells)


def test_bistable_map_has_two_attractors_and_a_repeller():
    from vmorals_cli.graph import latent_map

    res = build(GRID, _all(GRID), latent_map(bistable, 3), delta=0.01)
    d = res.morse
    assert len(d.attractors) == 2
    cell = {tuple(p): GRID.cell_of(np.array([p]))[0] for p in [(1.0, 0.0), (-1.0, 0.0), (0.0, 0.0)]}
    att_of = {d.morse_of_cell[cell[p]] for p in [(1.0, 0.0), (-1.0, 0.0)]}
    assert att_of == set(d.attractors)
    rep = d.morse_of_cell[cell[(0.0, 0.0)]]
    assert rep >= 0 and rep not in d.attractors
    assert set(d.attractors) <= d.reachable[rep]
    b = ms.basins(res.graph.adjacency, d.morse_sets, d.attractors)
    right = GRID.cell_of(np.array([[0.7, 0.5]]))[0]
    left = GRID.cell_of(np.array([[-0.7, -0.5]]))[0]
    assert b.basin[right] == d.morse_of_cell[cell[(1.0, 0.0)]]
    assert b.basin[left] == d.morse_of_cell[cell[(-1.0, 0.0)]]
    assert b.basin[cell[(0.0, 0.0)]] == ms.AMBIGUOUS


def test_limit_cycle_is_the_only_attractor_and_an_annulus():
    grid = Grid(np.array([-1.53, -1.47]), np.array([1.49, 1.51]), 5)
    res = build(grid, _all(grid), limit_cycle, delta=0.01)
    d = res.morse
    assert len(d.attractors) == 1
    att = d.morse_sets[d.attractors[0]]
    c = grid.cell_centers(att)
    r = np.hypot(c[:, 0], c[:, 1])
    assert r.min() > 0.7 and r.max() < 1.3
    assert {(np.sign(x), np.sign(y)) for x, y in c} == {(1, 1), (1, -1), (-1, 1), (-1, -1)}
    origin = d.morse_of_cell[grid.cell_of(np.array([[0.0, 0.0]]))[0]]
    assert origin >= 0 and origin != d.attractors[0] and (origin, d.attractors[0]) in d.edges


def _tanh_mlp():
    torch = pytest.importorskip("torch")
    torch.manual_seed(3)
    net = torch.nn.Sequential(torch.nn.Linear(2, 16), torch.nn.Tanh(), torch.nn.Linear(16, 2), torch.nn.Tanh())
    from vmorals_cli.graph import latent_map

    return latent_map(net, 3)


CASES = [("bistable", bistable, 4, 0.01), ("limit_cycle", limit_cycle, 4, 0.02), ("mlp", None, 4, 0.03)]


@pytest.mark.parametrize("name,f,k,delta", CASES, ids=[c[0] for c in CASES])
@pytest.mark.parametrize("restricted", [False, True], ids=["all-cells", "valid-cells"])
def test_cmgdb_gives_the_same_morse_sets_and_attractors(name, f, k, delta, restricted):
    pytest.importorskip("CMGDB")
    from vmorals_cli.morse.cmgdb_engine import cmgdb_morse_graph

    f = f or _tanh_mlp()
    grid = Grid(GRID.lower, GRID.upper, k)
    if restricted:
        rng = np.random.default_rng(0)
        cells = valid_cells(grid, rng.uniform(-1.2, 1.2, size=(12, 2)))
    else:
        cells = _all(grid)
    ours = build(grid, cells, f, delta=delta)
    ref = cmgdb_morse_graph(grid, f, delta, None if not restricted else cells)
    ours_sets = [cells[s].tolist() for s in ours.morse.morse_sets]
    assert ours_sets == [s.tolist() for s in ref.morse_sets]
    assert ours.morse.attractors == ref.attractors
    assert ours.morse.edges == ref.edges
    assert ours.morse.num_morse_sets >= 1
