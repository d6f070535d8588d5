"""Morse sets, the Morse graph, attractors and basins of a cell graph F (a scipy CSR matrix).

- Morse sets: strongly connected components of F that hold a cycle (more than one cell, or one cell with a
  self-loop), numbered by their smallest cell position (a stable order, the same for every engine).
- Morse graph: i -> j when Morse set j is reachable from Morse set i in F, transitively reduced (the small DAG's
  transitive reduction, the same edges as networkx's). Attractors: Morse sets from which no other Morse set is
  reachable (the leaves).
- Basins: for each attractor, the cells with a path in F to it (one reverse breadth-first search per attractor on
  F transposed). A cell is in the basin of A when A is the only attractor it reaches, ambiguous when it reaches
  several, and has none when it reaches no attractor (all its paths leave the model). The same search runs for
  any chosen set of "terminal" Morse sets (see vmorals_cli.labelling): paths then end at the first one they enter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, connected_components

__all__ = [
    "MorseDecomposition",
    "Basins",
    "AMBIGUOUS",
    "NO_BASIN",
    "strong_components",
    "morse_decomposition",
    "reduced_morse_graph",
    "collapsed_edges",
    "basins",
]

AMBIGUOUS = -1
NO_BASIN = -2


@dataclass
class MorseDecomposition:
    """Morse sets of F (cell positions), the reduced Morse graph and its attractors."""

    num_sccs: int
    morse_sets: list[np.ndarray]  # sorted cell positions of each Morse set
    morse_of_cell: np.ndarray  # (C,) int32: Morse set id of each cell, -1 when in none
    edges: list[tuple[int, int]]  # transitively reduced Morse graph
    reachable: dict[int, set[int]]  # Morse sets reachable from each one (the full order)
    attractors: list[int]  # Morse set ids with no other Morse set reachable

    @property
    def num_morse_sets(self) -> int:
        return len(self.morse_sets)


@dataclass
class Basins:
    """Which attractors each cell reaches."""

    attractors: list[int]  # Morse set id of each column of ``reach``
    reach: np.ndarray  # (C, a) bool: cell reaches attractor
    basin: np.ndarray  # (C,) int32: attractor's Morse set id, AMBIGUOUS (-1) or NO_BASIN (-2)

    def counts(self) -> dict[str, int]:
        out = {f"basin_{a}": int(np.count_nonzero(self.basin == a)) for a in self.attractors}
        out["ambiguous"] = int(np.count_nonzero(self.basin == AMBIGUOUS))
        out["none"] = int(np.count_nonzero(self.basin == NO_BASIN))
        return out


def _as_graph(adj: sp.spmatrix) -> sp.csr_matrix:
    adj = sp.csr_matrix(adj)
    if adj.dtype != np.float64:
        adj = adj.astype(np.float64)
    return adj


def _row_of_entries(adj: sp.csr_matrix) -> np.ndarray:
    """The row of each stored entry of a CSR matrix (int32 when the row count allows)."""
    n = adj.shape[0]
    dtype = np.int32 if n < np.iinfo(np.int32).max else np.int64
    return np.repeat(np.arange(n, dtype=dtype), np.diff(adj.indptr))


def strong_components(adj: sp.spmatrix) -> tuple[int, np.ndarray, np.ndarray]:
    """(number of SCCs, label of each cell, whether each SCC holds a cycle)."""
    adj = _as_graph(adj)
    n = adj.shape[0]
    if n == 0:
        return 0, np.zeros(0, dtype=np.int32), np.zeros(0, dtype=bool)
    ncomp, labels = connected_components(adj, directed=True, connection="strong")
    sizes = np.bincount(labels, minlength=ncomp)
    rows = _row_of_entries(adj)
    loops = rows[adj.indices == rows]
    cyclic = sizes > 1
    cyclic[labels[loops]] = True
    return int(ncomp), labels.astype(np.int32, copy=False), cyclic


def reduced_morse_graph(num: int, reachable: dict[int, set[int]]) -> list[tuple[int, int]]:
    """The transitive reduction of the reachability order among ``num`` Morse sets, as sorted edges: i -> j for
    each j reachable from i but from none of i's other successors (networkx's ``transitive_reduction``, here in
    plain Python: no networkx import in the graph stage). A cycle is not an order: networkx raises on it."""
    succ: dict[int, set[int]] = {i: set() for i in range(num)}
    for i, js in reachable.items():
        succ.setdefault(i, set()).update(js)
        for j in js:
            succ.setdefault(j, set())
    below = _descendants(succ)
    if below is None:
        import networkx as nx

        dag = nx.DiGraph()
        dag.add_nodes_from(range(num))
        dag.add_edges_from((i, j) for i, js in reachable.items() for j in js)
        return sorted(nx.transitive_reduction(dag).edges())
    edges = []
    for i, js in succ.items():
        direct = set(js)
        for j in js:
            direct -= below[j]
        edges.extend((i, j) for j in direct)
    return sorted(edges)


def _descendants(succ: dict[int, set[int]]) -> dict[int, set[int]] | None:
    """The nodes reachable from each node of a directed graph by one edge or more; None when it has a cycle."""
    indegree = dict.fromkeys(succ, 0)
    for js in succ.values():
        for j in js:
            indegree[j] += 1
    order = [i for i, k in indegree.items() if k == 0]  # Kahn's topological order
    for i in order:
        for j in succ[i]:
            indegree[j] -= 1
            if indegree[j] == 0:
                order.append(j)
    if len(order) < len(succ):
        return None
    below: dict[int, set[int]] = {}
    for i in reversed(order):
        below[i] = set(succ[i]).union(*(below[j] for j in succ[i]))
    return below


def collapsed_edges(edges: list[tuple[int, int]], keep: set[int]) -> list[tuple[int, int]]:
    """The Morse graph restricted to the Morse sets ``keep``: i -> j when j is reachable from i (through any sets,
    kept or not), transitively reduced. Used to hide trivial Morse sets (morse.conley) from the displayed graph."""
    import networkx as nx

    full = nx.DiGraph(list(edges))
    full.add_nodes_from(keep)
    order = nx.DiGraph()
    order.add_nodes_from(keep)
    for i in keep:
        order.add_edges_from((i, j) for j in nx.descendants(full, i) if j in keep)
    return sorted(nx.transitive_reduction(order).edges())


def _reachable_sets(adj: sp.csr_matrix, morse_of_cell: np.ndarray, morse_sets: list[np.ndarray]) -> dict[int, set[int]]:
    """The Morse sets reachable from each Morse set in F: one breadth-first search from each set's first cell (a
    lone Morse set reaches no other)."""
    reachable: dict[int, set[int]] = {i: set() for i in range(len(morse_sets))}
    if len(morse_sets) <= 1:
        return reachable
    hit = np.zeros(len(morse_sets) + 1, dtype=bool)  # slot j + 1: Morse set j reached; slot 0: no Morse set
    for i, cells in enumerate(morse_sets):
        reached = breadth_first_order(adj, int(cells[0]), directed=True, return_predecessors=False)
        hit[:] = False
        hit[morse_of_cell[reached] + 1] = True
        hit[i + 1] = False
        reachable[i] = {int(j) for j in np.flatnonzero(hit[1:])}
    return reachable


def morse_decomposition(adj: sp.spmatrix) -> MorseDecomposition:
    """Morse sets, Morse graph and attractors of F (see module doc)."""
    adj = _as_graph(adj)
    ncomp, labels, cyclic = strong_components(adj)
    n = adj.shape[0]
    # Number Morse sets by their smallest cell position (the first cell of each cyclic SCC).
    in_set = np.flatnonzero(cyclic[labels])  # increasing positions
    set_labels = labels[in_set]
    first = np.full(max(ncomp, 1), n, dtype=np.int64)
    np.minimum.at(first, set_labels, in_set)
    comp_ids = np.flatnonzero(cyclic)
    comp_ids = comp_ids[np.argsort(first[comp_ids], kind="stable")]
    comp_to_morse = np.full(max(ncomp, 1), -1, dtype=np.int32)
    comp_to_morse[comp_ids] = np.arange(comp_ids.size, dtype=np.int32)
    morse_of_cell = comp_to_morse[labels]
    ids = morse_of_cell[in_set]
    by_set = np.argsort(ids, kind="stable")  # stable: increasing positions within each set
    bounds = np.searchsorted(ids[by_set], np.arange(comp_ids.size + 1))
    morse_sets = [in_set[by_set[bounds[i] : bounds[i + 1]]] for i in range(comp_ids.size)]
    reachable = _reachable_sets(adj, morse_of_cell, morse_sets)
    attractors = [i for i in range(len(morse_sets)) if not reachable[i]]
    edges = reduced_morse_graph(len(morse_sets), reachable)
    return MorseDecomposition(ncomp, morse_sets, morse_of_cell.astype(np.int32), edges, reachable, attractors)


def basins(adj: sp.spmatrix, morse_sets: list[np.ndarray], attractors: list[int]) -> Basins:
    """Each cell's terminal sets by reverse breadth-first search from each (see module doc).

    ``morse_sets`` are cell positions; ``attractors`` the Morse set ids that end paths (the attractors, from any
    engine, or any chosen "terminal" Morse sets). Edges leaving a terminal set are cut first: a path ends at the
    first terminal set it enters. For the attractors this changes nothing (no attractor reaches another Morse set).
    """
    adj = _as_graph(adj)
    n = adj.shape[0]
    atts = [int(a) for a in attractors]
    term_of_cell = np.full(n, -1, dtype=np.int32)
    for a in atts:
        term_of_cell[np.asarray(morse_sets[a], dtype=np.int64)] = a
    src = term_of_cell[_row_of_entries(adj)]
    keep = (src < 0) | (term_of_cell[adj.indices] == src)
    del src
    cut = adj
    if not np.all(keep):  # the cut F, still CSR: a row's kept entries in their order
        kept = np.concatenate(([0], np.cumsum(keep, dtype=np.int64)))
        cut = sp.csr_matrix((adj.data[keep], adj.indices[keep], kept[adj.indptr]), shape=(n, n))
    rev = cut.T.tocsr()  # F transposed (the CSC of the cut F, read as CSR)
    reach = np.zeros((n, len(atts)), dtype=bool)
    for col, a in enumerate(atts):
        start = int(morse_sets[a][0])
        reach[breadth_first_order(rev, start, directed=True, return_predecessors=False), col] = True
    num = reach.sum(axis=1)
    basin = np.full(n, NO_BASIN, dtype=np.int32)
    basin[num > 1] = AMBIGUOUS
    one = num == 1
    if np.any(one):
        basin[one] = np.asarray(atts, dtype=np.int32)[np.argmax(reach[one], axis=1)]
    return Basins(attractors=atts, reach=reach, basin=basin)
