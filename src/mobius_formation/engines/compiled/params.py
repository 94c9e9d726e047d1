"""Moved to :mod:`mobius_formation.compiled.params`: this name is that module itself (an alias in
``sys.modules``) for the kernel modules that still import it from ``engines.compiled``."""

import sys

from ...compiled import params as _params

sys.modules[__name__] = _params
