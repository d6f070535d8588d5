"""Placeholder until this command lands (being built in its issue)."""

from __future__ import annotations

import typer

from ..errors import VmoralsError
from .common import command_errors


@command_errors
def envs(ctx: typer.Context) -> None:
    """(not built yet)"""
    raise VmoralsError("`vmorals envs` is not built yet")


@command_errors
def controllers(ctx: typer.Context) -> None:
    """(not built yet)"""
    raise VmoralsError("`vmorals controllers` is not built yet")
