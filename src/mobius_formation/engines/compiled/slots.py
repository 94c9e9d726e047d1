"""The one table of integrator-state slots of the compiled engines.

A compiled run keeps its state between calls from Python in two vectors: floats ``st``
(:data:`FLOAT_SLOTS`) and integers ``ist`` (:data:`INT_SLOTS`); kernels index them with the
constants below (``st[S_T]``, ``ist[I_NFEV]``), Python reads them with :func:`read_stats`.
The multirate engine's per-agent diagnostics are rows of ``(N, len(AGENT_FLOAT_SLOTS))`` and
``(N, len(AGENT_INT_SLOTS))`` arrays (constants ``A_...``).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "FLOAT_SLOTS",
    "INT_SLOTS",
    "AGENT_FLOAT_SLOTS",
    "AGENT_INT_SLOTS",
    "STATUS_NAMES",
    "new_state",
    "read_stats",
]

FLOAT_SLOTS = (
    "t",  # time reached [s]
    "min_D",  # smallest D_k/delta_T^2 over accepted steps
    "min_D_t",  # its time (also the time of min_log_D)
    "max_spr",  # largest |s~_k|/delta_S
    "min_clr",  # smallest geofence clearance [m]
    "min_clr_t",
    "V_prev",  # V at the last accepted step (NaN: none yet)
    "V0",
    "max_V_inc",
    "V_tol",
    "stop_t",
    "pend_t",  # step record: pending aggregated entry
    "pend_d",
    "V_final",
    "min_log_D",  # barrier chart: smallest ln(D_k/delta_T^2)
    "h_abs",  # Radau: proposed step
    "h_abs_old",  # Radau: previous step (NaN: none)
    "radau_err_old",  # Radau: previous error norm (NaN: none)
    "t_old",  # Radau: start of the last accepted step
    "newton_tol",
)
INT_SLOTS = (
    "status",
    "n_out",  # samples written
    "n_steps",
    "n_rej_barrier",
    "nfev",
    "njev",
    "nlu",
    "min_D_agent",
    "min_clr_agent",
    "lyap_ok",
    "stop_agent",
    "nbuf",  # step-record entries
    "stride",  # step-record decimation
    "pend_n",
    "n_rej_error",
    "pend_valid",
    "n_switch",  # chart switches
    "started",
    "n_newton_fail",
    "stop_kind",  # chart: 1 exp underflow, 2 below the floor outside the chart
    "current_jac",  # Radau: Jacobian evaluated at the current state
    "lu_valid",
    "sol_valid",  # Radau: last step's collocation polynomial usable
)
(
    S_T,
    S_MIN_D,
    S_MIN_D_T,
    S_MAX_SPR,
    S_MIN_CLR,
    S_MIN_CLR_T,
    S_V_PREV,
    S_V0,
    S_MAX_V_INC,
    S_V_TOL,
    S_STOP_T,
    S_PEND_T,
    S_PEND_D,
    S_V_FINAL,
    S_MIN_LOG_D,
    S_H_ABS,
    S_H_ABS_OLD,
    S_RADAU_ERR_OLD,
    S_T_OLD,
    S_NEWTON_TOL,
) = range(len(FLOAT_SLOTS))
(
    I_STATUS,
    I_N_OUT,
    I_N_STEPS,
    I_N_REJ_BARRIER,
    I_NFEV,
    I_NJEV,
    I_NLU,
    I_MIN_D_AGENT,
    I_MIN_CLR_AGENT,
    I_LYAP_OK,
    I_STOP_AGENT,
    I_NBUF,
    I_STRIDE,
    I_PEND_N,
    I_N_REJ_ERROR,
    I_PEND_VALID,
    I_N_SWITCH,
    I_STARTED,
    I_N_NEWTON_FAIL,
    I_STOP_KIND,
    I_CURRENT_JAC,
    I_LU_VALID,
    I_SOL_VALID,
) = range(len(INT_SLOTS))
N_FLOAT_SLOTS = len(FLOAT_SLOTS)
N_INT_SLOTS = len(INT_SLOTS)

#: Status codes of ``ist[I_STATUS]`` (0: budget exhausted, call again; 5: a record buffer
#: is full, grow it and call again).
STATUS_NAMES = {
    0: "running",
    1: "success",
    2: "barrier_resolution_lost",
    3: "step_failed",
    4: "initial_state_outside_domain",
    5: "buffer_full",
}

#: Per-agent float diagnostics of the multirate windows.
AGENT_FLOAT_SLOTS = ("min_log", "min_log_t", "max_spr", "min_clr", "min_clr_t", "stop_t")
#: Per-agent integer diagnostics of the multirate windows.
AGENT_INT_SLOTS = (
    "status",
    "n_steps",
    "n_rej_barrier",
    "n_rej_error",
    "nfev",
    "njev",
    "nlu",
    "n_newton_fail",
    "n_switch",
    "stop_kind",
)
(A_MIN_LOG, A_MIN_LOG_T, A_MAX_SPR, A_MIN_CLR, A_MIN_CLR_T, A_STOP_T) = range(6)
(
    A_STATUS,
    A_N_STEPS,
    A_N_REJ_BARRIER,
    A_N_REJ_ERROR,
    A_NFEV,
    A_NJEV,
    A_NLU,
    A_N_NEWTON_FAIL,
    A_N_SWITCH,
    A_STOP_KIND,
) = range(10)


def new_state() -> tuple[np.ndarray, np.ndarray]:
    """Fresh ``(st, ist)`` (zeros)."""
    return np.zeros(N_FLOAT_SLOTS), np.zeros(N_INT_SLOTS, dtype=np.int64)


def read_stats(run, st: np.ndarray, ist: np.ndarray) -> None:
    """Copy the per-step diagnostics of ``(st, ist)`` into an
    :class:`~mobius_formation.engines.base.EngineRun` (closest approach excluded: a shared-step
    run keeps ``min_D``, a chart run ``min_log_D``; the caller picks)."""
    run.max_speed_error_ratio = float(st[S_MAX_SPR])
    run.min_fence_clearance_m = float(st[S_MIN_CLR])
    run.min_fence_clearance_time = float(st[S_MIN_CLR_T])
    run.min_fence_clearance_agent = int(ist[I_MIN_CLR_AGENT])
    run.V_initial, run.V_final = float(st[S_V0]), float(st[S_V_FINAL])
    run.max_V_increase, run.V_tolerance = float(st[S_MAX_V_INC]), float(st[S_V_TOL])
    run.lyapunov_nonincreasing = bool(ist[I_LYAP_OK])
    run.n_steps = int(ist[I_N_STEPS])
    run.n_rejected_barrier = int(ist[I_N_REJ_BARRIER])
    run.nfev, run.njev, run.nlu = int(ist[I_NFEV]), int(ist[I_NJEV]), int(ist[I_NLU])
