"""Solver settings: one object, one set of defaults, shared by :func:`~mobius_formation.simulate`,
:func:`~mobius_formation.sim.batch.simulate_batch`, the scenario files' ``[simulation]`` table and
the CLI.

>>> from mobius_formation.config.settings import SolverSettings, DEFAULT_SOLVER
>>> DEFAULT_SOLVER.rtol, DEFAULT_SOLVER.atol
(1e-09, 1e-12)
>>> SolverSettings(rtol=1e-10).replace(method="radau").method
'radau'

Why these defaults.  ``rtol = 1e-9`` (with ``atol = 1e-12``, normalised units) makes the samples
a true solution to about 1e-7 on the paper's scenarios; at ``rtol = 1e-8`` some random 10-agent
scenarios end metres apart from their ``1e-9`` solution and show small spurious increases of
``V`` (issue 15), so the batch default is no longer looser than ``simulate``'s.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

__all__ = [
    "SolverSettings",
    "DEFAULT_SOLVER",
    "CHART_HANDOFF",
    "CHART_ENTER",
    "CHART_LEAVE",
    "CHART_LOG_FLOOR",
    "SMALL_CORRECTION",
    "SPEED_MARGIN_FLOOR",
    "lyapunov_tolerance",
]

#: Margin ``D/delta_T^2`` at which a run in the usual coordinates is handed over to an engine
#: with barrier charts (the usual coordinates still carry ~8 digits of it there).
CHART_HANDOFF = 1e-8

#: An agent enters its barrier chart below this margin ``D/delta_T^2`` (the usual coordinates
#: still have ~12 digits there) ...
CHART_ENTER = 1e-4
#: ... and leaves it above this one (hysteresis: no chattering between the two).
CHART_LEAVE = 1e-2
#: ``ln(D/delta_T^2)`` below which even the chart cannot represent the margin (``exp``
#: underflows): a run stops with ``barrier_resolution_lost``.
CHART_LOG_FLOOR = -690.0
#: In a barrier chart, a Newton correction below this fraction of the Newton tolerance has
#: converged (RADAU5's rule), and an error at the rounding floor of ``P`` counts as this
#: fraction of it (docs/barrier_chart.md, "The resolution of P").
SMALL_CORRECTION = 0.1
#: The speed barrier has no chart: a run stops with ``barrier_resolution_lost`` when some
#: agent's speed margin ``1 - |s~_k|/delta_S`` falls below this (about four digits of
#: ``delta_S^2 - s~_k^2`` left; below it ``1/(delta_S^2 - s~^2)`` is rounding noise).
SPEED_MARGIN_FLOOR = 1e-12


@dataclass(frozen=True)
class SolverSettings:
    """How a run is integrated (every field has the one project-wide default).

    Attributes
    ----------
    method : str
        Engine name (:data:`mobius_formation.sim.engines.ENGINES`) or ``"auto"``
        (:func:`mobius_formation.sim.engines.auto.choose_engine`).
    rtol, atol : float
        Local error tolerances (scipy's RMS norm; ``atol`` in normalised units), in (0, 0.1).
    resolution_floor : float
        A run without barrier charts stops with ``barrier_resolution_lost`` when some
        ``D_k/delta_T^2`` falls below this, in (0, 1).
    barrier_chart : bool
        Continue a run whose margin falls below :data:`CHART_HANDOFF` in barrier charts
        (:mod:`mobius_formation.sim.engines.handover`) instead of stopping it at
        ``resolution_floor``.
    """

    method: str = "auto"
    rtol: float = 1e-9
    atol: float = 1e-12
    resolution_floor: float = 1e-12
    barrier_chart: bool = True

    def __post_init__(self) -> None:
        for name, hi in (("rtol", 0.1), ("atol", 0.1), ("resolution_floor", 1.0)):
            val = getattr(self, name)
            ok = isinstance(val, int | float) and not isinstance(val, bool)
            if not (ok and math.isfinite(val) and 0 < val < hi):
                raise ValueError(f"{name}: must be a number in (0, {hi}), got {val!r}")
        if not isinstance(self.method, str):
            raise ValueError(f"method: must be an engine name, got {self.method!r}")
        if not isinstance(self.barrier_chart, bool):
            raise ValueError(f"barrier_chart: must be true or false, got {self.barrier_chart!r}")

    def replace(self, **changes) -> SolverSettings:
        """A copy with the given fields changed; ``None`` values are ignored (so optional
        keyword arguments can be passed straight through)."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    def as_dict(self) -> dict:
        """Plain data (recorded in results)."""
        return dataclasses.asdict(self)


#: The project-wide defaults.
DEFAULT_SOLVER = SolverSettings()


def lyapunov_tolerance(rtol: float, V0: float) -> float:
    """Largest increase of ``V`` between accepted steps that is read as integration error,
    not as a violation of Theorem 1's ``dV/dt <= 0``: ``10 rtol max(1, |V(0)|)``.

    (The compiled engines compute the same expression in their kernels.)
    """
    return 10.0 * rtol * max(1.0, abs(V0))
