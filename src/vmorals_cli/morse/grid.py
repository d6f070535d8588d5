"""A uniform cubical grid of 2^K cells per axis over a box, its valid cells and their corner vertices.

Cells are numbered by the C-order flat index of their multi-index ``(i_0, ..., i_{d-1})`` in ``n^d`` (n = 2^K);
vertices by the flat index of theirs in the ``(n+1)^d`` lattice. A cell ``i`` is the closed box
``[lower + i*h, lower + (i+1)*h]``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Grid",
    "unit_grid",
    "bounding_grid",
    "neighbour_offsets",
    "valid_cells",
    "occupied_cells",
    "count_valid_cells",
    "cell_vertices",
    "cell_multi_index",
    "compact_ids",
    "cell_positions",
]

#: Above this many entries a dense lookup table over all cells / vertices is replaced by sorting.
DENSE_LIMIT = 1 << 27


@dataclass(frozen=True)
class Grid:
    """2^subdiv cells per axis over the box [lower, upper]."""

    lower: np.ndarray
    upper: np.ndarray
    subdiv: int

    def __post_init__(self) -> None:
        lo = np.asarray(self.lower, dtype=np.float64).reshape(-1)
        up = np.asarray(self.upper, dtype=np.float64).reshape(-1)
        if lo.shape != up.shape or lo.size == 0 or np.any(up <= lo):
            raise ValueError("grid bounds must be non-empty with upper > lower on every axis")
        if self.subdiv < 0:
            raise ValueError("subdiv must be >= 0")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", up)

    @property
    def dim(self) -> int:
        return int(self.lower.size)

    @property
    def n(self) -> int:
        """Cells per axis."""
        return 1 << self.subdiv

    @property
    def num_cells(self) -> int:
        return self.n**self.dim

    @property
    def num_lattice_vertices(self) -> int:
        return (self.n + 1) ** self.dim

    @property
    def h(self) -> np.ndarray:
        """Cell width per axis."""
        return (self.upper - self.lower) / self.n

    @property
    def half_diagonal(self) -> float:
        return 0.5 * float(np.linalg.norm(self.h))

    # ------------------------------------------------------------------ indices
    def cell_multi_index(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(multi-index (N, d) int64, inside (N,) bool) of the cell holding each point.

        A point on the grid's upper face belongs to the last cell; a point outside the box gets inside=False
        (its multi-index is clipped into the grid, not to be used as a cell).
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, self.dim)
        inside = np.all((p >= self.lower) & (p <= self.upper), axis=1)
        idx = np.floor((p - self.lower) / self.h).astype(np.int64)
        np.clip(idx, 0, self.n - 1, out=idx)
        return idx, inside

    def ravel(self, multi: np.ndarray) -> np.ndarray:
        return np.ravel_multi_index(tuple(np.asarray(multi).T), (self.n,) * self.dim).astype(np.int64)

    def unravel(self, flat: np.ndarray) -> np.ndarray:
        return np.stack(np.unravel_index(np.asarray(flat, dtype=np.int64), (self.n,) * self.dim), axis=1)

    def cell_of(self, points: np.ndarray) -> np.ndarray:
        """Flat cell id of each point, -1 for points outside the grid."""
        idx, inside = self.cell_multi_index(points)
        out = self.ravel(idx)
        out[~inside] = -1
        return out

    def cell_centers(self, flat: np.ndarray) -> np.ndarray:
        return self.lower + (self.unravel(flat) + 0.5) * self.h

    def cell_boxes(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo = self.lower + self.unravel(flat) * self.h
        return lo, lo + self.h

    def vertex_coords(self, vertex_flat: np.ndarray) -> np.ndarray:
        """(M, d) float64 coordinates ``lower + i * h`` of lattice vertices (C-order, one axis at a time)."""
        v = np.asarray(vertex_flat, dtype=np.int64).reshape(-1)
        _check_ids(v, self.num_lattice_vertices, "vertex")
        d, n1, h = self.dim, self.n + 1, self.h
        out = np.empty((v.size, d), dtype=np.float64)
        if v.size == self.num_lattice_vertices and np.all(v[1:] > v[:-1]):  # every vertex in order: broadcast
            lattice = out.reshape((n1,) * d + (d,))  # the same values: lower + i * h of each axis's n + 1 indices
            for j in range(d):
                lattice[..., j] = (self.lower[j] + np.arange(n1, dtype=np.int64) * h[j]).reshape(
                    (1,) * j + (n1,) + (1,) * (d - 1 - j))
            return out
        for j in range(d):
            q = v // n1 ** (d - 1 - j) if j < d - 1 else v
            if j:
                q = q % n1
            out[:, j] = self.lower[j] + q * h[j]
        return out


def unit_grid(dim: int, subdiv: int) -> Grid:
    """The paper's domain [-1, 1]^d (the encoder's tanh range)."""
    return Grid(-np.ones(dim), np.ones(dim), subdiv)


def bounding_grid(points: np.ndarray, subdiv: int, margin: float = 0.1) -> Grid:
    """The points' bounding box, widened by ``margin`` times its extent on each side (at least 1e-3)."""
    p = np.asarray(points, dtype=np.float64)
    lo, up = p.min(axis=0), p.max(axis=0)
    pad = np.maximum(margin * (up - lo), 1e-3)
    return Grid(lo - pad, up + pad, subdiv)


def neighbour_offsets(dim: int, radius: int = 1) -> np.ndarray:
    """The (2r+1)^d offsets in {-r, ..., r}^d (the cell itself included), shape ((2r+1)^d, d); r = 1: the 3^d
    neighbours."""
    return np.array(list(itertools.product(range(-radius, radius + 1), repeat=dim)), dtype=np.int64)


def compact_ids(ids: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(sorted unique ids, position of each input id in it); dense table when ``size`` is small enough."""
    ids = np.asarray(ids, dtype=np.int64)
    if size <= DENSE_LIMIT:
        mark = np.zeros(size, dtype=bool)
        mark[ids] = True
        uniq = np.flatnonzero(mark)
        pos = np.full(size, -1, dtype=np.int64)
        pos[uniq] = np.arange(uniq.size)
        return uniq, pos[ids]
    uniq, inverse = np.unique(ids, return_inverse=True)
    return uniq, inverse.reshape(ids.shape)


def valid_cells(grid: Grid, points: np.ndarray, neighbours: bool = True, radius: int = 1) -> np.ndarray:
    """Sorted flat ids of the cells holding a point plus (if ``neighbours``) every cell within ``radius`` cells of
    one along each axis (radius 1: the 3^d - 1 neighbours).

    Points outside the grid are ignored (the caller decides whether that is an error).
    """
    idx, inside = grid.cell_multi_index(points)
    idx = idx[inside]
    occupied = np.unique(grid.ravel(idx)) if idx.size else np.zeros(0, dtype=np.int64)
    if not neighbours or occupied.size == 0:
        return occupied
    multi = grid.unravel(occupied)
    parts = []
    for off in neighbour_offsets(grid.dim, radius):
        m = multi + off
        ok = np.all((m >= 0) & (m < grid.n), axis=1)
        parts.append(grid.ravel(m[ok]))
    uniq, _ = compact_ids(np.concatenate(parts), grid.num_cells)
    return uniq


def occupied_cells(grid: Grid, points: np.ndarray) -> np.ndarray:
    """Sorted flat ids of the cells holding a point (points outside the grid ignored): ``valid_cells`` without
    the neighbours, with memory in the number of points only (never a table over all cells)."""
    idx, inside = grid.cell_multi_index(points)
    idx = idx[inside]
    return np.unique(grid.ravel(idx)) if idx.size else np.zeros(0, dtype=np.int64)


def count_valid_cells(grid: Grid, points: np.ndarray, occupied: np.ndarray | None = None,
                      chunk: int = 1 << 20, radius: int = 1) -> int:
    """``valid_cells(grid, points, radius=radius).size`` without materialising anything over the whole grid
    (valid_cells may build a dense table of all cells): the neighbours of ``chunk`` / (2r+1)^d occupied cells at a
    time, merged sorted.
    Memory: about 8 bytes per valid cell plus ``chunk`` * d * 8 bytes."""
    occ = occupied_cells(grid, points) if occupied is None else np.asarray(occupied, dtype=np.int64)
    if occ.size == 0:
        return 0
    offsets = neighbour_offsets(grid.dim, radius)
    step = max(1, chunk // len(offsets))
    acc = np.zeros(0, dtype=np.int64)
    for s in range(0, occ.size, step):
        m = grid.unravel(occ[s : s + step])[:, None, :] + offsets[None, :, :]
        m = m.reshape(-1, grid.dim)
        m = m[np.all((m >= 0) & (m < grid.n), axis=1)]
        acc = np.union1d(acc, grid.ravel(m))
    return int(acc.size)


def _check_ids(ids: np.ndarray, size: int, what: str) -> None:
    if ids.size and (int(ids.min()) < 0 or int(ids.max()) >= size):
        raise ValueError(f"{what} id out of range for a grid of {size} {what}s")


def cell_multi_index(grid: Grid, cells: np.ndarray) -> list[np.ndarray]:
    """The multi-index of flat cell ids, one int64 array per axis (bit fields: n = 2^subdiv)."""
    cells = np.asarray(cells, dtype=np.int64)
    _check_ids(cells, grid.num_cells, "cell")
    d, k = grid.dim, grid.subdiv
    return [(cells >> (k * (d - 1 - j))) & (grid.n - 1) for j in range(d)]


def cell_vertices(grid: Grid, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vertex lattice ids (M,) sorted, corners (C, 2^d) int64 positions into them) of the given cells.

    Each vertex appears once however many cells share it; corner k of a cell is its vertex at offset
    ``((k >> (d-1-j)) & 1)_j`` (itertools.product order over {0,1}^d). ``corners`` is the transpose of a
    C-order (2^d, C) array, so that each corner's column ``corners[:, k]`` is contiguous.
    """
    d, n1 = grid.dim, grid.n + 1
    vstrides = [n1 ** (d - 1 - j) for j in range(d)]
    base = np.zeros(np.asarray(cells).size, dtype=np.int64)
    for j, m in enumerate(cell_multi_index(grid, cells)):
        base += m * vstrides[j]
    corner_off = [int(o) for o in np.array(list(itertools.product((0, 1), repeat=d)), dtype=np.int64) @ vstrides]
    size = grid.num_lattice_vertices
    if size > DENSE_LIMIT:
        verts, pos = compact_ids((base[:, None] + np.array(corner_off)[None, :]).reshape(-1), size)
        return verts, pos.reshape(base.size, len(corner_off))
    corners = np.empty((len(corner_off), base.size), dtype=np.int64)
    if base.size == grid.num_cells:  # every cell (sorted unique ids): every vertex, its position is its id
        for j, off in enumerate(corner_off):
            np.add(base, off, out=corners[j])
        return np.arange(size, dtype=np.int64), corners.T
    mark = np.zeros(size, dtype=bool)
    for off in corner_off:
        mark[base + off] = True
    verts = np.flatnonzero(mark)
    table = np.cumsum(mark, dtype=np.int64)
    table -= 1  # the rank of each marked lattice vertex
    for j, off in enumerate(corner_off):
        np.take(table, base + off, out=corners[j])
    return verts, corners.T


def cell_positions(grid: Grid, cells: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Position of each point's cell among the sorted valid ``cells``; -1 outside the grid or the valid cells."""
    flat = grid.cell_of(points)
    pos = np.searchsorted(cells, flat)
    pos[pos >= cells.size] = 0
    ok = (flat >= 0) & (cells[pos] == flat) if cells.size else np.zeros(flat.shape, dtype=bool)
    return np.where(ok, pos, -1)
