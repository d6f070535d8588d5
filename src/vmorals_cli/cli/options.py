"""Typer commands built from a stage's config dataclass (vmorals_cli.config.option fields): every option's
default and help are typed once, in the config."""

from __future__ import annotations

import dataclasses
import inspect
import typing
from typing import Any, Callable, Optional

import typer

from .common import command_errors, lock_project

__all__ = ["config_command", "extra_option"]


def _default(f: dataclasses.Field) -> Any:
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]


def _parameter(f: dataclasses.Field, hint: Any) -> inspect.Parameter:
    from rich.markup import escape

    meta = f.metadata
    text = escape(meta.get("help", ""))  # plain text: rich would drop "[ray]" of "pip install 'vmorals-cli[ray]'"
    default = _default(f)
    if meta.get("parse") is not None:  # typed as text (or as ``typed``), parsed into the field's value
        hint, default = Optional[meta.get("typed") or str], None
    if meta.get("argument"):  # a required positional argument
        opt = typer.Argument(..., help=text, metavar=meta.get("metavar"))
    else:
        flags = tuple(meta.get("flags") or ()) or ("--" + f.name.replace("_", "-"),)
        opt = typer.Option(default, *flags, help=text, show_default=meta.get("show_default", True),
                           metavar=meta.get("metavar"))
    return inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=opt, annotation=hint)


def config_command(cls: type, *, extra: tuple[inspect.Parameter, ...] = (), lock: bool = True
                   ) -> Callable[[Callable], Callable]:
    """Decorate ``body(ctx, cfg, **extra_values)``: the command takes one option per CLI field of ``cls`` (plus the
    ``extra`` parameters), builds ``cfg = cls(...)`` and calls ``body`` with the project locked (a command that
    writes it: ``lock_project``; ``lock=False`` for one that only reads it); errors are handled by
    ``command_errors``."""
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if f.metadata.get("cli", True) and f.init]
    params = [inspect.Parameter("ctx", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=typer.Context)]
    params += [_parameter(f, hints[f.name]) for f in fields]
    params += list(extra)
    extra_names = {p.name for p in extra}

    def decorate(body: Callable) -> Callable:
        def command(ctx: typer.Context, **values: Any) -> Any:
            extras = {k: values.pop(k) for k in list(values) if k in extra_names}
            for f in fields:
                parse = f.metadata.get("parse")
                if parse is not None:
                    values[f.name] = _default(f) if values[f.name] is None else parse(values[f.name])
            cfg = cls(**values)
            if lock:
                lock_project(ctx)
            return body(ctx, cfg, **extras)

        command.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
        command.__name__ = body.__name__
        command.__doc__ = body.__doc__
        return command_errors(command)

    return decorate


def extra_option(name: str, default: Any, *flags: str, help: str, annotation: Any = None, **kw: Any) -> inspect.Parameter:
    """A command-line option that is not a config field (e.g. --progress/--no-progress)."""
    ann = annotation if annotation is not None else type(default)
    return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=ann,
                             default=typer.Option(default, *flags, help=help, **kw))
