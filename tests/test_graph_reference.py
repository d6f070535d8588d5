"""The vectorised graph construction against a straightforward reference written out here, cell by cell.

Small random maps on 2D and 3D grids, valid-cell subsets with holes: the same vertices, corners, Lipschitz ratios,
edges (as sets), flags and dropped targets, Morse sets, Morse graph, attractors, basins (for the attractors and for
other terminal sets) and index-pair Betti numbers.
"""

from __future__ import annotations

import itertools

import networkx as nx
import numpy as np
import pytest

from vmorals_cli.graph import build
from vmorals_cli.morse import cellgraph as cg
from vmorals_cli.morse import morse as ms
from vmorals_cli.morse.conley import exit_cells, index_pair, morse_set_betti
from vmorals_cli.morse.grid import Grid, cell_vertices, unit_grid, valid_cells


# ------------------------------------------------------------------------------------------- the reference
def ref_vertices(grid: Grid, cells):
    """Sorted vertex ids and, per cell, its 2^d corner positions (itertools.product order)."""
    d, n = grid.dim, grid.n
    ids = {}
    per_cell = []
    for c in cells:
        m = np.unravel_index(int(c), (n,) * d)
        vs = [int(np.ravel_multi_index(tuple(np.add(m, off)), (n + 1,) * d))
              for off in itertools.product((0, 1), repeat=d)]
        per_cell.append(vs)
        ids.update(dict.fromkeys(vs))
    verts = np.array(sorted(ids), dtype=np.int64)
    pos = {v: i for i, v in enumerate(verts)}
    return verts, np.array([[pos[v] for v in vs] for vs in per_cell], dtype=np.int64).reshape(len(cells), 2**d)


def ref_ratios(grid: Grid, verts, images):
    d, n = grid.dim, grid.n
    pos = {int(v): i for i, v in enumerate(verts)}
    out = []
    for i, v in enumerate(verts):
        m = np.unravel_index(int(v), (n + 1,) * d)
        for k in range(d):
            if m[k] == n:
                continue
            w = list(m)
            w[k] += 1
            j = pos.get(int(np.ravel_multi_index(tuple(w), (n + 1,) * d)))
            if j is not None:
                out.append(np.sqrt(np.sum((images[j] - images[i]) ** 2)) / grid.h[k])
    return np.sort(np.array(out))


def ref_cell_graph(grid: Grid, cells, corners, images, delta):
    """(edges as a set of position pairs, leaves_grid, dropped pairs, outside_valid), one cell at a time against
    every grid cell."""
    d, n = grid.dim, grid.n
    pos = {int(c): i for i, c in enumerate(cells)}
    edges, leaves, outside, dropped = set(), [], [], 0
    all_multi = np.array(list(itertools.product(range(n), repeat=d)))
    cell_lo = grid.lower + all_multi * grid.h
    cell_hi = grid.lower + (all_multi + 1) * grid.h
    all_flat = np.ravel_multi_index(tuple(all_multi.T), (n,) * d)
    for i in range(len(cells)):
        lo = images[corners[i]].min(axis=0) - delta
        hi = images[corners[i]].max(axis=0) + delta
        leaves.append(bool(np.any(lo <= grid.lower) or np.any(hi >= grid.upper)))
        out = False
        for f in all_flat[np.all((cell_lo <= hi) & (cell_hi >= lo), axis=1)]:
            if int(f) in pos:
                edges.add((i, pos[int(f)]))
            else:
                dropped += 1
                out = True
        outside.append(out)
    return edges, np.array(leaves), dropped, np.array(outside)


def ref_morse(num: int, edges: set):
    """Morse sets (sorted positions, numbered by their smallest cell), reachability, reduced graph, attractors."""
    g = nx.DiGraph()
    g.add_nodes_from(range(num))
    g.add_edges_from(edges)
    sets = [sorted(c) for c in nx.strongly_connected_components(g) if len(c) > 1 or g.has_edge(*[next(iter(c))] * 2)]
    sets.sort(key=min)
    of_cell = np.full(num, -1)
    for i, s in enumerate(sets):
        of_cell[s] = i
    reach = {i: {int(of_cell[c]) for c in nx.descendants(g, s[0]) if of_cell[c] >= 0} - {i} for i, s in enumerate(sets)}
    dag = nx.DiGraph()
    dag.add_nodes_from(range(len(sets)))
    dag.add_edges_from((i, j) for i, js in reach.items() for j in js)
    return sets, of_cell, reach, sorted(nx.transitive_reduction(dag).edges()), [i for i in reach if not reach[i]]


def ref_basins(num: int, edges: set, sets, terminals):
    term = {c: t for t in terminals for c in sets[t]}
    g = nx.DiGraph()
    g.add_nodes_from(range(num))
    g.add_edges_from((a, b) for a, b in edges if a not in term or term.get(b) == term[a])
    reach = np.zeros((num, len(terminals)), dtype=bool)
    for col, t in enumerate(terminals):
        reach[sorted(nx.ancestors(g, sets[t][0]) | {sets[t][0]}), col] = True
    basin = np.array([ms.NO_BASIN if not r.any() else ms.AMBIGUOUS if r.sum() > 1 else terminals[np.argmax(r)]
                      for r in reach])
    return reach, basin


def ref_betti(grid: Grid, cells, succ: dict, members):
    """Relative Betti numbers over GF(2) of (|M ∪ F(M)|, |F(M) \\ M|) by dense elimination on the face lists
    (``succ``: the targets of each cell)."""
    d, n = grid.dim, grid.n
    members = set(members)
    image = set().union(*(succ.get(a, ()) for a in members))
    p1, p0 = members | image, image - members

    def faces(cs):
        out = set()
        for c in cs:
            m = np.unravel_index(int(cells[c]), (n,) * d)
            for off in itertools.product((0, 1, 2), repeat=d):
                out.add(tuple(2 * np.array(m) + np.array(off)))
        return out

    rel = faces(p1) - faces(p0)
    by_dim = [sorted(f for f in rel if sum(x % 2 for x in f) == k) for k in range(d + 1)]

    def rank(k):  # boundary C_k -> C_{k-1} restricted to the relative faces
        if k == 0 or k > d or not by_dim[k] or not by_dim[k - 1]:
            return 0
        row = {f: i for i, f in enumerate(by_dim[k - 1])}
        a = np.zeros((len(by_dim[k - 1]), len(by_dim[k])), dtype=np.uint8)
        for j, f in enumerate(by_dim[k]):
            for ax in range(d):
                if f[ax] % 2:
                    for s in (-1, 1):
                        g = list(f)
                        g[ax] += s
                        if tuple(g) in row:
                            a[row[tuple(g)], j] ^= 1
        r = 0
        for col in range(a.shape[1]):
            piv = np.flatnonzero(a[r:, col])
            if piv.size == 0:
                continue
            a[[r, r + piv[0]]] = a[[r + piv[0], r]]
            below = np.flatnonzero(a[:, col])
            below = below[below != r]
            a[below] ^= a[r]
            r += 1
            if r == a.shape[0]:
                break
        return r

    return [len(by_dim[k]) - rank(k) - rank(k + 1) for k in range(d + 1)]


# ---------------------------------------------------------------------------------------------- the maps
def random_map(dim: int, seed: int, scale: float):
    """A random one-hidden-layer tanh map, written elementwise (each row's value independent of the batch)."""
    rng = np.random.default_rng(seed)
    w1, b1 = rng.normal(0, 1.5, (6, dim)), rng.normal(0, 0.5, 6)
    w2, b2 = rng.normal(0, 1.0, (dim, 6)), rng.normal(0, 0.3, dim)

    def g(x):
        x = np.asarray(x, dtype=np.float64)
        hid = [np.tanh(sum(w1[j, k] * x[:, k] for k in range(dim)) + b1[j]) for j in range(6)]
        return np.stack([scale * np.tanh(sum(w2[i, j] * hid[j] for j in range(6)) + b2[i]) for i in range(dim)], axis=1)

    return g


def bistable(x):
    """x -> x + 0.6 (x - x^3) per axis: stable at ±1 (clipped to 0.95 inside the grid), unstable at 0."""
    x = np.asarray(x, dtype=np.float64)
    return np.clip(x + 0.6 * (x - x**3), -0.95, 0.95)


def cell_subsets(grid: Grid, seed: int):
    rng = np.random.default_rng(seed)
    every = np.arange(grid.num_cells)
    centers = grid.cell_centers(every)
    holed = every[np.linalg.norm(centers - 0.2, axis=1) > 0.45]  # a ball of cells removed
    dotted = np.sort(rng.choice(every, int(0.6 * every.size), replace=False))
    from_points = valid_cells(grid, rng.uniform(-0.9, 0.9, (6, grid.dim)))  # occupied cells + neighbours
    return {"all": every, "holed": holed, "random": dotted, "valid_cells": from_points}


CASES = [(2, 3), (2, 4), (3, 2), (3, 3)]


def _check(grid, cells, g, **kw):
    res = build(grid, cells, g, batch_size=1 << 20, **kw)
    verts, corners = cell_vertices(grid, cells)
    rv, rc = ref_vertices(grid, cells)
    assert np.array_equal(verts, rv) and np.array_equal(corners, rc) and res.num_vertices == rv.size
    multi = np.stack(np.unravel_index(rv, (grid.n + 1,) * grid.dim), axis=1)
    assert np.array_equal(grid.vertex_coords(verts), grid.lower + multi * grid.h)
    images = cg.evaluate_vertices(g, grid.vertex_coords(verts))
    ratios, expected = np.sort(cg.lipschitz_ratios(grid, verts, images)), ref_ratios(grid, verts, images)
    assert ratios.shape == expected.shape and np.allclose(ratios, expected, rtol=1e-12, atol=0)
    q = kw.get("lipschitz_quantile", 0.5)
    assert np.isclose(res.lipschitz, np.quantile(expected, q) if q < 1 else expected.max(), rtol=1e-12, atol=0)
    edges, leaves, dropped, outside = ref_cell_graph(grid, cells, rc, images, res.delta)
    adj = res.graph.adjacency
    rows = np.repeat(np.arange(cells.size), np.diff(adj.indptr))
    got = set(zip(rows.tolist(), adj.indices.tolist()))
    assert got == edges and adj.nnz == len(edges)  # no duplicate entries
    assert np.all((np.diff(adj.indices) > 0) | (np.diff(rows) > 0))  # sorted within each row
    assert np.array_equal(res.graph.leaves_grid, leaves) and np.array_equal(res.graph.outside_valid, outside)
    assert res.graph.dropped_targets == dropped
    sets, of_cell, reach, red, atts = ref_morse(cells.size, edges)
    m = res.morse
    assert [s.tolist() for s in m.morse_sets] == sets and np.array_equal(m.morse_of_cell, of_cell)
    assert m.reachable == reach and m.edges == red and m.attractors == atts
    terminal_choices = [atts, sorted(set(atts) | set(range(0, len(sets), 2)))] if sets else []
    for terms in terminal_choices:
        b = ms.basins(adj, m.morse_sets, terms)
        r_reach, r_basin = ref_basins(cells.size, edges, sets, terms)
        assert b.attractors == terms and np.array_equal(b.reach, r_reach) and np.array_equal(b.basin, r_basin)
    succ: dict = {}
    for a, b in edges:
        succ.setdefault(a, set()).add(b)
    for s in m.morse_sets[:: max(1, len(m.morse_sets) // 8)]:  # about 8 sets per graph
        members = set(s.tolist())
        image = set().union(*(succ.get(a, ()) for a in members))
        p1, p0 = index_pair(adj, s)
        assert set(p1.tolist()) == image | members and exit_cells(adj, s) == len(image - members)
        if len(p1) <= 60:  # the dense reference elimination is slow on big sets
            assert morse_set_betti(grid, cells, adj, s) == ref_betti(grid, cells, succ, s.tolist())
    return res


@pytest.mark.parametrize("dim,subdiv", CASES)
def test_random_maps_match_the_reference(dim, subdiv):
    grid = unit_grid(dim, subdiv)
    settings = [(0.9, {}), (0.6, {"lipschitz_quantile": 1.0}), (1.2, {"delta": 0.0}), (0.9, {"lipschitz_factor": 3.0})]
    for seed, (name, cells) in enumerate(cell_subsets(grid, dim * 10 + subdiv).items()):
        for i, (scale, kw) in enumerate(settings):
            if grid.num_cells < 500 or (i + seed) % 2:  # half of them on the largest grid
                _check(grid, cells, random_map(dim, seed, scale), **kw)


@pytest.mark.parametrize("dim,subdiv", CASES)
def test_bistable_map_and_touching_boxes_match_the_reference(dim, subdiv):
    grid = unit_grid(dim, subdiv)
    half = grid.h[0] / 2
    on_lattice = lambda x: np.round(bistable(x) / half) * half  # noqa: E731  boxes touch cell faces exactly
    for name, cells in cell_subsets(grid, 7).items():
        _check(grid, cells, bistable)
        res = _check(grid, cells, bistable, delta=0.0)
        if name == "all":  # the stable corners are attractors of their own
            assert len(res.morse.attractors) == 2**dim
        _check(grid, cells, on_lattice, delta=0.0)
        _check(grid, cells, bistable, delta=2 * half)  # wide boxes: many targets per cell


def test_sparse_lookups_and_small_chunks_match_the_reference(monkeypatch):
    """The paths of large grids (sorting instead of dense tables) and of many edge chunks, on small grids."""
    from vmorals_cli.morse import grid as grid_mod

    monkeypatch.setattr(grid_mod, "DENSE_LIMIT", 8)
    monkeypatch.setattr(cg, "DENSE_LIMIT", 8)
    monkeypatch.setattr(cg, "PAIRS_PER_CHUNK", 5)
    for dim, subdiv in [(2, 3), (3, 2)]:
        grid = unit_grid(dim, subdiv)
        for seed, cells in enumerate(cell_subsets(grid, 3).values()):
            _check(grid, cells, random_map(dim, seed, 0.9))
            _check(grid, cells, bistable, delta=grid.h[0])
