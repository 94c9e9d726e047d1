"""Many independent scenarios in one call, in parallel over cores.

>>> from mobius_formation.batch import simulate_batch          # doctest: +SKIP
>>> res = simulate_batch(problems, rtol=1e-8)                  # doctest: +SKIP
>>> res.summaries[0]["min_D_ratio"], res.status                 # doctest: +SKIP

Each scenario runs a compiled engine to completion -- by default the barrier-safe Radau IIA
(``method="radau-numba"``, :mod:`mobius_formation.engines.radau_numba`, the algorithm of the
reference engine), or the Rosenbrock engine (``method="rosenbrock"``,
:mod:`mobius_formation.engines.rosenbrock`) -- with barrier rejection and in-engine
diagnostics; the scenarios are distributed over threads with numba's ``prange``.  Problems
may differ in initial state, gains, geometry, graph, size and horizon: they are grouped by
(graph, horizon, samples, plane) and each group is one parallel call.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field

import numpy as np

from .dynamics import margins_original, margins_transformed
from .engines import _kernels as kn
from .engines import _radau_kernels as rk
from .engines.radau_numba import uses_full_jacobian
from .lyapunov import V_rounding_usual_coordinates
from .planes import normalised_to_physical_state, to_original, to_transformed
from .problem import Problem
from .simulate import CHART_HANDOFF

__all__ = ["BatchResult", "simulate_batch"]


@dataclass
class BatchResult:
    """Per-scenario outcomes of :func:`simulate_batch`, in the order of the input.

    Attributes
    ----------
    summaries : list of dict
        One per scenario: ``status`` (as :class:`~mobius_formation.SimulationResult`),
        ``t_reached`` [s], ``min_D_ratio`` (``min_k D_k/delta_T^2`` over every accepted
        step), ``min_D_time`` [s], ``min_D_agent``, ``max_speed_error_ratio``,
        ``min_fence_clearance_m`` [m], ``min_fence_clearance_time`` [s],
        ``min_fence_clearance_agent``, ``V_initial``, ``V_final``, ``max_V_increase``,
        ``lyapunov_nonincreasing``, ``n_steps``, ``n_rejected_barrier``, ``n_rejected_error``,
        ``rhs_evaluations``, ``stop_time``, ``stop_agent``, ``final_order_parameter`` (``|q|``)
        and ``final_max_orbit_error_m`` [m].
    final_states : list of ndarray (N, 4)
        Physical ``x, y`` [m], ``v`` [m/s], ``theta`` [rad] at ``t_reached``.
    trajectories : list of ndarray (S, N, 4) or None
        Physical states at the sample times (only with ``trajectories=True``; rows after
        ``t_reached`` are undefined for runs that stopped early).
    t : list of ndarray (S,)
        Sample times of each scenario [s].
    wall_time_s : float
    """

    summaries: list[dict]
    final_states: list[np.ndarray]
    trajectories: list[np.ndarray] | None
    t: list[np.ndarray]
    wall_time_s: float = 0.0
    info: dict = field(default_factory=dict)

    @property
    def status(self) -> list[str]:
        """Status of each scenario."""
        return [s["status"] for s in self.summaries]

    def column(self, name: str) -> np.ndarray:
        """One summary field for all scenarios, as an array."""
        return np.array([s[name] for s in self.summaries])


def _y0(problem: Problem) -> np.ndarray:
    geom = problem.geometry
    r0, v0, th0 = problem.initial_normalised()
    if problem.plane == "transformed":
        rho0, s0, g0 = to_transformed(geom, r0, v0, th0)
        return np.column_stack([rho0.real, rho0.imag, s0, g0]).ravel()
    return np.column_stack([r0.real, r0.imag, v0, th0]).ravel()


def _physical(problem: Problem, Y: np.ndarray) -> np.ndarray:
    """(..., N, 4) normalised states of ``problem.plane`` -> physical (x, y, v, theta)."""
    geom = problem.geometry
    if problem.plane == "transformed":
        r, v, th = to_original(geom, Y[..., 0] + 1j * Y[..., 1], Y[..., 2], Y[..., 3])
    else:
        r, v, th = Y[..., 0] + 1j * Y[..., 1], Y[..., 2], Y[..., 3]
    x, y, vp, thp = normalised_to_physical_state(geom, r, v, th)
    return np.stack([x, y, vp, thp], axis=-1)


def simulate_batch(
    problems: list[Problem],
    *,
    rtol: float = 1e-8,
    atol: float | None = None,
    resolution_floor: float = 1e-12,
    trajectories: bool = False,
    h_max: float = math.inf,
    threads: int | None = None,
    margin_control: bool = False,
    scheme: str = "rodas5p",
    method: str = "radau-numba",
    barrier_chart: bool = True,
) -> BatchResult:
    """Simulate independent problems in parallel with the compiled engine.

    Parameters
    ----------
    problems : list of Problem
    rtol : float
        Relative tolerance of the local error (RMS norm).  On the paper's scenarios
        ``rtol = 1e-8`` gives final-state errors of about ``1e-6`` (see
        ``docs/performance.md``).
    atol : float or None
        Absolute tolerance (normalised units); default ``1e-3 * rtol``.
    resolution_floor : float
        Stop a scenario with ``barrier_resolution_lost`` when ``min_k D_k/delta_T^2`` falls
        below it.
    trajectories : bool
        Also return the sampled trajectories (memory ``B * S * N * 4 * 8`` bytes).
    h_max : float
        Largest step [s].
    threads : int or None
        Number of threads (default: numba's, i.e. all cores).
    margin_control, scheme
        Options of the Rosenbrock engine (``method="rosenbrock"`` only).
    method : {"radau-numba", "rosenbrock"}
        Compiled engine.  ``"radau-numba"`` (full-Jacobian LU for ``4N <= DENSE_MAX``,
        block-diagonal Newton matrices above) ignores ``h_max``.
    barrier_chart : bool
        Continue every scenario whose margin falls below ``CHART_HANDOFF`` (1e-8) in the
        compiled barrier-chart engine (``chart-numba``, :mod:`.engines.chart_numba`), as
        :func:`mobius_formation.simulate` does, instead of stopping it at
        ``resolution_floor``; these continuations run on ``threads`` Python threads (the
        compiled loop releases the GIL).  Their summaries gain ``handoff_time`` and
        ``min_log10_D_ratio``.

    Returns
    -------
    BatchResult
    """
    import numba

    wall0 = _time.perf_counter()
    if method not in ("radau-numba", "rosenbrock"):
        raise ValueError(f"method: expected 'radau-numba' or 'rosenbrock', got {method!r}")
    tg, ta, tc, tp = kn.scheme_arrays(scheme)
    if atol is None:
        atol = 1e-3 * rtol
    old_threads = numba.get_num_threads()
    if threads is not None:
        numba.set_num_threads(int(threads))
    groups: dict[tuple, list[int]] = {}
    for i, p in enumerate(problems):
        key = (p.n, p.graph.edges.tobytes(), float(p.t_final), int(p.samples), p.plane)
        groups.setdefault(key, []).append(i)
    nprob = len(problems)
    summaries: list[dict] = [None] * nprob  # type: ignore[list-item]
    finals: list[np.ndarray] = [None] * nprob  # type: ignore[list-item]
    trajs: list[np.ndarray] | None = [None] * nprob if trajectories else None  # type: ignore
    times: list[np.ndarray] = [None] * nprob  # type: ignore[list-item]
    try:
        for key, idx in groups.items():
            n, _, t_final, samples, plane = key
            p0 = problems[idx[0]]
            ts = np.linspace(0.0, t_final, samples)
            pars = np.stack([kn.pack_params(problems[i].law, plane) for i in idx])
            y0s = np.stack([_y0(problems[i]) for i in idx])
            indptr = np.ascontiguousarray(p0.graph.indptr, dtype=np.int64)
            indices = np.ascontiguousarray(p0.graph.indices, dtype=np.int64)
            B = len(idx)
            floor = max(resolution_floor, CHART_HANDOFF) if barrier_chart else resolution_floor
            summ = np.zeros((B, len(kn.BATCH_COLS)))
            yf = np.zeros((B, 4 * n))
            traj = np.zeros((B, samples if trajectories else 1, 4 * n))
            if method == "radau-numba":
                rk.batch_run_radau(
                    pars,
                    y0s,
                    indptr,
                    indices,
                    ts,
                    rtol,
                    atol,
                    floor,
                    uses_full_jacobian(n),
                    trajectories,
                    summ,
                    yf,
                    traj,
                )
            else:
                kn.batch_run(
                    pars,
                    y0s,
                    indptr,
                    indices,
                    ts,
                    rtol,
                    atol,
                    floor,
                    h_max,
                    trajectories,
                    summ,
                    yf,
                    traj,
                    margin_control,
                    tg,
                    ta,
                    tc,
                    tp,
                )
            lost = [b for b in range(B) if int(summ[b, 0]) == 2] if barrier_chart else []
            charts = _chart_continuations(
                problems,
                idx,
                lost,
                summ,
                yf,
                ts,
                rtol,
                atol,
                resolution_floor,
                plane,
                threads or old_threads,
            )
            for b, i in enumerate(idx):
                summaries[i] = _summary(problems[i], summ[b], yf[b])
                if b in charts:
                    _merge_chart(
                        summaries[i], charts[b], problems[i], yf[b], traj[b], ts, trajectories
                    )
                finals[i] = _physical(problems[i], yf[b].reshape(n, 4))
                times[i] = ts
                if trajectories:
                    trajs[i] = _physical(problems[i], traj[b].reshape(samples, n, 4))
    finally:
        if threads is not None:
            numba.set_num_threads(old_threads)
    return BatchResult(
        summaries,
        finals,
        trajs,
        times,
        _time.perf_counter() - wall0,
        {
            "method": method,
            "rtol": rtol,
            "atol": atol,
            "resolution_floor": resolution_floor,
            "threads": threads or old_threads,
            "barrier_chart": barrier_chart,
        },
    )


def _chart_continuations(
    problems, idx, lost, summ, yf, ts, rtol, atol, floor, plane, threads
) -> dict:
    """Continue the scenarios ``lost`` (indices into ``idx``) with ``chart-numba`` from
    their last accepted state, in threads; scenarios with ``4N > DENSE_MAX`` (where
    chart-numba's block-diagonal Newton ignores the O(1/eps) coupling of chart agents and can
    fail) with ``multirate``, one after the other (it is parallel inside).  Returns
    ``{b: EngineRun}``."""
    if not lost:
        return {}
    from concurrent.futures import ThreadPoolExecutor

    from .engines.chart_numba import integrate_chart_numba
    from .engines.multirate import integrate_multirate

    def one(b, engine=integrate_chart_numba):
        t0 = float(summ[b, 1])
        t2 = np.concatenate([[t0], ts[ts > t0]])
        return b, engine(
            problems[idx[b]].law,
            plane,
            yf[b].copy(),
            t2,
            rtol=rtol,
            atol=atol,
            resolution_floor=floor,
        )

    small = [b for b in lost if uses_full_jacobian(problems[idx[b]].n)]
    out = dict(one(b, integrate_multirate) for b in lost if b not in small)
    if small:
        with ThreadPoolExecutor(max_workers=max(1, min(int(threads), len(small)))) as ex:
            out.update(ex.map(one, small))
    return out


def _merge_chart(
    out: dict,
    run,
    problem: Problem,
    yf: np.ndarray,
    traj: np.ndarray,
    ts: np.ndarray,
    trajectories: bool,
) -> None:
    """Merge a chart continuation ``run`` into the summary ``out``, the final state ``yf``
    and (``trajectories``) the samples ``traj`` of the scenario, in place."""
    from .engines import _chart_kernels as ck
    from .engines.chart_numba import pack_chart_params

    law, geom, n = problem.law, problem.geometry, problem.n
    t0 = out["t_reached"]
    out["handoff_time"] = t0
    min_log = float(run.info["min_log_D_ratio"])
    if out["min_D_ratio"] > 0 and math.log(out["min_D_ratio"]) < min_log:
        min_log = math.log(out["min_D_ratio"])
    else:
        out["min_D_ratio"], out["min_D_time"] = run.min_D_ratio, run.min_D_time
        out["min_D_agent"] = run.min_D_agent
    out["min_log10_D_ratio"] = min_log / math.log(10.0)
    out["max_E_ratio"] = math.sqrt(max(0.0, 1.0 - out["min_D_ratio"]))
    out["max_speed_error_ratio"] = max(out["max_speed_error_ratio"], run.max_speed_error_ratio)
    if run.min_fence_clearance_m < out["min_fence_clearance_m"]:
        out["min_fence_clearance_m"] = run.min_fence_clearance_m
        out["min_fence_clearance_time"] = run.min_fence_clearance_time
        out["min_fence_clearance_agent"] = run.min_fence_clearance_agent
    jump = run.V_initial - out["V_final"]
    # plus the rounding of the first engine's V at the hand-over state (simulate's seam rule)
    Yh = yf.reshape(n, 4)
    margins = margins_original if problem.plane == "original" else margins_transformed
    tol = 10.0 * run.info["rtol"] * max(1.0, abs(out["V_initial"])) + V_rounding_usual_coordinates(
        law, margins(law, Yh.ravel())[0]
    )
    out["max_V_increase"] = max(out["max_V_increase"], run.max_V_increase, jump)
    out["lyapunov_nonincreasing"] = (
        out["lyapunov_nonincreasing"] and run.lyapunov_nonincreasing and jump <= tol
    )
    out["V_final"] = run.V_final
    out["n_steps"] += run.n_steps
    out["n_rejected_barrier"] += run.n_rejected_barrier
    out["n_rejected_error"] += int(run.info.get("n_rejected_error", 0))
    out["rhs_evaluations"] += run.nfev
    out["status"] = run.status
    out["success"] = run.status == "success"
    out["t_reached"] = run.t_last
    out["stop_time"] = run.stop_time if run.status == "barrier_resolution_lost" else None
    out["stop_agent"] = run.stop_agent if run.status == "barrier_resolution_lost" else None
    # final state: the last mixed state, in the scenario's plane
    md = run.info["final_modes"]
    par = pack_chart_params(law)
    yo = np.empty((1, 4 * n))
    dummy = np.empty((1, n))
    ck.sample_terms(
        run.info["final_mixed_state"][None, :],
        md.mode[None, :],
        md.branch[None, :],
        par,
        np.ascontiguousarray(law.graph.indptr, np.int64),
        np.ascontiguousarray(law.graph.indices, np.int64),
        yo,
        dummy,
        dummy.copy(),
        dummy.copy(),
    )
    Yo = yo.reshape(n, 4)
    if problem.plane == "original":
        r, v, th = to_original(geom, Yo[:, 0] + 1j * Yo[:, 1], Yo[:, 2], Yo[:, 3])
        Yo = np.column_stack([r.real, r.imag, v, th])
    yf[:] = Yo.ravel()
    gamma = np.angle(np.exp(1j * yo.reshape(n, 4)[:, 3]))
    phys = _physical(problem, Yo)
    p = phys[:, 0] + 1j * phys[:, 1]
    out["final_order_parameter"] = float(abs(np.exp(1j * gamma).mean()))
    out["final_max_orbit_error_m"] = float(
        np.abs(np.abs(p - geom.orbit_center) - geom.orbit_radius).max()
    )
    if trajectories and run.n_out > 1:
        first = int(np.searchsorted(ts, t0, side="right"))
        traj[first : first + run.n_out - 1] = run.ys[1:]


def _summary(problem: Problem, row: np.ndarray, yf: np.ndarray) -> dict:
    cols = dict(zip(kn.BATCH_COLS, row.tolist(), strict=True))
    code = int(cols["status"])
    status = kn.STATUS_NAMES.get(code, "step_failed")
    if status == "initial_state_outside_domain":
        status = "step_failed"
    geom = problem.geometry
    n = problem.n
    phys = _physical(problem, yf.reshape(n, 4))
    p = phys[:, 0] + 1j * phys[:, 1]
    orbit_err = np.abs(np.abs(p - geom.orbit_center) - geom.orbit_radius)
    Y = yf.reshape(n, 4)
    if problem.plane == "transformed":
        gamma = Y[:, 3]
    else:
        gamma = Y[:, 3] + np.angle(geom.f_prime(Y[:, 0] + 1j * Y[:, 1]))
    q = np.exp(1j * gamma).mean()
    out = {
        "status": status,
        "success": status == "success",
        "scenario": problem.name,
        "t_reached": cols["t_reached"],
        "min_D_ratio": cols["min_D_ratio"],
        "max_E_ratio": math.sqrt(max(0.0, 1.0 - cols["min_D_ratio"])),
        "min_D_time": cols["min_D_time"],
        "min_D_agent": int(cols["min_D_agent"]),
        "max_speed_error_ratio": cols["max_speed_error_ratio"],
        "min_fence_clearance_m": cols["min_fence_clearance_m"],
        "min_fence_clearance_time": cols["min_fence_clearance_time"],
        "min_fence_clearance_agent": int(cols["min_fence_clearance_agent"]),
        "V_initial": cols["V_initial"],
        "V_final": cols["V_final"],
        "max_V_increase": cols["max_V_increase"],
        "lyapunov_nonincreasing": bool(cols["lyapunov_nonincreasing"]),
        "n_steps": int(cols["n_steps"]),
        "n_rejected_barrier": int(cols["n_rejected_barrier"]),
        "n_rejected_error": int(cols["n_rejected_error"]),
        "rhs_evaluations": int(cols["nfev"]),
        "stop_time": None if status != "barrier_resolution_lost" else cols["stop_time"],
        "stop_agent": None if status != "barrier_resolution_lost" else int(cols["stop_agent"]),
        "final_order_parameter": float(abs(q)),
        "final_max_orbit_error_m": float(orbit_err.max()),
    }
    return out
