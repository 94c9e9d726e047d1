"""Integration engines, by name (see :mod:`mobius_formation.engines.base` for the contract).

``radau``: barrier-safe scipy Radau IIA with the analytic Jacobian and a numpy right-hand
side (the reference every other engine is checked against).
``radau-numba``: the same barrier-safe Radau IIA compiled with numba
(:mod:`.radau_numba`).
``rosenbrock``: compiled (numba) barrier-safe Rosenbrock-W method ROS34PW2 with the
block-diagonal analytic Jacobian, ``O(N + |E|)`` per step (:mod:`.rosenbrock`).
``chart``: barrier-safe Radau IIA on per-agent barrier charts (:mod:`.chart_radau`), which
resolve margins far below 1e-16; :func:`mobius_formation.simulate` hands a run over to it when
another engine's margin approaches double precision's limit.
``chart-numba``: the same barrier-chart engine compiled with numba (:mod:`.chart_numba`).
``multirate``: per-agent step sizes by waveform relaxation over windows, each agent in its
own barrier chart when near its barrier (:mod:`.multirate`); for large swarms, where one
agent near its barrier would otherwise set every agent's step.
"""

from __future__ import annotations

from collections.abc import Callable

from .base import EngineRun, StepObserver
from .chart_numba import integrate_chart_numba
from .chart_radau import integrate_chart
from .multirate import integrate_multirate
from .radau import BarrierRadau, integrate_radau
from .radau_numba import integrate_radau_numba
from .rosenbrock import integrate_rosenbrock

#: Registered engines: name -> integrate function (the contract of ``engines.base``).
ENGINES: dict[str, Callable[..., EngineRun]] = {
    "radau": integrate_radau,
    "radau-numba": integrate_radau_numba,
    "rosenbrock": integrate_rosenbrock,
    "chart": integrate_chart,
    "chart-numba": integrate_chart_numba,
    "multirate": integrate_multirate,
}

__all__ = [
    "ENGINES",
    "EngineRun",
    "StepObserver",
    "BarrierRadau",
    "integrate_radau",
    "integrate_rosenbrock",
    "integrate_chart",
    "integrate_radau_numba",
    "integrate_chart_numba",
    "integrate_multirate",
]
