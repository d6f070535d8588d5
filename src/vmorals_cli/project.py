"""The project directory: its layout and its manifest. No other module builds project paths by hand.

Layout of a project folder::

    manifest.json                 written only by vmorals (atomically)
    .vmorals.lock                 while a command writes the project: its lock, with the holder's pid, host, command
                                  and start time (lock.py; removed when it ends, left by a killed one and then inert)
    data/traj_00000.npz ...       one file per trajectory: frames, states, actions, label, seed (collect/import)
    data/import.json              what `vmorals import` read per trajectory (source hashes, for resuming)
    masks/traj_00000.npz ...      one file per trajectory: binary masks (mask)
    masks/preview.png
    masks.new/, data.new/         a new mask set / imported dataset being built (swapped in only when whole)
    split.json                    the train/validation split by trajectory (made once, by the first train)
    models/<model>/...            one folder per trained model: "vmorals" (images) or "morals" (states)
        checkpoint.pt, losses.csv, loss_curve.png, recon_preview.png, latents.npz
        graph/  roa/  score/
    policies/<name>.zip ...       a policy trained by `vmorals policy train` (SB3 zip, sidecar, checkpoint)

Stages and their manifest keys (the table in stages.py): ``data`` (collect or import), ``mask``, and per model
``train:<model>``, ``graph:<model>``, ``roa:<model>``, ``score:<model>``; ``policy:<name>`` per trained policy (not a
pipeline stage). A stage record holds the parameters, the files read and
written with content hashes, library versions, device, times, headline figures, a ``run_id`` (a hash of the
parameters and outputs) and the ``run_id`` of each upstream stage it consumed. A stage is *stale* when an
upstream stage has since been re-run with a different result, *missing* when it has no record. The score record
is the latest split's; ``splits`` keeps the figures of every split scored on the same upstream runs and rule.
A record's ``sources`` ({path: sha256}; relative to the project when inside it, else absolute) names files outside
the stage graph it was made from (an ``sb3:`` controller's policy): when one changes or goes, the stage and every stage after it are *stale*.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import os
import platform
import re
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from . import __version__
from . import lock as _lock
from . import stages as _stages
from .errors import DataError, ManifestError, MissingStageError, ResourceError, UsageError
from .fileio import atomic_write_json, file_hash, hash_files, kill_point, read_json, remove_temp_files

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
    "lock": ("", ".vmorals.lock"),  # held by the process writing the project (Project.lock)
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
    "map_labels": ("graph", "map_labels.npz"),  # `graph --map ... --labels`: the labelled points roa reads
    "roa": ("roa", "roa.npz"),
    "roa_info": ("roa", "roa.json"),
    "roa_plot": ("roa", "roa.png"),
    "morse_graph_dot": ("roa", "morse_graph.dot"),
    "morse_graph_png": ("roa", "morse_graph.png"),
    "report": ("train", "report.html"),
    # `vmorals policy train --name P` ({policy} = P): the SB3 zip, its sidecar (what rebuilds it without unpickling),
    # the checkpoint a rerun continues from and the checkpoint's parameters
    "policy": ("policies", "{policy}.zip"),
    "policy_sidecar": ("policies", "{policy}.vmorals.json"),
    "policy_checkpoint": ("policies", "{policy}.checkpoint.zip"),
    "policy_checkpoint_info": ("policies", "{policy}.checkpoint.json"),
}

#: Folders built beside the live one and swapped in when whole: live -> (the new set, the old set during the swap).
STAGED: dict[str, tuple[str, str]] = {"masks": ("masks.new", "masks.old"), "data": ("data.new", "data.old")}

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


def _ranges(indices: list[int]) -> str:
    """Sorted indices as ranges: [0, 1, 2, 5, 7, 8] -> "0-2,5,7-8" ("" for none)."""
    parts: list[str] = []
    idx = sorted(set(int(i) for i in indices))
    start = prev = None
    for i in idx + [None]:
        if start is not None and (i is None or i != prev + 1):
            parts.append(f"{start}" if start == prev else f"{start}-{prev}")
            start = None
        if i is not None and start is None:
            start = i
        prev = i
    return ",".join(parts)


def _parse_ranges(text: str) -> list[int] | None:
    """The inverse of :func:`_ranges` (None for a malformed one)."""
    out: list[int] = []
    try:
        for part in filter(None, text.split(",")):
            a, _, b = part.partition("-")
            out.extend(range(int(a), int(b or a) + 1))
    except ValueError:
        return None
    return out


def _first_names(indices: list[int | None], n: int = 3) -> str:
    known = [i for i in indices if i is not None]
    if not known:
        return ""
    shown = ", ".join(f"traj_{i:05d}.npz" for i in known[:n])
    return f" ({shown}{', ...' if len(known) > n else ''})"


def _zip_ok(path: Path) -> bool:
    """Whether a .npz file reads back whole (every member's CRC checked)."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf:
            return zf.testzip() is None
    except (OSError, zipfile.BadZipFile, EOFError, ValueError):
        return False


def check_model_name(model: str) -> str:
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}", model):
        raise UsageError(f"model name {model!r} is not valid: use letters, digits, '_', '-', '.'")
    return model


#: Record fields and their JSON types (a record may lack any of them but run_id).
RECORD_FIELDS: dict[str, type | tuple[type, ...]] = {
    "run_id": str, "command": str, "params": dict, "inputs": dict, "outputs": dict, "upstream": dict,
    "versions": dict, "device": str, "host": str, "started": str, "ended": str, "duration_s": (int, float),
    "timings_s": dict, "figures": dict, "split": dict, "state_names": list, "angles": list, "sources": dict,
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
        for section in ("inputs", "outputs", "sources"):
            for rel, desc in (rec.get(section) or {}).items():
                if section == "inputs" and isinstance(desc, str):
                    continue  # an import's inputs name its source folder and labels file
                problem = _file_entry_problem(desc, folder=section != "sources")
                if problem:
                    raise bad(f"stages.{key}.{section}.{rel}", problem)


#: The most trajectory files a folder entry of a record may describe (collect's -n bound).
MAX_RECORDED_FILES = 1_000_000
_RANGES_RE = re.compile(r"(\d{1,9}(-\d{1,9})?)(,\d{1,9}(-\d{1,9})?)*")


def _file_entry_problem(desc: Any, folder: bool = True) -> str:
    """What is wrong with one file entry of a record ("" when nothing): a "sha256:..." string, or (``folder``) a
    folder of trajectory files {"files": count, "hash": str, "indices": ranges}, bounded so that reading it
    allocates nothing big."""
    if isinstance(desc, str):
        return "" if desc.startswith("sha256:") else f"is {desc!r:.40}, not a sha256 hash"
    if not folder or not isinstance(desc, dict):
        return f"is {desc!r:.40}, not a sha256 hash" + (" or a folder's entry" if folder else "")
    files, digest, indices = desc.get("files"), desc.get("hash"), desc.get("indices")
    if not isinstance(files, int) or isinstance(files, bool) or not 0 <= files <= MAX_RECORDED_FILES:
        return f"has files {files!r:.40}, not a count of 0 to {MAX_RECORDED_FILES:,}"
    if not isinstance(digest, str):
        return f"has hash {digest!r:.40}, not a string"
    if indices is None:
        return ""  # a record made before "indices": the count only
    if not isinstance(indices, str) or (indices and not _RANGES_RE.fullmatch(indices)):
        return f"has indices {indices!r:.40}, not ranges like 0-7,9"
    spans = [tuple(int(x) for x in (p.split("-") * 2)[:2]) for p in filter(None, indices.split(","))]
    if any(b < a for a, b in spans) or sum(b - a + 1 for a, b in spans) != files:
        return f"has indices {indices!r:.40} that do not number its {files} files"
    return ""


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
    def policies_dir(self) -> Path:
        return self.root / "policies"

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
        if folder == "policies":
            return self.policies_dir / filename.format(policy=check_model_name(model))
        return self.stage_dir(folder, model) / filename

    def score_path(self, model: str, split: str) -> Path:
        """models/<model>/score/score_<split>.json."""
        return self.stage_dir("score", model) / f"score_{split}.json"

    def traj_path(self, index: int) -> Path:
        return self.data_dir / f"traj_{index:05d}.npz"

    def mask_path(self, index: int) -> Path:
        return self.masks_dir / f"traj_{index:05d}.npz"

    def staging_dir(self, folder: str = "masks") -> Path:
        """Where a new set of ``folder`` (a key of :data:`STAGED`) is built before :meth:`swap_in` (masks.new/)."""
        return self.root / STAGED[folder][0]

    def staged(self, path: str | os.PathLike, folder: str = "masks") -> Path:
        """The place of a ``folder`` file (e.g. ``mask_path(i)``) in the set being built: masks/x -> masks.new/x."""
        return self.staging_dir(folder) / Path(path).resolve().relative_to(self.root / folder)

    def swap_in(self, folder: str = "masks") -> None:
        """Make the whole new set (masks.new/) the live one (masks/): two renames, the old set removed after.
        A kill between them is repaired by :meth:`recover_swap` (the next run of the stage calls it)."""
        self.recover_swap(folder)
        live, new, old = self.root / folder, self.staging_dir(folder), self.root / STAGED[folder][1]
        if live.exists():
            os.replace(live, old)
        kill_point("swap")
        os.replace(new, live)
        shutil.rmtree(old, ignore_errors=True)

    def recover_swap(self, folder: str = "masks") -> None:
        """Finish or undo a swap a kill interrupted: the old set goes back when the live folder is missing (the new
        set is still whole in masks.new/), and is removed when the swap had finished."""
        live, old = self.root / folder, self.root / STAGED[folder][1]
        if old.exists():
            if live.exists():
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(old, live)

    def model_dir(self, model: str = DEFAULT_MODEL) -> Path:
        return self.root / "models" / check_model_name(model)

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

    def trajectory_indices(self, staged: bool = False) -> list[int]:
        """Indices of the complete trajectory files in data/ (partial writes are temporary files, never listed);
        ``staged``: in a dataset being built to replace it, data.new/."""
        return self._indices(self.staging_dir("data") if staged else self.data_dir)

    def mask_indices(self, staged: bool = False) -> list[int]:
        """Indices of the mask files in masks/ (``staged``: in the set being built, masks.new/)."""
        return self._indices(self.staging_dir("masks") if staged else self.masks_dir)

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

    @contextlib.contextmanager
    def lock(self, command: str) -> Iterator["Project"]:
        """Hold the project lock while ``command`` ("vmorals train") writes the project: another process that holds
        it is a one-line LockedError naming it (pid, host, command, since when); re-entrant in one process. Every
        command that writes the project takes it (cli.common.lock_project); reading needs none. The folders it had
        to create are removed again if the command left them empty."""
        created = [d for d in (self.root, *self.root.parents) if not d.exists()]  # the deepest first
        self.ensure()
        try:
            with _lock.hold(self.path("lock"), command, f"project {self.root}"):
                yield self
        finally:
            for folder in created:
                with contextlib.suppress(OSError):
                    folder.rmdir()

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

    def require(self, stage: str, model: str | None = None, detail: str = "", check_files: bool = True) -> dict[str, Any]:
        """The record of a finished stage, or a MissingStageError naming the command to run first. With
        ``check_files`` (what a stage reading the outputs wants) the files the record lists must be there, whole and
        with the recorded content (hashed: about 25 ms per 1000 trajectory files), else a one-line DataError names
        what differs and the command to run again."""
        st = _stages.by_key(stage)
        key = st.manifest_key(model)
        rec = self.record(key)
        if rec is None:
            cmd = st.command
            if st.per_model and model and model != DEFAULT_MODEL and stage != "train":
                cmd += f" --model {model}"
            raise MissingStageError(st.makes.format(model=model or DEFAULT_MODEL), cmd, self.root, detail)
        if check_files:
            stages = self.load_manifest()["stages"]
            for up_key, up_run in (rec.get("upstream") or {}).items():
                if (stages.get(up_key) or {}).get("run_id") != up_run:
                    cmd = self.rerun_command(key, rec)
                    raise DataError(f"the {up_key} stage was re-run since `{cmd}` made what this command reads "
                                    f"(its record names another {up_key} run): run `{cmd}` again first")
            problems = self.output_problems(key, rec, verify=True)
            if problems:
                more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
                cmd = self.rerun_command(key, rec)
                raise DataError(f"{problems[0]}{more} since `{cmd}` finished: run `{cmd}` again (it resumes), "
                                "then this command")
        return rec

    def rerun_command(self, key: str, rec: dict[str, Any] | None = None) -> str:
        """The command that remakes the outputs of stage ``key`` (the one its record names)."""
        st = _stages.by_key(key)
        rec = rec if rec is not None else self.record(key) or {}
        name = rec.get("command") if isinstance(rec.get("command"), str) else None
        cmd = f"vmorals {name}" if name else st.command.split("`")[0]
        model = key.split(":", 1)[1] if ":" in key else None
        if model and (model != DEFAULT_MODEL or st.key == "policy"):
            cmd += f" --{'name' if st.key == 'policy' else 'model'} {model}"
        return cmd

    def output_problems(self, key: str, rec: dict[str, Any] | None = None, verify: bool = False) -> list[str]:
        """What is wrong with the files stage ``key``'s record lists as outputs: a missing file, a folder of
        trajectory files with other files than recorded, and (``verify``) content that differs from the recorded
        hash. [] when they are as recorded (or there is no record)."""
        rec = rec if rec is not None else self.record(key)
        outputs = (rec or {}).get("outputs")
        if not isinstance(outputs, dict):
            return []
        problems: list[str] = []
        for rel, desc in outputs.items():
            if isinstance(desc, dict):
                problems += self._folder_problems(rel, desc, verify)
                continue
            path = self.root / rel
            if not path.is_file():
                problems.append(f"{rel} is missing")
            elif verify and file_hash(path) != desc:
                problems.append(f"{rel} changed")
        return problems

    def _folder_problems(self, rel: str, desc: dict[str, Any], verify: bool) -> list[str]:
        folder_rel = rel.rsplit("/", 1)[0]
        folder = self.root / folder_rel
        have = self._indices(folder)
        recorded = _parse_ranges(desc["indices"]) if isinstance(desc.get("indices"), str) else None
        if recorded is not None:
            missing = sorted(set(recorded) - set(have))
            extra = sorted(set(have) - set(recorded))
        else:  # a record made before "indices": the count only
            n = int(desc.get("files", 0))
            missing = [None] * max(0, n - len(have))
            extra = [None] * max(0, len(have) - n)
        out = []
        n_rec = len(recorded) if recorded is not None else int(desc.get("files", 0))
        if missing:
            names = _first_names(missing)
            out.append(f"{folder_rel}/ lost {len(missing)} of its {n_rec} files{names}")
        if extra:
            out.append(f"{folder_rel}/ holds {len(extra)} files more than the {n_rec} recorded{_first_names(extra)}")
        if not out and verify and hash_files([folder / f"traj_{i:05d}.npz" for i in have]) != desc.get("hash"):
            bad = [i for i in have if not _zip_ok(folder / f"traj_{i:05d}.npz")]
            if bad:
                out.append(f"{folder_rel}/traj_{bad[0]:05d}.npz is corrupt or truncated"
                           + (f" ({len(bad)} files)" if len(bad) > 1 else ""))
            else:
                out.append(f"the files of {folder_rel}/ changed")
        return out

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
            idx = [int(m.group(1)) for f in files if (m := TRAJ_RE.match(f.name))]
            out[self.relpath(folder) + "/traj_*.npz"] = {"files": len(files), "hash": hash_files(files),
                                                         "indices": _ranges(idx)}
        return out

    def start(self, stage: str, model: str | None = None, params: dict[str, Any] | None = None) -> "StageRun":
        """Begin a stage run; call ``.finish(...)`` on the result when its outputs are whole."""
        self.ensure()
        self.load_manifest()  # fail early on an invalid manifest
        key = stage_key(stage, model)
        self.check_targets(key)
        self.remove_temp_files(key)
        return StageRun(self, key, dict(params or {}))

    def check_targets(self, key: str) -> None:
        """A one-line DataError, before a stage writes anything, when something other than a regular file (a
        folder, a FIFO) or than a folder stands where stage ``key`` writes its files (e.g. a folder named roa.png):
        the stage would otherwise fail midway, its first files written."""
        base, _, model = key.partition(":")
        for folder in self.stage_folders(key):
            for p in [folder, *folder.parents]:
                if self.root in p.parents and p.exists() and not p.is_dir():
                    raise DataError(f"{self.relpath(p)} is a file where vmorals keeps a folder: move it away")
        folder = {"data": "data", "mask": "masks", "policy": "policies"}.get(base, base)
        for name, (where, filename) in FILES.items():
            if where != folder or "{" in filename:
                continue
            path = self.path(name, model or DEFAULT_MODEL)
            if path.exists() and not path.is_file():
                kind = "a folder" if path.is_dir() else "not a regular file"
                raise DataError(f"{self.relpath(path)} is {kind} where `vmorals {base}` writes its file: move it away")

    def stage_folders(self, key: str) -> list[Path]:
        """The folders stage ``key`` writes in (not the project root, which every stage shares)."""
        base, _, model = key.partition(":")
        if base == "data":
            return [self.data_dir, self.staging_dir("data")]
        if base == "mask":
            return [self.masks_dir, self.staging_dir("masks")]
        if base == "policy":
            return [self.policies_dir]
        return [self.stage_dir(base, model or DEFAULT_MODEL)]

    def remove_temp_files(self, key: str) -> list[Path]:
        """Remove the temporaries killed writes of stage ``key`` left (fileio.TEMP_RE names only) in its folders
        and, for the manifest and split.json, in the project root."""
        removed = [p for folder in self.stage_folders(key) for p in remove_temp_files(folder)]
        return removed + remove_temp_files(self.root, ROOT_FILES)

    # --------------------------------------------------------------- status
    def status(self, verify: bool = False) -> list[dict[str, Any]]:
        """One row per known stage key: {'stage', 'state', 'record', 'problems', 'command'}. The state is 'done',
        'stale' (an upstream stage changed), 'missing' (no record), 'stopped' (cut short: train's time budget, a
        callback; the same command continues it), or, for a recorded stage whose outputs are not
        as recorded, 'missing files' (a recorded file is gone; the presence of each is checked) or, with ``verify``
        (every recorded hash checked), 'changed files'. ``problems`` says what differs, ``command`` what remakes it."""
        stages = self.load_manifest()["stages"]
        pipeline_keys = {st.key for st in _stages.STAGES}
        models = sorted({k.split(":", 1)[1] for k in stages if ":" in k and k.split(":")[0] in pipeline_keys})
        keys = _stages.keys_for(models or [DEFAULT_MODEL]) + sorted(k for k in stages if k.startswith("policy:"))
        rows = []
        for key in keys:
            rec = stages.get(key)
            state = self.state_of(key, stages)
            problems = self.output_problems(key, rec, verify=verify) if isinstance(rec, dict) else []
            sources = self.source_problems(rec) if isinstance(rec, dict) else []
            if problems:
                changed_only = all(p.endswith("changed") or "corrupt" in p for p in problems)
                state = "changed files" if changed_only else "missing files"
            rows.append({"stage": key, "state": state, "record": rec, "problems": problems + sources,
                         "command": self.rerun_command(key, rec if isinstance(rec, dict) else None)})
        return rows

    def interrupted(self) -> list[str]:
        """Folders an interrupted stage left: a new set still being built (masks.new/) or an unfinished swap."""
        out = []
        for folder, (new, old) in STAGED.items():
            for name in (new, old):
                if (self.root / name).exists():
                    out.append(name + "/")
        return out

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
        if isinstance(rec, dict) and self.source_problems(rec):
            return "stale"  # a file it was made from outside the stage graph (an sb3: policy) changed
        if isinstance(rec, dict) and isinstance(rec.get("figures"), dict) and rec["figures"].get("stopped"):
            return "stopped"  # cut short (train's time budget, a callback): the same command continues it
        return "done"

    def source_problems(self, rec: dict[str, Any]) -> list[str]:
        """What differs in the files outside the stage graph a record was made from (its ``sources``, by path relative
        to the project when inside it, else absolute): [] if none."""
        out = []
        sources = rec.get("sources")
        for path, digest in (sources.items() if isinstance(sources, dict) else ()):
            p = Path(path) if Path(path).is_absolute() else self.root / path
            try:
                changed = p.is_file() and file_hash(p) != digest
            except OSError as exc:  # a special file, one without permission
                out.append(f"{path} (read by `vmorals {rec.get('command', '?')}`) cannot be read: {exc.strerror}")
                continue
            if not p.is_file():
                out.append(f"{path} (read by `vmorals {rec.get('command', '?')}`) is gone")
            elif changed:
                out.append(f"{path} changed since `vmorals {rec.get('command', '?')}` read it (sha256 differs)")
        return out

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
