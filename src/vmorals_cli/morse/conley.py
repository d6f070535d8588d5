"""Which Morse sets are trivial: the homology of a combinatorial index pair (pure functions, no I/O).

For a Morse set M of the cell graph F (a strongly connected set of cells), the pair of cell sets

    P1 = M ∪ F(M),    P0 = F(M) \\ M

is a combinatorial index pair (Bush et al. 2012, "Combinatorial-topological framework for the analysis of global
dynamics", Chaos 22): no path leads from P0 back to M (M is a strongly connected component, so a cell of F(M) that
could return would belong to M), so P0 is positively invariant relative to P1 and every path leaving M leaves
through P0. Its geometric realisation (|P1|, |P0|), the unions of the closed cubes, is an index pair of the
isolated invariant set that M encloses when F is an outer approximation of the map; the relative homology
H(|P1|, |P0|) is the homology part of that set's Conley index.

**Trivial**: every relative Betti number (over GF(2)) is zero. A zero homology makes the Conley index trivial, so a
set flagged trivial isolates nothing worth showing (a cell that the padding δ makes recurrent on a flow going
through, say). The converse does not hold: a set with non-zero homology whose index map is nilpotent also has a
trivial Conley index (CMGDB's Leray reduction would tell); such sets are kept. So the test is conservative: it
never hides a set whose index is non-trivial.

Cells are the grid's flat ids (morse.grid); faces of the cubical complex are points of the doubled lattice
(coordinates 0..2n per axis: even = a vertex coordinate, odd = an interval), a face's dimension is its number of
odd coordinates. The boundary maps are found by sorted search over the face keys; ranks over GF(2) by column
reduction with Python integers as bit sets.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from .grid import Grid

__all__ = ["index_pair", "relative_betti", "morse_set_betti", "exit_cells", "is_trivial"]


def index_pair(adjacency: Any, members: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P1, P0) as positions among the valid cells: P1 = M ∪ F(M), P0 = F(M) \\ M, for M given by ``members``."""
    members = np.unique(np.asarray(members, dtype=np.int64))
    image = np.unique(adjacency[members].indices) if members.size else np.zeros(0, np.int64)
    p0 = np.setdiff1d(image, members)
    return np.union1d(members, image), p0


def _faces(grid: Grid, flat: np.ndarray) -> np.ndarray:
    """Sorted unique keys (doubled-lattice flat index) of every face of the closed cubes ``flat``."""
    d, n = grid.dim, grid.n
    if flat.size == 0:
        return np.zeros(0, dtype=np.int64)
    idx = np.stack(np.unravel_index(np.asarray(flat, dtype=np.int64), (n,) * d), axis=1)
    offsets = np.array(list(itertools.product((0, 1, 2), repeat=d)), dtype=np.int64)
    pts = (2 * idx[:, None, :] + offsets[None, :, :]).reshape(-1, d)
    return np.unique(np.ravel_multi_index(tuple(pts.T), (2 * n + 1,) * d))


def _rank_gf2(columns: list[int]) -> int:
    """Rank over GF(2) of the matrix whose columns are the bit sets ``columns`` (column reduction by lowest pivot)."""
    pivots: dict[int, int] = {}
    rank = 0
    for col in columns:
        while col:
            low = col.bit_length() - 1
            other = pivots.get(low)
            if other is None:
                pivots[low] = col
                rank += 1
                break
            col ^= other
    return rank


def _boundary_columns(faces: np.ndarray, odd: np.ndarray, rows: np.ndarray, strides: list[int]) -> list[int]:
    """The boundary of each face of ``faces`` (sorted keys; ``odd`` = its odd-coordinate axes) as a bit set over
    ``rows`` (the sorted keys of the faces one dimension lower); faces not in ``rows`` (those in |P0|) are zero."""
    col_parts, row_parts = [], []
    for j, stride in enumerate(strides):
        along = np.flatnonzero(odd[:, j])
        for side in (-stride, stride):
            key = faces[along] + side
            pos = np.minimum(np.searchsorted(rows, key), max(rows.size - 1, 0))
            hit = rows[pos] == key if rows.size else np.zeros(key.size, dtype=bool)
            col_parts.append(along[hit])
            row_parts.append(pos[hit])
    bits = [0] * faces.size
    if col_parts:  # distinct rows per column: OR = XOR
        for c, r in zip(np.concatenate(col_parts).tolist(), np.concatenate(row_parts).tolist()):
            bits[c] |= 1 << r
    return bits


def relative_betti(grid: Grid, p1_cells: np.ndarray, p0_cells: np.ndarray) -> list[int]:
    """Betti numbers b_0 .. b_d over GF(2) of (|P1|, |P0|), the unions of the closed cubes of two sets of flat cell
    ids (P0 within P1)."""
    d, m = grid.dim, 2 * grid.n + 1
    rel = np.setdiff1d(_faces(grid, p1_cells), _faces(grid, p0_cells))
    odd = np.stack(np.unravel_index(rel, (m,) * d), axis=1) % 2 == 1
    dims = odd.sum(axis=1)
    by_dim = [rel[dims == k] for k in range(d + 1)]  # sorted keys: row/column k of the boundary maps
    strides = [m ** (d - 1 - j) for j in range(d)]
    ranks = [0] * (d + 2)  # ranks[k] = rank of the boundary map C_k -> C_{k-1}
    for k in range(1, d + 1):
        ranks[k] = _rank_gf2(_boundary_columns(by_dim[k], odd[dims == k], by_dim[k - 1], strides))
    return [len(by_dim[k]) - ranks[k] - ranks[k + 1] for k in range(d + 1)]


def morse_set_betti(grid: Grid, cells: np.ndarray, adjacency: Any, members: np.ndarray) -> list[int]:
    """Relative Betti numbers of the index pair of one Morse set (``members`` = positions among the valid
    ``cells``; ``adjacency`` = F over the valid cells, CSR)."""
    p1, p0 = index_pair(adjacency, members)
    cells = np.asarray(cells, dtype=np.int64)
    return relative_betti(grid, cells[p1], cells[p0])


def exit_cells(adjacency: Any, members: np.ndarray) -> int:
    """How many cells outside the set its image reaches (|P0|): 0 for a set that F maps into itself (an attracting
    block of the model); a leaf of the Morse graph with exits has paths that leave the model."""
    return int(index_pair(adjacency, members)[1].size)


def is_trivial(betti: list[int]) -> bool:
    """Zero homology of the index pair: a trivial Conley index (module doc)."""
    return not any(betti)
