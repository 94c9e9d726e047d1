"""Multirate engine for large swarms, ``method="multirate"``: waveform relaxation over windows.

Why.  In one shared-step integrator (``radau-numba``, ``chart-numba``) the agent nearest its
barrier -- whose Jacobian eigenvalue is about ``-1/D_k`` -- sets the step size of the whole
swarm, so a step costs ``O(N)`` and a large swarm needs as many steps as its worst agent.
Here each agent gets its own step size.

How.  The closed loop couples agent ``k`` to the others only through
``S_k(t) = sum_{j in N(k)} e^{i gamma_j(t)}`` (the graph term
``tau_k = Im(conj(c_k)(L c)_k)`` of ``omega_k_transformed_plane``, which is smooth and bounded,
``|S_k| <= deg k``); the stiff barrier term is the agent's own.  Time is cut into windows
``[t0, t0 + H]``.  In a window:

1. predict every agent's ``e^{i gamma_j(t)}`` at ``M + 1`` Chebyshev nodes (rotation at its
   current turn rate);
2. *sweep*: integrate every agent on its own over the window (:mod:`._multirate_kernels`:
   the mixed ordinary/chart state of :mod:`.chart_numba`, scipy's barrier-safe Radau IIA step
   on 4 unknowns, its own step size and chart switches), with ``S_k(t)`` interpolated from
   its neighbours' node values; each agent returns its own node values;
3. repeat the sweep with the new node values until no node value changes by more than
   ``tol_c``: Gauss-Seidel waveform relaxation, colour by colour of a greedy colouring of
   the graph (each colour integrated with the node values the earlier colours computed in
   the same sweep; ``gauss_seidel=False``: Jacobi, every agent with the previous sweep's);
   an agent is integrated again only when its input ``S_k`` at the nodes moved by more than
   ``tol_c`` since its last integration.  ``tol_c = wr_tol / min(1, max(g H, 0.01))`` with
   ``g = |K|/sigma^2 max_k deg k`` (an input error ``d`` moves an agent's state by about
   ``g H d`` over the window), so ``wr_tol`` is a state-level tolerance; check that the
   input is resolved *between* the nodes too: the last two Chebyshev coefficients of every
   ``e^{i gamma_j}`` must be below ``tol_c`` (tested after the first sweep already and again
   at convergence), else the window is shortened and redone;
4. if ``max_iter`` sweeps do not converge, halve ``H`` and redo the window; otherwise accept
   it and grow or shrink ``H`` by the number of sweeps it took, by the Chebyshev tail, and
   by the predictor's error: the next window is aimed at first-sweep moves (an agent's
   largest change of ``e^{i gamma}`` at the nodes from its prediction) of at most
   ``tol_c`` for 90 % of the agents, assuming they grow like ``H^(predictor_order + 2)``
   relative to ``tol_c``.  A poor prediction costs every neighbour of the agent a second
   integration; a window shorter than an agent's own step costs it one clipped step: the
   target balances the two (the measurements are in ``bench/RESULTS.md``).

Cost: a sweep is ``O(sum_k steps_k + N M)`` (plus ``O(|E| M)`` for the neighbour sums), so an
agent near its barrier takes its many small steps alone.  Agents are spread over the cores
(numba ``prange``).

Safety is unaffected by the relaxation: every agent's barrier depends on its own state only,
and every trial stage and step of every agent is domain-checked as in every other engine
(stage outside: Newton fails, step halved; end state outside: step rejected).  What the
relaxation approximates is the coupling, to ``wr_tol`` on ``e^{i gamma}`` at the nodes.

Diagnostics: the closest approach, speed ratio and geofence clearance are over every agent's
whole trajectory (every accepted step and, between them, its collocation polynomial:
:mod:`._closest`); ``V`` (which needs the whole swarm) is checked at every window end, so
``lyapunov_nonincreasing`` here means "non-increasing from window to window".  ``n_steps``
is the total number of accepted agent steps (of the accepted sweeps) and ``nfev``/``njev``/
``nlu`` count the work of every sweep; ``info`` adds ``n_windows``, ``n_sweeps``,
``agent_steps_all_sweeps`` (and ``agent_steps_by_sweep``: by sweep number, every window),
``agent_steps_max``/``agent_steps_median`` and the window sizes (``window_sizes``: every
accepted window's length).  Same contract and ``info`` keys as ``chart-numba`` otherwise
(:mod:`mobius_formation.sim.engines.base`).
"""

from __future__ import annotations

import functools
import math
import numbers
import os
import time as _time

import numba
import numpy as np
import scipy.sparse as sp
from threadpoolctl import threadpool_limits

from mobius_formation.config.settings import (
    CHART_LOG_FLOOR,
)
from mobius_formation.model.compiled.model import NT, TM_COS, TM_SIN
from mobius_formation.model.control import ControlLaw
from mobius_formation.sim.engines import _chart_kernels as chart_kernels
from mobius_formation.sim.engines import _multirate_kernels as multirate_kernels
from mobius_formation.sim.engines.base import (
    STOP_KINDS,
    STOP_MESSAGES,
    ChartOptions,
    EngineOptions,
    EngineRun,
    engine,
    limit_reached,
)
from mobius_formation.sim.engines.chart_numba import (
    chart_resume,
    mixed_initial_state,
    mixed_run_info,
    mixed_samples,
    pack_chart_params,
)
from mobius_formation.sim.engines.compiled import slots as sl

__all__ = ["integrate_multirate", "warm_up"]

#: the window length is aimed at this quantile of the agents' first-sweep moves (the largest
#: change of an agent's e^{i gamma} at the nodes from its prediction) being _PREDICTION_TARGET
#: times tol_c
_PREDICTION_QUANTILE = 0.9
_PREDICTION_TARGET = 1.0
_STATUS_NAMES = {3: "step_failed", 4: "initial_state_outside_domain"}


def _check_option(name: str, value, lo: float, hi: float, integer: bool = False):
    kinds = numbers.Integral if integer else numbers.Real
    ok = isinstance(value, kinds) and not isinstance(value, bool | np.bool_)
    if not ok or not (math.isfinite(value) and lo <= value <= hi):
        kind = "an integer" if integer else "a number"
        raise ValueError(f"{name}: must be {kind} in [{lo}, {hi}], got {value!r}")


def _sequential_blas(run):
    """Run the engine with the BLAS library on the calling thread only.

    The driver's per-window products (the predictor's Taylor rows, the Chebyshev tail check)
    go through numpy's BLAS.  A multithreaded OpenBLAS keeps its worker threads spinning
    after each call, on the very cores the sweep kernel's ``prange`` workers need: measured on
    the 10,000-agent ring (2 cores, rtol 1e-8) 24.9-25.5 s with, 15.8-16.0 s without (same
    arithmetic, identical counters; ``bench/RESULTS.md``).  The limit is process-wide while
    the engine runs (``threadpoolctl``) and restored afterwards."""

    @functools.wraps(run)
    def limited(*args, **kwargs):
        with threadpool_limits(limits=1, user_api="blas"):
            return run(*args, **kwargs)

    return limited


@_sequential_blas
@engine(charts=True)
def integrate_multirate(
    law: ControlLaw,
    plane: str,
    y0: np.ndarray,
    t_samples: np.ndarray,
    opts: EngineOptions,
    chart: ChartOptions,
    *,
    nodes: int = 6,
    wr_tol: float | None = None,
    window: float = 1.0,
    window_max: float = 10.0,
    max_iter: int = 8,
    predictor_order: int = 4,
    blocks: int | None = None,
    gauss_seidel: bool = True,
    one_sweep_windows: np.ndarray | None = None,
) -> EngineRun:
    """Integrate with per-agent step sizes by waveform relaxation (see the module docstring).

    Parameters
    ----------
    law, plane, y0, t_samples, rtol, atol, resolution_floor, progress, max_wall_time, stop
        The engine contract (:mod:`mobius_formation.sim.engines.base`); ``rtol``/``atol`` are each
        agent's local error tolerances.
    enter, leave, initial_modes
        Per-agent barrier-chart switching, as :func:`.chart_numba.integrate_chart_numba`.
    nodes : int
        Polynomial degree ``M`` of the neighbour input over a window (``M + 1`` Chebyshev
        nodes), 2..16.
    wr_tol : float or None
        Waveform-relaxation tolerance on ``e^{i gamma_j}`` at the nodes (``None``:
        ``rtol / 3``: an agent is integrated again only when its own input moved by more
        than ``tol_c``, so the accepted waveforms are consistent to about ``tol_c``, not
        below it; a third keeps the relaxation's error under the integration's).
    window, window_max : float
        Initial and largest window length [s].
    max_iter : int
        Sweeps per window before the window is halved.
    predictor_order : int
        Degree of the Taylor extrapolation (from the previous window's interpolant) that
        predicts a window's node values before its first sweep (0..6).
    blocks : int or None
        Agents are integrated in this many blocks spread over the cores (``None``: up to
        ``16 x`` the numba thread count).

    gauss_seidel : bool
        Sweep the agents colour by colour (a greedy colouring of the graph), each colour
        with the waveforms the earlier colours computed in the same sweep; ``False``: all
        agents at once with the previous sweep's waveforms (Jacobi).
    one_sweep_windows : ndarray or None
        A cost yardstick, not a solver: take windows of these lengths [s] (e.g. an earlier
        run's ``info["window_sizes"]``) and accept each after one Jacobi sweep, every agent
        integrated once with its neighbour input fixed at the prediction (no relaxation, no
        interpolation test: the coupling is approximated by the predictor only).  The run
        ends when the lengths run out (status ``"interrupted"`` if before the last sample).

    Returns
    -------
    EngineRun
    """
    rtol, atol, resolution_floor, progress, max_wall_time, stop = opts
    enter, leave, initial_modes = chart
    if law.gains.harmonics > 1:
        raise ValueError(
            "method: the multirate engine does not support control.pattern = 'splay' (splay "
            "balancing: its neighbour input carries the first phase harmonic only)"
        )
    wall0 = _time.perf_counter()
    _check_option("nodes", nodes, 2, 16, integer=True)
    _check_option("max_iter", max_iter, 2, 100, integer=True)
    _check_option("predictor_order", predictor_order, 0, 6, integer=True)
    _check_option("window", window, 1e-9, 1e9)
    _check_option("window_max", window_max, 1e-9, 1e9)
    if wr_tol is None:
        wr_tol = min(max(rtol / 3.0, 1e-14), 0.1)
    _check_option("wr_tol", wr_tol, 1e-15, 0.1)
    if blocks is not None:
        _check_option("blocks", blocks, 1, 1 << 30, integer=True)
    fixed = None
    if one_sweep_windows is not None:
        fixed = np.asarray(one_sweep_windows, dtype=float).ravel()
        if fixed.size == 0 or not np.all(np.isfinite(fixed) & (fixed > 0)):
            raise ValueError("one_sweep_windows: must be positive finite window lengths")
        gauss_seidel = False
    n = y0.size // 4
    m = 4 * n
    Yt, mode, branch = mixed_initial_state(law, plane, y0, initial_modes)
    par = pack_chart_params(law)
    indptr = np.ascontiguousarray(law.graph.indptr, dtype=np.int64)
    indices = np.ascontiguousarray(law.graph.indices, dtype=np.int64)
    deg = np.diff(indptr).astype(np.int64)
    adj = sp.csr_matrix((np.ones(indices.size), indices, indptr), shape=(n, n))
    # the neighbour input S_k: sum of c_j, or with phase offsets e^{i phi_k} sum_j e^{-i phi_j} c_j
    # (control.phase_coupling): a Hermitian weighting of the same pattern
    adj_in = adj
    if law.phase_offsets is not None:
        rot = np.exp(1j * law.phase_offsets)
        adj_in = sp.diags(rot) @ adj @ sp.diags(np.conj(rot))
    ts = np.ascontiguousarray(t_samples, dtype=float)
    ns = ts.size
    t_end = float(ts[-1])
    xn, bw = multirate_kernels.cheb_nodes(nodes)
    M = xn.size
    if blocks is None:
        blocks = min(n, 16 * numba.get_num_threads())
    blocks = max(1, min(int(blocks), n))

    # ------------------------------------------------------------------ start (t0 = ts[0])
    y = np.ascontiguousarray(Yt.ravel())
    f = np.empty(m)
    tm = np.empty((NT, n))
    J = np.zeros((1, 1))
    jb = np.zeros((n, 16))
    st, ist = sl.new_state()
    st[sl.S_MIN_LOG_D] = math.inf
    st[sl.S_MIN_CLR] = math.inf
    st[sl.S_V_PREV] = math.nan
    st[sl.S_STOP_T] = math.nan
    ist[sl.I_LYAP_OK] = 1
    ist[sl.I_STOP_AGENT] = -1
    cap = 1024
    buf_t, buf_l = np.empty(cap), np.empty(cap)
    scap = 1024
    sw_t, sw_a = np.empty(scap), np.zeros(scap, dtype=np.int64)
    sw_to, sw_d = np.zeros(scap, dtype=np.int64), np.empty(scap)
    t0 = float(ts[0])
    ok = chart_kernels.mixed_eval(y, mode, branch, par, indptr, indices, f, tm, False, 0, J, jb)
    if not ok:
        raise ValueError(
            "initial state is outside the barrier's domain (some D_k <= 0, "
            "|s~_k| >= delta_S or |eps P| >= 1)"
        )
    chart_kernels.observe_mixed(t0, y, mode, branch, par, indptr, tm, rtol, st, ist, buf_t, buf_l)
    ist[sl.I_N_STEPS] = 0
    ys = np.empty((ns, m))
    smode = np.zeros((ns, n), bool)
    sbranch = np.ones((ns, n))
    ys[0] = y
    smode[0], sbranch[0] = mode, branch
    n0 = int(np.searchsorted(ts, t0, side="right"))
    ys[:n0], smode[:n0], sbranch[:n0] = y, mode, branch
    if initial_modes is None:
        chart_kernels.switch_modes(
            t0, y, mode, branch, par, tm, enter, leave, True, sw_t, sw_a, sw_to, sw_d, ist
        )
        chart_kernels.mixed_eval(y, mode, branch, par, indptr, indices, f, tm, False, 0, J, jb)
    Y = y.reshape(n, 4).copy()
    MODE, BR = mode.copy(), branch.copy()
    HIST = np.full((n, 3), np.nan)
    WARM = np.full((n, multirate_kernels.NWARM), np.nan)  # no integrator to continue yet
    c_end = tm[TM_COS] + 1j * tm[TM_SIN]
    gd = np.empty(n)
    multirate_kernels.gamma_rates(f, MODE, tm, gd)
    # work arrays of a sweep
    Yn, MODEn, BRn, HISTn = np.empty((n, 4)), np.empty(n, bool), np.empty(n), np.empty((n, 3))
    WARMn = np.empty_like(WARM)
    GD = np.empty(n)
    CR, CI = np.empty((n, M)), np.empty((n, M))
    dst = np.empty((n, len(sl.AGENT_FLOAT_SLOTS)))
    ist_a = np.zeros((n, len(sl.AGENT_INT_SLOTS)), dtype=np.int64)
    SW = np.empty((n, multirate_kernels.SWM, 3))

    # the agents of a sweep, in order: one group (Jacobi) or one per colour of a greedy
    # colouring of the graph (Gauss-Seidel: a colour's agents see the earlier colours' new
    # waveforms in the same sweep)
    if gauss_seidel:
        colour = multirate_kernels.greedy_colouring(indptr, indices)
        group_rows = [np.flatnonzero(colour == c) for c in range(int(colour.max()) + 1 if n else 0)]
    else:
        group_rows = [np.arange(n)]
    # the sweep kernel's argument groups (:func:`._multirate_kernels.window_sweep`)
    grid, scen, tol, diag = (xn, bw), (par, deg), (float(rtol), float(atol)), (dst, ist_a, SW)
    rule = (float(resolution_floor), float(enter), float(leave), CHART_LOG_FLOOR)
    taylor = _end_derivative_rows(xn, bw, predictor_order)
    tail = _chebyshev_tail_rows(xn)
    gain = abs(law.gains.K) / law.geometry.sigma**2 * max(int(deg.max()) if n else 1, 1)
    C_prev = None
    H_prev = math.nan
    H = min(float(window), float(window_max), max(t_end - t0, 1e-300))
    H_min = 1e-9 * max(1.0, t_end)
    totals = np.zeros(len(sl.AGENT_INT_SLOTS), dtype=np.int64)  # over the accepted sweeps
    work = np.zeros(len(sl.AGENT_INT_SLOTS), dtype=np.int64)  # over every sweep
    steps_per_agent = np.zeros(n, dtype=np.int64)
    by_sweep = np.zeros(max_iter, dtype=np.int64)  # agent steps by sweep number, every window
    n_windows = n_sweeps = n_retries = n_interp_rejects = 0
    windows: list[float] = []
    status = "success"
    message = ""
    stop_time = stop_agent = None
    t_prev = t0
    while t0 < t_end:
        if fixed is not None:
            if n_windows >= fixed.size:
                status = "interrupted"
                stop_time = t0
                break
            H = float(fixed[n_windows])
        t1 = t0 + H
        if t1 > t_end or t_end - t1 < 1e-9 * H:
            t1 = t_end
        Hw = t1 - t0
        # tolerance on e^{i gamma_j}: an input error d moves an agent's state by about
        # |K|/sigma^2 * deg * H * d over the window, so wr_tol is the state-level target
        tol_c = wr_tol / min(1.0, max(gain * Hw, 0.01))
        if C_prev is None:  # first window: rotation at the current turn rates
            C = c_end[:, None] * np.exp(1j * gd[:, None] * (xn[None, :] * Hw))
        else:  # Taylor extrapolation of the last window's interpolant
            C = _extrapolate(C_prev, taylor, xn * (Hw / H_prev))
        C_pred = C.copy()
        pred_ratio = math.nan  # how far the first sweep's waveforms are from the prediction
        j0 = int(np.searchsorted(ts, t0, side="right"))
        now, out = (Y, MODE, BR, HIST, WARM), (Yn, MODEn, BRn, HISTn, WARMn, GD, CR, CI)
        samples = (ts, j0, ys, smode, sbranch)
        # the input S_k each agent was last integrated with in this window (NaN: not yet)
        SU = np.full((n, M), np.nan + 0j)
        # the closest approach so far, against which the agents refine theirs inside steps
        best = np.array([st[sl.S_MIN_LOG_D], st[sl.S_MAX_SPR], st[sl.S_MIN_CLR]])
        converged = False
        halt = limit = None
        interp_err = math.nan
        S = None
        for _sweep in range(max_iter):
            # polled before every sweep, not only per window: one window of a dense graph
            # can take minutes
            if (limit := limit_reached(wall0, max_wall_time, stop)) is not None:
                break
            for gi in group_rows:
                if S is None:  # the neighbour sums of the current waveforms
                    S = adj_in @ C
                if _sweep == 0:
                    rows = gi
                else:
                    rows = gi[np.abs(S[gi] - SU[gi]).max(axis=1) > tol_c]
                if rows.size == 0:
                    continue
                redo = np.zeros(n, bool)
                redo[rows] = True
                inp = (np.ascontiguousarray(S.real), np.ascontiguousarray(S.imag))
                multirate_kernels.window_sweep(
                    t0, t1, grid, now, inp, redo, scen, tol, rule, samples, out, diag, best,
                    blocks,
                )  # fmt: skip
                done = ist_a[rows]
                work += done.sum(axis=0)
                by_sweep[_sweep] += int(done[:, sl.A_N_STEPS].sum())
                if np.any(done[:, 0] != 0):
                    halt = ist_a[:, 0]
                    break
                C[rows] = CR[rows] + 1j * CI[rows]
                SU[rows] = S[rows]
                S = None
            n_sweeps += 1
            if halt is not None:
                break
            if fixed is not None:
                converged = True
                break
            if _sweep == 0:
                moved = np.abs(C - C_pred).max(axis=1)
                q = min(int(_PREDICTION_QUANTILE * n), n - 1)
                pred_ratio = float(np.partition(moved, q)[q]) / tol_c
                # is the input resolved between the nodes?  (the last two Chebyshev
                # coefficients of every agent's e^{i gamma}, from the first sweep already:
                # a window too long for its nodes is cut before it is relaxed)
                interp_err = float(np.abs(C @ tail.T).sum(axis=1).max())
                if interp_err > tol_c:
                    n_interp_rejects += 1
                    break
            if S is None:
                S = adj_in @ C  # also the next sweep's first input
            if not (np.abs(S - SU).max(axis=1) > tol_c).any():
                converged = True
                break
        if limit is not None:  # keep the last accepted window
            status = limit
            stop_time = t0
            break
        if converged and fixed is None:
            # the relaxation is consistent at the nodes; is the input between them resolved?
            # (the last two Chebyshev coefficients of every agent's e^{i gamma} estimate the
            # interpolation error of the neighbour sums it feeds)
            interp_err = float(np.abs(C @ tail.T).sum(axis=1).max())
            if interp_err > tol_c:
                converged = False
                n_interp_rejects += 1
        if halt is not None:
            bad = np.flatnonzero(halt != 0)
            worst = int(bad[np.argmax(halt[bad] == 2)]) if np.any(halt[bad] == 2) else int(bad[0])
            code = int(halt[worst])
            if code == 2:
                status = "barrier_resolution_lost"
                stop_time, stop_agent = float(dst[worst, sl.A_STOP_T]), worst
                st[sl.S_STOP_T], ist[sl.I_STOP_AGENT] = stop_time, worst
                ist[sl.I_STOP_KIND] = ist_a[worst, sl.A_STOP_KIND]
                message = STOP_MESSAGES[STOP_KINDS[int(ist[sl.I_STOP_KIND])]]
                # the figure that stopped it (its own steps, inside the unaccepted window)
                _fold_agent_diagnostics(st, ist, dst, [worst])
            else:
                status = _STATUS_NAMES.get(code, "step_failed")
                stop_time, stop_agent = float(dst[worst, sl.A_STOP_T]), worst
                message = (
                    f"agent {worst}: step size underflow at t = {stop_time:.6g} s"
                    if code == 3
                    else f"agent {worst}: state outside the domain"
                )
            break
        if not converged:
            n_retries += 1
            H = 0.5 * Hw
            if interp_err > tol_c:
                H = Hw * max(0.1, min(0.7, 0.8 * (tol_c / interp_err) ** (1.0 / nodes)))
            if H < H_min:
                status = "step_failed"
                stop_time = t0
                message = (
                    f"waveform relaxation did not converge in {max_iter} sweeps even "
                    f"for windows of {Hw:.3g} s at t = {t0:.6g} s"
                )
                break
            continue
        # ------------------------------------------------------------ accept the window
        Y, Yn = Yn, Y
        MODE, MODEn = MODEn, MODE
        BR, BRn = BRn, BR
        HIST, HISTn = HISTn, HIST
        WARM, WARMn = WARMn, WARM
        gd = GD.copy()
        c_end = C[:, -1].copy()
        C_prev, H_prev = C, Hw
        totals += ist_a.sum(axis=0)
        steps_per_agent += ist_a[:, sl.A_N_STEPS]
        _fold_agent_diagnostics(st, ist, dst)
        nsw = ist_a[:, sl.A_N_SWITCH]
        for k in np.flatnonzero(nsw):
            for i in range(min(int(nsw[k]), multirate_kernels.SWM)):
                chart_kernels.log_switch(
                    SW[k, i, 0], int(k), int(SW[k, i, 1]), SW[k, i, 2], sw_t, sw_a, sw_to, sw_d, ist
                )
        if ist[sl.I_NBUF] >= buf_t.size:
            buf_t = np.concatenate([buf_t, np.empty(buf_t.size)])
            buf_l = np.concatenate([buf_l, np.empty(buf_l.size)])
        yv = np.ascontiguousarray(Y.ravel())
        chart_kernels.mixed_eval(yv, MODE, BR, par, indptr, indices, f, tm, False, 0, J, jb)
        chart_kernels.observe_mixed(t1, yv, MODE, BR, par, indptr, tm, rtol, st, ist, buf_t, buf_l)
        kw = int(np.argmin(dst[:, sl.A_MIN_LOG]))
        nb = ist[sl.I_NBUF] - 1
        if dst[kw, sl.A_MIN_LOG] < buf_l[nb]:  # the window's closest approach
            buf_t[nb], buf_l[nb] = dst[kw, sl.A_MIN_LOG_T], dst[kw, sl.A_MIN_LOG]
        n_windows += 1
        windows.append(Hw)
        sweeps = _sweep + 1
        H = Hw * (1.5 if sweeps <= 2 else 1.15 if sweeps == 3 else 0.9 if sweeps == 4 else 0.7)
        if interp_err > 0.0:
            H = min(H, Hw * max(0.7, 0.9 * (tol_c / interp_err) ** (1.0 / nodes)))
        if pred_ratio > 0.0:
            # the predictor's error grows like Hw^(order + 1) and tol_c ~ 1/Hw: aim the next
            # window at first-sweep moves of at most tol_c for most agents, so that most
            # agents are integrated once
            ratio = _PREDICTION_TARGET / pred_ratio
            H = min(H, Hw * max(0.5, ratio ** (1.0 / (predictor_order + 2))))
        H = min(H, float(window_max))
        t0 = t1
        if progress is not None:
            progress.update(t0 - t_prev)
            t_prev = t0
    n_out = int(np.searchsorted(ts, t0, side="right")) if status != "success" else ns
    # ------------------------------------------------------------------ samples
    ysm, smd, sbr = ys[:n_out], smode[:n_out], sbranch[:n_out]
    out, gaps, sB, slogD = mixed_samples(law, plane, par, indptr, indices, ysm, smd, sbr)
    nb = int(ist[sl.I_NBUF])
    step_logD = buf_l[:nb].copy()
    run = EngineRun(
        status=status, ys=out, n_out=n_out, step_t=buf_t[:nb].copy(), step_min_D=np.exp(step_logD)
    )
    min_log = float(st[sl.S_MIN_LOG_D])
    run.min_D_ratio = math.exp(min_log) if min_log > -745 else 0.0
    run.min_D_time, run.min_D_agent = float(st[sl.S_MIN_D_T]), int(ist[sl.I_MIN_D_AGENT])
    sl.read_stats(run, st, ist)  # then the per-agent counts replace the window's
    run.n_steps = int(totals[sl.A_N_STEPS])
    run.n_rejected_barrier = int(totals[sl.A_N_REJ_BARRIER])
    run.nfev, run.njev, run.nlu = (int(work[sl.A_NFEV]), int(work[sl.A_NJEV]), int(work[sl.A_NLU]))
    run.stop_time, run.stop_agent = stop_time, stop_agent
    if status == "barrier_resolution_lost":
        run.stop_kind = STOP_KINDS[int(ist[sl.I_STOP_KIND])]
    run.message = message
    run.t_last = t0
    run.y_last = None
    run.resume = chart_resume(MODE, BR, Y)
    run.info = mixed_run_info(
        "multirate",
        MODE,
        BR,
        Y,
        rtol,
        atol,
        enter,
        leave,
        min_log,
        step_logD,
        (gaps, sB, slogD),
        (ysm, smd, sbr),
        (sw_t, sw_a, sw_to, sw_d, int(ist[sl.I_N_SWITCH])),
    )
    run.info.update(
        {
            "jacobian": "analytic, own 4x4 block per agent",
            "n_rejected_error": int(totals[sl.A_N_REJ_ERROR]),
            "n_newton_failures": int(totals[sl.A_N_NEWTON_FAIL]),
            "n_windows": n_windows,
            "n_sweeps": n_sweeps,
            "n_window_retries": n_retries,
            "n_interpolation_rejects": n_interp_rejects,
            "window_min": min(windows) if windows else math.nan,
            "window_max": max(windows) if windows else math.nan,
            "window_sizes": np.array(windows),
            "agent_steps_all_sweeps": int(work[sl.A_N_STEPS]),
            "agent_steps_by_sweep": by_sweep,
            "agent_steps_max": int(steps_per_agent.max()) if n else 0,
            "agent_steps_median": float(np.median(steps_per_agent)) if n else 0.0,
            "wr_tol": wr_tol,
            "nodes": nodes,
            "blocks": blocks,
            "threads": numba.get_num_threads(),
            "cpus": os.cpu_count(),
        }
    )
    return run


def _end_derivative_rows(xn: np.ndarray, bw: np.ndarray, order: int) -> np.ndarray:
    """Rows ``R[r]`` (r = 0..order) with ``R[r] @ v`` the r-th derivative at ``x = 1`` of
    the polynomial interpolating ``v`` at the nodes ``xn`` (barycentric weights ``bw``),
    divided by ``r!`` (Taylor coefficients)."""
    M = xn.size
    dx = xn[:, None] - xn[None, :]
    np.fill_diagonal(dx, 1.0)
    D = (bw[None, :] / bw[:, None]) / dx
    np.fill_diagonal(D, 0.0)
    np.fill_diagonal(D, -D.sum(axis=1))
    rows = [np.eye(M)[-1]]
    Dr = np.eye(M)
    for r in range(1, order + 1):
        Dr = Dr @ D
        rows.append(Dr[-1] / math.factorial(r))
    return np.array(rows)


def _chebyshev_tail_rows(xn: np.ndarray) -> np.ndarray:
    """Rows ``R`` (2, M+1) with ``R @ v`` the last two Chebyshev coefficients of the
    polynomial interpolating ``v`` at the nodes ``xn`` (on [0, 1])."""
    u = 2.0 * xn - 1.0
    V = np.polynomial.chebyshev.chebvander(u, xn.size - 1)
    return np.linalg.inv(V)[-2:]


def _extrapolate(C_prev: np.ndarray, taylor: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """Taylor extrapolation from the end of the previous window: ``C_prev`` (N, M) node
    values there, ``dx`` (M,) the new nodes' distances from its end in its length units."""
    coef = C_prev @ taylor.T  # (N, order + 1)
    powers = dx[None, :] ** np.arange(taylor.shape[0])[:, None]  # (order + 1, M)
    return coef @ powers


def _fold_agent_diagnostics(st: np.ndarray, ist: np.ndarray, dst: np.ndarray, agents=None) -> None:
    """Fold the per-agent diagnostics of an accepted window (or of ``agents`` only: the one
    whose stop ended the run in a window not accepted) into the run's ``st``, ``ist``."""
    rows = np.arange(dst.shape[0]) if agents is None else np.asarray(agents, dtype=np.int64)
    k = int(rows[np.argmin(dst[rows, sl.A_MIN_LOG])])
    if dst[k, sl.A_MIN_LOG] < st[sl.S_MIN_LOG_D]:
        st[sl.S_MIN_LOG_D], st[sl.S_MIN_D_T], ist[sl.I_MIN_D_AGENT] = (
            dst[k, sl.A_MIN_LOG],
            dst[k, sl.A_MIN_LOG_T],
            k,
        )
    st[sl.S_MAX_SPR] = max(st[sl.S_MAX_SPR], float(dst[rows, sl.A_MAX_SPR].max()))
    k = int(rows[np.argmin(dst[rows, sl.A_MIN_CLR])])
    if dst[k, sl.A_MIN_CLR] < st[sl.S_MIN_CLR]:
        st[sl.S_MIN_CLR], st[sl.S_MIN_CLR_T], ist[sl.I_MIN_CLR_AGENT] = (
            dst[k, sl.A_MIN_CLR],
            dst[k, sl.A_MIN_CLR_T],
            k,
        )


def warm_up() -> float:
    """Compile (or load from the on-disk cache) the kernels; returns the seconds taken."""
    t0 = _time.perf_counter()
    from mobius_formation.sim.engines.base import warm_up_case

    law, _yo, y_tr = warm_up_case()
    integrate_multirate(law, "transformed", y_tr, np.array([0.0, 0.05, 0.1]))
    return _time.perf_counter() - t0
