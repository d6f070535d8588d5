"""Reading and writing the files the stages hand each other: split, checkpoint, latents, graph, roa, score.

Paths come from :meth:`Project.path` (project.py owns the layout); the formats are in docs/dev/CONTRACTS.md.
Trajectory and mask files are data.py's. Every reader checks what it reads and raises a one-line
:class:`DataError` (or :class:`MissingStageError`) that names the command to run; every writer is atomic.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .errors import DataError, TrainingError
from .fileio import atomic_path, atomic_save_npz, atomic_write_json, file_hash, load_npz, open_regular, read_json
from .project import Project

__all__ = [
    "LATENT_KEYS",
    "CHECKPOINT_FORMAT",
    "save_split",
    "load_split",
    "save_latents",
    "load_latents",
    "save_checkpoint",
    "load_checkpoint",
    "load_model",
    "load_latent_dynamics",
    "save_graph",
    "load_graph",
    "load_morse_graph",
    "save_map_labels",
    "load_map_labels",
    "save_roa",
    "load_roa",
    "load_roa_info",
    "save_score",
    "load_score",
]

LATENT_KEYS = ("z", "traj", "z0", "zT", "traj_index", "traj_label")
CHECKPOINT_FORMAT = 1
GRAPH_KEYS = ("lower", "upper", "subdiv", "cells", "indptr", "indices", "morse_of_cell")


# ------------------------------------------------------------------------------------------------------- split
def save_split(project: Project, split: dict[str, Any]) -> Path:
    return atomic_write_json(project.split_path, split)


def load_split(project: Project) -> dict[str, Any]:
    """split.json, checked (a missing or malformed one names `vmorals train`)."""
    path = project.split_path
    if not path.exists():
        raise DataError(f"no split in {project.root}: run `vmorals train` first (it makes and stores the split)")
    return _checked_json(path, "split file", _split_problem, "delete it and run `vmorals train --resplit`")


def _checked_json(path: Path, what: str, problem_of, fix: str) -> Any:
    """A JSON file read back and checked by ``problem_of`` (what is wrong, or ""): a one-line DataError otherwise."""
    obj = read_json(path, what)
    problem = problem_of(obj)
    if problem:
        raise DataError(f"{what} {path} is malformed ({problem}): {fix}")
    return obj


def _split_problem(split: Any) -> str:
    """What is wrong with a split read back (CONTRACTS.md "Split"), or ""."""
    if not isinstance(split, dict):
        return f"{type(split).__name__}, not an object"
    missing = [k for k in ("train", "val", "labels") if k not in split]
    if missing:
        return f"no {', '.join(missing)}"
    for part in ("train", "val"):
        if not _ints(split[part], low=0):
            return f"{part} is not a list of trajectory indices"
    if set(split["train"]) & set(split["val"]):
        return "a trajectory is in both train and val"
    labels = split["labels"]
    if not isinstance(labels, dict) or not all(isinstance(k, str) and k.isdigit() and v in (0, 1)
                                               and not isinstance(v, float) for k, v in labels.items()):
        return "labels is not an object of index: 0 | 1"
    if "seed" in split and not _ints([split["seed"]]):
        return "seed is not an integer"
    if "val_fraction" in split and not _number(split["val_fraction"]):
        return "val_fraction is not a number"
    return ""


def _ints(value: Any, low: int | None = None) -> bool:
    """A list of integers (each >= low)."""
    return isinstance(value, list) and all(
        isinstance(v, int) and not isinstance(v, bool) and (low is None or v >= low) for v in value)


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value)


# ----------------------------------------------------------------------------------------------------- latents
def save_latents(project: Project, model: str, arrays: dict[str, np.ndarray]) -> Path:
    return atomic_save_npz(project.path("latents", model), **arrays)


def load_latents(project: Project, model: str, stage: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """latents.npz of a trained model and split.json, checked; a missing one names `vmorals train`."""
    project.require("train", model)
    path = project.path("latents", model)
    if not path.exists():
        raise DataError(f"{path} is missing: re-run `vmorals train` (the {stage} stage reads it)")
    lat = load_npz(path, LATENT_KEYS, what="latents")
    split = load_split(project)
    z = lat["z"]
    if z.ndim != 2 or z.shape[0] == 0 or not np.all(np.isfinite(z)):
        raise DataError(f"latents {path} are empty or not finite: re-run `vmorals train`")
    return lat, split


# -------------------------------------------------------------------------------------------------- checkpoint
def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write a checkpoint: ``payload`` holds tensors, numbers, strings, lists, tuples and dicts only (what
    :func:`load_checkpoint` reads back with ``weights_only=True``)."""
    import torch

    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def _numpy_array_globals() -> list[Any]:
    """What unpickling a plain numpy array needs (the norm arrays of checkpoints from before they were stored as
    lists): the array reconstructor (under its numpy 1 and numpy 2 names), ndarray, dtype and the dtype classes of
    numbers. None of them runs code; anything else a file asks for is refused."""
    rebuild = np.ndarray.__reduce__(np.zeros(1))[0]  # numpy(._)core.multiarray._reconstruct
    allowed: list[Any] = [np.ndarray, np.dtype, rebuild,
                          (rebuild, "numpy.core.multiarray._reconstruct"),
                          (rebuild, "numpy._core.multiarray._reconstruct")]
    for code in "?bBhHiIlLqQefdg":
        allowed.append(type(np.dtype(code)))
    return allowed


def load_checkpoint(path: Path) -> dict[str, Any]:
    """A checkpoint written by :func:`save_checkpoint`, loaded with ``torch.load(weights_only=True)``: a file that
    would need any other object to unpickle (code, a class of another package) is refused in one line and nothing in
    it runs. ``norm`` comes back as (mean, std) float64 arrays or None."""
    import torch

    model = path.parent.name
    retrain = f"delete it and retrain with `vmorals train --model {model} --fresh`"
    if path.is_dir():
        raise TrainingError(f"checkpoint {path} is a directory, not a file: remove it and retrain with "
                            f"`vmorals train --model {model} --fresh`")
    try:
        with torch.serialization.safe_globals(_numpy_array_globals()), open_regular(path, "checkpoint") as fh:
            ck = torch.load(fh, map_location="cpu", weights_only=True)
    except DataError:
        raise
    except Exception as exc:
        text = str(exc)
        if "Weights only load failed" in text or "Unsupported global" in text or "weights_only" in text:
            raise TrainingError(
                f"checkpoint {path} holds objects other than tensors and plain values (not written by this "
                f"version of vmorals, or tampered with): it was not loaded; {retrain}"
            ) from exc
        raise TrainingError(f"checkpoint {path} is unreadable ({type(exc).__name__}): {retrain}") from exc
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT or not isinstance(ck.get("state"), dict):
        raise TrainingError(f"checkpoint {path} is not a vmorals checkpoint: {retrain}")
    for key in ("config", "spec"):
        if not isinstance(ck.get(key), dict):
            raise TrainingError(f"checkpoint {path} has no {key} table: {retrain}")
    if "encoder" in ck["spec"] and ck["spec"]["encoder"]:
        from .registry import check_recorded_name

        check_recorded_name(ck["spec"]["encoder"], "encoder", str(path))
    norm = ck.get("norm")
    if norm is not None:
        try:
            mean, std = (np.asarray(v, dtype=np.float64).reshape(-1) for v in norm)
        except (TypeError, ValueError) as exc:
            raise TrainingError(f"checkpoint {path} has a malformed norm entry: {retrain}") from exc
        ck["norm"] = (mean, std)
    return ck


def load_model(project: Project, model: str = "vmorals", device: str = "cpu") -> tuple[Any, dict[str, Any]]:
    """The trained :class:`~vmorals_cli.model.LatentModel` (eval mode; its LD the refit one when `train
    --dyn-refit` made one) and its checkpoint's metadata
    (``config``, ``spec``, ``epoch``, ``norm`` = (mean, std) of the states or None, ``history``, ``versions``)."""
    from .model import build_model, spec_from_dict

    project.require("train", model)
    path = project.path("checkpoint", model)
    if not path.exists():
        raise DataError(f"model '{model}' has no checkpoint {path}: run `vmorals train --model {model}` again")
    ck = load_checkpoint(path)
    try:
        net = build_model(spec_from_dict(ck["spec"]))
        net.load_state_dict(ck["state"]["model"])
        if ck.get("refit"):  # `train --dyn-refit`: LD fitted last, on the final latents (the joint LD resumes)
            net.dynamics.load_state_dict(ck["refit"]["dynamics"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:  # a spec or weights that do not fit together
        raise TrainingError(
            f"checkpoint {path} does not match its model spec ({type(exc).__name__}): delete it and retrain with "
            f"`vmorals train --model {model} --fresh`"
        ) from exc
    net.to(device).eval()
    meta = {k: ck.get(k) for k in ("config", "spec", "epoch", "norm", "history", "versions")}
    return net, meta


def load_latent_dynamics(project: Project, model: str = "vmorals", device: str = "cpu"):
    """LD of a trained model: a torch module mapping float32 (B, d) -> (B, d), in eval mode."""
    net, _ = load_model(project, model, device)
    return net.dynamics.eval()


# ------------------------------------------------------------------------------------------------------- graph
def save_graph(project: Project, model: str, arrays: dict[str, Any], morse_graph: dict[str, Any]) -> list[Path]:
    """graph.npz (uncompressed: it is read back whole) and morse_graph.json."""
    npz = atomic_save_npz(project.path("graph", model), compress=False, **arrays)
    js = atomic_write_json(project.path("morse_graph", model), morse_graph)
    return [npz, js]


def load_morse_graph(project: Project, model: str, stage: str) -> dict[str, Any]:
    """morse_graph.json, checked: the Morse sets, their edges and attractors refer to each other."""
    path = project.path("morse_graph", model)
    if not path.exists():
        raise DataError(f"{path} is missing: re-run `vmorals graph` (the {stage} stage reads it)")
    return _checked_json(path, "Morse graph", _morse_graph_problem, f"re-run `{_command('graph', model)}`")


def _command(stage: str, model: str) -> str:
    return f"vmorals {stage}" + (f" --model {model}" if model != "vmorals" else "")


def _morse_graph_problem(mg: Any) -> str:
    if not isinstance(mg, dict):
        return f"{type(mg).__name__}, not an object"
    sets = mg.get("morse_sets")
    if not isinstance(sets, list) or not all(isinstance(m, dict) for m in sets):
        return "morse_sets is not a list of objects"
    for i, m in enumerate(sets):
        if m.get("id") != i or not _ints([m.get("size")], low=0):
            return f"Morse set {i} has no id {i} or no size"
        if "betti" in m and m["betti"] is not None and not _ints(m["betti"], low=0):
            return f"Morse set {i} has malformed betti numbers"
    n = len(sets)
    if not _ints(mg.get("attractors"), low=0) or any(a >= n for a in mg["attractors"]):
        return "attractors is not a list of Morse set ids"
    edges = mg.get("edges", [])
    if not isinstance(edges, list) or not all(_ints(e, low=0) and len(e) == 2 and max(e) < n for e in edges):
        return "edges is not a list of [from, to] Morse set ids"
    for key in ("steps", "subdiv"):
        if key in mg and not _ints([mg[key]], low=0):
            return f"{key} is not an integer"
    for key in ("delta", "lipschitz"):
        if key in mg and not _number(mg[key]):
            return f"{key} is not a number"
    for key in ("selection", "figures", "timings_s"):
        if mg.get(key) is not None and not isinstance(mg[key], dict):
            return f"{key} is not an object"
    return ""


def load_graph(project: Project, model: str, stage: str) -> tuple[Any, dict[str, np.ndarray], dict[str, Any]]:
    """(grid, graph.npz arrays + "adjacency" as CSR, morse_graph.json) of a finished graph stage."""
    import scipy.sparse as sp

    from .morse.grid import Grid

    project.require("graph", model)
    path = project.path("graph", model)
    arrs = load_npz(path, GRAPH_KEYS, what="graph")
    mg = load_morse_graph(project, model, stage)
    problem = _graph_arrays_problem(arrs, len(mg["morse_sets"]))
    if problem:
        raise DataError(f"graph {path} is malformed ({problem}): re-run `{_command('graph', model)}`")
    try:
        grid = Grid(arrs["lower"], arrs["upper"], int(arrs["subdiv"]))
        c = arrs["cells"].size
        arrs["adjacency"] = sp.csr_matrix((np.ones(arrs["indices"].size), arrs["indices"], arrs["indptr"]),
                                          shape=(c, c))
    except (ValueError, TypeError, OverflowError) as exc:
        raise DataError(f"graph {path} is malformed ({exc}): re-run `{_command('graph', model)}`") from exc
    return grid, arrs, mg


def _graph_arrays_problem(arrs: dict[str, np.ndarray], num_sets: int) -> str:
    lower, upper, subdiv = arrs["lower"], arrs["upper"], arrs["subdiv"]
    if lower.ndim != 1 or lower.shape != upper.shape or lower.size == 0 or not np.issubdtype(lower.dtype, np.floating):
        return "lower/upper are not two bounds of the same dimension"
    if subdiv.size != 1 or not np.issubdtype(subdiv.dtype, np.integer) or not 0 <= int(subdiv) <= 20:
        return "subdiv is not an integer in 0..20"
    cells, indptr, indices, moc = arrs["cells"], arrs["indptr"], arrs["indices"], arrs["morse_of_cell"]
    if any(a.ndim != 1 or not np.issubdtype(a.dtype, np.integer) for a in (cells, indptr, indices, moc)):
        return "cells, indptr, indices and morse_of_cell must be integer vectors"
    c = cells.size
    if indptr.size != c + 1 or moc.size != c or (indices.size and (indices.min() < 0 or indices.max() >= c)):
        return "the cell graph does not match its cells"
    if indptr[0] != 0 or indptr[-1] != indices.size or np.any(np.diff(indptr) < 0):
        return "indptr is not a CSR row pointer"
    if moc.size and (moc.min() < -1 or moc.max() >= num_sets):
        return "morse_of_cell names Morse sets that morse_graph.json lacks"
    return ""


def save_map_labels(project: Project, model: str, points: np.ndarray, labels: np.ndarray) -> Path:
    """graph/map_labels.npz of the graph of a user's map (`graph --map --labels`): points (N, d), labels (N,) 0/1."""
    return atomic_save_npz(project.path("map_labels", model), points=points, labels=labels)


def load_map_labels(project: Project, model: str) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, d) float64, labels (N,) int64 0/1) written by :func:`save_map_labels`, checked."""
    path = project.path("map_labels", model)
    if not path.exists():
        raise DataError(f"{path} is missing: re-run `{_command('graph', model)} --map ... --labels FILE`")
    arrs = load_npz(path, ("points", "labels"), what="map labels")
    pts, y = arrs["points"], arrs["labels"]
    if pts.ndim != 2 or y.shape != (pts.shape[0],) or not np.all(np.isin(y, (0, 1))) or not np.all(np.isfinite(pts)):
        raise DataError(f"map labels {path} are malformed: re-run `{_command('graph', model)} --map ... --labels FILE`")
    return pts.astype(np.float64), y.astype(np.int64)


# --------------------------------------------------------------------------------------------------------- roa
def save_roa(project: Project, model: str, arrays: dict[str, Any], info: dict[str, Any]) -> list[Path]:
    """roa.npz and roa.json."""
    return [atomic_save_npz(project.path("roa", model), **arrays), atomic_write_json(project.path("roa_info", model), info)]


def load_roa(project: Project, model: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(roa.npz arrays, roa.json) of a finished roa stage."""
    project.require("roa", model)
    arrs = load_npz(project.path("roa", model), ("basin", "reach", "attractors"), what="regions of attraction")
    path = project.path("roa_info", model)
    if not path.exists():
        raise DataError(f"{path} is missing: re-run `{_command('roa', model)}`")
    return arrs, _read_roa_info(path, model)


def load_roa_info(project: Project, model: str) -> dict[str, Any] | None:
    """roa.json when the roa stage has written one, else None (export-dot colours by it when present)."""
    path = project.path("roa_info", model)
    return _read_roa_info(path, model) if path.exists() else None


def _read_roa_info(path: Path, model: str) -> dict[str, Any]:
    return _checked_json(path, "regions of attraction", _roa_info_problem, f"re-run `{_command('roa', model)}`")


def _roa_info_problem(info: Any) -> str:
    if not isinstance(info, dict):
        return f"{type(info).__name__}, not an object"
    for key in ("attractors", "success_attractors", "terminals", "success_terminals"):
        if (key in info or key in ("attractors", "success_attractors")) and not _ints(info.get(key), low=0):
            return f"{key} is not a list of Morse set ids"
    for key in ("final_latent_counts", "labelled_by_passing"):
        counts = info.get(key, {})
        if not isinstance(counts, dict) or not all(
                str(k).isdigit() and isinstance(c, dict) and all(_ints([v], low=0) for v in c.values())
                for k, c in counts.items()):
            return f"{key} is not an object of {{success, failure}} counts by Morse set id"
    if "outcomes" in info and not isinstance(info["outcomes"], bool):
        return "outcomes is not true or false"
    for key in ("terminal_rule", "labels_from", "rule"):
        if key in info and not isinstance(info[key], str):
            return f"{key} is not a string"
    return ""


# ------------------------------------------------------------------------------------------------------- score
def save_score(project: Project, model: str, split: str, result: dict[str, Any]) -> Path:
    return atomic_write_json(project.score_path(model, split), result)


def load_score(project: Project, model: str, split: str) -> dict[str, Any] | None:
    """score_<split>.json, or None when that split was not scored; checked: the content the score record lists
    for it (the latest split's), and the fields the report and `vmorals run` show."""
    path = project.score_path(model, split)
    if not path.exists():
        return None
    rec = project.record(f"score:{model}") or {}
    recorded = (rec.get("outputs") or {}).get(project.relpath(path))
    if isinstance(recorded, str) and file_hash(path) != recorded:
        raise DataError(f"{project.relpath(path)} changed since `vmorals score` wrote it: run `"
                        f"{_command('score', model)} --split {split}` again")
    return _checked_json(path, "score", _score_problem, f"run `{_command('score', model)} --split {split}` again")


def _score_problem(result: Any) -> str:
    """What is wrong with a score file read back (the fields report.py and `vmorals run` read), or ""."""
    if not isinstance(result, dict):
        return f"{type(result).__name__}, not an object"
    if not _ints([result.get("trajectories"), result.get("successes")], low=0):
        return "trajectories or successes is not a count"
    if not _number(result.get("coverage")):
        return "coverage is not a number"
    methods = result.get("methods")
    if not isinstance(methods, dict) or not all(isinstance(m, dict) for m in methods.values()):
        return "methods is not an object of methods"
    for name, m in methods.items():
        confusion = m.get("confusion")
        if not isinstance(confusion, dict) or not _ints([confusion.get(k) for k in ("tp", "fp", "fn", "tn")], low=0):
            return f"the confusion of method {name} is not four counts"
        if not all(m.get(k) is None or _number(m.get(k)) for k in ("precision", "recall", "f1", "accuracy")):
            return f"a metric of method {name} is not a number"
    if "rule" in result and not isinstance(result["rule"], dict):
        return "rule is not an object"
    g = result.get("graph")
    if g is not None:
        if not isinstance(g, dict) or not isinstance(g.get("attractors"), list) or not all(
                isinstance(a, dict) and _ints([a.get("id"), a.get("size")], low=0) for a in g["attractors"]):
            return "graph.attractors is not a list of attractors"
        if not _ints([g.get("morse_sets"), g.get("data_terminal_sets", 0)], low=0):
            return "graph.morse_sets is not a count"
        lacking = [k for k in ("outcomes_as_attractors", "nontrivial_morse_sets") if k not in g]
        if lacking or not all("outcome" in a for a in g["attractors"]):
            return f"graph lacks {', '.join(lacking) or 'an attractor outcome'}"
    return ""


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)
