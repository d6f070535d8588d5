"""Config dataclass fields that carry their own CLI help: each option is typed once, in the stage's config.

    @dataclass
    class GraphConfig:
        subdiv: int = option(6, "K: 2^K cells per axis.", "--subdiv", "-k")

The field's default is the CLI default and ``help`` its help text (and its documentation: the one line per field);
``flags`` are the option names (default ``--field-name``; ``"--x/--no-x"`` for a bool switch). ``cli.options``
builds a Typer command from these fields. ``parse`` turns the text typed on the command line into the field's value
(for fields that are not a plain str/int/float/bool, e.g. "R,G,B" into a tuple) and ``typed`` what the command line
reads before ``parse`` (``str`` unless given: ``Path``, or ``List[str]`` for a repeatable option, whose texts
``parse`` gets as one list); ``metavar`` names the value in the help; ``argument=True`` makes the field a required
positional argument; ``cli=False`` keeps a field off the command line (preset-only). No Typer import here: the
library stays light.
"""

from __future__ import annotations

from dataclasses import MISSING, field
from typing import Any, Callable

__all__ = ["option", "help_of", "parse_value"]


def option(
    default: Any = MISSING,
    help: str = "",
    *flags: str,
    default_factory: Callable[[], Any] | Any = MISSING,
    show_default: bool | str = True,
    parse: Callable[[Any], Any] | None = None,
    typed: Any = None,
    metavar: str | None = None,
    argument: bool = False,
    cli: bool = True,
) -> Any:
    """A dataclass field with its CLI help, option names and (optionally) a parser of the typed text."""
    meta = {"help": help, "flags": flags, "show_default": show_default, "parse": parse, "typed": typed,
            "metavar": metavar, "argument": argument, "cli": cli}
    if default_factory is not MISSING:
        return field(default_factory=default_factory, metadata=meta)
    return field(default=default, metadata=meta)


def help_of(cls: type, name: str) -> str:
    """The help line of a config field (its documentation)."""
    from dataclasses import fields

    return next(f.metadata.get("help", "") for f in fields(cls) if f.name == name)


def parse_value(text: str) -> Any:
    """A value typed as ``KEY=VALUE`` (``--set``, ``--controller-option``): read as TOML (``0.5``, ``[1, 0.8]``,
    ``false``, ``"x"``), else kept as the stripped string."""
    import tomllib

    try:
        return tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()
