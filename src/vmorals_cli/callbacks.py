"""What a stage tells its caller while it runs: notes, progress, and the training hooks.

Every stage is ``run(project, cfg, callbacks=None)``. ``None`` means :class:`Callbacks` — silent, as a library call
should be. The CLI passes :class:`RichCallbacks` (notes and progress bars on stderr). A test or a benchmark subclasses
:class:`Callbacks` and overrides what it needs (``on_batch``, ``on_epoch_end``; like stable-baselines3's callbacks,
``on_epoch_end`` returning False stops training after that epoch's checkpoint).

No module below the CLI imports ``vmorals_cli.cli``: this module is the only way a stage reaches the terminal.
"""

from __future__ import annotations

import contextlib
from typing import Any, Iterator

import numpy as np

__all__ = ["Callbacks", "RichCallbacks", "Task", "of"]


class Task:
    """One progress task: ``advance(n, **fields)``; the silent one does nothing."""

    def advance(self, n: int = 1, **fields: Any) -> None:
        pass


class Callbacks:
    """The silent default. Subclass and override what you need."""

    verbose: bool = False

    def note(self, message: str) -> None:
        """A one-line note for the user (resume counts, skipped candidates, what --force removed)."""

    def detail(self, message: str) -> None:
        """A line shown only with ``--verbose`` (per-candidate lines of ``graph --select``, for instance)."""

    @contextlib.contextmanager
    def task(self, description: str, total: int, **fields: Any) -> Iterator[Task]:
        """A progress task over ``total`` steps (a context manager yielding a :class:`Task`)."""
        yield Task()

    # -------------------------------------------------------------- training hooks
    def on_batch(self, epoch: int, traj_ids: np.ndarray) -> None:
        """Train: sees the trajectory index of every pair of every training batch."""

    def on_epoch_end(self, epoch: int, row: dict[str, Any]) -> bool | None:
        """Train: after the epoch's checkpoint; return False to stop training there."""
        return None


def of(callbacks: Callbacks | None) -> Callbacks:
    """``callbacks`` or the silent default."""
    return callbacks if callbacks is not None else Callbacks()


class _RichTask(Task):
    def __init__(self, progress: Any, task_id: Any):
        self._progress, self._id = progress, task_id

    def advance(self, n: int = 1, **fields: Any) -> None:
        self._progress.update(self._id, advance=n, **fields)


class RichCallbacks(Callbacks):
    """Notes and rich progress bars on a console (the CLI's stderr console); ``progress=False`` (``--no-progress``)
    keeps the notes and drops the bars."""

    def __init__(self, console: Any, verbose: bool = False, progress: bool = True):
        self.console = console
        self.verbose = verbose
        self.progress = progress

    def note(self, message: str) -> None:
        self.console.print(message, highlight=False, markup=False, soft_wrap=True)

    def detail(self, message: str) -> None:
        if self.verbose:
            self.note(message)

    @contextlib.contextmanager
    def task(self, description: str, total: int, **fields: Any) -> Iterator[Task]:
        if not self.progress:
            yield Task()
            return
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
        from rich.table import Column

        # the bar (40 wide at most) takes the width the text leaves, so a line with a short status (train's) stays
        # whole in 80 columns; a status still too long is cut at its end; user text is never read as markup
        columns = [TextColumn("{task.description}", style="bold", markup=False),
                   BarColumn(bar_width=None, table_column=Column(max_width=40)), MofNCompleteColumn(),
                   TimeElapsedColumn()]
        if "status" in fields:
            columns.append(TextColumn("{task.fields[status]}", markup=False,
                                      table_column=Column(no_wrap=True, overflow="ellipsis")))
        with Progress(*columns, console=self.console, transient=False) as progress:
            yield _RichTask(progress, progress.add_task(description, total=total, **fields))
