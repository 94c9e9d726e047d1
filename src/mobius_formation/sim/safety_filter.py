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

   with DAQP (called directly), per independent group: the cost is diagonal and every row
   couples one robot or one pair, so the QP separates over the groups of robots linked by
   rows (the connected components of "robots sharing a row"), and each group is solved as its
   own QP (the same optimum; ``SPLIT``).  The safety rows are, per checkpoint ``tau``, the
   margin ``h = D / delta_T^2`` (floor ``min_barrier_margin``), the body clearance (floor
   ``min_body_clearance_m``) and the pair distance (floor ``min_separation_m``, default
   ``2 radius_m + 0.02``), each with the discrete-time barrier condition
   ``h(t + tau) - floor >= (1 - decay_per_tick) ** (tau / dt) (h(t) - floor)``: robots
   approach a floor geometrically instead of grazing it.  A floor above the value already
   reached at ``t + L`` is replaced by that value ("do not get worse").

The rows are linearised in ``(v, omega)`` around ``z_0`` (first the nominal command, then the
last QP solution) with closed-form derivatives of the exact arcs (:func:`arc_jacobian`), of
the margins through the Möbius map (:func:`margin_jacobian`) and of the pair distances.  Every
solution is verified with the exact prediction at the checkpoints; if a row is violated, the QP
is re-linearised around the solution (``sqp_iterations`` rounds, sequential QP).

Relative-degree-2 pair rows ("steering rows"): the turn rate moves a position only at second
order within one tick (``v tau^2 / 2``), so with the distance rows alone robots meeting head-on
brake and stop rather than swerve.  For every pair within reach, the filter adds the soft row
``psi = d - floor + k d_dot >= 0`` at the look-ahead ``tau_L = pair_lookahead_s`` under the
held commands (``k = pair_speed_gain_s``; :func:`closing_speed_jacobian`): ``d_dot`` depends on
the headings ``yaw + omega tau_L``, so the turn rate acts at first order.  ``psi >= 0`` caps
the closing speed at ``(d - floor) / k`` (in continuous time it makes ``d - floor`` decay at
most like ``exp(-t / k)``, never reaching 0).  These rows are soft (penalty
``pair_steer_weight``, DAQP soft constraints) and not part of the exact check: they steer, the
distance rows guarantee.  The body clearance ``C`` has the same second-order turn rate, so a
robot driven at the fence would brake to a stop at its floor and stay there (measured: the
stops kept offset synchronization from converging); every robot whose clearance is within
reach of its floor gets the same soft row ``psi_C = C - C_floor + k C_dot >= 0`` at ``tau_L``
(the fence centre as a static partner of :func:`closing_speed_jacobian`), and turns along the
fence instead.  If the QP is infeasible, it is solved again with every exact row soft (DAQP soft
constraints, penalty ``slack_weight``; the steering rows dropped; per group: only the infeasible
groups); the nominal command is never sent then.  Robots whose sent command still fails the
exact check (after the stop fallback below) are flagged ``infeasible`` (event
``safety_filter_infeasible``).  If the last solution
still violates an exact row, the robots of the violated rows (both robots of a violated pair
row) lose their forward speed and turn in place at their nominal turn rate (``v = 0``: the
position, hence every pair distance and fence clearance, stays where it is; only the
heading-dependent margin ``D`` moves), those whose rows are still violated then stop
(``v = omega = 0``), then the robots whose rows these changes violate in turn, and so on (flag
``fallback``); the best of these states is sent if it lowers the worst exact violation (a
stop of every robot involved keeps every row: the margins and the distances of stopped pairs
stay where they are).  The turn in place lets a robot held at its floors turn towards a free
heading (the standstill breaker's escape) instead of freezing.
Robots that are not ``active`` (stopped, frozen) keep their command; they are obstacles for the
pair rows on the arcs of that command (static if it is zero).

What it guarantees, and what it assumes --------------------------------------- If (a) the
measured pose is the true pose at its receive time, (b) the robot executes each command exactly
as a unicycle (``x' = v cos yaw, y' = v sin yaw, yaw' = omega``) after a latency of at most
``latency_s``, and (c) the next command follows within ``dt = 1 / rate``, then the prediction
is exact, and every command that is sent without a flag keeps, *at the checkpoints* of the
tick, the barrier margin, the body clearance and every pair distance above their floors (the
linearisation is never trusted: the sent command was checked on the exact arcs).  A stop (both
robots of a pair, or one robot at the fence) keeps the margins where they are.  Pairs not given
a row cannot violate the condition: their distance minus the floor exceeds what the speed
limits can close within the tick.  Between checkpoints (``dt / checkpoints`` apart, 5 ms at 50
Hz with 4) the values move by at most their rate times that interval; the floors are set above
the hard limits to cover it (2 mm of body clearance, 2 cm of separation beyond body contact;
the pre-flight measures at finer substeps). With the steering rows, robots meeting 8 cm off a
head-on line swerve and pass; on a head-on line the rows' turn-rate gradient vanishes (a
saddle), and 2 cm off it they still stop (both tested) -- until the standstill breaker
(:mod:`~mobius_formation.sim.standstill`, on by default in the loops) turns a robot held at a
stop for ``standstill_after_s`` towards a free heading (tested on the head-on line).  The
paper's speed barrier ``|s~| < delta_S`` is not a row: braking can cross it (an optional speed
band, ``speed_band_fraction``, keeps it but forbids stops).  Pose noise, wheel slip, a latency above
``latency_s`` or a late tick are not covered: add margin to the floors for them.  The live
safety layer (:class:`~mobius_formation.robot.loop.SafetyConfig`) still stops all robots on
its own thresholds."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from mobius_formation.config.robots import RobotProfile
from mobius_formation.model.control import Controller, error_transformed_plane
from mobius_formation.model.unicycle import arc_step
from mobius_formation.sim.standstill import StandstillRule

__all__ = [
    "SafetyFilter",
    "FilterResult",
    "predict_pose",
    "filter_commands",
    "checkpoint_times",
    "speed_band",
    "clamp_speed_state",
    "arc_jacobian",
    "margin_jacobian",
    "closing_speed_jacobian",
    "nominal_passes",
]

_EPS_V = 1e-4  # central-difference steps of the linearisation [m/s], [rad/s]
_EPS_W = 1e-4
_TIGHTEN = 2e-6  # QP rows tightened by this [normalised row], above DAQP's primal tolerance
# and by this [row units: m, or D / delta_T^2], against the linearisation's second-order error
# (capped by half the room a stop leaves, so that a stop stays feasible)
_TIGHTEN_ABS = 3e-7
_TOL = 1e-9  # exact verification tolerance of an accepted solution
# below its floor a value may get worse by this per tick ("no worse" up to rounding; it adds up
# over ticks spent at the floor, so it is kept far below the floors themselves)
_NO_WORSE = 1e-8
_STEER_ACTIVE = 0.05  # steering rows enter the QP where psi < this [m]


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
    pair_lookahead_s : float
        Look-ahead ``tau_L`` [s] of the relative-degree-2 rows (steering rows) of the pairs
        and of the body clearance: under the held commands, ``psi = d - floor + k d_dot >= 0``
        at ``tau_L`` (``d`` a pair distance or the body clearance), where the turn rate acts
        at first order (``d_dot`` through the heading ``yaw + omega tau_L``); 0 turns them
        off.  Default 0.5 s.
    pair_speed_gain_s : float
        The gain ``k`` [s] of the closing speed in ``psi`` (default 0.5 s): ``psi >= 0`` caps
        the closing speed at ``(d - floor) / k``.
    pair_steer_weight : float
        Weight of a steering row's violation (soft rows: they yield when no command in the
        box meets them; they are not part of the exact check; default 1e3).  DAQP measures
        the violation in the cost's metric (see ``_daqp``): for the same violation, a row
        acting through the turn rate alone is charged ``weight_omega / weight_v`` (0.01 at
        the defaults) times what a row with the same coefficient on the speed is.
    speed_band_fraction : float
        The paper's speed barrier ``|s~| < delta_S`` as a speed band in the QP's box: the
        transformed-plane speed ``s = |f'(r)| v / r_d`` of a filtered command stays within
        ``s_d -+ speed_band_fraction delta_S`` (``r`` at the start of the tick; a nominal
        command outside the band is still allowed).  Default ``None``: off, because a hard band
        forbids the stop that the pair and fence rows may need (measured: infeasible ticks).
    speed_state_fraction : float or None
        An anti-windup of the loops with the filter (:func:`clamp_speed_state`): the
        controller's speed state is kept where ``|s~| <= speed_state_fraction delta_S`` at the
        measured pose, so that a robot the filter holds back does not drive it to the speed
        barrier (which stops every robot).  Default 0.95; ``None``: off (measured with and
        without: bench/RESULTS.md, "Safety filter campaign ..., anti-windup on by default").
    standstill_after_s : float or None
        Break standstills (:mod:`mobius_formation.sim.standstill`): a robot that the filter
        holds at a stop this long [s] in a row (default 1 s), while its nominal command
        drives, turns towards a free heading for ``standstill_escape_s``; ``None`` or 0: off.
    standstill_escape_s : float
        Length of such an escape [s] (default 3 s).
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
    pair_lookahead_s: float = 0.5
    pair_speed_gain_s: float = 0.5
    pair_steer_weight: float = 1e3
    speed_band_fraction: float | None = None
    speed_state_fraction: float | None = 0.95
    standstill_after_s: float | None = 1.0
    standstill_escape_s: float = 3.0

    def __post_init__(self) -> None:
        finite = ["min_barrier_margin", "min_body_clearance_m", "latency_s", "horizon_s"]
        finite += ["decay_per_tick", "weight_v", "weight_omega", "slack_weight"]
        finite += ["pair_lookahead_s", "pair_speed_gain_s", "pair_steer_weight"]
        for f in ("speed_band_fraction", "speed_state_fraction"):
            if getattr(self, f) is not None:
                finite.append(f)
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
        for f in ("speed_band_fraction", "speed_state_fraction"):
            val = getattr(self, f)
            if val is not None and not 0 < val <= 1:
                raise ValueError(f"safety_filter.{f}: must be in (0, 1] (or None: off), got {val}")
        for f in ("pair_lookahead_s", "pair_speed_gain_s"):
            if getattr(self, f) < 0:
                raise ValueError(f"safety_filter.{f}: must be >= 0 s, got {getattr(self, f)}")
        for f in ("weight_v", "weight_omega", "slack_weight", "pair_steer_weight"):
            if getattr(self, f) <= 0:
                raise ValueError(f"safety_filter.{f}: must be > 0, got {getattr(self, f)}")
        self.standstill_rule()  # its settings are checked there
        for f in ("checkpoints", "horizon_points", "sqp_iterations"):
            val = getattr(self, f)
            if isinstance(val, bool) or not (isinstance(val, int) and val >= 1):
                raise ValueError(f"safety_filter.{f}: must be an integer >= 1, got {val!r}")

    def standstill_rule(self) -> StandstillRule | None:
        """The standstill breaker's settings (``None``: off)."""
        if self.standstill_after_s is None or self.standstill_after_s == 0:
            return None
        try:
            return StandstillRule(
                after_s=self.standstill_after_s, escape_s=self.standstill_escape_s
            )
        except ValueError as exc:
            msg = str(exc).replace("standstill.", "standstill_", 1)
            if msg.startswith("standstill_after_s"):
                msg += " (0 or None: off)"
            raise ValueError(f"safety_filter.{msg}") from None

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
        New arrays; the pose itself where every pose was measured at ``t_end`` (no latency, a
        fresh pose) and the arcs return it bit for bit (:func:`_pose_is_current`).
    """
    x, y, yaw = (np.asarray(a, float).copy() for a in (x, y, yaw))
    t_pose = np.asarray(t_pose, float)
    act = np.asarray(sent_t, float) + latency_s
    if _pose_is_current(x, y, yaw, t_pose, t_end, act, sent_v, sent_w):
        return x, y, yaw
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


def _pose_is_current(x, y, yaw, t_pose, t_end, act, sent_v, sent_w) -> bool:
    """Whether :func:`predict_pose` returns the pose itself, bit for bit: every pose measured
    at ``t_end`` (so every arc has ``h = 0``), every time and command finite, and no
    coordinate ``-0.0``.

    :func:`~mobius_formation.model.unicycle.arc_step` at ``h = 0`` gives
    ``x + v (a c - b s)`` with ``a = +0``, ``b = +-0``, and ``yaw + w 0``: ``x + (+-0) = x``
    for finite ``x`` other than ``-0.0`` (``-0 + +0 = +0``), while a non-finite yaw, ``v`` or
    ``w`` (or a non-finite time: ``h`` NaN) gives NaN.
    """
    if not (x.shape == y.shape == yaw.shape == t_pose.shape and np.ndim(t_end) == 0):
        return False
    if not math.isfinite(t_end):
        return False
    if not (t_pose == t_end).all() or not np.isfinite(act).all():
        return False
    sent_v, sent_w = np.asarray(sent_v, float), np.asarray(sent_w, float)
    if not (sent_v.shape == sent_w.shape == act.shape + x.shape):
        return False
    if not (np.isfinite(sent_v).all() and np.isfinite(sent_w).all()):
        return False
    return all(np.isfinite(c).all() and not (np.signbit(c) & (c == 0)).any() for c in (x, y, yaw))


def speed_band(ctrl: Controller, x, y, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """The physical speeds [m/s] whose transformed-plane speed error is within ``fraction``
    of the paper's speed barrier.

    The speed barrier ``|s~_k| < delta_S`` (``s~_k = s_k - s_d``, eq. ``s_tilde``) with the
    transformed-plane speed ``s_k = |f'(r_k)| v_k / r_d`` (eq. ``s_k``) holds for
    ``v_k`` in ``((s_d - delta_S) r_d / |f'(r_k)|, (s_d + delta_S) r_d / |f'(r_k)|)``.

    Parameters
    ----------
    ctrl : Controller
        The controller (its geometry and gains).
    x, y : array_like, shape (n,)
        Positions [m].
    fraction : float
        The part of ``delta_S`` allowed, in (0, 1].

    Returns
    -------
    v_lo, v_hi : ndarray, shape (n,)
        Bounds [m/s]: ``|s~| <= fraction delta_S`` exactly for ``v_lo <= v <= v_hi``.
    """
    g, geom = ctrl.law.gains, ctrl.law.geometry
    p = np.asarray(x, float) + 1j * np.asarray(y, float)
    scale = geom.orbit_radius / np.abs(geom.f_prime(geom.to_normalised(p)))
    band = fraction * g.delta_S
    return (g.s_d - band) * scale, (g.s_d + band) * scale


def clamp_speed_state(filt: SafetyFilter, ctrl: Controller, x, y, v) -> np.ndarray:
    """The controller's speed state kept inside ``speed_state_fraction`` of the speed barrier
    (an anti-windup of the filtered loop; eq. ``s_tilde``).

    While the filter holds a robot back, the speed state still integrates the nominal
    ``u_k`` (eq. ``u_k_original_plane``), whose Möbius term compensates a motion at that speed
    which did not happen: it can drift to ``|s~| = delta_S`` and stop the fleet.  This
    projects it back onto the band of :func:`speed_band` (``v`` unchanged when inside, or
    when ``speed_state_fraction`` is ``None``).

    Parameters
    ----------
    filt : SafetyFilter
    ctrl : Controller
    x, y, v : array_like, same shape
        Positions [m] and speed states [m/s].

    Returns
    -------
    ndarray
        The clamped speed states [m/s] (NaN stays NaN).
    """
    v = np.asarray(v, float)
    if filt.speed_state_fraction is None:
        return v
    lo, hi = speed_band(ctrl, x, y, filt.speed_state_fraction)
    return np.where(np.isfinite(v), np.minimum(np.maximum(v, lo), hi), v)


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
        The command sent fails the exact check on a row of this robot: no certified command
        was found (the best effort of the slack QP and the stops is sent, never the nominal).
        A QP that needed a slack but whose solution, or stop fallback, passes the check is
        not counted here (``fallback`` says when the stops were used).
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


_PAIRS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(n, 1)``, cached (the filter asks for it every tick)."""
    got = _PAIRS.get(n)
    if got is None:
        got = _PAIRS[n] = np.triu_indices(n, 1)
    return got


def arc_jacobian(yaw0, v, w, t):
    """Derivatives of the exact unicycle arc (:func:`~mobius_formation.model.unicycle.arc_step`)
    with respect to the held command, in closed form.

    The arc is ``p(t) = p0 + v e^{i yaw0} t phi(i w t)`` with ``phi(s) = (e^s - 1) / s`` and
    ``yaw(t) = yaw0 + w t``, so ``dp/dv = e^{i yaw0} t phi(i w t)``,
    ``dp/domega = i v e^{i yaw0} t^2 phi'(i w t)`` with ``phi'(s) = (s e^s - e^s + 1) / s^2``
    (series ``1/2 + s/3 + s^2/8`` for ``|s| < 1e-3``), ``dyaw/domega = t``, ``dyaw/dv = 0``.

    Parameters
    ----------
    yaw0, v, w, t : array_like, broadcastable
        Initial heading [rad], held speed [m/s] and turn rate [rad/s], elapsed time [s].

    Returns
    -------
    dp_dv : ndarray, complex [m per m/s]
    dp_dw : ndarray, complex [m per rad/s]
    """
    s = 1j * (np.asarray(w, float) * np.asarray(t, float))
    small = np.abs(s) < 1e-3
    ss = np.where(small, 1.0, s)
    es = np.exp(ss)
    phi = np.where(small, 1.0 + s / 2 + s * s / 6, (es - 1.0) / ss)
    dphi = np.where(small, 0.5 + s / 3 + s * s / 8, (ss * es - es + 1.0) / (ss * ss))
    e0 = np.exp(1j * np.asarray(yaw0, float))
    return e0 * t * phi, 1j * np.asarray(v, float) * e0 * (t * t) * dphi


def margin_jacobian(geom, p, yaw, dp, dyaw):
    """Closed-form derivatives of ``D_k / delta_T^2`` and of the fence clearance along a motion.

    With ``r`` the normalised position, ``rho = f(r)`` (Möbius map), ``gamma`` the
    transformed-plane heading and ``E = rho + i sigma e^{i gamma}``
    (:meth:`~mobius_formation.model.control.Controller.margins`)::

        dr     = dp conj(frame_rotation) / orbit_radius
        dgamma = dyaw + d arg f'(r) = dyaw - Im(g(r) dr),      g = -f''/f'
        dE     = f'(r) dr - sigma e^{i gamma} dgamma
        d(D / delta_T^2) = -2 Re(conj(E) dE) / delta_T^2
        d(clearance)     = -+ Re(conj(u) dp),   u = (p - fence_center) / |p - fence_center|

    (minus for a geofence, plus for a keep-out disc).

    Parameters
    ----------
    geom : Geometry
    p : ndarray, complex, shape S
        Physical positions [m].
    yaw : ndarray, shape S
        Physical headings [rad].
    dp : ndarray, complex, shape (K, *S)
        ``K`` position perturbations [m per unit].
    dyaw : ndarray, shape (K, *S)
        The matching heading perturbations [rad per unit].

    Returns
    -------
    dD, dC : ndarray, shape (K, *S)
        Derivatives of ``D / delta_T^2`` and of the fence clearance [m per unit].
    """
    r = geom.to_normalised(p)
    fp = geom.f_prime(r)
    gam = geom.heading_to_normalised(yaw) + np.angle(fp)
    E = error_transformed_plane(geom.f(r), gam, geom.sigma)
    dr = dp * (np.conj(geom.frame_rotation) / geom.orbit_radius)
    dgam = dyaw - np.imag(geom.g(r) * dr)
    dE = fp * dr - geom.sigma * np.exp(1j * gam) * dgam
    dD = (-2.0 / geom.delta_T**2) * np.real(np.conj(E) * dE)
    q = p - geom.fence_center
    aq = np.abs(q)
    u = q / np.where(aq > 0, aq, 1.0)
    sign = -1.0 if geom.permitted_side_physical == "inside" else 1.0
    dC = sign * np.real(np.conj(u) * dp)
    return dD, dC


def closing_speed_jacobian(p_i, p_j, yaw_i, yaw_j, v_i, v_j, dp_i, dp_j, dyaw_i, dyaw_j):
    """A pair distance ``d``, its rate ``d_dot`` and their derivatives, in closed form.

    ``d_dot = Re(conj(u) (V_i - V_j))`` with ``u = (p_i - p_j) / d`` and ``V = v e^{i yaw}``
    (the held commands); since ``du = i u Im(conj(u) dq) / d`` (``q = p_i - p_j``)::

        dd     = Re(conj(u) dq)
        dd_dot = Im(conj(u) dq) Im(conj(u) (V_i - V_j)) / d + Re(conj(u) (dV_i - dV_j))
        dV     = dv e^{i yaw} + i v e^{i yaw} dyaw

    Parameters
    ----------
    p_i, p_j : ndarray, complex, shape S
        Positions [m].
    yaw_i, yaw_j, v_i, v_j : ndarray, shape S
        Headings [rad] and held forward speeds [m/s].
    dp_i, dp_j : ndarray, complex, shape (2, *S)
        Derivatives of the positions with respect to each robot's ``(v, omega)``.
    dyaw_i, dyaw_j : ndarray, shape (2, *S)
        The same for the headings.

    Returns
    -------
    d : ndarray, shape S [m]
    d_dot : ndarray, shape S [m/s]
    dd, dd_dot : ndarray, shape (4, *S)
        Derivatives of ``d`` and ``d_dot`` with respect to ``(v_i, omega_i, v_j, omega_j)``.
    """
    q = p_i - p_j
    d = np.abs(q)
    cu = np.conj(q / np.where(d > 0, d, 1.0))
    ei, ej = np.exp(1j * yaw_i), np.exp(1j * yaw_j)
    cw = cu * (v_i * ei - v_j * ej)
    d_dot = np.real(cw)
    inv_d = 1.0 / np.where(d > 0, d, np.inf)
    dq = np.concatenate([dp_i, -dp_j])  # (4, *S)
    unit = np.array([1.0, 0.0]).reshape((2,) + (1,) * d.ndim)  # dv of (v, omega)
    dV = np.concatenate([ei * (unit + 1j * v_i * dyaw_i), -ej * (unit + 1j * v_j * dyaw_j)])
    dd = np.real(cu * dq)
    dd_dot = np.imag(cu * dq) * np.imag(cw) * inv_d + np.real(cu * dV)
    return d, d_dot, dd, dd_dot


_INF = 1e30  # DAQP's infinite bound


def _daqp(H_diag, f, A, bupper, blower, sense, rho_soft):
    """``min 0.5 z' diag(H) z + f' z  s.t. blower <= [z; A z] <= bupper`` by DAQP (the first
    ``z.size`` bounds are simple bounds; rows with ``sense`` 8 are soft).  DAQP charges a soft
    row ``a_k' z <= b_k`` violated by ``s_k`` the penalty ``s_k^2 / (2 rho_soft a_k' H^-1 a_k)``
    (the squared distance to the row's half-space in the cost's metric, over ``rho_soft``), not
    ``s_k^2 / rho_soft``: rows are weighed by their geometry, and a row acting through the turn
    rate (``H^-1`` large there at the default weights) costs less per unit violation than one
    acting through the speed (derived and checked against DAQP in
    ``tests/test_bench_qp_solvers.py``).  ``None`` if not solved."""
    import daqp

    z, _, flag, _ = daqp.solve(np.diag(H_diag), f, A, bupper, blower, sense, rho_soft=rho_soft)
    return np.asarray(z) if flag > 0 else None


_TIMES: dict[tuple, tuple] = {}


def _tick_times(filt: SafetyFilter, dt: float, n: int):
    """The time grid of a tick of ``n`` robots (shared by :class:`_Tick` and
    :func:`nominal_passes`): ``(times, T, steer, t_all, decay)`` -- the checkpoints
    (:func:`checkpoint_times`), their number, whether pairs get steering rows, the checkpoints
    with the steering look-ahead appended (if any) and the barrier condition's factor
    ``(1 - decay_per_tick) ** (tau / dt)`` at the checkpoints.  Cached per settings, tick and
    size (every tick asks; the arrays are shared: read only by their users)."""
    key = (id(filt), float(dt), int(n))
    got = _TIMES.get(key)
    if got is None or got[0] is not filt:
        if len(_TIMES) > 64:
            _TIMES.clear()
        got = _TIMES[key] = (filt, _tick_times_uncached(filt, dt, n))
    return got[1]


def _tick_times_uncached(filt: SafetyFilter, dt: float, n: int):
    times = checkpoint_times(filt, dt)
    steer = filt.pair_lookahead_s > 0 and n > 1
    look = filt.pair_lookahead_s > 0  # the look-ahead point of the steering rows
    t_all = np.append(times, filt.pair_lookahead_s) if look else times
    decay = (1.0 - filt.decay_per_tick) ** (times / dt)  # (T,)
    return times, times.size, steer, t_all, decay


def _start_margins(ctrl: Controller, profile: RobotProfile, x0, y0, v_nom, yaw0):
    """``(D0, C0)``: the margins ``D / delta_T^2`` (``-inf`` where not finite) and the body
    clearances [m] at the start of a tick (:meth:`Controller.margins`; any shape)."""
    mm0 = ctrl.margins(x0, y0, v_nom, yaw0)
    D0 = np.where(np.isfinite(mm0["D_ratio"]), mm0["D_ratio"], -np.inf)
    return D0, mm0["fence_clearance_m"] - profile.radius_m


def _setup_constants(filt: SafetyFilter, profile: RobotProfile, steer: bool) -> tuple:
    """The scalar arguments of :func:`._filter_kernels.tick_setup` after ``decay``."""
    return (
        float(filt.min_barrier_margin), float(filt.min_body_clearance_m), _NO_WORSE,
        float(filt.separation(profile)), max(float(profile.v_max), 0.0), bool(steer),
        filt.pair_lookahead_s > 0, float(filt.pair_lookahead_s + filt.pair_speed_gain_s),
    )  # fmt: skip


def nominal_passes(
    filt: SafetyFilter, ctrl: Controller, profile: RobotProfile, X, Y, YAW, V, W, dt: float
) -> np.ndarray:
    """Whether :func:`filter_commands` returns the nominal commands unchanged, for ``B``
    independent fleets at once (every robot active).

    This is exactly the test of ``_filter`` (compiled tick, :data:`COMPILED`) that returns the
    nominal without a QP: the nominal's exact prediction keeps every row, ``worst >= 0``, and
    the smallest steering value (``psi``, ``psi_C``), taken as ``_filter`` takes it, is
    ``>= 0``.  It runs the same kernels
    on the same inputs -- the start margins of :func:`_start_margins`, the time grid of
    :func:`_tick_times`, :func:`._filter_kernels.tick_setup` and
    :func:`._filter_kernels.evaluate_tick`, looped over the fleets by
    :func:`._filter_kernels.nominal_check` -- so a ``True`` here is a pass there, bit for bit.
    Where it is ``False``, :func:`filter_commands` is needed (it may still return the
    nominal, after a QP).

    Parameters
    ----------
    filt : SafetyFilter
    ctrl : Controller
    profile : RobotProfile
    X, Y, YAW : ndarray, shape (B, N)
        Predicted poses (:func:`predict_pose`) [m], [m], [rad].
    V, W : ndarray, shape (B, N)
        Nominal commands [m/s], [rad/s].
    dt : float
        Tick [s].

    Returns
    -------
    ndarray of bool, shape (B,)
    """
    from mobius_formation.sim import _filter_kernels as K

    X, Y, YAW, V, W = (np.ascontiguousarray(np.atleast_2d(np.asarray(a, float)))
                       for a in (X, Y, YAW, V, W))  # fmt: skip
    n = X.shape[1]
    if n == 0:  # no active robot: ``_filter`` returns the nominal
        return np.ones(X.shape[0], bool)
    times, T, steer, t_all, decay = _tick_times(filt, dt, n)
    D0, C0 = _start_margins(ctrl, profile, X, Y, V, YAW)
    par, crot, oc, fcen, fsign, fR = _packed(ctrl.law)
    worst, steer_min = K.nominal_check(
        X, Y, YAW, V, W, np.ascontiguousarray(D0), np.ascontiguousarray(C0),
        np.ascontiguousarray(times), np.ascontiguousarray(decay),
        *_setup_constants(filt, profile, steer), t_all, par, crot, oc, fcen, fsign, fR,
        float(profile.radius_m), float(filt.pair_speed_gain_s),
    )  # fmt: skip
    return (worst >= 0) & (steer_min >= 0)


class _Tick:
    """The rows of one tick: bounds, exact evaluation, closed-form linearisation, the QP."""

    def __init__(self, filt, ctrl, profile, x0, y0, yaw0, v_nom, w_nom, dt, active):
        self.filt, self.ctrl, self.profile, self.geom = filt, ctrl, profile, ctrl.law.geometry
        self.x0, self.y0, self.yaw0 = x0, y0, yaw0
        self.v_nom, self.w_nom, self.active = v_nom, w_nom, active
        n = x0.size
        times, self.T, steer, self.t_all, decay = _tick_times(filt, dt, n)
        self.times = times
        self._floors_and_pairs(decay, times, steer)
        # the box: speed band (a stop allowed if nominal), turn rate, wheel speed
        self.idx = idx = np.flatnonzero(active)  # robots with variables
        self.col = np.full(n, -1)
        self.col[idx] = np.arange(idx.size)
        M = idx.size
        # the paper's speed barrier |s~| < delta_S as a speed band: s = |f'(r)| v / r_d within
        # s_d -+ speed_band_fraction delta_S (the nominal command is always allowed)
        v_lo, v_hi = np.full(n, float(profile.v_min)), np.full(n, float(profile.v_max))
        if filt.speed_band_fraction is not None:
            b_lo, b_hi = speed_band(ctrl, x0, y0, filt.speed_band_fraction)
            v_lo, v_hi = np.maximum(v_lo, b_lo), np.minimum(v_hi, b_hi)
        lb_v = np.minimum(v_lo, np.maximum(v_nom, 0.0))
        ub_v = np.maximum(v_hi, v_nom)
        self.lb = np.stack([lb_v[idx], np.full(M, -profile.omega_max)], 1)  # (M, 2)
        self.ub = np.stack([ub_v[idx], np.full(M, profile.omega_max)], 1)
        self.colx = np.where(self.col >= 0, self.col, M)
        znom = np.stack([v_nom, w_nom], 1)  # inactive robots: their command, a zero range
        self.lo_all, self.hi_all = znom.copy(), znom.copy()
        self.lo_all[idx], self.hi_all[idx] = self.lb, self.ub

    def _floors_and_pairs(self, decay, times, steer):
        """The floors and per-checkpoint bounds of every robot, the pairs given a row and the
        robots and pairs given a steering row (``decay`` (T,): the barrier condition's factor
        at the checkpoints ``times``)."""
        filt, ctrl, profile, active = self.filt, self.ctrl, self.profile, self.active
        x0, y0, yaw0, v_nom = self.x0, self.y0, self.yaw0, self.v_nom
        n = x0.size
        self.D0, self.C0 = D0, C0 = _start_margins(ctrl, profile, x0, y0, v_nom, yaw0)
        self.D_floor = np.minimum(filt.min_barrier_margin, D0)
        self.C_floor = np.minimum(filt.min_body_clearance_m, C0)
        # per-checkpoint bounds (N, T): geometric approach to the floor, or "no worse" below it
        # (below a floor, "no worse" up to a rounding-level tolerance); inf: no row
        act = active[:, None]
        bD = self.D_floor[:, None] + np.maximum(D0 - self.D_floor, 0.0)[:, None] * decay
        bD -= (_NO_WORSE * (D0 < filt.min_barrier_margin))[:, None]
        self.bD = np.where(act & np.isfinite(bD), bD, np.inf)
        bC = self.C_floor[:, None] + np.maximum(C0 - self.C_floor, 0.0)[:, None] * decay
        bC -= (_NO_WORSE * (C0 < filt.min_body_clearance_m))[:, None]
        self.bC = np.where(act & np.isfinite(bC), bC, np.inf)
        self.rowD, self.rowC = np.isfinite(self.bD), np.isfinite(self.bC)
        # pairs that can violate their condition within the tick: the rest cannot (their
        # distance minus the floor exceeds what the speed limits close by any checkpoint)
        self.sep = sep = filt.separation(profile)
        p0 = x0 + 1j * y0
        iu, ju = _pairs(n)
        d0 = np.abs(p0[iu] - p0[ju])
        floor = np.minimum(sep, d0)
        speed = np.where(active, max(profile.v_max, 0.0), np.abs(v_nom))
        reach = (speed[iu] + speed[ju])[:, None] * times  # (P, T)
        either = active[iu] | active[ju]
        need = either & np.any((d0 - floor)[:, None] * (1.0 - decay) <= reach + 1e-12, axis=1)
        self.pi, self.pj = iu[need], ju[need]
        self.d0_pairs = d0[need]
        self.p_floor_pairs = floor[need]
        self.bP = (
            floor[need, None]
            + (d0 - floor)[need, None] * decay
            - (_NO_WORSE * (d0 < sep))[need, None]
        )
        pf = np.full((n, n), np.inf)
        pf[self.pi, self.pj] = pf[self.pj, self.pi] = self.p_floor_pairs
        self.P_floor = pf.min(axis=1)
        # pairs given a steering row psi = d - floor + k d_dot >= 0 at the look-ahead (soft):
        # those that can reach psi < 0 at their nominal speeds (a heuristic screen: these rows
        # steer, the exact rows above guarantee)
        if steer:
            k, tl = filt.pair_speed_gain_s, filt.pair_lookahead_s
            sp = np.abs(v_nom) + 0.05
            near = either & (d0 - floor <= (sp[iu] + sp[ju]) * (tl + k) + 0.02)
            self.si, self.sj, self.s_floor = iu[near], ju[near], floor[near]
        else:
            self.si = self.sj = np.zeros(0, int)
            self.s_floor = np.zeros(0)
        # robots given a fence steering row psi_C = C - floor + k C_dot >= 0 at the look-ahead
        # (soft, the same relative-degree-2 form): those whose clearance is within reach of
        # the floor at their nominal speed
        self.steer_fence = filt.pair_lookahead_s > 0
        if self.steer_fence:
            k, tl = filt.pair_speed_gain_s, filt.pair_lookahead_s
            reach_c = (np.abs(v_nom) + 0.05) * (tl + k) + 0.02
            self.fi = np.flatnonzero(active & (C0 - self.C_floor <= reach_c))
        else:
            self.fi = np.zeros(0, int)

    # ---------------------------------------------------------------- exact prediction
    def evaluate(self, v, w):
        """Exact prediction under commands ``v, w`` (N,): the values and the row slacks."""
        T = self.T
        x, y, th = arc_step(
            self.x0[:, None], self.y0[:, None], self.yaw0[:, None], v[:, None], w[:, None],
            self.t_all,
        )  # fmt: skip
        mm = self.ctrl.margins(x[:, :T], y[:, :T], np.broadcast_to(v[:, None], (v.size, T)),
                               th[:, :T])  # fmt: skip
        D = np.where(np.isfinite(mm["D_ratio"]), mm["D_ratio"], -np.inf)
        C = mm["fence_clearance_m"] - self.profile.radius_m
        p = x + 1j * y
        dP = np.abs(p[self.pi, :T] - p[self.pj, :T])
        ev = {"v": v, "w": w, "p": p, "th": th, "D": D, "C": C}
        ev["sD"] = np.where(self.rowD, D - self.bD, np.inf)
        ev["sC"] = np.where(self.rowC, C - self.bC, np.inf)
        ev["sP"] = dP - self.bP
        ev["worst"] = float(min(ev["sD"].min(initial=np.inf), ev["sC"].min(initial=np.inf),
                                ev["sP"].min(initial=np.inf)))  # fmt: skip
        if self.si.size:
            i, j = self.si, self.sj
            q = p[i, T] - p[j, T]
            d = np.abs(q)
            W = v[i] * np.exp(1j * th[i, T]) - v[j] * np.exp(1j * th[j, T])
            d_dot = np.real(np.conj(q) * W) / np.where(d > 0, d, np.inf)
            ev["psi"] = d - self.s_floor + self.filt.pair_speed_gain_s * d_dot
        else:
            ev["psi"] = np.zeros(0)
        ev["psiC"] = self._fence_psi(p, th, v)[0] if self.fi.size else np.zeros(0)
        return ev

    def _fence_psi(self, p, th, v, dp=None, dyaw=None):
        """Fence steering values ``psi_C = C - C_floor + k C_dot`` at the look-ahead of the
        robots ``fi`` (and, given the arc derivatives ``dp`` (2, F), ``dyaw`` (2, F), their
        gradients (2, F) in ``(v, omega)``).  ``C = +-(R - |p - c|) - radius`` (geofence /
        keep-out), so ``C_dot = -+ d/dt |p - c|``: :func:`closing_speed_jacobian` with the
        fence centre as a static partner."""
        i, T, geom = self.fi, self.T, self.geom
        F = i.size
        zero = np.zeros(F)
        dz = np.zeros((2, F))
        d, d_dot, dd, dd_dot = closing_speed_jacobian(
            p[i, T], np.full(F, complex(geom.fence_center)), th[i, T], zero, v[i], zero,
            dz if dp is None else dp, dz, dz if dyaw is None else dyaw, dz,
        )  # fmt: skip
        sign = -1.0 if geom.permitted_side_physical == "inside" else 1.0
        C = sign * (d - geom.fence_radius) - self.profile.radius_m
        k = self.filt.pair_speed_gain_s
        psi = C - self.C_floor[i] + sign * k * d_dot
        return psi, sign * (dd[:2] + k * dd_dot[:2])

    def worst_values(self, ev):
        """Worst ``D / delta_T^2``, body clearance and distance to another robot over the
        checkpoints, per robot (N,) each."""
        return ev["D"].min(axis=1), ev["C"].min(axis=1), self.pair_min(ev["p"])

    def pair_min(self, p):
        """Worst distance [m] to any other robot over the checkpoints, per robot (N,)."""
        n = p.shape[0]
        if n < 2:
            return np.full(n, np.inf)
        p = p[:, : self.T]
        d = np.abs(p[:, None, :] - p[None, :, :]).min(axis=2)
        d[np.arange(n), np.arange(n)] = np.inf
        return d.min(axis=1)

    # ---------------------------------------------------------------- the QP
    def _rows_single(self, val, b, dv, dw, z0, stop, rows, cols=None):
        """Rows of one robot's values (D or C) (M, T), pruned, appended to ``rows`` (``cols``:
        the robots' columns if the rows are of a subset of the ``M`` active robots)."""
        cols = np.arange(self.idx.size) if cols is None else cols
        lb, ub = self.lb[cols], self.ub[cols]
        ok = np.isfinite(val) & np.isfinite(b) & np.isfinite(dv) & np.isfinite(dw)
        nrm = np.hypot(dv, dw)
        ok &= nrm > 1e-12
        # prune rows that no command in the box can make active (exact for the linear row)
        drop = np.maximum(-dv * (lb[:, :1] - z0[:, :1]), -dv * (ub[:, :1] - z0[:, :1]))
        drop += np.maximum(-dw * (lb[:, 1:] - z0[:, 1:]), -dw * (ub[:, 1:] - z0[:, 1:]))
        with np.errstate(invalid="ignore"):
            ok &= ~(val - b > drop + 1e-12)
        k, t = np.nonzero(ok)
        if k.size:
            s = nrm[k, t]
            G = np.zeros((k.size, 2 * self.idx.size))
            r = np.arange(k.size)
            G[r, 2 * cols[k]] = -dv[k, t] / s
            G[r, 2 * cols[k] + 1] = -dw[k, t] / s
            # tightened, but by at most half the room a stop leaves (value ``stop``)
            tight = np.minimum(_TIGHTEN_ABS, 0.5 * np.maximum(stop[k, t] - b[k, t], 0.0))
            rhs = val[k, t] - b[k, t] - tight - dv[k, t] * z0[k, 0] - dw[k, t] * z0[k, 1]
            rhs = rhs / s
            rows.append((G, rhs, self.idx[cols[k]], np.full(k.size, -1)))

    def _rows_pair(self, val, b, g, i, j, z, stop, rows):
        """Rows ``val + g . dz >= b`` of pairs ``(i, j)`` (shape (Q,)); ``g`` (4, Q) with respect
        to ``(v_i, omega_i, v_j, omega_j)``, linearised at the commands ``z`` (N, 2); inactive
        robots' columns dropped; rows that no command in the box can make active pruned."""
        ai, aj = self.active[i], self.active[j]
        g = g * np.stack([ai, ai, aj, aj])
        nrm = np.sqrt((g * g).sum(axis=0))
        zi, zj = z[i].T, z[j].T  # (2, Q)
        lo, hi = self.lo_all, self.hi_all
        gi, gj = g[:2], g[2:]
        drop = np.maximum(-gi * (lo[i].T - zi), -gi * (hi[i].T - zi)).sum(axis=0)
        drop += np.maximum(-gj * (lo[j].T - zj), -gj * (hi[j].T - zj)).sum(axis=0)
        ok = (nrm > 1e-12) & np.isfinite(val) & ~(val - b > drop + 1e-12)
        q = np.flatnonzero(ok)
        if not q.size:
            return
        s = nrm[q]
        gq = g[:, q] / s
        M = self.idx.size
        G = np.zeros((q.size, 2 * M + 2))  # two spare columns for inactive robots
        r = np.arange(q.size)
        ci, cj = self.colx[i[q]], self.colx[j[q]]
        G[r, 2 * ci], G[r, 2 * ci + 1] = -gq[0], -gq[1]
        G[r, 2 * cj], G[r, 2 * cj + 1] = -gq[2], -gq[3]
        tight = np.minimum(_TIGHTEN_ABS, 0.5 * np.maximum(stop[q] - b[q], 0.0))
        lin = (val[q] - b[q] - tight) / s
        lin -= (gq[:2] * zi[:, q]).sum(axis=0) + (gq[2:] * zj[:, q]).sum(axis=0)
        rows.append((G[:, : 2 * M], lin, np.where(ai[q], i[q], -1), np.where(aj[q], j[q], -1)))

    def build(self, ev):
        """Rows ``G z <= h`` linearised at the evaluated commands (closed-form Jacobians),
        normalised to unit gradient: the exact rows' and the steering rows', each as
        ``(G (R, 2M), h (R,), owner (R, 2))``."""
        v, w, p, th = ev["v"], ev["w"], ev["p"], ev["th"]
        T, idx = self.T, self.idx
        t = self.t_all
        dp_dv, dp_dw = arc_jacobian(self.yaw0[:, None], v[:, None], w[:, None], t)  # (N, T')
        dyaw = np.stack([np.zeros_like(t), t])[:, None, :]  # (2, 1, T')
        zall = np.stack([v, w], axis=1)
        z0 = zall[idx]
        rows: list = []
        dD, dC = margin_jacobian(
            self.geom, p[idx, :T], th[idx, :T],
            np.stack([dp_dv[idx, :T], dp_dw[idx, :T]]), dyaw[:, :, :T],
        )  # fmt: skip
        self._rows_single(
            np.hstack([ev["D"][idx], ev["C"][idx]]), np.hstack([self.bD[idx], self.bC[idx]]),
            np.hstack([dD[0], dC[0]]), np.hstack([dD[1], dC[1]]), z0,
            np.hstack([np.repeat(self.D0[idx, None], T, 1), np.repeat(self.C0[idx, None], T, 1)]),
            rows,
        )  # fmt: skip
        if self.pi.size:
            pi, pj = self.pi, self.pj
            q = p[pi, :T] - p[pj, :T]
            d = np.abs(q)
            cu = np.conj(q / np.where(d > 0, d, 1.0))
            g = np.stack([np.real(cu * dp_dv[pi, :T]), np.real(cu * dp_dw[pi, :T]),
                          -np.real(cu * dp_dv[pj, :T]), -np.real(cu * dp_dw[pj, :T])])  # fmt: skip
            P = pi.size
            ii, jj = np.repeat(pi, T), np.repeat(pj, T)
            self._rows_pair(d.reshape(-1), self.bP.reshape(-1), g.reshape(4, P * T), ii, jj,
                            zall, np.repeat(self.d0_pairs, T), rows)  # fmt: skip
        n_hard = len(rows)
        if self.si.size:
            i, j, k = self.si, self.sj, self.filt.pair_speed_gain_s
            S = i.size
            dyaw_l = np.broadcast_to(dyaw[:, :, -1], (2, S))
            d, d_dot, dd, dd_dot = closing_speed_jacobian(
                p[i, T], p[j, T], th[i, T], th[j, T], v[i], v[j],
                np.stack([dp_dv[i, T], dp_dw[i, T]]), np.stack([dp_dv[j, T], dp_dw[j, T]]),
                dyaw_l, dyaw_l,
            )  # fmt: skip
            near = ev["psi"] < _STEER_ACTIVE
            self._rows_pair(np.where(near, ev["psi"], np.inf), np.zeros(S), dd + k * dd_dot, i, j,
                            zall, np.zeros(S), rows)  # fmt: skip
        if self.fi.size:
            fi = self.fi
            F = fi.size
            dyaw_f = np.broadcast_to(dyaw[:, :, -1], (2, F))
            psi, g = self._fence_psi(p, th, v, np.stack([dp_dv[fi, T], dp_dw[fi, T]]), dyaw_f)
            near = psi < _STEER_ACTIVE
            cols = self.col[fi]
            self._rows_single(
                np.where(near, psi, np.inf)[:, None], np.zeros((F, 1)), g[0][:, None],
                g[1][:, None], np.stack([v[fi], w[fi]], 1), np.zeros((F, 1)), rows, cols,
            )  # fmt: skip
        return _stack(rows[:n_hard], 2 * idx.size), _stack(rows[n_hard:], 2 * idx.size)

    def solve(self, ev):
        """One QP linearised at the evaluated commands, solved per independent group
        (:func:`_solve_groups`): new ``(v, w)`` (N,) and the robots whose exact rows needed a
        slack (bool (N,))."""
        f, prof = self.filt, self.profile
        (G, h, owner), (Gs, hs, _) = self.build(ev)
        v, w = ev["v"], ev["w"]
        idx = self.idx
        M = idx.size
        lb, ub = self.lb, self.ub
        wts = np.tile([f.weight_v, f.weight_omega], M)
        znom = np.stack([self.v_nom[idx], np.clip(self.w_nom[idx], lb[:, 1], ub[:, 1])], 1)
        znom = znom.reshape(-1)
        half = 0.5 * prof.wheel_base_m
        Gw = np.zeros((2 * M, 2 * M))  # wheel speeds: v +- omega b / 2 <= wheel_speed_max
        e = 2 * np.arange(M)
        Gw[e, e] = Gw[e + 1, e] = 1.0
        Gw[e, e + 1], Gw[e + 1, e + 1] = half, -half
        hw = np.full(2 * M, float(prof.wheel_speed_max))
        lbz, ubz = lb.reshape(-1), ub.reshape(-1)
        R, S = G.shape[0], Gs.shape[0]
        A = np.vstack([G, Gs, Gw])
        bu = np.concatenate([ubz, h, hs, hw])
        bl = np.concatenate([lbz, np.full(R + S + 2 * M, -_INF)])
        soft = np.zeros(bu.size, dtype=np.intc)
        soft[2 * M + R : 2 * M + R + S] = 8  # DAQP soft rows (their penalty: see _daqp)
        sol, slack = _solve_groups(
            f, 2.0 * wts, -2.0 * wts * znom, znom, A, bu, bl, soft, owner, R, S, v.size
        )
        z = sol.reshape(M, 2)
        vn, wn = v.copy(), w.copy()
        vz = np.clip(z[:, 0], lb[:, 0], ub[:, 0])
        wl = _omega_limit(prof, vz)
        wz = np.clip(z[:, 1], -wl, wl)
        # robots the QP left at their nominal command keep it bit for bit
        keep = (np.abs(vz - self.v_nom[idx]) <= 1e-10) & (np.abs(wz - self.w_nom[idx]) <= 1e-10)
        vn[idx] = np.where(keep, self.v_nom[idx], vz)
        wn[idx] = np.where(keep, self.w_nom[idx], wz)
        return vn, wn, slack


#: the QP is solved per independent group of robots (:func:`._filter_kernels.qp_groups`; the
#: same optimum as the whole QP, to the solver's tolerance) when it has at least
#: ``SPLIT_MIN_ROBOTS`` active robots (below, the groups' bookkeeping costs more than it saves);
#: ``SPLIT = False``: always one QP over every active robot
SPLIT = True
SPLIT_MIN_ROBOTS = 16


def _solve_groups(filt, Hd, q, znom, A, bu, bl, soft, owner, R, S, n, sparse=None):
    """``min 0.5 z' diag(Hd) z + q' z`` over the rows ``A`` (DAQP's layout: ``bu``, ``bl`` and
    ``soft`` with the ``2M`` simple bounds first; ``R`` exact rows, then ``S`` steering rows
    (soft), then the wheel rows), solved per independent group
    (:func:`._filter_kernels.qp_groups`: the connected components of "robots sharing a row";
    the cost is diagonal, so the QP separates over them; one group if not :data:`SPLIT` or
    below ``SPLIT_MIN_ROBOTS``).

    A group whose QP is infeasible is solved again with its exact rows soft (penalty
    ``slack_weight``, its steering rows dropped); the robots of its rows that needed a slack
    (beyond the tightening) are flagged.  A group whose nominal ``znom`` meets all its rows
    keeps it (the cost's minimum, so the QP's optimum) without a solve.

    ``sparse``: the rows' ``(cols, vals)`` of :func:`._filter_kernels.build_rows` (the same
    groups and blocks, without a dense matrix: ``A`` may then have no rows).

    Returns ``(z (2M,), slack (n,) bool)``: the solution and the robots that needed a
    slack."""
    from mobius_formation.sim import _filter_kernels as K

    M2 = Hd.size
    M = M2 // 2
    nrow = A.shape[0]
    A = np.ascontiguousarray(A)
    split = SPLIT and M >= max(SPLIT_MIN_ROBOTS, 2)
    if sparse is None:
        sparse = (np.zeros((0, 4), np.int64), np.zeros((0, 4)))
    else:
        nrow = sparse[0].shape[0]
    if split and sparse[0].shape[0]:
        K_, lab, rlab = K.qp_groups_sparse(sparse[0], sparse[1], M)
    elif split:
        K_, lab, rlab = K.qp_groups(A)
    else:
        K_, lab, rlab = 1, np.zeros(M, np.int64), np.zeros(nrow, np.int64)
    sol = np.empty(M2)
    slack = np.zeros(n, bool)
    cols, ccut, rows, rcut, Ab, aoff, bub, blb, sb, boff, nominal_ok = K.group_blocks(
        A, bu, bl, soft, K_, lab, rlab, znom, *sparse
    )
    for g in range(K_):
        c = cols[ccut[g] : ccut[g + 1]]
        if nominal_ok[g]:  # the nominal meets every row: it is the optimum
            sol[c] = znom[c]
            continue
        r = rows[rcut[g] : rcut[g + 1]]
        Ag = Ab[aoff[g] : aoff[g + 1]].reshape(r.size, c.size)
        bug, blg, sg = (x[boff[g] : boff[g + 1]] for x in (bub, blb, sb))
        z = _daqp(Hd[c], q[c], Ag, bug, blg, sg, 1.0 / filt.pair_steer_weight)
        if z is None:  # infeasible: the exact rows soft too, penalised by slack_weight
            # (the steering rows are dropped: the penalty is the same for every soft row)
            ex, st = r < R, (r >= R) & (r < R + S)
            nb = c.size
            bug, sg = bug.copy(), sg.copy()
            sg[nb:][ex] = 8
            sg[nb:][st] = 0
            bug[nb:][st] = _INF
            z = _daqp(Hd[c], q[c], Ag, bug, blg, sg, 1.0 / filt.slack_weight)
            if z is None:  # pragma: no cover - a box-feasible soft QP always has a solution
                z = np.clip(znom[c], blg[:nb], bug[:nb])
            viol = (Ag[ex] @ z - bug[nb:][ex]) > _TIGHTEN  # beyond the tightening: a slack
            used = owner[r[ex][viol]].ravel()
            slack[used[used >= 0]] = True
        sol[c] = z
    return sol, slack


def _stack(rows, ncol):
    """``(G, h, owner)`` of a list of row blocks (tightened by ``_TIGHTEN``)."""
    if not rows:
        return np.zeros((0, ncol)), np.zeros(0), np.zeros((0, 2), int)
    G = np.vstack([r[0] for r in rows])
    h = np.concatenate([r[1] for r in rows]) - _TIGHTEN
    own = np.stack([np.concatenate([r[2] for r in rows]), np.concatenate([r[3] for r in rows])], 1)
    return G, h, own


_PAR: dict[int, tuple] = {}


def _packed(law):
    """``pack_params(law)`` and the frame constants of the compiled tick, cached per law."""
    got = _PAR.get(id(law))
    if got is None or got[0] is not law:
        from mobius_formation.model.compiled.params import pack_params

        geom = law.geometry
        sign = -1.0 if geom.permitted_side_physical == "inside" else 1.0
        consts = (
            pack_params(law, "original"),
            complex(np.conj(geom.frame_rotation) / geom.orbit_radius),
            complex(geom.orbit_center),
            complex(geom.fence_center),
            sign,
            float(geom.fence_radius),
        )
        if len(_PAR) > 64:
            _PAR.clear()
        got = _PAR[id(law)] = (law, consts)
    return got[1]


class _CompiledTick(_Tick):
    """The tick of :class:`_Tick` with its hot path compiled (:mod:`._filter_kernels`): the
    exact prediction, the rows and the QP's matrix built by numba kernels, the bounds and the
    screening inherited.  Same rows in the same order, same values to rounding."""

    def __init__(self, filt, ctrl, profile, x0, y0, yaw0, v_nom, w_nom, dt, active):
        x0, y0, yaw0, v_nom, w_nom = (np.ascontiguousarray(a) for a in (x0, y0, yaw0, v_nom,
                                                                      w_nom))  # fmt: skip
        active = np.ascontiguousarray(active, np.bool_)
        self.par, self.crot, self.oc, self.fcen, self.fsign, self.fR = _packed(ctrl.law)
        super().__init__(filt, ctrl, profile, x0, y0, yaw0, v_nom, w_nom, dt, active)
        M = self.idx.size
        wts = np.tile([filt.weight_v, filt.weight_omega], M)
        znom = np.stack([v_nom[self.idx], np.clip(w_nom[self.idx], self.lb[:, 1],
                                                  self.ub[:, 1])], 1).reshape(-1)  # fmt: skip
        self.Hd = 2.0 * wts
        self.qv = -2.0 * wts * znom
        self.znom = znom
        self.bP = np.ascontiguousarray(self.bP.reshape(-1, self.T))

    def _floors_and_pairs(self, decay, times, steer):
        """:meth:`_Tick._floors_and_pairs` by :func:`._filter_kernels.tick_setup`."""
        from mobius_formation.sim import _filter_kernels as K

        f, prof = self.filt, self.profile
        self.sep = f.separation(prof)
        # the start's margins by the reference's formula (the bounds to the last bit)
        self.D0, self.C0 = _start_margins(self.ctrl, prof, self.x0, self.y0, self.v_nom,
                                          self.yaw0)  # fmt: skip
        (self.D_floor, self.C_floor, self.bD, self.bC, self.pi, self.pj,
         self.d0_pairs, self.p_floor_pairs, self.bP, self.P_floor, self.si, self.sj,
         self.s_floor, self.fi) = K.tick_setup(
            self.x0, self.y0, self.D0, self.C0, self.v_nom, self.active,
            np.ascontiguousarray(times), np.ascontiguousarray(decay),
            *_setup_constants(f, prof, steer),
        )  # fmt: skip
        self.rowD, self.rowC = np.isfinite(self.bD), np.isfinite(self.bC)
        self.steer_fence = f.pair_lookahead_s > 0

    def evaluate(self, v, w):
        """Exact prediction under ``v, w`` (N,) (:func:`._filter_kernels.evaluate_tick`)."""
        from mobius_formation.sim import _filter_kernels as K

        v = np.ascontiguousarray(v, float)
        w = np.ascontiguousarray(w, float)
        X, Y, TH, D, C, sD, sC, sP, psi, psiC, worst = K.evaluate_tick(
            self.x0, self.y0, self.yaw0, v, w, self.t_all, self.T, self.par, self.crot,
            self.oc, self.fcen, self.fsign, self.fR, float(self.profile.radius_m), self.bD,
            self.bC, self.pi, self.pj, self.bP, self.si, self.sj, self.s_floor,
            float(self.filt.pair_speed_gain_s), self.fi, self.C_floor,
        )  # fmt: skip
        return {"v": v, "w": w, "X": X, "Y": Y, "th": TH, "D": D, "C": C, "sD": sD, "sC": sC,
                "sP": sP, "worst": float(worst), "psi": psi, "psiC": psiC}  # fmt: skip

    def worst_values(self, ev):
        from mobius_formation.sim import _filter_kernels as K

        return K.worst_values(ev["D"], ev["C"], ev["X"], ev["Y"], self.T)

    def rows(self, ev):
        """The QP's rows at ``ev`` (:func:`._filter_kernels.build_rows`): ``(A, bu, bl, sense,
        owner, R, S)``."""
        return self._rows(ev)[:7]

    def _rows(self, ev, dense=True):
        """:func:`._filter_kernels.build_rows` at ``ev`` (and the rows in sparse form; the
        dense matrix without rows unless ``dense``)."""
        from mobius_formation.sim import _filter_kernels as K

        prof = self.profile
        return K.build_rows(
            ev["X"], ev["Y"], ev["th"], ev["D"], ev["C"], ev["psi"], ev["v"], ev["w"],
            self.yaw0, self.t_all, self.T, self.par, self.crot, self.oc, self.fcen, self.fsign,
            self.fR, float(prof.radius_m), self.idx, self.colx, self.lb, self.ub, self.lo_all,
            self.hi_all, self.active, self.bD, self.bC, self.D0, self.C0, self.pi, self.pj,
            self.bP, self.d0_pairs, self.si, self.sj, float(self.filt.pair_speed_gain_s),
            self.fi, self.C_floor, 0.5 * float(prof.wheel_base_m), float(prof.wheel_speed_max),
            dense,
        )  # fmt: skip

    def build(self, ev):
        """The rows as :meth:`_Tick.build` returns them (for the tie test)."""
        A, bu, _, _, owner, R, S = self.rows(ev)
        M2 = 2 * self.idx.size
        return (A[:R], bu[M2 : M2 + R], owner), (A[R : R + S], bu[M2 + R : M2 + R + S], None)

    def solve(self, ev):
        """:meth:`_Tick.solve` on the compiled rows."""
        from mobius_formation.sim import _filter_kernels as K

        f, prof = self.filt, self.profile
        A, bu, bl, soft, owner, R, S, cols, vals = self._rows(ev, dense=False)
        v, w = ev["v"], ev["w"]
        sol, slack = _solve_groups(f, self.Hd, self.qv, self.znom, A, bu, bl, soft, owner, R, S,
                                   v.size, (cols, vals))  # fmt: skip
        vn, wn = K.finish_solution(
            sol, v, w, self.v_nom, self.w_nom, self.idx, self.lb, self.ub,
            float(prof.omega_max), float(prof.wheel_speed_max), 0.5 * float(prof.wheel_base_m),
        )  # fmt: skip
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
    return _filter(_CompiledTick if COMPILED else _Tick, filt, ctrl, profile, x0, y0, yaw0,
                   v_nom, w_nom, dt, active)  # fmt: skip


#: :func:`filter_commands` runs the compiled tick (:mod:`._filter_kernels`); ``False``: the
#: readable numpy reference ``_Tick`` (same rows, same commands to rounding)
COMPILED = True


def _filter(tick_cls, filt, ctrl, profile, x0, y0, yaw0, v_nom, w_nom, dt, active=None):
    """:func:`filter_commands` with the tick class ``tick_cls`` (``_Tick``, the numpy
    reference, or ``_CompiledTick``)."""
    x0, y0, yaw0, v_nom, w_nom = (
        np.atleast_1d(np.asarray(a, float)) for a in (x0, y0, yaw0, v_nom, w_nom)
    )
    n = x0.size
    active = np.ones(n, bool) if active is None else np.asarray(active, bool)
    tk = tick_cls(filt, ctrl, profile, x0, y0, yaw0, v_nom, w_nom, dt, active)
    ev = tk.evaluate(v_nom, w_nom)
    Dn_min, Cn_min, Pn = tk.worst_values(ev)
    false = np.zeros(n, bool)
    steer_ok = min(ev["psi"].min(initial=np.inf), ev["psiC"].min(initial=np.inf)) >= 0
    if (ev["worst"] >= 0 and steer_ok) or not active.any():
        return FilterResult(
            v_nom.copy(), w_nom.copy(), false, false.copy(), Dn_min, Dn_min.copy(), Cn_min,
            Cn_min.copy(), tk.D_floor, tk.C_floor, Pn, Pn.copy(), tk.P_floor, false.copy(), 0,
        )  # fmt: skip
    # sequential QP: linearise at the nominal, then at each solution, until the exact check
    # passes (the steering rows are soft: they are not part of the check)
    it = 0
    infeasible = false.copy()
    while it < filt.sqp_iterations:
        it += 1
        v, w, infeasible = tk.solve(ev)
        ev = tk.evaluate(v, w)
        if ev["worst"] >= -_TOL:
            break
    # fallback: stop the robots of violated rows (and both robots of a violated pair row), then
    # those whose rows the stops violate in turn (partners that had planned around a stopped
    # robot's arc), and so on; keep the best of these states if it beats the QP's solution.
    # (Judging each step alone kept the violating QP solution, unflagged, whenever the first
    # stops made a neighbour's pair row worse: seen at N = 50.)
    fallback = np.zeros(n, bool)
    if ev["worst"] < -_TOL:
        cur = best = ev
        v_qp, w_qp = ev["v"].copy(), ev["w"].copy()
        # stage 1: v = 0 with the nominal turn rate (a turn in place keeps the pair distances
        # and the clearance; it only moves the heading-dependent margin D); stage 2: the stop
        stage = np.zeros(n, np.int64)
        for _ in range(2 * n):
            bad = _violated(tk, cur) & active & (stage < 2)
            if not bad.any():
                break
            stage[bad] += 1
            stage[bad & (w_nom == 0)] = 2
            vf = np.where(stage > 0, 0.0, v_qp)
            wf = np.where(stage == 1, w_nom, np.where(stage == 2, 0.0, w_qp))
            cur = tk.evaluate(vf, wf)
            if cur["worst"] > best["worst"]:
                best = cur
                fallback = stage > 0
            if cur["worst"] >= -_TOL:
                break
        ev = best
    v, w = ev["v"], ev["w"]
    changed = (v != v_nom) | (w != w_nom)
    Df, Cf, Pf = tk.worst_values(ev)
    # infeasible: the command sent fails the exact check (no certified command was found). A QP
    # that needed a slack whose solution or stop fallback passes the check is not: what is sent
    # is certified (seen: a robot pinned at the fence and a pair floor, where the QP linearised
    # at the nominal is infeasible and the exact stop is admissible)
    if ev["worst"] < -_TOL:
        bad = _violated(tk, ev) & active
        infeasible = bad if bad.any() else infeasible & active
    else:
        infeasible = false.copy()
    return FilterResult(
        v, w, changed, infeasible, Dn_min, Df, Cn_min, Cf, tk.D_floor, tk.C_floor, Pn,
        Pf, tk.P_floor, fallback, it,
    )  # fmt: skip


def _violated(tk, ev):
    """Robots (bool (N,)) of the exact rows that ``ev`` violates (both robots of a pair)."""
    bad = (ev["sD"] < -_TOL).any(axis=1) | (ev["sC"] < -_TOL).any(axis=1)
    bp = (ev["sP"] < -_TOL).any(axis=1)
    bad[tk.pi[bp]] = True
    bad[tk.pj[bp]] = True
    return bad
