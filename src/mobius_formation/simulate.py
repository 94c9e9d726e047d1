"""Barrier-safe simulation: one entry point, :func:`simulate`, and its :class:`SimulationResult`.

The closed loop is stiff near the barrier (the largest Jacobian eigenvalue is about
``-1/D_k``), so it is integrated with an implicit, L-stable method and the analytic Jacobian
(:mod:`mobius_formation.dynamics`).  Every trial state with ``D_k <= 0`` or
``|s~_k| >= delta_S`` is rejected (:class:`~mobius_formation.engines.radau.BarrierRadau`).
When ``D_k / delta_T^2`` falls below what double precision resolves in these coordinates
(``resolution_floor``, default ``1e-12``: ``kappa1 m_k / D_k`` has lost its digits) the run
stops with status ``barrier_resolution_lost``, naming the time and the agent.
"""

from __future__ import annotations

import functools
import math
import sys
import time as _time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from .control import (
    controls_original_plane,
    controls_original_plane_theorem3,
    error_transformed_plane,
    transformed_terms,
)
from .convergence import orbit_period, time_to_converge
from .dynamics import margins_original, margins_transformed
from .engines.radau_numba import DENSE_MAX, uses_full_jacobian
from .feasibility import FeasibilityReport, check_feasibility
from .lyapunov import V_rounding_usual_coordinates, lyapunov_V, shifted_order_parameter
from .planes import normalised_to_physical_state, to_original, to_transformed
from .problem import Problem

__all__ = [
    "simulate",
    "SimulationResult",
    "Diagnostics",
    "InfeasibleProblemError",
    "CHART_HANDOFF",
    "AUTO_MULTIRATE_MIN_AGENTS",
]

#: Margin D/delta_T^2 at which a run is handed over to the barrier-chart engine.
CHART_HANDOFF = 1e-8

#: ``method="auto"`` uses ``multirate`` from this many agents on, ``radau-numba`` below: where
#: ``radau-numba``/``chart-numba`` would leave the full-Jacobian LU (``4N > DENSE_MAX``) for
#: the block-diagonal Newton, which ignores the neighbour coupling, and that coupling is
#: ``O(1/eps)`` for an agent in its barrier chart (Newton then fails; see
#: ``docs/performance.md``).
AUTO_MULTIRATE_MIN_AGENTS = DENSE_MAX // 4 + 1

Status = Literal["success", "barrier_resolution_lost", "step_failed", "wall_time_exceeded"]


class InfeasibleProblemError(ValueError):
    """The problem breaks a hypothesis of the theorems; ``report`` lists every violation."""

    def __init__(self, report: FeasibilityReport):
        self.report = report
        lines = "\n  ".join(report.violations)
        super().__init__(f"the scenario breaks a hypothesis of the theorems:\n  {lines}")


@dataclass
class Diagnostics:
    """What a run shows about its own trustworthiness (all over *every accepted step*).

    Attributes
    ----------
    max_E_ratio : float
        ``max_k |E_k| / delta_T``: closest approach to the barrier (``< 1`` always).
    min_D_ratio : float
        ``min_k D_k / delta_T^2 = 1 - |E_k|^2/delta_T^2`` (more resolution than the above).
    min_D_time, min_D_agent : float, int
        When and for which agent (0-based) ``min_D_ratio`` occurred.
    min_log10_D_ratio : float
        ``log10(min_D_ratio)``, exact even where ``min_D_ratio`` is below 1e-300.
    min_barrier_gap : float
        ``1 - max |E_k|/delta_T`` (closest approach as a relative gap, without cancellation).
    chart_switches : list of dict
        Barrier-chart entries and exits (time, agent, margin), if the chart engine ran.
    handoff : dict or None
        Where a run was handed over to the barrier-chart engine.
    min_fence_clearance_m : float
        Smallest distance to ``C'`` [m] (positive: inside the permitted region).
    min_fence_clearance_time, min_fence_clearance_agent : float, int
    max_speed_error_ratio : float
        ``max_k |s~_k| / delta_S`` (``< 1`` always).
    lyapunov_nonincreasing : bool
        ``V`` never increased between accepted steps by more than ``lyapunov_tolerance``
        (at a hand-over to the barrier chart, plus the rounding of the first engine's ``V``
        there, ``2 eps kappa1 sum_k delta_T^2/D_k``; both are in ``handoff``).
    max_lyapunov_increase : float
        Largest increase of ``V`` between consecutive accepted steps (0 if none).
    lyapunov_tolerance : float
    V_initial, V_final : float
    final_order_parameter : float
        ``|q|`` at the last sample.
    final_max_orbit_error_m : float
        ``max_k | |p_k - c_d| - r_d |`` at the last sample [m].
    final_max_error_e_m : float
        ``max_k |e_k|`` (``error_primary``, physical) at the last sample [m].
    time_to_converge : float or None
        First sample time from which, at every later sample to the end of the run, the orbit
        error is at most ``orbit_tol_m`` and ``|q|`` within ``q_tol`` of its target (1 or 0),
        reported only when that has held for at least one orbit period ``2 pi |sigma| / s_d``
        (:func:`mobius_formation.convergence.time_to_converge`); ``None`` otherwise.
    convergence_note : str
        Why ``time_to_converge`` is ``None`` (not converged, or not yet known); empty if known.
    n_steps, n_rejected_barrier : int
        Accepted steps; trial steps rejected because they left the barrier's domain.
    rhs_evaluations, jacobian_evaluations, lu_decompositions : int
    wall_time_s : float
    """

    max_E_ratio: float = 0.0
    min_D_ratio: float = 1.0
    min_D_time: float = 0.0
    min_D_agent: int = 0
    min_fence_clearance_m: float = math.inf
    min_fence_clearance_time: float = 0.0
    min_fence_clearance_agent: int = 0
    max_speed_error_ratio: float = 0.0
    lyapunov_nonincreasing: bool = True
    max_lyapunov_increase: float = 0.0
    lyapunov_tolerance: float = 0.0
    V_initial: float = math.nan
    V_final: float = math.nan
    final_order_parameter: float = math.nan
    final_max_orbit_error_m: float = math.nan
    final_max_error_e_m: float = math.nan
    time_to_converge: float | None = None
    convergence_note: str = ""
    orbit_tol_m: float = 0.0
    q_tol: float = 0.0
    min_log10_D_ratio: float = 0.0
    min_barrier_gap: float = 1.0
    chart_switches: list = field(default_factory=list)
    handoff: dict | None = None
    n_steps: int = 0
    n_rejected_barrier: int = 0
    rhs_evaluations: int = 0
    jacobian_evaluations: int = 0
    lu_decompositions: int = 0
    wall_time_s: float = 0.0


@dataclass
class SimulationResult:
    """Outcome of :func:`simulate` (modelled on ``scipy.integrate.solve_ivp``'s result).

    Sample arrays are time-major, shape ``(T,)`` or ``(T, N)``; ``T`` is the number of
    samples reached (fewer than requested if the run stopped early).

    Attributes
    ----------
    status : {"success", "barrier_resolution_lost", "step_failed", "wall_time_exceeded"}
    success : bool
        ``status == "success"``: ``t_final`` reached.
    message : str
        Human-readable account, including the closest approach to the barrier.
    problem : Problem
    t : ndarray (T,)
        Sample times [s].
    x, y, v, theta, u, omega : ndarray (T, N)
        Physical frame: metres, m/s, rad, m/s^2, rad/s.
    rho, s, gamma, nu, Omega : ndarray (T, N)
        Transformed plane of the normalised frame (``rho`` complex).
    E_abs : ndarray (T, N)
        ``|E_k|`` (``error_transformed_plane``).
    barrier_gap : ndarray (T, N)
        ``1 - |E_k|/delta_T``, from the barrier chart where an agent was in it (so it keeps
        its relative precision far below 1e-16), else from ``E_abs``.
    step_t, step_min_D_ratio, step_log_D_ratio : ndarray
        Every accepted step: time, ``min_k D_k/delta_T^2`` and its natural log.
    V : ndarray (T,)
        Lyapunov function (``V_s`` or ``V_b``).
    q : ndarray (T,)
        Phase-shifted order parameter (complex).
    diagnostics : Diagnostics
    stop_time, stop_agent : float or None, int or None
        Where a ``barrier_resolution_lost`` stop happened.
    engine : dict
        Method and tolerances used.
    """

    status: Status
    message: str
    problem: Problem
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    v: np.ndarray
    theta: np.ndarray
    u: np.ndarray
    omega: np.ndarray
    rho: np.ndarray
    s: np.ndarray
    gamma: np.ndarray
    nu: np.ndarray
    Omega: np.ndarray
    E_abs: np.ndarray
    V: np.ndarray
    q: np.ndarray
    diagnostics: Diagnostics
    engine: dict = field(default_factory=dict)
    stop_time: float | None = None
    stop_agent: int | None = None
    step_t: np.ndarray | None = None
    step_min_D_ratio: np.ndarray | None = None
    step_log_D_ratio: np.ndarray | None = None
    barrier_gap: np.ndarray | None = None

    @property
    def success(self) -> bool:
        return self.status == "success"

    def plot(self, out_dir=None, **kwargs):
        """The paper's figure set (:func:`mobius_formation.plotting.plot_result`)."""
        from .plotting import plot_result

        return plot_result(self, out_dir, **kwargs)

    def to_xarray(self):
        """The samples as an ``xarray.Dataset`` (dims ``time`` x ``agent``, with units)."""
        from .results import to_xarray

        return to_xarray(self)

    def to_pandas(self):
        """The samples as a long-format ``pandas.DataFrame`` (columns of trajectory.csv)."""
        from .results import to_pandas

        return to_pandas(self)

    def summary(self) -> dict[str, Any]:
        """Plain-data summary (the content of ``summary.json``)."""
        d = self.diagnostics
        geom = self.problem.geometry
        return {
            "status": self.status,
            "success": self.success,
            "message": self.message,
            "scenario": self.problem.name,
            "n_agents": self.problem.n,
            "pattern": self.problem.pattern,
            "plane": self.problem.plane,
            "alpha": geom.alpha,
            "sigma": geom.sigma,
            "lambda": geom.lam,
            "mu": geom.mu,
            "delta_T": geom.delta_T,
            "t_final": self.problem.t_final,
            "t_reached": float(self.t[-1]) if self.t.size else 0.0,
            "stop_time": self.stop_time,
            "stop_agent": self.stop_agent,
            "max_E_ratio": d.max_E_ratio,
            "min_D_ratio": d.min_D_ratio,
            "min_D_time": d.min_D_time,
            "min_D_agent": d.min_D_agent,
            "min_log10_D_ratio": d.min_log10_D_ratio,
            "min_barrier_gap": d.min_barrier_gap,
            "chart_switches": d.chart_switches,
            "handoff": d.handoff,
            "max_speed_error_ratio": d.max_speed_error_ratio,
            "min_fence_clearance_m": d.min_fence_clearance_m,
            "min_fence_clearance_time": d.min_fence_clearance_time,
            "min_fence_clearance_agent": d.min_fence_clearance_agent,
            "lyapunov_nonincreasing": d.lyapunov_nonincreasing,
            "max_lyapunov_increase": d.max_lyapunov_increase,
            "lyapunov_tolerance": d.lyapunov_tolerance,
            "V_initial": d.V_initial,
            "V_final": d.V_final,
            "final_order_parameter": d.final_order_parameter,
            "final_max_orbit_error_m": d.final_max_orbit_error_m,
            "final_max_error_e_m": d.final_max_error_e_m,
            "time_to_converge": d.time_to_converge,
            "convergence_note": d.convergence_note,
            "convergence_criteria": {"orbit_tol_m": d.orbit_tol_m, "q_tol": d.q_tol},
            "n_steps": d.n_steps,
            "n_rejected_barrier": d.n_rejected_barrier,
            "rhs_evaluations": d.rhs_evaluations,
            "jacobian_evaluations": d.jacobian_evaluations,
            "lu_decompositions": d.lu_decompositions,
            "wall_time_s": d.wall_time_s,
            "engine": self.engine,
        }


def _progress_bar(enabled: bool | None, total: float):
    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(
        total=total,
        unit="s(sim)",
        desc="simulating",
        leave=False,
        bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} s [{elapsed}<{remaining}]",
    )


def simulate(
    problem: Problem,
    *,
    method: str = "auto",
    rtol: float = 1e-9,
    atol: float = 1e-12,
    resolution_floor: float = 1e-12,
    check: bool = True,
    progress: bool | None = None,
    max_wall_time: float | None = None,
    orbit_tol: float = 0.05,
    q_tol: float = 0.01,
    barrier_chart: bool = True,
) -> SimulationResult:
    """Simulate the closed loop of the paper, barrier-safely.

    Parameters
    ----------
    problem : Problem
        ``problem.plane`` selects the model integrated: ``"original"`` (``model_actual_plane``
        under ``u_k_original_plane``, ``omega_k_original_plane``; the paper's way) or
        ``"transformed"`` (``model_transformed_plane`` under Theorem 1's laws).
    method : str
        Engine name (``mobius_formation.engines.ENGINES``): ``"radau"`` is barrier-safe
        Radau IIA (order 5) with the analytic Jacobian, the reference; ``"radau-numba"`` the
        same compiled; ``"multirate"`` gives every agent its own step size (for swarms, where
        one agent near its barrier would otherwise set everyone's step).  ``"auto"``
        (default): ``"multirate"`` from ``AUTO_MULTIRATE_MIN_AGENTS`` agents on, else
        ``"radau-numba"``; ``result.engine["method"]`` records the choice.
    rtol, atol : float
        Local error tolerances (normalised units).  The defaults make the samples a true
        solution to about 1e-7 on the paper's scenarios.
    resolution_floor : float
        Stop with ``barrier_resolution_lost`` when some ``D_k/delta_T^2`` falls below this.
    check : bool
        Refuse (``InfeasibleProblemError``) problems that break a hypothesis of the theorems.
    progress : bool or None
        Show a progress bar (``None``: when stderr is a terminal).
    max_wall_time : float or None
        Stop with ``wall_time_exceeded`` after this many seconds.
    orbit_tol : float
        Convergence tolerance on the orbit error ``| |p - c_d| - r_d |``, as a fraction of
        ``r_d``.
    q_tol : float
        Convergence tolerance on ``|q|`` (target 1 for synchronisation, 0 for balancing).
    barrier_chart : bool
        When some margin ``D_k/delta_T^2`` falls below ``CHART_HANDOFF`` (1e-8, where the
        usual coordinates still carry ~8 digits of it), continue the run with the ``chart``
        engine (:mod:`mobius_formation.engines.chart_radau`), whose per-agent barrier charts
        resolve margins far below 1e-16.  With ``False`` such a run stops with
        ``barrier_resolution_lost`` at ``resolution_floor``.  (``multirate`` switches each
        agent into its chart itself; ``False`` turns that off.)

    Returns
    -------
    SimulationResult
    """
    from .engines import ENGINES

    for name, val, hi in (
        ("rtol", rtol, 0.1),
        ("atol", atol, 0.1),
        ("resolution_floor", resolution_floor, 1.0),
    ):
        if not (isinstance(val, int | float) and math.isfinite(val) and 0 < val < hi):
            raise ValueError(f"{name}: must be a number in (0, {hi}), got {val!r}")
    key = method.lower() if isinstance(method, str) else method
    if key == "auto":
        key = "radau-numba" if uses_full_jacobian(problem.graph.n) else "multirate"
    elif key not in ENGINES:
        raise ValueError(
            f"method: unknown engine {method!r}; available: {sorted(ENGINES) + ['auto']}"
        )
    if check:
        report = check_feasibility(problem)
        if not report.ok:
            raise InfeasibleProblemError(report)
    wall0 = _time.perf_counter()
    law = problem.law
    geom = problem.geometry
    r0, v0, th0 = problem.initial_normalised()
    transformed = problem.plane == "transformed"
    if transformed:
        rho0, s0, g0 = to_transformed(geom, r0, v0, th0)
        y0 = np.column_stack([rho0.real, rho0.imag, s0, g0]).ravel()
    else:
        y0 = np.column_stack([r0.real, r0.imag, v0, th0]).ravel()
    t_samples = np.linspace(0.0, problem.t_final, problem.samples)
    bar = _progress_bar(progress, problem.t_final)
    use_chart = barrier_chart and key != "chart"
    engine = ENGINES[key]
    if key == "multirate" and not barrier_chart:  # per-agent charts off: never enter
        engine = functools.partial(engine, enter=-1.0)
    try:
        run = engine(
            law,
            problem.plane,
            y0,
            t_samples,
            rtol=rtol,
            atol=atol,
            resolution_floor=max(resolution_floor, CHART_HANDOFF)
            if use_chart
            else resolution_floor,
            progress=bar,
            max_wall_time=max_wall_time,
        )
        if use_chart and run.status == "barrier_resolution_lost":
            run = _continue_in_chart(
                law,
                problem.plane,
                y0,
                t_samples,
                run,
                rtol,
                atol,
                resolution_floor,
                bar,
                max_wall_time,
            )
    finally:
        if bar is not None:
            bar.close()
    diag = Diagnostics(orbit_tol_m=orbit_tol * geom.orbit_radius, q_tol=q_tol)
    diag.min_D_ratio, diag.min_D_time, diag.min_D_agent = (
        run.min_D_ratio,
        run.min_D_time,
        run.min_D_agent,
    )
    diag.max_E_ratio = math.sqrt(max(0.0, 1.0 - run.min_D_ratio))
    diag.min_fence_clearance_m = run.min_fence_clearance_m
    diag.min_fence_clearance_time = run.min_fence_clearance_time
    diag.min_fence_clearance_agent = run.min_fence_clearance_agent
    diag.max_speed_error_ratio = run.max_speed_error_ratio
    diag.lyapunov_nonincreasing = run.lyapunov_nonincreasing
    diag.max_lyapunov_increase = run.max_V_increase
    diag.lyapunov_tolerance = run.V_tolerance
    diag.V_initial, diag.V_final = run.V_initial, run.V_final
    diag.n_steps, diag.n_rejected_barrier = run.n_steps, run.n_rejected_barrier
    diag.rhs_evaluations, diag.jacobian_evaluations = run.nfev, run.njev
    diag.lu_decompositions = run.nlu

    res = _assemble_result(
        problem,
        law,
        t_samples[: run.n_out],
        run.ys,
        transformed,
        diag,
        run.info.get("sample_B"),
        run.info.get("sample_log_D_ratio"),
    )
    info = dict(run.info)
    sample_gap = info.pop("sample_gap", None)
    info.pop("sample_B", None)
    info.pop("final_modes", None)
    for key_ in ("sample_mixed", "sample_mode", "sample_branch"):
        info.pop(key_, None)
    info.pop("final_mixed_state", None)
    info.pop("sample_log_D_ratio", None)
    step_logD = info.pop("step_log_D_ratio", None)
    if sample_gap is not None:
        ok = np.isfinite(sample_gap)
        res.barrier_gap = np.where(ok, sample_gap, res.barrier_gap)
    res.step_log_D_ratio = (
        np.asarray(step_logD)
        if step_logD is not None
        else np.log(np.maximum(run.step_min_D, 1e-320))
    )
    diag.min_log10_D_ratio = float(
        info.get("min_log10_D_ratio", math.log10(max(run.min_D_ratio, 1e-320)))
    )
    # 1 - |E|/delta_T = 1 - sqrt(1 - D/delta_T^2), without cancellation
    dmin = 10.0**diag.min_log10_D_ratio
    diag.min_barrier_gap = dmin / (1.0 + math.sqrt(max(0.0, 1.0 - dmin)))
    diag.chart_switches = info.pop("chart_switches", [])
    diag.handoff = info.pop("handoff", None)
    res.engine = dict(
        info,
        method=key if diag.handoff is None else f"{key}+chart",
        rtol=rtol,
        atol=atol,
        resolution_floor=resolution_floor,
        plane=problem.plane,
    )
    res.status = run.status
    res.stop_time, res.stop_agent = run.stop_time, run.stop_agent
    res.step_t, res.step_min_D_ratio = run.step_t, run.step_min_D
    diag.wall_time_s = _time.perf_counter() - wall0
    res.message = _message(res, run.message)
    return res


def _continue_in_chart(law, plane, y0, t_samples, run, rtol, atol, floor, bar, max_wall_time):
    """Continue ``run`` (stopped at a small margin) with the barrier-chart engine and merge.

    A compiled first engine (``rhs == "numba"``) hands over to the compiled chart engine
    ``chart-numba`` when it is registered (to ``multirate`` when ``4N > DENSE_MAX``, where
    chart-numba would use its block-diagonal Newton); otherwise to the reference ``chart``.
    A run that already is a chart engine's is returned as it is.
    """
    from .engines import ENGINES
    from .engines.chart_radau import integrate_chart

    if run.info.get("integrated_plane") == "transformed+chart":  # already in charts
        return run
    engine = integrate_chart
    if run.info.get("rhs") == "numba" and "chart-numba" in ENGINES:
        engine = ENGINES["chart-numba"]
        if not uses_full_jacobian(y0.size // 4) and "multirate" in ENGINES:
            # chart-numba's block-diagonal Newton ignores the O(1/eps) coupling of chart
            # agents and can fail (step-size underflow); multirate treats it exactly
            engine = ENGINES["multirate"]
    if run.y_last is None or run.t_last is None:  # engine cannot hand over: start over
        return engine(
            law,
            plane,
            y0,
            t_samples,
            rtol=rtol,
            atol=atol,
            resolution_floor=floor,
            progress=None,
            max_wall_time=max_wall_time,
        )
    t0 = run.t_last
    rest = t_samples[t_samples > t0]
    ts = np.concatenate([[t0], rest])
    run2 = engine(
        law,
        plane,
        run.y_last,
        ts,
        rtol=rtol,
        atol=atol,
        resolution_floor=floor,
        progress=bar,
        max_wall_time=max_wall_time,
    )
    merged = run2
    merged.ys = np.concatenate([run.ys, run2.ys[1:]]) if run2.n_out > 1 else run.ys
    merged.n_out = merged.ys.shape[0]
    if run.min_D_ratio < run2.min_D_ratio:
        merged.min_D_ratio, merged.min_D_time, merged.min_D_agent = (
            run.min_D_ratio,
            run.min_D_time,
            run.min_D_agent,
        )
        merged.info["min_log_D_ratio"] = math.log(run.min_D_ratio)
        merged.info["min_log10_D_ratio"] = math.log10(run.min_D_ratio)
    if run.min_fence_clearance_m < run2.min_fence_clearance_m:
        merged.min_fence_clearance_m = run.min_fence_clearance_m
        merged.min_fence_clearance_time = run.min_fence_clearance_time
        merged.min_fence_clearance_agent = run.min_fence_clearance_agent
    merged.max_speed_error_ratio = max(run.max_speed_error_ratio, run2.max_speed_error_ratio)
    # The two V evaluations at the hand-over state: the chart's is accurate, the first
    # engine's carries the rounding of D_k = delta_T^2 - |E_k|^2 (about 4 eps delta_T^2, so
    # kappa1/2 * 4 eps / (D_k/delta_T^2) in V per agent), which the seam is allowed.
    jump = run2.V_initial - run.V_final
    margins = margins_transformed if plane == "transformed" else margins_original
    seam_rounding = V_rounding_usual_coordinates(law, margins(law, run.y_last)[0])
    merged.max_V_increase = max(run.max_V_increase, run2.max_V_increase, jump)
    merged.V_tolerance = run.V_tolerance
    merged.lyapunov_nonincreasing = (
        run.lyapunov_nonincreasing
        and run2.lyapunov_nonincreasing
        and jump <= run.V_tolerance + seam_rounding
    )
    merged.V_initial = run.V_initial
    merged.n_steps = run.n_steps + run2.n_steps
    merged.n_rejected_barrier = run.n_rejected_barrier + run2.n_rejected_barrier
    merged.nfev, merged.njev, merged.nlu = (
        run.nfev + run2.nfev,
        run.njev + run2.njev,
        run.nlu + run2.nlu,
    )
    merged.step_t = np.concatenate([run.step_t, run2.step_t[1:]])
    merged.step_min_D = np.concatenate([run.step_min_D, run2.step_min_D[1:]])
    merged.info["step_log_D_ratio"] = np.concatenate(
        [np.log(np.maximum(run.step_min_D, 1e-320)), run2.info["step_log_D_ratio"][1:]]
    )
    gap0 = np.full((run.n_out, y0.size // 4), np.nan)
    merged.info["sample_gap"] = np.concatenate([gap0, run2.info["sample_gap"][1:]])
    for key in ("sample_B", "sample_log_D_ratio"):
        merged.info[key] = np.concatenate([gap0, run2.info[key][1:]])
    for key in ("sample_mixed", "sample_mode", "sample_branch"):
        merged.info.pop(key, None)
    merged.info["handoff"] = {
        "engine": run.info.get("method"),
        "t": t0,
        "min_D_ratio_at_handoff": float(run.step_min_D[-1]),
        "V_jump": float(jump),
        "V_seam_rounding": seam_rounding,
    }
    merged.info["first_engine"] = {
        k: v for k, v in run.info.items() if not isinstance(v, np.ndarray)
    }
    return merged


def _assemble_result(
    problem, law, t, ys, transformed, diag, B=None, log_D=None
) -> SimulationResult:
    geom = problem.geometry
    T, n = t.size, problem.n
    Y = ys.reshape(T, n, 4)
    if transformed:
        rho = Y[..., 0] + 1j * Y[..., 1]
        s, gamma = Y[..., 2], Y[..., 3]
        r, v, th = to_original(geom, rho, s, gamma)
    else:
        r = Y[..., 0] + 1j * Y[..., 1]
        v, th = Y[..., 2], Y[..., 3]
        rho, s, gamma = to_transformed(geom, r, v, th)
    terms = transformed_terms(law, rho, s, gamma, B)
    ctrl = controls_original_plane_theorem3 if transformed else controls_original_plane
    u, om = ctrl(law, r, v, th, B)
    x, yy, vp, thp = normalised_to_physical_state(geom, r, v, th)
    E = error_transformed_plane(rho, gamma, geom.sigma)
    V = lyapunov_V(law, rho, s, gamma, log_D)
    q = shifted_order_parameter(gamma)
    p = x + 1j * yy
    dirs = 1.0 if geom.direction == "ccw" else -1.0
    e_phys = (p - geom.orbit_center) + dirs * 1j * geom.orbit_radius * np.exp(1j * thp)
    orbit_err = np.abs(np.abs(p - geom.orbit_center) - geom.orbit_radius)
    diag.final_order_parameter = float(np.abs(q[-1]))
    diag.final_max_orbit_error_m = float(orbit_err[-1].max())
    diag.final_max_error_e_m = float(np.abs(e_phys[-1]).max())
    target = 1.0 if problem.gains.K < 0 else 0.0
    verdict = time_to_converge(
        t,
        orbit_err,
        q,
        orbit_tol=diag.orbit_tol_m,
        q_tol=diag.q_tol,
        q_target=target,
        period=orbit_period(geom.sigma, problem.gains.s_d),
        t_final=problem.t_final,
    )
    diag.time_to_converge, diag.convergence_note = verdict.time, verdict.reason
    return SimulationResult(
        status="success",
        message="",
        problem=problem,
        t=t,
        x=x,
        y=yy,
        v=vp,
        theta=thp,
        u=u * geom.orbit_radius,
        omega=om,
        rho=rho,
        s=s,
        gamma=gamma,
        nu=terms.nu,
        Omega=terms.Omega,
        E_abs=np.abs(E),
        V=V,
        q=q,
        diagnostics=diag,
        barrier_gap=1.0 - np.abs(E) / geom.delta_T,
    )


def _message(res: SimulationResult, fail: str) -> str:
    d = res.diagnostics
    p = res.problem
    closest = (
        f"closest approach to the barrier: 1 - |E|/delta_T = {d.min_barrier_gap:.3g} "
        f"(D/delta_T^2 = 10^{d.min_log10_D_ratio:.2f}) for agent {d.min_D_agent} at "
        f"t = {d.min_D_time:.4g} s; smallest geofence clearance "
        f"{d.min_fence_clearance_m:.4g} m (agent {d.min_fence_clearance_agent}, "
        f"t = {d.min_fence_clearance_time:.4g} s)"
    )
    chart = ""
    if d.handoff is not None:
        chart = (
            f" The run continued in barrier charts from t = {d.handoff['t']:.4g} s "
            f"(margin {d.handoff['min_D_ratio_at_handoff']:.2g}), where the usual "
            "coordinates run out of digits."
        )
    if res.status == "success":
        conv = (
            f"converged by t = {d.time_to_converge:.4g} s"
            if d.time_to_converge is not None
            else f"{d.convergence_note or 'not converged within the horizon'} (criteria: orbit "
            f"error <= {d.orbit_tol_m:g} m, ||q| - target| <= {d.q_tol:g})"
        )
        return (
            f"reached t_final = {p.t_final:g} s; {conv}; final |q| = "
            f"{d.final_order_parameter:.6f}; final orbit error "
            f"{d.final_max_orbit_error_m:.3g} m; {closest}.{chart}"
        )
    if res.status == "barrier_resolution_lost" and "chart" in res.engine.get("method", ""):
        return (
            f"stopped at t = {res.stop_time:.6g} s (agent {res.stop_agent}): "
            f"{fail}. {closest}.{chart}"
        )
    if res.status == "barrier_resolution_lost":
        return (
            f"stopped at t = {res.stop_time:.6g} s: agent {res.stop_agent}'s barrier margin "
            f"D/delta_T^2 = {d.min_D_ratio:.3g} fell below the resolution floor "
            f"{res.engine['resolution_floor']:g}; in these coordinates double precision no "
            "longer resolves kappa1 m_k / D_k, so continuing would produce garbage. The "
            "trajectory up to this time is a true solution; the barrier was never crossed. "
            f"{closest}."
        )
    if res.status == "wall_time_exceeded":
        return f"stopped at t = {res.stop_time:.6g} s: wall-time limit reached; {closest}."
    return f"integration failed at t = {res.t[-1]:.6g} s: {fail}; {closest}."
