"""Sampled-data safety filter: one QP per tick over every robot's command.

The paper's barrier guarantee (``D_k > 0``, i.e. ``|E_k| < delta_T`` in the transformed plane,
hence inside the geofence ``C'``) holds for the continuous-time closed loop.  A robot loop
holds each command for one tick (zero-order hold) and the command reaches the robot after a
latency, so the controller can carry a robot across the barrier between two samples (the
paper's experiment does at 50 Hz, t ~ 19 s, with no limit saturated).  Nothing in the paper
keeps two robots apart: synchronisation drives every robot to one point.

Before the commands are published, :func:`filter_commands`

1. takes each robot's pose at the moment the new command takes effect, ``t + L`` (``L`` the
   configured latency), predicted from its last measured pose by the exact unicycle arcs
   (:func:`~mobius_formation.model.unicycle.arc_step`) of the commands already sent and still
   in force (:func:`predict_pose`, called by the loop for *all* robots at once);
2. predicts, under a command held for one tick, at the ``checkpoints`` times ``tau`` of
   :func:`checkpoint_times` (equally spaced over ``(t + L, t + L + dt]``, plus an optional
   look-ahead): the barrier margin ``D_k / delta_T^2`` (via the Möbius map,
   :meth:`~mobius_formation.model.control.Controller.margins`), the body clearance (geofence
   clearance of the centre minus the profile's ``radius_m``) and the distance ``|p_i - p_j|``
   of every pair of robots that can come within reach during the tick;
3. keeps every command when all predicted values satisfy the discrete-time barrier condition
   below (the nominal commands are then returned unchanged, bit for bit); otherwise solves
   one quadratic program over the commands ``z = (v_0, omega_0, ..., v_{M-1}, omega_{M-1})``
   of the ``M`` active robots::

       minimise    sum_i  w_v (v_i - v_i^nom)^2 + w_omega (omega_i - omega_i^nom)^2
       subject to  h(z_0) + dh/dz (z - z_0) >= b(tau)      for every safety row h
                   v_min <= v_i <= v_max,  |omega_i| <= omega_max,
                   v_i + |omega_i| wheel_base / 2 <= wheel_speed_max

   with DAQP (through :mod:`qpsolvers`).  The safety rows are, per checkpoint ``tau``, the
   margin ``h = D / delta_T^2`` (floor ``min_barrier_margin``), the body clearance (floor
   ``min_body_clearance_m``) and the pair distance (floor ``min_separation_m``, default
   ``2 radius_m + 0.02``), each with the discrete-time barrier condition
   ``h(t + tau) - floor >= (1 - decay_per_tick) ** (tau / dt) (h(t) - floor)``: robots
   approach a floor geometrically instead of grazing it.  A floor above the value already
   reached at ``t + L`` is replaced by that value ("do not get worse").

The rows are linearised in ``(v, omega)`` around ``z_0`` (first the nominal command, then the
last QP solution) by central differences of the exact arcs and margins.  Every solution is
verified with the exact prediction at the checkpoints; if a row is violated, the QP is
re-linearised around the solution (``sqp_iterations`` rounds, sequential QP).  If the QP is
infeasible, a version with a slack on every safety row (weight ``slack_weight``) is solved and
the robots whose rows needed a slack are flagged ``infeasible`` (event
``safety_filter_infeasible``); the nominal command is never sent then.  If the last solution
still violates an exact row, the robots of the violated rows are stopped (``v = omega = 0``,
flag ``fallback``), robots sharing a violated pair row with a stopped robot too, as long as
this lowers the worst exact violation.  Robots that are not ``active`` (stopped, frozen) keep
their command; they are obstacles for the pair rows on the arcs of that command (static if it
is zero).

What it guarantees, and what it assumes
---------------------------------------
If (a) the measured pose is the true pose at its receive time, (b) the robot executes each
command exactly as a unicycle (``x' = v cos yaw, y' = v sin yaw, yaw' = omega``) after a
latency of at most ``latency_s``, and (c) the next command follows within ``dt = 1 / rate``,
then the prediction is exact, and every command that is sent without a flag keeps, *at the
checkpoints* of the tick, the barrier margin, the body clearance and every pair distance
above their floors (the linearisation is never trusted: the sent command was checked on the
exact arcs).  A stop (both robots of a pair, or one robot at the fence) keeps the margins
where they are.  Pairs not given a row cannot violate the condition: their distance minus
the floor exceeds what the speed limits can close within the tick.  Between checkpoints
(``dt / checkpoints`` apart, 5 ms at 50 Hz with 4) the values move by at most their rate
times that interval; the floors are set above the hard limits to cover it (2 mm of body
clearance, 2 cm of separation beyond body contact; the pre-flight measures at finer substeps).
The turn rate moves a position only at second order within one tick (``v tau^2 / 2``), so the
pair rows act mostly through the forward speed: robots meeting head-on slow down and stop
rather than swerve.  Pose noise, wheel slip, a latency above ``latency_s`` or a late tick are
not covered: add margin to the floors for them.  The live safety layer
(:class:`~mobius_formation.robot.loop.SafetyConfig`) still stops all robots on its own
thresholds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from mobius_formation.config.robots import RobotProfile
from mobius_formation.model.control import Controller
from mobius_formation.model.unicycle import arc_step

__all__ = [
    "SafetyFilter",
    "FilterResult",
    "predict_pose",
    "filter_commands",
    "checkpoint_times",
]

_EPS_V = 1e-4  # central-difference steps of the linearisation [m/s], [rad/s]
_EPS_W = 1e-4
_TIGHTEN = 1e-7  # QP rows tightened by this [m/s of normalised row] against rounding
_TOL = 1e-9  # exact verification tolerance of an accepted solution


@dataclass(frozen=True)
class SafetyFilter:
    """Settings of the sampled-data safety filter (:func:`filter_commands`).

    Attributes
    ----------
    min_barrier_margin : float
        Floor of the predicted ``D_k / delta_T^2`` (default 0.002, twice the live safety
        stop's default ``SafetyConfig.min_barrier_margin``, so that the filter acts first).
    min_body_clearance_m : float
        Floor of the predicted body clearance [m]: geofence clearance of the robot's centre
        minus the profile's ``radius_m`` (default 0.002 m: the body stays inside ``C'``, with
        2 mm for the motion between checkpoints).
    latency_s : float
        Command latency bound [s]: a command sent at ``t`` acts from ``t + latency_s``.
    checkpoints : int
        Prediction times per tick (equally spaced over the tick, the last one at its end).
    horizon_s : float
        Look-ahead [s]: the command, held, must also keep the floors at ``horizon_points``
        further times up to this horizon (default 0: one tick only, which is all the
        guarantee needs).
    horizon_points : int
        Checkpoints between the end of the tick and ``horizon_s``.
    decay_per_tick : float
        Discrete-time barrier condition: above its floor, a value ``h`` (``D_k / delta_T^2``,
        the body clearance or a pair distance, minus the floor) may shrink by at most this
        fraction per tick, ``h(t + tau) >= (1 - decay) ** (tau / dt) h(t)``.
    min_separation_m : float or None
        Floor of the predicted distance between two robot centres [m]; ``None`` (default):
        ``2 radius_m + 0.02`` of the profile (bodies 2 cm apart).
    weight_v, weight_omega : float
        Weights of the squared deviation from the nominal speed [(m/s)^-2] and turn rate
        [(rad/s)^-2] in the QP's cost (default 1 and 0.01: a turn-rate change of 1 rad/s
        costs as much as a speed change of 0.1 m/s).
    sqp_iterations : int
        Linearise-solve-verify rounds before the fallback (default 4).
    slack_weight : float
        Weight of the slacks of the safety rows when the QP is infeasible (quadratic and
        linear penalty, rows normalised to m/s; default 1e6).
    """

    min_barrier_margin: float = 0.002
    min_body_clearance_m: float = 0.002
    latency_s: float = 0.0
    checkpoints: int = 4
    horizon_s: float = 0.0
    horizon_points: int = 8
    decay_per_tick: float = 0.2
    min_separation_m: float | None = None
    weight_v: float = 1.0
    weight_omega: float = 0.01
    sqp_iterations: int = 4
    slack_weight: float = 1e6

    def __post_init__(self) -> None:
        finite = ["min_barrier_margin", "min_body_clearance_m", "latency_s", "horizon_s"]
        finite += ["decay_per_tick", "weight_v", "weight_omega", "slack_weight"]
        if self.min_separation_m is not None:
            finite.append("min_separation_m")
        for f in finite:
            val = getattr(self, f)
            if isinstance(val, bool) or not (isinstance(val, int | float) and math.isfinite(val)):
                raise ValueError(f"safety_filter.{f}: must be a finite number, got {val!r}")
        if not 0 <= self.min_barrier_margin < 1:
            raise ValueError(
                "safety_filter.min_barrier_margin: must be in [0, 1), got "
                f"{self.min_barrier_margin}"
            )
        if not 0 < self.decay_per_tick <= 1:
            raise ValueError(
                f"safety_filter.decay_per_tick: must be in (0, 1], got {self.decay_per_tick}"
            )
        if self.latency_s < 0:
            raise ValueError(f"safety_filter.latency_s: must be >= 0 s, got {self.latency_s}")
        if self.horizon_s < 0:
            raise ValueError(f"safety_filter.horizon_s: must be >= 0 s, got {self.horizon_s}")
        if self.min_separation_m is not None and self.min_separation_m < 0:
            raise ValueError(
                f"safety_filter.min_separation_m: must be >= 0 m, got {self.min_separation_m}"
            )
        for f in ("weight_v", "weight_omega", "slack_weight"):
            if getattr(self, f) <= 0:
                raise ValueError(f"safety_filter.{f}: must be > 0, got {getattr(self, f)}")
        for f in ("checkpoints", "horizon_points", "sqp_iterations"):
            val = getattr(self, f)
            if isinstance(val, bool) or not (isinstance(val, int) and val >= 1):
                raise ValueError(f"safety_filter.{f}: must be an integer >= 1, got {val!r}")

    def separation(self, profile: RobotProfile) -> float:
        """The pair-distance floor [m] for ``profile``."""
        if self.min_separation_m is not None:
            return float(self.min_separation_m)
        return 2.0 * profile.radius_m + 0.02

    def summary(self) -> dict:
        """The settings as plain data."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def predict_pose(x, y, yaw, t_pose, t_end, sent_t, sent_v, sent_w, latency_s: float = 0.0):
    """Pose at ``t_end`` from the pose measured at ``t_pose`` under the commands in force.

    A command sent at ``sent_t[j]`` acts from ``sent_t[j] + latency_s`` until the next one
    does; before the first, the robot is at rest.  Each piece is an exact unicycle arc
    (:func:`~mobius_formation.model.unicycle.arc_step`).

    Parameters
    ----------
    x, y, yaw : ndarray, shape (N,)
        Measured pose [m], [m], [rad].
    t_pose : ndarray, shape (N,)
        When it was measured [s].
    t_end : float
        Prediction time [s] (``>= t_pose``).
    sent_t : ndarray, shape (H,)
        Send times of the last commands, increasing [s].
    sent_v, sent_w : ndarray, shape (H, N)
        Those commands [m/s], [rad/s].
    latency_s : float

    Returns
    -------
    x, y, yaw : ndarray, shape (N,)
    """
    x, y, yaw = (np.asarray(a, float).copy() for a in (x, y, yaw))
    t_pose = np.asarray(t_pose, float)
    act = np.asarray(sent_t, float) + latency_s
    H = act.size
    v_now = np.zeros_like(x)
    w_now = np.zeros_like(x)
    for j in range(H):  # command in force at t_pose
        on = act[j] <= t_pose
        v_now = np.where(on, sent_v[j], v_now)
        w_now = np.where(on, sent_w[j], w_now)
    t_cur = t_pose.copy()
    for j in range(H):  # loop over the (few) commands in flight, vectorised over robots
        start = np.clip(act[j], t_cur, t_end)
        h = start - t_cur
        x, y, yaw = arc_step(x, y, yaw, v_now, w_now, h)
        t_cur = start
        later = act[j] > t_pose
        v_now = np.where(later, sent_v[j], v_now)
        w_now = np.where(later, sent_w[j], w_now)
    x, y, yaw = arc_step(x, y, yaw, v_now, w_now, t_end - t_cur)
    return x, y, yaw


def checkpoint_times(filt: SafetyFilter, dt: float) -> np.ndarray:
    """Times [s after the command takes effect] at which commands are checked: ``checkpoints``
    over the tick, then ``horizon_points`` up to ``horizon_s``."""
    t = dt * np.arange(1, filt.checkpoints + 1) / filt.checkpoints
    if filt.horizon_s > dt:
        t = np.concatenate([t, np.linspace(dt, filt.horizon_s, filt.horizon_points + 1)[1:]])
    return t


@dataclass
class FilterResult:
    """Outcome of :func:`filter_commands`, arrays of shape ``(N,)``.

    Attributes
    ----------
    v, omega : ndarray
        Commands to publish [m/s], [rad/s].
    changed : ndarray of bool
        The filter replaced the command.
    infeasible : ndarray of bool
        The QP needed a slack on a row of this robot (best effort sent, never the nominal).
    D_nominal, D_filtered : ndarray
        Worst predicted ``D_k / delta_T^2`` over the checkpoints under the nominal and the
        sent command.
    C_nominal, C_filtered : ndarray
        Same for the body clearance [m].
    D_floor, C_floor : ndarray
        The floors applied.
    P_nominal, P_filtered : ndarray
        Worst predicted distance [m] from the robot's centre to any other robot's centre over
        the checkpoints, under the nominal and the sent commands (``inf`` for a lone robot).
    P_floor : ndarray
        Lowest pair-distance floor applied to the robot's pairs [m] (``inf`` if none).
    fallback : ndarray of bool
        The robot was stopped because no QP solution passed the exact check.
    iterations : int
        QP solves this tick (0: the nominal commands passed).
    """

    v: np.ndarray
    omega: np.ndarray
    changed: np.ndarray
    infeasible: np.ndarray
    D_nominal: np.ndarray
    D_filtered: np.ndarray
    C_nominal: np.ndarray
    C_filtered: np.ndarray
    D_floor: np.ndarray
    C_floor: np.ndarray
    P_nominal: np.ndarray
    P_filtered: np.ndarray
    P_floor: np.ndarray
    fallback: np.ndarray
    iterations: int = 0


def _omega_limit(profile: RobotProfile, v):
    """Largest ``|omega|`` admissible at forward speed ``v`` (turn-rate and wheel limits)."""
    wheel = (profile.wheel_speed_max - np.abs(v)) / (0.5 * profile.wheel_base_m)
    return np.clip(np.minimum(profile.omega_max, wheel), 0.0, None)


class _Tick:
    """The exact rows of one tick: bounds, evaluation, linearisation and the QP."""

    def __init__(self, filt, ctrl, profile, x0, y0, yaw0, v_nom, w_nom, dt, active):
        self.filt, self.ctrl, self.profile = filt, ctrl, profile
        self.x0, self.y0, self.yaw0 = x0, y0, yaw0
        self.v_nom, self.w_nom, self.active = v_nom, w_nom, active
        n = x0.size
        self.times = times = checkpoint_times(filt, dt)
        decay = (1.0 - filt.decay_per_tick) ** (times / dt)  # (T,)
        mm0 = ctrl.margins(x0, y0, v_nom, yaw0)
        D0 = np.where(np.isfinite(mm0["D_ratio"]), mm0["D_ratio"], -np.inf)
        C0 = mm0["fence_clearance_m"] - profile.radius_m
        self.D_floor = np.minimum(filt.min_barrier_margin, D0)
        self.C_floor = np.minimum(filt.min_body_clearance_m, C0)
        # per-checkpoint bounds (N, T): geometric approach to the floor, or "no worse" below it
        # (below a floor, "no worse" up to a rounding-level tolerance)
        self.bD = (
            self.D_floor[:, None]
            + np.maximum(D0 - self.D_floor, 0.0)[:, None] * decay
            - (1e-6 * (D0 < filt.min_barrier_margin))[:, None]
        )
        self.bC = (
            self.C_floor[:, None]
            + np.maximum(C0 - self.C_floor, 0.0)[:, None] * decay
            - (1e-9 * (C0 < filt.min_body_clearance_m))[:, None]
        )
        # pairs that can violate their condition within the tick: the rest cannot (their
        # distance minus the floor exceeds what the speed limits close by any checkpoint)
        sep = filt.separation(profile)
        p0 = x0 + 1j * y0
        iu, ju = np.triu_indices(n, 1)
        d0 = np.abs(p0[iu] - p0[ju])
        floor = np.minimum(sep, d0)
        speed = np.where(active, max(profile.v_max, 0.0), np.abs(v_nom))
        reach = (speed[iu] + speed[ju])[:, None] * times  # (P, T)
        need = (active[iu] | active[ju]) & np.any(
            (d0 - floor)[:, None] * (1.0 - decay) <= reach + 1e-12, axis=1
        )
        self.pi, self.pj = iu[need], ju[need]
        self.p_floor_pairs = floor[need]
        self.bP = (
            floor[need, None] + (d0 - floor)[need, None] * decay - (1e-10 * (d0 < sep))[need, None]
        )
        pf = np.full(n, np.inf)
        np.minimum.at(pf, self.pi, self.p_floor_pairs)
        np.minimum.at(pf, self.pj, self.p_floor_pairs)
        self.P_floor = pf
        # the box: speed band (a stop allowed if nominal), turn rate, wheel speed
        self.lb_v = np.minimum(profile.v_min, np.maximum(v_nom, 0.0))
        self.ub_v = np.full(n, float(profile.v_max))
        self.idx = np.flatnonzero(active)  # robots with variables
        self.col = np.full(n, -1)
        self.col[self.idx] = np.arange(self.idx.size)

    # ---------------------------------------------------------------- exact prediction
    def rollout(self, v, w):
        """Poses at the checkpoints under commands ``v, w`` of shape (..., N): (..., N, T)."""
        t = self.times
        return arc_step(
            self.x0[:, None], self.y0[:, None], self.yaw0[:, None], v[..., None], w[..., None], t
        )

    def values(self, v, w):
        """Exact D, C (..., N, T), positions (..., N, T) complex, pair distances (..., P, T)."""
        x, y, th = self.rollout(v, w)
        mm = self.ctrl.margins(x, y, np.broadcast_to(v[..., None], x.shape), th)
        D = np.where(np.isfinite(mm["D_ratio"]), mm["D_ratio"], -np.inf)
        C = mm["fence_clearance_m"] - self.profile.radius_m
        p = x + 1j * y
        dP = np.abs(p[..., self.pi, :] - p[..., self.pj, :])
        return D, C, p, dP

    def slacks(self, v, w):
        """Exact slack of every row (active robots' and screened pairs'): sD, sC (N, T) with
        ``inf`` for inactive robots, sP (P, T); and the values."""
        D, C, p, dP = self.values(v, w)
        act = self.active[:, None]
        sD = np.where(act & np.isfinite(self.bD), D - self.bD, np.inf)
        sC = np.where(act & np.isfinite(self.bC), C - self.bC, np.inf)
        sP = dP - self.bP
        return sD, sC, sP, (D, C, p)

    @staticmethod
    def worst(sD, sC, sP) -> float:
        w = min(sD.min(initial=np.inf), sC.min(initial=np.inf))
        return float(min(w, sP.min(initial=np.inf)))

    def pair_min(self, p):
        """Worst distance [m] to any other robot over the checkpoints, per robot (N,)."""
        n = p.shape[0]
        if n < 2:
            return np.full(n, np.inf)
        d = np.abs(p[:, None, :] - p[None, :, :]).min(axis=2)
        d[np.arange(n), np.arange(n)] = np.inf
        return d.min(axis=1)

    # ---------------------------------------------------------------- the QP
    def linearise(self, v, w):
        """Values and central-difference gradients in (v, omega) at the checkpoints."""
        ev, ew = _EPS_V, _EPS_W
        vs = np.stack([v, v + ev, v - ev, v, v])
        ws = np.stack([w, w, w, w + ew, w - ew])
        D, C, p, _ = self.values(vs, ws)
        D = np.where(np.isfinite(D), D, np.nan)
        g = {}
        for name, a in (("D", D), ("C", C), ("p", p)):
            g[name] = (a[0], (a[1] - a[2]) / (2 * ev), (a[3] - a[4]) / (2 * ew))
        return g

    def build(self, v, w):
        """Rows ``G z <= h`` of the QP linearised at ``(v, w)``, normalised to unit gradient.

        Returns ``G (R, 2M), h (R,), owner (R, 2)`` (robot indices of each row, -1 if none)."""
        g = self.linearise(v, w)
        M = self.idx.size
        idx = self.idx
        lb = np.concatenate([self.lb_v[idx, None], -np.full((M, 1), self.profile.omega_max)], 1)
        ub = np.concatenate([self.ub_v[idx, None], np.full((M, 1), self.profile.omega_max)], 1)
        z0 = np.stack([v[idx], w[idx]], axis=1)  # (M, 2)
        rows_G, rows_h, rows_o = [], [], []
        for name, b in (("D", self.bD), ("C", self.bC)):
            val, dv, dw = (a[idx] for a in g[name])  # (M, T)
            bb = b[idx]
            ok = np.isfinite(val) & np.isfinite(bb) & np.isfinite(dv) & np.isfinite(dw)
            nrm = np.hypot(dv, dw)
            ok &= nrm > 1e-12
            # prune rows that no command in the box can make active (exact for the linear row)
            worst_drop = np.maximum(-dv * (lb[:, :1] - z0[:, :1]), -dv * (ub[:, :1] - z0[:, :1]))
            worst_drop += np.maximum(-dw * (lb[:, 1:] - z0[:, 1:]), -dw * (ub[:, 1:] - z0[:, 1:]))
            ok &= ~(val - bb > worst_drop + 1e-12)
            k, t = np.nonzero(ok)
            if k.size:
                s = nrm[k, t]
                G = np.zeros((k.size, 2 * M))
                G[np.arange(k.size), 2 * k] = -dv[k, t] / s
                G[np.arange(k.size), 2 * k + 1] = -dw[k, t] / s
                rhs = (val[k, t] - bb[k, t] - dv[k, t] * z0[k, 0] - dw[k, t] * z0[k, 1]) / s
                rows_G.append(G)
                rows_h.append(rhs - _TIGHTEN)
                rows_o.append(np.stack([idx[k], np.full(k.size, -1)], axis=1))
        if self.pi.size:
            p, pv, pw = g["p"]
            pi, pj = self.pi, self.pj
            diff = p[pi] - p[pj]  # (P, T)
            d = np.abs(diff)
            u = np.where(d > 1e-12, diff / np.where(d > 1e-12, d, 1.0), 1.0)
            gi_v, gi_w = (np.real(np.conj(u) * pv[pi]), np.real(np.conj(u) * pw[pi]))
            gj_v, gj_w = (-np.real(np.conj(u) * pv[pj]), -np.real(np.conj(u) * pw[pj]))
            ai, aj = self.active[pi][:, None], self.active[pj][:, None]
            gi_v, gi_w = gi_v * ai, gi_w * ai
            gj_v, gj_w = gj_v * aj, gj_w * aj
            nrm = np.sqrt(gi_v**2 + gi_w**2 + gj_v**2 + gj_w**2)
            ok = nrm > 1e-12
            q, t = np.nonzero(ok)
            if q.size:
                s = nrm[q, t]
                ci, cj = self.col[pi[q]], self.col[pj[q]]
                G = np.zeros((q.size, 2 * M))
                r = np.arange(q.size)
                lin = d[q, t] - self.bP[q, t]
                for c, gv, gw, rob in ((ci, gi_v, gi_w, pi), (cj, gj_v, gj_w, pj)):
                    on = c >= 0
                    G[r[on], 2 * c[on]] = -gv[q, t][on] / s[on]
                    G[r[on], 2 * c[on] + 1] = -gw[q, t][on] / s[on]
                    lin = lin - np.where(on, gv[q, t] * v[rob[q]] + gw[q, t] * w[rob[q]], 0.0)
                rows_G.append(G)
                rows_h.append(lin / s - _TIGHTEN)
                own = np.stack([np.where(ci >= 0, pi[q], -1), np.where(cj >= 0, pj[q], -1)], 1)
                rows_o.append(own)
        if rows_G:
            return np.vstack(rows_G), np.concatenate(rows_h), np.vstack(rows_o), lb, ub
        return np.zeros((0, 2 * M)), np.zeros(0), np.zeros((0, 2), int), lb, ub

    def solve(self, v, w):
        """One QP linearised at ``(v, w)``: new ``(v, w)`` (N,) and the robots whose rows
        needed a slack (bool (N,))."""
        from qpsolvers import solve_qp

        f, prof = self.filt, self.profile
        G, h, owner, lb, ub = self.build(v, w)
        idx = self.idx
        M = idx.size
        wts = np.tile([f.weight_v, f.weight_omega], M)
        znom = np.stack([self.v_nom[idx], np.clip(self.w_nom[idx], lb[:, 1], ub[:, 1])], 1)
        znom = znom.reshape(-1)
        P = np.diag(2.0 * wts)
        q = -2.0 * wts * znom
        half = 0.5 * prof.wheel_base_m
        Gw = np.zeros((2 * M, 2 * M))  # wheel speeds: v +- omega b / 2 <= wheel_speed_max
        Gw[2 * np.arange(M), 2 * np.arange(M)] = 1.0
        Gw[2 * np.arange(M), 2 * np.arange(M) + 1] = half
        Gw[2 * np.arange(M) + 1, 2 * np.arange(M)] = 1.0
        Gw[2 * np.arange(M) + 1, 2 * np.arange(M) + 1] = -half
        hw = np.full(2 * M, float(prof.wheel_speed_max))
        lbz, ubz = lb.reshape(-1), ub.reshape(-1)
        slack = np.zeros(v.size, bool)
        z = solve_qp(P, q, np.vstack([G, Gw]), np.concatenate([h, hw]), lb=lbz, ub=ubz,
                     solver="daqp")  # fmt: skip
        if z is None:  # infeasible: a slack on every safety row
            R = G.shape[0]
            Ps = np.zeros((2 * M + R, 2 * M + R))
            Ps[: 2 * M, : 2 * M] = P
            Ps[2 * M :, 2 * M :] = np.eye(R) * 2.0 * f.slack_weight
            qs = np.concatenate([q, np.full(R, f.slack_weight)])
            Gs = np.zeros((R + 2 * M, 2 * M + R))
            Gs[:R, : 2 * M] = G
            Gs[:R, 2 * M :] = -np.eye(R)
            Gs[R:, : 2 * M] = Gw
            zs = solve_qp(
                Ps,
                qs,
                Gs,
                np.concatenate([h, hw]),
                lb=np.concatenate([lbz, np.zeros(R)]),
                ub=np.concatenate([ubz, np.full(R, np.inf)]),
                solver="daqp",
            )
            if zs is None:  # pragma: no cover - a box-feasible slack QP always has a solution
                zs = np.concatenate([np.clip(znom, lbz, ubz), np.zeros(R)])
            z, s = zs[: 2 * M], zs[2 * M :]
            used = owner[s > 1e-9].ravel()
            slack[used[used >= 0]] = True
        z = z.reshape(M, 2)
        vn, wn = v.copy(), w.copy()
        vz = np.clip(z[:, 0], lb[:, 0], ub[:, 0])
        wl = _omega_limit(prof, vz)
        wz = np.clip(z[:, 1], -wl, wl)
        # robots the QP left at their nominal command keep it bit for bit
        keep = (np.abs(vz - self.v_nom[idx]) <= 1e-10) & (np.abs(wz - self.w_nom[idx]) <= 1e-10)
        vn[idx] = np.where(keep, self.v_nom[idx], vz)
        wn[idx] = np.where(keep, self.w_nom[idx], wz)
        return vn, wn, slack


def filter_commands(
    filt: SafetyFilter,
    ctrl: Controller,
    profile: RobotProfile,
    x0,
    y0,
    yaw0,
    v_nom,
    w_nom,
    dt: float,
    active=None,
) -> FilterResult:
    """Replace the commands whose predicted margins or pair distances over the next tick
    break their barrier condition by the nearest admissible ones (one QP over all robots).

    Parameters
    ----------
    filt : SafetyFilter
    ctrl : Controller
    profile : RobotProfile
    x0, y0, yaw0 : ndarray, shape (N,)
        Predicted pose of every robot when the new command takes effect [m], [m], [rad]
        (see :func:`predict_pose`).
    v_nom, w_nom : ndarray, shape (N,)
        Nominal commands (within the profile's limits) [m/s], [rad/s].
    dt : float
        Tick [s].
    active : ndarray of bool, shape (N,), or None
        Robots to filter (default all).  The others keep their command and are obstacles
        moving on its arc (static if it is zero) for the pair rows.

    Returns
    -------
    FilterResult
    """
    x0, y0, yaw0, v_nom, w_nom = (
        np.atleast_1d(np.asarray(a, float)) for a in (x0, y0, yaw0, v_nom, w_nom)
    )
    n = x0.size
    active = np.ones(n, bool) if active is None else np.asarray(active, bool)
    tk = _Tick(filt, ctrl, profile, x0, y0, yaw0, v_nom, w_nom, dt, active)
    sD, sC, sP, (Dn, Cn, pn) = tk.slacks(v_nom, w_nom)
    Dn_min, Cn_min, Pn = Dn.min(axis=1), Cn.min(axis=1), tk.pair_min(pn)
    false = np.zeros(n, bool)
    if tk.worst(sD, sC, sP) >= 0 or not active.any():
        return FilterResult(
            v_nom.copy(), w_nom.copy(), false, false.copy(), Dn_min, Dn_min.copy(), Cn_min,
            Cn_min.copy(), tk.D_floor, tk.C_floor, Pn, Pn.copy(), tk.P_floor, false.copy(), 0,
        )  # fmt: skip
    # sequential QP: linearise at the nominal, then at each solution, until the exact check
    v, w = v_nom.copy(), w_nom.copy()
    it = 0
    while it < filt.sqp_iterations:
        it += 1
        v, w, infeasible = tk.solve(v, w)
        sD, sC, sP, vals = tk.slacks(v, w)
        worst = tk.worst(sD, sC, sP)
        if worst >= -_TOL:
            break
    # fallback: stop the robots of violated rows (and their violated partners) while it helps
    fallback = np.zeros(n, bool)
    if worst < -_TOL:
        vf, wf = v.copy(), w.copy()
        cur = worst
        for _ in range(n):
            bad = np.zeros(n, bool)
            bad |= (sD < -_TOL).any(axis=1) | (sC < -_TOL).any(axis=1)
            bp = (sP < -_TOL).any(axis=1)
            bad[tk.pi[bp]] = True
            bad[tk.pj[bp]] = True
            bad &= active & ~((vf == 0) & (wf == 0))
            if not bad.any():
                break
            vf[bad], wf[bad] = 0.0, 0.0
            sD2, sC2, sP2, vals2 = tk.slacks(vf, wf)
            w2 = tk.worst(sD2, sC2, sP2)
            if w2 <= cur:
                break
            fallback |= bad
            v, w, sD, sC, sP, vals, cur = vf.copy(), wf.copy(), sD2, sC2, sP2, vals2, w2
            if cur >= -_TOL:
                break
    D, C, p = vals
    changed = (v != v_nom) | (w != w_nom)
    return FilterResult(
        v, w, changed, infeasible & active, Dn_min, D.min(axis=1), Cn_min, C.min(axis=1),
        tk.D_floor, tk.C_floor, Pn, tk.pair_min(p), tk.P_floor, fallback, it,
    )  # fmt: skip
