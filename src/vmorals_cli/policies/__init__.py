"""Policies that ship with vmorals: ``--controller sb3:@NAME`` (the presets use them, so nothing retrains).

Each is a stable-baselines3 ``NAME.zip`` with its sidecar ``NAME.vmorals.json`` in this folder, written by ``vmorals
policy train``, and an entry in ``shipped.toml``: the file's sha256, the env, the exact command that made it (seed and
timesteps in it), and its measured success rate. ``resolve(NAME)`` checks the zip's and the sidecar's hashes against
the entry before anything reads them, so a missing or altered file is a one-line error that names the file and the
command that rebuilds it. The file is then read like any ``sb3:`` policy: weights only, never unpickled
(controllers/sb3.py).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import DataError, UsageError

__all__ = ["PREFIX", "FOLDER", "ShippedPolicy", "shipped", "resolve", "is_shipped"]

#: ``sb3:@NAME`` names a shipped policy (a path never starts with ``@`` in vmorals' own files).
PREFIX = "@"
FOLDER = Path(__file__).resolve().parent
MANIFEST = FOLDER / "shipped.toml"
_FIELDS = ("env", "sha256", "sidecar_sha256", "command", "seed", "timesteps", "success_rate", "eval_episodes")


@dataclass(frozen=True)
class ShippedPolicy:
    name: str
    env: str
    sha256: str
    sidecar_sha256: str
    #: the exact command that made it, run from the repository root (its seed and timesteps are in it)
    command: str
    seed: int
    timesteps: int
    #: the success rate ``policy train`` measured over ``eval_episodes`` episodes
    success_rate: float
    eval_episodes: int
    note: str = ""
    #: the folder holding the files (the manifest's)
    folder: Path = FOLDER

    @property
    def path(self) -> Path:
        return self.folder / f"{self.name}.zip"

    @property
    def sidecar(self) -> Path:
        from ..controllers.sb3 import sidecar_path

        return sidecar_path(self.path)


def shipped(manifest: Path = MANIFEST) -> dict[str, ShippedPolicy]:
    """The entries of ``shipped.toml`` (files in the manifest's folder), by name."""
    damaged = f"{manifest} is damaged"
    try:
        with open(manifest, "rb") as fh:
            table = tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise DataError(f"{damaged} ({type(exc).__name__}): reinstall vmorals") from exc
    out = {}
    for name, entry in table.items():
        if not isinstance(entry, dict):
            raise DataError(f"{damaged} ([{name}] is not a table): reinstall vmorals")
        missing = [k for k in _FIELDS if k not in entry]
        if missing:
            raise DataError(f"{manifest}: [{name}] lacks {', '.join(missing)}")
        policy = ShippedPolicy(name=name, folder=Path(manifest).resolve().parent,
                               **{k: entry[k] for k in (*_FIELDS, "note") if k in entry})
        if not all(isinstance(getattr(policy, k), str) for k in ("sha256", "sidecar_sha256", "env", "command")):
            raise DataError(f"{damaged} ([{name}] has a field of the wrong type): reinstall vmorals")
        out[name] = policy
    return out


def is_shipped(path: str) -> bool:
    return path.startswith(PREFIX)


def resolve(ref: str, manifest: Path = MANIFEST) -> Path:
    """``@NAME`` -> the shipped zip's path, after checking the zip and its sidecar against the manifest."""
    from ..fileio import file_hash

    name = ref[len(PREFIX):] if is_shipped(ref) else ref
    table = shipped(manifest)
    if name not in table:
        raise UsageError(f"no shipped policy {name!r}: the shipped ones are {', '.join('@' + n for n in table) or 'none'}"
                         " (or give the path of a .zip: sb3:PATH.zip)")
    entry = table[name]
    for path, want in ((entry.path, entry.sha256), (entry.sidecar, entry.sidecar_sha256)):
        if not path.is_file():
            raise DataError(f"shipped policy file {path} is missing: reinstall vmorals, or rebuild it with "
                            f"`{entry.command}` (from the repository root) and copy policies/{path.name} there")
        if file_hash(path) != want:
            raise DataError(f"shipped policy file {path} is altered (sha256 differs from shipped.toml): reinstall "
                            f"vmorals, or rebuild it with `{entry.command}` and update shipped.toml")
    return entry.path


def describe() -> list[dict[str, Any]]:
    """One row per shipped policy, for `vmorals controllers`."""
    return [{"name": PREFIX + p.name, "env": p.env, "success": p.success_rate, "command": p.command}
            for p in shipped().values()]
