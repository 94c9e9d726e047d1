"""The CBF-QP safety filter on the SPL law (the ``cbf`` baseline, as used on the Robotarium):
each agent's two-variable QP ``min (u - u_nom)^2 + w (omega - omega_nom)^2`` under a
second-order (exponential) CBF for the fence, first-order CBFs keeping the speed in
``[v_min, v_max]`` and a turn-rate limit (:func:`cbf_constraints`), solved in closed form by
:func:`solve_qp_2d` (a numba kernel, cached on disk) and applied by :func:`cbf_controls`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from mobius_formation.design.baselines.spl import SPLGains, spl_controls
from mobius_formation.model.geometry import Geometry
from mobius_formation.model.graphs import Graph

__all__ = ["CBFParams", "cbf_constraints", "solve_qp_2d", "cbf_controls"]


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
