"""``python -m mobius_formation.cli``: the ``mobius-formation`` command."""

from mobius_formation.cli.core import _entry

_entry()
