"""The one table of integrator-state slots of the compiled engines.

A compiled run keeps its state between calls from Python in two vectors: floats ``st``
(:data:`FLOAT_SLOTS`) and integers ``ist`` (:data:`INT_SLOTS`); kernels index them with the
constants below (``st[S_T]``, ``ist[I_NFEV]``), Python reads them with :func:`read_stats`.
The multirate engine's per-agent diagnostics are rows of ``(N, len(AGENT_FLOAT_SLOTS))`` and
``(N, len(AGENT_INT_SLOTS))`` arrays (constants ``A_...``).  Both tables begin with the Radau
step's own slots (:data:`STEP_FLOAT_SLOTS`, :data:`STEP_INT_SLOTS`), so
:func:`.._radau_step.radau_step` works on a run's ``st``/``ist`` or on one agent's rows with
the same constants (``S_H_ABS == A_...``; ``A_NFEV == I_NFEV`` and so on).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

__all__ = [
    "FLOAT_SLOTS",
    "INT_SLOTS",
    "AGENT_FLOAT_SLOTS",
    "AGENT_INT_SLOTS",
    "STEP_FLOAT_SLOTS",
    "STEP_INT_SLOTS",
    "STATUS_NAMES",
    "Scenario",
    "Tolerances",
    "StepRecord",
    "new_state",
    "read_stats",
]

#: The Radau step's own state (:func:`.._radau_step.radau_step`): the leading float slots of
#: both the run table and the per-agent table, so one step routine serves both.
STEP_FLOAT_SLOTS = (
    "h_abs",  # Radau: proposed step
    "h_abs_old",  # Radau: previous step (NaN: none)
    "radau_err_old",  # Radau: previous error norm (NaN: none)
    "t_old",  # Radau: start of the last accepted step
    "newton_tol",
)
#: The Radau step's counters and flags: the leading integer slots (after ``status``) of both
#: tables.
STEP_INT_SLOTS = (
    "status",
    "nfev",
    "njev",
    "nlu",
    "n_newton_fail",
    "n_rej_barrier",
    "n_rej_error",
    "current_jac",  # Radau: Jacobian evaluated at the current state
    "lu_valid",
    "sol_valid",  # Radau: last step's collocation polynomial usable
)
FLOAT_SLOTS = STEP_FLOAT_SLOTS + (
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
)
INT_SLOTS = STEP_INT_SLOTS + (
    "n_out",  # samples written
    "n_steps",
    "min_D_agent",
    "min_clr_agent",
    "lyap_ok",
    "stop_agent",
    "nbuf",  # step-record entries
    "stride",  # step-record decimation
    "pend_n",
    "pend_valid",
    "n_switch",  # chart switches
    "started",
    "stop_kind",  # STOP_KINDS: 1 exp underflow in the chart, 2 below the floor, 3 speed
)
#: Per-agent float diagnostics of the multirate windows (the step's slots first).
AGENT_FLOAT_SLOTS = STEP_FLOAT_SLOTS + (
    "min_log",
    "min_log_t",
    "max_spr",
    "min_clr",
    "min_clr_t",
    "stop_t",
)
#: Per-agent integer diagnostics of the multirate windows (the step's slots first).
AGENT_INT_SLOTS = STEP_INT_SLOTS + ("n_steps", "n_switch", "stop_kind")

S_H_ABS = FLOAT_SLOTS.index("h_abs")
S_H_ABS_OLD = FLOAT_SLOTS.index("h_abs_old")
S_RADAU_ERR_OLD = FLOAT_SLOTS.index("radau_err_old")
S_T_OLD = FLOAT_SLOTS.index("t_old")
S_NEWTON_TOL = FLOAT_SLOTS.index("newton_tol")
S_T = FLOAT_SLOTS.index("t")
S_MIN_D = FLOAT_SLOTS.index("min_D")
S_MIN_D_T = FLOAT_SLOTS.index("min_D_t")
S_MAX_SPR = FLOAT_SLOTS.index("max_spr")
S_MIN_CLR = FLOAT_SLOTS.index("min_clr")
S_MIN_CLR_T = FLOAT_SLOTS.index("min_clr_t")
S_V_PREV = FLOAT_SLOTS.index("V_prev")
S_V0 = FLOAT_SLOTS.index("V0")
S_MAX_V_INC = FLOAT_SLOTS.index("max_V_inc")
S_V_TOL = FLOAT_SLOTS.index("V_tol")
S_STOP_T = FLOAT_SLOTS.index("stop_t")
S_PEND_T = FLOAT_SLOTS.index("pend_t")
S_PEND_D = FLOAT_SLOTS.index("pend_d")
S_V_FINAL = FLOAT_SLOTS.index("V_final")
S_MIN_LOG_D = FLOAT_SLOTS.index("min_log_D")

I_STATUS = INT_SLOTS.index("status")
I_NFEV = INT_SLOTS.index("nfev")
I_NJEV = INT_SLOTS.index("njev")
I_NLU = INT_SLOTS.index("nlu")
I_N_NEWTON_FAIL = INT_SLOTS.index("n_newton_fail")
I_N_REJ_BARRIER = INT_SLOTS.index("n_rej_barrier")
I_N_REJ_ERROR = INT_SLOTS.index("n_rej_error")
I_CURRENT_JAC = INT_SLOTS.index("current_jac")
I_LU_VALID = INT_SLOTS.index("lu_valid")
I_SOL_VALID = INT_SLOTS.index("sol_valid")
I_N_OUT = INT_SLOTS.index("n_out")
I_N_STEPS = INT_SLOTS.index("n_steps")
I_MIN_D_AGENT = INT_SLOTS.index("min_D_agent")
I_MIN_CLR_AGENT = INT_SLOTS.index("min_clr_agent")
I_LYAP_OK = INT_SLOTS.index("lyap_ok")
I_STOP_AGENT = INT_SLOTS.index("stop_agent")
I_NBUF = INT_SLOTS.index("nbuf")
I_STRIDE = INT_SLOTS.index("stride")
I_PEND_N = INT_SLOTS.index("pend_n")
I_PEND_VALID = INT_SLOTS.index("pend_valid")
I_N_SWITCH = INT_SLOTS.index("n_switch")
I_STARTED = INT_SLOTS.index("started")
I_STOP_KIND = INT_SLOTS.index("stop_kind")

A_MIN_LOG = AGENT_FLOAT_SLOTS.index("min_log")
A_MIN_LOG_T = AGENT_FLOAT_SLOTS.index("min_log_t")
A_MAX_SPR = AGENT_FLOAT_SLOTS.index("max_spr")
A_MIN_CLR = AGENT_FLOAT_SLOTS.index("min_clr")
A_MIN_CLR_T = AGENT_FLOAT_SLOTS.index("min_clr_t")
A_STOP_T = AGENT_FLOAT_SLOTS.index("stop_t")
A_STATUS = AGENT_INT_SLOTS.index("status")
A_NFEV = AGENT_INT_SLOTS.index("nfev")
A_NJEV = AGENT_INT_SLOTS.index("njev")
A_NLU = AGENT_INT_SLOTS.index("nlu")
A_N_NEWTON_FAIL = AGENT_INT_SLOTS.index("n_newton_fail")
A_N_REJ_BARRIER = AGENT_INT_SLOTS.index("n_rej_barrier")
A_N_REJ_ERROR = AGENT_INT_SLOTS.index("n_rej_error")
A_N_STEPS = AGENT_INT_SLOTS.index("n_steps")
A_N_SWITCH = AGENT_INT_SLOTS.index("n_switch")
A_STOP_KIND = AGENT_INT_SLOTS.index("stop_kind")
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


#: Argument groups of the compiled drivers (``advance_radau``, ``advance_chart``): numba takes
#: a namedtuple as one argument and caches the kernels that take them.  The scenario
#: (:func:`.params.pack_params`, CSR neighbour lists of the graph):
Scenario = namedtuple("Scenario", ["par", "indptr", "indices"])
#: Local error tolerances (scipy's RMS norm, scale ``atol + rtol max(|y|, |y_new|)``) and the
#: resolution floor (stop with ``barrier_resolution_lost`` below ``min_k D_k/delta_T^2``):
Tolerances = namedtuple("Tolerances", ["rtol", "atol", "floor"])
#: The step record: accepted-step times and their smallest margin (``D/delta_T^2``, or its
#: logarithm in the barrier chart), arrays of the record's capacity:
StepRecord = namedtuple("StepRecord", ["t", "margin"])


def new_state() -> tuple[np.ndarray, np.ndarray]:
    """Fresh ``(st, ist)`` (zeros)."""
    return np.zeros(N_FLOAT_SLOTS), np.zeros(N_INT_SLOTS, dtype=np.int64)


def read_stats(run, st: np.ndarray, ist: np.ndarray) -> None:
    """Copy the per-step diagnostics of ``(st, ist)`` into an
    :class:`~mobius_formation.sim.engines.base.EngineRun` (closest approach excluded: a shared-step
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
