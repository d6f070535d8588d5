"""The table of stages: what each stage is called, where its record lives, its config and run function, what it
reads, the command that makes it and which of its options only change how it runs.

project.py (manifest keys, "run ... first" messages, status), pipeline.py (`vmorals run`), cli/status.py and
cli/run.py read this table; nothing else lists the stages. Adding a stage is one module (a config dataclass with
``check()`` and ``run(project, cfg, callbacks=None) -> record``), its command ``cli/<name>.py`` (with
``report(project, record)``), and one row here.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

__all__ = ["Stage", "STAGES", "get", "by_key", "manifest_key", "keys_for", "pipeline", "upstream_keys"]

#: Model name of the per-model stages when none is given.
DEFAULT_MODEL = "vmorals"


@dataclass(frozen=True)
class Stage:
    #: pipeline / preset table name; the CLI command is cli/<name>.py
    name: str
    #: manifest key; per-model stages are recorded as "<key>:<model>"
    key: str
    #: library module with the config class and ``run``
    module: str
    #: config dataclass in that module
    config: str
    #: what a user runs to make it (in "run `...` first" messages and `status`)
    command: str
    #: what it makes, in "no ... in PROJECT" messages ({model} is filled in)
    makes: str
    #: one record per model ("train:<model>") instead of one per project
    per_model: bool = False
    #: manifest keys of the stages whose outputs it reads (``train`` reads ``data`` instead for states)
    needs: tuple[str, ...] = ()
    #: left out of the pipeline when the model learns from true states (MORALS)
    images_only: bool = False
    #: fields that change how it runs, not what it makes: a finished stage is not redone when only these differ
    run_only: frozenset[str] = frozenset()

    def config_class(self) -> type:
        return getattr(importlib.import_module(self.module), self.config)

    def run(self, project: Any, cfg: Any, callbacks: Any = None) -> dict[str, Any]:
        return importlib.import_module(self.module).run(project, cfg, callbacks=callbacks)

    def manifest_key(self, model: str | None = None) -> str:
        return f"{self.key}:{model or DEFAULT_MODEL}" if self.per_model else self.key


STAGES: tuple[Stage, ...] = (
    Stage("collect", "data", "vmorals_cli.collect", "CollectConfig", "vmorals collect` or `vmorals import",
          "trajectories", run_only=frozenset({"workers", "backend", "address"})),
    Stage("mask", "mask", "vmorals_cli.masking", "MaskConfig", "vmorals mask", "masks", needs=("data",),
          images_only=True),
    Stage("train", "train", "vmorals_cli.train", "TrainConfig", "vmorals train", "trained model '{model}'",
          per_model=True, needs=("mask",), run_only=frozenset({"threads", "preview", "ddp", "ddp_backend", "fresh"})),
    Stage("graph", "graph", "vmorals_cli.graph", "GraphConfig", "vmorals graph", "Morse graph for model '{model}'",
          per_model=True, needs=("train",), run_only=frozenset({"batch_size", "device", "max_memory_gb"})),
    Stage("roa", "roa", "vmorals_cli.roa", "RoaConfig", "vmorals roa", "regions of attraction for model '{model}'",
          per_model=True, needs=("graph", "train")),
    Stage("score", "score", "vmorals_cli.score", "ScoreConfig", "vmorals score", "score for model '{model}'",
          per_model=True, needs=("roa", "graph", "train")),
)
#: `vmorals import` makes the same record as collect (key "data"); it is not a pipeline stage.
IMPORT = Stage("import", "data", "vmorals_cli.importer", "ImportConfig", "vmorals import", "trajectories",
               run_only=frozenset({"workers", "backend", "address"}))
#: `vmorals policy train --name P` records "policy:P" (policies/P.zip); not a pipeline stage: a policy is used by
#: naming it (`collect --controller sb3:policies/P.zip`), and the data record holds its hash among its sources.
POLICY = Stage("policy", "policy", "vmorals_cli.policy_train", "PolicyTrainConfig", "vmorals policy train",
               "trained policy '{model}'", per_model=True)


def get(name: str) -> Stage:
    """The stage named ``name`` (a preset table name); an unknown one is a one-line UsageError."""
    for st in STAGES:
        if st.name == name:
            return st
    from .errors import UsageError

    raise UsageError(f"unknown stage {name!r} (stages: {', '.join(s.name for s in STAGES)})")


def by_key(key: str) -> Stage:
    """The stage recorded under ``key`` ("data", "train", or a full "train:<model>")."""
    base = key.split(":", 1)[0]
    for st in STAGES + (POLICY,):
        if st.key == base:
            return st
    raise KeyError(key)


def manifest_key(key: str, model: str | None = None) -> str:
    """"train" + model -> "train:<model>"; project-wide keys ("data", "mask") unchanged."""
    return by_key(key).manifest_key(model)


def keys_for(models: list[str]) -> list[str]:
    """Every manifest key of a project with these models, in pipeline order (the rows of `vmorals status`)."""
    shared = [st.key for st in STAGES if not st.per_model]
    return shared + [st.manifest_key(m) for m in models for st in STAGES if st.per_model]


def upstream_keys(key: str, model: str | None = None) -> list[str]:
    """Manifest keys a stage's record names as upstream (its ``needs``, per-model ones for ``model``)."""
    return [manifest_key(k, model) for k in by_key(key).needs]


def pipeline(observations: str = "image") -> list[Stage]:
    """The stages `vmorals run` goes through, in order."""
    return [st for st in STAGES if not (st.images_only and observations == "state")]
