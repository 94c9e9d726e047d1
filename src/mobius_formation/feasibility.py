"""Hypotheses of the theorems, checked on a problem, with a per-agent report.

Checked: Assumption 1 (by :class:`~mobius_formation.geometry.Geometry` on construction), the
sign conditions of Theorem 1 (``kappa1, kappa2 > 0``; ``K < 0`` synchronisation, ``K > 0``
balancing), Corollary 1 (``s_d >= delta_S``), connectivity, circulant graph for balancing
(Theorem 1(b) and the Remark after the simulations), and per agent the feasible set
``W_delta`` (``|E_k(0)| < delta_T``, ``|s~_k(0)| < delta_S``; in original-plane terms
``|n_k| < delta_T`` and ``|h_k| < delta_S``, Remark after Theorem 4), ``v_k(0) > 0`` and a
start inside the permitted region.  This reproduces Tables ``table_initial_condition`` and
``table_parameter_comparision`` for the paper's scenario.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .control import error_transformed_plane
from .lyapunov import lyapunov_V, post_design_bounds
from .planes import to_transformed
from .problem import Problem

__all__ = ["FeasibilityReport", "check_feasibility", "chi_appendix_form", "gains_scaling"]


def chi_appendix_form(alpha: float, r: np.ndarray) -> np.ndarray:
    """Möbius phase shift from the appendix's closed form (Lemma ``lem_chi_zeta``, eq. ``chi``).

    The printed ``-arctan[...]`` loses the quadrant; here the same expression is evaluated
    with ``atan2`` and the constant phase ``arg(alpha (1 - alpha^2))`` (``pi`` for
    ``alpha (1 - alpha^2) < 0``, e.g. the large root 2 of Example 1, which the printed form
    omits) is added.  A second formulation of ``chi_argument_form`` used as a cross-check.
    """
    r = np.asarray(r, dtype=complex)
    m, ph = np.abs(r), np.angle(r)
    num = 2 * alpha * m * np.sin(ph) + alpha**2 * m**2 * np.sin(2 * ph)
    den = 1 + 2 * alpha * m * np.cos(ph) + alpha**2 * m**2 * np.cos(2 * ph)
    const = 0.0 if alpha * (1 - alpha**2) > 0 else math.pi
    return const - np.arctan2(num, den)


def gains_scaling(problem: Problem, v_max: float | None = None) -> dict:
    """What the transformed-plane gains mean physically in this geometry, and warnings.

    The gains act in the transformed plane of the normalised frame; the Möbius map scales
    lengths by ``|f'(z)|`` (which varies around the orbit) and the normalisation by ``r_d``,
    while time is unchanged.  Linearising Theorem 1's closed loop about the circular motion
    (``s_k = s_d``, ``E_k`` small, so ``D_k ~ delta_T^2``) in the heading frame
    ``E_k = e^{i gamma_k} (x_k + i y_k)``, with phases ``phi`` about their common value and a
    Laplacian eigenvalue ``l``::

        x' = -a x + b phi + w0 y,   y' = -w0 x,   sigma phi' = a x - b phi,

    where ``a = kappa1 / delta_T^2`` (barrier rate), ``w0 = s_d / |sigma|`` (turn rate of the
    orbit) and ``b = |K| l / |sigma|``.  Its characteristic polynomial is
    ``s^3 + (a + c) s^2 + w0^2 s + w0^2 c`` with ``c = |K| l / sigma^2``; for ``l = 0`` (all
    ``E_k`` alike) the orbit error decays at rate ``a / 2``, and for ``l > 0`` a slow pair
    near ``+-i w0`` decays at rate ``a w0^2 / (2 (w0^2 + (a + c)^2))`` (first order in ``a w0``
    over ``w0^2 + (a + c)^2``), slowest for ``l = lambda_max``; ``tau_orbit_slow_s`` is the
    inverse of the slowest decay rate of this 3 x 3 system at ``l = lambda_max``.  So a phase
    coupling ``|K|`` strong against ``sigma^2`` locks the phases and leaves the orbit error to
    decay slowly.
    (For balancing the same bound on the curvature of ``U``, ``lambda_max``, is used.)

    Parameters
    ----------
    problem : Problem
    v_max : float or None
        The robot's forward-speed limit [m/s]; the physical speeds are checked against it.

    Returns
    -------
    dict
        ``orbit_period_s`` (``2 pi |sigma| / s_d``), ``speed_on_orbit_m_s`` (``[min, max]`` of
        ``r_d s_d / |f'|`` around the orbit), ``speed_band_m_s`` (what the speed barrier
        ``|s - s_d| < delta_S`` allows on the orbit), ``metres_per_unit_E`` (``r_d / |f'|``
        range: one unit of ``|E_k|`` in metres), ``tau_speed_s`` (``1 / kappa2``),
        ``tau_barrier_s`` (``2 delta_T^2 / kappa1``), ``phase_rate_per_s`` (``|K| lambda_max
        / sigma^2``), ``tau_orbit_slow_s`` (the slow mode above) and ``warnings``.
    """
    from .convergence import orbit_period

    geom, g = problem.geometry, problem.gains
    z = np.exp(1j * np.linspace(0.0, 2 * np.pi, 721))
    fp = np.abs(geom.f_prime(z))
    rd = geom.orbit_radius
    speed = [float(rd * g.s_d / fp.max()), float(rd * g.s_d / fp.min())]
    band = [float(rd * (g.s_d - g.delta_S) / fp.max()), float(rd * (g.s_d + g.delta_S) / fp.min())]
    sig = abs(geom.sigma)
    a = g.kappa1 / geom.delta_T**2
    w0 = g.s_d / sig
    c = abs(g.K) * problem.graph.lambda_max / sig**2
    # slowest decay of the linear system in (x, y, sigma phi) for l = lambda_max (the closed
    # form above is its first-order value; the eigenvalues also cover weak coupling)
    M = np.array([[-a, w0, c], [-w0, 0.0, 0.0], [a, 0.0, -c]])
    rates = -np.linalg.eigvals(M).real
    rates = rates[rates > 1e-12 * max(a, w0, c)]
    slow = float(rates.min()) if rates.size else 0.0
    tau_slow = 1.0 / slow if slow > 0 else math.inf
    out = {
        "orbit_period_s": orbit_period(geom.sigma, g.s_d),
        "speed_on_orbit_m_s": speed,
        "speed_band_m_s": band,
        "metres_per_unit_E": [float(rd / fp.max()), float(rd / fp.min())],
        "tau_speed_s": 1.0 / g.kappa2,
        "tau_barrier_s": 2.0 / a,
        "phase_rate_per_s": c,
        "tau_orbit_slow_s": tau_slow,
        "warnings": [],
    }
    warn = out["warnings"]
    if tau_slow > problem.t_final:
        warn.append(
            f"control: in this geometry (sigma = {geom.sigma:.4g}, delta_T = "
            f"{geom.delta_T:.4g}) the gains leave a slow orbit-error mode with time constant "
            f"~{tau_slow:.4g} s (linearised, gains_scaling), longer than the horizon "
            f"t_final = {problem.t_final:g} s: the orbit error may not converge within the run "
            f"(phase coupling |K| lambda_max / sigma^2 = {c:.3g}/s against the barrier rate "
            f"kappa1/delta_T^2 = {a:.3g}/s and the turn rate s_d/sigma = {w0:.3g} rad/s; a "
            "smaller |K| or a larger kappa1 speeds it up)"
        )
    if v_max is not None and band[1] > v_max:
        warn.append(
            f"control.s_d: on the orbit the speed barrier allows up to {band[1]:.3g} m/s "
            f"(steady {speed[0]:.3g} .. {speed[1]:.3g} m/s) but the robot's limit is "
            f"{v_max:g} m/s"
        )
    return out


@dataclass
class FeasibilityReport:
    """Result of :func:`check_feasibility`.

    Attributes
    ----------
    ok : bool
        No violation.
    violations : list of str
        Every broken hypothesis, each naming the field or agent and the rule.
    warnings : list of str
        Conditions outside the theorems' guarantees that do not block a run.
    agents : list of dict
        Per agent (0-based): physical ``r0``, ``abs_r0``, ``v0``, ``theta0_deg``,
        ``phi0_deg``; transformed ``rho0``, ``abs_rho0``, ``s0``, ``gamma0_deg``,
        ``psi0_deg``; ``abs_E0``, ``abs_s_err0`` (Table II, transformed), ``abs_n0``,
        ``abs_h0`` (Table II, original-plane formulas), ``fence_clearance_m``, ``feasible``
        and ``reasons``.
    V0 : float or None
        Initial Lyapunov value (``V_s`` or ``V_b``), if finite.
    bounds : dict or None
        Post-design bounds (Theorems 5/6) from ``V0``.
    """

    ok: bool
    violations: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    agents: list[dict] = field(default_factory=list)
    V0: float | None = None
    bounds: dict | None = None


def check_feasibility(problem: Problem) -> FeasibilityReport:
    """Check every hypothesis of Theorems 1-6 on ``problem``; see the module docstring."""
    geom, g, graph = problem.geometry, problem.gains, problem.graph
    violations: list[str] = []
    warnings: list[str] = []
    # Theorem 1 sign conditions
    if problem.pattern == "synchronization" and not g.K < 0:
        violations.append(f"control.K: synchronization needs K < 0 (Theorem 1(a)), got K = {g.K}")
    if problem.pattern == "balancing" and not g.K > 0:
        violations.append(f"control.K: balancing needs K > 0 (Theorem 1(b)), got K = {g.K}")
    # Corollary 1
    if g.s_d < g.delta_S:
        violations.append(
            f"control.delta_S: Corollary 1 needs s_d >= delta_S for positive speeds, got "
            f"s_d = {g.s_d}, delta_S = {g.delta_S}"
        )
    # Graph
    if not graph.is_connected():
        comps = graph.components()
        violations.append(
            f"graph: not connected (components {comps}); Theorem 1 needs a "
            "connected undirected graph"
        )
    if problem.pattern == "balancing" and not graph.is_circulant():
        msg = (
            "graph: balancing is guaranteed only on circulant graphs (Theorem 1(b)); on "
            f"this {graph.kind} graph the agents reach the orbit but q = 0 is not ensured "
            "(Remark after the simulations)"
        )
        if problem.allow_noncirculant_balancing:
            warnings.append(msg + "; allowed by control.allow_noncirculant_balancing")
        else:
            violations.append(
                msg + "; set control.allow_noncirculant_balancing = true to run anyway"
            )
    if geom.band_contains_infinity_image:
        warnings.append(
            "geometry: the barrier band |rho| in "
            f"({geom.rho_bounds()[0]:.4g}, {geom.rho_bounds()[1]:.4g}) contains f(infinity) = 1, "
            "so |E| < delta_T does not keep the physical trajectory bounded; use the other root"
        )
    # Agents
    r, v, th = problem.initial_normalised()
    rho, s, gamma = to_transformed(geom, r, v, th)
    E = error_transformed_plane(rho, gamma, geom.sigma)
    s_err = s - g.s_d
    # Original-plane formulas of Table II: n_k (error_original_plane) with chi from the
    # appendix form, h_k (speed_error_original_plane).
    if geom.concentric:
        n_k = r + 1j * geom.sigma * np.exp(1j * th)
        h_k = v - g.s_d
    else:
        a = geom.alpha
        chi = chi_appendix_form(a, r)
        n_k = a * (r + a) / (1 + a * r) + 1j * geom.sigma * np.exp(1j * (th + chi))
        h_k = np.abs(a * (1 - a * a) / (1 + a * r) ** 2) * v - g.s_d
    p = problem.initial.x + 1j * problem.initial.y
    clearance = geom.fence_clearance(p)
    agents = []
    for k in range(problem.n):
        reasons = []
        if not clearance[k] > 0:
            reasons.append(
                f"starts outside the permitted region (clearance {clearance[k]:.4g} m "
                f"to the boundary; must be {geom.permitted_side_physical} C')"
            )
        if not problem.initial.v[k] > 0:
            reasons.append(f"v0 = {problem.initial.v[k]:g} m/s: the model needs v_k(0) > 0")
        if not abs(E[k]) < geom.delta_T:
            reasons.append(
                f"|E_k(0)| = {abs(E[k]):.6g} >= delta_T = {geom.delta_T:.6g} (outside W_delta)"
            )
        if not abs(s_err[k]) < g.delta_S:
            reasons.append(
                f"|s_k(0) - s_d| = {abs(s_err[k]):.6g} >= delta_S = {g.delta_S:.6g} "
                "(outside W_delta)"
            )
        for msg in reasons:
            violations.append(f"agents[{k}]: {msg}")
        agents.append(
            {
                "agent": k,
                "r0": [float(problem.initial.x[k]), float(problem.initial.y[k])],
                "abs_r0": float(abs(r[k])),
                "v0": float(problem.initial.v[k]),
                "theta0_deg": float(math.degrees(problem.initial.theta[k])),
                "phi0_deg": float(math.degrees(np.angle(r[k]))),
                "rho0": [float(rho[k].real), float(rho[k].imag)],
                "abs_rho0": float(abs(rho[k])),
                "s0": float(s[k]),
                "gamma0_deg": float(math.degrees(gamma[k])),
                "psi0_deg": float(math.degrees(np.angle(rho[k]))),
                "abs_E0": float(abs(E[k])),
                "abs_s_err0": float(abs(s_err[k])),
                "abs_n0": float(abs(n_k[k])),
                "abs_h0": float(abs(h_k[k])),
                "fence_clearance_m": float(clearance[k]),
                "feasible": not reasons,
                "reasons": reasons,
            }
        )
    warnings += gains_scaling(problem)["warnings"]
    V0 = None
    bounds = None
    if all(a["feasible"] for a in agents):
        V0 = float(lyapunov_V(problem.law, rho, s, gamma))
        if math.isfinite(V0):
            bounds = post_design_bounds(problem.law, V0)
    return FeasibilityReport(not violations, violations, warnings, agents, V0, bounds)
