"""`vmorals run`: every stage in order, from a preset (data files in presets/*.toml) plus overrides.

A preset is a TOML table per stage whose keys are the fields of that stage's config dataclass. A stage whose
manifest record is fresh and was made with the same parameters is not redone, so an interrupted `run` resumes at
the first unfinished stage (and collect / train resume inside themselves).
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Callable

from . import stages as stage_table
from .callbacks import Callbacks
from .config import parse_value
from .errors import TrainingError, UsageError, VmoralsError
from .fileio import kill_point
from .project import Project

__all__ = ["available_presets", "load_preset", "resolve_preset", "plan", "run_pipeline", "apply_override",
           "StagePlan", "DONE"]

#: The skip reason of a stage whose record was made with the planned parameters.
DONE = "done with these parameters"

#: What `--observations` may be: images (V-MORALS) or true states (MORALS).
OBSERVATIONS = ("image", "state")


def available_presets() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("vmorals_cli.presets").iterdir() if p.name.endswith(".toml"))


def load_preset(name: str) -> dict[str, Any]:
    """The preset's tables (a copy): a built-in preset by name, or a TOML file of the same form (a name ending in
    ``.toml``, read from the current folder); an unknown name gets the list of presets."""
    if name.endswith(".toml"):
        path = Path(name)
        if not path.is_file():
            raise UsageError(f"preset file {name} not found (a preset is a built-in name, "
                             f"{', '.join(available_presets())}, or the path of a TOML file of the same form)")
        try:
            return check_preset(tomllib.loads(path.read_text(encoding="utf-8")), f"preset file {name}")
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise UsageError(f"preset file {name} is not valid TOML: {exc}".splitlines()[0]) from exc
        except RecursionError:
            raise UsageError(f"preset file {name} nests its arrays or tables too deeply: a preset is one table "
                             "per stage") from None
        except OSError as exc:
            raise UsageError(f"preset file {name} cannot be read: {exc.strerror}") from exc
    names = available_presets()
    if name not in names:
        import difflib

        close = difflib.get_close_matches(name, names, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise UsageError(f"unknown preset {name!r} (available: {', '.join(names)}).{hint}")
    text = resources.files("vmorals_cli.presets").joinpath(f"{name}.toml").read_text(encoding="utf-8")
    return check_preset(tomllib.loads(text), f"preset {name}")


#: Top-level keys of a preset besides the stages' tables (and their [<stage>_d<d>] variants, [train_state]).
PRESET_KEYS = {"description": str}


def check_preset(preset: dict[str, Any], where: str) -> dict[str, Any]:
    """The whole preset checked before anything uses it (-> the preset): every top-level key known (a stage's
    table, ``[<stage>_d<d>]`` for d = 1..16, ``[train_state]``, ``description``; a misspelt one gets the closest
    name), every table a table, and every key of each table a field of that stage's config with a value of its
    type. A one-line UsageError names the first problem. The values' ranges are checked with the whole stage
    config by :func:`plan`."""
    import difflib
    import re

    stages = [st.name for st in stage_table.STAGES]
    known = [*stages, "train_state", *PRESET_KEYS]
    for key, value in preset.items():
        if key in PRESET_KEYS:
            if not isinstance(value, PRESET_KEYS[key]):
                raise UsageError(f"{where}: {key} must be a string, got {_short(value)}")
            continue
        m = re.fullmatch(r"([a-z_]+?)_d(\d{1,2})", key)
        stage = "train" if key == "train_state" else m.group(1) if m else key
        if stage not in stages or (m and not 1 <= int(m.group(2)) <= 16):
            close = difflib.get_close_matches(key, known, n=1)
            hint = f" (did you mean [{close[0]}]?)" if close else ""
            raise UsageError(f"{where} has an unknown table [{key}]{hint}: its tables are the stages' ({', '.join(stages)}), "
                             "[<stage>_d<d>] for latent dimension d, [train_state] and description")
        if not isinstance(value, dict):
            raise UsageError(f"{where}: [{key}] must be a table of {stage}'s settings, got {_short(value)}")
        check_types(stage, value, key)
    return preset


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def resolve_preset(
    name: str,
    *,
    latent_dim: int | None = None,
    seed: int | None = None,
    observations: str = "image",
    model: str | None = None,
    overrides: list[str] = (),
) -> tuple[dict[str, Any], list[str], str]:
    """(the preset's tables with the options applied, the stages to run, the model name) for `vmorals run`.

    The preset rules: ``--seed`` sets collect's and train's seed; ``--observations state`` applies the preset's
    ``[train_state]`` table, drops the image-only stages (mask) and names the model "morals"; a ``[<stage>_d<d>]``
    table (d = the latent dimension, after ``--latent-dim`` and ``--set train.latent_dim``) updates ``[<stage>]``
    (``[graph_d2]``: a finer grid per axis where d is smaller; ``[train_d2]``); ``--set`` comes last."""
    if observations not in OBSERVATIONS:
        raise UsageError(f"--observations must be image or state, not {observations!r}")
    table = load_preset(name)
    if latent_dim is not None:
        table.setdefault("train", {})["latent_dim"] = latent_dim
    if seed is not None:
        for stage in ("collect", "train"):
            table.setdefault(stage, {})["seed"] = seed
    if observations == "state":
        table.setdefault("train", {}).update(table.get("train_state", {}))
        table["train"]["observations"] = "state"
    for assignment in overrides:
        apply_override(table, assignment)
    dim = table.get("train", {}).get("latent_dim", stage_table.get("train").config_class().latent_dim)
    set_by_hand = {a.partition("=")[0].strip() for a in overrides}
    for stage in (st.name for st in stage_table.STAGES):
        for key, value in table.get(f"{stage}_d{dim}", {}).items():
            if f"{stage}.{key}" not in set_by_hand:
                table.setdefault(stage, {})[key] = value
    if model is None:  # the train stage's own default for these observations
        model = stage_table.get("train").config_class()(observations=observations).resolved().model
    return table, [st.name for st in stage_table.pipeline(observations)], model


def apply_override(preset: dict[str, Any], assignment: str) -> None:
    """Apply ``stage.field=value`` (value parsed as TOML, else kept as a string). The stage must be one of the
    pipeline's and the field one of its config's (one-line UsageError naming the valid ones); the value's type is
    checked with the whole table by :func:`plan`."""
    key, eq, raw = assignment.partition("=")
    stage, dot, fld = key.strip().partition(".")
    stage, fld = stage.strip(), fld.strip()
    if not eq or not dot or not stage or not fld:
        raise UsageError(f"override {assignment!r} must look like stage.field=value (e.g. train.epochs=5)")
    names = [st.name for st in stage_table.STAGES]
    if stage not in names:
        raise UsageError(f"--set {assignment}: there is no stage {stage!r} (stages: {', '.join(names)})")
    fields = _field_names(stage_table.get(stage).config_class())
    if fld not in fields:
        raise UsageError(f"--set {assignment}: preset table [{stage}] has unknown key(s) {fld}; "
                         f"valid: {', '.join(sorted(fields))}")
    cls = stage_table.get(stage).config_class()
    # TOML has no null: `none` unsets a field that may be unset (the preset's δ = 0 back to the Lipschitz rule)
    unset = raw.strip().lower() == "none" and _optional(cls, fld)
    preset.setdefault(stage, {})[fld] = None if unset else parse_value(raw)


def _optional(cls: type, name: str) -> bool:
    """Whether the config field ``name`` may be None."""
    import typing

    return type(None) in typing.get_args(typing.get_type_hints(cls).get(name))


def _field_names(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def _kind(hint: Any) -> str:
    """What a config field takes, in words (for the messages)."""
    import types
    import typing

    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        return " or ".join(_kind(a) for a in args) + " (or none)" * (len(args) < len(typing.get_args(hint)))
    origin = typing.get_origin(hint) or hint
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false",
            tuple: f"a list of {len(args)} integers", dict: "a table {key = value}"}.get(origin, str(hint))


def _typed(value: Any, hint: Any, parse: Callable[[Any], Any] | None) -> tuple[bool, Any]:
    """(whether ``value`` fits the field's type ``hint``, the value as the config takes it)."""
    import types
    import typing

    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        if value is None and type(None) in typing.get_args(hint):
            return True, None
        for arg in typing.get_args(hint):
            if arg is not type(None):
                ok, out = _typed(value, arg, parse)
                if ok:
                    return True, out
        return False, value
    origin = typing.get_origin(hint) or hint
    if origin is bool:
        return isinstance(value, bool), value
    if origin is int:
        return isinstance(value, int) and not isinstance(value, bool), value
    if origin is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        return ok, float(value) if ok else value
    if origin is str:
        return isinstance(value, str), value
    if origin is tuple:
        if isinstance(value, str) and parse is not None:  # "1,2,3" as typed on the command line
            try:
                value = parse(value)
            except (UsageError, ValueError):
                return False, value
        args = typing.get_args(hint)
        ok = (isinstance(value, (list, tuple)) and len(value) == len(args)
              and all(isinstance(v, int) and not isinstance(v, bool) for v in value))
        return ok, tuple(value) if ok else value
    if origin is dict:
        return isinstance(value, dict), value
    return True, value


def check_types(stage: str, table: dict[str, Any], name: str = "") -> dict[str, Any]:
    """The values of a preset table ``[name]`` (default: the stage's own) as ``stage``'s config takes them: unknown
    keys and values of the wrong type are one-line UsageErrors naming the table."""
    import typing

    name = name or stage
    cls = stage_table.get(stage).config_class()
    names = _field_names(cls)
    unknown = sorted(set(table) - names)
    if unknown:
        raise UsageError(
            f"preset table [{name}] has unknown key(s) {', '.join(unknown)}; valid: {', '.join(sorted(names))}"
        )
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name not in table:
            continue
        ok, values[f.name] = _typed(table[f.name], hints[f.name], f.metadata.get("parse"))
        if not ok:
            example = f.default if f.default not in (None, dataclasses.MISSING) else "VALUE"
            example = example if isinstance(example, str) else json.dumps(example)
            raise UsageError(f"preset table [{name}]: {f.name} must be {_kind(hints[f.name])}, "
                             f"got {_short(table[f.name])} (e.g. --set {stage}.{f.name}={example})")
    return values


def build_config(stage: str, table: dict[str, Any]) -> Any:
    """The config of ``stage`` from a preset table: unknown keys and values of the wrong type are one-line
    UsageErrors naming the table, then the config's own ``check()`` runs (so a bad value stops ``vmorals run``,
    and ``--dry-run``, before any stage has run), and a model name must be one the project can hold."""
    from .project import check_model_name

    cls = stage_table.get(stage).config_class()
    values = check_types(stage, table)
    try:
        cfg = cls(**values)
    except (TypeError, ValueError) as exc:
        raise UsageError(f"preset table [{stage}]: {exc}".splitlines()[0]) from exc
    try:
        cfg.check()
        if isinstance(getattr(cfg, "model", None), str) and cfg.model:
            check_model_name(cfg.model)
    except VmoralsError as exc:
        exc.args = (f"preset table [{stage}]: {exc}",)
        raise
    return cfg


@dataclass
class StagePlan:
    stage: str
    config: Any
    model: str | None = None
    skip_reason: str = ""
    params: dict[str, Any] = field(default_factory=dict)
    #: why a stage that is to run would stop at once ("" = it would not): train needing --fresh
    blocked: str = ""


def plan(project: Project, preset: dict[str, Any], stages: list[str], model: str | None) -> list[StagePlan]:
    """The config of each stage (validated against its dataclass and its ``check()``, every stage before any
    runs) and whether it is already done. The preset's tables of stages left out (mask, for states) are
    validated too."""
    tables: dict[str, dict[str, Any]] = {}
    for st in stage_table.STAGES:
        table = preset.get(st.name, {})
        if not isinstance(table, dict):
            raise UsageError(f"preset entry {st.name!r} must be a table [{st.name}], got {table!r}")
        tables[st.name] = table
        if st.name not in stages and table:
            build_config(st.name, dict(table))
    out: list[StagePlan] = []
    manifest = project.load_manifest()["stages"] if project.manifest_path.exists() else {}
    rerun: set[str] = set()  # manifest key bases of the planned stages that will run
    for stage in stages:
        st = stage_table.get(stage)
        cls = st.config_class()
        table = dict(tables[stage])
        if model is not None and "model" in _field_names(cls) and stage != "collect" and stage != "mask":
            table.setdefault("model", model)
        cfg = build_config(stage, table)
        params = dataclasses.asdict(cfg)
        key = st.manifest_key(getattr(cfg, "model", None))
        rec = manifest.get(key)
        skip = ""
        if (not _reads_a_rerun(st, rerun) and rec is not None
                and _same_params(rec.get("params") or {}, params, cls, st.run_only)
                and project.state_of(key, manifest) == "done"):
            skip = DONE
        elif stage == "collect" and rec is not None:
            skip = _kept_data(rec, cfg)
            params = dict(rec.get("params") or {}) if skip else params  # --dry-run shows what the data were made by
        if not skip:
            rerun.add(st.key)
        blocked = _needs_fresh(rec, cfg) if stage == "train" and not skip and rec is not None else ""
        out.append(StagePlan(stage, cfg, getattr(cfg, "model", None), skip, params, blocked))
    return out


def _needs_fresh(rec: dict[str, Any], cfg: Any) -> str:
    """The one line `vmorals train` would stop with when this config changes the architecture of the model its
    record describes without ``fresh`` ("" when it would not): `run` says it before any stage runs."""
    from .train import ARCH_FIELDS

    if cfg.fresh or getattr(cfg, "resplit", False):
        return ""
    old, new = rec.get("params") or {}, dataclasses.asdict(cfg.resolved())
    changed = [f for f in ARCH_FIELDS if f in old and old[f] != new.get(f)]
    if not changed:
        return ""
    desc = ", ".join(f"{f} {old[f]} -> {new.get(f)}" for f in changed)
    return (f"model '{cfg.model}' was trained with other settings ({desc}): pass --fresh to retrain it, or choose a "
            "new --model name")


def _kept_data(rec: dict[str, Any], cfg: Any) -> str:
    """Why `vmorals run` keeps the project's data instead of the preset's collect ("" = collect runs): data the
    user brought (`vmorals import`) or collected with other dataset settings are never redone or refused by a
    preset; the preset's collect runs only on a dataset of its own settings (it resumes or extends it) or with
    ``--set collect.force=true`` (it replaces the data)."""
    from .collect import _describe, _identity

    if cfg.force:
        return ""
    made = rec.get("params") or {}
    if rec.get("command") == "collect":
        try:
            planned = _identity(dataclasses.asdict(cfg.resolved()))
        except VmoralsError:
            planned = None
        if _identity(made) == planned:
            return ""
        by = f"`vmorals collect` ({_describe(_identity(made))}, n={made.get('n', '?')})"
    else:
        source = made.get("source")
        by = f"`vmorals {rec.get('command', 'import')}`" + (f" of {source}" if source else "")
    return (f"the project's data were made by {by}, not by this preset: kept; the preset's later stages run on them "
            "(--set collect.force=true replaces them with the preset's)")


def _reads_a_rerun(st: stage_table.Stage, rerun: set[str]) -> bool:
    """Whether a stage reads (directly or through its inputs' inputs) what a stage planned to run will rewrite."""
    seen, todo = set(), list(st.needs)
    while todo:
        key = todo.pop()
        if key in rerun:
            return True
        if key not in seen:
            seen.add(key)
            todo.extend(stage_table.by_key(key).needs)
    return False


def _same_params(recorded: dict[str, Any], params: dict[str, Any], cls: type,
                 ignore: frozenset[str] = frozenset()) -> bool:
    """Recorded parameters equal the planned ones, ``ignore`` (run-only fields) left out; a field the record lacks
    (added to the config after that run) counts as its default, so a new option does not redo finished stages --
    unless the config's ``record_defaults(recorded)`` says what that run did instead (an option whose default
    changes the result: a refit made before the clip was not clipped, so it is redone)."""
    defaults = _jsonish(dataclasses.asdict(cls()))
    defaults.update(_jsonish(cls.record_defaults(recorded)) if hasattr(cls, "record_defaults") else {})
    filled = _resolved(cls, {**{k: v for k, v in defaults.items() if k not in recorded}, **recorded}, from_file=True)
    planned = _resolved(cls, _jsonish(params))
    return ({k: v for k, v in filled.items() if k not in ignore}
            == {k: v for k, v in planned.items() if k not in ignore})


#: Config fields that name a plugin (resolving a config loads it).
PLUGIN_FIELDS = ("env", "controller", "encoder")


def _resolved(cls: type, params: dict[str, Any], from_file: bool = False) -> dict[str, Any]:
    """The parameters as the stage records them: through ``cls.resolved()`` when the config has one (train fills in
    its model name and encoder), so a left-out default and its filled-in value compare equal. Parameters read from
    the manifest (``from_file``) that name a module:attr plugin are compared as recorded (they were recorded
    resolved): a spec read from a file is never imported."""
    if not hasattr(cls, "resolved"):
        return params
    if from_file and any(isinstance(params.get(k), str) and ":" in params[k] for k in PLUGIN_FIELDS):
        return params
    names = {f.name for f in dataclasses.fields(cls)}
    try:
        cfg = cls(**{k: v for k, v in params.items() if k in names})
        return {**params, **_jsonish(dataclasses.asdict(cfg.resolved()))}
    except (TypeError, ValueError, VmoralsError):
        return params


def _jsonish(obj: Any) -> Any:
    import json

    return json.loads(json.dumps(obj, default=str))


def run_pipeline(
    project: Project,
    steps: list[StagePlan],
    on_stage: Callable[..., None] | None = None,
    callbacks: Callbacks | None = None,
) -> dict[str, dict[str, Any]]:
    """Run the planned stages in order; returns {stage: record} of those that ran."""
    done: dict[str, dict[str, Any]] = {}
    for step in steps:
        if step.skip_reason:
            if on_stage:
                on_stage(step, "skip")
            continue
        if on_stage:
            on_stage(step, "start")
        done[step.stage] = stage_table.get(step.stage).run(project, step.config, callbacks)
        if on_stage:
            on_stage(step, "end", done[step.stage])
        _stop_if_unfinished(step, done[step.stage])
        kill_point("stage")
    return done


def _stop_if_unfinished(step: StagePlan, rec: dict[str, Any]) -> None:
    """A stage that stopped before its planned work was done (train cut short by its time budget) ends the run:
    the later stages would work on an unfinished model. Its record keeps figures["stopped"], and the project's
    state of that stage is 'stopped', so the next `vmorals run` runs it again (train resumes its checkpoint)."""
    stopped = (rec.get("figures") or {}).get("stopped")
    if stopped:
        raise TrainingError(f"{step.stage} stopped before its last epoch: run the same `vmorals run` again to go on")
