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
barrier's domain, ``D_k <= 0``, or the controller is not finite).  ``tests/test_sampled.py``
ties it to :func:`preflight` number for number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mobius_formation.analysis.convergence import converged_from, orbit_period
from mobius_formation.analysis.separation import min_pair_distance
from mobius_formation.config.robots import RobotProfile, saturate
from mobius_formation.model.control import Controller
from mobius_formation.model.lyapunov import shifted_order_parameter
from mobius_formation.model.planes import to_transformed
from mobius_formation.model.problem import Problem
from mobius_formation.model.unicycle import arc_step

__all__ = ["SampledOutcome", "sampled_batch", "convergence_time", "convergence_criteria"]


@dataclass
class SampledOutcome:
    """Per-start-set outcomes of :func:`sampled_batch`, each an array of shape ``(B,)``.

    Attributes
    ----------
    crossed_at : ndarray
        First time [s] the fleet left the barrier's domain (``D_k <= 0``) or the control was
        not finite; NaN if never.
    min_D_ratio : ndarray
        ``min D_k / delta_T^2`` over ticks and substeps (``<= 0`` once crossed).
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

    def as_columns(self) -> dict[str, np.ndarray]:
        """The arrays as a mapping (table columns; the pair as ``min_pair_i``,
        ``min_pair_j``)."""
        out = {
            k: v
            for k, v in self.__dict__.items()
            if k not in ("t_end", "aborted_at", "min_pair_distance_pair")
        }
        if self.min_pair_distance_pair is not None:
            out["min_pair_i"] = self.min_pair_distance_pair[:, 0]
            out["min_pair_j"] = self.min_pair_distance_pair[:, 1]
        return out


def convergence_criteria(
    geom, x, y, v, theta, target: float, orbit_tol: float, q_tol: float, phase_offsets=None
):
    """Convergence at physical states ``(..., N)`` (``x, y`` [m], ``v`` [m/s], ``theta``
    [rad]): every orbit error ``||p_k - c_d| - r_d| <= orbit_tol r_d`` and
    ``||q| - target| <= q_tol`` with ``q`` the order parameter of the transformed-plane
    headings (eq. ``shifted_order_parameter``; of ``gamma - phase_offsets`` for offset
    synchronization), as ``simulate`` judges it.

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
    q = np.abs(shifted_order_parameter(gamma, phase_offsets))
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
        still before the first command arrives).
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
    h = dt / substeps
    n_ticks = int(math.floor(duration * rate_hz + 1e-9))
    target = 1.0 if problem.gains.K < 0 else 0.0
    radius = profile.radius_m

    fv = np.zeros((B, n))  # the fleet's applied command
    fw = np.zeros((B, n))
    pending: list[tuple[float, np.ndarray, np.ndarray]] = []
    fleet_t = 0.0
    alive = np.ones(B, dtype=bool)
    nan = np.full(B, np.nan)
    crossed = nan.copy()
    minD = np.full(B, np.inf)
    maxS = np.zeros(B)
    minC = np.full(B, np.inf)
    minBody = np.full(B, np.inf)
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
        S = m["speed_error_ratio"].max(axis=1)
        np.minimum(minD, np.where(live, D, np.inf), out=minD)
        np.maximum(maxS, np.where(live, S, 0.0), out=maxS)
        C = m["fence_clearance_m"]
        np.minimum(minC, np.where(live, C.min(axis=1), np.inf), out=minC)
        np.minimum(minBody, np.where(live, body(xx, yy, C), np.inf), out=minBody)
        return D, S

    t = 0.0
    for i in range(n_ticks):
        # the loop integrates over the measured tick interval, as ControlLoop.step does
        dt_i = dt if i == 0 else min(max(i * dt - t, 0.0), 2 * dt)
        t = i * dt
        with np.errstate(all="ignore"):
            u, w_raw = ctrl(x, y, v_state, yaw)
            D_tick, S_tick = measure(x, y, v_state, yaw, alive, t)
        # the pre-flight's stop rule (ControlLoop with measure-only thresholds)
        bad = (
            ~(np.isfinite(u).all(axis=1) & np.isfinite(w_raw).all(axis=1))
            | ~(D_tick >= 0.0)
            | ~(S_tick < 1.0)
        )
        newly = alive & bad
        crossed[newly] = t
        was_alive = alive.copy()
        alive &= ~bad
        # convergence criteria at this tick (final values frozen once a start set stopped, so
        # that a row does not depend on the other rows of the batch)
        good[i], q_i, err_i = convergence_criteria(
            geom, x, y, v_state, yaw, target, orbit_tol, q_tol, problem.phase_offsets
        )
        final_q = np.where(was_alive, q_i, final_q)
        final_err = np.where(was_alive, err_i, final_err)
        if not alive.any():
            break
        u = np.where(alive[:, None], u, 0.0)
        w_raw = np.where(alive[:, None], w_raw, 0.0)
        vreq = v_state + u * dt_i
        sat = saturate(profile, vreq, w_raw)
        live = alive[:, None]
        mx_v = np.maximum(mx_v, np.where(alive, np.abs(vreq).max(axis=1), 0.0))
        mx_w = np.maximum(mx_w, np.where(alive, np.abs(w_raw).max(axis=1), 0.0))
        mx_u = np.maximum(mx_u, np.where(alive, np.abs(u).max(axis=1), 0.0))
        mx_wh = np.maximum(mx_wh, np.where(alive, sat.wheel_speed.max(axis=1), 0.0))
        sat_ticks += (alive & (sat.speed | sat.turn | sat.wheel).any(axis=1)).astype(np.int64)
        v_cmd = np.where(live, sat.v, 0.0)
        w_cmd = np.where(live, sat.omega, 0.0)
        v_state = np.where(live, sat.v, v_state)
        pending.append((t + latency_s, v_cmd, w_cmd))
        for j in range(substeps):
            while pending and pending[0][0] <= fleet_t + 1e-12:
                _, vc, wc = pending.pop(0)
                s2 = saturate(profile, vc, wc)
                fv = np.where(vc == 0.0, 0.0, s2.v)
                fw = np.where((vc != 0.0) | (wc != 0.0), s2.omega, 0.0)
            x, y, yaw = arc_step(x, y, yaw, fv, fw, h)
            fleet_t += h
            if j < substeps - 1:
                with np.errstate(all="ignore"):
                    # as the pre-flight: the speed barrier on the controller's speed state, D_k
                    # and the fence on the pose
                    D, _ = measure(x, y, v_state, yaw, alive, t + (j + 1) * h)
                hit = alive & ~(D > 0.0)
                crossed[hit] = t + (j + 1) * h
                alive &= ~hit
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
    minD = np.where(np.isnan(crossed), minD, np.minimum(minD, 0.0))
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
    )
