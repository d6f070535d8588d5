"""The small family of errors the CLI turns into one line and a non-zero exit (no traceback)."""

from __future__ import annotations

__all__ = [
    "VmoralsError",
    "UsageError",
    "MissingStageError",
    "ManifestError",
    "DataError",
    "PluginError",
    "ResourceError",
    "TrainingError",
    "LockedError",
]


class VmoralsError(Exception):
    """Base class: the message is one line that says what is wrong and what to do."""

    exit_code = 1


class UsageError(VmoralsError):
    """A bad option value or combination of options."""

    exit_code = 2


class MissingStageError(VmoralsError):
    """A stage's inputs do not exist yet; the message names the stage to run first."""

    def __init__(self, needed: str, command: str, project: object | None = None, detail: str = ""):
        where = f" in {project}" if project is not None else ""
        extra = f" ({detail})" if detail else ""
        super().__init__(f"no {needed}{where}{extra}: run `{command}` first")
        self.needed = needed
        self.command = command


class ManifestError(VmoralsError):
    """The project manifest is unreadable or was edited into something invalid."""


class DataError(VmoralsError):
    """A data file (trajectory, mask, latent, label file, frame) is corrupt, truncated or inconsistent."""


class PluginError(VmoralsError):
    """An environment or controller (built-in or plugin) cannot be found, imported or used."""


class ResourceError(VmoralsError):
    """A computation would not fit (memory, disk) or a directory is not writable."""


class TrainingError(VmoralsError):
    """Training cannot go on (NaN losses, a single class, an unreadable checkpoint)."""


class LockedError(VmoralsError):
    """Another vmorals process is writing the project (it holds the project lock, lock.py)."""
