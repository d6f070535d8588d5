"""`vmorals envs` and `vmorals controllers`: what is registered (built-ins and plugins)."""

from __future__ import annotations

from typing import Optional

import typer
from rich.text import Text

from .common import command_errors, console, fail


@command_errors
def envs(
    ctx: typer.Context,
    ids: Optional[str] = typer.Option(None, "--ids", help="List every id of one form: gym (the registered gymnasium "
                                      "MuJoCo envs) or dmc (the dm_control suite tasks)."),
) -> None:
    """List the environments: registered names (group vmorals.envs, plugins included) and the id forms gym:/dmc:."""
    from rich.table import Table

    from .. import registry
    from ..envs import ids as env_ids

    if ids is not None:
        if ids not in ("gym", "dmc"):
            fail(f"--ids must be gym or dmc, got {ids!r}", 2)
        listed = env_ids.gym_mujoco_ids() if ids == "gym" else env_ids.dmc_ids()
        for ident in listed:
            console.print(f"{ids}:{ident}", highlight=False, markup=False)
        return

    table = Table(title="environments", title_justify="left")
    for col in ("name", "state", "default controller", "steps", "control dt", "from"):
        table.add_column(col)
    for name, entry in sorted(registry.entries(registry.ENV_GROUP).items()):
        try:
            cls = registry.load_spec(entry.value, "environment")
            state = ", ".join(getattr(cls, "state_names", ())) or str(getattr(cls, "state_doc", ""))
            row = (state, str(getattr(cls, "default_controller", "")), str(getattr(cls, "default_steps", "")),
                   str(getattr(cls, "control_dt", "")))
        except Exception as exc:  # a broken plugin is listed with its error, not fatal for the listing
            row = (Text(f"cannot load: {str(exc).splitlines()[0]}", style="red"), "", "", "")
        table.add_row(name, *row, entry.dist)
    console.print(table)
    forms = Table(title="environments by id (`vmorals envs --ids gym|dmc` lists every id)", title_justify="left")
    for col in ("form", "example", "what"):
        forms.add_column(col, no_wrap=col != "what")
    for form, (what, example) in env_ids.FORMS.items():
        forms.add_row(form, example, what)
    console.print(forms)
    console.print("by id: state = qpos, qvel (named after the joints); controllers random, zero (or yours); "
                  "--success required (alive, upright:<joint>[:<tol>] or package.module:fn)", highlight=False,
                  markup=False)


@command_errors
def controllers(
    ctx: typer.Context,
    env: Optional[str] = typer.Option(None, "--env", "-e", help="Only the controllers usable with this env."),
) -> None:
    """List the controllers (entry points in group vmorals.controllers, plugins included)."""
    from rich.table import Table

    from .. import registry

    if env is not None:
        registry.load(registry.ENV_GROUP, env)  # unknown env -> one-line error with a suggestion
    table = Table(title="controllers" + (f" for {env}" if env else ""), title_justify="left")
    for col in ("name", "env", "options", "target", "from"):
        table.add_column(col, no_wrap=col in ("name", "env", "from"))
    for name, entry in sorted(registry.controller_names(env).items()):
        scope, dot, short = entry.name.rpartition(".")
        table.add_row(name if env else (short if dot else name), scope if dot else "any", _options(entry.value),
                      entry.value, entry.dist)
    from ..controllers import sb3

    console.print(table)
    sb3_options = ", ".join(registry.option_names(sb3.factory("model.zip"))[0])
    console.print(f"and sb3:PATH.zip (any env): a stable-baselines3 policy; options {sb3_options} (docs/policies.md)",
                  highlight=False, soft_wrap=True)
    from .. import policies

    rows = [p for p in policies.describe() if env is None or p["env"] == env]
    if rows:
        console.print("shipped policies (sb3:@NAME; hashes checked before use): " + "; ".join(
            f"sb3:{p['name']} ({p['env']}, success {p['success']:.2f})" for p in rows), highlight=False, soft_wrap=True)


def _options(spec: str) -> str:
    """The keyword options of a controller factory (`--controller-option KEY=VALUE`), for the listing."""
    from .. import registry

    try:
        names, more = registry.option_names(registry.load_spec(spec, "controller"))
    except Exception as exc:  # a broken plugin is listed with its error, not fatal for the listing
        return Text(f"cannot load: {str(exc).splitlines()[0]}", style="red")
    return ", ".join(names + (["..."] if more else [])) or "-"
