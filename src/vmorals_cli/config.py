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
positional argument; ``cli=False`` keeps a field off the command line (a preset or ``vmorals run --set`` sets
it). No Typer import here: the library stays light.
"""

from __future__ import annotations

from dataclasses import MISSING, field
from typing import Any, Callable

__all__ = ["option", "help_of", "parse_value", "flag_of", "check_finite", "check_range"]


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


def inline_table(text: str, flag: str, form: str) -> dict[str, Any]:
    """A TOML inline table written as an option's value (``{a = 1, b = "x"}``) as a dict; text that is not one
    raises a one-line ValueError naming ``flag`` and the ``form`` it takes."""
    import tomllib

    try:
        return tomllib.loads(f"t = {text}")["t"]
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{flag} {text!r} is not a TOML table ({exc}): {form}".splitlines()[0]) from exc


def parse_value(text: str) -> Any:
    """A value typed as ``KEY=VALUE`` (``--set``, ``--controller-option``): read as TOML (``0.5``, ``[1, 0.8]``,
    ``false``, ``"x"``), else kept as the stripped string."""
    import tomllib

    try:
        return tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()


def flag_of(cfg: Any, name: str) -> str:
    """The option name of a config field as the user types it (``--latent-dim``; ``-n`` for collect's n); the field
    name itself for a field with no flag (``cli=False``: set in a preset or with ``vmorals run --set``)."""
    from dataclasses import fields

    for f in fields(cfg):
        if f.name == name:
            if not f.metadata.get("cli", True):
                return name
            flags = [fl.split("/")[0] for fl in f.metadata.get("flags", ()) if fl.startswith("-")]
            return (flags or ["--" + name.replace("_", "-")])[0]
    return "--" + name.replace("_", "-")


def check_finite(cfg: Any) -> None:
    """A one-line UsageError for a float field of ``cfg`` that is NaN or infinite, or holds one in a table or list
    (``--controller-option cutoff=nan``; each config's ``check()`` calls it first: ``--delta nan`` is refused, never
    stored, and no record can end up holding one)."""
    import math
    from dataclasses import fields

    from .errors import UsageError

    def bad(value: Any, where: str = "") -> tuple[str, float] | None:  # (where inside, the number) of a bad one
        if isinstance(value, float) and not math.isfinite(value):
            return where, value
        items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, (list, tuple)) else ()
        for key, item in items:
            found = bad(item, f"{where}.{key}" if isinstance(value, dict) else f"{where}[{key}]")
            if found is not None:
                return found
        return None

    for f in fields(cfg):
        found = bad(getattr(cfg, f.name))
        if found is not None:
            where = f" {found[0].lstrip('.')}" if found[0] else ""
            raise UsageError(f"{flag_of(cfg, f.name)}{where} must be a finite number, got {found[1]}")


def check_range(cfg: Any, name: str, low: float | None = None, high: float | None = None, why: str = "") -> None:
    """A one-line UsageError when field ``name`` of ``cfg`` is outside [low, high] (None = unbounded), naming the
    option and the allowed range (and ``why`` the bound is there, when given)."""
    from .errors import UsageError

    value = getattr(cfg, name)
    if value is None or (low is None or value >= low) and (high is None or value <= high):
        return
    def num(x: float) -> str:
        if not float(x).is_integer():
            return f"{x:g}"
        return f"{int(x):,}" if abs(x) >= 10_000 else str(int(x))

    side = f"at least {num(low)}" if low is not None and value < low else f"at most {num(high)}"
    notes = [f"allowed: {num(low)} to {num(high)}"] if low is not None and high is not None else []
    notes += [why] if why else []
    raise UsageError(f"{flag_of(cfg, name)} must be {side}, got {value}" + (f" ({'; '.join(notes)})" if notes else ""))
