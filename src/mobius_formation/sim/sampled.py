"""The pre-flight's sampled-data loop, vectorised over many start sets at once.

:func:`mobius_formation.robot.preflight.preflight` runs one start set through the real
:class:`~mobius_formation.robot.loop.ControlLoop` and :class:`~mobius_formation.robot.fleet.
FleetModel`, one Python call per robot per tick.  The tuner and sweeps need the same model for
hundreds of start sets: :func:`sampled_batch` runs ``B`` independent fleets of ``N`` robots
as arrays of shape ``(B, N)`` with the same building blocks -- the paper's controller
(:class:`~mobius_formation.model.control.Controller`, ``u_k_original_plane`` and
``omega_k_original_plane``), the speed state ``v <- v + u dt``, the robot's limits
(:func:`~mobius_formation.config.robots.saturate`), zero-order hold with a command latency,
exact unicycle arcs (:func:`~mobius_formation.model.unicycle.arc_step`) and margins measured at
``substeps`` points per tick -- and the same stop rule (a fleet stops when it leaves the
barrier's domain, ``D_k <= 0``, or the controller is not finite).  With a lab's
:class:`~mobius_formation.config.faults.FaultModel` each start set draws its faults from its
own seed exactly as :class:`~mobius_formation.robot.fleet.FleetModel` does (one
:class:`~mobius_formation.config.faults.FaultStream` per episode).  With a
:class:`~mobius_formation.sim.safety_filter.SafetyFilter` every start set's commands pass
through :func:`~mobius_formation.sim.safety_filter.filter_commands` as the robot loop passes
them (poses predicted to ``t + latency`` from the commands sent, one QP per start set and
tick); the start sets whose nominal commands pass the filter's exact check
(:func:`~mobius_formation.sim.safety_filter.nominal_passes`, the filter's own test on the same
kernels) are settled at once, only the others go through the filter one at a time (the same
outcome bit for bit as filtering each start set on its own, tested).  ``tests/test_sampled.py``
ties it to :func:`preflight` number for number, with and without faults and with the filter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mobius_formation.analysis.convergence import converged_from, orbit_period
from mobius_formation.analysis.separation import min_pair_distance
from mobius_formation.config.faults import (
    CHUNK_TICKS,
    FaultModel,
    FaultStream,
    lag_step,
    late_substeps,
    wheel_transfer,
)
from mobius_formation.config.robots import RobotProfile, saturate
from mobius_formation.model.control import Controller
from mobius_formation.model.lyapunov import worst_order_parameter
from mobius_formation.model.planes import to_transformed
from mobius_formation.model.problem import Problem
from mobius_formation.model.unicycle import arc_step
from mobius_formation.sim import safety_filter as sf
from mobius_formation.sim.safety_filter import (
    SafetyFilter,
    clamp_speed_state,
    filter_commands,
    nominal_passes,
    predict_pose,
)
from mobius_formation.sim.standstill import Standstill, passes_quietly

#: A command counts as arrived at a plant point whose time is within this of its arrival time
#: [s]: far below any substep, far above the rounding of times computed as ``i dt + j h``.
ARRIVAL_EPS_S = 1e-9

__all__ = [
    "SampledOutcome",
    "sampled_batch",
    "convergence_time",
    "convergence_criteria",
    "ARRIVAL_EPS_S",
]


@dataclass
class SampledOutcome:
    """Per-start-set outcomes of :func:`sampled_batch`, each an array of shape ``(B,)``.

    Attributes
    ----------
    crossed_at : ndarray
        First time [s] the run's stop rule fired: the fleet left the barrier's domain (``D_k
        <= 0``), reached the speed barrier (``|s~_k| >= delta_S``, the controller's speed
        state) or the control was not finite; NaN if never.
    min_D_ratio : ndarray
        ``min D_k / delta_T^2`` over ticks and substeps (``<= 0`` once crossed, unless the
        stop was at the speed barrier alone: then the measured minimum).
    max_speed_error_ratio : ndarray
        ``max |s~_k| / delta_S``.
    min_fence_clearance_m : ndarray
        Closest approach of a robot *centre* to ``C'`` [m].
    min_body_clearance_m : ndarray
        Closest approach of a robot *body* to the walls [m]: to the arena polygon's edges if
        an ``arena`` is given, else the centre clearance to ``C'`` minus the robot radius.
    max_v, max_omega, max_wheel : ndarray
        Largest requested ``|v|`` [m/s], ``|omega|`` [rad/s] and wheel speed [m/s] (before
        the limits, as the pre-flight reports them).
    max_u : ndarray
        Largest ``|u|`` [m/s^2] the controller asked for.
    saturated_ticks : ndarray of int
        Ticks at which some limit was active.
    time_to_converge : ndarray
        First tick time [s] after which every tick has orbit error ``<= orbit_tol * r_d`` and
        ``||q| - target| <= q_tol``; NaN if not converged at the end.
    final_q, final_orbit_error_m : ndarray
        ``|q|`` and the largest ``||p_k - c_d| - r_d|`` [m] at the last tick.
    t_end : float
        Horizon reached [s].
    aborted_at : float or None
        When ``abort_below`` stopped the run [s] (then ``time_to_converge`` is NaN).
    min_pair_distance_m : ndarray
        Closest approach of two robot *centres* [m] over ticks and substeps (``inf`` with
        one robot); bodies of radius ``a`` touch below ``2 a``.
    min_pair_distance_time : ndarray
        When [s] (NaN with one robot).
    min_pair_distance_pair : ndarray of int, shape ``(B, 2)``
        Which two robots (``-1`` with one robot).
    min_D_time : ndarray
        When ``min_D_ratio`` was reached [s].
    min_D_robot : ndarray of int
        Which robot.
    min_D_ratio_measured, max_speed_error_ratio_measured, min_fence_clearance_measured_m :
        ndarray
        The same margins at the ticks on the *measured* poses (what the run's safety layer
        sees; equal to the true ones at the ticks without faults).
    filter_ticks, filter_infeasible_ticks, filter_infeasible_run, filter_fallback_ticks :
        ndarray of int, or None
        With a safety filter: ticks at which it changed a command, at which its QP needed a
        slack, the longest run of consecutive such ticks, and ticks with a stop fallback.
    filter_last_t : ndarray or None
        Time [s] of the filter's last intervention (NaN if none).
    filter_escapes : ndarray of int or None
        Standstill escapes started (:mod:`~mobius_formation.sim.standstill`; with a filter
        whose ``standstill_after_s`` is set, else 0).
    filter_clamps : ndarray of int or None
        Ticks at which the speed state of some robot was clamped to the filter's
        ``speed_state_fraction`` band
        (:func:`~mobius_formation.sim.safety_filter.clamp_speed_state`).
    """

    crossed_at: np.ndarray
    min_D_ratio: np.ndarray
    max_speed_error_ratio: np.ndarray
    min_fence_clearance_m: np.ndarray
    min_body_clearance_m: np.ndarray
    max_v: np.ndarray
    max_omega: np.ndarray
    max_wheel: np.ndarray
    max_u: np.ndarray
    saturated_ticks: np.ndarray
    time_to_converge: np.ndarray
    final_q: np.ndarray
    final_orbit_error_m: np.ndarray
    t_end: float
    aborted_at: float | None = None
    min_pair_distance_m: np.ndarray | None = None
    min_pair_distance_time: np.ndarray | None = None
    min_pair_distance_pair: np.ndarray | None = None
    min_D_time: np.ndarray | None = None
    min_D_robot: np.ndarray | None = None
    min_D_ratio_measured: np.ndarray | None = None
    max_speed_error_ratio_measured: np.ndarray | None = None
    min_fence_clearance_measured_m: np.ndarray | None = None
    filter_ticks: np.ndarray | None = None
    filter_infeasible_ticks: np.ndarray | None = None
    filter_infeasible_run: np.ndarray | None = None
    filter_fallback_ticks: np.ndarray | None = None
    filter_last_t: np.ndarray | None = None
    filter_escapes: np.ndarray | None = None
    filter_clamps: np.ndarray | None = None

    def as_columns(self) -> dict[str, np.ndarray]:
        """The arrays as a mapping (table columns; the pair as ``min_pair_i``,
        ``min_pair_j``)."""
        out = {
            k: v
            for k, v in self.__dict__.items()
            if k not in ("t_end", "aborted_at", "min_pair_distance_pair") and v is not None
        }
        if self.min_pair_distance_pair is not None:
            out["min_pair_i"] = self.min_pair_distance_pair[:, 0]
            out["min_pair_j"] = self.min_pair_distance_pair[:, 1]
        return out


def convergence_criteria(
    geom,
    x,
    y,
    v,
    theta,
    target: float,
    orbit_tol: float,
    q_tol: float,
    phase_offsets=None,
    harmonics: int = 1,
):
    """Convergence at physical states ``(..., N)`` (``x, y`` [m], ``v`` [m/s], ``theta``
    [rad]): every orbit error ``||p_k - c_d| - r_d| <= orbit_tol r_d`` and
    ``||q| - target| <= q_tol`` with ``q`` the order parameter of the transformed-plane
    headings (eq. ``shifted_order_parameter``; of ``gamma - phase_offsets`` for offset
    synchronization; for splay balancing, ``harmonics > 1``, the harmonic ``q_m`` of largest
    modulus, :func:`~mobius_formation.model.lyapunov.worst_order_parameter`), as ``simulate``
    judges it.

    Returns
    -------
    good : ndarray of bool, shape ``(...)``
    abs_q, max_orbit_error_m : ndarray, shape ``(...)``
    """
    p = np.asarray(x) + 1j * np.asarray(y)
    _, _, gamma = to_transformed(
        geom,
        geom.to_normalised(p),
        np.asarray(v) / geom.orbit_radius,
        geom.heading_to_normalised(np.asarray(theta)),
    )
    q = np.abs(worst_order_parameter(gamma, harmonics, phase_offsets))
    err = np.abs(np.abs(p - geom.orbit_center) - geom.orbit_radius).max(axis=-1)
    good = (err <= orbit_tol * geom.orbit_radius) & (np.abs(q - target) <= q_tol)
    return good, q, err


def convergence_time(t: np.ndarray, good: np.ndarray, period: float) -> np.ndarray:
    """Time to converge per run, by the package's one rule
    (:func:`mobius_formation.analysis.convergence.converged_from`: the bounds hold from ``t_c`` to
    the end, for at least one orbit period).

    Parameters
    ----------
    t : ndarray (T,)
        Sample times [s].
    good : ndarray of bool (T, B)
        Convergence criteria met at each sample.
    period : float
        Orbit period [s] (:func:`mobius_formation.analysis.convergence.orbit_period`).

    Returns
    -------
    ndarray (B,)
        ``t_c`` per run; NaN where not converged or not yet known.
    """
    good = np.asarray(good, dtype=bool)
    out = np.full(good.shape[1], np.nan)
    for b in range(good.shape[1]):  # B verdicts, not a hot path
        v = converged_from(t, good[:, b], period=period)
        if v.time is not None:
            out[b] = v.time
    return out


def sampled_batch(
    problem: Problem,
    x0: np.ndarray,
    y0: np.ndarray,
    theta0: np.ndarray,
    profile: RobotProfile,
    rate_hz: float = 50.0,
    duration: float | None = None,
    *,
    v0: np.ndarray | None = None,
    latency_s: float = 0.0,
    substeps: int = 10,
    arena=None,
    orbit_tol: float = 0.05,
    q_tol: float = 0.01,
    abort_below: float | None = None,
    faults: FaultModel | None = None,
    seeds=None,
    safety_filter: SafetyFilter | None = None,
    _batched_check: bool = True,  # private: False runs the filter per start set (tie test,
    # bench)
) -> SampledOutcome:
    """Run ``B`` start sets through the pre-flight's sampled-data loop at once.

    Parameters
    ----------
    problem : Problem
        Geometry, graph, gains (its initial state is not used).
    x0, y0, theta0 : ndarray (B, N)
        Start poses [m], [m], [rad].
    profile : RobotProfile
    rate_hz : float
        Loop rate [Hz].
    duration : float or None
        Horizon [s] (default ``problem.t_final``).
    v0 : ndarray (B, N) or None
        Initial speed state of the loop [m/s] (default: ``s_d`` mapped to physical speed on
        the spot, i.e. ``s_d r_d / |f'(r)|``).
    latency_s : float
        Commands take effect this long after the tick [s] (ZOH until then; robots stand
        still before the first command arrives).  Must be 0 with ``faults`` (which has its
        own ``cmd_latency_s``).
    substeps : int
        Plant substeps per tick at which margins are also measured.
    arena : Arena or None
        For the body clearance to polygon walls.
    orbit_tol, q_tol : float
        Convergence criteria (fraction of ``r_d``; on ``|q|``), as ``simulate``'s.
    abort_below : float or None
        Stop everything (``aborted_at`` set) as soon as some start set crosses the barrier or
        brings a body closer than this [m] to the walls: the worst case is then known to fail
        (the tuner's early exit).
    faults : FaultModel or None
        A lab's faults (:mod:`mobius_formation.config.faults`), drawn per start set from
        ``default_rng(seeds[b])`` as ``FleetModel(..., FleetOptions(faults=..., seed=...))``
        draws them.
    seeds : array_like of int (B,) or None
        The start sets' fault seeds (required with ``faults``).
    safety_filter : SafetyFilter or None
        Filter every start set's commands as the robot loop does
        (:meth:`~mobius_formation.robot.loop.ControlLoop.step` with a filter): the pose each
        robot will have when the command takes effect (``t + safety_filter.latency_s``) is
        predicted from its measured pose and the commands sent
        (:func:`~mobius_formation.sim.safety_filter.predict_pose`), then
        :func:`~mobius_formation.sim.safety_filter.filter_commands` replaces unsafe commands;
        the controller's speed state is not changed by it.  With ``faults``, pass a filter
        whose floors cover them (the pre-flight's ``fault_tightened_filter``).

    Returns
    -------
    SampledOutcome
    """
    geom = problem.geometry
    ctrl = Controller(geom, problem.gains, problem.graph, problem.phase_offsets)
    x = np.array(x0, dtype=float, ndmin=2)
    y = np.array(y0, dtype=float, ndmin=2)
    yaw = np.array(theta0, dtype=float, ndmin=2)
    B, n = x.shape
    if n != problem.n:
        raise ValueError(f"starts: {n} robots per start set, the scenario has {problem.n}")
    if v0 is None:
        r = geom.to_normalised(x + 1j * y)
        v0 = problem.gains.s_d * geom.orbit_radius / np.abs(geom.f_prime(r))
    v_state = np.array(np.broadcast_to(v0, (B, n)), dtype=float)
    duration = problem.t_final if duration is None else float(duration)
    dt = 1.0 / rate_hz
    S = int(substeps)
    h = dt / S
    n_ticks = int(math.floor(duration * rate_hz + 1e-9))
    target = 1.0 if problem.gains.K < 0 else 0.0
    radius = profile.radius_m

    streams = None
    if faults is not None:
        if latency_s:
            raise ValueError("latency_s: must be 0 with faults (use faults.cmd_latency_s)")
        if seeds is None or np.shape(seeds) != (B,):
            raise ValueError(f"seeds: one fault seed per start set ({B}) is needed with faults")
        streams = [FaultStream(faults, n, rate_hz, np.random.default_rng(int(s))) for s in seeds]
        wheel_f = np.stack([st.wheel_factor for st in streams])
        base_f = np.stack([st.base_factor for st in streams])
        transfer = bool(faults.slip or faults.wheel_base_error)
        tau = faults.actuator_tau_s
        d_sub = int(math.ceil((faults.pose_delay_s - 1e-9) / h))  # as FleetModel's history
        max_delay = faults.cmd_latency_s + faults.cmd_jitter_s
        v_act, w_act = np.zeros((B, n)), np.zeros((B, n))
        meas = np.stack([x, y, yaw])  # the pose the loop holds (a dropped one is not replaced)
        meas0 = meas.copy()  # before the first plant step, the pose is the start
        hist = np.repeat(meas[None], d_sub + 1, axis=0)  # true poses at the last points
        arr_last = np.full((B, n), -np.inf)
    else:
        max_delay = latency_s
    K = int(math.ceil(max_delay / dt)) + 3  # commands in flight, at most
    ring_arr = np.full((K, B, n), np.inf)
    ring_tick = np.full((K, B, n), -1, dtype=np.int64)
    ring_v, ring_w = np.zeros((K, B, n)), np.zeros((K, B, n))
    applied = np.full((B, n), -1, dtype=np.int64)
    t_last = np.full(B, np.nan)
    filt = safety_filter
    if filt is not None:
        # the commands sent, as the loop keeps them for the filter's prediction
        Hf = int(math.ceil((filt.latency_s + 1.0) * rate_hz)) + 3
        sent_t, sent_n = np.zeros((Hf, B)), np.zeros(B, dtype=np.int64)
        sent_v, sent_w = np.zeros((Hf, B, n)), np.zeros((Hf, B, n))
        t_rx = np.full((B, n), np.nan)  # when each held pose was received
        f_ticks, f_inf, f_run, f_fall = (np.zeros(B, dtype=np.int64) for _ in range(4))
        f_cur, f_clamp = np.zeros(B, dtype=np.int64), np.zeros(B, dtype=np.int64)
        f_last = np.full(B, np.nan)
        all_on = np.ones(n, dtype=bool)
        rule = filt.standstill_rule()
        brks = None if rule is None else [Standstill(rule, n, dt) for _ in range(B)]
        # the breakers' state the batched pass-check reads: the end of the latest escape and
        # whether some blocked timer runs, per start set (kept by ``filter_one``)
        esc_end = np.full(B, -np.inf)
        blk_on = np.zeros(B, dtype=bool)
        # the batched pass-check runs the compiled tick's kernels (nominal_passes): the
        # per-start path must be the compiled one too for the two to agree bit for bit
        batched = bool(_batched_check) and sf.COMPILED

        def predict_one(b, tp, mxa, mya, myawa):
            """Start set ``b``'s poses at ``tp + latency`` (as ControlLoop._filter predicts)."""
            m_ = int(min(sent_n[b], Hf))
            order = (sent_n[b] - m_ + np.arange(m_)) % Hf  # oldest first
            tpose = np.where(np.isfinite(t_rx[b]), np.minimum(t_rx[b], tp), tp)
            # from the command in force at the oldest pose on, as the loop does
            j0 = int(np.count_nonzero(sent_t[order, b] + filt.latency_s <= tpose.min()))
            order = order[max(0, j0 - 1) :]
            return predict_pose(
                mxa, mya, myawa, tpose, tp + filt.latency_s, sent_t[order, b], sent_v[order, b],
                sent_w[order, b], filt.latency_s,
            )  # fmt: skip

        def filter_one(a, b, tp, xp, yp, thp, v_cmd, w_cmd, nominal=None):
            """The loop's filter for start set ``b`` (row ``a`` of the due ones); ``nominal``:
            its nominal commands with the escapes in force, if already known."""
            v_nom, w_nom = v_cmd[a], w_cmd[a]
            if nominal is not None:
                v_nom, w_nom = nominal
            elif brks is not None:  # the escapes in force (as ControlLoop._filter)
                v_nom, w_nom = brks[b].nominal(
                    tp, filt, ctrl, profile, xp, yp, thp, v_nom, w_nom, all_on
                )
            fr = filter_commands(filt, ctrl, profile, xp, yp, thp, v_nom, w_nom, dt, all_on)
            if brks is not None:
                brks[b].record(tp, v_nom, fr.v, all_on)
                esc_end[b] = brks[b].escape_until.max()
                blk_on[b] = brks[b].blocked_for.any()
            v_cmd[a], w_cmd[a] = fr.v, fr.omega
            hit_f = bool(fr.changed.any() or fr.infeasible.any())
            f_ticks[b] += hit_f
            if hit_f:
                f_last[b] = tp
            f_fall[b] += bool(fr.fallback.any())
            if fr.infeasible.any():
                f_inf[b] += 1
                f_cur[b] += 1
                f_run[b] = max(f_run[b], f_cur[b])
            else:
                f_cur[b] = 0

        def predict_common(bb, tp, mxs, mys, myaws):
            """:func:`predict_one` for the start sets ``bb`` at once, flattened over their
            robots (predict_pose is elementwise over robots), when they share the history of
            sent times and the first command in force (no faults: every live start set ticks
            at the same times); else ``None``."""
            n0 = sent_n[bb[0]]
            if not (sent_n[bb] == n0).all():
                return None
            m_ = int(min(n0, Hf))
            order = (n0 - m_ + np.arange(m_)) % Hf
            st = sent_t[order][:, bb]  # (m_, b)
            if not (st == st[:, :1]).all():
                return None
            tpose = np.where(np.isfinite(t_rx[bb]), np.minimum(t_rx[bb], tp), tp)  # (b, n)
            j0 = np.count_nonzero(st + filt.latency_s <= tpose.min(axis=1)[None], axis=0)
            if not (j0 == j0[0]).all():
                return None
            order = order[max(0, int(j0[0]) - 1) :]
            t_end = tp + filt.latency_s
            sv, sw = sent_v[order][:, bb], sent_w[order][:, bb]
            k = bb.size * n
            xp, yp, thp = predict_pose(
                mxs.reshape(k), mys.reshape(k), myaws.reshape(k), tpose.reshape(k),
                t_end, sent_t[order, bb[0]], sv.reshape(-1, k), sw.reshape(-1, k),
                filt.latency_s,
            )  # fmt: skip
            return xp.reshape(-1, n), yp.reshape(-1, n), thp.reshape(-1, n)

        def filter_batched(due, rows, tp, mx, my, myaw, v_cmd, w_cmd):
            """:func:`filter_one` for the due rows ``rows``: the start sets whose nominal (with
            the escapes in force) the filter returns unchanged (:func:`nominal_passes`,
            ``_filter``'s own test) are settled here at once, the others go through
            :func:`filter_one`."""
            if not rows.size:
                return
            bb = due[rows]
            xp, yp, thp = mx[rows], my[rows], myaw[rows]  # (copies)
            got = predict_common(bb, tp, xp, yp, thp)
            if got is None:  # faults: each start set's own history of sent commands
                preds = [predict_one(b, tp, xp[k], yp[k], thp[k]) for k, b in enumerate(bb)]
                got = tuple(np.stack([pr[c] for pr in preds]) for c in range(3))
            xp, yp, thp = got
            v_nom, w_nom = v_cmd[rows], w_cmd[rows]  # (copies)
            if brks is not None:
                # the escapes in force change the nominal turn rates (Standstill.nominal; its
                # escaping(tp).any() is tp < max(escape_until) - 1e-9: fl(e - 1e-9) is
                # monotone in e); the others' nominal is the command itself
                for k in np.flatnonzero(tp < esc_end[bb] - 1e-9):
                    v_nom[k], w_nom[k] = brks[bb[k]].nominal(
                        tp, filt, ctrl, profile, xp[k], yp[k], thp[k], v_nom[k], w_nom[k], all_on
                    )
            ok = nominal_passes(filt, ctrl, profile, xp, yp, thp, v_nom, w_nom, dt)
            p_ = np.flatnonzero(ok)
            if p_.size:
                # the nominal passes: it is sent unchanged, nothing counted, the infeasible run
                # ends
                v_cmd[rows[p_]], w_cmd[rows[p_]] = v_nom[p_], w_nom[p_]
                f_cur[bb[p_]] = 0
                if brks is not None:
                    record_passed(bb[p_], tp, v_nom[p_])
            for s_ in np.flatnonzero(~ok):
                filter_one(rows[s_], bb[s_], tp, xp[s_], yp[s_], thp[s_], v_cmd, w_cmd,
                           (v_nom[s_], w_nom[s_]))  # fmt: skip

        def record_passed(bs, tp, v):
            """``brks[b].record_passed(tp, v[k], all_on)`` for the start sets ``bs`` whose
            nominal ``v`` (b, n) was sent unchanged, skipping those it leaves as they are: a
            quiet pass (:func:`~mobius_formation.sim.standstill.passes_quietly`) only sets
            the timers to 0, and no timer runs where ``blk_on`` is false."""
            quiet = passes_quietly(rule, v, all_on)
            for k in np.flatnonzero(~quiet | blk_on[bs]):
                b = bs[k]
                brks[b].record_passed(tp, v[k], all_on)
                esc_end[b] = brks[b].escape_until.max()
                blk_on[b] = brks[b].blocked_for.any()

    fv = np.zeros((B, n))  # the fleet's applied command
    fw = np.zeros((B, n))
    alive = np.ones(B, dtype=bool)
    nan = np.full(B, np.nan)
    crossed = nan.copy()
    speed_only = np.zeros(B, dtype=bool)  # stopped at the speed barrier alone
    minD, minD_t = np.full(B, np.inf), nan.copy()
    minD_k = np.zeros(B, dtype=np.int64)
    maxS = np.zeros(B)
    minC = np.full(B, np.inf)
    minBody = np.full(B, np.inf)
    minDm, maxSm, minCm = np.full(B, np.inf), np.zeros(B), np.full(B, np.inf)
    minP, minP_t = np.full(B, np.inf), np.full(B, np.nan)
    minP_pair = np.full((B, 2), -1, dtype=np.int64)
    mx_v, mx_w, mx_wh, mx_u = np.zeros(B), np.zeros(B), np.zeros(B), np.zeros(B)
    sat_ticks = np.zeros(B, dtype=np.int64)
    good = np.zeros((max(n_ticks, 1), B), dtype=bool)
    t_ticks = np.arange(max(n_ticks, 1)) * dt
    final_q, final_err = nan.copy(), nan.copy()
    aborted = None

    def body(xx, yy, clearance):
        if arena is None:
            return (clearance - radius).min(axis=1)
        return arena.body_clearance(xx, yy).min(axis=1)

    def measure(xx, yy, vv, th, live, tm):
        pr = min_pair_distance(xx, yy)
        closer = live & (pr.distance_m < minP)
        minP[closer], minP_t[closer] = pr.distance_m[closer], tm
        minP_pair[closer, 0], minP_pair[closer, 1] = pr.i[closer], pr.j[closer]
        m = ctrl.margins(xx, yy, vv, th)
        D = m["D_ratio"].min(axis=1)
        S_ = m["speed_error_ratio"].max(axis=1)
        lower = live & (D < minD)
        minD[lower], minD_t[lower] = D[lower], tm
        minD_k[lower] = np.argmin(m["D_ratio"][lower], axis=1)
        np.maximum(maxS, np.where(live, S_, 0.0), out=maxS)
        C = m["fence_clearance_m"]
        np.minimum(minC, np.where(live, C.min(axis=1), np.inf), out=minC)
        np.minimum(minBody, np.where(live, body(xx, yy, C), np.inf), out=minBody)
        return D, S_, C.min(axis=1)

    t = 0.0
    late = np.zeros((B, CHUNK_TICKS), dtype=np.int64)
    i = 0
    for i in range(n_ticks):
        t = i * dt
        r = i % CHUNK_TICKS
        if streams is not None and r == 0:
            chs = [st.chunk(i // CHUNK_TICKS) for st in streams]
            for st in streams:
                st.forget_before(i)
            noise = np.stack([c.noise for c in chs])  # (B, C, 3, n)
            received = np.stack([c.received for c in chs])
            delay = np.stack([c.cmd_delay_s for c in chs])
            late = np.stack([late_substeps(faults, c.u_late, c.u_late_amount, dt, S) for c in chs])
        for j in range(S):
            tp = t + j * h
            if streams is not None:
                hist[(i * S + j) % (d_sub + 1)] = (x, y, yaw)
            with np.errstate(all="ignore"):
                # as the pre-flight: the speed barrier on the controller's speed state, D_k
                # and the fence on the (true) pose
                D, S_pt, C_pt = measure(x, y, v_state, yaw, alive, tp)
            if j == 0:
                # convergence criteria at the tick (final values frozen once a start set
                # stopped, so that a row does not depend on the other rows of the batch)
                good[i], q_i, err_i = convergence_criteria(
                    geom, x, y, v_state, yaw, target, orbit_tol, q_tol, problem.phase_offsets,
                    problem.gains.harmonics,
                )  # fmt: skip
                final_q = np.where(alive, q_i, final_q)
                final_err = np.where(alive, err_i, final_err)
            hit = alive & ~(D > 0.0)
            crossed[hit] = tp
            alive &= ~hit
            due = np.flatnonzero(alive & (late[:, r] == j))
            if due.size:
                # the loop's tick for the start sets whose tick falls on this point
                if streams is None:
                    mx, my, myaw = x[due], y[due], yaw[due]
                    if filt is not None:
                        t_rx[due] = tp
                else:
                    s_src = i * S + j - d_sub  # the pose pose_delay_s ago (the start before)
                    src = hist[s_src % (d_sub + 1)] if s_src >= 0 else meas0
                    e = noise[due, r]  # (b, 3, n)
                    ok = received[due, r]
                    mx = np.where(ok, src[0][due] + e[:, 0], meas[0][due])
                    my = np.where(ok, src[1][due] + e[:, 1], meas[1][due])
                    myaw = np.where(ok, src[2][due] + e[:, 2], meas[2][due])
                    meas[0][due], meas[1][due], meas[2][due] = mx, my, myaw
                    if filt is not None:
                        t_rx[due] = np.where(ok, tp, t_rx[due])
                # the loop integrates over the measured tick interval, as ControlLoop.step does
                tl = t_last[due]
                dt_i = np.where(np.isnan(tl), dt, np.minimum(np.maximum(tp - tl, 0.0), 2 * dt))
                t_last[due] = tp
                vs = v_state[due]
                with np.errstate(all="ignore"):
                    u, w_raw = ctrl(mx, my, vs, myaw)
                    if streams is None:
                        Dm, Sm, Cm = D[due], S_pt[due], C_pt[due]
                    else:
                        mm = ctrl.margins(mx, my, vs, myaw)
                        Dm = mm["D_ratio"].min(axis=1)
                        Sm = mm["speed_error_ratio"].max(axis=1)
                        Cm = mm["fence_clearance_m"].min(axis=1)
                # the pre-flight's stop rule (ControlLoop with measure-only thresholds)
                finite = np.isfinite(u).all(axis=1) & np.isfinite(w_raw).all(axis=1)
                bad = ~finite | ~(Dm >= 0.0) | ~(Sm < 1.0)
                crossed[due[bad]] = tp
                # a stop at the speed barrier alone (D measured >= 0, control finite): its min D
                # stays the measured one (not forced <= 0 below)
                speed_only[due[bad]] = (finite & (Dm >= 0.0))[bad]
                alive[due[bad]] = False
                run = ~bad
                # what the run's safety layer sees (the pre-flight judges it at ticks the loop
                # did not stop at)
                g = due[run]
                minDm[g] = np.minimum(minDm[g], Dm[run])
                maxSm[g] = np.maximum(maxSm[g], Sm[run])
                minCm[g] = np.minimum(minCm[g], Cm[run])
                u = np.where(run[:, None], u, 0.0)
                w_raw = np.where(run[:, None], w_raw, 0.0)
                vreq = vs + u * dt_i[:, None]
                if filt is not None:  # the filtered loop's anti-windup (as ControlLoop.step)
                    vc_ = clamp_speed_state(filt, ctrl, mx, my, vreq)
                    f_clamp[due] += (vc_ != vreq).any(axis=1) & run
                    vreq = vc_
                sat = saturate(profile, vreq, w_raw)
                ok_rows = due[run]
                mx_v[ok_rows] = np.maximum(mx_v[ok_rows], np.abs(vreq[run]).max(axis=1))
                mx_w[ok_rows] = np.maximum(mx_w[ok_rows], np.abs(w_raw[run]).max(axis=1))
                mx_u[ok_rows] = np.maximum(mx_u[ok_rows], np.abs(u[run]).max(axis=1))
                mx_wh[ok_rows] = np.maximum(mx_wh[ok_rows], sat.wheel_speed[run].max(axis=1))
                sat_ticks[ok_rows] += (sat.speed | sat.turn | sat.wheel)[run].any(axis=1)
                live = run[:, None]
                # sent: the speed state at the tick and its turn rate (as ControlLoop.step:
                # the zero-order hold of v(t_i), omega(t_i)); the state advances to the request
                hold = saturate(profile, vs, w_raw)
                v_cmd = np.where(live, hold.v, 0.0)
                w_cmd = np.where(live, hold.omega, 0.0)
                v_state[due] = np.where(live, sat.v, vs)
                if filt is not None:  # the loop's filter; it leaves the speed state alone
                    rows_f = np.flatnonzero(run)
                    if batched:
                        filter_batched(due, rows_f, tp, mx, my, myaw, v_cmd, w_cmd)
                    else:  # one start set at a time (the reference of the tie test)
                        for a in rows_f:
                            xp, yp, thp = predict_one(due[a], tp, mx[a], my[a], myaw[a])
                            filter_one(a, due[a], tp, xp, yp, thp, v_cmd, w_cmd)
                    slot_f = sent_n[due] % Hf
                    sent_t[slot_f, due] = tp
                    sent_v[slot_f, due], sent_w[slot_f, due] = v_cmd, w_cmd
                    sent_n[due] += 1
                if streams is None:
                    arrival = np.full((due.size, n), tp + latency_s)
                else:
                    arrival = np.maximum(tp + delay[due, r], arr_last[due])  # in order
                    arr_last[due] = arrival
                slot = i % K
                ring_arr[slot, due], ring_tick[slot, due] = arrival, i
                ring_v[slot, due], ring_w[slot, due] = v_cmd, w_cmd
            if not alive.any():
                break
            # the fleet: apply the commands due (the latest arrived wins), then move
            # due at this point's time (tp, computed as the command's time is: an accumulated
            # clock drifted by ~1e-12 s and applied some commands one substep late)
            arrived = (ring_arr <= tp + ARRIVAL_EPS_S) & (ring_tick > applied[None])
            if arrived.any():
                newest = np.where(arrived, ring_tick, -1).max(axis=0)
                new = newest > applied
                k_slot = (np.maximum(newest, 0) % K)[None]
                vc = np.take_along_axis(ring_v, k_slot, axis=0)[0]
                wc = np.take_along_axis(ring_w, k_slot, axis=0)[0]
                s2 = saturate(profile, vc, wc)
                fv = np.where(new, np.where(vc == 0.0, 0.0, s2.v), fv)
                fw = np.where(new, np.where((vc != 0.0) | (wc != 0.0), s2.omega, 0.0), fw)
                applied = np.where(new, newest, applied)
            if streams is None:
                x, y, yaw = arc_step(x, y, yaw, fv, fw, h)
            else:
                vt, wt = (
                    wheel_transfer(fv, fw, profile.wheel_base_m, wheel_f, base_f)
                    if transfer
                    else (fv, fw)
                )
                v_mean, v_act = lag_step(v_act, vt, h, tau)
                w_mean, w_act = lag_step(w_act, wt, h, tau)
                x, y, yaw = arc_step(x, y, yaw, v_mean, w_mean, h)
        if not alive.any():
            break
        if abort_below is not None and (not np.isnan(crossed).all() or minBody.min() < abort_below):
            aborted = t
            break
    ttc = (
        convergence_time(
            t_ticks[: i + 1], good[: i + 1], orbit_period(problem.geometry.sigma, problem.gains.s_d)
        )
        if n_ticks
        else nan.copy()
    )
    ttc = np.where(np.isnan(crossed), ttc, np.nan)
    if aborted is not None:
        ttc = np.full(B, np.nan)
    minD = np.where(np.isnan(crossed) | speed_only, minD, np.minimum(minD, 0.0))
    return SampledOutcome(
        crossed,
        minD,
        maxS,
        minC,
        minBody,
        mx_v,
        mx_w,
        mx_wh,
        mx_u,
        sat_ticks,
        ttc,
        final_q,
        final_err,
        t,
        aborted,
        minP,
        minP_t,
        minP_pair,
        minD_t,
        minD_k,
        minDm,
        maxSm,
        minCm,
        *((f_ticks, f_inf, f_run, f_fall, f_last) if filt is not None else (None,) * 5),
        None if filt is None else _escapes(brks, B),
        None if filt is None else f_clamp,
    )


def _escapes(brks, B: int) -> np.ndarray:
    if brks is None:
        return np.zeros(B, dtype=np.int64)
    return np.array([k.escapes for k in brks], dtype=np.int64)
