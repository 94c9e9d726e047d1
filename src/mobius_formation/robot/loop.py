"""The sampled-data control loop, identical in simulation and on robots.

Every tick (default 50 Hz) :meth:`ControlLoop.step` takes the latest pose ``(x, y, yaw)`` of
each robot and its receive time, runs the paper's controller (``u_k_original_plane``,
``omega_k_original_plane`` via :class:`mobius_formation.model.control.Controller`), integrates the
commanded acceleration into the model's speed state ``v_k <- v_k + u_k dt`` and returns the
saturated ``(v_k, omega_k)`` to publish as ``geometry_msgs/Twist`` (``linear.x``,
``angular.z``).  Only the transport differs between simulation and robots.

Safety (every rule logs an event naming the robot and the rule):

* a robot whose latest pose is older than ``pose_timeout_s`` (default 0.2 s) is commanded to
  stop; its speed state is frozen and it resumes when fresh poses return;
* a robot whose latest pose is not finite (NaN or inf: what motion-capture systems send for a
  lost body) is a lost measurement: it gets a zero twist at that very tick (event
  ``pose_invalid``), the others keep running on its last valid pose, and it resumes at the
  first valid pose (event ``pose_resumed``);
* with a :class:`~.safety_filter.SafetyFilter`, all robots' commands are checked together
  against the predicted barrier margin, body clearance and robot-robot distances over the next
  tick and replaced, if needed, by the nearest admissible ones (one QP over all robots; event
  ``safety_filter``, ``safety_filter_infeasible`` when a slack was needed); stopped robots are
  obstacles for the others;
* a barrier margin ``D_k / delta_T^2`` below ``min_barrier_margin``, a speed-barrier ratio
  ``|s~_k| / delta_S`` at or above ``max_speed_error_ratio``, or a geofence clearance below
  ``min_fence_clearance_m`` stops *all* robots, latched until the loop is restarted (the
  continuous-time guarantee is gone: sampling and saturation can cross the barrier);
* two measured robot centres closer than ``min_separation_m`` stop *all* robots, latched
  (event ``stop_all`` naming the pair and the distance);
* with a :class:`MembershipRule`, a robot without a valid pose for ``leave_after_s`` leaves
  the graph (event ``robot_left``): the others re-form the target (the graph family rebuilt
  over them and relabelled, :mod:`mobius_formation.model.topology` and
  :mod:`mobius_formation.sim.topology`), it gets zeros and stays an obstacle for the safety
  filter at its last pose; with ``rejoin`` it comes back when its poses do and the new
  segment passes the feasibility check (``robot_rejoined``, else ``rejoin_refused``).  A
  removal that disconnects the graph follows ``on_disconnect`` of the scenario's
  ``[topology]`` (``refuse``: stop all; ``components``: each component forms on its own);
* a non-finite control stops all robots; no NaN or inf is ever returned;
* :meth:`ControlLoop.check_start` refuses infeasible initial states (outside ``W_delta``,
  Remark after Theorem 4), naming the robot and the rule;
* :meth:`ControlLoop.zero_commands` is what a transport sends on SIGINT/SIGTERM.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from mobius_formation.analysis.feasibility import check_feasibility
from mobius_formation.analysis.separation import min_pair_distance
from mobius_formation.config.robots import RobotProfile, saturate
from mobius_formation.model.control import Controller
from mobius_formation.model.problem import InitialState, Problem, segment_gains
from mobius_formation.model.topology import (
    ScheduleError,
    SegmentTopology,
    TopologyEvent,
    TopologySchedule,
)
from mobius_formation.sim.safety_filter import (
    SafetyFilter,
    clamp_speed_state,
    filter_commands,
    predict_pose,
)
from mobius_formation.sim.standstill import Standstill

__all__ = [
    "SafetyConfig",
    "MembershipRule",
    "MEMBERSHIP_EVENTS",
    "TIME_EPS_S",
    "ControlLoop",
    "TickOutput",
    "InfeasibleStartError",
    "LoopEvent",
    "wrap_angle",
    "stop_reasons",
]

log = logging.getLogger("mobius_formation.robot")


class InfeasibleStartError(RuntimeError):
    """The measured initial state is outside the controller's feasible set.

    ``reasons`` lists ``(robot, rule)`` pairs, every one found.
    """

    def __init__(self, reasons: list[tuple[str, str]]):
        self.reasons = reasons
        lines = "\n  ".join(f"robot {r}: {m}" for r, m in reasons)
        super().__init__(f"refusing to start: infeasible initial state\n  {lines}")


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds of the safety layer.

    Attributes
    ----------
    pose_timeout_s : float
        A pose older than this [s] stops that robot (default 0.2 s).
    min_barrier_margin : float
        Stop all when some ``D_k / delta_T^2`` falls below this (default ``1e-3``).  The
        continuous-time controller keeps it positive but may bring it to ``1e-7`` and less;
        a sampled loop cannot follow it there (see ``mobius-formation preflight``).
    max_speed_error_ratio : float
        Stop all when some ``|s~_k| / delta_S`` reaches this (default 1: the speed barrier).
    min_fence_clearance_m : float
        Stop all when some robot *centre* is closer than this [m] to the geofence (default
        0.0: on or beyond it).  Add the robot's radius for its body.
    min_separation_m : float
        Stop all when two measured robot centres are closer than this [m] (default 0: off;
        ``robots`` uses twice the profile's body radius, where the bodies touch).
    """

    pose_timeout_s: float = 0.2
    min_barrier_margin: float = 1e-3
    max_speed_error_ratio: float = 1.0
    min_fence_clearance_m: float = 0.0
    min_separation_m: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            val = getattr(self, f.name)
            if not (isinstance(val, int | float) and math.isfinite(val)):
                raise ValueError(f"safety.{f.name}: must be a finite number, got {val!r}")
        if self.pose_timeout_s <= 0:
            raise ValueError(f"safety.pose_timeout_s: must be > 0 s, got {self.pose_timeout_s}")
        if self.min_separation_m < 0:
            raise ValueError(
                f"safety.min_separation_m: must be >= 0 m (0: off), got {self.min_separation_m}"
            )


#: Kinds of the events of :class:`MembershipRule` (robots leaving and rejoining the graph).
MEMBERSHIP_EVENTS = ("robot_left", "robot_rejoined", "rejoin_refused")

#: Slack [s] of the comparisons of times with thresholds (the watchdog's and the leave rule's
#: pose ages, the fleet's kill and blackout windows), so that a time equal to the threshold up
#: to rounding (a lock-stepped fleet's clock is a sum of physics steps) decides at the same
#: tick as the pre-flight's exact tick times.
TIME_EPS_S = 1e-6


@dataclass(frozen=True)
class MembershipRule:
    """Robots leaving and rejoining the graph on a live run (``robots --leave-after``).

    Attributes
    ----------
    leave_after_s : float
        A robot whose latest valid pose is this old [s] (> 0) is removed from the graph.
    rejoin : bool
        Add a removed robot back when its poses return (if the new segment is feasible).
    """

    leave_after_s: float
    rejoin: bool = False

    def __post_init__(self) -> None:
        v = self.leave_after_s
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(f"leave_after_s (--leave-after): must be a number > 0 s, got {v!r}")


@dataclass
class LoopEvent:
    """A safety event: time [s, loop clock], kind, robot (or ``None`` for all) and message."""

    t: float
    kind: str
    robot: str | None
    message: str
    data: dict | None = None  #: plain-data details (pair and distance, robots, graph)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class TickOutput:
    """What one tick computed, each array shape ``(N,)``.

    Attributes
    ----------
    t : float
        Loop time [s].
    v, omega : ndarray
        Commands to publish [m/s], [rad/s]; always finite.
    u, omega_raw : ndarray
        Controller output before integration / saturation [m/s^2], [rad/s] (NaN for robots
        without a pose).
    v_state : ndarray
        Model speed state after the tick [m/s].
    stopped : ndarray of bool
        Robot commanded to stop this tick.
    fresh : ndarray of bool
        Pose younger than the timeout.
    margins : dict of ndarray
        :meth:`Controller.margins` at the poses used.
    saturated : ndarray of bool
        Some limit was active.
    events : list of LoopEvent
        Raised during this tick.
    filtered : ndarray of bool or None
        The safety filter replaced the command (``None`` without a filter).
    v_request : ndarray or None
        The speed the controller asked for, before the actuator limits [m/s] (``v_state +
        u dt``, with a filter clamped by its ``speed_state_fraction``; NaN for robots without a
        pose).
    """

    t: float
    v: np.ndarray
    omega: np.ndarray
    u: np.ndarray
    omega_raw: np.ndarray
    v_state: np.ndarray
    stopped: np.ndarray
    fresh: np.ndarray
    margins: dict
    saturated: np.ndarray
    events: list[LoopEvent] = field(default_factory=list)
    filtered: np.ndarray | None = None
    v_request: np.ndarray | None = None


def stop_reasons(m: dict, s: SafetyConfig, names, x=None, y=None, robots=None) -> list:
    """The live safety layer's stop-all rules, written once (the loop's stop and the
    pre-flight's "would the run's safety layer stop?" both call this).

    Parameters
    ----------
    m : dict of ndarray (N,)
        :meth:`~mobius_formation.model.control.Controller.margins` at the tick.
    s : SafetyConfig
    names : list of str
    x, y : ndarray (N,) or None
        Measured centres [m], for ``min_separation_m`` (skipped without them).
    robots : array_like of int or None
        The robots judged (default all; robots out of the graph are obstacles only).

    Returns
    -------
    list of (robot, why, data)
        One entry per rule broken: a barrier margin ``D_k / delta_T^2`` below
        ``min_barrier_margin``, the speed barrier ``|s~_k| / delta_S`` at or above
        ``max_speed_error_ratio``, a geofence clearance below ``min_fence_clearance_m`` (per
        robot, in that order), then two centres closer than ``min_separation_m`` (``why``
        starts with "robots"; ``data`` names the pair and the distance, else ``None``).
    """
    out: list = []
    idx = range(len(names)) if robots is None else robots
    for k in idx:
        name = names[k]
        D = m["D_ratio"][k]
        if not D >= s.min_barrier_margin:
            crossed = " (barrier crossed)" if not D > 0 else ""
            why = f"barrier margin D/delta_T^2 = {D:.3g} below {s.min_barrier_margin:g}{crossed}"
            out.append((name, why, None))
        se = m["speed_error_ratio"][k]
        if not se < s.max_speed_error_ratio:
            why = f"speed barrier |s~|/delta_S = {se:.4g} >= {s.max_speed_error_ratio:g}"
            out.append((name, why, None))
        c = m["fence_clearance_m"][k]
        if not c >= s.min_fence_clearance_m:
            why = f"geofence clearance {c:.4g} m below {s.min_fence_clearance_m:g} m"
            out.append((name, why, None))
    if s.min_separation_m > 0 and x is not None:
        pr = min_pair_distance(np.asarray(x, float), np.asarray(y, float))
        d = float(pr.distance_m)
        if d < s.min_separation_m:
            a, b = names[int(pr.i)], names[int(pr.j)]
            why = (
                f"robots {a} and {b}: centres {d:.4g} m apart, closer than the minimum "
                f"separation {s.min_separation_m:g} m"
            )
            out.append(
                (a, why, {"pair": [a, b], "distance_m": d, "min_separation_m": s.min_separation_m})
            )
    return out


def wrap_angle(a):
    """Wrap to ``(-pi, pi]`` [rad]."""
    return np.angle(np.exp(1j * np.asarray(a, dtype=float)))


class ControlLoop:
    """Sampled-data implementation of the paper's controller for ``N`` velocity-controlled robots.

    Parameters
    ----------
    problem : Problem
        Geometry, graph and gains; ``problem.initial.v`` is the default initial speed state.
    names : list of str
        Robot names, in agent order (agent ``k`` of the scenario is ``names[k]``).
    profile : RobotProfile
    rate_hz : float
        Nominal loop rate [Hz]; ``dt`` of the speed integration is the measured time between
        ticks, clipped to ``[0, 2 / rate_hz]``.
    safety : SafetyConfig
    v0 : array_like or None
        Initial speed state [m/s] per robot (default: the scenario's ``v``).  Velocity-
        controlled robots jump to it at the first command.
    safety_filter : SafetyFilter or None
        Sampled-data safety filter applied to every command before it is returned.
    membership : MembershipRule or None
        Remove robots without valid poses from the graph (and add them back); ``None``: the
        graph stays fixed (a robot without poses is stopped and the others couple to its
        last pose).
    """

    def __init__(
        self,
        problem: Problem,
        names: list[str],
        profile: RobotProfile,
        rate_hz: float = 50.0,
        safety: SafetyConfig | None = None,
        v0=None,
        safety_filter: SafetyFilter | None = None,
        membership: MembershipRule | None = None,
    ):
        if len(names) != problem.n:
            raise ValueError(
                f"robots: {len(names)} names given ({', '.join(names)}) but the "
                f"scenario {problem.name!r} has {problem.n} agents"
            )
        if len(set(names)) != len(names):
            raise ValueError(f"robots: names must be distinct, got {names}")
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate: must be > 0 Hz, got {rate_hz}")
        self.problem = problem
        self.names = list(names)
        self.profile = profile
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.safety = safety or SafetyConfig()
        self.ctrl = Controller(
            problem.geometry, problem.gains, problem.graph, problem.phase_offsets
        )
        n = problem.n
        v0 = problem.initial.v if v0 is None else np.broadcast_to(np.asarray(v0, float), (n,))
        self.v_state = np.array(v0, dtype=float)
        self.stale = np.zeros(n, dtype=bool)
        self.ever_seen = np.zeros(n, dtype=bool)
        self.stop_all: LoopEvent | None = None
        self.events: list[LoopEvent] = []
        self._t_last: float | None = None
        self.safety_filter = safety_filter
        self.invalid = np.zeros(n, dtype=bool)
        self._stale_since = np.full(n, np.nan)
        self._last_pose = np.full((3, n), np.nan)
        # commands sent, for the filter's prediction: (t, v (N,), omega (N,)), oldest first
        self._sent: list[tuple[float, np.ndarray, np.ndarray]] = []
        lat = safety_filter.latency_s if safety_filter is not None else 0.0
        rule = None if safety_filter is None else safety_filter.standstill_rule()
        self._standstill = None if rule is None else Standstill(rule, n, self.dt)
        horizon = lat + min(self.safety.pose_timeout_s, 1.0)
        self._n_hist = int(math.ceil(horizon * self.rate_hz)) + 3
        self.n_filtered = 0
        self.n_speed_clamps = 0  # ticks at which the filter's anti-windup clamped a speed state
        self._filtering = np.zeros(n, dtype=bool)
        # robots in the graph (membership): the segment's topology in robot indices, its
        # controller (``None``: the initial graph, ``self.ctrl``)
        if membership is not None and problem.phase_offsets is not None:
            raise ValueError(
                "--leave-after: phase offsets (offset synchronization) are not supported "
                "with robots leaving and rejoining the graph"
            )
        self.membership = membership
        self.present = np.ones(n, dtype=bool)
        self.topo = SegmentTopology.from_graph(problem.graph)
        base = problem.schedule or TopologySchedule()
        self._sched = TopologySchedule((), base.on_disconnect, base.relabel)
        self._seg_ctrl: Controller | None = None
        self._t_valid = np.full(n, np.nan)
        self._refused = np.zeros(n, dtype=bool)

    @property
    def n(self) -> int:
        return len(self.names)

    # ------------------------------------------------------------------ start
    def check_start(self, x, y, yaw) -> None:
        """Refuse to start on an infeasible measured initial state.

        Runs :func:`mobius_formation.analysis.feasibility.check_feasibility` on the scenario with
        the
        measured poses and the initial speed state, and checks the loop's own thresholds.

        Raises
        ------
        InfeasibleStartError
            Naming every robot outside ``W_delta`` (Remark after Theorem 4), outside the
            geofence or below a safety threshold, and the rule.
        """
        x, y, yaw = (np.asarray(a, dtype=float) for a in (x, y, yaw))
        reasons: list[tuple[str, str]] = []
        for k in range(self.n):
            if not (np.isfinite(x[k]) and np.isfinite(y[k]) and np.isfinite(yaw[k])):
                reasons.append((self.names[k], "no valid pose received"))
        if reasons:
            raise InfeasibleStartError(reasons)
        try:
            init = InitialState(x, y, self.v_state.copy(), yaw)
            prob = dataclasses.replace(self.problem, initial=init)
        except ValueError as exc:
            raise InfeasibleStartError([("all", str(exc))]) from None
        report = check_feasibility(prob)
        for msg in report.violations:
            if msg.startswith("agents["):
                k = int(msg[len("agents[") : msg.index("]")])
                reasons.append((self.names[k], msg.split(": ", 1)[1]))
            else:
                reasons.append(("all", msg))
        reasons += self._threshold_reasons(x, y, yaw, range(self.n))
        if reasons:
            raise InfeasibleStartError(reasons)

    def _threshold_reasons(self, x, y, yaw, robots) -> list[tuple[str, str]]:
        """``(name, why)`` for each of ``robots`` whose pose already breaks one of the loop's own
        start thresholds: a barrier margin or a geofence clearance below the safety layer's
        threshold (but still inside), or -- with ``min_separation_m`` -- a centre closer than
        that to another robot whose pose is known.  The start check and a rejoin use it, so a
        robot is never admitted on a pose that would stop every robot at the next tick."""
        m = self.ctrl.margins(x, y, self.v_state, yaw)
        s = self.safety
        reasons: list[tuple[str, str]] = []
        for k in robots:
            if m["D_ratio"][k] < s.min_barrier_margin and m["D_ratio"][k] > 0:
                reasons.append(
                    (
                        self.names[k],
                        f"barrier margin D/delta_T^2 = "
                        f"{m['D_ratio'][k]:.3g} is already below the safety threshold "
                        f"{s.min_barrier_margin:g}",
                    )
                )
            if (
                m["fence_clearance_m"][k] < s.min_fence_clearance_m
                and m["fence_clearance_m"][k] > 0
            ):
                reasons.append(
                    (
                        self.names[k],
                        f"geofence clearance "
                        f"{m['fence_clearance_m'][k]:.3g} m is below the safety "
                        f"threshold {s.min_fence_clearance_m:g} m",
                    )
                )
            if s.min_separation_m > 0:
                d = np.hypot(x - x[k], y - y[k])
                d[k] = np.inf
                d[~np.isfinite(d)] = np.inf
                j = int(np.argmin(d))
                if d[j] < s.min_separation_m:
                    reasons.append(
                        (
                            self.names[k],
                            f"centre {d[j]:.4g} m from robot {self.names[j]}, closer than the "
                            f"minimum separation {s.min_separation_m:g} m",
                        )
                    )
        return reasons

    # ------------------------------------------------------------------ tick
    def _event(
        self,
        t: float,
        kind: str,
        robot: str | None,
        message: str,
        out: list[LoopEvent],
        quiet: bool = False,
        data: dict | None = None,
    ) -> LoopEvent:
        ev = LoopEvent(float(t), kind, robot, message, data)
        self.events.append(ev)
        out.append(ev)
        level = logging.ERROR if kind.startswith("stop_all") else logging.WARNING
        log.log(
            logging.DEBUG if quiet else level,
            "t=%.3f s %s %s: %s",
            t,
            kind,
            robot or "all",
            message,
        )
        return ev

    def zero_commands(self) -> tuple[np.ndarray, np.ndarray]:
        """Zero twists for every robot (what is sent on shutdown and after a stop-all)."""
        return np.zeros(self.n), np.zeros(self.n)

    def step(self, t: float, x, y, yaw, t_rx) -> TickOutput:
        """One tick of the loop.

        Parameters
        ----------
        t : float
            Loop time now [s] (the clock ``t_rx`` is measured on).
        x, y, yaw : array_like, shape (N,)
            Latest pose of each robot [m], [m], [rad] (NaN if none yet).
        t_rx : array_like, shape (N,)
            When each pose was received [s], NaN if never.

        Returns
        -------
        TickOutput
        """
        n = self.n
        x, y, yaw, t_rx = (np.asarray(a, dtype=float).copy() for a in (x, y, yaw, t_rx))
        events: list[LoopEvent] = []
        s = self.safety
        dt = self.dt if self._t_last is None else min(max(t - self._t_last, 0.0), 2 * self.dt)
        self._t_last = t
        received = np.isfinite(t_rx)
        valid = np.isfinite(x) & np.isfinite(y) & np.isfinite(yaw) & received
        self.ever_seen |= valid
        age = np.where(received, np.maximum(t - t_rx, 0.0), np.inf)
        fresh = valid & (age <= s.pose_timeout_s + TIME_EPS_S)
        # a non-finite pose is a lost measurement: stop that robot now, hold its last pose
        for k in np.flatnonzero(received & ~valid & ~self.invalid):
            self._event(
                t,
                "pose_invalid",
                self.names[k],
                f"non-finite pose (x = {x[k]}, y = {y[k]}, yaw = {yaw[k]}): lost measurement, "
                f"robot stopped, speed state held at {self.v_state[k]:.4g} m/s",
                events,
            )
            self.invalid[k] = True
            self._stale_since[k] = t
        for k in range(n):
            if self.invalid[k] and not (received[k] and not valid[k]):
                self.invalid[k] = False
                if fresh[k] and not self.stale[k]:
                    self._resume(t, k, events)
            if self.invalid[k]:
                continue
            if not fresh[k] and not self.stale[k]:
                why = (
                    f"no pose for {age[k]:.3f} s > {s.pose_timeout_s:g} s"
                    if valid[k]
                    else "no valid pose"
                )
                self._event(
                    t,
                    "pose_stale",
                    self.names[k],
                    f"{why}: robot stopped, speed state held at {self.v_state[k]:.4g} m/s",
                    events,
                )
                self.stale[k] = True
                if not np.isfinite(self._stale_since[k]):
                    self._stale_since[k] = t
            elif fresh[k] and self.stale[k]:
                self.stale[k] = False
                self._resume(t, k, events)
        # the controller couples the robots: a robot without a valid pose now enters with its
        # last valid one (it is stopped, so it has not moved since)
        self._last_pose = np.where(valid, np.stack([x, y, yaw]), self._last_pose)
        self._t_valid = np.where(valid, t_rx, self._t_valid)
        xu, yu, yawu = self._last_pose
        known = bool(np.all(np.isfinite(self._last_pose)))
        if self.membership is not None and known and self.stop_all is None:
            self._membership(t, fresh, events)
        nan = np.full(n, np.nan)
        u, w_raw = nan.copy(), nan.copy()
        margins = {
            k: nan.copy() for k in ("D_ratio", "E_ratio", "speed_error_ratio", "fence_clearance_m")
        }
        if known:
            with np.errstate(all="ignore"):
                if self._seg_ctrl is None:
                    u, w_raw = self.ctrl(xu, yu, self.v_state, yawu)
                else:  # the segment's graph on the robots present (local labels)
                    idx = np.asarray(self.topo.agents)
                    u[idx], w_raw[idx] = self._seg_ctrl(
                        xu[idx], yu[idx], self.v_state[idx], yawu[idx]
                    )
                margins = self.ctrl.margins(xu, yu, self.v_state, yawu)
        with np.errstate(invalid="ignore"):
            v_req = self.v_state + u * dt
        if self.stop_all is None and known:
            self._check_stop_all(t, fresh, u, w_raw, margins, events)
        filtered = None if self.safety_filter is None else np.zeros(n, dtype=bool)
        if self.stop_all is not None or not known:
            v_cmd, w_cmd = self.zero_commands()
            stopped = np.ones(n, dtype=bool)
            sat = np.zeros(n, dtype=bool)
        else:
            run = fresh & self.present
            if self.safety_filter is not None:  # the filtered loop's anti-windup
                v_c = clamp_speed_state(self.safety_filter, self.ctrl, xu, yu, v_req)
                self.n_speed_clamps += bool(np.any(run & (v_c != v_req)))
                v_req = np.where(run, v_c, v_req)
            with np.errstate(invalid="ignore"):
                sat_ = saturate(self.profile, v_req, w_raw)
                # what is sent: the speed state *at the tick* with the turn rate computed for it
                # (the zero-order hold of the continuous loop's v(t_i), omega(t_i)); the state
                # then advances to the limited request.  Sending the advanced state instead led
                # the speed by one tick against the turn rate: on an off-centre orbit, where the
                # speed varies around the lap, that drove a slow orbit-error drift of order dt
                # (bench/RESULTS.md, "Sampled loop: the one-tick speed lead")
                hold = saturate(self.profile, self.v_state, w_raw)
            v_cmd = np.where(run, hold.v, 0.0)
            w_cmd = np.where(run, hold.omega, 0.0)
            self.v_state = np.where(run, sat_.v, self.v_state)
            # the filter changes what is sent, not the controller's speed state (a lowered speed
            # written back would ratchet down, tick after tick)
            if self.safety_filter is not None and run.any():
                v_cmd, w_cmd, filtered = self._filter(
                    t, xu, yu, yawu, t_rx, v_cmd, w_cmd, run, events
                )
            stopped = ~run
            sat = run & (sat_.speed | sat_.turn | sat_.wheel | hold.speed | hold.turn | hold.wheel)
        # belt and braces: never return NaN or inf
        bad = ~(np.isfinite(v_cmd) & np.isfinite(w_cmd))
        if bad.any():  # pragma: no cover - unreachable by construction
            v_cmd[bad] = 0.0
            w_cmd[bad] = 0.0
        self._sent.append((float(t), v_cmd.copy(), w_cmd.copy()))
        del self._sent[: -self._n_hist]
        return TickOutput(
            float(t),
            v_cmd,
            w_cmd,
            u,
            w_raw,
            self.v_state.copy(),
            stopped,
            fresh,
            margins,
            sat,
            events,
            filtered,
            v_req,
        )

    # ------------------------------------------------------------------ membership
    def _membership(self, t: float, fresh: np.ndarray, events: list[LoopEvent]) -> None:
        """The leave and rejoin rules of :class:`MembershipRule`, robot by robot."""
        rule = self.membership
        age = t - self._t_valid
        for k in range(self.n):
            if self.stop_all is not None:
                return
            if self.present[k] and age[k] >= rule.leave_after_s - TIME_EPS_S:
                self._leave(t, k, float(age[k]), events)
            elif not self.present[k] and rule.rejoin and fresh[k]:
                self._rejoin(t, k, events)
            elif not fresh[k]:
                self._refused[k] = False  # a later return is tried (and reported) again

    def _state(self) -> dict[int, tuple]:
        """Physical ``(x, y, v, theta)`` of every robot at its last valid pose."""
        x, y, yaw = self._last_pose
        return {k: (x[k], y[k], self.v_state[k], yaw[k]) for k in range(self.n)}

    def _switch(self, t: float, kind: str, k: int):
        """Apply "robot ``k`` leaves / joins" to the topology with the schedule rules of
        :mod:`mobius_formation.model.topology` (the family re-formed, relabelled as
        :func:`mobius_formation.sim.topology` does); ``(topology, labelling)``.

        Raises
        ------
        ScheduleError
            Fewer than 2 robots left, a disconnected graph under ``on_disconnect =
            "refuse"``, a graph balancing cannot use.
        """
        from mobius_formation.sim.topology import reform_segment

        x, y, yaw = self._last_pose
        if kind == "remove_agents":
            ev = TopologyEvent(t, "remove_agents", (k,))
        else:
            ev = TopologyEvent(
                t, "add_agents", (k,), np.array([x[k]]), np.array([y[k]]),
                np.array([self.v_state[k]]), np.array([yaw[k]]),
            )  # fmt: skip
        sched = TopologySchedule((ev,), self._sched.on_disconnect, self._sched.relabel)
        prev = self.topo
        topo, _, added, _ = sched.apply(0, prev, self.n)
        topo, labelling = reform_segment(self.problem, sched, 0, prev, topo, self._state(), added)
        return topo, labelling

    def _use(self, topo: SegmentTopology) -> None:
        self.topo = topo
        self.present = np.isin(np.arange(self.n), topo.agents)
        p = self.problem
        self._seg_ctrl = Controller(
            p.geometry, segment_gains(p.gains, p.pattern, topo.n), topo.graph()
        )

    def _topo_data(self, topo: SegmentTopology, labelling) -> dict:
        g = topo.graph()
        return {
            "robots": [self.names[a] for a in topo.agents],
            "graph": g.kind,
            "edges": [[self.names[a], self.names[b]] for a, b in topo.edges.tolist()],
            "components": [[self.names[topo.agents[j]] for j in c] for c in g.components()],
            "labelling": None if labelling is None else labelling["chosen"],
        }

    def _leave(self, t: float, k: int, age: float, events: list[LoopEvent]) -> None:
        name = self.names[k]
        why = (
            f"no valid pose for {age:.3f} s >= {self.membership.leave_after_s:g} s (--leave-after)"
        )
        try:
            topo, lab = self._switch(t, "remove_agents", k)
        except ScheduleError as exc:
            msg = str(exc).split(": ", 1)[-1]
            self.stop_all = self._event(
                t, "stop_all", name,
                f"robot {name} leaves the graph ({why}), but it {msg}. All robots stopped "
                "(latched; the rule of topology.on_disconnect = 'refuse').",
                events, data={"left": name},
            )  # fmt: skip
            return
        self._use(topo)
        d = self._topo_data(topo, lab)
        comps = d["components"]
        form = (
            f"the {topo.n} others re-form the target on a {d['graph']} graph over "
            f"{', '.join(d['robots'])}"
            if len(comps) == 1
            else f"the graph falls into components {comps}: each forms on its own "
            "(topology.on_disconnect = 'components')"
        )
        self._event(
            t, "robot_left", name,
            f"{why}: removed from the graph; {form}; it gets zero twists and stays an "
            "obstacle at its last pose",
            events, data={"left": name, **d},
        )  # fmt: skip

    def _rejoin(self, t: float, k: int, events: list[LoopEvent]) -> None:
        name = self.names[k]
        reasons: list[str] = []
        try:
            topo, lab = self._switch(t, "add_agents", k)
        except ScheduleError as exc:
            reasons.append(str(exc).split(": ", 1)[-1])
        else:
            st = self._state()
            a = np.array([st[j] for j in topo.agents], dtype=float)
            p = self.problem
            try:
                seg = dataclasses.replace(
                    p,
                    graph=topo.graph(),
                    gains=segment_gains(p.gains, p.pattern, topo.n),
                    initial=InitialState(a[:, 0], a[:, 1], a[:, 2], a[:, 3]),
                    schedule=None,
                    allow_noncirculant_balancing=p.allow_noncirculant_balancing
                    or len(self._topo_data(topo, lab)["components"]) > 1,
                )
                for msg in check_feasibility(seg).violations:
                    if msg.startswith("graph"):
                        # the segment's graph rules (connectivity under on_disconnect, a graph
                        # the pattern can use) were checked by _switch's reform_segment
                        continue
                    if msg.startswith("agents["):
                        j = int(msg[len("agents[") : msg.index("]")])
                        msg = f"robot {self.names[topo.agents[j]]}: " + msg.split(": ", 1)[1]
                    reasons.append(msg)
            except ValueError as exc:
                reasons.append(str(exc))
            x, y, yaw = self._last_pose
            reasons += [
                f"robot {name}: {why}" for name, why in self._threshold_reasons(x, y, yaw, [k])
            ]
        if reasons:
            if not self._refused[k]:
                self._refused[k] = True
                self._event(
                    t, "rejoin_refused", name,
                    "valid poses again, but rejoining fails the feasibility check: "
                    + "; ".join(reasons) + "; it stays out of the graph (zero twists)",
                    events, data={"robot": name, "reasons": reasons},
                )  # fmt: skip
            return
        self._refused[k] = False
        self._use(topo)
        d = self._topo_data(topo, lab)
        self._event(
            t, "robot_rejoined", name,
            f"valid poses again and a feasible start (feasibility check passed): added back; "
            f"the {topo.n} robots re-form the target on a {d['graph']} graph over "
            f"{', '.join(d['robots'])}",
            events, data={"joined": name, **d},
        )  # fmt: skip

    def _resume(self, t: float, k: int, events: list[LoopEvent]) -> None:
        gap = t - self._stale_since[k]
        self._stale_since[k] = np.nan
        self._event(
            t,
            "pose_resumed",
            self.names[k],
            f"valid fresh pose again after {gap:.3f} s stopped: robot resumed"
            if self.present[k]
            else f"valid fresh pose again after {gap:.3f} s: still out of the graph until it "
            "rejoins",
            events,
        )

    def _filter(self, t, x, y, yaw, t_rx, v_cmd, w_cmd, run, events):
        """Apply the safety filter to the running robots (see :mod:`.safety_filter`).

        Every robot's pose is predicted to ``t + latency`` (the pair rows need all of them at
        once); robots not running (stale, lost, stopped: command zero) are static obstacles.
        """
        f = self.safety_filter
        t_pose = np.where(np.isfinite(t_rx), np.minimum(t_rx, t), t)
        # the commands in force from the oldest pose used on (and the one before)
        oldest = float(np.min(np.where(run, t_pose, t)))
        sent = self._sent
        j0 = max(0, sum(e[0] + f.latency_s <= oldest for e in sent) - 1)
        sent = sent[j0:]
        if sent:
            st = np.array([e[0] for e in sent])
            sv = np.stack([e[1] for e in sent])
            sw = np.stack([e[2] for e in sent])
        else:
            st, sv, sw = np.zeros(0), np.zeros((0, self.n)), np.zeros((0, self.n))
        xp, yp, thp = predict_pose(x, y, yaw, t_pose, t + f.latency_s, st, sv, sw, f.latency_s)
        brk = self._standstill
        if brk is not None:  # the escapes in force replace the nominal turn rates
            v_cmd, w_cmd = brk.nominal(
                t, f, self.ctrl, self.profile, xp, yp, thp, v_cmd, w_cmd, run
            )
        r = filter_commands(f, self.ctrl, self.profile, xp, yp, thp, v_cmd, w_cmd, self.dt, run)
        if brk is not None:
            for k in np.flatnonzero(brk.record(t, v_cmd, r.v, run)):
                self._event(
                    t, "standstill_escape", self.names[k],
                    f"held at a stop by the safety filter for {brk.rule.after_s:g} s while its "
                    f"nominal command drives: turns towards a free heading for "
                    f"{brk.rule.escape_s:g} s", events,
                )  # fmt: skip
        for k in np.flatnonzero(r.changed | r.infeasible):
            self.n_filtered += 1
            kind = "safety_filter_infeasible" if r.infeasible[k] else "safety_filter"
            self._event(
                t,
                kind,
                self.names[k],
                f"command (v, omega) = ({v_cmd[k]:.4g} m/s, {w_cmd[k]:.4g} rad/s) -> "
                f"({r.v[k]:.4g} m/s, {r.omega[k]:.4g} rad/s): predicted min D/delta_T^2 "
                f"{r.D_nominal[k]:.4g} -> {r.D_filtered[k]:.4g} (floor {r.D_floor[k]:.4g}), "
                f"body clearance {r.C_nominal[k]:.4g} -> {r.C_filtered[k]:.4g} m "
                f"(floor {r.C_floor[k]:.4g} m), nearest robot {r.P_nominal[k]:.4g} -> "
                f"{r.P_filtered[k]:.4g} m (floor {r.P_floor[k]:.4g} m)"
                + ("; no certified command found: best effort sent" if r.infeasible[k] else "")
                + ("; stopped (fallback)" if r.fallback[k] else ""),
                events,
                quiet=not r.infeasible[k],  # every one is an event; the log would flood
            )
        self._filtering = r.changed | r.infeasible
        return r.v, r.omega, r.changed

    def _check_stop_all(self, t, fresh, u, w_raw, m, events) -> None:
        s = self.safety
        reasons = []
        data = None
        for k in range(self.n):
            if self.present[k] and not (np.isfinite(u[k]) and np.isfinite(w_raw[k])):
                reasons.append(
                    (self.names[k], f"non-finite control (u = {u[k]}, omega = {w_raw[k]})")
                )
        xu, yu, _ = self._last_pose
        for name, why, extra in stop_reasons(
            m, s, self.names, xu, yu, np.flatnonzero(self.present)
        ):
            reasons.append((name, why))
            data = data or extra
        if reasons:
            msg = "; ".join(
                why if why.startswith("robots ") else f"robot {r}: {why}" for r, why in reasons
            )
            self.stop_all = self._event(
                t, "stop_all", reasons[0][0], f"{msg}. All robots stopped (latched).", events,
                data=data,
            )  # fmt: skip
