"""`vmorals graph --map`: the Morse graph of a map the user gives, through the same engine as a trained model's.

The job CMGDB users do: a map f: R^d -> R^d, a box, a grid, the Morse graph of g = f^R. The map is

- ``package.module:fn``: imported because the user named it (``registry.load_spec``); ``fn`` maps a (B, d) float64
  numpy array to a (B, d) array (every call's shape and finiteness are checked: a wrong one is one line);
- ``FILE.pt --map-arch mlp:d,hidden,layers[,relu|tanh]``: a state dict (``torch.save(net.state_dict(), FILE)``) read
  with ``torch.load(weights_only=True)`` into the named architecture (:func:`build_arch`). A TorchScript archive is
  code and is refused unread; a pickled model (anything but tensors) is refused by ``weights_only``.

The box is ``--domain-box "lo1,hi1;lo2,hi2"`` (or, with ``--points``, ``--domain unit|data`` as for a model); the valid
cells are the cells within ``--valid-radius`` (auto = 0: the occupied cells and their neighbours) of ``--points``
(an array (N, d) in an .npz/.npy), else the whole grid. ``--labels FILE.npz`` (``points`` (N, d), ``labels`` (N,) 0/1)
gives outcomes: roa then marks each attractor success or failure by the majority of the labelled points in its cells
or basin (the rule of a trained model's final latents); without it roa colours the basins by attractor only.

The graph is recorded as ``graph:<model>`` (``--model NAME``, not a trained model's name) with the map spec, the
sha256 of the file it reads (the weights file, or the module's source file) and of the points / labels files among
its params, and those files as the record's ``sources`` (a changed file makes the graph and its roa stale).
"""

from __future__ import annotations

import dataclasses
import inspect
import os
import time
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from . import callbacks as cbs
from .artifacts import save_graph, save_map_labels
from .config import option
from .errors import DataError, PluginError, ResourceError, UsageError
from .fileio import file_hash
from .graph import (GraphConfig, build_from_images, check_grid, edge_guard, estimate_bytes, latent_map, memory_limit,
                    radius_cells, valid_radius_value)
from .morse import cellgraph as cg
from .morse.conley import exit_cells, is_trivial, morse_set_betti
from .morse.grid import Grid, bounding_grid, cell_vertices, count_valid_cells, unit_grid, valid_cells
from .project import Project

__all__ = ["MapGraphConfig", "MAP_OPTIONS", "run", "load_map", "build_arch", "parse_box", "ARCHS"]

#: Architectures a --map state dict loads into (build_arch).
ARCHS = ("mlp",)
#: Bounds of an mlp architecture (checked before anything is allocated).
MAX_DIM, MAX_HIDDEN, MAX_LAYERS = 16, 4096, 16
#: File name endings taken as a weights file (anything else with a ':' is a module:fn spec).
WEIGHT_SUFFIXES = (".pt", ".pth", ".bin", ".ckpt")


@dataclass
class MapGraphConfig(GraphConfig):
    map: str | None = option(None, "Your own map instead of a trained model: package.module:fn (fn maps (B, d) numpy "
                             "arrays to (B, d)) or a state-dict file FILE.pt with --map-arch (docs/graph.md, 'your own "
                             "map'). Name its graph with --model.", "--map")
    map_arch: str | None = option(None, "Architecture of a --map state-dict file: mlp:d,hidden,layers[,relu|tanh] "
                                  "(hidden layers of `hidden` units; docs/graph.md).", "--map-arch")
    domain_box: str | None = option(None, "The grid's box for --map, one lo,hi per axis: '-2,2;-2,2'.",
                                    "--domain-box", show_default="--domain over --points")
    points: str | None = option(None, "Valid cells for --map: the cells within --valid-radius of these points (.npz "
                                "with one array or 'points', or .npy; shape (N, d)).", "--points",
                                show_default="the whole grid")
    labels: str | None = option(None, "Outcomes for --map: an .npz of points (N, d) and labels (N,) 0/1; roa marks "
                                "the attractors success/failure by them.", "--labels",
                                show_default="none: basins by attractor")

    def graph_config(self) -> GraphConfig:
        """The trained-model part (what `vmorals graph` without --map runs)."""
        return GraphConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(GraphConfig)})

    def check_map(self) -> None:
        """One-line UsageErrors for the --map options (GraphConfig.check covers the others)."""
        if self.map is None:
            given = [f"--{n.replace('_', '-')}" for n in MAP_OPTIONS[1:] if getattr(self, n) is not None]
            if given:
                raise UsageError(f"{', '.join(given)} only go with --map (the graph of your own map)")
            return
        if self.select:
            raise UsageError("--select chooses the graph by trajectories' outcomes: it does not go with --map")
        if self.domain_box is None and self.points is None:
            raise UsageError("--map needs a box: --domain-box 'lo1,hi1;lo2,hi2' (or --points, with --domain)")
        if self.domain_box is not None:
            parse_box(self.domain_box)
        if is_weights_file(self.map):
            if not self.map_arch:
                raise UsageError(f"--map {self.map} is a weights file: name its architecture with --map-arch "
                                 "(e.g. mlp:2,64,2)")
            parse_arch(self.map_arch)
        elif self.map_arch:
            raise UsageError(f"--map-arch is for a state-dict file; --map {self.map!r} is a module:fn spec")
        elif not all(self.map.partition(":")[::2]):
            raise UsageError(f"--map {self.map!r} must be package.module:fn or a state-dict file FILE.pt")


#: The fields MapGraphConfig adds to GraphConfig.
MAP_OPTIONS = ("map", "map_arch", "domain_box", "points", "labels")


def is_weights_file(spec: str) -> bool:
    return spec.lower().endswith(WEIGHT_SUFFIXES) or Path(spec).is_file()


def parse_box(text: str) -> tuple[np.ndarray, np.ndarray]:
    """'lo1,hi1;lo2,hi2' -> (lower, upper); a one-line UsageError otherwise."""
    try:
        pairs = [[float(v) for v in part.split(",")] for part in text.split(";") if part.strip()]
    except ValueError:
        pairs = []
    if not pairs or any(len(p) != 2 for p in pairs):
        raise UsageError(f"--domain-box {text!r} must be one lo,hi pair per axis, e.g. '-2,2;-2,2'")
    box = np.asarray(pairs, dtype=np.float64)
    if not np.all(np.isfinite(box)) or np.any(box[:, 1] <= box[:, 0]):
        raise UsageError(f"--domain-box {text!r}: every axis needs finite lo < hi")
    if len(box) > MAX_DIM:
        raise UsageError(f"--domain-box has {len(box)} axes; at most {MAX_DIM}")
    return box[:, 0], box[:, 1]


def parse_arch(text: str) -> tuple[str, int, int, int, str]:
    """'mlp:d,hidden,layers[,relu|tanh]' -> (name, d, hidden, layers, activation)."""
    name, _, rest = text.partition(":")
    parts = [p.strip() for p in rest.split(",")]
    act = parts.pop() if len(parts) == 4 else "relu"
    usage = UsageError(f"--map-arch {text!r} must be mlp:d,hidden,layers[,relu|tanh] (e.g. mlp:2,64,2)")
    if name != "mlp" or len(parts) != 3 or act not in ("relu", "tanh"):
        raise usage
    try:
        d, hidden, layers = (int(p) for p in parts)
    except ValueError:
        raise usage from None
    for what, value, top in (("d", d, MAX_DIM), ("hidden", hidden, MAX_HIDDEN), ("layers", layers, MAX_LAYERS)):
        if not 1 <= value <= top:
            raise UsageError(f"--map-arch {text!r}: {what} must be between 1 and {top} (got {value})")
    return name, d, hidden, layers, act


def build_arch(text: str) -> Any:
    """The torch module of an architecture spec. ``mlp:d,hidden,layers,act`` is ``torch.nn.Sequential(Linear(d, hidden),
    act, (Linear(hidden, hidden), act) x (layers - 1), Linear(hidden, d))``: its state-dict keys are "0.weight",
    "0.bias", "2.weight", ... (an nn.Sequential built the same way saves exactly these)."""
    import torch

    _, d, hidden, layers, act = parse_arch(text)
    act_cls = {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh}[act]
    mods: list[Any] = [torch.nn.Linear(d, hidden), act_cls()]
    for _ in range(layers - 1):
        mods += [torch.nn.Linear(hidden, hidden), act_cls()]
    mods.append(torch.nn.Linear(hidden, d))
    return torch.nn.Sequential(*mods).eval()  # float32, as graph.latent_map runs a torch map


def _is_torchscript(path: Path) -> bool:
    """A TorchScript archive (torch.jit.save) holds its code: a zip with code/ and constants.pkl members."""
    if not zipfile.is_zipfile(path):
        return False
    with zipfile.ZipFile(path) as zf:
        return any("/code/" in n or n.endswith("constants.pkl") for n in zf.namelist())


def load_state_dict_file(path: Path, arch: str) -> Any:
    """The module of ``arch`` with the weights of ``path`` (torch.load(weights_only=True); never code)."""
    import torch

    if not path.is_file():
        raise DataError(f"map file {path} not found")
    if _is_torchscript(path):
        raise PluginError(f"map file {path} is a TorchScript archive, which is code: vmorals does not run code from a "
                          "file; save the weights (torch.save(net.state_dict(), FILE)) and pass --map-arch")
    try:
        with warnings.catch_warnings():  # torch warns about the pickle protocol of a file it then refuses
            warnings.simplefilter("ignore")
            state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        text = str(exc)
        if "Weights only load failed" in text or "Unsupported global" in text or "weights_only" in text:
            raise PluginError(f"map file {path} holds objects other than tensors (a pickled model?): it was not "
                              "loaded; save net.state_dict() with torch.save and pass --map-arch") from exc
        raise PluginError(f"map file {path} is not a torch state-dict file ({type(exc).__name__})") from exc
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]
    if not isinstance(state, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                              for k, v in state.items()):
        raise PluginError(f"map file {path} is not a state dict (a table of named tensors)")
    net = build_arch(arch)
    want = {k: tuple(v.shape) for k, v in net.state_dict().items()}
    have = {k: tuple(v.shape) for k, v in state.items()}
    problem = next((f"{k} is {list(have[k])} in the file, {list(want[k])} in {arch}" for k in want
                    if k in have and have[k] != want[k]), "")
    missing, extra = sorted(set(want) - set(have)), sorted(set(have) - set(want))
    if missing or extra or problem:
        problem = problem or (f"the file lacks {', '.join(missing[:3])}" if missing else
                              f"the file has {', '.join(extra[:3])}, which {arch} lacks")
        raise PluginError(f"the weights of {path} do not fit --map-arch {arch}: {problem} (its keys are "
                          f"{', '.join(list(want)[:4])}...; docs/graph.md)")
    net.load_state_dict({k: v.float() for k, v in state.items()})
    return net


def load_map(spec: str, arch: str | None, dim: int) -> tuple[Callable[[np.ndarray], np.ndarray] | Any, Path | None]:
    """(the one-step map: a checked numpy callable or a torch module, the file it was read from) for ``--map``."""
    if is_weights_file(spec):
        net = load_state_dict_file(Path(spec), arch or "")
        d = parse_arch(arch or "")[1]
        if d != dim:
            raise UsageError(f"--map-arch {arch} maps R^{d}, the box is {dim}-dimensional")
        return net, Path(spec)
    from .registry import load_spec

    fn = load_spec(spec, "map")
    if not callable(fn):
        raise PluginError(f"map {spec!r} is not callable")
    try:
        source = inspect.getsourcefile(fn)
    except TypeError:
        source = None
    return _checked(fn, spec), Path(source) if source else None


def _checked(fn: Callable, spec: str) -> Callable[[np.ndarray], np.ndarray]:
    """``fn`` with each call's result checked: a (B, d) array of finite numbers, else a one-line PluginError."""

    def g(x: np.ndarray) -> np.ndarray:
        try:
            y = np.asarray(fn(x), dtype=np.float64)
        except Exception as exc:
            raise PluginError(f"map {spec!r} failed on a {x.shape} batch: {type(exc).__name__}: {exc}"
                              .splitlines()[0]) from exc
        if y.shape != x.shape:
            raise PluginError(f"map {spec!r} returned shape {y.shape} for a {x.shape} batch: it must map (B, d) "
                              "arrays to (B, d)")
        if not np.all(np.isfinite(y)):
            raise PluginError(f"map {spec!r} returned NaN or infinite values on the grid")
        return y

    return g


def _load_points(path: str, what: str, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """An .npz/.npy of numeric arrays, read without unpickling."""
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{what} file {p} not found")
    try:
        obj = np.load(p, allow_pickle=False)
        if isinstance(obj, np.ndarray):  # a .npy
            arrays = {"points": obj}
        else:
            with obj as z:
                arrays = {k: np.asarray(z[k]) for k in z.files}
    except Exception as exc:
        raise DataError(f"{what} file {p} is not a numpy .npz/.npy of arrays ({type(exc).__name__})") from exc
    if keys == ("points",) and "points" not in arrays and len(arrays) == 1:
        arrays = {"points": next(iter(arrays.values()))}
    missing = [k for k in keys if k not in arrays]
    if missing:
        raise DataError(f"{what} file {p} has no array {', '.join(missing)} (it holds {', '.join(arrays) or 'none'})")
    pts = arrays["points"]
    if pts.ndim != 2 or pts.shape[0] == 0 or not np.issubdtype(pts.dtype, np.number) or not np.all(np.isfinite(pts)):
        raise DataError(f"{what} file {p}: points must be a non-empty (N, d) array of finite numbers, got "
                        f"{pts.dtype} {pts.shape}")
    return arrays


def _grid(cfg: MapGraphConfig, pts: np.ndarray | None) -> Grid:
    if cfg.domain_box is not None:
        lower, upper = parse_box(cfg.domain_box)
        check_grid(cfg.subdiv, lower.size)
        return Grid(lower, upper, cfg.subdiv)
    check_grid(cfg.subdiv, pts.shape[1])
    return unit_grid(pts.shape[1], cfg.subdiv) if cfg.domain == "unit" else bounding_grid(pts, cfg.subdiv, cfg.margin)


def _valid(cfg: MapGraphConfig, grid: Grid, pts: np.ndarray | None, radius: int, cb: cbs.Callbacks) -> np.ndarray:
    """The valid cells (all of the grid without points), after the memory estimate."""
    limit = cfg.max_memory_gb * 1e9 if cfg.max_memory_gb is not None else \
        0.8 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
    count = grid.num_cells if pts is None else count_valid_cells(grid, pts, radius=radius)
    need = estimate_bytes(grid, count)
    if need > limit:
        raise ResourceError(f"a {grid.n}^{grid.dim} grid with {count} valid cells needs about {need / 1e9:.2f} GB, "
                            f"more than the {limit / 1e9:.2f} GB allowed: use a smaller --subdiv")
    if pts is None:
        return np.arange(grid.num_cells, dtype=np.int64)
    cells = valid_cells(grid, pts, radius=radius)
    if cells.size == 0:
        raise DataError(f"no point of {cfg.points} lies in the box {grid.lower.tolist()} .. {grid.upper.tolist()}")
    outside = int((~grid.cell_multi_index(pts)[1]).sum())
    if outside:
        cb.note(f"graph: {outside} of the {len(pts)} points of {cfg.points} lie outside the box: ignored")
    return cells


def _hashes(cfg: MapGraphConfig, map_file: Path | None) -> dict[str, str]:
    files = {"map_sha256": map_file, "points_sha256": cfg.points, "labels_sha256": cfg.labels}
    return {k: file_hash(Path(v)) for k, v in files.items() if v is not None}


def run(project: Project, cfg: MapGraphConfig, callbacks: cbs.Callbacks | None = None) -> dict[str, Any]:
    """The graph stage on the user's map (module doc); the record is ``graph:<cfg.model>``."""
    cfg.check()
    cfg.check_map()
    cb = cbs.of(callbacks)
    if project.record(f"train:{cfg.model}") is not None:
        raise UsageError(f"model {cfg.model!r} is a trained model: name the graph of your map with another --model "
                         "(e.g. --model mymap)")
    pts = _load_points(cfg.points, "--points", ("points",))["points"].astype(np.float64) if cfg.points else None
    labelled = _load_points(cfg.labels, "--labels", ("points", "labels")) if cfg.labels else None
    grid = _grid(cfg, pts)
    for what, arr in (("--points", pts), ("--labels", None if labelled is None else labelled["points"])):
        if arr is not None and arr.shape[1] != grid.dim:
            raise UsageError(f"{what} are {arr.shape[1]}-dimensional, the box is {grid.dim}-dimensional")
    if labelled is not None:
        y = labelled["labels"].reshape(-1)
        if y.size != labelled["points"].shape[0] or not np.all(np.isin(y, (0, 1))):
            raise DataError(f"--labels file {cfg.labels}: labels must be one 0/1 per point")
    dynamics, map_file = load_map(cfg.map, cfg.map_arch, grid.dim)
    g = latent_map(dynamics, cfg.steps, cfg.device)
    probe = np.stack([grid.lower, grid.upper, (grid.lower + grid.upper) / 2])
    try:  # a map that fails or returns a wrong shape stops here, before anything is written
        cg.evaluate_vertices(g, probe)
    except ValueError as exc:
        raise PluginError(f"map {cfg.map!r}: {exc}") from exc
    rho = valid_radius_value(cfg.valid_radius) or 0.0
    radius = radius_cells(grid, rho)
    cells = _valid(cfg, grid, pts, radius, cb)
    cb.note(f"graph: your map {cfg.map}, {grid.n} cells per axis over {grid.lower.tolist()} .. "
            f"{grid.upper.tolist()}, g = f^{cfg.steps}, {cells.size} valid cells")
    params = dataclasses.asdict(cfg) | _hashes(cfg, map_file)
    rec = project.start("graph", cfg.model, params=params)
    t0 = time.perf_counter()
    verts, corners = cell_vertices(grid, cells)
    try:
        images = cg.evaluate_vertices(g, grid.vertex_coords(verts), cfg.batch_size)
    except ValueError as exc:
        raise PluginError(f"map {cfg.map!r} on the grid: {exc}") from exc
    max_edges, error = edge_guard(grid, cfg.steps, memory_limit(cfg),
                                  "use fewer --steps or a smaller --subdiv, or raise --max-memory-gb")
    try:
        res = build_from_images(grid, cells, verts, corners, images, time.perf_counter() - t0, delta=cfg.delta,
                                lipschitz_factor=cfg.lipschitz_factor, lipschitz_quantile=cfg.lipschitz_quantile,
                                engine=cfg.engine, g=g if cfg.engine == "cmgdb" else None, max_edges=max_edges)
    except cg.TooManyEdges as exc:
        raise error(exc) from None
    adj = res.graph.adjacency
    t0 = time.perf_counter()
    betti = [morse_set_betti(grid, res.cells, adj, s) for s in res.morse.morse_sets]
    res.timings["conley"] = time.perf_counter() - t0
    rec.timings.update(res.timings)
    figures = res.figures() | {"nontrivial_morse_sets": sum(not is_trivial(b) for b in betti),
                               "valid_radius": round(rho, 6), "valid_radius_cells": radius if pts is not None else 0}
    where = "the whole grid" if pts is None else f"cells within {radius} cell(s) per axis of a point of {cfg.points}"
    mg = {
        "map": {"spec": cfg.map, "arch": cfg.map_arch, "labels": cfg.labels is not None} | _hashes(cfg, map_file),
        "engine": cfg.engine, "steps": cfg.steps, "subdiv": grid.subdiv, "lower": grid.lower.tolist(),
        "upper": grid.upper.tolist(), "delta": res.delta, "lipschitz": res.lipschitz, "valid_rule": where,
        "delta_rule": "set by hand" if cfg.delta is not None else f"{cfg.lipschitz_factor} * L * half cell diagonal",
        "morse_sets": [{"id": i, "size": int(s.size), "attractor": i in res.morse.attractors, "betti": b,
                        "trivial": is_trivial(b), "exit_cells": exit_cells(adj, s)}
                       for i, (s, b) in enumerate(zip(res.morse.morse_sets, betti))],
        "edges": [list(e) for e in res.morse.edges], "attractors": res.morse.attractors, "figures": figures,
        "timings_s": {k: round(v, 4) for k, v in res.timings.items()},
    }
    arrays = {"lower": grid.lower, "upper": grid.upper, "subdiv": np.int64(grid.subdiv), "cells": res.cells,
              "indptr": adj.indptr, "indices": adj.indices, "morse_of_cell": res.morse.morse_of_cell,
              "leaves_grid": res.graph.leaves_grid, "outside_valid": res.graph.outside_valid}
    outputs = save_graph(project, cfg.model, arrays, mg)
    if labelled is not None:
        outputs.append(save_map_labels(project, cfg.model, labelled["points"].astype(np.float64),
                                       labelled["labels"].reshape(-1).astype(np.int64)))
    read = [Path(p) for p in (map_file, cfg.points, cfg.labels) if p is not None]
    return rec.finish(inputs=read, outputs=outputs, figures=figures, upstream=[],
                      device=cfg.device if hasattr(dynamics, "parameters") else "cpu", command="graph",
                      extra={"sources": {project.relpath(p): file_hash(p) for p in read}})

