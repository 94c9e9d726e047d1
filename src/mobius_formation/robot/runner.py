"""Real-time runs: the controller against robots (or the simulated fleet), and the fleet node.

:func:`run_controller` first runs the pre-flight check (:func:`~.preflight.preflight`) and
refuses a NO-GO scenario unless ``force``; then it waits for matched publishers/subscribers and
for a first pose of every robot (reporting progress), refuses infeasible starts and a second
controller on the command topics, then ticks :class:`~.loop.ControlLoop` at its rate on the
monotonic clock, publishing ``Twist`` and recording everything.  On SIGINT/SIGTERM, at the end
of ``duration``, after a latched safety stop or when another writer appears on a command
topic, it sends zero twists to every robot (several times, then waits for delivery) before
returning.  With ``record_dir`` the recording and ``run.json`` are written however the run
ends.  :func:`run_fleet` is the simulated fleet.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mobius_formation.config.robots import RobotProfile
from mobius_formation.model.problem import Problem
from mobius_formation.robot.fleet import FleetModel, FleetOptions, KillSchedule, in_window
from mobius_formation.robot.loop import (
    ControlLoop,
    InfeasibleStartError,
    LoopEvent,
    MembershipRule,
    SafetyConfig,
)
from mobius_formation.robot.record import RunRecorder, run_to_result
from mobius_formation.robot.transports import (
    LOCKSTEP_TRANSPORTS,
    PoseSample,
    Topics,
    open_controller_io,
    open_fleet_io,
    split_stamp,
)
from mobius_formation.sim.safety_filter import SafetyFilter

__all__ = [
    "RunOptions",
    "ControllerRun",
    "RunOutcome",
    "run_controller",
    "run_fleet",
    "StopFlag",
    "Blackout",
    "EXIT_CODES",
]

log = logging.getLogger("mobius_formation.robot")

#: Exit code of each run status (see :class:`RunOutcome`).
EXIT_CODES = {
    "completed": 0,
    "interrupted": 0,
    "refused": 1,
    "safety_stop": 3,
    "no_poses": 4,
    "no_subscribers": 5,
    "conflict": 6,
    "error": 7,
}


class StopFlag:
    """Set by SIGINT / SIGTERM (installed with :meth:`install`) or by code."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal: int | None = None

    def install(self) -> StopFlag:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self._handler)
        return self

    def _handler(self, signum, frame) -> None:
        self.signal = signum
        self.event.set()

    def is_set(self) -> bool:
        return self.event.is_set()

    def reason(self) -> str:
        if self.signal is None:
            return "stop requested"
        return f"signal {signal.Signals(self.signal).name}"


@dataclass
class RunOutcome:
    """How a controller run ended.

    ``status``: ``"completed"`` (duration reached), ``"interrupted"`` (signal, also while
    waiting), ``"safety_stop"``, ``"refused"`` (pre-flight NO-GO or infeasible start),
    ``"no_poses"`` (no pose publisher or no pose within the wait), ``"no_subscribers"`` (no
    command subscriber), ``"conflict"`` (another writer on a command topic) or ``"error"``.
    Exit codes: :data:`EXIT_CODES`.
    """

    status: str
    message: str
    recorder: RunRecorder
    files: dict[str, str] = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        return EXIT_CODES[self.status]


def _wait(pred, timeout: float, stop: StopFlag, period: float = 0.05, progress=None) -> bool:
    """Wait for ``pred()``; ``progress(elapsed)`` is called about every 2 s."""
    t0 = time.monotonic()
    t_end = t0 + timeout
    next_report = t0 + 2.0
    while time.monotonic() < t_end:
        if pred():
            return True
        if stop.is_set():
            return False
        now = time.monotonic()
        if progress is not None and now >= next_report:
            progress(now - t0)
            next_report = now + 2.0
        time.sleep(period)
    return pred()


def _conflict_message(others: dict[str, int], when: str) -> str:
    lst = ", ".join(f"{t} ({n} other writer{'s' if n > 1 else ''})" for t, n in others.items())
    return (
        f"another controller (or any other publisher) is writing to the command topics {when}: "
        f"{lst}. One controller per fleet: stop the other one first."
    )


@dataclass
class RunOptions:
    """Options of :func:`run_controller` (everything but the fleet and its topics).

    Attributes
    ----------
    rate_hz : float
        Loop rate [Hz].
    safety : SafetyConfig or None
        Thresholds of the live safety layer (default :class:`~.loop.SafetyConfig`).
    duration : float or None
        Stop after this long [s] (``None``: until a signal or a safety stop).
    record_dir : path or None
        Write ``bag/`` (rosbag2, MCAP), ``results/`` (the project's results format),
        ``events.jsonl`` and ``run.json`` there (``run.json`` however the run ends).
    wait_timeout_s : float
        How long to wait for matched endpoints and first poses [s].
    stop_hold_s : float
        After a latched safety stop, keep sending zeros this long [s], then return.
    frame_id : str
        Frame of the recorded poses.
    v0 : array_like or None
        Initial speed state [m/s] (default: the scenario's ``v``).
    io_kwargs : dict or None
        Passed to the transport (e.g. ``{"domain": 3}``).
    safety_filter : SafetyFilter or None
        The sampled-data safety filter (:mod:`.safety_filter`).
    preflight_check : bool
        Run :func:`~.preflight.preflight` (with the same rate, limits, safety thresholds,
        filter and latency) before connecting, over ``duration`` (or the scenario's
        ``t_final``).
    force : bool
        Start even if the pre-flight check says NO-GO (a loud warning and an event
        ``preflight_forced``; the live safety layer stays on).
    writer_check_s : float
        How often [s] to look for another writer on the command topics while running.
    lockstep : bool
        ROS 2 only, against ``fleet-sim --lockstep``: the loop runs on the simulated fleet's
        clock, one tick per frame it announces (after its poses are delivered), and the fleet
        waits for the commands: a run that does not depend on wall-clock timing (CI).
    membership : MembershipRule or None
        Robots leave the graph after ``leave_after_s`` without a valid pose, and rejoin
        (:class:`~.loop.MembershipRule`); the pre-flight gate runs with the same rule.
    """

    rate_hz: float = 50.0
    safety: SafetyConfig | None = None
    duration: float | None = None
    record_dir: str | Path | None = None
    wait_timeout_s: float = 30.0
    stop_hold_s: float = 1.0
    frame_id: str = "world"
    v0: object = None
    io_kwargs: dict | None = None
    safety_filter: SafetyFilter | None = None
    preflight_check: bool = True
    force: bool = False
    writer_check_s: float = 1.0
    lockstep: bool = False
    membership: MembershipRule | None = None


def run_controller(
    problem: Problem,
    transport: str,
    names: list[str],
    topics: Topics,
    profile: RobotProfile,
    options: RunOptions | None = None,
    *,
    stop: StopFlag | None = None,
    on_start=None,
    on_progress=None,
) -> RunOutcome:
    """Run the sampled-data controller in real time over ``transport``.

    The run in order: set-up (loop, clock, recorder), the pre-flight gate, connecting (matched
    endpoints, first poses), the start check (another writer, infeasible start), the tick
    loop, shutdown (zeros to every robot, the recording); each step is a method of
    :class:`ControllerRun`.

    Parameters
    ----------
    problem : Problem
    transport : {"ros2", "ros1"}
    names : list of str
        Robot names, agent order.
    topics : Topics
    profile : RobotProfile
    options : RunOptions or None
    stop : StopFlag or None
        Installed on SIGINT/SIGTERM if not given.
    on_start : callable or None
        Called with a message when the loop starts ticking (after the start checks).
    on_progress : callable or None
        Called with a message about every 2 s while waiting and for the pre-flight verdict.

    Returns
    -------
    RunOutcome
    """
    run = ControllerRun(
        problem, transport, names, topics, profile, options or RunOptions(), stop, on_progress
    )
    return run.run(on_start)


class ControllerRun:
    """One controller run (:func:`run_controller`), in named steps.

    :meth:`run` calls :meth:`preflight_gate`, :meth:`connect`, :meth:`start_check`,
    :meth:`start_clock`, :meth:`tick_loop` and :meth:`shutdown`; each step returns a
    :class:`RunOutcome` when the run ends there, ``None`` to go on.
    """

    def __init__(
        self,
        problem: Problem,
        transport: str,
        names: list[str],
        topics: Topics,
        profile: RobotProfile,
        opts: RunOptions,
        stop: StopFlag | None = None,
        on_progress=None,
    ):
        if opts.lockstep and transport not in LOCKSTEP_TRANSPORTS:
            raise ValueError(f"lockstep: only over {LOCKSTEP_TRANSPORTS}, not {transport!r}")
        self.problem, self.transport, self.names = problem, transport, names
        self.topics, self.profile, self.opts = topics, profile, opts
        self.stop = stop or StopFlag().install()
        self.loop = ControlLoop(
            problem,
            names,
            profile,
            opts.rate_hz,
            opts.safety,
            v0=opts.v0,
            safety_filter=opts.safety_filter,
            membership=opts.membership,
        )
        self.sim_now: float | None = None  # lock-step: simulated time of the newest frame
        self.frame_robots: list[int] = []
        self.origin = 0.0 if opts.lockstep else time.monotonic()
        self.wall0 = time.time()
        self.say = on_progress or (lambda m: log.info("%s", m))
        self.rec = RunRecorder(names, topics.pose, topics.cmd, frame_id=opts.frame_id,
                               wall0=self.wall0)  # fmt: skip
        self.io = None
        self.sent_any = False

    # ------------------------------------------------------------------ clock and events
    def clock(self) -> float:
        """Loop time [s]: the fleet's simulated clock in lock-step, else monotonic."""
        if self.opts.lockstep:
            return (self.sim_now or 0.0) - self.origin
        return time.monotonic() - self.origin

    def new_frame(self) -> bool:
        """Lock-step: take the newest frame; True if it is the first or a later one."""
        fr = self.io.next_frame()
        if fr is not None and (self.sim_now is None or fr[0] > self.sim_now + 1e-12):
            self.sim_now, self.frame_robots = fr
            return True
        return False

    def frame_complete(self) -> bool:
        """Lock-step: the poses of the current frame have arrived for the robots it lists."""
        self.io.poll(self.clock, self.on_pose)
        return all(self.io.stamp[k] == self.sim_now for k in self.frame_robots)

    def on_pose(self, k, t, sample) -> None:
        self.rec.pose_sample(t, k, sample)

    def event(self, kind: str, robot: str | None, message: str) -> None:
        """An event of the run (not of a tick): in the loop's and the recording's events."""
        t = max(self.clock(), 0.0) if self.loop._t_last is not None else 0.0
        ev = LoopEvent(t, kind, robot, message)
        self.loop.events.append(ev)
        self.rec.events.append(ev)
        (log.error if kind in ("preflight_forced", "stop_all", "conflict") else log.warning)(
            "%s: %s", kind, message
        )

    def outcome(self, status: str, message: str) -> RunOutcome:
        return RunOutcome(status, message, self.rec)

    # ------------------------------------------------------------------ the run
    def run(self, on_start=None) -> RunOutcome:
        """Every step in order; zeros and the recording however the run ends."""
        outcome: RunOutcome | None = None
        try:
            if self.opts.preflight_check:
                outcome = self.preflight_gate()
            if outcome is None:
                outcome = self.connect()
            if outcome is None:
                outcome = self.start_check()
            if outcome is None:
                outcome = self.start_clock(on_start)
            if outcome is None:
                outcome = self.tick_loop()
            return outcome
        except BaseException as exc:
            if outcome is None:
                outcome = self.outcome("error", f"{type(exc).__name__}: {exc}")
            if self.io is not None and self.sent_any:
                try:
                    self.send_zeros()
                except Exception as exc2:  # noqa: BLE001
                    log.error("could not send the zero twists: %s", exc2)
            raise
        finally:
            self.shutdown(outcome)

    def preflight_gate(self) -> RunOutcome | None:
        """The pre-flight check: a refusal on NO-GO (unless ``force``), else ``None``."""
        o = self.opts
        return _preflight_gate(
            self.problem, self.profile, o.rate_hz, o.duration, o.safety, self.names, o.v0,
            o.safety_filter, o.force, self.stop, self.say, self.event, self.rec, o.membership,
        )  # fmt: skip

    def connect(self) -> RunOutcome | None:
        """Open the transport, wait for matched endpoints and a first valid pose of every
        robot (refusing a second controller on the command topics)."""
        o, topics, names = self.opts, self.topics, self.names
        kw = dict(o.io_kwargs or {})
        if o.lockstep:
            kw["lockstep"] = True
        self.io = io = open_controller_io(self.transport, names, topics, **kw)
        if self.transport == "ros1":
            io.clock = self.clock
        others: dict[str, int] = {}

        def endpoints_ok() -> bool:
            others.update(io.other_command_writers())
            if others:
                return True
            pubs, subs = io.matched()
            return all(a > 0 for a in pubs) and all(b > 0 for b in subs)

        def missing_text() -> str:
            pubs, subs = io.matched()
            mp = [f"{topics.pose[n]} ({n})" for n, p in zip(names, pubs, strict=True) if p == 0]
            ms = [f"{topics.cmd[n]} ({n})" for n, c in zip(names, subs, strict=True) if c == 0]
            parts = []
            if mp:
                parts.append("no pose publisher on " + ", ".join(mp))
            if ms:
                parts.append("no command subscriber on " + ", ".join(ms))
            return "; ".join(parts)

        wt = o.wait_timeout_s
        ok = _wait(
            endpoints_ok,
            wt,
            self.stop,
            progress=lambda el: self.say(
                f"waiting for endpoints ({el:.0f} of {wt:g} s): {missing_text()}"
            ),
        )
        if others:
            return self._refuse_conflict(others)
        pubs, subs = io.matched()
        log.info("matched pose publishers %s, command subscribers %s", pubs, subs)
        if self.stop.is_set():
            return self.outcome(
                "interrupted",
                f"interrupted ({self.stop.reason()}) while waiting for endpoints: {missing_text()}",
            )
        if not ok:
            status = "no_poses" if any(p == 0 for p in pubs) else "no_subscribers"
            return self.outcome(status, f"timed out after {wt:g} s: {missing_text()}")

        next_check = [0.0]

        def have_all() -> bool:
            # discovery of another controller's writers can finish after our endpoints have
            # matched: keep looking for them while waiting for poses (a few times a second)
            now = time.monotonic()
            if now >= next_check[0]:
                next_check[0] = now + 0.2
                others.update(io.other_command_writers())
                if others:
                    return True
            if o.lockstep:
                self.new_frame()
            io.poll(self.clock, self.on_pose)
            return bool(np.all(np.isfinite(io.x)))

        def no_pose_text() -> str:
            miss = [
                f"{topics.pose[n]} ({n}{', invalid' if np.isfinite(t) else ''})"
                for n, t, x in zip(names, io.t_rx, io.x, strict=True)
                if not np.isfinite(x)
            ]
            return "no valid pose yet on " + ", ".join(miss)

        got = _wait(
            have_all,
            wt,
            self.stop,
            0.01,
            progress=lambda el: self.say(
                f"waiting for first poses ({el:.0f} of {wt:g} s): {no_pose_text()}"
            ),
        )
        if others:
            return self._refuse_conflict(others)
        if self.stop.is_set():
            return self.outcome(
                "interrupted",
                f"interrupted ({self.stop.reason()}) while waiting for poses: {no_pose_text()}",
            )
        if not got:
            return self.outcome("no_poses", f"timed out after {wt:g} s: {no_pose_text()}")
        return None

    def _refuse_conflict(self, others: dict[str, int]) -> RunOutcome:
        msg = _conflict_message(others, "before the start") + " Refusing to start."
        self.event("conflict", None, msg)
        return self.outcome("conflict", msg)

    def start_check(self) -> RunOutcome | None:
        """Refuse another writer on the command topics and an infeasible measured start."""
        io = self.io
        others = io.other_command_writers()
        if others:
            return self._refuse_conflict(others)
        try:
            self.loop.check_start(io.x, io.y, io.yaw)
        except InfeasibleStartError as exc:
            log.error("%s", exc)
            outcome = self.outcome("refused", str(exc))
            self.send_zeros()
            return outcome
        return None

    def start_clock(self, on_start=None) -> RunOutcome | None:
        """Loop time 0 = the first tick (lock-step: the newest frame, which the fleet waits
        for): shift the clock and what was stamped with it."""
        o = self.opts
        if o.lockstep and self.sim_now is None:
            if not _wait(self.new_frame, o.wait_timeout_s, self.stop, 0.001):
                return self.outcome(
                    "interrupted" if self.stop.is_set() else "no_poses",
                    f"lock-step: no new frame from the fleet within {o.wait_timeout_s:g} s",
                )
        shift = self.clock()
        self.origin += shift
        self.rec.wall0 = self.wall0 + shift
        self.io.t_rx = self.io.t_rx - shift
        self.rec.poses = [(t - shift, *rest) for t, *rest in self.rec.poses]
        if on_start is not None:
            on_start(
                f"controller running: {len(self.names)} robots at {o.rate_hz:g} Hz over "
                f"{self.transport}" + (" with the safety filter" if o.safety_filter else "")
            )
        return None

    def wait_frame(self, first: bool) -> tuple[str, str] | None:
        """Lock-step: wait for the next frame (not before the first tick) and its poses;
        ``(status, message)`` if it does not come."""
        o, stop = self.opts, self.stop
        if not first and not _wait(self.new_frame, o.wait_timeout_s, stop, 0.0005):
            if stop.is_set():
                return "interrupted", stop.reason()
            return "error", f"lock-step: no frame from the fleet for {o.wait_timeout_s:g} s"
        if not _wait(self.frame_complete, o.wait_timeout_s, stop, 0.0002):
            if stop.is_set():
                return "interrupted", stop.reason()
            return "error", "lock-step: poses of a frame missing"
        return None

    def tick(self, now: float) -> None:
        """One tick: poll the poses, step the loop, publish and record the commands."""
        io, loop, rec = self.io, self.loop, self.rec
        io.poll(self.clock, self.on_pose)
        out = loop.step(now, io.x, io.y, io.yaw, io.t_rx)
        rec.tick(out, io.x, io.y, io.yaw)
        for k in range(len(self.names)):
            io.publish(k, float(out.v[k]), float(out.omega[k]))
            rec.command(now, k, float(out.v[k]), float(out.omega[k]))
        self.sent_any = True

    def writer_conflict(self) -> str | None:
        """Another writer on the command topics while running: an event, stop all; the
        message (``None`` if there is none)."""
        # DDS: writers that actually publish (a controller that starts, sees this one and
        # refuses does not stop this one); ROS 1: registered publishers
        io = self.io
        others = getattr(io, "other_command_publishers", io.other_command_writers)()
        if not others:
            return None
        msg = _conflict_message(others, "while running") + " All robots stopped."
        self.event("conflict", None, msg)
        if self.loop.stop_all is None:
            self.loop.stop_all = self.rec.events[-1]
        return msg

    def tick_loop(self) -> RunOutcome:
        """Tick at the rate until the duration, a signal, a latched safety stop (held for
        ``stop_hold_s``) or a conflict; then zeros to every robot."""
        o, loop, stop = self.opts, self.loop, self.stop
        dt = 1.0 / o.rate_hz
        t_start = 0.0
        i = 0
        status, msg = "completed", ""
        stop_since = None
        next_writer_check = o.writer_check_s
        while True:
            target = t_start + i * dt
            if o.lockstep:
                failed = self.wait_frame(first=i == 0)
                if failed is not None:
                    status, msg = failed
                    break
            else:
                now = self.clock()
                if target > now:
                    time.sleep(target - now)
            now = self.clock()
            self.tick(now)
            i += 1
            if not o.lockstep and self.clock() - target > dt:  # fell behind: skip missed ticks
                i = int(math.floor((self.clock() - t_start) / dt)) + 1
            if now >= next_writer_check:
                next_writer_check = now + o.writer_check_s
                conflict = self.writer_conflict()
                if conflict is not None:
                    status, msg = "conflict", conflict
                    break
            if loop.stop_all is not None:
                stop_since = now if stop_since is None else stop_since
                if now - stop_since >= o.stop_hold_s:
                    status, msg = "safety_stop", loop.stop_all.message
                    break
            if stop.is_set():
                status, msg = "interrupted", stop.reason()
                break
            if o.duration is not None and now - t_start >= o.duration:
                msg = f"duration {o.duration:g} s reached"
                break
        self.send_zeros()
        log.info("controller stopped: %s %s", status, msg)
        return self.outcome(status, msg)

    def send_zeros(self) -> None:
        _send_zeros(self.io, self.loop, self.rec, self.clock)

    def shutdown(self, outcome: RunOutcome | None) -> None:
        """Close the transport; with ``record_dir`` write the recording and ``run.json``."""
        if self.io is not None:
            try:
                self.io.close()
            except Exception:  # noqa: BLE001
                pass
        o, rec = self.opts, self.rec
        if o.record_dir is None or outcome is None:
            return
        outcome.files = write_run(self.problem, rec, o.record_dir, self.loop, self.profile)
        run = {
            "status": outcome.status,
            "message": outcome.message,
            "exit_code": outcome.exit_code,
            "robots": self.names,
            "transport": self.transport,
            "rate_hz": o.rate_hz,
            "profile": self.profile.summary(),
            "safety_filter": None if o.safety_filter is None else o.safety_filter.summary(),
            "topics": {"pose": self.topics.pose, "cmd": self.topics.cmd},
            "lockstep": o.lockstep,
            "safety": dataclasses.asdict(self.loop.safety),
            "membership": None if o.membership is None else dataclasses.asdict(o.membership),
            "n_ticks": len(rec.ticks),
            "tick_lateness_s": _lateness(rec, o.rate_hz),
            "n_poses": len(rec.poses),
            "n_commands": len(rec.commands),
            "files": outcome.files,
        }
        _write_atomic(Path(o.record_dir) / "run.json", json.dumps(run, indent=2) + "\n")


def _lateness(rec: RunRecorder, rate_hz: float) -> dict | None:
    """How late the ticks ran against their grid [s] (median, 99th percentile, max): the
    measured jitter of a real-time run (0 in lock-step)."""
    if len(rec.ticks) < 2:
        return None
    t = np.array([tk[0] for tk in rec.ticks])
    late = t - np.round(t * rate_hz) / rate_hz
    late = np.abs(late)
    return {
        "median": float(np.median(late)),
        "p99": float(np.quantile(late, 0.99)),
        "max": float(late.max()),
    }


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def _preflight_gate(
    problem, profile, rate_hz, duration, safety, names, v0, safety_filter, force, stop, say,
    event, rec, membership=None,
) -> RunOutcome | None:  # fmt: skip
    """Run the pre-flight check; a refusal outcome on NO-GO (unless ``force``), else None."""
    from mobius_formation.robot.preflight import preflight

    horizon = problem.t_final if duration is None else min(float(duration), problem.t_final)
    lat = safety_filter.latency_s if safety_filter is not None else 0.0
    say(
        f"pre-flight check: simulating {horizon:g} s of the {rate_hz:g} Hz sampled loop"
        + (" with the safety filter" if safety_filter is not None else "")
        + " ..."
    )
    rep = preflight(
        problem,
        profile,
        rate_hz,
        horizon,
        safety,
        names,
        fleet_options=FleetOptions(cmd_latency_s=lat, cmd_timeout_s=1e9),
        v0=v0,
        safety_filter=safety_filter,
        cancel=stop.is_set,
        membership=membership,
    )
    if rep.summary.get("cancelled"):
        return RunOutcome(
            "interrupted", f"interrupted ({stop.reason()}) during the pre-flight", rec
        )
    if rep.ok:
        say("pre-flight: GO")
        return None
    fails = "; ".join(it.line() for it in rep.items if not it.ok)
    if not force:
        return RunOutcome(
            "refused",
            f"pre-flight NO-GO, refusing to start: {fails}. Fix the scenario, rate or limits, "
            "try --safety-filter, or --force to start anyway (the live safety layer stays on).",
            rec,
        )
    msg = (
        f"STARTING DESPITE A NO-GO PRE-FLIGHT (--force): {fails}. The live safety layer "
        "stays on and will stop all robots on its thresholds."
    )
    say("WARNING: " + msg)
    event("preflight_forced", None, msg)
    return None


def _send_zeros(io, loop: ControlLoop, rec: RunRecorder, clock, repeats: int = 5) -> None:
    """Zero twist to every robot, ``repeats`` times 20 ms apart, then wait for delivery."""
    v, w = loop.zero_commands()
    for _ in range(repeats):
        now = clock()
        for k in range(loop.n):
            try:
                io.publish(k, float(v[k]), float(w[k]))
                rec.command(now, k, 0.0, 0.0)
            except Exception as exc:  # noqa: BLE001 - keep trying the others
                log.error("robot %s: could not send the zero twist: %s", loop.names[k], exc)
        time.sleep(0.02)
    io.flush()


def write_run(
    problem: Problem,
    rec: RunRecorder,
    out_dir: str | Path,
    loop: ControlLoop,
    profile: RobotProfile,
) -> dict[str, str]:
    """Write the recording: ``bag/`` (MCAP), ``results/``, ``events.jsonl``."""
    from mobius_formation.results import write_results

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {"events": str(rec.write_events(out / "events.jsonl"))}
    bag = out / "bag"
    if bag.exists():
        import shutil

        shutil.rmtree(bag)
    try:
        files["bag"] = str(rec.write_bag(bag))
    except Exception as exc:  # noqa: BLE001 - a missing rosbags must not lose the results
        log.error("could not write the bag: %s", exc)
    try:
        res = run_to_result(problem, rec)
        write_results(res, out / "results", overwrite=True)
        files["results"] = str(out / "results")
    except ValueError as exc:
        log.error("could not convert the run to results: %s", exc)
    return files


@dataclass(frozen=True)
class Blackout:
    """No poses are published for ``robot`` from ``t0`` to ``t1`` [s after the first
    command] (to exercise the controller's watchdog)."""

    robot: str
    t0: float
    t1: float

    @classmethod
    def parse(cls, text: str) -> Blackout:
        """``"k2:5:8"``."""
        try:
            name, a, b = text.rsplit(":", 2)
            return cls(name, float(a), float(b))
        except ValueError:
            raise ValueError(f"blackout {text!r}: expected ROBOT:T0:T1, e.g. k2:5:8") from None


def run_fleet(
    problem: Problem,
    transport: str,
    names: list[str],
    topics: Topics,
    profile: RobotProfile,
    mocap_rate_hz: float = 100.0,
    physics_rate_hz: float = 400.0,
    options: FleetOptions | None = None,
    blackouts: list[Blackout] | None = None,
    duration: float | None = None,
    log_path: str | Path | None = None,
    invalid: list[Blackout] | None = None,
    stop: StopFlag | None = None,
    frame_id: str = "world",
    io_kwargs: dict | None = None,
    lockstep_rate_hz: float | None = None,
    kills: KillSchedule | None = None,
) -> dict:
    """Run the simulated fleet in real time: robots start at the scenario's initial poses, at
    rest, and follow the ``cmd_vel`` they receive; poses go out at ``mocap_rate_hz``.

    ``lockstep_rate_hz``: ROS 2 only, run lock-stepped with ``robots --lockstep`` instead of in
    real time: each frame (of ``1 / lockstep_rate_hz`` simulated seconds, the controller's
    rate) publishes the poses stamped with the simulated time, announces the frame once they
    are delivered, waits for one command per robot, then moves the robots.

    ``blackouts``: no poses for a robot in a window; ``invalid``: NaN poses (position and
    quaternion, as a motion-capture system sends for a lost body) in a window; ``kills``:
    robots that die (no poses, and they do not move) and come back
    (:class:`~.fleet.KillSchedule`; in lock-step switched per frame, as the pre-flight does per
    tick).

    Returns (and writes to ``log_path`` as JSON) a log: per robot the commands received
    (``[t, v, omega]``, ``t`` from the first command), the true trajectory at 10 Hz and the
    smallest geofence clearance [m].
    """
    stop = stop or StopFlag().install()
    init = problem.initial
    fleet = FleetModel(init.x, init.y, init.theta, profile, options)
    t0 = time.monotonic()
    first_cmd: list[float | None] = [None]
    cmds: list[list] = [[] for _ in names]
    lockstep = lockstep_rate_hz is not None
    if lockstep and transport not in LOCKSTEP_TRANSPORTS:
        raise ValueError(f"lockstep: only over {LOCKSTEP_TRANSPORTS}, not {transport!r}")

    def now() -> float:
        return fleet.t if lockstep else time.monotonic() - t0

    def on_cmd(k, v, w):
        t = now()
        if first_cmd[0] is None:
            first_cmd[0] = t
        if not (math.isfinite(v) and math.isfinite(w)):
            log.error("robot %s: received a non-finite twist (%s, %s); stopping it", names[k], v, w)
            v, w = 0.0, 0.0
        cmds[k].append([t - first_cmd[0], float(v), float(w)])
        fleet.command(k, v, w, fleet.t)

    kw = dict(io_kwargs or {})
    if lockstep:
        kw["lockstep"] = True
    io = open_fleet_io(transport, names, topics, on_cmd, frame_id=frame_id, **kw)
    geom = problem.geometry
    traj = []
    min_clear = [math.inf]
    hp = 1.0 / physics_rate_hz
    mocap_every = max(1, int(round(physics_rate_hz / mocap_rate_hz)))

    kills = kills or KillSchedule()

    def since_first() -> float | None:
        return None if first_cmd[0] is None else fleet.t - first_cmd[0]

    def publish_poses(stamp: float | None) -> list[int]:
        """One MoCap frame: poses of the robots not blacked out or killed (NaN in
        ``invalid``)."""
        tc = since_first()
        x, y, yaw, ok = fleet.measured()
        dead = kills.killed(names, tc)
        sent = []
        for k, name in enumerate(names):
            dark = dead[k] or any(
                b.robot == name and in_window(tc, b.t0, b.t1) for b in blackouts or []
            )
            nan = any(b.robot == name and in_window(tc, b.t0, b.t1) for b in invalid or [])
            if not ok[k] or dark:
                continue
            if nan:
                sec, ns = split_stamp(time.time() if stamp is None else stamp)
                io.publish_sample(k, PoseSample(sec, ns, frame_id, *([math.nan] * 7)))
            else:
                io.publish_pose(k, x[k], y[k], yaw[k], stamp)
            sent.append(k)
        return sent

    def physics(i: int) -> None:
        if not lockstep:  # lock-step: per frame (below)
            fleet.frozen = kills.killed(names, since_first())
        fleet.advance(hp)
        clr = geom.fence_clearance(fleet.x + 1j * fleet.y)
        min_clear[0] = min(min_clear[0], float(np.min(clr)))
        if i % max(1, int(physics_rate_hz / 10)) == 0:
            tc = None if first_cmd[0] is None else fleet.t - first_cmd[0]
            traj.append(
                [fleet.t, tc, fleet.x.tolist(), fleet.y.tolist(), fleet.yaw.tolist(),
                 fleet.v.tolist()]
            )  # fmt: skip

    i = 0
    try:
        if lockstep:
            sub = max(1, int(round(physics_rate_hz / lockstep_rate_hz)))
            hp = 1.0 / (lockstep_rate_hz * sub)
            while not stop.is_set():
                T = fleet.t
                fleet.frozen = kills.killed(names, since_first())
                sent = publish_poses(T)
                io.publish_frame(T, sent)
                base = [len(c) for c in cmds]
                t_pub = time.monotonic()
                while not stop.is_set():
                    io.poll()
                    if all(len(c) > b for c, b in zip(cmds, base, strict=True)):
                        break
                    if time.monotonic() - t_pub > (0.1 if first_cmd[0] is None else 1.0):
                        # no controller yet (or it missed the frame): announce it again
                        publish_poses(T)
                        io.publish_frame(T, sent)
                        t_pub = time.monotonic()
                    time.sleep(0.0002)
                for _ in range(sub):
                    i += 1
                    physics(i)
                if duration is not None and fleet.t >= duration:
                    break
        while not lockstep and not stop.is_set():
            target = i * hp
            lag = target - now()
            if lag > 0:
                time.sleep(lag)
            io.poll()
            i += 1
            physics(i)
            if i % mocap_every == 0:
                publish_poses(None)
            if duration is not None and fleet.t >= duration:
                break
    finally:
        io.poll()
        try:
            io.close()
        except Exception:  # noqa: BLE001
            pass
        out = {
            "robots": names,
            "commands": cmds,
            "trajectory": traj,
            "min_fence_clearance_m": min_clear[0],
            "first_command_t": first_cmd[0],
            "n_commands": [len(c) for c in cmds],
            "kills": [[r, t0, None if math.isinf(t1) else t1] for r, t0, t1 in kills.windows],
        }
        if log_path is not None:
            Path(log_path).write_text(json.dumps(out))
    return out
