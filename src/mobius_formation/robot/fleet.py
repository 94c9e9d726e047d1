"""A simulated fleet: unicycle kinematics under a robot profile, standing in for robots + MoCap.

:class:`FleetModel` is pure (no middleware, virtual time): the pre-flight check drives it,
and :mod:`mobius_formation.robot.nodes` wraps it as a node that subscribes to each robot's
``cmd_vel`` and publishes ``PoseStamped`` at the MoCap rate.

Each robot integrates ``x' = v cos(yaw)``, ``y' = v sin(yaw)``, ``yaw' = omega`` exactly
(circular arcs) under the last command, saturated by the profile (the robot's own firmware
limits).  Like a real robot driver it stops when no command has arrived for
``cmd_timeout_s``.  Options: Gaussian pose noise, a latency on commands, dropped pose messages,
or a lab's :class:`~mobius_formation.config.faults.FaultModel` (``FleetOptions.faults``: the
same faults, drawn the same way, as :func:`mobius_formation.sim.sampled.sampled_batch`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from mobius_formation.config.faults import FaultModel, FaultStream, lag_step, wheel_transfer
from mobius_formation.config.robots import RobotProfile, saturate
from mobius_formation.model.unicycle import arc_step
from mobius_formation.robot.loop import TIME_EPS_S
from mobius_formation.sim.sampled import ARRIVAL_EPS_S

__all__ = ["FleetModel", "FleetOptions", "KillSchedule", "arc_step"]


@dataclass(frozen=True)
class FleetOptions:
    """Imperfections of the simulated fleet.

    Attributes
    ----------
    pose_noise_m : float
        Standard deviation of position noise on published poses [m].
    yaw_noise_rad : float
        Standard deviation of yaw noise [rad].
    cmd_latency_s : float
        Commands take effect this long after they are received [s].
    drop_probability : float
        Each published pose is dropped with this probability.
    cmd_timeout_s : float
        A robot with no command for this long stops [s] (like a robot driver's watchdog).
    seed : int or None
    faults : FaultModel or None
        A lab's faults (then ``pose_noise_m``, ``yaw_noise_rad``, ``cmd_latency_s`` and
        ``drop_probability`` must be 0: the model has its own); drawn from
        ``default_rng(seed)`` by a :class:`~mobius_formation.config.faults.FaultStream`, one
        pose per :meth:`FleetModel.measured` call and one latency per command.
    fault_rate_hz : float
        The loop rate the faults are drawn for [Hz] (noise correlation, jitter bound).
    """

    pose_noise_m: float = 0.0
    yaw_noise_rad: float = 0.0
    cmd_latency_s: float = 0.0
    drop_probability: float = 0.0
    cmd_timeout_s: float = 0.5
    seed: int | None = None
    faults: FaultModel | None = None
    fault_rate_hz: float = 50.0

    def __post_init__(self) -> None:
        if self.faults is not None:
            for f in ("pose_noise_m", "yaw_noise_rad", "cmd_latency_s", "drop_probability"):
                if getattr(self, f):
                    raise ValueError(f"fleet options: {f} must be 0 with a fault model (faults)")


class FleetModel:
    """``N`` simulated velocity-controlled robots.

    Parameters
    ----------
    x, y, yaw : array_like, shape (N,)
        Initial poses [m], [m], [rad].
    profile : RobotProfile
    options : FleetOptions
    """

    def __init__(self, x, y, yaw, profile: RobotProfile, options: FleetOptions | None = None):
        self.x = np.array(x, dtype=float)
        self.y = np.array(y, dtype=float)
        self.yaw = np.array(yaw, dtype=float)
        self.profile = profile
        self.opt = options or FleetOptions()
        self.rng = np.random.default_rng(self.opt.seed)
        n = self.x.size
        self.v = np.zeros(n)
        self.w = np.zeros(n)
        self.t = 0.0
        self._t_comp = 0.0  # Kahan compensation of self.t (advance sums many small steps)
        self.t_cmd = np.full(n, -np.inf)
        self._pending: deque[tuple[float, int, float, float]] = deque()
        self.n_cmd = np.zeros(n, dtype=int)
        self.last_cmd = np.zeros((n, 2))
        self.frozen = np.zeros(n, dtype=bool)  #: killed robots: they do not move
        fm = self.opt.faults
        self.faults = None if fm is None else FaultStream(fm, n, self.opt.fault_rate_hz, self.rng)
        if self.faults is not None:
            self._i_meas = 0
            self._arrival = np.full(n, -np.inf)  # in-order delivery
            self.v_act, self.w_act = np.zeros(n), np.zeros(n)  # actuator state
            self._hist = deque([(0.0, self.x, self.y, self.yaw)])  # for the pose delay
            self._meas_at = None  # fleet time of the last measured frame

    @property
    def n(self) -> int:
        return int(self.x.size)

    def command(self, k: int, v: float, w: float, t: float | None = None) -> None:
        """Receive a command for robot ``k`` (``linear.x`` [m/s], ``angular.z`` [rad/s])."""
        t = self.t if t is None else t
        self.n_cmd[k] += 1
        self.last_cmd[k] = (v, w)
        if self.faults is None:
            self._pending.append((t + self.opt.cmd_latency_s, k, float(v), float(w)))
            return
        ch, row = self.faults.tick(int(self.n_cmd[k]) - 1)
        self._arrival[k] = max(t + float(ch.cmd_delay_s[row, k]), self._arrival[k])
        self._pending.append((float(self._arrival[k]), k, float(v), float(w)))

    def _apply_due(self) -> None:
        if self.faults is not None:  # in order per robot, not across robots
            due = [e for e in self._pending if e[0] <= self.t + ARRIVAL_EPS_S]
            self._pending = deque(e for e in self._pending if e[0] > self.t + ARRIVAL_EPS_S)
        else:
            due = []
            while self._pending and self._pending[0][0] <= self.t + ARRIVAL_EPS_S:
                due.append(self._pending.popleft())
        for _, k, v, w in due:
            sat = saturate(self.profile, [v], [w])
            self.v[k] = 0.0 if v == 0.0 else sat.v[0]  # a zero twist is a stop, not v_min
            self.w[k] = sat.omega[0] if v != 0.0 or w != 0.0 else 0.0
            self.t_cmd[k] = self.t

    def advance(self, h: float) -> None:
        """Move every robot for ``h`` [s] (commands applied when due)."""
        self._apply_due()
        timed_out = ((self.t - self.t_cmd) > self.opt.cmd_timeout_s) | self.frozen
        v = np.where(timed_out, 0.0, self.v)
        w = np.where(timed_out, 0.0, self.w)
        if self.faults is not None:
            v, w = self._actuate(v, w, h)
        self.x, self.y, self.yaw = arc_step(self.x, self.y, self.yaw, v, w, h)
        y = h - self._t_comp  # compensated sum: self.t stays within rounding of the exact time
        t_new = self.t + y
        self._t_comp = (t_new - self.t) - y
        self.t = t_new
        if self.faults is not None:
            self._hist.append((self.t, self.x, self.y, self.yaw))
            d = self.faults.fm.pose_delay_s
            while len(self._hist) > 1 and self._hist[1][0] <= self.t - d + 1e-9:
                self._hist.popleft()

    def _actuate(self, v, w, h):
        """Wheel slip, wheel-base error and actuator lag (:mod:`~mobius_formation.config.faults`):
        the body speeds of this step."""
        fm, st = self.faults.fm, self.faults
        if fm.slip or fm.wheel_base_error:
            v, w = wheel_transfer(v, w, self.profile.wheel_base_m, st.wheel_factor, st.base_factor)
        v_mean, self.v_act = lag_step(self.v_act, v, h, fm.actuator_tau_s)
        w_mean, self.w_act = lag_step(self.w_act, w, h, fm.actuator_tau_s)
        return v_mean, w_mean

    def measured(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Poses as a MoCap system would report them: ``x, y, yaw`` (noisy, yaw wrapped) and a
        boolean mask of messages that get through (not dropped)."""
        o = self.opt
        n = self.n
        if self.faults is not None:
            return self._measured_faulty()
        x = self.x + (self.rng.normal(0, o.pose_noise_m, n) if o.pose_noise_m > 0 else 0.0)
        y = self.y + (self.rng.normal(0, o.pose_noise_m, n) if o.pose_noise_m > 0 else 0.0)
        yaw = self.yaw + (self.rng.normal(0, o.yaw_noise_rad, n) if o.yaw_noise_rad > 0 else 0.0)
        yaw = np.angle(np.exp(1j * yaw))
        ok = (
            (self.rng.random(n) >= o.drop_probability)
            if o.drop_probability > 0
            else np.ones(n, dtype=bool)
        )
        return x, y, yaw, ok

    def _measured_faulty(self):
        if self._meas_at == self.t:  # the same frame again (a re-announce): the same sample
            return tuple(a.copy() for a in self._meas_last)
        ch, row = self.faults.tick(self._i_meas)
        self._i_meas += 1
        self.faults.forget_before(min(self._i_meas - 1, int(self.n_cmd.min())))
        _, px, py, pyaw = self._hist[0]  # the pose pose_delay_s ago (to a plant step)
        e = ch.noise[row]
        yaw = np.angle(np.exp(1j * (pyaw + e[2])))
        self._meas_at = self.t
        self._meas_last = (px + e[0], py + e[1], yaw, ch.received[row].copy())
        return tuple(a.copy() for a in self._meas_last)


def in_window(t: float | None, t0: float, t1: float) -> bool:
    """``t0 <= t < t1`` [s] up to the rounding of a summed clock
    (:data:`~.loop.TIME_EPS_S`; ``False`` for ``None``)."""
    return t is not None and t0 - TIME_EPS_S <= t < t1 - TIME_EPS_S


@dataclass(frozen=True)
class KillSchedule:
    """Robots that die and come back (``fleet-sim --kill k2@30 --revive k2@90``).

    A killed robot publishes no pose and does not move (:attr:`FleetModel.frozen`) from its
    kill time until its revive time (``inf``: never); times are seconds after the first
    command (loop time of the controller's first tick).  The pre-flight check applies the same
    schedule at the same ticks (``preflight --kill``).

    Attributes
    ----------
    windows : tuple of (str, float, float)
        ``(robot, t_kill, t_revive)``, per robot in time order, not overlapping.
    """

    windows: tuple[tuple[str, float, float], ...] = ()

    @classmethod
    def parse(cls, kills: list[str], revives: list[str], names: list[str]) -> KillSchedule:
        """``ROBOT@T`` texts of ``--kill`` and ``--revive``.

        Raises
        ------
        ValueError
            Naming the option and the text: a malformed text, an unknown robot, a time not
            > 0, a revive without an earlier kill of that robot, a kill of a robot that is
            already dead.
        """

        def one(opt: str, text: str) -> tuple[str, float]:
            name, at, t = text.rpartition("@")
            try:
                tv = float(t)
            except ValueError:
                tv = math.nan
            if not at or not name:
                raise ValueError(f"{opt} {text!r}: expected ROBOT@T (seconds), e.g. k2@30")
            if name not in names:
                raise ValueError(f"{opt} {text!r}: robot {name!r} is not one of {names}")
            if not (math.isfinite(tv) and tv > 0):
                raise ValueError(f"{opt} {text!r}: the time must be a number > 0 s, got {t!r}")
            return name, tv

        ev = [(*one("--kill", s), "--kill", s) for s in kills or []]
        ev += [(*one("--revive", s), "--revive", s) for s in revives or []]
        windows = []
        for name in names:
            mine = sorted((e for e in ev if e[0] == name), key=lambda e: (e[1], e[2] != "--kill"))
            dead_since: tuple | None = None
            for _, t, opt, text in mine:
                if opt == "--kill":
                    if dead_since is not None:
                        raise ValueError(
                            f"--kill {text!r}: robot {name!r} is already killed (by --kill "
                            f"{dead_since[3]!r}) and not revived before t = {t:g} s"
                        )
                    dead_since = (name, t, opt, text)
                else:
                    if dead_since is None:
                        raise ValueError(
                            f"--revive {text!r}: robot {name!r} is not killed before "
                            f"t = {t:g} s (give a --kill {name}@T with T < {t:g} first)"
                        )
                    if t <= dead_since[1]:
                        raise ValueError(
                            f"--revive {text!r}: must come after its --kill {dead_since[3]!r}"
                        )
                    windows.append((name, dead_since[1], t))
                    dead_since = None
            if dead_since is not None:
                windows.append((name, dead_since[1], math.inf))
        return cls(tuple(windows))

    def killed(self, names: list[str], t: float | None) -> np.ndarray:
        """Which robots are dead at ``t`` [s after the first command] (none before it)."""
        return np.array(
            [any(r == nm and in_window(t, t0, t1) for r, t0, t1 in self.windows) for nm in names],
            dtype=bool,
        )


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Planar yaw [rad] to a quaternion ``(x, y, z, w)`` (rotation about +z)."""
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def quaternion_to_yaw(qx: float, qy: float, qz: float, qw: float) -> float:
    """Yaw [rad] (rotation about +z) of a quaternion; NaN if it is not finite or zero."""
    vals = (qx, qy, qz, qw)
    if not all(math.isfinite(v) for v in vals) or sum(v * v for v in vals) == 0:
        return math.nan
    return math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
