"""The index-pair homology test of trivial Morse sets (morse.conley) on hand-built sets with known Conley indices,
the collapsed Morse graph, and the graph stage on a bistable map (two stable points, a saddle between them)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.sparse as sp

from vmorals_cli.dot import morse_graph_dot, shown_morse_sets
from vmorals_cli.morse.conley import index_pair, is_trivial, relative_betti
from vmorals_cli.morse.grid import unit_grid
from vmorals_cli.morse.morse import collapsed_edges

G2 = unit_grid(2, 3)  # 8 x 8 cells
G3 = unit_grid(3, 3)


def c2(i, j):
    return int(np.ravel_multi_index((i, j), (8, 8)))


def box(grid, centre, radius=1):
    d = grid.dim
    offs = np.stack(np.meshgrid(*[np.arange(-radius, radius + 1)] * d, indexing="ij"), -1).reshape(-1, d)
    return np.ravel_multi_index(tuple((np.asarray(centre) + offs).T), (grid.n,) * d)


@pytest.mark.parametrize(
    "p1, p0, betti",
    [
        ([c2(4, 4)], [], [1, 0, 0]),  # a stable fixed point: H_0
        ([c2(3, 4), c2(4, 4), c2(5, 4)], [c2(3, 4), c2(5, 4)], [0, 1, 0]),  # a saddle: H_1
        ([c2(4, 4), c2(5, 4)], [c2(5, 4)], [0, 0, 0]),  # a cell the flow goes through: trivial
        ([c2(2, 2), c2(2, 3), c2(2, 4), c2(3, 4), c2(4, 4), c2(4, 3), c2(4, 2), c2(3, 2)], [], [1, 1, 0]),  # cycle
    ],
)
def test_known_indices_in_2d(p1, p0, betti):
    assert relative_betti(G2, np.array(p1), np.array(p0, dtype=np.int64)) == betti


def test_repellers_have_top_dimensional_homology():
    for grid in (G2, G3):
        nb = box(grid, (4,) * grid.dim)
        centre = int(np.ravel_multi_index((4,) * grid.dim, (grid.n,) * grid.dim))
        betti = relative_betti(grid, nb, np.setdiff1d(nb, [centre]))
        assert betti == [0] * grid.dim + [1]


def test_index_pair_is_the_set_and_its_image():
    # cells 0 -> 1 -> 2 -> 2, and 1 -> 1: M = {1}
    adj = sp.csr_matrix(np.array([[0, 1, 0], [0, 1, 1], [0, 0, 1]]))
    p1, p0 = index_pair(adj, np.array([1]))
    assert p1.tolist() == [1, 2] and p0.tolist() == [2]
    assert is_trivial([0, 0]) and not is_trivial([0, 1])


def test_collapsed_edges_keep_reachability_through_hidden_sets():
    # 0 -> 1 -> 2 -> 3, 0 -> 4; hide 1 and 2
    assert collapsed_edges([(0, 1), (1, 2), (2, 3), (0, 4)], {0, 3, 4}) == [(0, 3), (0, 4)]
    mg = {"morse_sets": [{"id": i, "size": 1, "trivial": i in (1, 2)} for i in range(5)],
          "edges": [[0, 1], [1, 2], [2, 3], [0, 4]], "attractors": [3, 4]}
    assert shown_morse_sets(mg) == ([0, 3, 4], [(0, 3), (0, 4)])
    assert shown_morse_sets(mg, full=True)[0] == [0, 1, 2, 3, 4]
    dot = morse_graph_dot(mg)
    assert "2 trivial Morse sets hidden" in dot and "  1 [" not in dot and "0 -> 3" in dot
    assert "  1 [" in morse_graph_dot(mg, full=True)
    # a terminal set stays shown even when trivial (a data-held one); a trivial attractor (a leaf whose paths leave)
    # ends no path (roa leaves it out of the terminal sets) and is hidden
    assert 2 in shown_morse_sets(mg, terminals=[2, 3, 4])[0]
    mg["morse_sets"][4]["trivial"] = True
    assert shown_morse_sets(mg, terminals=[3]) == ([0, 3], [(0, 3)])
    assert shown_morse_sets(mg) == ([0, 3], [(0, 3)])
    assert "  4 [" not in morse_graph_dot(mg) and 'fillcolor="#1f77b4"' in morse_graph_dot(mg)


def test_graph_stage_records_the_index_of_the_bistable_map(cli, patched):
    """x -> x + 0.3 x (1 - x^2), y -> y / 2: stable points (+-1, 0) (H_0) and a saddle at the origin (H_1)."""
    from test_graph_stage import make_project

    make_project(cli.project)
    r = cli("graph", "--subdiv", "4", "--steps", "3", "--delta", "0.01")
    assert r.exit_code == 0, r.output
    mg = json.loads((cli.project / "models/vmorals/graph/morse_graph.json").read_text())
    by_id = {m["id"]: m for m in mg["morse_sets"]}
    assert len(mg["attractors"]) == 2 and len(by_id) == 3
    for a in mg["attractors"]:
        assert by_id[a]["betti"] == [1, 0, 0] and not by_id[a]["trivial"]
    (saddle,) = [m for m in mg["morse_sets"] if not m["attractor"]]
    assert saddle["betti"] == [0, 1, 0]  # one unstable direction
    assert mg["figures"]["nontrivial_morse_sets"] == sum(not m["trivial"] for m in mg["morse_sets"])
    assert all(m["betti"] is not None for m in mg["morse_sets"])
    assert "non-trivial Morse sets" in r.output
    full = cli("export-dot", "--full")
    short = cli("export-dot")
    assert full.exit_code == short.exit_code == 0
    assert full.stdout == short.stdout and "hidden" not in short.stdout  # no trivial set: nothing to hide


from test_graph_stage import patched  # noqa: E402,F401  (the bistable dynamics fixture)
