"""One method on one scenario: :class:`BaselineRun` and the metrics every run is summarised by
(:func:`run_metrics`: closest approach to the fence, time to converge, peak inputs, control
effort), and the runs themselves: the paper's controller and the concentric design through
:func:`~mobius_formation.sim.simulate.simulate` (:func:`run_paper`, :func:`run_concentric`),
the SPL law through ``solve_ivp`` (:func:`run_spl`) and the CBF-QP filter sampled-data with
exact zero-order-hold motion in between (:func:`run_cbf`, :func:`unicycle_zoh_step`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from mobius_formation.design.baselines.cbf import CBFParams, _cbf_controls, _fence_sign
from mobius_formation.design.baselines.concentric import concentric_area_lost, concentric_problem
from mobius_formation.design.baselines.spl import SPLGains, spl_controls
from mobius_formation.model.geometry import Geometry
from mobius_formation.model.problem import Problem

__all__ = [
    "METHODS",
    "LABELS",
    "BaselineRun",
    "unicycle_zoh_step",
    "run_metrics",
    "run_paper",
    "run_spl",
    "run_concentric",
    "run_cbf",
]

#: The methods :func:`compare` knows, in table order.
METHODS: tuple[str, ...] = ("paper", "spl", "concentric", "cbf")

LABELS = {
    "paper": "paper (Möbius + BLF)",
    "spl": "SPL, unconstrained",
    "concentric": "concentric BLF (shrunk fence)",
    "cbf": "SPL + CBF-QP filter",
}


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
