"""Baselines: what the Möbius + barrier-Lyapunov design buys over what one would otherwise use.

On the same scenario (same orbit, fence, graph, phase pattern, initial states and horizon)
:func:`compare` runs side by side

``paper``
    The paper's controller (``u_k_original_plane``, ``omega_k_original_plane``) through
    :func:`mobius_formation.simulate`.
``spl``
    The unconstrained phase-coordination law of Sepulchre, Paley & Leonard (circular formation
    about a fixed beacon with phase coupling, the paper's refs ``sepulchre2007stabilization``
    and ``sepulchre2008stabilization``), see :func:`spl_controls`.  It knows nothing of the
    geofence: does it leave it?
``concentric``
    A concentric barrier design (the approach of the paper's ref ``jain2019trajectory``, which
    the paper improves on): the fence is shrunk to the largest circle *concentric with the
    orbit* that lies in the permitted region (:func:`concentric_fence_radius`), and the
    barrier-Lyapunov controller is designed for that pair.  Because the package handles
    concentric circles with the identity map, this design *is* the package controller on the
    shrunk problem (:func:`concentric_problem`), run with :func:`simulate`.  How much of the
    permitted region is lost (:func:`concentric_area_lost`), and does the start even fit?
``cbf``
    A control-barrier-function safety filter (CBF-QP, as used on the Robotarium) on the
    ``spl`` law: at every instant each agent solves the two-variable QP
    ``min (u - u_nom)^2 + w (omega - omega_nom)^2`` subject to a second-order (exponential)
    CBF for the fence and first-order CBFs keeping the speed in ``[v_min, v_max]``
    (:func:`cbf_constraints`, solved in closed form by :func:`solve_qp_2d`).

The SPL law is integrated with :func:`scipy.integrate.solve_ivp` (it is not
barrier-stiff); the CBF-QP filter runs sampled-data, as deployed (a QP per control instant,
held over the period, exact motion in between: in continuous time its active-set switching
chatters and an adaptive integrator's step collapses); the concentric design, a
barrier-Lyapunov design, goes through the package's barrier-safe engines.  Each run is
summarised by the same metrics (:func:`run_metrics`):
closest approach to the fence [m] (negative: outside), time to converge (orbit error
<= ``orbit_tol * r_d`` and ``||q| - target| <= q_tol`` from then on, the criteria of
:func:`simulate`), peak ``|u|`` [m/s^2] and ``|omega|`` [rad/s], control effort
``int sum_k (u_k^2 + omega_k^2) dt`` (SI values added as they are), and a status.

Each baseline is measured on *its own* phase pattern: the paper's on ``q`` of ``theta + chi``
(``shifted_order_parameter``), the baselines on the classical order parameter of ``theta``
(for the concentric design ``chi = 0``, so both coincide).

One module per topic: :mod:`~mobius_formation.design.baselines.spl` (the SPL law),
:mod:`~mobius_formation.design.baselines.cbf` (the CBF-QP filter),
:mod:`~mobius_formation.design.baselines.concentric` (the concentric design),
:mod:`~mobius_formation.design.baselines.runs` (the runs and their metrics) and
:mod:`~mobius_formation.design.baselines.comparison` (the comparison table); the figure is
:func:`mobius_formation.plotting.baselines.fig_compare`.  Every name is re-exported here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mobius_formation.design.baselines.cbf import (
    CBFParams,
    cbf_constraints,
    cbf_controls,
    solve_qp_2d,
)
from mobius_formation.design.baselines.comparison import Comparison, compare
from mobius_formation.design.baselines.concentric import (
    concentric_area_lost,
    concentric_fence_radius,
    concentric_problem,
)
from mobius_formation.design.baselines.runs import LABELS as LABELS  # as before: not in __all__
from mobius_formation.design.baselines.runs import (
    METHODS,
    BaselineRun,
    run_cbf,
    run_concentric,
    run_metrics,
    run_paper,
    run_spl,
    unicycle_zoh_step,
)
from mobius_formation.design.baselines.spl import SPLGains, spl_center, spl_controls

if TYPE_CHECKING:
    from mobius_formation.plotting.baselines import fig_compare

__all__ = [
    "METHODS",
    "SPLGains",
    "CBFParams",
    "BaselineRun",
    "Comparison",
    "spl_controls",
    "spl_center",
    "concentric_fence_radius",
    "concentric_area_lost",
    "concentric_problem",
    "cbf_constraints",
    "solve_qp_2d",
    "cbf_controls",
    "unicycle_zoh_step",
    "run_metrics",
    "run_paper",
    "run_spl",
    "run_concentric",
    "run_cbf",
    "compare",
    "fig_compare",
]


def __getattr__(name: str):
    # the figure lives in the plotting layer; imported on first use, so that importing the
    # baselines does not import matplotlib
    if name == "fig_compare":
        from mobius_formation.plotting.baselines import fig_compare

        return fig_compare
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
