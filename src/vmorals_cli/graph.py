"""`vmorals graph`: the cell graph F of g = LD^R over the valid cells, its Morse sets and Morse graph.

Reads ``models/<model>/latents.npz`` (the latents of the TRAINING trajectories only, chosen through split.json)
and the latent dynamics (``vmorals_cli.artifacts.load_latent_dynamics``); writes ``models/<model>/graph/graph.npz``
(grid, valid cells, F as CSR, Morse set of each cell, out-of-grid flags) and ``graph/morse_graph.json``.
The construction is documented in :mod:`vmorals_cli.morse.cellgraph` and :mod:`vmorals_cli.morse.morse`.
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from . import callbacks as cbs
from .artifacts import load_latent_dynamics, load_latents, save_graph
from .config import check_finite, check_range, option
from .errors import DataError, ResourceError, UsageError
from .morse import cellgraph as cg
from .morse import morse as ms
from .morse.conley import exit_cells, is_trivial, morse_set_betti
from .morse.grid import (DENSE_LIMIT, Grid, bounding_grid, cell_vertices, count_valid_cells, occupied_cells,
                         unit_grid, valid_cells)
from .project import Project
from .stages import upstream_keys

__all__ = ["GraphConfig", "GraphResult", "run", "build", "build_from_images", "vertex_images", "VertexImages",
           "estimate_bytes", "latent_map", "check_grid", "MAX_STEPS"]

#: The most steps R of g = LD^R (the presets use at most 48).
MAX_STEPS = 1000
#: Flat cell and lattice-vertex ids are int64: a grid may have at most this many of each.
MAX_FLAT_IDS = 1 << 62


#: --valid-radius auto: by default this quantile of the training starts' leave-one-trajectory-out distances.
VALID_QUANTILE = 0.99


@dataclass
class GraphConfig:
    model: str = option("vmorals", "Trained model (models/<model>/).", "--model", "-m")
    subdiv: int = option(6, "K: 2^K cells per axis.", "--subdiv", "-k")
    steps: int = option(12, "R: the map is g = LD^R.", "--steps", "-r")
    delta: float | None = option(None, "Padding δ by hand (else from the Lipschitz estimate; then "
                                 "--lipschitz-factor is unused).")
    lipschitz_factor: float = option(1.0, "δ = factor · L · half cell diagonal, L estimated on the vertices.")
    lipschitz_quantile: float = option(0.5, "L = this quantile of the adjacent-vertex ratios (1 = max, conservative).")
    domain: str = option("unit", "'unit' = [-1,1]^d (the tanh range), 'data' = the training latents' box + margin.")
    margin: float = option(0.1, "Margin of the 'data' domain, as a fraction of its extent on each side.")
    valid_radius: str = option("auto", "Valid cells: the cells within ρ of a cell holding a training latent (ρ in "
                               "latent units, rounded up to whole cells per axis; at least the 3^d neighbours). "
                               "'auto' = the --valid-quantile quantile of each training start's distance to the "
                               "latents of the other training trajectories (held-out starts then land in a valid "
                               "cell about that often); 0 = the occupied cells and their neighbours.")
    valid_quantile: float = option(VALID_QUANTILE, "q of --valid-radius auto: held-out starts land in a valid "
                                   "cell about this often (a start outside counts as wrong in the basin-only F1; "
                                   "graphs made before the option used 0.95; docs/graph.md).")
    batch_size: int = option(65536, "Vertices per call of LD.")
    device: str = option("cpu", "Torch device for LD (cpu, cuda).")
    engine: str = option("vmorals", "'vmorals' (numpy + scipy) or 'cmgdb' (Morse sets and graph through CMGDB).")
    max_memory_gb: float | None = option(None, "Refuse grids needing more.", show_default="80% of free RAM")
    select: bool = option(False, "Choose subdiv, steps, δ and the labelling rules by F1 on the TRAINING "
                          "trajectories (every candidate is built; see docs/graph.md).", "--select/--no-select")
    select_subdiv: str = option("", "--select candidates, e.g. 4,5,6.", show_default="K+1 .. K-3")
    select_steps: str = option("", "--select candidates, e.g. 3,6,12,24.", show_default="1, 2, R/4, R/2, R, 2R, 4R")
    select_metric: str = option("f1", "What ranks the --select candidates on the training split: f1, mcc (Matthews) "
                                "or balanced (balanced accuracy).")
    select_rank: str = option("truth", "How --select chooses: truth (only graphs with both outcomes as attractors; "
                              "among those within 0.02 of their best training score the fewest non-trivial Morse "
                              "sets, then the finest grid) or score (the training score alone).")

    @staticmethod
    def record_defaults(recorded: dict[str, Any]) -> dict[str, Any]:
        """What a graph record made before --valid-radius ran with: the occupied cells and their neighbours ("0"),
        not the default "auto", and the 0.95 quantile of "auto" before --valid-quantile (see
        TrainConfig.record_defaults)."""
        return {"valid_radius": "0", "valid_quantile": 0.95}

    def check(self) -> None:
        """A one-line UsageError for a bad value, naming the allowed range (NaN and inf refused for every number);
        the grid's size against the latent dimension is checked by :func:`check_grid` once d is known."""
        check_finite(self)
        if self.steps < 1:
            raise UsageError(f"--steps must be >= 1 (got {self.steps}): g = LD^steps needs at least one step")
        check_range(self, "steps", 1, MAX_STEPS, "g = LD^steps; longer maps are slow and contract the latent space "
                    "to a point")
        if not 0 <= self.subdiv <= 20:
            raise UsageError(f"--subdiv must be between 0 and 20 (got {self.subdiv})")
        if self.delta is not None and self.delta < 0:
            raise UsageError(f"--delta must be >= 0 (got {self.delta})")
        check_range(self, "delta", 0, 10, "δ pads the images in latent units; the latent space is [-1, 1]^d")
        if self.lipschitz_factor < 0:
            raise UsageError(f"--lipschitz-factor must be >= 0 (got {self.lipschitz_factor})")
        check_range(self, "lipschitz_factor", 0, 1000)
        check_range(self, "margin", 0, 10, "a fraction of the data's extent")
        check_range(self, "batch_size", 1, 1 << 24)
        if self.max_memory_gb is not None and self.max_memory_gb <= 0:
            raise UsageError(f"--max-memory-gb must be positive, got {self.max_memory_gb}")
        if not 0.0 < self.lipschitz_quantile <= 1.0:
            raise UsageError(f"--lipschitz-quantile must be in (0, 1] (got {self.lipschitz_quantile})")
        valid_radius_value(self.valid_radius)
        if not 0.0 < self.valid_quantile <= 1.0:
            raise UsageError(f"--valid-quantile must be in (0, 1] (got {self.valid_quantile})")
        if self.domain not in ("unit", "data"):
            raise UsageError(f"--domain must be 'unit' or 'data' (got {self.domain!r})")
        if self.engine not in ("vmorals", "cmgdb"):
            raise UsageError(f"--engine must be 'vmorals' or 'cmgdb' (got {self.engine!r})")
        if self.batch_size < 1:
            raise UsageError("--batch-size must be >= 1")
        if self.select:
            from .metrics import SELECT_METRICS
            from .selection import candidate_settings

            if self.select_metric not in SELECT_METRICS:
                raise UsageError(f"--select-metric must be one of {', '.join(SELECT_METRICS)} "
                                 f"(got {self.select_metric!r})")
            from .selection import SELECT_RANKS

            if self.select_rank not in SELECT_RANKS:
                raise UsageError(f"--select-rank must be one of {', '.join(SELECT_RANKS)} (got {self.select_rank!r})")
            candidate_settings(self)  # a bad candidate list fails here, before the stage starts


def valid_radius_value(text: str) -> float | None:
    """--valid-radius as a number (latent units), None for 'auto'; a one-line UsageError otherwise."""
    if str(text).strip().lower() == "auto":
        return None
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not np.isfinite(value) or not 0 <= value <= 2:
        raise UsageError(f"--valid-radius must be 'auto' or a latent distance in [0, 2] (got {text!r})")
    return value


def start_radius(lat: dict[str, np.ndarray], train_ids: np.ndarray, quantile: float = VALID_QUANTILE) -> float:
    """ρ of ``--valid-radius auto``: for every training trajectory, the distance from its initial latent to the
    nearest latent of ANOTHER training trajectory; their ``quantile``. A held-out start is, like these, a start
    the training latents of its own trajectory do not cover, so it lies within ρ of them about that often."""
    from scipy.spatial import cKDTree

    keep = np.isin(lat["traj"], train_ids)
    z, traj = np.asarray(lat["z"][keep], dtype=np.float64), np.asarray(lat["traj"][keep])
    starts = np.isin(lat["traj_index"], train_ids)
    z0, own = np.asarray(lat["z0"][starts], dtype=np.float64), np.asarray(lat["traj_index"][starts])
    if z0.shape[0] < 2:
        return 0.0
    # k = the longest trajectory + 1 guarantees a neighbour from another trajectory among the k nearest
    k = min(z.shape[0], int(np.bincount(np.unique(traj, return_inverse=True)[1]).max()) + 1)
    dist, idx = cKDTree(z).query(z0, k=k)
    dist, idx = dist.reshape(len(z0), -1), idx.reshape(len(z0), -1)
    other = traj[idx] != own[:, None]
    nearest = np.where(other, dist, np.inf).min(axis=1)
    return float(np.quantile(nearest[np.isfinite(nearest)], quantile))


def radius_cells(grid: Grid, rho: float) -> int:
    """ρ in whole cells per axis (at least 1: the neighbours)."""
    width = float(np.min((grid.upper - grid.lower) / grid.n))
    return max(1, int(np.ceil(rho / width - 1e-9)))


def check_grid(subdiv: int, dim: int) -> None:
    """A one-line UsageError when a 2^subdiv-per-axis grid over a ``dim``-dimensional latent has more cells (or
    lattice vertices, (2^subdiv + 1)^dim) than int64 flat ids can number (2^62), naming the largest --subdiv that
    fits."""
    def fits(k: int) -> bool:
        return ((1 << k) + 1) ** dim <= MAX_FLAT_IDS

    if fits(subdiv):
        return
    fit = next((k for k in range(subdiv - 1, -1, -1) if fits(k)), None)
    hint = (f"use --subdiv {fit} or less" if fit is not None
            else "no --subdiv fits: train with a smaller --latent-dim")
    raise UsageError(f"--subdiv {subdiv} on a {dim}-dimensional latent is a {1 << subdiv}^{dim} grid, more cells than "
                     f"64-bit cell ids can number (subdiv x d must stay below about 62): {hint}")


@dataclass
class GraphResult:
    grid: Grid
    cells: np.ndarray  # sorted flat ids of the valid cells
    graph: cg.CellGraph
    morse: ms.MorseDecomposition
    lipschitz: float
    delta: float
    num_vertices: int
    timings: dict[str, float] = field(default_factory=dict)

    def figures(self) -> dict[str, Any]:
        return {
            "cells": self.grid.num_cells,
            "valid_cells": int(self.cells.size),
            "vertices": self.num_vertices,
            "edges": self.graph.num_edges,
            "morse_sets": self.morse.num_morse_sets,
            "attractors": len(self.morse.attractors),
            "lipschitz": round(self.lipschitz, 6),
            "delta": round(self.delta, 6),
            "cells_leaving_grid": int(self.graph.leaves_grid.sum()),
            "cells_leaving_valid": int(self.graph.outside_valid.sum()),
            "dropped_targets": int(self.graph.dropped_targets),
        }


# --------------------------------------------------------------------------------------------- pure parts
#: Bytes per edge of the cell graph while it is built and decomposed: CSR indices + data, transpose, chunk
#: temporaries amortised.
EDGE_BYTES = 4 + 8 + 12 + 24


def memory_limit(cfg: GraphConfig) -> float:
    """The bytes a graph may take: --max-memory-gb, else 80 % of the RAM available now."""
    return cfg.max_memory_gb * 1e9 if cfg.max_memory_gb is not None else 0.8 * _available_bytes()


def edge_guard(grid: Grid, steps: int, limit: float, fix: str):
    """``build_from_images``'s ``max_edges`` for a graph of ``grid`` and LD^``steps`` within ``limit`` bytes, and the
    ResourceError that says so when its images cover more cell pairs (``fix``: what to change)."""
    max_edges = int(limit // EDGE_BYTES)

    def error(exc: cg.TooManyEdges) -> ResourceError:
        return ResourceError(
            f"the cell graph of {grid.n}^{grid.dim} cells and g = LD^{steps} has {exc.pairs} edges (about "
            f"{exc.pairs * EDGE_BYTES / 1e9:.1f} GB), more than the {limit / 1e9:.2f} GB allowed: {fix}")

    return max_edges, error


def estimate_bytes(grid: Grid, num_valid: int) -> int:
    """Peak memory of `build`, estimated before it runs (padded boxes assumed about 3 cells wide per axis)."""
    d = grid.dim
    per_cell = 2**d * 8 * 2 + 64 + d * 8 * 4  # corners (+ temporary), flags, image boxes
    per_vertex = d * 8 * 3 + 16
    per_edge = EDGE_BYTES
    dense = 0
    if grid.num_cells <= DENSE_LIMIT:
        dense += grid.num_cells * (1 + 8 + 4)
    if grid.num_lattice_vertices <= DENSE_LIMIT:
        dense += grid.num_lattice_vertices * (1 + 8)
    return int(num_valid * (per_cell + 2**d * per_vertex // 2 + 3**d * per_edge) + dense)


def _available_bytes() -> int:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES"))


def make_grid(cfg: GraphConfig, z_train: np.ndarray, subdiv: int | None = None) -> Grid:
    k = cfg.subdiv if subdiv is None else subdiv
    if cfg.domain == "unit":
        return unit_grid(z_train.shape[1], k)
    return bounding_grid(z_train, k, cfg.margin)


def check_memory(cfg: GraphConfig, z_train: np.ndarray, rho: float = 0.0) -> tuple[Grid, np.ndarray]:
    """The grid and its valid cells (within ``rho`` of a training latent, :func:`radius_cells`), or a
    ResourceError with the estimate and the largest --subdiv that fits. The estimate comes first, from counts
    (``_estimate``): nothing over the whole grid is allocated before it."""
    check_grid(cfg.subdiv, z_train.shape[1])
    limit = memory_limit(cfg)
    grid = make_grid(cfg, z_train)
    need, count, exact = _estimate(grid, z_train, limit, radius_cells(grid, rho))
    if need <= limit:
        return grid, valid_cells(grid, z_train, radius=radius_cells(grid, rho))
    fit = None
    for k in range(cfg.subdiv - 1, -1, -1):
        coarse = make_grid(cfg, z_train, k)
        if _estimate(coarse, z_train, limit, radius_cells(coarse, rho))[0] <= limit:
            fit = k
            break
    hint = f"use --subdiv {fit} or less" if fit is not None else "no --subdiv fits"
    cells = f"{count}" if exact else f"at least {count}"
    raise ResourceError(
        f"a {grid.n}^{grid.dim} grid with {cells} valid cells needs about {need / 1e9:.2f} GB, "
        f"more than the {limit / 1e9:.2f} GB allowed: {hint}"
    )


def _estimate(grid: Grid, z_train: np.ndarray, limit: float, radius: int = 1) -> tuple[int, int, bool]:
    """(estimated bytes of `build`, the valid cells it is estimated for, whether that count is exact), computed
    with memory in the number of points and valid cells only. The occupied cells (a lower bound) are counted
    first: when they alone exceed ``limit`` that is the answer; when the upper bound (each with all (2r+1)^d
    cells around it) fits, so does the grid; otherwise the valid cells are counted exactly (count_valid_cells)."""
    occupied = occupied_cells(grid, z_train)
    low = int(occupied.size)
    if estimate_bytes(grid, low) > limit:
        return estimate_bytes(grid, low), low, False
    high = min(grid.num_cells, low * (2 * radius + 1) ** grid.dim)
    if estimate_bytes(grid, high) <= limit:
        return estimate_bytes(grid, high), high, False
    n = count_valid_cells(grid, z_train, occupied, radius=radius)
    return estimate_bytes(grid, n), n, True


def latent_map(dynamics: Any, steps: int, device: str = "cpu") -> Callable[[np.ndarray], np.ndarray]:
    """g = dynamics^steps on (B, d) numpy arrays; a torch module runs in torch (no grad) for all the steps."""
    if hasattr(dynamics, "parameters") and callable(getattr(dynamics, "forward", None)):
        import torch

        module = dynamics.to(device).eval()

        def g(x: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                t = torch.as_tensor(np.asarray(x, dtype=np.float32), device=device)
                for _ in range(steps):
                    t = module(t)
                return t.detach().cpu().numpy()

        return g

    def g_np(x: np.ndarray) -> np.ndarray:
        y = np.asarray(x, dtype=np.float64)
        for _ in range(steps):
            y = np.asarray(dynamics(y), dtype=np.float64)
        return y

    return g_np


def vertex_images(
    grid: Grid, cells: np.ndarray, g: Callable[[np.ndarray], np.ndarray], batch_size: int = 65536,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertex lattice ids, corners, g at every vertex): the one LD^R evaluation of a cell graph."""
    verts, corners = cell_vertices(grid, cells)
    return verts, corners, _evaluate(g, grid.vertex_coords(verts), batch_size)


def _evaluate(g: Callable[[np.ndarray], np.ndarray], points: np.ndarray, batch_size: int) -> np.ndarray:
    """g at ``points`` (cellgraph.evaluate_vertices); a map that fails there is a one-line DataError."""
    try:
        return cg.evaluate_vertices(g, points, batch_size)
    except ValueError as exc:
        raise DataError(f"the latent dynamics cannot be evaluated on the grid: {exc}") from exc


class VertexImages:
    """LD^R at the vertices of each grid, shared by the ``--select`` candidates: R is reached from the largest R'
    <= R already evaluated on that grid by R - R' more steps (LD^R = LD^(R-R') o LD^R'), so a list of steps
    1, 2, 3, 6, 12, 24, 48 costs 48 applications of LD per vertex instead of 96, and every δ of a setting and the
    rebuild of the chosen candidate reuse its images. The float32 torch map gives the same images as one LD^R
    call (its intermediate values are float32 either way). Memory: the images of every evaluated R are kept
    (vertices x d x 8 bytes each)."""

    def __init__(self, dynamics: Any, device: str = "cpu", batch_size: int = 65536):
        self.dynamics, self.device, self.batch_size = dynamics, device, batch_size
        self._grids: dict[tuple, tuple[np.ndarray, np.ndarray, dict[int, np.ndarray]]] = {}
        self.applications = 0  # LD applications per vertex, summed over the evaluations (benchmarks, tests)
        self.seconds = 0.0  # spent evaluating LD, summed

    def get(self, grid: Grid, cells: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(vertices, corners, LD^steps at the vertices, seconds spent evaluating LD for this call)."""
        key = (grid.subdiv, tuple(grid.lower.tolist()), tuple(grid.upper.tolist()), int(cells.size))
        if key not in self._grids:
            verts, corners = cell_vertices(grid, cells)
            self._grids[key] = (verts, corners, {0: grid.vertex_coords(verts)})
        verts, corners, done = self._grids[key]
        if steps in done:
            return verts, corners, done[steps], 0.0
        start = max(r for r in done if r <= steps)
        t0 = time.perf_counter()
        images = _evaluate(latent_map(self.dynamics, steps - start, self.device), done[start], self.batch_size)
        self.applications += steps - start
        done[steps] = images
        seconds = time.perf_counter() - t0
        self.seconds += seconds
        return verts, corners, images, seconds


def build(
    grid: Grid,
    cells: np.ndarray,
    g: Callable[[np.ndarray], np.ndarray],
    *,
    delta: float | None = None,
    lipschitz_factor: float = 1.0,
    lipschitz_quantile: float = 0.5,
    batch_size: int = 65536,
    engine: str = "vmorals",
) -> GraphResult:
    """Vertices -> g once per vertex -> L, δ -> F -> Morse decomposition (no file I/O)."""
    t0 = time.perf_counter()
    verts, corners = cell_vertices(grid, cells)
    t1 = time.perf_counter()
    images = _evaluate(g, grid.vertex_coords(verts), batch_size)
    res = build_from_images(grid, cells, verts, corners, images, time.perf_counter() - t1, delta=delta,
                            lipschitz_factor=lipschitz_factor, lipschitz_quantile=lipschitz_quantile, engine=engine,
                            g=g)
    res.timings = {"vertices": t1 - t0, **res.timings}
    return res


def build_from_images(
    grid: Grid,
    cells: np.ndarray,
    verts: np.ndarray,
    corners: np.ndarray,
    images: np.ndarray,
    evaluate_s: float,
    *,
    delta: float | None = None,
    lipschitz_factor: float = 1.0,
    lipschitz_quantile: float = 0.5,
    engine: str = "vmorals",
    g: Callable[[np.ndarray], np.ndarray] | None = None,
    max_edges: int | None = None,
) -> GraphResult:
    """`build` from the vertex images (``vertex_images`` or ``VertexImages.get``): L, δ -> F -> Morse
    decomposition. ``evaluate_s`` is recorded as the evaluation time; ``g`` is needed by the cmgdb engine only.
    ``max_edges``: :class:`~vmorals_cli.morse.cellgraph.TooManyEdges` before F is made if it would have more."""
    t: dict[str, float] = {"evaluate": evaluate_s}
    t0 = time.perf_counter()
    lip = cg.lipschitz_estimate(grid, verts, images, lipschitz_quantile)
    dlt = float(delta) if delta is not None else cg.delta_from_lipschitz(grid, lip, lipschitz_factor)
    t["lipschitz"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    graph = cg.build_cell_graph(grid, cells, corners, images, dlt, max_pairs=max_edges)
    t["edges"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if engine == "cmgdb":
        from .morse.cmgdb_engine import cmgdb_morse_graph

        if g is None:
            raise ValueError("the cmgdb engine needs the map g")
        res = cmgdb_morse_graph(grid, g, dlt, cells)
        decomp = _decomposition_from_cells(cells, res.morse_sets, res.edges, res.attractors)
    else:
        decomp = ms.morse_decomposition(graph.adjacency)
    t["morse"] = time.perf_counter() - t0
    return GraphResult(grid, cells, graph, decomp, lip, dlt, int(verts.size), t)


def _decomposition_from_cells(
    cells: np.ndarray, sets: list[np.ndarray], edges: list[tuple[int, int]], attractors: list[int]
) -> ms.MorseDecomposition:
    morse_of_cell = np.full(cells.size, -1, dtype=np.int32)
    pos_sets = []
    for i, s in enumerate(sets):
        pos = np.searchsorted(cells, s)
        pos_sets.append(pos)
        morse_of_cell[pos] = i
    reach: dict[int, set[int]] = {i: set() for i in range(len(sets))}
    for a, b in edges:
        reach[a].add(b)
    return ms.MorseDecomposition(-1, pos_sets, morse_of_cell, list(edges), reach, list(attractors))


# ------------------------------------------------------------------------------------------------ I/O
def train_latents(lat: dict[str, np.ndarray], split: dict[str, Any]) -> np.ndarray:
    keep = np.isin(lat["traj"], np.asarray(split["train"], dtype=np.int64))
    if not np.any(keep):
        raise DataError("no latent belongs to a training trajectory of split.json: re-run `vmorals train`")
    return np.asarray(lat["z"][keep], dtype=np.float64)


def _load_dynamics(project: Project, model: str, device: str) -> Any:
    return load_latent_dynamics(project, model, device)


def run(project: Project, cfg: GraphConfig, callbacks: cbs.Callbacks | None = None,
        dynamics: Any = None) -> dict[str, Any]:
    """The graph stage. ``dynamics`` (a one-step callable or torch module) replaces the trained LD (tests)."""
    cfg.check()
    cb = cbs.of(callbacks)
    if cfg.select:
        cb.note("graph: choosing subdiv, steps, δ and the labelling rules on the training trajectories")
    else:
        cb.note(f"graph: {2 ** cfg.subdiv} cells per axis, g = LD^{cfg.steps}, engine {cfg.engine}")
    lat, split = load_latents(project, cfg.model, "graph")
    z_train = train_latents(lat, split)
    if cfg.domain == "unit" and np.any(np.abs(z_train) > 1.0 + 1e-6):
        worst = float(np.abs(z_train).max())
        raise DataError(f"a training latent lies outside the grid [-1, 1]^d (|z| = {worst:.3g}): use --domain data")
    rho = valid_radius_value(cfg.valid_radius)
    if rho is None:
        rho = start_radius(lat, np.asarray(split["train"], dtype=np.int64), cfg.valid_quantile)
    grid, cells = check_memory(cfg, z_train, rho)
    if dynamics is None:
        dynamics = _load_dynamics(project, cfg.model, cfg.device)
    rec = project.start("graph", cfg.model, params=dataclasses.asdict(cfg))

    grids = {cfg.subdiv: (grid, cells)}  # the grid and valid cells of each subdiv, made once
    shared = VertexImages(dynamics, cfg.device, cfg.batch_size)  # LD^R at the vertices, shared by candidates

    def build_one(c: GraphConfig) -> tuple[Grid, np.ndarray, GraphResult]:
        if c.subdiv not in grids:
            grids[c.subdiv] = check_memory(c, z_train, rho)
        gr, cl = grids[c.subdiv]
        verts, corners, images, seconds = shared.get(gr, cl, c.steps)
        fix = ("drop the longest steps from --select-steps or the finest grid from --select-subdiv" if cfg.select
               else "use fewer --steps or a smaller --subdiv") + ", or raise --max-memory-gb"
        max_edges, error = edge_guard(gr, c.steps, memory_limit(c), fix)
        try:
            return gr, cl, build_from_images(
                gr, cl, verts, corners, images, seconds, delta=c.delta, lipschitz_factor=c.lipschitz_factor,
                lipschitz_quantile=c.lipschitz_quantile, engine=c.engine,
                g=latent_map(dynamics, c.steps, c.device) if c.engine == "cmgdb" else None, max_edges=max_edges,
            )
        except cg.TooManyEdges as exc:
            raise error(exc) from None

    selection = None
    if cfg.select:
        from .selection import select

        train_ids = np.asarray(split["train"], dtype=np.int64)
        y_tr = lat["traj_label"][np.isin(lat["traj_index"], train_ids)]
        if np.all(y_tr == 1) or np.all(y_tr != 1):
            raise DataError("--select needs both outcomes among the training trajectories: collect more, or drop it")
        res, used, selection = select(cfg, lat, train_ids, build_one, cb, latent_map(dynamics, 1, cfg.device))
    else:
        res, used = build_one(cfg)[2], cfg
    grid, steps, delta_set = res.grid, used.steps, used.delta is not None
    rec.timings.update(res.timings)
    if selection is not None:  # the chosen graph reused its images: the evaluation time is that of every candidate
        rec.timings["evaluate"] = res.timings["evaluate"] = shared.seconds
        selection["ld_applications_per_vertex"] = shared.applications
    adj = res.graph.adjacency
    arrays = {"lower": grid.lower, "upper": grid.upper, "subdiv": np.int64(grid.subdiv), "cells": res.cells,
              "indptr": adj.indptr, "indices": adj.indices, "morse_of_cell": res.morse.morse_of_cell,
              "leaves_grid": res.graph.leaves_grid, "outside_valid": res.graph.outside_valid}
    t0 = time.perf_counter()
    betti = [morse_set_betti(grid, res.cells, adj, s) for s in res.morse.morse_sets]
    res.timings["conley"] = time.perf_counter() - t0
    rec.timings["conley"] = res.timings["conley"]
    figures = res.figures()
    figures["nontrivial_morse_sets"] = sum(not is_trivial(b) for b in betti)
    figures["valid_radius"] = round(rho, 6)
    figures["valid_radius_cells"] = radius_cells(grid, rho)
    mg = {
        "engine": cfg.engine,
        "steps": steps,
        "subdiv": grid.subdiv,
        "lower": grid.lower.tolist(),
        "upper": grid.upper.tolist(),
        "delta": res.delta,
        "lipschitz": res.lipschitz,
        "valid_rule": (f"cells within {radius_cells(grid, rho)} cell(s) per axis of a cell holding a training latent "
                       f"(ρ = {rho:.4g}" + (f", the {cfg.valid_quantile:g} quantile of the training starts' distances "
                                            "to the other training trajectories' latents)"
                                            if cfg.valid_radius == "auto" else ")")),
        "delta_rule": "set by hand" if delta_set else (
            f"{cfg.lipschitz_factor} * L * half cell diagonal, L = "
            + ("max" if cfg.lipschitz_quantile >= 1 else f"{cfg.lipschitz_quantile} quantile")
            + " of |g(v) - g(w)| / |v - w| over adjacent vertices"),
        "morse_sets": [
            {"id": i, "size": int(s.size), "attractor": i in res.morse.attractors, "betti": b, "trivial": is_trivial(b),
             "exit_cells": exit_cells(adj, s)}
            for i, (s, b) in enumerate(zip(res.morse.morse_sets, betti))
        ],
        "index_test": "relative Betti numbers over GF(2) of the index pair (M ∪ F(M), F(M) \\ M); trivial = all "
                      "zero (vmorals_cli.morse.conley)",
        "edges": [list(e) for e in res.morse.edges],
        "attractors": res.morse.attractors,
        "figures": figures,
        "timings_s": {k: round(v, 4) for k, v in res.timings.items()},
    }
    if selection is not None:
        mg["selection"] = selection
        figures.update(selected_subdiv=grid.subdiv, selected_steps=steps, selected_delta=round(res.delta, 6),
                       selected_train_f1=(selection["chosen"] or {}).get("train_f1"),
                       selected_metric=cfg.select_metric,
                       selected_train_score=(selection["chosen"] or {}).get("train_score"),
                       selected_rank=selection.get("rank"))
        if selection.get("fallback"):
            figures["selection_fallback"] = selection["fallback"]
    outputs = save_graph(project, cfg.model, arrays, mg)
    device = cfg.device if not callable(dynamics) or hasattr(dynamics, "parameters") else "cpu"
    return rec.finish(
        inputs=[project.path("latents", cfg.model), project.split_path],
        outputs=outputs,
        figures=figures,
        upstream=upstream_keys("graph", cfg.model),
        device=device,
        command="graph",
    )
