"""Compiled barrier-chart engine, ``method="chart-numba"``.

The algorithm of :func:`mobius_formation.sim.engines.chart_radau.integrate_chart` with the whole
loop compiled (:mod:`._chart_kernels`: the mixed system, the one Radau IIA step, the mode
switches, the per-step diagnostics); same contract as the reference (``info``:
:func:`mixed_run_info`).  The Newton matrices use the exact analytic Jacobian at every size
through its structure (``linear`` of :func:`integrate_chart_numba`).

Why the Schur complement even for a few agents.  An agent deep in its chart has Jacobian entries
of order ``1/eps`` (``dP/dt`` relaxes at a rate ``~ kappa1/eps``): 6e27 for ``eps = 1.8e-27``
on the random 4-agent scenario of ``docs/baselines.md`` (seed 1004).  One LU with partial
pivoting of the whole ``4N x 4N`` matrix mixes rows of scale 1 and 1e27 and loses Newton's
convergence: with ``linear="dense"`` that run crawls at steps of 1e-8 s from t = 23.7 s on
(1-2.5 million Newton failures in a 40-s cap, depending on the machine); eliminating each
agent's own 4x4 block first (``"schur"``) keeps the scales apart and the same run reaches
t = 60 s in 3,114 steps, agreeing with ``multirate`` (an independent method).  On the other
cases of ``scripts/chart_newton_check.py`` ``"schur"`` takes 0.2-0.3x the dense path's time
(``python scripts/chart_newton_check.py --skip-1000 --linear schur dense``).
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import replace

import numpy as np

from mobius_formation.config.settings import (
    CHART_LOG_FLOOR,
)
from mobius_formation.model.chart import ChartModes
from mobius_formation.model.compiled.model import NT
from mobius_formation.model.compiled.params import pack_params
from mobius_formation.model.control import ControlLaw
from mobius_formation.model.planes import to_original
from mobius_formation.sim.engines import _chart_kernels as chart_kernels
from mobius_formation.sim.engines._radau_step import lu_storage
from mobius_formation.sim.engines.base import (
    STOP_MESSAGES,
    ChartOptions,
    ChartResume,
    EngineOptions,
    EngineRun,
    chunk_size,
    drive,
    engine,
    mixed_initial_state,
    read_run,
    switch_record,
)
from mobius_formation.sim.engines.compiled import slots as sl
from mobius_formation.sim.engines.compiled.linalg import band_width

__all__ = [
    "integrate_chart_numba",
    "pack_chart_params",
    "mixed_initial_state",
    "mixed_samples",
    "mixed_run_info",
    "chart_resume",
    "warm_up",
]


#: The barrier's domain in mixed coordinates, for the message when the initial state is outside.
_DOMAIN = "some D_k <= 0, |s~_k| >= delta_S or |eps P| >= 1"

_LINEAR = {
    "dense": chart_kernels.LINEAR_DENSE,
    "block": chart_kernels.LINEAR_BLOCK,
    "schur": chart_kernels.LINEAR_SCHUR,
}
_JACOBIAN_TEXT = {
    "dense": "analytic, full (dense LU)",
    "block": "analytic, block-diagonal 4x4 per agent (inexact Newton)",
    "schur": "analytic, full (4x4 blocks + N x N Schur complement of the graph coupling, "
    "banded LU in reverse Cuthill-McKee order)",
}


def pack_chart_params(law: ControlLaw) -> np.ndarray:
    """Parameter vector of :mod:`._chart_kernels` (:func:`..compiled.params.pack_params`,
    transformed plane)."""
    return pack_params(law, "transformed")


def mixed_samples(law: ControlLaw, plane: str, par, indptr, indices, ysm, smd, sbr):
    """Mixed samples ``ysm`` (modes ``smd``, branches ``sbr``) -> ``(states in plane, gap,
    B, ln D/delta_T^2)`` (:func:`._chart_kernels.sample_terms`)."""
    n_out, m = ysm.shape
    n = m // 4
    yo = np.empty((n_out, m))
    gaps = np.empty((n_out, n))
    sB = np.empty((n_out, n))
    slogD = np.empty((n_out, n))
    if n_out:
        chart_kernels.sample_terms(ysm, smd, sbr, par, indptr, indices, yo, gaps, sB, slogD)
    if plane == "original" and n_out:
        Yo = yo.reshape(n_out, n, 4)
        r, v, th = to_original(law.geometry, Yo[..., 0] + 1j * Yo[..., 1], Yo[..., 2], Yo[..., 3])
        return np.stack([r.real, r.imag, v, th], axis=-1).reshape(n_out, m), gaps, sB, slogD
    return yo, gaps, sB, slogD


@engine(charts=True)
def integrate_chart_numba(
    law: ControlLaw,
    plane: str,
    y0: np.ndarray,
    t_samples: np.ndarray,
    opts: EngineOptions,
    chart: ChartOptions,
    *,
    linear: str = "auto",
    chunk: int | None = None,
) -> EngineRun:
    """Integrate with per-agent barrier charts, compiled (see the module docstring).

    Parameters are those of :func:`~mobius_formation.sim.engines.chart_radau.integrate_chart`
    plus ``linear`` and ``chunk`` (accepted steps between returns to Python when
    ``progress``/``max_wall_time`` is given).  ``linear`` chooses the Newton matrices:
    ``"dense"`` (full Jacobian, dense LU, ``O(N^3)``), ``"schur"`` (the same exact Jacobian
    through its structure: 4x4 block LUs plus the N x N Schur complement of the graph
    coupling, which has the graph's pattern; agents reordered by reverse Cuthill-McKee so that
    it lies in a band of ``b`` agents, banded LU with partial pivoting, ``O(N b^2)``: ``b = 2``
    on a ring), ``"block"`` (4x4 diagonal blocks only: inexact Newton that
    ignores the neighbour coupling, which is ``O(1/eps)`` for chart agents and makes Newton
    fail near the barrier) or ``"auto"`` (schur at every size; see the module docstring for
    why not dense LU).
    """
    rtol, atol, resolution_floor, progress, max_wall_time, stop = opts
    enter, leave, initial_modes = chart
    wall0 = _time.perf_counter()
    n = y0.size // 4
    m = 4 * n
    Yt, mode, branch = mixed_initial_state(law, plane, y0, initial_modes)
    if linear == "auto":
        linear = "schur"
    if linear not in _LINEAR:
        raise ValueError(f"linear: expected 'auto', 'dense', 'schur' or 'block', got {linear!r}")
    lin = _LINEAR[linear]
    par = pack_chart_params(law)
    indptr = np.ascontiguousarray(law.graph.indptr, dtype=np.int64)
    indices = np.ascontiguousarray(law.graph.indices, dtype=np.int64)
    perm = None
    if lin == chart_kernels.LINEAR_SCHUR:  # undone on output
        perm, indptr, indices, band = law.graph.band_order()
        Yt, mode, branch = Yt[perm], mode[perm], branch[perm]
        if law.phase_offsets is not None:  # the offsets travel with their agents
            par = pack_params(replace(law, phase_offsets=law.phase_offsets[perm]), "transformed")
    ts = np.ascontiguousarray(t_samples, dtype=float)
    ns = ts.size
    y = np.ascontiguousarray(Yt.ravel())
    samples = chart_kernels.ChartSamples(
        ts, np.empty((ns, m)), np.zeros((ns, n), bool), np.ones((ns, n))
    )
    st, ist = sl.new_state()
    record = sl.StepRecord(np.empty(1 << 14), np.empty(1 << 14))
    scap = 1024
    sw = chart_kernels.SwitchLog(
        np.empty(scap), np.zeros(scap, np.int64), np.zeros(scap, np.int64), np.empty(scap)
    )
    md, mw = (1, 1) if lin == chart_kernels.LINEAR_BLOCK else (m, m)
    nbk = n if lin in (chart_kernels.LINEAR_BLOCK, chart_kernels.LINEAR_SCHUR) else 1
    J = np.zeros((md, mw))
    if lin == chart_kernels.LINEAR_SCHUR:  # J: d gamma/dX, d f/d tau, edge weights
        md, mw = n, 4 + band_width(min(band, n - 1))
        J = np.zeros((1, 8 * n + indices.size))
    work = chart_kernels.ChartWork(
        f=np.empty(m), Z=np.zeros((3, m)), y_old=np.zeros(m), tm=np.empty((NT, n)),
        J=J, jb=np.zeros((n, 16)), lu=lu_storage(md, mw, nbk),
    )  # fmt: skip
    scenario = sl.Scenario(par, indptr, indices)
    tol = sl.Tolerances(rtol, atol, resolution_floor)
    rule = chart_kernels.ChartRule(enter, leave, CHART_LOG_FLOOR)
    chunk = chunk_size(chunk, n, indices.size, progress, max_wall_time, stop)
    first = initial_modes is None

    def advance():
        nonlocal record
        while True:
            code = chart_kernels.advance_chart(
                y, mode, branch, st, ist, scenario, tol, rule, samples, record, sw, work, lin,
                first, chunk,
            )  # fmt: skip
            if code != 5:
                return code
            record = sl.StepRecord(*(np.concatenate([b, np.empty(b.size)]) for b in record))

    status = drive(advance, st, float(ts[0]), _DOMAIN, wall0, progress, max_wall_time, stop)
    n_out = int(ist[sl.I_N_OUT])
    nb = int(ist[sl.I_NBUF])
    ys, smode, sbranch, sw_a = samples.ys, samples.mode, samples.branch, sw.agent
    if perm is not None:  # back to the caller's agent order
        pos = np.argsort(perm)
        ys = ys.reshape(ns, n, 4)[:, pos].reshape(ns, m)
        smode, sbranch = smode[:, pos], sbranch[:, pos]
        y = y.reshape(n, 4)[pos].ravel()
        mode, branch = mode[pos], branch[pos]
        sw_a = perm[sw_a]
        for slot in (sl.I_MIN_D_AGENT, sl.I_MIN_CLR_AGENT, sl.I_STOP_AGENT):
            if ist[slot] >= 0:
                ist[slot] = perm[ist[slot]]
        indptr = np.ascontiguousarray(law.graph.indptr, dtype=np.int64)
        indices = np.ascontiguousarray(law.graph.indices, dtype=np.int64)
        par = pack_chart_params(law)
    # ------------------------------------------------------------------ samples
    ysm, smd, sbr = ys[:n_out], smode[:n_out], sbranch[:n_out]
    out, gaps, sB, slogD = mixed_samples(law, plane, par, indptr, indices, ysm, smd, sbr)
    step_logD = record.margin[:nb].copy()
    run = EngineRun(status, out, n_out, record.t[:nb].copy(), np.exp(step_logD))
    min_log = float(st[sl.S_MIN_LOG_D])
    run.min_D_ratio = math.exp(min_log) if min_log > -745 else 0.0
    read_run(run, st, ist)
    if status == "barrier_resolution_lost":
        run.message = STOP_MESSAGES[run.stop_kind]
    terms, smp = (gaps, sB, slogD), (ysm, smd, sbr)
    log = (sw.t, sw_a, sw.to, sw.D_ratio, int(ist[sl.I_N_SWITCH]))
    run.resume = chart_resume(mode, branch, y)
    run.info = mixed_run_info(
        "chart-numba",
        mode,
        branch,
        y,
        rtol,
        atol,
        enter,
        leave,
        min_log,
        step_logD,
        terms,
        smp,
        log,
    )
    run.info.update(
        {
            "jacobian": _JACOBIAN_TEXT[linear],
            "linear": linear,
            "n_rejected_error": int(ist[sl.I_N_REJ_ERROR]),
            "n_newton_failures": int(ist[sl.I_N_NEWTON_FAIL]),
        }
    )
    return run


def chart_resume(mode, branch, y) -> ChartResume:
    """Where a mixed ordinary/chart run stopped (its last accepted state ``y`` with the
    agents' ``mode`` and ``branch``), as the typed record a chart engine continues from."""
    return ChartResume(
        np.array(y, float).ravel(), ChartModes(np.array(mode, bool), np.array(branch, float))
    )


def mixed_run_info(
    method: str, mode, branch, y, rtol, atol, enter, leave, min_log, step_logD, terms, samples, log
) -> dict:
    """The ``info`` of a run in mixed ordinary/chart coordinates (chart-numba, multirate):
    tolerances, closest approach, step and sample records (``terms =
    (gap, B, ln D)``, ``samples = (mixed states, modes, branches)``) and the switch log
    ``log = (t, agent, to, D_ratio, count)`` (its first ``len(t)`` entries)."""
    gaps, sB, slogD = terms
    ysm, smd, sbr = samples
    sw_t, sw_a, sw_to, sw_d, nsw = log
    switches = [
        switch_record(sw_t[i], sw_a[i], sw_to[i], sw_d[i]) for i in range(min(nsw, sw_t.size))
    ]
    return {
        "method": method,
        "rtol": rtol,
        "atol": atol,
        "rhs": "numba",
        "integrated_plane": "transformed+chart",
        "enter": enter,
        "leave": leave,
        "min_log_D_ratio": min_log,
        "min_log10_D_ratio": min_log / math.log(10.0),
        "step_log_D_ratio": step_logD,
        "sample_gap": gaps,
        "sample_B": sB,
        "sample_log_D_ratio": slogD,
        "sample_mixed": ysm.copy(),
        "sample_mode": smd.copy(),
        "sample_branch": sbr.copy(),
        "chart_switches": switches,
        "n_chart_switches": nsw,
    }


def warm_up() -> float:
    """Compile (or load from the on-disk cache) the kernels; returns the seconds taken."""
    t0 = _time.perf_counter()
    from mobius_formation.sim.engines.base import warm_up_case

    law = warm_up_case()[0]
    geom = law.geometry
    gam = np.array([0.0, 2.0, 4.0])
    # |E_k| = delta_T / 2, E_k perpendicular to the heading: inside the chart's domain
    rho = 1j * (0.5 * geom.delta_T - geom.sigma) * np.exp(1j * gam)
    y0 = np.column_stack([rho.real, rho.imag, np.full(3, 0.06), gam]).ravel()
    for lin in ("dense", "schur", "block"):
        integrate_chart_numba(law, "transformed", y0, np.array([0.0, 0.1]), linear=lin, enter=2.0)
    return _time.perf_counter() - t0
