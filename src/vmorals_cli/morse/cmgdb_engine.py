"""The same Morse sets and Morse graph through CMGDB (the field's reference engine), for comparison and tests.

CMGDB is run at a single level (subdiv_min = subdiv_max = subdiv_init = K·d bisections, i.e. 2^K cells per axis over the
same box) with a batched box map that returns, for each of its rectangles, the δ-padded bounding box of g at the
rectangle's 2^d corners — the multivalued map of :mod:`.cellgraph`. Rectangles that are not valid cells get a box
outside the phase space (no outgoing edges), so they cannot lie on a cycle nor carry a path between Morse sets:
the Morse sets and their order are those of F restricted to the valid cells.

CMGDB's own vertex numbering is replaced by ours (Morse sets as sorted flat cell ids, numbered by the smallest
valid-cell position), so that results compare directly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import PluginError
from .grid import Grid

__all__ = ["CmgdbResult", "cmgdb_available", "cmgdb_morse_graph"]


@dataclass
class CmgdbResult:
    morse_sets: list[np.ndarray]  # sorted flat cell ids of each Morse set (our numbering)
    edges: list[tuple[int, int]]  # CMGDB's (reduced) Morse graph edges, in our numbering
    attractors: list[int]


def cmgdb_available() -> bool:
    try:
        import CMGDB  # noqa: F401
    except ImportError:
        return False
    return True


def _import():
    try:
        import CMGDB
    except ImportError as exc:
        raise PluginError("the cmgdb engine needs CMGDB: pip install 'vmorals-cli[cmgdb]'") from exc
    return CMGDB


def cmgdb_morse_graph(
    grid: Grid,
    g: Callable[[np.ndarray], np.ndarray],
    delta: float,
    cells: np.ndarray | None = None,
) -> CmgdbResult:
    """CMGDB's Morse graph of the δ-padded corner box map of g on ``grid`` (restricted to ``cells`` if given)."""
    CMGDB = _import()
    d = grid.dim
    valid = None
    if cells is not None:
        valid = np.zeros(grid.num_cells, dtype=bool)
        valid[np.asarray(cells, dtype=np.int64)] = True
    far_lo = grid.upper + 10.0 * (grid.upper - grid.lower)
    far = np.concatenate([far_lo, far_lo + 1.0])

    def batch_map(rects: np.ndarray) -> np.ndarray:
        rects = np.asarray(rects, dtype=np.float64)
        out = CMGDB.BoxMapBatch(g, rects)
        out[:, :d] -= delta
        out[:, d:] += delta
        if valid is not None:
            centre = 0.5 * (rects[:, :d] + rects[:, d:])
            inside = valid[grid.cell_of(centre)]
            out[~inside] = far
        return out

    def box_map(rect):
        return list(batch_map(np.asarray([rect], dtype=np.float64))[0])

    k = grid.subdiv * d
    # subdiv_init = k too: CMGDB would otherwise start from coarser rectangles (which the validity test above
    # does not describe) and refine only the Morse sets found there.
    model = CMGDB.Model(k, k, k, 1 << 30, list(grid.lower), list(grid.upper), box_map)
    model.set_batch_map(batch_map)
    mg, _ = CMGDB.ComputeMorseGraph(model)
    raw_sets = []
    for v in range(mg.num_vertices()):
        boxes = np.asarray(mg.morse_set_boxes(v), dtype=np.float64).reshape(-1, 2 * d)
        ids = np.unique(grid.cell_of(0.5 * (boxes[:, :d] + boxes[:, d:])))
        raw_sets.append(ids)
    order = sorted(range(len(raw_sets)), key=lambda v: int(raw_sets[v][0]) if raw_sets[v].size else -1)
    ours = {v: i for i, v in enumerate(order)}
    morse_sets = [raw_sets[v] for v in order]
    edges = sorted((ours[a], ours[b]) for a, b in mg.edges())
    has_out = {a for a, _ in edges}
    attractors = [i for i in range(len(morse_sets)) if i not in has_out]
    return CmgdbResult(morse_sets=morse_sets, edges=edges, attractors=attractors)
