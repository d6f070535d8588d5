"""Environments and controllers by name: entry points (groups ``vmorals.envs``, ``vmorals.controllers``) or a
``package.module:attr`` spec. The built-ins are registered through the same entry points (pyproject.toml).

A ``module:attr`` spec is imported only when the user names it (on the command line or in a preset): a name read
back from a project file (the manifest's ``params.env``, a checkpoint's encoder) goes through
:func:`load_recorded`, which matches it against the registered entry points and never imports a spec.

Controller names may be qualified by environment: an entry point named ``pendulum.lqr`` is the controller ``lqr``
for env ``pendulum``; an unqualified name (``mypolicy``) is offered for every env.

A controller factory is called as ``factory(env, **options)``; :func:`option_names` says which options it takes.

Environments by id, ``gym:<gymnasium id>`` and ``dmc:<domain>-<task>`` (:data:`ENV_ID_PREFIXES`), are no module:attr
specs: ``load(ENV_GROUP, ...)`` hands them to ``envs.ids.env_class``, which looks them up in gymnasium's registry /
dm_control's suite (never importing a module the id names), so a recorded id may be loaded back too.
"""

from __future__ import annotations

import difflib
import importlib
import inspect
from pathlib import Path
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from .errors import PluginError

__all__ = ["ENV_GROUP", "CONTROLLER_GROUP", "ENCODER_GROUP", "Entry", "entries", "load", "load_spec", "load_recorded",
           "check_recorded_name", "controller_names", "option_names", "ENV_ID_PREFIXES", "is_env_id"]

ENV_GROUP = "vmorals.envs"
CONTROLLER_GROUP = "vmorals.controllers"
#: Encoder/decoder pairs of plugins: name -> "module:attr", attr a tuple (encoder class, decoder class). The
#: built-in pairs are in model.ENCODERS. Only registered names are loaded: a name read from a checkpoint never
#: imports a module:attr spec.
ENCODER_GROUP = "vmorals.encoders"
#: Env names that are ids of another registry (envs.ids), not module:attr specs.
ENV_ID_PREFIXES = ("gym:", "dmc:")


def is_env_id(name: Any) -> bool:
    """``gym:<id>`` or ``dmc:<domain>-<task>``: an environment by id (envs.ids)."""
    return isinstance(name, str) and name.startswith(ENV_ID_PREFIXES)


@dataclass(frozen=True)
class Entry:
    name: str
    value: str  # "module:attr"
    dist: str  # the distribution that registered it ("vmorals-cli" for the built-ins)


def entries(group: str) -> dict[str, Entry]:
    """All registered entry points of a group, by name."""
    out: dict[str, Entry] = {}
    for ep in metadata.entry_points(group=group):
        dist = ep.dist.name if getattr(ep, "dist", None) is not None else "?"
        out[ep.name] = Entry(ep.name, ep.value, dist)
    return out


def load_spec(spec: str, what: str) -> Any:
    """Import ``package.module:attr`` (attr may be dotted); a failure raises a one-line PluginError."""
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise PluginError(f"{what} spec {spec!r} must look like package.module:attr")
    try:
        obj: Any = importlib.import_module(module_name)
    except Exception as exc:
        raise PluginError(f"{what} {spec!r} failed to import: {type(exc).__name__}: {exc}".splitlines()[0]) from exc
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError as exc:
            raise PluginError(f"{what} {spec!r}: module {module_name!r} has no attribute {attr!r}") from exc
    return obj


def spec_source(spec: str | None) -> Path | None:
    """The source file of the module a user's ``package.module:attr`` spec names (imported: the user named it), or
    None (not such a spec, a built-in rule or name, a module without a file, or one that does not import: loading
    it says why)."""
    if not spec or ":" not in spec or spec.startswith(("sb3:", "gym:", "dmc:", "upright:")):
        return None
    module_name = spec.partition(":")[0]
    try:
        origin = getattr(importlib.import_module(module_name), "__file__", None)
    except Exception:
        return None
    return Path(origin) if origin and Path(origin).is_file() else None


def controller_names(env: str | None = None) -> dict[str, Entry]:
    """Controllers usable with ``env`` (all when env is None), by the name a user types."""
    out: dict[str, Entry] = {}
    for name, entry in entries(CONTROLLER_GROUP).items():
        scope, dot, short = name.rpartition(".")
        if not dot:
            out.setdefault(name, entry)
        elif env is None:
            out[name] = entry
        elif scope == env:
            out[short] = entry
    return out


def _unknown(what: str, name: str, known: list[str], scope: str = "") -> PluginError:
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.5)
    hint = f" Did you mean {close[0]!r}?" if close else ""
    listed = ", ".join(sorted(known)) or "none"
    return PluginError(f"unknown {what} {name!r}{scope} (available: {listed}).{hint}")


def _what(group: str) -> str:
    return {ENV_GROUP: "environment", CONTROLLER_GROUP: "controller", ENCODER_GROUP: "encoder"}.get(group, group)


def load(group: str, name: str, env: str | None = None) -> Any:
    """The object registered as ``name`` in ``group`` (or named by a module:attr spec: only for a name the user
    typed; a name read from a file goes through :func:`load_recorded`)."""
    what = _what(group)
    if group == ENV_GROUP and is_env_id(name):
        from .envs.ids import env_class

        return env_class(name)
    if ":" in name:
        return load_spec(name, what)
    table = controller_names(env) if group == CONTROLLER_GROUP else entries(group)
    if name not in table:
        scope = f" for env {env!r}" if env and group == CONTROLLER_GROUP else ""
        raise _unknown(what, name, list(table), scope)
    return load_spec(table[name].value, what)


def check_recorded_name(name: Any, what: str, source: str) -> str:
    """``name`` as read from a project file (``source``, e.g. the manifest path): a plain registered-style name, or a
    one-line PluginError. A ``module:attr`` spec is refused: data files never name code to import."""
    if not isinstance(name, str) or not name:
        raise PluginError(f"the {what} name {name!r} recorded in {source} is not a name: restore the file or re-run "
                          "the stage that wrote it")
    if what == "environment" and is_env_id(name):  # an id, looked up in gymnasium's / dm_control's registry
        return name
    if ":" in name:
        raise PluginError(
            f"the {what} {name!r} recorded in {source} is a module:attr spec: vmorals does not import code named in "
            f"a project file; register it as an entry point (group vmorals.*) or name it on the command line"
        )
    return name


def load_recorded(group: str, name: Any, source: str, env: str | None = None) -> Any:
    """The object registered as ``name`` in ``group``, for a name read back from a project file (``source``): only
    registered entry points are looked up; a module:attr spec is never imported (one-line PluginError)."""
    return load(group, check_recorded_name(name, _what(group), source), env)


def _keywords(fn: Any, positional: int) -> tuple[list[str], bool]:
    """(names that can be passed by keyword after the first ``positional`` arguments, whether **kwargs is there)."""
    names: list[str] = []
    more = False
    for p in inspect.signature(fn).parameters.values():
        if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and positional > 0:
            positional -= 1
        elif p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY):
            names.append(p.name)
        elif p.kind is p.VAR_KEYWORD:
            more = True
    return names, more


def option_names(factory: Any) -> tuple[list[str], bool]:
    """The keyword options ``factory(env, **options)`` accepts, and whether it accepts others too (``**kwargs`` that
    go nowhere known). A class whose ``__init__`` passes ``**kwargs`` on to its base gets the base's options too."""
    try:
        if not isinstance(factory, type):
            return _keywords(factory, 1)
        names: list[str] = []
        for klass in factory.__mro__:
            init = klass.__dict__.get("__init__")
            if init is None:
                continue
            if klass is object:
                return names, False
            found, more = _keywords(init, 2)  # self, env
            names += [n for n in found if n not in names]
            if not more:
                return names, False
        return names, False
    except (TypeError, ValueError):  # no signature to read (a builtin): the factory decides
        return [], True
