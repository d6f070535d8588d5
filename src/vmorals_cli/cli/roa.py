"""Placeholder until this command lands (being built in its issue)."""

from __future__ import annotations

import typer

from ..errors import VmoralsError
from .common import command_errors


@command_errors
def roa(ctx: typer.Context) -> None:
    """(not built yet)"""
    raise VmoralsError("`vmorals roa` is not built yet")
