"""Moved to :mod:`mobius_formation.compiled.model`; re-exported here for the kernel modules
that still import it from ``engines.compiled`` (remove once they import it from there)."""

from ...compiled.model import *  # noqa: F403
