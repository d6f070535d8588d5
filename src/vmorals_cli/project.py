"""The project directory: its layout and its manifest. No other module builds project paths by hand.

Layout of a project folder::

    manifest.json                 written only by vmorals (atomically)
    data/traj_00000.npz ...       one file per trajectory: frames, states, actions, label, seed (collect/import)
    data/import.json              what `vmorals import` read per trajectory (source hashes, for resuming)
    masks/traj_00000.npz ...      one file per trajectory: binary masks (mask)
    masks/preview.png
    split.json                    the train/validation split by trajectory (made once, by the first train)
    models/<model>/...            one folder per trained model: "vmorals" (images) or "morals" (states)
        checkpoint.pt, losses.csv, loss_curve.png, recon_preview.png, latents.npz
        graph/  roa/  score/

Stages and their manifest keys (the table in stages.py): ``data`` (collect or import), ``mask``, and per model
``train:<model>``, ``graph:<model>``, ``roa:<model>``, ``score:<model>``. A stage record holds the parameters, the files read and
written with content hashes, library versions, device, times, headline figures, a ``run_id`` (a hash of the
parameters and outputs) and the ``run_id`` of each upstream stage it consumed. A stage is *stale* when an
upstream stage has since been re-run with a different result, *missing* when it has no record. The score record
is the latest split's; ``splits`` keeps the figures of every split scored on the same upstream runs and rule.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import platform
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import __version__
from . import stages as _stages
from .errors import DataError, ManifestError, MissingStageError, ResourceError, UsageError
from .fileio import atomic_write_json, file_hash, hash_files, read_json

__all__ = ["Project", "StageRun", "FILES", "DEFAULT_MODEL", "library_versions"]

MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = 1
DEFAULT_MODEL = _stages.DEFAULT_MODEL
TRAJ_RE = re.compile(r"^traj_(\d{5,})\.npz$")

#: Every named file of a project: name -> (folder, file name). The folder is "" (the project root), "data",
#: "masks", or a per-model stage ("train" = models/<model>/, "graph" / "roa" / "score" = models/<model>/<stage>/).
#: ``Project.path(name, model)`` is the only way to reach one; per-trajectory files have their own methods.
FILES: dict[str, tuple[str, str]] = {
    "split": ("", "split.json"),
    "collect_params": ("data", ".collect.json"),
    "import_log": ("data", "import.json"),
    "mask_params": ("masks", ".mask.json"),
    "mask_preview": ("masks", "preview.png"),
    "checkpoint": ("train", "checkpoint.pt"),
    "losses": ("train", "losses.csv"),
    "loss_curve": ("train", "loss_curve.png"),
    "recon_preview": ("train", "recon_preview.png"),
    "latents": ("train", "latents.npz"),
    "graph": ("graph", "graph.npz"),
    "morse_graph": ("graph", "morse_graph.json"),
    "roa": ("roa", "roa.npz"),
    "roa_info": ("roa", "roa.json"),
    "roa_plot": ("roa", "roa.png"),
    "morse_graph_dot": ("roa", "morse_graph.dot"),
    "morse_graph_png": ("roa", "morse_graph.png"),
    "report": ("train", "report.html"),
}

#: Folders built beside the live one and swapped in when whole: live -> (the new set, the old set during the swap).
STAGED: dict[str, tuple[str, str]] = {"masks": ("masks.new", "masks.old")}

#: Files at the project root that stages write (their killed writes' temporaries are cleaned by every stage).
ROOT_FILES = (MANIFEST_NAME, FILES["split"][1])

def library_versions() -> dict[str, str]:
    """Versions of vmorals and the key libraries that are installed (without importing the heavy ones)."""
    from importlib import metadata

    out = {"vmorals": __version__, "python": platform.python_version()}
    for dist in ("numpy", "scipy", "torch", "mujoco", "gymnasium", "opencv-python-headless", "networkx", "CMGDB"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    return out


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def stage_key(stage: str, model: str | None = None) -> str:
    """The manifest key of a stage: "data", "mask", or "<stage>:<model>" for the per-model stages (stages.py)."""
    return _stages.manifest_key(stage, model)


def _check_model_name(model: str) -> str:
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}", model):
        raise UsageError(f"model name {model!r} is not valid: use letters, digits, '_', '-', '.'")
    return model


#: Record fields and their JSON types (a record may lack any of them but run_id).
RECORD_FIELDS: dict[str, type | tuple[type, ...]] = {
    "run_id": str, "command": str, "params": dict, "inputs": dict, "outputs": dict, "upstream": dict,
    "versions": dict, "device": str, "host": str, "started": str, "ended": str, "duration_s": (int, float),
    "timings_s": dict, "figures": dict, "split": dict, "state_names": list, "angles": list,
}
_JSON_TYPE = {str: "a string", dict: "an object", list: "a list", (int, float): "a number"}


def _check_manifest(path: Path, data: dict[str, Any]) -> None:
    """A hand-edited manifest is refused in one line naming the first wrong entry (no traceback later)."""
    def bad(where: str, what: str) -> ManifestError:
        return ManifestError(f"manifest {path}: {where} {what}: restore the manifest (or delete it and re-run the "
                             "stages)")

    fmt = data.get("format", MANIFEST_FORMAT)
    if not isinstance(fmt, int) or isinstance(fmt, bool) or fmt > MANIFEST_FORMAT:
        raise bad("format", f"is {fmt!r}, this version reads format {MANIFEST_FORMAT}")
    for key, rec in data["stages"].items():
        base, colon, model = key.partition(":")
        try:
            st = _stages.by_key(base)
        except KeyError:
            raise bad(f"stages.{key}", "is not a stage of this version") from None
        if st.per_model != bool(colon) or (colon and not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}", model)):
            raise bad(f"stages.{key}", "is not a valid stage key")
        if not isinstance(rec, dict):
            raise bad(f"stages.{key}", f"is {type(rec).__name__} {rec!r:.40}, not a stage record")
        if "run_id" not in rec:
            raise bad(f"stages.{key}", "has no run_id")
        for name, kind in RECORD_FIELDS.items():
            value = rec.get(name)
            if name in rec and (not isinstance(value, kind) or isinstance(value, bool)):
                raise bad(f"stages.{key}.{name}", f"is {value!r:.40}, not {_JSON_TYPE[kind]}")
        for up, run in (rec.get("upstream") or {}).items():
            if not isinstance(run, str):
                raise bad(f"stages.{key}.upstream.{up}", f"is {run!r:.40}, not a run id")


class Project:
    """A vmorals project folder."""

    def __init__(self, root: str | os.PathLike = "."):
        self.root = Path(root).expanduser().resolve()

    def __repr__(self) -> str:
        return f"Project({str(self.root)!r})"

    def __str__(self) -> str:
        return str(self.root)

    # ---------------------------------------------------------------- layout
    @property
    def manifest_path(self) -> Path:
        return self.root / MANIFEST_NAME

    @property
    def data_dir(self) -> Path:
        return self.root / "data"

    @property
    def masks_dir(self) -> Path:
        return self.root / "masks"

    @property
    def split_path(self) -> Path:
        return self.path("split")

    @property
    def import_log_path(self) -> Path:
        """data/import.json: what `vmorals import` has read per trajectory (lets an import resume)."""
        return self.path("import_log")

    def path(self, name: str, model: str = DEFAULT_MODEL) -> Path:
        """The path of the project file ``name`` (a key of :data:`FILES`); ``model`` for per-model files."""
        folder, filename = FILES[name]
        if folder == "":
            return self.root / filename
        if folder in ("data", "masks"):
            return self.root / folder / filename
        return self.stage_dir(folder, model) / filename

    def score_path(self, model: str, split: str) -> Path:
        """models/<model>/score/score_<split>.json."""
        return self.stage_dir("score", model) / f"score_{split}.json"

    def traj_path(self, index: int) -> Path:
        return self.data_dir / f"traj_{index:05d}.npz"

    def mask_path(self, index: int) -> Path:
        return self.masks_dir / f"traj_{index:05d}.npz"

    def model_dir(self, model: str = DEFAULT_MODEL) -> Path:
        return self.root / "models" / _check_model_name(model)

    def stage_dir(self, stage: str, model: str = DEFAULT_MODEL) -> Path:
        """Folder of a per-model stage's outputs: models/<model>/ for train, models/<model>/<stage>/ otherwise."""
        if stage == "train":
            return self.model_dir(model)
        if not _stages.by_key(stage).per_model:
            raise ValueError(f"{stage} is not a per-model stage")
        return self.model_dir(model) / stage

    def relpath(self, path: str | os.PathLike) -> str:
        p = Path(path).resolve()
        try:
            return str(p.relative_to(self.root))
        except ValueError:
            return str(p)

    @staticmethod
    def _indices(folder: Path) -> list[int]:
        if not folder.is_dir():
            return []
        return sorted(int(m.group(1)) for f in os.listdir(folder) if (m := TRAJ_RE.match(f)))

    def trajectory_indices(self) -> list[int]:
        """Indices of the complete trajectory files in data/ (partial writes are temporary files, never listed)."""
        return self._indices(self.data_dir)

    def mask_indices(self) -> list[int]:
        return self._indices(self.masks_dir)

    # ------------------------------------------------------------- creation
    def ensure(self) -> "Project":
        """Create the folder (and check it is writable)."""
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except PermissionError as exc:
            raise ResourceError(f"cannot create project directory {self.root}: permission denied") from exc
        except OSError as exc:
            raise ResourceError(f"cannot create project directory {self.root}: {exc.strerror}") from exc
        if not os.access(self.root, os.W_OK | os.X_OK):
            raise ResourceError(f"project directory {self.root} is not writable: choose another --project")
        for folder in (self.data_dir, self.masks_dir, self.root / "models"):
            if folder.exists() and not folder.is_dir():
                raise DataError(f"{folder} is a file, not a folder: move it away (vmorals keeps its "
                                f"{folder.name} there)")
        return self

    # ------------------------------------------------------------- manifest
    def load_manifest(self) -> dict[str, Any]:
        """The manifest as a dict (an empty one when the project has none yet)."""
        if not self.manifest_path.exists():
            return {"format": MANIFEST_FORMAT, "stages": {}}
        try:
            data = read_json(self.manifest_path, "manifest")
        except DataError as exc:  # not JSON, not UTF-8, a directory, unreadable
            raise ManifestError(f"{exc} (deleting it means re-running the stages)") from exc
        if not isinstance(data, dict) or not isinstance(data.get("stages", {}), dict):
            raise ManifestError(f"manifest {self.manifest_path} has no 'stages' object: restore or delete it")
        data.setdefault("stages", {})
        _check_manifest(self.manifest_path, data)
        return data

    def save_manifest(self, manifest: dict[str, Any]) -> None:
        self.ensure()
        atomic_write_json(self.manifest_path, manifest)

    def record(self, key: str) -> dict[str, Any] | None:
        return self.load_manifest()["stages"].get(key)

    def require(self, stage: str, model: str | None = None, detail: str = "") -> dict[str, Any]:
        """The record of a finished stage, or a MissingStageError naming the command to run first."""
        st = _stages.by_key(stage)
        rec = self.record(st.manifest_key(model))
        if rec is None:
            cmd = st.command
            if st.per_model and model and model != DEFAULT_MODEL and stage != "train":
                cmd += f" --model {model}"
            raise MissingStageError(st.makes.format(model=model or DEFAULT_MODEL), cmd, self.root, detail)
        return rec

    def describe_files(self, paths: list[Path]) -> dict[str, Any]:
        """Files -> {relative path: hash}; a folder of many same-kind files collapses to one entry with a count."""
        out: dict[str, Any] = {}
        by_dir: dict[Path, list[Path]] = {}
        for p in paths:
            p = Path(p)
            if TRAJ_RE.match(p.name):
                by_dir.setdefault(p.parent, []).append(p)
            elif p.exists():
                out[self.relpath(p)] = file_hash(p)
        for folder, files in by_dir.items():
            out[self.relpath(folder) + "/traj_*.npz"] = {"files": len(files), "hash": hash_files(files)}
        return out

    def start(self, stage: str, model: str | None = None, params: dict[str, Any] | None = None) -> "StageRun":
        """Begin a stage run; call ``.finish(...)`` on the result when its outputs are whole."""
        self.ensure()
        self.load_manifest()  # fail early on an invalid manifest
        return StageRun(self, stage_key(stage, model), dict(params or {}))

    # --------------------------------------------------------------- status
    def status(self) -> list[dict[str, Any]]:
        """One row per known stage key: {'stage', 'state' ('done'|'stale'|'missing'), 'record'}."""
        stages = self.load_manifest()["stages"]
        models = sorted({k.split(":", 1)[1] for k in stages if ":" in k}) or [DEFAULT_MODEL]
        keys = _stages.keys_for(models)
        rows = []
        for key in keys:
            rec = stages.get(key)
            rows.append({"stage": key, "state": self.state_of(key, stages), "record": rec})
        return rows

    def state_of(self, key: str, stages: dict[str, Any] | None = None, _seen: frozenset = frozenset()) -> str:
        stages = self.load_manifest()["stages"] if stages is None else stages
        rec = stages.get(key)
        if rec is None:
            return "missing"
        if key in _seen:
            return "done"
        for up_key, up_run in (rec.get("upstream") or {}).items():
            up = stages.get(up_key)
            if up is None or up.get("run_id") != up_run:
                return "stale"
            if self.state_of(up_key, stages, _seen | {key}) == "stale":
                return "stale"
        return "done"

    def is_fresh(self, key: str) -> bool:
        return self.state_of(key) == "done"


@dataclass
class StageRun:
    """Bookkeeping of one stage run; its record reaches the manifest only through ``finish``."""

    project: Project
    key: str
    params: dict[str, Any]
    started: str = field(default_factory=_now)
    t0: float = field(default_factory=time.perf_counter)
    timings: dict[str, float] = field(default_factory=dict)

    def upstream_of(self, *keys: str) -> dict[str, str]:
        stages = self.project.load_manifest()["stages"]
        return {k: stages[k]["run_id"] for k in keys if k in stages}

    def finish(
        self,
        *,
        inputs: list[Path] | dict[str, Any] | None = None,
        outputs: list[Path] | None = None,
        figures: dict[str, Any] | None = None,
        upstream: list[str] | None = None,
        device: str = "cpu",
        command: str | None = None,
        extra: dict[str, Any] | None = None,
    ) -> dict[str, Any]:
        """Write the stage's record into the manifest (atomically) and return it."""
        proj = self.project
        outputs_desc = proj.describe_files(list(outputs or []))
        inputs_desc = inputs if isinstance(inputs, dict) else proj.describe_files(list(inputs or []))
        run_id = hashlib.sha256(
            json.dumps({"params": self.params, "outputs": outputs_desc}, sort_keys=True, default=str).encode()
        ).hexdigest()[:16]
        rec: dict[str, Any] = {
            "command": command or self.key.split(":")[0],
            "run_id": run_id,
            "params": self.params,
            "inputs": inputs_desc,
            "outputs": outputs_desc,
            "upstream": self.upstream_of(*(upstream or [])),
            "versions": library_versions(),
            "device": device,
            "host": platform.node(),
            "started": self.started,
            "ended": _now(),
            "duration_s": round(time.perf_counter() - self.t0, 3),
            "timings_s": {k: round(v, 3) for k, v in self.timings.items()},
            "figures": figures or {},
        }
        if extra:
            rec.update(extra)
        manifest = proj.load_manifest()
        manifest["format"] = MANIFEST_FORMAT
        manifest["stages"][self.key] = rec
        proj.save_manifest(manifest)
        return rec
