"""The cell graph F of a map g over the valid cells of a grid.

What is implemented, exactly:

1. g is evaluated once per vertex of the valid cells (``evaluate_vertices``), in batches of ``batch_size`` points.
2. Lipschitz estimate (``lipschitz_estimate``): L = the ``quantile`` (1 = the max) over pairs (v, v + h_k e_k) of
   lattice-adjacent vertices that both belong to the valid cells of ``|g(v) - g(w)|_2 / h_k``. The max is a lower
   estimate of the true constant over C (finite differences along the grid axes only).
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

Speed: the steps work one axis at a time on contiguous (·,) arrays (the images of one axis, one corner's column
of ``corners``), never on (·, d) row gathers; the cells a box meets are enumerated with np.repeat, one axis at a
time, in C order (no integer division), a chunk of ``PAIRS_PER_CHUNK`` pairs at a time. The Lipschitz ratios of a
vertex set that fills at least half the lattice (all of it when every cell is valid) are slice differences of the
images laid out on the lattice, no neighbour look-up; the quantile partitions the ratios in place. When every cell
is valid the boxes are lattice-slice minima and maxima, one axis at a time, no corner gathers.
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
    "TooManyEdges",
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
    """|g(v) - g(w)| / |v - w| for every lattice-adjacent pair (v, w) of the vertex set (see module doc), axis by
    axis, by the id of v within an axis (the order of the ratios is not part of the contract: the quantile and the
    max do not depend on it). Each ratio is ``sqrt(einsum("ij,ij->i", diff, diff)) / h_k`` of the difference rows
    ``g(w) - g(v)``, whichever path computes it.

    Two paths, the same ratios in the same order: when the vertices are at least half the lattice (the whole of
    it when every cell is valid) and the images are floats, the images are laid out on the lattice and each axis's
    differences are one slice subtraction (:func:`_lattice_ratios`); else the neighbours are looked up vertex by
    vertex (:func:`_gathered_ratios`)."""
    vertices = np.asarray(vertices, dtype=np.int64)
    images = np.asarray(images)
    size = grid.num_lattice_vertices
    if images.ndim == 2 and images.shape == (vertices.size, grid.dim) and np.issubdtype(images.dtype, np.floating):
        if vertices.size == size:  # sorted unique ids: the whole lattice, in lattice order
            return _lattice_ratios(grid, images, None)
        if size <= DENSE_LIMIT and 2 * vertices.size >= size:
            lattice = np.zeros((size, grid.dim), dtype=images.dtype)
            lattice[vertices] = images
            present = np.zeros(size, dtype=bool)
            present[vertices] = True
            return _lattice_ratios(grid, lattice, present)
    return _gathered_ratios(grid, vertices, images)


def _lattice_ratios(grid: Grid, lattice: np.ndarray, present: np.ndarray | None) -> np.ndarray:
    """:func:`lipschitz_ratios` from the images of every lattice vertex ((n+1)^d, d), C order; ``present`` marks
    the vertices of the set (None: all). Along axis k the pairs are the lattice without its last layer (lower
    vertex v) against it without its first (v + e_k): one subtraction into a reused (pairs, d) buffer, the einsum
    of the gathered path into the output, sqrt and / h_k in place; pairs with an absent end are dropped after."""
    d, n, n1 = grid.dim, grid.n, grid.n + 1
    shape = (n1,) * d
    img = lattice.reshape(shape + (d,))
    per_axis = n * n1 ** (d - 1)
    buf = np.empty(per_axis * d, dtype=lattice.dtype)
    rows = buf.reshape(per_axis, d)
    out = np.empty(d * per_axis, dtype=lattice.dtype)
    keep = None if present is None else np.empty(d * per_axis, dtype=bool)
    mask = None if present is None else present.reshape(shape)
    for k in range(d):
        upper = (slice(None),) * k + (slice(1, None),)
        lower = (slice(None),) * k + (slice(None, -1),)
        pair_shape = shape[:k] + (n,) + shape[k + 1 :]
        np.subtract(img[upper], img[lower], out=buf.reshape(pair_shape + (d,)))
        r = out[k * per_axis : (k + 1) * per_axis]
        np.einsum("ij,ij->i", rows, rows, out=r)
        np.sqrt(r, out=r)
        r /= float(grid.h[k])
        if keep is not None:
            np.logical_and(mask[upper], mask[lower], out=keep[k * per_axis : (k + 1) * per_axis].reshape(pair_shape))
    return out if keep is None else out[keep]


def _gathered_ratios(grid: Grid, vertices: np.ndarray, images: np.ndarray) -> np.ndarray:
    """:func:`lipschitz_ratios` by looking up each vertex's neighbour along each axis (a lattice table, or a
    binary search above ``DENSE_LIMIT``)."""
    d, n1 = grid.dim, grid.n + 1
    vertices = np.asarray(vertices, dtype=np.int64)
    images = np.asarray(images)
    columns = [np.ascontiguousarray(images[:, j]) for j in range(d)]  # contiguous gathers, not (·, d) row gathers
    table = None
    if grid.num_lattice_vertices <= DENSE_LIMIT:  # position of each lattice vertex, -1 when not in the set
        table = np.full(grid.num_lattice_vertices, -1, dtype=np.int64)
        table[vertices] = np.arange(vertices.size, dtype=np.int64)
    out: list[np.ndarray] = []
    for k in range(d):
        stride = n1 ** (d - 1 - k)
        coord = (vertices // stride if stride > 1 else vertices) % n1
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
        near, far = cand[ok], pos[ok]
        diff = np.empty((near.size, d), dtype=images.dtype)
        for j, col in enumerate(columns):
            np.subtract(col[far], col[near], out=diff[:, j])
        out.append(np.sqrt(np.einsum("ij,ij->i", diff, diff)) / float(grid.h[k]))
    return np.concatenate(out) if out else np.zeros(0)


def lipschitz_estimate(grid: Grid, vertices: np.ndarray, images: np.ndarray, quantile: float = 1.0) -> float:
    """The ``quantile`` of the adjacent-pair ratios of :func:`lipschitz_ratios`: 1.0 gives the max, the classic
    global (conservative) estimate; a lower quantile ignores the few steep pairs across a separatrix."""
    ratios = lipschitz_ratios(grid, vertices, images)
    if ratios.size == 0:
        return 0.0
    if quantile >= 1.0:
        return float(ratios.max())
    return float(np.quantile(ratios, quantile, overwrite_input=True))  # ratios is ours: partitioned in place


def delta_from_lipschitz(grid: Grid, lipschitz: float, factor: float = 1.0) -> float:
    """δ = factor · L · (half the cell diagonal)."""
    return float(factor) * float(lipschitz) * grid.half_diagonal


def image_boxes(images: np.ndarray, corners: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) (C, d) of the δ-padded bounding box of each cell's corner images (transposes of C-order
    (d, C) arrays: one axis of all the cells is contiguous)."""
    images = np.asarray(images)
    corners = np.asarray(corners)
    columns = [corners[:, j] for j in range(corners.shape[1])]
    d, C = images.shape[1], corners.shape[0]
    lo = np.empty((d, C), dtype=images.dtype)
    hi = np.empty((d, C), dtype=images.dtype)
    img = np.empty(C, dtype=images.dtype)
    # one contiguous gather per (axis, corner) and a running min/max: faster than gathering (C, d) rows or reducing
    # a (C, 2^d, d) gather over its short axis
    for k in range(d):
        axis = np.ascontiguousarray(images[:, k])
        np.take(axis, columns[0], out=lo[k])
        hi[k] = lo[k]
        for col in columns[1:]:
            np.take(axis, col, out=img)
            np.minimum(lo[k], img, out=lo[k])
            np.maximum(hi[k], img, out=hi[k])
    lo -= delta
    hi += delta
    return lo.T, hi.T


def _lattice_boxes(grid: Grid, images: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`image_boxes` of every cell of the grid from the images of every lattice vertex, no corner gathers:
    the min (max) over a cell's 2^d corners is taken one lattice axis at a time (the two layers of axis j, then
    the next axis: d slice minima instead of 2^d - 1 gathers and minima). The same values as image_boxes' (a min
    over the same corners; only the sign of a zero may come from another corner, and ±0 give the same cells)."""
    d, n, n1 = grid.dim, grid.n, grid.n + 1
    lo = np.empty((d, n**d), dtype=images.dtype)
    hi = np.empty((d, n**d), dtype=images.dtype)
    axis = np.empty((n1,) * d, dtype=images.dtype)
    # the partial minima / maxima, ping-pong between two buffers each, reused for every axis (fresh memory costs)
    scratch = np.empty((2, 2, n * n1 ** (d - 1)), dtype=images.dtype) if d > 1 else None
    for k in range(d):
        np.copyto(axis, images[:, k].reshape((n1,) * d))
        low = high = axis
        for j in range(d):
            first, second = (slice(None),) * j + (slice(None, -1),), (slice(None),) * j + (slice(1, None),)
            shape = (n,) * (j + 1) + (n1,) * (d - 1 - j)
            size = n ** (j + 1) * n1 ** (d - 1 - j)
            if j == d - 1:
                out_low, out_high = lo[k].reshape(shape), hi[k].reshape(shape)
            else:
                out_low, out_high = scratch[0, j % 2, :size].reshape(shape), scratch[1, j % 2, :size].reshape(shape)
            low = np.minimum(low[first], low[second], out=out_low)
            high = np.maximum(high[first], high[second], out=out_high)
    lo -= delta
    hi += delta
    return lo.T, hi.T


def _target_lookup(grid: Grid, cells: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    if grid.num_cells <= DENSE_LIMIT:
        if cells.size == grid.num_cells:  # every cell is valid (sorted unique ids): the position is the id
            return lambda flat: flat.astype(np.int32)
        table = np.full(grid.num_cells, -1, dtype=np.int32)
        table[cells] = np.arange(cells.size, dtype=np.int32)
        return lambda flat: table[flat]

    def look(flat: np.ndarray) -> np.ndarray:
        pos = np.searchsorted(cells, flat)
        pos[pos >= cells.size] = 0
        return np.where(cells[pos] == flat, pos, -1).astype(np.int32)

    return look


def _box_targets(base: np.ndarray, widths: list[np.ndarray], strides: list[int]) -> np.ndarray:
    """Flat ids of the grid cells in each box, box by box, in C order (so sorted within a box): box i is the
    product over axes k of ``base_k + range(widths[k][i])``, ``base`` its first cell. One axis at a time, each
    partial box is repeated over the next axis's range (np.repeat: no division)."""
    flat = base
    for k, stride in enumerate(strides):
        wk = widths[k]
        if not np.any(wk != 1):
            continue
        total = int(wk.sum())
        start = np.cumsum(wk) - wk
        step = np.arange(total, dtype=np.int64) - np.repeat(start, wk)
        if stride != 1:
            step *= stride
        flat = np.repeat(flat, wk) + step
        widths = widths[: k + 1] + [np.repeat(w, wk) for w in widths[k + 1 :]]
    return flat


class TooManyEdges(MemoryError):
    """The image boxes cover more (cell, target) pairs than ``build_cell_graph``'s ``max_pairs``: raised before any
    edge is made."""

    def __init__(self, pairs: int, max_pairs: int):
        super().__init__(f"{pairs} cell pairs, more than {max_pairs}")
        self.pairs, self.max_pairs = pairs, max_pairs


def build_cell_graph(
    grid: Grid, cells: np.ndarray, corners: np.ndarray, images: np.ndarray, delta: float,
    max_pairs: int | None = None,
) -> CellGraph:
    """F among ``cells`` (sorted flat ids) from the vertex ``images`` (see module doc for the rule). With
    ``max_pairs``, :class:`TooManyEdges` is raised, before the edges are made, when the image boxes cover more (cell,
    target) pairs than that (a map that spreads each cell over many cells can need far more memory than the grid)."""
    if delta < 0:
        raise ValueError("delta must be >= 0")
    d, n = grid.dim, grid.n
    C = cells.size
    if C == grid.num_cells and np.shape(images) == (grid.num_lattice_vertices, d):  # every cell and vertex
        lo, hi = _lattice_boxes(grid, np.asarray(images), delta)
    else:
        lo, hi = image_boxes(images, corners, delta)
    lower, upper, h = grid.lower, grid.upper, grid.h
    # Closed-box intersection: cell j = [a + j h, a + (j+1) h] meets [lo, hi] iff (lo-a)/h - 1 <= j <= (hi-a)/h.
    # One axis at a time over the (d, C) layout of the boxes.
    jlo: list[np.ndarray] = []
    width: list[np.ndarray] = []
    leaves = np.zeros(C, dtype=bool)
    empty = np.zeros(C, dtype=bool)
    t = np.empty(C, dtype=np.result_type(lo.dtype, lower.dtype))
    for k in range(d):
        lk, hk = lo.T[k], hi.T[k]
        # a = ceil(clip((lk - lower) / h - 1, -2, n + 1)), b = floor(clip((hk - lower) / h, -2, n + 1)), as ints:
        # the same operations in place in one buffer
        np.subtract(lk, lower[k], out=t)
        t /= h[k]
        t -= 1.0
        np.clip(t, -2.0, n + 1.0, out=t)
        a = np.ceil(t, out=t).astype(np.int64)
        np.subtract(hk, lower[k], out=t)
        t /= h[k]
        np.clip(t, -2.0, n + 1.0, out=t)
        b = np.floor(t, out=t).astype(np.int64)
        leaves |= (a < 0) | (b > n - 1)
        np.clip(a, 0, n - 1, out=a)
        np.clip(b, 0, n - 1, out=b)
        b -= a
        b += 1
        jlo.append(a)
        width.append(b)
        empty |= (lk > upper[k]) | (hk < lower[k])
    counts = np.ones(C, dtype=np.int64)
    for k in range(d):
        width[k][empty] = 0
        np.maximum(width[k], 0, out=width[k])
        counts *= width[k]
    if max_pairs is not None and int(counts.sum()) > max_pairs:
        raise TooManyEdges(int(counts.sum()), max_pairs)
    strides = [1 << (grid.subdiv * (d - 1 - k)) for k in range(d)]  # n^(d-1-k): the C-order flat id
    first = jlo[0] * strides[0]
    for k in range(1, d):
        first += jlo[k] * strides[k]
    del jlo
    lookup = _target_lookup(grid, cells)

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
        tgt = lookup(_box_targets(first[s:e], [w[s:e] for w in width], strides))
        if tgt.size == 0:
            s = e
            continue
        ok = tgt >= 0
        row_counts[s:e] = cnt
        if not np.all(ok):
            # the source of each dropped pair: the box whose run of targets holds its position
            bad = s + np.searchsorted(cum[s:e] - base, np.flatnonzero(~ok), side="right")
            dropped += int(bad.size)
            outside[bad] = True
            row_counts[s:e] -= np.bincount(bad - s, minlength=e - s)
            tgt = tgt[ok]
        index_parts.append(tgt)
        s = e
    indptr = np.zeros(C + 1, dtype=np.int64)
    np.cumsum(row_counts, out=indptr[1:])
    if len(index_parts) == 1:
        indices = index_parts[0]
    else:
        indices = np.concatenate(index_parts) if index_parts else np.zeros(0, dtype=np.int32)
    if indptr[-1] < np.iinfo(np.int32).max:
        indptr = indptr.astype(np.int32)
    adj = sp.csr_matrix((np.ones(indices.size), indices.astype(np.int32, copy=False), indptr), shape=(C, C))
    adj.has_sorted_indices = True
    return CellGraph(adjacency=adj, leaves_grid=leaves, dropped_targets=dropped, outside_valid=outside)
