"""`vmorals run`: the whole pipeline from a preset."""

from __future__ import annotations

from typing import List, Optional

import typer
from rich.text import Text

from ..errors import UsageError
from .common import callbacks_of, command_errors, console, err_console, lock_project, project_of


@command_errors
def run(
    ctx: typer.Context,
    preset: str = typer.Option("pendulum", "--preset", help="Tuned defaults for a system (see --list), or a TOML file of the same form (NAME.toml)."),
    latent_dim: Optional[int] = typer.Option(None, "--latent-dim", "-d", help="Latent dimension (overrides the preset)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed of collect, split and training (overrides the preset)."),
    observations: str = typer.Option("image", "--observations", help="image (V-MORALS) or state (MORALS reference)."),
    model: Optional[str] = typer.Option(None, "--model", help="Model name [default: vmorals, or morals for states]."),
    overrides: List[str] = typer.Option([], "--set", help="Override a preset value: stage.field=value (repeatable)."),
    fresh: bool = typer.Option(False, "--fresh", help="Retrain the model from scratch, ignoring its checkpoint (= --set train.fresh=true): needed when the preset's [train] changes a trained model's architecture."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the resolved settings of every stage and stop."),
    list_presets: bool = typer.Option(False, "--list", help="List the presets and exit."),
) -> None:
    """Run every stage in order (collect, mask, train, graph, roa, score) with a preset's tuned settings.

    Stages already done with the same settings are skipped, so an interrupted run resumes.
    """
    from .. import pipeline

    if list_presets:
        for name in pipeline.available_presets():
            console.print(f"{name}: {pipeline.load_preset(name).get('description', '')}")
        return
    project = project_of(ctx)
    table, stages, model = pipeline.resolve_preset(preset, latent_dim=latent_dim, seed=seed,
                                                   observations=observations, model=model,
                                                   overrides=[*overrides, *(["train.fresh=true"] if fresh else [])])
    if not dry_run:
        lock_project(ctx)  # before the plan, which reads the manifest; the stages run under the same lock
    steps = pipeline.plan(project, table, stages, model)
    if dry_run:
        _print_plan(preset, steps)
        return
    blocked = next((step.blocked for step in steps if step.blocked), "")
    if blocked:  # before collect and mask run, not after them
        raise UsageError(blocked)

    reporters = {step.stage: _reporter(step.stage) for step in steps}

    def on_stage(step, event: str, rec=None) -> None:
        if event == "skip":
            done = step.skip_reason == pipeline.DONE
            err_console.print(f"{step.stage}: {step.skip_reason}" + (", skipped" if done else ""),
                              style="dim" if done else None, highlight=False, markup=False, soft_wrap=True)
        elif event == "start":
            err_console.rule(Text(step.stage, style="bold"))
        elif event == "end" and rec is not None:
            reporters[step.stage](project, rec)

    records = pipeline.run_pipeline(project, steps, on_stage, callbacks_of(ctx))
    if "score" not in records:  # everything was done already: show the stored score
        score_step = steps[-1]
        from ..artifacts import load_score

        rec = project.require("score", score_step.model)
        result = load_score(project, score_step.model, score_step.config.split)
        if result is not None:
            reporters["score"](project, {**rec, "result": result})
    from ..report import write_report

    console.print(f"report: {project.relpath(write_report(project, steps[-1].model))}", highlight=False)


def _reporter(stage: str):
    """The summary printer of a stage: ``report`` of its command module cli/<stage>.py."""
    import importlib

    return importlib.import_module(f"{__package__}.{stage}").report


def _print_plan(preset: str, steps) -> None:
    from rich.table import Table

    from .. import pipeline

    table = Table(title=f"preset {preset}", title_justify="left")
    for col in ("stage", "setting", "value", "state"):
        table.add_column(col)
    notes = []
    for step in steps:
        first = True
        state = step.skip_reason or "to run"
        if step.skip_reason and step.skip_reason != pipeline.DONE:  # data kept: the reason is a sentence
            state = "kept (below)"
            notes.append(f"{step.stage}: {step.skip_reason}")
        if step.blocked:
            state = "needs --fresh (below)"
            notes.append(f"{step.stage}: {step.blocked}")
        for key, value in step.params.items():
            table.add_row(step.stage if first else "", key, str(value), state if first else "")
            first = False
    console.print(table)
    for note in notes:
        console.print(note, highlight=False, markup=False, soft_wrap=True)
