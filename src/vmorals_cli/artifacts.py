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
from .fileio import atomic_path, atomic_save_npz, atomic_write_json, load_npz, read_json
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
    split = read_json(path, "split file")
    if not isinstance(split, dict) or not {"train", "val", "labels"} <= set(split):
        raise DataError(f"split file {path} is malformed: delete it and run `vmorals train --resplit`")
    return split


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
        with torch.serialization.safe_globals(_numpy_array_globals()):
            ck = torch.load(path, map_location="cpu", weights_only=True)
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
    """The trained :class:`~vmorals_cli.model.LatentModel` (eval mode) and its checkpoint's metadata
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
    path = project.path("morse_graph", model)
    if not path.exists():
        raise DataError(f"{path} is missing: re-run `vmorals graph` (the {stage} stage reads it)")
    return read_json(path, "Morse graph")


def load_graph(project: Project, model: str, stage: str) -> tuple[Any, dict[str, np.ndarray], dict[str, Any]]:
    """(grid, graph.npz arrays + "adjacency" as CSR, morse_graph.json) of a finished graph stage."""
    import scipy.sparse as sp

    from .morse.grid import Grid

    project.require("graph", model)
    arrs = load_npz(project.path("graph", model), GRAPH_KEYS, what="graph")
    mg = load_morse_graph(project, model, stage)
    grid = Grid(arrs["lower"], arrs["upper"], int(arrs["subdiv"]))
    c = arrs["cells"].size
    arrs["adjacency"] = sp.csr_matrix((np.ones(arrs["indices"].size), arrs["indices"], arrs["indptr"]), shape=(c, c))
    return grid, arrs, mg


# --------------------------------------------------------------------------------------------------------- roa
def save_roa(project: Project, model: str, arrays: dict[str, Any], info: dict[str, Any]) -> list[Path]:
    """roa.npz and roa.json."""
    return [atomic_save_npz(project.path("roa", model), **arrays), atomic_write_json(project.path("roa_info", model), info)]


def load_roa(project: Project, model: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(roa.npz arrays, roa.json) of a finished roa stage."""
    project.require("roa", model)
    arrs = load_npz(project.path("roa", model), ("basin", "reach", "attractors"), what="regions of attraction")
    info = read_json(project.path("roa_info", model), "regions of attraction")
    return arrs, info


def load_roa_info(project: Project, model: str) -> dict[str, Any] | None:
    """roa.json when the roa stage has written one, else None (export-dot colours by it when present)."""
    path = project.path("roa_info", model)
    return read_json(path, "regions of attraction") if path.exists() else None


# ------------------------------------------------------------------------------------------------------- score
def save_score(project: Project, model: str, split: str, result: dict[str, Any]) -> Path:
    return atomic_write_json(project.score_path(model, split), result)


def load_score(project: Project, model: str, split: str) -> dict[str, Any] | None:
    """score_<split>.json, or None when that split was not scored."""
    path = project.score_path(model, split)
    return read_json(path, "score") if path.exists() else None
