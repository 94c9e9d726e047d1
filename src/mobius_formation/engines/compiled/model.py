"""Moved to :mod:`mobius_formation.compiled.model`: this name is that module itself (an alias in
``sys.modules``) for the kernel modules that still import it from ``engines.compiled``."""

import sys

from ...compiled import model as _model

sys.modules[__name__] = _model
