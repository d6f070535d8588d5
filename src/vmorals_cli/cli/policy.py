"""`vmorals policy train`: train a stable-baselines3 policy for `collect --controller sb3:...` (resumable)."""

from __future__ import annotations

from pathlib import Path

import typer

from ..policy_train import PolicyTrainConfig
from .collect import PROGRESS
from .common import callbacks_of, console, print_kv_table, project_of
from .options import config_command

app = typer.Typer(name="policy", help="Learned policies (stable-baselines3) to collect data with.",
                  no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)


@config_command(PolicyTrainConfig, extra=(PROGRESS,))
def train(ctx: typer.Context, cfg: PolicyTrainConfig, progress: bool) -> None:
    """Train a policy with stable-baselines3 on the env's shaped reward, evaluate its success rate and write
    policies/NAME.zip + its sidecar (a rerun with more --timesteps continues from the checkpoint)."""
    from ..policy_train import run

    project = project_of(ctx)
    rec = run(project, cfg, callbacks_of(ctx, progress=progress))
    report(project, rec)
    zip_path = _typed_path(project.path("policy", rec["params"]["name"]))
    p = rec["params"]
    same = "".join(f" --{k} {p[k]}" for k in ("init", "success") if p.get(k))
    console.print(f"next: vmorals collect --env {p['env']} --controller sb3:{zip_path}{same}", highlight=False,
                  soft_wrap=True)


def _typed_path(path: Path) -> str:
    """The path as the user types it from here: relative when it lies under the current folder, else absolute."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path.resolve())


def report(project, rec: dict) -> None:
    """Print the summary table of a policy train record."""
    f, p = rec["figures"], rec["params"]
    rate = f.get("success_rate")
    print_kv_table(
        f"policy train {p['env']} / {p['algo']} ({p['observations']})",
        [
            ("policy", project.relpath(project.path("policy", p["name"]))),
            ("timesteps (trained now / resumed from)", f"{f['timesteps']} ({f['trained_now']} / {f['resumed_from']})"),
            ("steps/s", f["steps_per_s"] if f.get("steps_per_s") is not None else "-"),
            (f"success rate ({f['eval_episodes']} episodes)", rate if rate is not None else "-"),
            ("sha256", f["policy_sha256"]),
        ],
    )


app.command("train")(train)
