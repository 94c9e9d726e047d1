"""CLI commands for figures and animations (``plot``, ``animate``) and ``run --plots``."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    """Add the figure commands to ``app``."""


def after_run(result, out: Path) -> None:
    """Called by ``run --plots`` after the results are written."""
    typer.echo("figures are not available yet", err=True)
