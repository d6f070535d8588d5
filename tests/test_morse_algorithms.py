"""Hand-built cell graphs with known SCCs, Morse sets, Morse graph, attractors and basins."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from vmorals_cli.morse import morse as ms


def _graph(n, edges):
    r, c = zip(*edges) if edges else ((), ())
    return sp.csr_matrix((np.ones(len(r)), (r, c)), shape=(n, n))


# 0<->1 (Morse set, not an attractor), 1->2, 0->5; 2 self-loop (attractor); 5<->6 (attractor);
# 3 -> 0 (reaches both attractors: ambiguous); 4 -> 2 (unique basin); 7 has no edge (only leaves the grid).
EDGES = [(0, 1), (1, 0), (1, 2), (0, 5), (2, 2), (5, 6), (6, 5), (3, 0), (4, 2)]


def test_sccs_morse_sets_and_attractors():
    adj = _graph(8, EDGES)
    ncomp, labels, cyclic = ms.strong_components(adj)
    assert labels[0] == labels[1] and labels[5] == labels[6]
    assert len({labels[i] for i in (0, 2, 3, 4, 5, 7)}) == 6
    assert ncomp == 6
    d = ms.morse_decomposition(adj)
    assert [s.tolist() for s in d.morse_sets] == [[0, 1], [2], [5, 6]]
    assert d.morse_of_cell.tolist() == [0, 0, 1, -1, -1, 2, 2, -1]
    assert d.edges == [(0, 1), (0, 2)]
    assert d.attractors == [1, 2]


def test_singleton_without_self_loop_is_not_a_morse_set():
    adj = _graph(3, [(0, 1), (1, 2)])
    assert ms.morse_decomposition(adj).num_morse_sets == 0
    adj = _graph(3, [(0, 1), (1, 2), (1, 1)])
    d = ms.morse_decomposition(adj)
    assert [s.tolist() for s in d.morse_sets] == [[1]] and d.attractors == [0]


def test_basins_unique_ambiguous_none():
    adj = _graph(8, EDGES)
    d = ms.morse_decomposition(adj)
    b = ms.basins(adj, d.morse_sets, d.attractors)
    A, N = ms.AMBIGUOUS, ms.NO_BASIN
    assert b.basin.tolist() == [A, A, 1, A, 1, 2, 2, N]
    assert b.reach[3].tolist() == [True, True] and b.reach[7].tolist() == [False, False]
    assert b.counts() == {"basin_1": 2, "basin_2": 2, "ambiguous": 3, "none": 1}


def test_morse_graph_is_transitively_reduced_through_trivial_cells():
    # M0 = {0,1} -> cell 2 (trivial) -> M1 = {3} -> M2 = {4,5}; and M0 -> M2 directly: the reduced graph is a chain.
    adj = _graph(6, [(0, 1), (1, 0), (1, 2), (2, 3), (3, 3), (3, 4), (4, 5), (5, 4), (0, 4)])
    d = ms.morse_decomposition(adj)
    assert d.reachable == {0: {1, 2}, 1: {2}, 2: set()}
    assert d.edges == [(0, 1), (1, 2)]
    assert d.attractors == [2]


def test_the_transitive_reduction_is_networkx_s():
    """reduced_morse_graph (plain Python) against networkx.transitive_reduction on random DAGs: transitively
    closed (as morse_decomposition passes them) and not; a cycle raises as networkx does."""
    import networkx as nx
    import pytest

    rng = np.random.default_rng(5)
    for trial in range(60):
        num = int(rng.integers(1, 25))
        rank = rng.permutation(num)  # a random topological order
        p = rng.uniform(0.02, 0.5)
        reachable = {i: {j for j in range(num) if rank[j] > rank[i] and rng.random() < p} for i in range(num)}
        dag = nx.DiGraph()
        dag.add_nodes_from(range(num))
        dag.add_edges_from((i, j) for i, js in reachable.items() for j in js)
        if trial % 2:  # closed, as the Morse sets' reachability
            reachable = {i: set(nx.descendants(dag, i)) for i in range(num)}
        assert ms.reduced_morse_graph(num, reachable) == sorted(nx.transitive_reduction(dag).edges())
    with pytest.raises(nx.NetworkXError):
        ms.reduced_morse_graph(3, {0: {1}, 1: {2}, 2: {0}})
