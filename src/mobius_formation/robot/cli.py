"""CLI commands for robots (``preflight``, ``robots``, ``fleet-sim``)."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add the robot commands to ``app``."""
