"""Integration engines, by name (see :mod:`mobius_formation.engines.base` for the contract).

``radau``: barrier-safe scipy Radau IIA with the analytic Jacobian and a numpy right-hand
side (the reference every other engine is checked against).
``radau-numba``: the same barrier-safe Radau IIA compiled with numba
(:mod:`.radau_numba`).
``chart``: barrier-safe Radau IIA on per-agent barrier charts (:mod:`.chart_radau`), which
resolve margins far below 1e-16; :func:`mobius_formation.simulate` hands a run of the reference
``radau`` over to it when the margin approaches double precision's limit.
``chart-numba``: the same barrier-chart engine compiled with numba (:mod:`.chart_numba`).
``multirate``: per-agent step sizes by waveform relaxation over windows, each agent in its
own barrier chart when near its barrier (:mod:`.multirate`); for large swarms, where one
agent near its barrier would otherwise set every agent's step.

``auto`` is not an engine but a rule (:func:`.handover.plan_run`): which engine starts a run
and which continues it near the barrier, from the number of agents.
"""

from __future__ import annotations

import os
from collections.abc import Callable

# numba's "omp" threading layer is GNU OpenMP, whose idle threads spin (OMP_WAIT_POLICY
# "active" for a while) at every parallel region's barrier.  On a machine where another
# process keeps a core busy, a spinning thread competes with it for that core at every
# multirate sweep, and a 2-second run took 76-80 s.  Passive waiting (threads sleep at once)
# removes that collapse; set here, before the first parallel region loads libgomp, unless the
# user chose a policy.  See docs/performance.md ("Under load").
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from .cache import invalidate_stale_caches  # noqa: E402

# before the kernel modules load their cached machine code: drop caches older than a source
# compiled into them (numba checks only each kernel module's own file)
invalidate_stale_caches()

from .base import EngineRun, StepObserver  # noqa: E402
from .chart_numba import integrate_chart_numba  # noqa: E402
from .chart_radau import integrate_chart  # noqa: E402
from .multirate import integrate_multirate  # noqa: E402
from .radau import BarrierRadau, integrate_radau  # noqa: E402
from .radau_numba import integrate_radau_numba  # noqa: E402

#: Registered engines: name -> integrate function (the contract of ``engines.base``).
ENGINES: dict[str, Callable[..., EngineRun]] = {
    "radau": integrate_radau,
    "radau-numba": integrate_radau_numba,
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
    "integrate_chart",
    "integrate_radau_numba",
    "integrate_chart_numba",
    "integrate_multirate",
]
