"""The cell graph F of a map g over the valid cells of a grid.

What is implemented, exactly:

1. g is evaluated once per vertex of the valid cells (``evaluate_vertices``), in batches of ``batch_size`` points.
2. Lipschitz estimate (``lipschitz_estimate``): L = max over pairs (v, v + h_k e_k) of lattice-adjacent vertices
   that both belong to the valid cells of ``|g(v) - g(w)|_2 / h_k``. It is a lower estimate of the true constant
   over C (finite differences along the grid axes only).
3. δ = factor · L · (half the cell diagonal) (``delta_from_lipschitz``) unless set by hand. With the true L and
   factor >= 1 every image g(x), x in a cell, lies within δ of the image of the cell's nearest corner.
4. Edges (``build_cell_graph``): for each valid cell c the box
   ``B(c) = [min_v g(v) - δ, max_v g(v) + δ]`` (componentwise over the 2^d corners v of c; this box contains the
   union of the closed δ-balls around the corner images). Edge c -> c' for every valid cell c' whose closed box
   meets B(c) (touching counts). B(c) is clipped to the grid; when it leaves the grid the cell is flagged
   ``leaves_grid``; grid cells it meets that are not valid are dropped and counted (``dropped_targets``): they
   leave the model and are not edges.

The result is a CSR matrix (float64 ones, int32 indices, sorted per row) among the valid cells, numbered by their
position in the sorted array of valid cell ids.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp

from .grid import DENSE_LIMIT, Grid

__all__ = [
    "CellGraph",
    "evaluate_vertices",
    "lipschitz_estimate",
    "delta_from_lipschitz",
    "image_boxes",
    "build_cell_graph",
]

#: Cell -> target pairs enumerated per chunk (bounds the temporary memory of the edge construction).
PAIRS_PER_CHUNK = 1 << 22


@dataclass
class CellGraph:
    """F among the valid cells, plus what left the model."""

    adjacency: sp.csr_matrix
    leaves_grid: np.ndarray  # (C,) bool: the cell's padded image box reaches outside the grid
    dropped_targets: int  # (cell, grid cell) pairs whose target is in the grid but not a valid cell
    outside_valid: np.ndarray  # (C,) bool: the cell has at least one dropped target

    @property
    def num_edges(self) -> int:
        return int(self.adjacency.nnz)


def evaluate_vertices(g: Callable[[np.ndarray], np.ndarray], points: np.ndarray, batch_size: int = 65536) -> np.ndarray:
    """g on (M, d) points, ``batch_size`` rows per call; returns float64 (M, d)."""
    points = np.asarray(points)
    out = np.empty(points.shape, dtype=np.float64)
    for s in range(0, points.shape[0], max(1, int(batch_size))):
        y = np.asarray(g(points[s : s + batch_size]))
        if y.shape != points[s : s + batch_size].shape:
            raise ValueError(f"the map returned shape {y.shape} for input {points[s : s + batch_size].shape}")
        out[s : s + batch_size] = y
    if not np.all(np.isfinite(out)):
        raise ValueError("the map returned NaN or infinite values")
    return out


def lipschitz_ratios(grid: Grid, vertices: np.ndarray, images: np.ndarray) -> np.ndarray:
    """|g(v) - g(w)| / |v - w| for every lattice-adjacent pair (v, w) of the vertex set (see module doc)."""
    d, n1 = grid.dim, grid.n + 1
    vertices = np.asarray(vertices, dtype=np.int64)
    table = None
    if grid.num_lattice_vertices <= DENSE_LIMIT:  # position of each lattice vertex, -1 when not in the set
        table = np.full(grid.num_lattice_vertices, -1, dtype=np.int64)
        table[vertices] = np.arange(vertices.size, dtype=np.int64)
    out: list[np.ndarray] = []
    for k in range(d):
        stride = n1 ** (d - 1 - k)
        coord = (vertices // stride) % n1
        cand = np.flatnonzero(coord < grid.n)
        w = vertices[cand] + stride
        if table is not None:
            pos = table[w]
            ok = pos >= 0
        else:
            pos = np.searchsorted(vertices, w)
            pos[pos >= vertices.size] = 0
            ok = vertices[pos] == w
        if not np.any(ok):
            continue
        diff = images[pos[ok]] - images[cand[ok]]
        out.append(np.sqrt(np.einsum("ij,ij->i", diff, diff)) / float(grid.h[k]))
    return np.concatenate(out) if out else np.zeros(0)


def lipschitz_estimate(grid: Grid, vertices: np.ndarray, images: np.ndarray, quantile: float = 1.0) -> float:
    """The ``quantile`` of the adjacent-pair ratios of :func:`lipschitz_ratios`: 1.0 gives the max, the classic
    global (conservative) estimate; a lower quantile ignores the few steep pairs across a separatrix."""
    ratios = lipschitz_ratios(grid, vertices, images)
    if ratios.size == 0:
        return 0.0
    return float(ratios.max()) if quantile >= 1.0 else float(np.quantile(ratios, quantile))


def delta_from_lipschitz(grid: Grid, lipschitz: float, factor: float = 1.0) -> float:
    """δ = factor · L · (half the cell diagonal)."""
    return float(factor) * float(lipschitz) * grid.half_diagonal


def image_boxes(images: np.ndarray, corners: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) (C, d) of the δ-padded bounding box of each cell's corner images."""
    # one (C, d) gather per corner and running min/max: faster than reducing a (C, 2^d, d) gather over its short axis
    lo = images[corners[:, 0]]
    hi = lo.copy()
    for j in range(1, corners.shape[1]):
        img = images[corners[:, j]]
        np.minimum(lo, img, out=lo)
        np.maximum(hi, img, out=hi)
    lo -= delta
    hi += delta
    return lo, hi


def _target_lookup(grid: Grid, cells: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    if grid.num_cells <= DENSE_LIMIT:
        table = np.full(grid.num_cells, -1, dtype=np.int32)
        table[cells] = np.arange(cells.size, dtype=np.int32)
        return lambda flat: table[flat]

    def look(flat: np.ndarray) -> np.ndarray:
        pos = np.searchsorted(cells, flat)
        pos[pos >= cells.size] = 0
        return np.where(cells[pos] == flat, pos, -1).astype(np.int32)

    return look


def build_cell_graph(
    grid: Grid, cells: np.ndarray, corners: np.ndarray, images: np.ndarray, delta: float
) -> CellGraph:
    """F among ``cells`` (sorted flat ids) from the vertex ``images`` (see module doc for the rule)."""
    if delta < 0:
        raise ValueError("delta must be >= 0")
    d, n = grid.dim, grid.n
    C = cells.size
    lo, hi = image_boxes(images, corners, delta)
    # Closed-box intersection: cell j = [a + j h, a + (j+1) h] meets [lo, hi] iff (lo-a)/h - 1 <= j <= (hi-a)/h.
    flo = np.clip((lo - grid.lower) / grid.h - 1.0, -2.0, n + 1.0)
    fhi = np.clip((hi - grid.lower) / grid.h, -2.0, n + 1.0)
    jlo = np.ceil(flo).astype(np.int64)
    jhi = np.floor(fhi).astype(np.int64)
    leaves = np.any((jlo < 0) | (jhi > n - 1), axis=1)
    np.clip(jlo, 0, n - 1, out=jlo)
    np.clip(jhi, 0, n - 1, out=jhi)
    width = jhi - jlo + 1
    empty = np.any((lo > grid.upper) | (hi < grid.lower), axis=1)
    width[empty] = 0
    counts = np.prod(np.maximum(width, 0), axis=1)
    lookup = _target_lookup(grid, cells)
    strides = np.array([n ** (d - 1 - k) for k in range(d)], dtype=np.int64)

    row_counts = np.zeros(C, dtype=np.int64)
    index_parts: list[np.ndarray] = []
    outside = np.zeros(C, dtype=bool)
    dropped = 0
    cum = np.cumsum(counts)
    s = 0
    while s < C:
        base = cum[s - 1] if s else 0
        e = int(np.searchsorted(cum, base + PAIRS_PER_CHUNK, side="right"))
        e = max(e, s + 1)
        cnt = counts[s:e]
        total = int(cnt.sum())
        if total == 0:
            s = e
            continue
        if np.all(cnt == 1):  # every box meets exactly one cell (a contracting map): no enumeration
            src = np.arange(s, e, dtype=np.int64)
            flat = jlo[s:e] @ strides
        else:
            src = np.repeat(np.arange(s, e, dtype=np.int64), cnt)
            first = np.repeat(np.cumsum(cnt) - cnt, cnt)
            local = np.arange(total, dtype=np.int64) - first
            flat = np.zeros(total, dtype=np.int64)
            for k in range(d - 1, -1, -1):
                wk = width[src, k]
                flat += (jlo[src, k] + local % wk) * strides[k]
                local //= wk
        tgt = lookup(flat)
        ok = tgt >= 0
        if not np.all(ok):
            bad = src[~ok]
            dropped += int(bad.size)
            outside[bad] = True
        row_counts[s:e] = np.bincount(src[ok] - s, minlength=e - s)
        index_parts.append(tgt[ok])
        s = e
    indptr = np.zeros(C + 1, dtype=np.int64)
    np.cumsum(row_counts, out=indptr[1:])
    indices = np.concatenate(index_parts) if index_parts else np.zeros(0, dtype=np.int32)
    if indptr[-1] < np.iinfo(np.int32).max:
        indptr = indptr.astype(np.int32)
    adj = sp.csr_matrix((np.ones(indices.size), indices.astype(np.int32, copy=False), indptr), shape=(C, C))
    adj.has_sorted_indices = True
    return CellGraph(adjacency=adj, leaves_grid=leaves, dropped_targets=dropped, outside_valid=outside)
