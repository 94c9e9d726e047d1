"""Integration engines, by name (see :mod:`mobius_formation.engines.base` for the contract).

``radau``: barrier-safe scipy Radau IIA with the analytic Jacobian and a numpy right-hand
side (the reference every other engine is checked against).
"""

from __future__ import annotations

from collections.abc import Callable

from .base import EngineRun, StepObserver
from .radau import BarrierRadau, integrate_radau

#: Registered engines: name -> integrate function (the contract of ``engines.base``).
ENGINES: dict[str, Callable[..., EngineRun]] = {"radau": integrate_radau}

__all__ = ["ENGINES", "EngineRun", "StepObserver", "BarrierRadau", "integrate_radau"]
