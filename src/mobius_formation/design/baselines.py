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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np
from scipy.integrate import solve_ivp

from mobius_formation.model.control import Gains
from mobius_formation.model.geometry import Geometry
from mobius_formation.model.graphs import Graph
from mobius_formation.model.problem import Problem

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

#: The methods :func:`compare` knows, in table order.
METHODS: tuple[str, ...] = ("paper", "spl", "concentric", "cbf")

LABELS = {
    "paper": "paper (Möbius + BLF)",
    "spl": "SPL, unconstrained",
    "concentric": "concentric BLF (shrunk fence)",
    "cbf": "SPL + CBF-QP filter",
}


# ---------------------------------------------------------------------------------- SPL law
@dataclass(frozen=True)
class SPLGains:
    """Gains of the Sepulchre–Paley–Leonard circular-formation law, physical units.

    Attributes
    ----------
    omega0 : float
        Signed turn rate of the circular motion [rad/s] (``> 0`` anticlockwise); the circle
        radius at speed ``v0`` is ``v0 / |omega0|``.
    v0 : float
        Constant speed of the law [m/s].
    kappa : float
        Gain on the circle-centre error [1/m] (``> 0``).
    K : float
        Phase coupling [rad/s]: ``< 0`` synchronisation, ``> 0`` balancing.
    k_v : float
        Rate of the speed loop ``u = -k_v (v - v0)`` [1/s] that brings the scenario's initial
        speeds to ``v0`` (the original law is constant-speed).
    """

    omega0: float
    v0: float
    kappa: float
    K: float
    k_v: float

    @classmethod
    def from_problem(cls, problem: Problem, kappa: float = 1.0) -> SPLGains:
        """The SPL law with the paper's orbit, period, phase coupling and speed-loop rate.

        ``omega0 = +-s_d/|sigma|`` (the paper's mean angular rate on ``C``: its turn rate in the
        transformed plane, ``Omega = s_d/sigma``, is also the rate at which agents go round
        ``C``), ``v0 = r_d |omega0|`` (so the circle is ``C``), ``kappa = kappa / r_d``,
        ``K = K_paper / sigma^2`` (the phase term of ``curvature_control_transformed_plane``)
        and ``k_v = kappa2 delta_S^2`` (the paper's speed loop ``nu`` linearised at
        ``s~ = 0``).
        """
        geom, g = problem.geometry, problem.gains
        sign = 1.0 if geom.direction == "ccw" else -1.0
        omega0 = sign * g.s_d / abs(geom.sigma)
        return cls(
            omega0=omega0,
            v0=geom.orbit_radius * abs(omega0),
            kappa=kappa / geom.orbit_radius,
            K=g.K / geom.sigma**2,
            k_v=g.kappa2 * g.delta_S**2,
        )


def _phase_gradient(graph: Graph, theta: np.ndarray) -> np.ndarray:
    """``tau_k = <i e^{i theta_k}, L_k e^{i theta}>`` (``gradient``), shape ``(N,)``."""
    e = np.exp(1j * theta)
    return np.real(np.conj(1j * e) * graph.laplacian_times(e))


def spl_center(gains: SPLGains, p: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Centre of the circle each agent would travel at speed ``v0`` and rate ``omega0``:
    ``c_k = p_k + i (v0/omega0) e^{i theta_k}`` [m] (complex, shape ``(N,)``)."""
    return np.asarray(p) + 1j * (gains.v0 / gains.omega0) * np.exp(1j * np.asarray(theta))


def spl_controls(
    gains: SPLGains, graph: Graph, center: complex, p: np.ndarray, v: np.ndarray, theta: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """SPL circular formation about a fixed beacon with phase coupling, for unicycles.

    ``omega_k = (v_k/v0) [omega0 (1 + kappa <p_k - c, e^{i theta_k}>) + K tau_k]`` and
    ``u_k = -k_v (v_k - v0)``.

    At ``v_k = v0`` this is the constant-speed law of Sepulchre, Paley & Leonard; with
    ``V = S + c U``, ``S = (1/2) sum |c_k - c|^2`` (:func:`spl_center`),
    ``c = -K v0 / (omega0^2 kappa)``, one finds
    ``dV/dt = -(omega0^2 kappa / v0) sum_k [ (v0/omega0) <p_k - c, e_k> - c tau_k ]^2``,
    so the agents settle on the circle of radius ``v0/|omega0|`` about ``c``, synchronised
    (``K < 0``) or balanced (``K > 0``, circulant graph).  The factor ``v_k/v0`` makes the
    path at speed ``v_k`` the same curve as at ``v0``.

    Parameters
    ----------
    gains : SPLGains
    graph : Graph
    center : complex
        Beacon (orbit centre) [m].
    p, v, theta : ndarray (N,)
        Positions (complex) [m], speeds [m/s], headings [rad].

    Returns
    -------
    u, omega : ndarray (N,)
        [m/s^2], [rad/s].
    """
    e = np.exp(1j * theta)
    m = np.real(np.conj(p - center) * e)
    w_hat = gains.omega0 * (1.0 + gains.kappa * m) + gains.K * _phase_gradient(graph, theta)
    return -gains.k_v * (v - gains.v0), (v / gains.v0) * w_hat


# ---------------------------------------------------------------------------------- CBF-QP
@dataclass(frozen=True)
class CBFParams:
    """Parameters of the CBF-QP safety filter.

    Attributes
    ----------
    alpha1, alpha2 : float
        Rates [1/s] of the exponential (second-order) CBF on the fence,
        ``h'' + (alpha1 + alpha2) h' + alpha1 alpha2 h >= 0``.
    alpha_v : float
        Rate [1/s] of the speed-floor CBF ``u + alpha_v (v - v_min) >= 0``.
    v_min_fraction, v_max_fraction : float
        The speed band ``[v_min, v_max] = [v_min_fraction, v_max_fraction] * v0`` kept by
        two first-order CBFs: forward motion, as the paper guarantees, and a speed ceiling
        (without it the filter can satisfy the fence constraint by accelerating ever harder
        while heading inwards, a run-away seen on random scenarios).

    omega_max_factor : float
        Turn-rate limit ``|omega| <= omega_max_factor * |omega0|`` (two more constraints):
        near a heading straight at the fence the fence constraint has almost no ``omega``
        coefficient and an unbounded QP answers with turn rates of 1e6 rad/s.
    rate_hz : float
        Control rate: the QP is solved every ``1/rate_hz`` s and its answer held (zero-order
        hold), as on a robot (the Robotarium runs at about 30 Hz).

    The speed band and the turn-rate limit are what make the QP *infeasible* at times: the
    fence constraint cannot always be met within them.  Then the fence-only minimiser,
    clipped to the limits, is applied and the event is counted.
    """

    alpha1: float = 0.5
    alpha2: float = 0.5
    alpha_v: float = 0.5
    v_min_fraction: float = 0.2
    v_max_fraction: float = 2.0
    omega_max_factor: float = 8.0
    rate_hz: float = 30.0


def _fence_sign(geom: Geometry) -> float:
    return 1.0 if geom.permitted_side_physical == "inside" else -1.0


def cbf_constraints(
    geom: Geometry,
    params: CBFParams,
    v_min: float,
    p: np.ndarray,
    v: np.ndarray,
    theta: np.ndarray,
    v_max: float = math.inf,
    omega_max: float = math.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """The affine constraints ``G_k [u_k, omega_k] <= b_k`` of each agent's CBF-QP.

    Fence: ``h = s (R^2 - |p - c_b|^2)`` with ``s = +1`` for a geofence (permitted inside),
    ``-1`` for a keep-out disc; ``h' = -2 s v <d, e>``,
    ``h'' = -2 s (v^2 + <d, e> u + v <d, i e> omega)`` with ``d = p - c_b``,
    ``e = e^{i theta}``.  Speed floor: ``h_v = v - v_min``, ``h_v' = u``; speed ceiling (only
    when ``v_max`` is finite): ``v_max - v``; turn-rate limits ``+-omega <= omega_max`` (only
    when finite).  Each CBF ``h >= 0`` becomes
    ``h' + alpha h >= 0`` (first order) or ``h'' + (alpha1 + alpha2) h' + alpha1 alpha2 h >= 0``
    (the fence, relative degree 2).

    Returns
    -------
    G : ndarray (N, m, 2)
        Rows: fence, speed floor, then (when given) speed ceiling, ``omega <= omega_max`` and
        ``-omega <= omega_max``; columns: ``u``, ``omega``.
    b : ndarray (N, m)
    """
    s = _fence_sign(geom)
    d = p - geom.fence_center
    e = np.exp(1j * theta)
    de = np.real(np.conj(d) * e)
    die = np.real(np.conj(d) * 1j * e)
    h = s * (geom.fence_radius**2 - np.abs(d) ** 2)
    hd = -2.0 * s * v * de
    a1, a2 = params.alpha1, params.alpha2
    n = p.shape[0]
    m = 2 + math.isfinite(v_max) + 2 * math.isfinite(omega_max)
    G = np.zeros((n, m, 2))
    b = np.zeros((n, m))
    G[:, 0, 0] = 2.0 * s * de
    G[:, 0, 1] = 2.0 * s * v * die
    b[:, 0] = -2.0 * s * v**2 + (a1 + a2) * hd + a1 * a2 * h
    G[:, 1, 0] = -1.0
    b[:, 1] = params.alpha_v * (v - v_min)
    row = 2
    if math.isfinite(v_max):
        G[:, row, 0] = 1.0
        b[:, row] = params.alpha_v * (v_max - v)
        row += 1
    if math.isfinite(omega_max):
        G[:, row, 1] = 1.0
        G[:, row + 1, 1] = -1.0
        b[:, row : row + 2] = omega_max
    return G, b


def solve_qp_2d(
    x_nom: np.ndarray, weight: np.ndarray, G: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form solution of ``min (x - x_nom)^T W (x - x_nom)`` s.t. ``G x <= b``, batched.

    ``x`` has 2 components and ``W = diag(weight)`` (positive), with ``m`` constraints.  In
    two dimensions at most two constraints are active at a (non-degenerate) optimum, and the
    KKT conditions of a strictly convex QP hold for exactly one active set; every candidate
    (none, each single constraint, each pair) is computed in closed form and the cheapest
    one satisfying primal feasibility and ``lambda >= 0`` is kept (compiled with numba: it
    runs once per agent and control instant).

    Parameters
    ----------
    x_nom : ndarray (N, 2)
    weight : ndarray (N, 2) or (2,)
    G : ndarray (N, m, 2)
    b : ndarray (N, m)

    Returns
    -------
    x : ndarray (N, 2)
        The minimiser; where the QP is infeasible, the minimiser with constraint 0 alone
        (the fence; safety first), or ``x_nom`` if that is undefined too.
    feasible : ndarray (N,) of bool
    """
    x_nom = np.ascontiguousarray(x_nom, dtype=float)
    n = x_nom.shape[0]
    w = np.ascontiguousarray(np.broadcast_to(np.asarray(weight, float), (n, 2)))
    x = np.empty((n, 2))
    feasible = np.empty(n, dtype=np.bool_)
    _qp2_kernel(
        x_nom, w, np.ascontiguousarray(G, dtype=float), np.ascontiguousarray(b, dtype=float),
        x, feasible,
    )  # fmt: skip
    return x, feasible


@numba.njit(cache=True)
def _qp2_kernel(x_nom, w, G, b, x_out, feasible):  # pragma: no cover - compiled
    n, m = b.shape
    for k in range(n):
        best = np.inf
        bx0, bx1 = x_nom[k, 0], x_nom[k, 1]
        for cand in range(1 + m + m * (m - 1) // 2):
            valid = True
            if cand == 0:
                c0, c1 = x_nom[k, 0], x_nom[k, 1]
            elif cand <= m:
                i = cand - 1
                a0, a1 = G[k, i, 0], G[k, i, 1]
                aWa = a0 * a0 / w[k, 0] + a1 * a1 / w[k, 1]
                if aWa <= 0.0:
                    continue
                lam = (a0 * x_nom[k, 0] + a1 * x_nom[k, 1] - b[k, i]) / aWa
                if lam < 0.0:
                    continue
                c0 = x_nom[k, 0] - a0 / w[k, 0] * lam
                c1 = x_nom[k, 1] - a1 / w[k, 1] * lam
            else:
                # pair number cand - m - 1 in lexicographic order
                q = cand - m - 1
                i = 0
                while q >= m - 1 - i:
                    q -= m - 1 - i
                    i += 1
                j = i + 1 + q
                gi0, gi1, gj0, gj1 = G[k, i, 0], G[k, i, 1], G[k, j, 0], G[k, j, 1]
                det = gi0 * gj1 - gi1 * gj0
                scale = math.hypot(gi0, gi1) * math.hypot(gj0, gj1)
                if not abs(det) > 1e-12 * max(scale, 1e-300):
                    continue
                c0 = (b[k, i] * gj1 - gi1 * b[k, j]) / det
                c1 = (gi0 * b[k, j] - b[k, i] * gj0) / det
                # multipliers from W (x - x_nom) + lam_i g_i + lam_j g_j = 0 (the factor 2 of
                # the gradient cancels)
                r0 = -w[k, 0] * (c0 - x_nom[k, 0])
                r1 = -w[k, 1] * (c1 - x_nom[k, 1])
                lam_i = (r0 * gj1 - gj0 * r1) / det
                lam_j = (gi0 * r1 - r0 * gi1) / det
                if lam_i < -1e-12 or lam_j < -1e-12:
                    continue
            for r in range(m):
                if G[k, r, 0] * c0 + G[k, r, 1] * c1 > b[k, r] + 1e-9 * (1.0 + abs(b[k, r])):
                    valid = False
                    break
            if not valid:
                continue
            cost = w[k, 0] * (c0 - x_nom[k, 0]) ** 2 + w[k, 1] * (c1 - x_nom[k, 1]) ** 2
            if cost < best:
                best, bx0, bx1 = cost, c0, c1
        feasible[k] = best < np.inf
        if not feasible[k]:
            # the fence constraint (row 0) alone, if it has any authority
            a0, a1 = G[k, 0, 0], G[k, 0, 1]
            aWa = a0 * a0 / w[k, 0] + a1 * a1 / w[k, 1]
            if aWa > 0.0:
                lam = (a0 * x_nom[k, 0] + a1 * x_nom[k, 1] - b[k, 0]) / aWa
                bx0 = x_nom[k, 0] - a0 / w[k, 0] * lam
                bx1 = x_nom[k, 1] - a1 / w[k, 1] * lam
        x_out[k, 0] = bx0
        x_out[k, 1] = bx1


def cbf_controls(
    spl: SPLGains,
    params: CBFParams,
    geom: Geometry,
    graph: Graph,
    p: np.ndarray,
    v: np.ndarray,
    theta: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The SPL law filtered by the CBF-QP: ``(u, omega, feasible)``, each shape ``(N,)``.

    The cost weights ``omega`` by ``v0^2`` (a turn-rate change ``d omega`` is a lateral
    acceleration ``v d omega``), so both inputs are compared in m/s^2.
    """
    return _cbf_controls(spl, params, geom, graph, p, v, theta)[:3]


def _cbf_controls(spl, params, geom, graph, p, v, theta):
    u_n, w_n = spl_controls(spl, graph, geom.orbit_center, p, v, theta)
    G, b = cbf_constraints(
        geom,
        params,
        params.v_min_fraction * spl.v0,
        p,
        v,
        theta,
        params.v_max_fraction * spl.v0,
        params.omega_max_factor * abs(spl.omega0),
    )
    x, ok = solve_qp_2d(np.stack([u_n, w_n], axis=1), np.array([1.0, spl.v0**2]), G, b)
    if not ok.all():
        # fence-only minimiser, clipped to the input limits (u by the speed band's CBFs)
        v_lo = params.v_min_fraction * spl.v0
        v_hi = params.v_max_fraction * spl.v0
        w_max = params.omega_max_factor * abs(spl.omega0)
        u_lo = -params.alpha_v * (v - v_lo)
        u_hi = params.alpha_v * (v_hi - v)
        bad = ~ok
        x[bad, 0] = np.clip(x[bad, 0], np.minimum(u_lo, u_hi)[bad], u_hi[bad])
        x[bad, 1] = np.clip(x[bad, 1], -w_max, w_max)
    return x[:, 0], x[:, 1], ok, u_n, w_n


# ---------------------------------------------------------------------------------- concentric
def concentric_fence_radius(geom: Geometry) -> float:
    """Radius [m] of the largest circle concentric with the orbit inside the permitted region.

    With ``d = |c_b - c_d|``: ``R - d`` for a geofence (``C'`` encloses ``C``), ``R + d`` for
    a keep-out disc inside the orbit (the concentric keep-out disc must cover ``C'``), and
    ``d - R`` for a keep-out disc beside the orbit (a concentric geofence that stops short of
    ``C'``).  Assumption 1 makes each lie strictly between the orbit and ``C'``.
    """
    d = abs(geom.fence_center - geom.orbit_center)
    R = geom.fence_radius
    if geom.nesting == "geofence":
        return R - d
    if geom.nesting == "keep_out_inside":
        return R + d
    return d - R


def concentric_area_lost(geom: Geometry) -> dict[str, float]:
    """Area given up by the concentric design.

    Returns
    -------
    dict
        ``radius_m``: :func:`concentric_fence_radius`; ``area_lost_m2``: area of the permitted
        region outside the shrunk one (infinite for a keep-out disc beside the orbit);
        ``permitted_fraction_lost``: that area over the permitted region's for a geofence (the
        disc inside ``C'``); for keep-out discs, whose permitted region is unbounded, the same
        as ``room_fraction_lost``;
        ``room_fraction_lost``: fraction of the *room between the orbit and the boundary*
        (the area between ``C`` and ``C'``, where transients happen) that is lost.
    """
    Rc = concentric_fence_radius(geom)
    R, r = geom.fence_radius, geom.orbit_radius
    if geom.nesting == "geofence":
        lost = math.pi * (R**2 - Rc**2)
        return {
            "radius_m": Rc,
            "area_lost_m2": lost,
            "permitted_fraction_lost": lost / (math.pi * R**2),
            "room_fraction_lost": (R**2 - Rc**2) / (R**2 - r**2),
        }
    if geom.nesting == "keep_out_inside":
        lost = math.pi * (Rc**2 - R**2)
        return {
            "radius_m": Rc,
            "area_lost_m2": lost,
            "permitted_fraction_lost": (Rc**2 - R**2) / (r**2 - R**2),
            "room_fraction_lost": (Rc**2 - R**2) / (r**2 - R**2),
        }
    return {
        "radius_m": Rc,
        "area_lost_m2": math.inf,
        "permitted_fraction_lost": 1.0,
        "room_fraction_lost": 1.0,
    }


def concentric_problem(problem: Problem) -> Problem:
    """The concentric barrier design as a package :class:`Problem`.

    Same orbit, direction, graph, pattern, initial states and horizon; the fence is
    :func:`concentric_fence_radius` about the orbit centre (the identity map, ``sigma = +-1``,
    ``delta_T = |mu' - 1|``).  ``kappa1, kappa2, K`` are the paper's; ``s_d`` and
    ``delta_S`` are divided by ``|sigma|`` of the original geometry so that the orbital period
    (``2 pi |sigma| / s_d``) is the paper's.
    """
    geom, g = problem.geometry, problem.gains
    gc = Geometry.from_circles(
        geom.orbit_center,
        geom.orbit_radius,
        geom.orbit_center,
        concentric_fence_radius(geom),
        root=geom.root,
        direction=geom.direction,
    )
    sc = abs(geom.sigma)
    gains = Gains(g.s_d / sc, g.delta_S / sc, g.kappa1, g.kappa2, g.K)
    return problem.replace(geometry=gc, gains=gains, name=f"{problem.name}-concentric")


# ---------------------------------------------------------------------------------- runs
@dataclass
class BaselineRun:
    """One method on one scenario.

    Attributes
    ----------
    method : str
        One of :data:`METHODS`.
    status : str
        ``"inside"`` (never left the permitted region), ``"left_geofence"``,
        ``"start_does_not_fit"`` (concentric design), ``"qp_infeasible"`` (CBF: some QP had
        no solution), or the :class:`~mobius_formation.sim.simulate.SimulationResult` status
        of a package run that did not succeed.
    message : str
    t : ndarray (T,)
    x, y, v, theta, u, omega : ndarray (T, N)
        Physical frame, SI units.  Empty (``T = 0``) when the method did not run.
    metrics : dict
        :func:`run_metrics` plus method-specific entries.
    """

    method: str
    status: str
    message: str
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    v: np.ndarray
    theta: np.ndarray
    u: np.ndarray
    omega: np.ndarray
    metrics: dict = field(default_factory=dict)

    @property
    def label(self) -> str:
        return LABELS[self.method]

    @property
    def ran(self) -> bool:
        return self.t.size > 0


def run_metrics(
    geom: Geometry,
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    u: np.ndarray,
    omega: np.ndarray,
    phase: np.ndarray,
    target: float,
    t_final: float,
    orbit_tol: float = 0.05,
    q_tol: float = 0.01,
) -> dict[str, Any]:
    """The comparison metrics of one run (samples at times ``t``, shape ``(T,)``).

    Parameters
    ----------
    geom : Geometry
        The *true* orbit and fence.
    x, y, u, omega : ndarray (T, N)
        Physical samples [m, m, m/s^2, rad/s].
    phase : ndarray (T, N)
        Angles whose order parameter ``|mean e^{i phase}|`` measures the pattern [rad].
    target : float
        1 for synchronisation, 0 for balancing.

    Returns
    -------
    dict
        ``min_fence_clearance_m`` (negative: outside), ``min_fence_clearance_time``,
        ``left_geofence`` (clearance below minus the rounding of the coordinates,
        ``8 eps (R + |c_b|)``), ``first_exit_time`` (first sample outside, or ``None``),
        ``time_to_converge`` (``None`` if not converged by ``t_final``), ``final_q``,
        ``final_pattern_error`` (``||q| - target|``), ``final_max_orbit_error_m``,
        ``peak_abs_u``, ``peak_abs_omega``, ``control_effort``
        (trapezoidal ``int sum_k (u_k^2 + omega_k^2) dt``).
    """
    p = x + 1j * y
    clear = geom.fence_clearance(p)
    cmin = clear.min(axis=1)
    i_min = int(np.argmin(cmin))
    # a clearance computed in physical coordinates resolves only to the rounding of
    # |p - c_b| (about 1e-16 of the coordinates); within that it is "at the fence", not out
    tol = 8 * np.finfo(float).eps * (geom.fence_radius + abs(geom.fence_center))
    outside = np.flatnonzero(cmin < -tol)
    orbit_err = np.abs(np.abs(p - geom.orbit_center) - geom.orbit_radius)
    qa = np.abs(np.exp(1j * phase).mean(axis=1))
    good = (orbit_err.max(axis=1) <= orbit_tol * geom.orbit_radius) & (np.abs(qa - target) <= q_tol)
    bad = np.flatnonzero(~good)
    ttc = None
    if good[-1] and t[-1] >= t_final * (1 - 1e-12):
        ttc = float(t[bad[-1] + 1]) if bad.size else float(t[0])
    effort = np.sum(u**2 + omega**2, axis=1)
    return {
        "min_fence_clearance_m": float(cmin[i_min]),
        "min_fence_clearance_time": float(t[i_min]),
        "left_geofence": bool(outside.size),
        "first_exit_time": float(t[outside[0]]) if outside.size else None,
        "time_to_converge": ttc,
        "final_q": float(qa[-1]),
        "final_pattern_error": float(abs(qa[-1] - target)),
        "final_max_orbit_error_m": float(orbit_err[-1].max()),
        "peak_abs_u": float(np.abs(u).max()),
        "peak_abs_omega": float(np.abs(omega).max()),
        "control_effort": float(np.sum(0.5 * (effort[1:] + effort[:-1]) * np.diff(t))),
    }


def _target(problem: Problem) -> float:
    return 1.0 if problem.pattern == "synchronization" else 0.0


def _empty_run(method: str, status: str, message: str, metrics: dict) -> BaselineRun:
    z = np.zeros((0, 0))
    return BaselineRun(method, status, message, np.zeros(0), z, z, z, z, z, z, metrics)


def run_paper(problem: Problem, **simulate_kwargs) -> BaselineRun:
    """The paper's controller via :func:`mobius_formation.simulate` (barrier-safe engines).

    ``min_fence_clearance_m`` is the smaller of the samples' and the simulator's own (over
    every accepted step).
    """
    from mobius_formation.sim.simulate import InfeasibleProblemError, simulate

    simulate_kwargs.setdefault("progress", False)
    try:
        res = simulate(problem, **simulate_kwargs)
    except InfeasibleProblemError as exc:
        return _empty_run("paper", "infeasible", str(exc), {})
    return _from_result("paper", problem, res, np.asarray(res.gamma))


def _from_result(method: str, problem: Problem, res, phase: np.ndarray) -> BaselineRun:
    geom = problem.geometry
    m = run_metrics(
        geom, res.t, res.x, res.y, res.u, res.omega, phase, _target(problem), problem.t_final
    )
    step_clear = res.diagnostics.min_fence_clearance_m
    if method == "paper" and step_clear < m["min_fence_clearance_m"]:
        m["min_fence_clearance_m"] = float(step_clear)
        m["min_fence_clearance_time"] = float(res.diagnostics.min_fence_clearance_time)
    m["sim_status"] = res.status
    if res.status != "success":
        status = res.status
    else:
        status = "left_geofence" if m["left_geofence"] else "inside"
    return BaselineRun(
        method,
        status,
        res.message,
        res.t,
        res.x,
        res.y,
        res.v,
        res.theta,
        res.u,
        res.omega,
        m,
    )


def _integrate(problem: Problem, controls, rtol: float, atol: float):
    """Integrate the unicycle ``x' = v cos theta, y' = v sin theta, v' = u, theta' = omega``
    under ``controls(p, v, theta) -> (u, omega, ...)`` with ``solve_ivp`` (RK45)."""
    n = problem.n
    s0 = problem.initial
    y0 = np.concatenate([s0.x, s0.y, s0.v, s0.theta])

    def rhs(_t, yy):
        x, y, v, th = yy[:n], yy[n : 2 * n], yy[2 * n : 3 * n], yy[3 * n :]
        out = controls(x + 1j * y, v, th)
        return np.concatenate([v * np.cos(th), v * np.sin(th), out[0], out[1]])

    t_eval = np.linspace(0.0, problem.t_final, problem.samples)
    sol = solve_ivp(
        rhs,
        (0.0, problem.t_final),
        y0,
        method="RK45",
        t_eval=t_eval,
        rtol=rtol,
        atol=atol,
        max_step=problem.t_final / (problem.samples - 1),
    )
    Y = sol.y.T
    x, y, v, th = Y[:, :n], Y[:, n : 2 * n], Y[:, 2 * n : 3 * n], Y[:, 3 * n :]
    outs = [controls(x[i] + 1j * y[i], v[i], th[i]) for i in range(sol.t.size)]
    return sol, x, y, v, th, outs


def run_spl(
    problem: Problem,
    spl: SPLGains | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
) -> BaselineRun:
    """The unconstrained SPL law (:func:`spl_controls`) on ``problem``'s scenario."""
    spl = spl or SPLGains.from_problem(problem)
    geom = problem.geometry

    def controls(p, v, th):
        return spl_controls(spl, problem.graph, geom.orbit_center, p, v, th)

    sol, x, y, v, th, outs = _integrate(problem, controls, rtol, atol)
    u = np.array([o[0] for o in outs])
    om = np.array([o[1] for o in outs])
    m = run_metrics(geom, sol.t, x, y, u, om, th, _target(problem), problem.t_final)
    m.update(omega0=spl.omega0, v0=spl.v0, kappa=spl.kappa, K=spl.K, k_v=spl.k_v)
    if not sol.success:
        return BaselineRun("spl", "step_failed", sol.message, sol.t, x, y, v, th, u, om, m)
    status = "left_geofence" if m["left_geofence"] else "inside"
    msg = (
        f"left the geofence at t = {m['first_exit_time']:.4g} s, up to "
        f"{-m['min_fence_clearance_m']:.3g} m outside"
        if m["left_geofence"]
        else f"stayed inside (closest {m['min_fence_clearance_m']:.3g} m)"
    )
    return BaselineRun("spl", status, msg, sol.t, x, y, v, th, u, om, m)


_INV_FACT = tuple(1.0 / math.factorial(k) for k in range(12))


def unicycle_zoh_step(
    p: np.ndarray, v: np.ndarray, theta: np.ndarray, u: np.ndarray, omega: np.ndarray, h: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact unicycle motion over ``h`` seconds under constant ``u, omega`` (zero-order hold).

    ``v(t) = v + u t``, ``theta(t) = theta + omega t`` and
    ``p(h) = p + e^{i theta} [v I0 + u I1]`` with ``I0 = int_0^h e^{i omega t} dt`` and
    ``I1 = int_0^h t e^{i omega t} dt``: with ``z = i omega h``, ``I0 = h (e^z - 1)/z`` and
    ``I1 = h^2 (e^z - I0/h)/z``, in closed form (a Taylor series where
    ``|omega h| < 0.05``, free of cancellation).
    """
    z = 1j * np.asarray(omega, float) * h
    small = np.abs(z) < 0.05
    zs = np.where(small, z, 0.0)
    # Horner: I0/h = sum_k z^k/(k+1)!, I1/h^2 = sum_k (k+1) z^k/(k+2)! (8 terms: < 1e-16)
    s0 = np.full_like(zs, _INV_FACT[8])
    s1 = np.full_like(zs, 8 * _INV_FACT[9])
    for k in range(6, -1, -1):
        s0 = s0 * zs + _INV_FACT[k + 1]
        s1 = s1 * zs + (k + 1) * _INV_FACT[k + 2]
    zb = np.where(small, 1.0, z)
    ez = np.exp(zb)
    c0 = (ez - 1.0) / zb
    c1 = (ez - c0) / zb
    I0 = h * np.where(small, s0, c0)
    I1 = h * h * np.where(small, s1, c1)
    p_new = p + np.exp(1j * theta) * (v * I0 + u * I1)
    return p_new, v + u * h, theta + omega * h


def run_cbf(
    problem: Problem,
    spl: SPLGains | None = None,
    params: CBFParams | None = None,
) -> BaselineRun:
    """The SPL law through the CBF-QP safety filter (:func:`cbf_controls`), sampled-data.

    The QP is solved at ``params.rate_hz`` and its answer held over the control period; the
    motion between control instants is exact (:func:`unicycle_zoh_step`).  Every control
    instant is a sample (so ``T = t_final * rate_hz + 1``).

    Extra metrics: ``qp_infeasible_samples`` (agent-instants whose QP had no solution),
    ``start_in_cbf_safe_set`` (agents with ``h >= 0`` and ``h' + alpha1 h >= 0`` at t = 0:
    outside that set the exponential CBF does not guarantee ``h >= 0``), ``filter_active``
    (fraction of agent-instants where the filter changed the nominal input).
    """
    spl = spl or SPLGains.from_problem(problem)
    params = params or CBFParams()
    geom = problem.geometry
    n_steps = max(1, int(math.ceil(problem.t_final * params.rate_hz - 1e-9)))
    h = problem.t_final / n_steps
    s0 = problem.initial
    n = problem.n
    T = n_steps + 1
    P = np.zeros((T, n), complex)
    V = np.zeros((T, n))
    TH = np.zeros((T, n))
    U = np.zeros((T, n))
    W = np.zeros((T, n))
    OK = np.ones((T, n), bool)
    ACT = np.zeros((T, n), bool)
    p, v, th = s0.x + 1j * s0.y, s0.v.copy(), s0.theta.copy()
    for i in range(T):
        u, w, ok, un, wn = _cbf_controls(spl, params, geom, problem.graph, p, v, th)
        P[i], V[i], TH[i], U[i], W[i], OK[i] = p, v, th, u, w, ok
        ACT[i] = (np.abs(u - un) > 1e-12 * (1 + np.abs(un))) | (
            np.abs(w - wn) > 1e-12 * (1 + np.abs(wn))
        )
        if i < T - 1:
            p, v, th = unicycle_zoh_step(p, v, th, u, w, h)
    t = np.linspace(0.0, problem.t_final, T)
    x, y = P.real, P.imag
    m = run_metrics(geom, t, x, y, U, W, TH, _target(problem), problem.t_final)
    sgn = _fence_sign(geom)
    d0 = s0.x + 1j * s0.y - geom.fence_center
    h0 = sgn * (geom.fence_radius**2 - np.abs(d0) ** 2)
    hd0 = -2 * sgn * s0.v * np.real(np.conj(d0) * np.exp(1j * s0.theta))
    in_set = (h0 >= 0) & (hd0 + params.alpha1 * h0 >= 0)
    n_inf = int((~OK).sum())
    m.update(
        qp_infeasible_samples=n_inf,
        start_in_cbf_safe_set=int(in_set.sum()),
        filter_active=float(ACT.mean()),
        alpha1=params.alpha1,
        alpha2=params.alpha2,
        alpha_v=params.alpha_v,
        v_min=params.v_min_fraction * spl.v0,
        v_max=params.v_max_fraction * spl.v0,
        omega_max=params.omega_max_factor * abs(spl.omega0),
        rate_hz=params.rate_hz,
    )
    if m["left_geofence"]:
        status = "left_geofence"
    elif n_inf:
        status = "qp_infeasible"
    else:
        status = "inside"
    msg = (
        f"closest {m['min_fence_clearance_m']:.3g} m; filter active at "
        f"{100 * m['filter_active']:.1f}% of agent-instants; {n_inf} infeasible QPs; "
        f"{int(in_set.sum())}/{problem.n} agents start in the CBF safe set"
    )
    return BaselineRun("cbf", status, msg, t, x, y, V, TH, U, W, m)


def run_concentric(problem: Problem, **simulate_kwargs) -> BaselineRun:
    """The concentric barrier design (:func:`concentric_problem`) via :func:`simulate`.

    If the start does not fit (some agent outside the shrunk fence, or outside its feasible
    set ``W_delta``) nothing is run and the status is ``"start_does_not_fit"``.  Extra
    metrics: :func:`concentric_area_lost`, ``agents_inside_shrunk_fence``,
    ``agents_feasible``.
    """
    from mobius_formation.analysis.feasibility import check_feasibility
    from mobius_formation.sim.simulate import simulate

    pc = concentric_problem(problem)
    area = concentric_area_lost(problem.geometry)
    rep = check_feasibility(pc)
    inside = sum(a["fence_clearance_m"] > 0 for a in rep.agents)
    feas = sum(a["feasible"] for a in rep.agents)
    extra = dict(area, agents_inside_shrunk_fence=int(inside), agents_feasible=int(feas))
    if not rep.ok:
        msg = (
            f"start does not fit: {problem.n - inside}/{problem.n} agents outside the shrunk "
            f"fence (radius {area['radius_m']:.4g} m), {problem.n - feas}/{problem.n} outside "
            f"W_delta; {100 * area['permitted_fraction_lost']:.1f}% of the permitted region "
            "lost"
        )
        return _empty_run("concentric", "start_does_not_fit", msg, extra)
    simulate_kwargs.setdefault("progress", False)
    res = simulate(pc, **simulate_kwargs)
    run = _from_result("concentric", problem, res, np.asarray(res.theta))
    run.metrics.update(extra)
    return run


# ---------------------------------------------------------------------------------- compare
_COLUMNS = (
    ("method", "method"),
    ("status", "status"),
    ("min_fence_clearance_m", "closest to fence [m]"),
    ("time_to_converge", "converged at [s]"),
    ("peak_abs_u", "peak |u| [m/s²]"),
    ("peak_abs_omega", "peak |ω| [rad/s]"),
    ("control_effort", "effort ∫u²+ω² dt"),
)


@dataclass
class Comparison:
    """The runs of :func:`compare` on one scenario."""

    problem: Problem
    runs: list[BaselineRun]

    def __getitem__(self, method: str) -> BaselineRun:
        for r in self.runs:
            if r.method == method:
                return r
        raise KeyError(method)

    def rows(self) -> list[dict[str, Any]]:
        """One plain-data row per method: scenario, method, status and the metrics."""
        out = []
        for r in self.runs:
            row = {"scenario": self.problem.name, "method": r.method, "status": r.status}
            for key, _ in _COLUMNS[2:]:
                row[key] = r.metrics.get(key)
            row["message"] = r.message
            for k, val in r.metrics.items():
                if k not in row and isinstance(val, int | float | bool | str | type(None)):
                    row[k] = val
            out.append(row)
        return out

    def table(self):
        """The rows as a ``pandas.DataFrame``."""
        import pandas as pd

        return pd.DataFrame(self.rows())

    def to_markdown(self) -> str:
        """The comparison table as Markdown (the columns of the issue)."""
        head = "| " + " | ".join(h for _, h in _COLUMNS) + " |"
        lines = [head, "|" + "---|" * len(_COLUMNS)]
        for row in self.rows():
            cells = []
            for key, _ in _COLUMNS:
                val = row.get(key)
                cells.append(_fmt(val, key))
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines)

    def plot(self):
        """:func:`fig_compare`."""
        return fig_compare(self)


def _fmt(val, key: str = "") -> str:
    if val is None:
        return "—" if key != "time_to_converge" else "not converged"
    if isinstance(val, float):
        if not math.isfinite(val):
            return str(val)
        return f"{val:.3g}"
    return str(val)


def compare(
    problem: Problem,
    methods: tuple[str, ...] = METHODS,
    *,
    spl: SPLGains | None = None,
    cbf: CBFParams | None = None,
    simulate_kwargs: dict | None = None,
) -> Comparison:
    """Run the paper's controller and the baselines on one scenario.

    Parameters
    ----------
    problem : Problem
        Horizon and samples are ``problem.t_final`` and ``problem.samples`` for every method.
    methods : tuple of str
        Any of :data:`METHODS`.
    spl : SPLGains, optional
        Default :meth:`SPLGains.from_problem`.
    cbf : CBFParams, optional
    simulate_kwargs : dict, optional
        Passed to :func:`simulate` for ``paper`` and ``concentric``.

    Returns
    -------
    Comparison
    """
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"methods: unknown {unknown}; choose from {', '.join(METHODS)}")
    kw = dict(simulate_kwargs or {})
    spl = spl or SPLGains.from_problem(problem)
    runs = []
    for m in methods:
        if m == "paper":
            runs.append(run_paper(problem, **kw))
        elif m == "spl":
            runs.append(run_spl(problem, spl))
        elif m == "concentric":
            runs.append(run_concentric(problem, **kw))
        else:
            runs.append(run_cbf(problem, spl, cbf))
    return Comparison(problem, runs)


def fig_compare(comp: Comparison):
    """All trajectories side by side: one panel per method, with the orbit ``C``, the true
    fence ``C'`` and (concentric panel) the shrunk fence; start and end marked."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    from mobius_formation.plotting.style import agent_color, style

    geom = comp.problem.geometry
    n_m = len(comp.runs)
    with style():
        fig = Figure(figsize=(3.3 * n_m, 3.6), layout="constrained")
        axes = fig.subplots(1, n_m, squeeze=False)[0]
        R = geom.fence_radius
        c = geom.fence_center
        for ax, run in zip(axes, comp.runs, strict=True):
            ax.add_patch(Circle((c.real, c.imag), R, fill=False, color="black", lw=1.2))
            oc = geom.orbit_center
            ax.add_patch(
                Circle((oc.real, oc.imag), geom.orbit_radius, fill=False, color="0.35", ls="--")
            )
            if run.method == "concentric":
                rc = concentric_fence_radius(geom)
                ax.add_patch(
                    Circle((oc.real, oc.imag), rc, fill=False, color="#D55E00", lw=1.2, ls="-.")
                )
            s0 = comp.problem.initial
            for k in range(comp.problem.n):
                col = agent_color(k)
                if run.ran:
                    ax.plot(run.x[:, k], run.y[:, k], color=col, lw=0.9)
                    ax.plot(run.x[-1, k], run.y[-1, k], "o", color=col, ms=4)
                ax.plot(s0.x[k], s0.y[k], "x", color=col, ms=5)
            span = max(R, abs(c - oc) + R) * 1.12
            ax.set_xlim(c.real - span, c.real + span)
            ax.set_ylim(c.imag - span, c.imag + span)
            ax.set_aspect("equal")
            clear = run.metrics.get("min_fence_clearance_m")
            note = run.status.replace("_", " ")
            if clear is not None and run.ran:
                note += f"\nclosest to fence {clear:.2g} m"
            ax.set_title(f"{run.label}\n{note}", fontsize=9)
            ax.set_xlabel("x [m]")
        axes[0].set_ylabel("y [m]")
    return fig
