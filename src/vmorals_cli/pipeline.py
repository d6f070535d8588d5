"""`vmorals run`: every stage in order, from a preset (data files in presets/*.toml) plus overrides.

A preset is a TOML table per stage whose keys are the fields of that stage's config dataclass. A stage whose
manifest record is fresh and was made with the same parameters is not redone, so an interrupted `run` resumes at
the first unfinished stage (and collect / train resume inside themselves).
"""

from __future__ import annotations

import dataclasses
import importlib
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from typing import Any, Callable

from .errors import UsageError
from .project import Project, stage_key

__all__ = ["STAGES", "available_presets", "load_preset", "plan", "run_pipeline", "apply_override"]

#: (stage, module, config class); the order of the pipeline.
STAGES: list[tuple[str, str, str]] = [
    ("collect", "vmorals_cli.collect", "CollectConfig"),
    ("mask", "vmorals_cli.masking", "MaskConfig"),
    ("train", "vmorals_cli.train", "TrainConfig"),
    ("graph", "vmorals_cli.graph", "GraphConfig"),
    ("roa", "vmorals_cli.roa", "RoaConfig"),
    ("score", "vmorals_cli.score", "ScoreConfig"),
]
MANIFEST_KEY = {"collect": "data"}
#: Fields that change how a stage runs, not what it makes: a finished stage is not redone when only these differ
#: (e.g. `--set train.threads=1` on a project trained with 2 threads).
RUN_ONLY_FIELDS: dict[str, frozenset[str]] = {
    "collect": frozenset({"workers"}),
    "train": frozenset({"threads", "preview"}),
    "graph": frozenset({"batch_size", "device", "max_memory_gb"}),
}


def available_presets() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("vmorals_cli.presets").iterdir() if p.name.endswith(".toml"))


def load_preset(name: str) -> dict[str, Any]:
    """The preset's tables (a copy); an unknown name gets the list of presets."""
    names = available_presets()
    if name not in names:
        import difflib

        close = difflib.get_close_matches(name, names, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise UsageError(f"unknown preset {name!r} (available: {', '.join(names)}).{hint}")
    text = resources.files("vmorals_cli.presets").joinpath(f"{name}.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


def _config_class(stage: str) -> type:
    for st, mod, cls in STAGES:
        if st == stage:
            return getattr(importlib.import_module(mod), cls)
    raise UsageError(f"unknown stage {stage!r} (stages: {', '.join(s for s, _, _ in STAGES)})")


def apply_override(preset: dict[str, Any], assignment: str) -> None:
    """Apply ``stage.field=value`` (value parsed as TOML, else kept as a string)."""
    key, eq, raw = assignment.partition("=")
    stage, dot, fld = key.strip().partition(".")
    if not eq or not dot or not fld:
        raise UsageError(f"override {assignment!r} must look like stage.field=value (e.g. train.epochs=5)")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    preset.setdefault(stage, {})[fld] = value


@dataclass
class StagePlan:
    stage: str
    config: Any
    model: str | None = None
    skip_reason: str = ""
    params: dict[str, Any] = field(default_factory=dict)


def plan(project: Project, preset: dict[str, Any], stages: list[str], model: str | None) -> list[StagePlan]:
    """The config of each stage (validated against its dataclass) and whether it is already done."""
    out: list[StagePlan] = []
    manifest = project.load_manifest()["stages"] if project.manifest_path.exists() else {}
    for stage in stages:
        cls = _config_class(stage)
        table = dict(preset.get(stage, {}))
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(table) - names)
        if unknown:
            raise UsageError(
                f"preset table [{stage}] has unknown key(s) {', '.join(unknown)}; valid: {', '.join(sorted(names))}"
            )
        if model is not None and "model" in names and stage != "collect" and stage != "mask":
            table.setdefault("model", model)
        try:
            cfg = cls(**table)
        except (TypeError, ValueError) as exc:
            raise UsageError(f"preset table [{stage}]: {exc}") from exc
        params = dataclasses.asdict(cfg)
        key = MANIFEST_KEY.get(stage, stage_key(stage, getattr(cfg, "model", None)))
        rec = manifest.get(key)
        skip = ""
        upstream_reruns = any(not p.skip_reason for p in out)  # every later stage reads what an earlier one writes
        if (not upstream_reruns and rec is not None
                and _same_params(rec.get("params") or {}, params, cls, RUN_ONLY_FIELDS.get(stage, frozenset()))
                and project.state_of(key, manifest) == "done"):
            skip = "done with these parameters"
        out.append(StagePlan(stage, cfg, getattr(cfg, "model", None), skip, params))
    return out


def _same_params(recorded: dict[str, Any], params: dict[str, Any], cls: type,
                 ignore: frozenset[str] = frozenset()) -> bool:
    """Recorded parameters equal the planned ones, ``ignore`` (run-only fields) left out; a field the record lacks
    (added to the config after that run) counts as its default, so a new option does not redo finished stages."""
    defaults = _jsonish(dataclasses.asdict(cls()))
    filled = {**{k: v for k, v in defaults.items() if k not in recorded}, **recorded}
    planned = _jsonish(params)
    return ({k: v for k, v in filled.items() if k not in ignore}
            == {k: v for k, v in planned.items() if k not in ignore})


def _jsonish(obj: Any) -> Any:
    import json

    return json.loads(json.dumps(obj, default=str))


def run_pipeline(
    project: Project,
    steps: list[StagePlan],
    on_stage: Callable[..., None] | None = None,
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
        module = importlib.import_module(dict((s, m) for s, m, _ in STAGES)[step.stage])
        done[step.stage] = module.run(project, step.config)
        if on_stage:
            on_stage(step, "end", done[step.stage])
    return done
