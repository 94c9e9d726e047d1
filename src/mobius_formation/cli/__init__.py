"""The command line: one typer app (``app``) and a module per command group, a thin
shell over the public Python API.  May import everything; nothing imports it.
"""

from mobius_formation.cli.core import (  # noqa: F401
    EXIT_INTERNAL_ERROR,
    _entry,
    app,
    main,
)

__all__ = [
    "app",
    "main",
    "EXIT_INTERNAL_ERROR",
]
