"""What every command shares: the context object, the consoles, and the error handler."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, Callable, TypeVar

import typer
from rich.console import Console

from ..errors import VmoralsError
from ..project import Project

__all__ = ["AppState", "console", "err_console", "command_errors", "project_of", "lock_project", "callbacks_of",
           "fail"]

#: Tables and results go to stdout; progress, notes and errors to stderr (so `export-dot > mg.dot` stays clean).
#: No markup and no emoji codes: text is printed as it is (a user's "[x]" or ":a:" stays), styles are given as
#: rich Text objects.
console = Console(markup=False, emoji=False)
err_console = Console(stderr=True, markup=False, emoji=False)

F = TypeVar("F", bound=Callable[..., Any])


@dataclass
class AppState:
    project: Project
    verbose: bool = False


def project_of(ctx: typer.Context) -> Project:
    obj = ctx.find_root().obj
    if isinstance(obj, AppState):
        return obj.project
    return Project(".")


def lock_project(ctx: typer.Context) -> Project:
    """The project of a command that writes it, locked until the command ends (``Project.lock``, released with the
    click context): another vmorals process writing the project is one line. Under torchrun only rank 0 takes it
    (the other ranks write nothing)."""
    from ..distributed import env_rank

    project = project_of(ctx)
    if env_rank() == 0:
        names, up = [], ctx
        while up.parent is not None:  # "vmorals policy train": the command's path below the app
            names.insert(0, up.info_name or "")
            up = up.parent
        ctx.with_resource(project.lock(" ".join(["vmorals", *names])))
    return project


def callbacks_of(ctx: typer.Context | None = None, progress: bool = True):
    """The stages' callbacks for a command: notes and progress bars on stderr (details too with --verbose;
    ``progress=False``, i.e. ``--no-progress``, drops the bars and keeps the notes)."""
    from ..callbacks import RichCallbacks

    obj = ctx.find_root().obj if ctx is not None else None
    return RichCallbacks(err_console, verbose=bool(getattr(obj, "verbose", False)), progress=progress)


def fail(message: str, code: int = 1) -> None:
    """Print one error line to stderr and exit with ``code`` (the message is text, not markup: "[train]" stays)."""
    from rich.text import Text

    err_console.print(Text.assemble(("error:", "bold red"), " ", message), highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def command_errors(func: F) -> F:
    """Turn VmoralsError into one line on stderr and a non-zero exit; Ctrl-C into a note and exit 130."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        import warnings

        caught: list[warnings.WarningMessage] = []
        try:
            # a library's warnings are held back until the command ends: shown after a success, dropped before an
            # error line (which says what is wrong; with --verbose its cause follows)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("default")
                result = func(*args, **kwargs)
            for w in caught:
                warnings.showwarning(w.message, w.category, w.filename, w.lineno)
            return result
        except VmoralsError as exc:
            cause = exc.__cause__
            if cause is not None and _verbose(args, kwargs):  # --verbose: the underlying error, one more line
                err_console.print(f"cause: {type(cause).__name__}: {str(cause).strip()[:300]}", highlight=False,
                                  markup=False, soft_wrap=True)
            fail(str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__, exc.exit_code)
        except KeyboardInterrupt:
            err_console.print("interrupted: what was already finished is kept; run the same command to resume")
            raise typer.Exit(130)
        except MemoryError:
            fail("out of memory: use a smaller size, batch or --subdiv")
        except OSError as exc:  # a file of an odd kind where vmorals reads or writes: a folder, no permission, ...
            where = " -> ".join(str(f) for f in (exc.filename, exc.filename2) if f is not None) or "a file"
            fail(f"cannot use {where}: {exc.strerror or type(exc).__name__} (vmorals reads or writes it there: move "
                 "it away or fix its permissions, then run the command again)")

    return wrapper  # type: ignore[return-value]


def _verbose(args: tuple, kwargs: dict) -> bool:
    for v in (*args, *kwargs.values()):
        if hasattr(v, "find_root"):  # the click context Typer passes
            return bool(getattr(v.find_root().obj, "verbose", False))
    return False


def print_kv_table(title: str, rows: list[tuple[str, Any]]) -> None:
    """A two-column rich table of headline figures."""
    from rich.table import Table

    table = Table(title=title, show_header=False, title_justify="left")
    table.add_column(style="bold")
    table.add_column()
    for k, v in rows:
        table.add_row(str(k), _fmt(v))
    console.print(table)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)
