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
from mobius_formation.robot.fleet import FleetModel, FleetOptions
from mobius_formation.robot.loop import ControlLoop, InfeasibleStartError, LoopEvent, SafetyConfig
from mobius_formation.robot.record import RunRecorder, run_to_result
from mobius_formation.robot.safety_filter import SafetyFilter
from mobius_formation.robot.transports import (
    PoseSample,
    Topics,
    open_controller_io,
    open_fleet_io,
    split_stamp,
)

__all__ = ["RunOutcome", "run_controller", "run_fleet", "StopFlag", "Blackout", "EXIT_CODES"]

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


def run_controller(
    problem: Problem,
    transport: str,
    names: list[str],
    topics: Topics,
    profile: RobotProfile,
    rate_hz: float = 50.0,
    safety: SafetyConfig | None = None,
    duration: float | None = None,
    record_dir: str | Path | None = None,
    wait_timeout_s: float = 30.0,
    stop: StopFlag | None = None,
    stop_hold_s: float = 1.0,
    frame_id: str = "world",
    v0=None,
    io_kwargs: dict | None = None,
    on_start=None,
    safety_filter: SafetyFilter | None = None,
    preflight_check: bool = True,
    force: bool = False,
    on_progress=None,
    writer_check_s: float = 1.0,
    lockstep: bool = False,
) -> RunOutcome:
    """Run the sampled-data controller in real time over ``transport``.

    Parameters
    ----------
    problem : Problem
    transport : {"ros2", "ros1"}
    names : list of str
        Robot names, agent order.
    topics : Topics
    profile : RobotProfile
    rate_hz : float
        Loop rate [Hz].
    safety : SafetyConfig or None
    duration : float or None
        Stop after this long [s] (``None``: until a signal or a safety stop).
    record_dir : path or None
        Write ``bag/`` (rosbag2, MCAP), ``results/`` (the project's results format),
        ``events.jsonl`` and ``run.json`` there (``run.json`` however the run ends).
    wait_timeout_s : float
        How long to wait for matched endpoints and first poses [s].
    stop : StopFlag or None
        Installed on SIGINT/SIGTERM if not given.
    stop_hold_s : float
        After a latched safety stop, keep sending zeros this long [s], then return.
    v0 : array_like or None
        Initial speed state [m/s] (default: the scenario's ``v``).
    on_start : callable or None
        Called with a message when the loop starts ticking (after the start checks).
    safety_filter : SafetyFilter or None
        The sampled-data safety filter (:mod:`.safety_filter`).
    preflight_check : bool
        Run :func:`~.preflight.preflight` (with the same rate, limits, safety thresholds,
        filter and latency) before connecting, over ``duration`` (or the scenario's
        ``t_final``).
    force : bool
        Start even if the pre-flight check says NO-GO (a loud warning and an event
        ``preflight_forced``; the live safety layer stays on).
    on_progress : callable or None
        Called with a message about every 2 s while waiting and for the pre-flight verdict.
    writer_check_s : float
        How often [s] to look for another writer on the command topics while running.
    lockstep : bool
        ROS 2 only, against ``fleet-sim --lockstep``: the loop runs on the simulated fleet's
        clock, one tick per frame it announces (after its poses are delivered), and the fleet
        waits for the commands: a run that does not depend on wall-clock timing (CI).

    Returns
    -------
    RunOutcome
    """
    stop = stop or StopFlag().install()
    loop = ControlLoop(problem, names, profile, rate_hz, safety, v0=v0, safety_filter=safety_filter)
    if lockstep and transport != "ros2":
        raise ValueError(f"lockstep: only over ros2 (Cyclone DDS), not {transport!r}")
    sim_now: list[float | None] = [None]  # lock-step: simulated time of the newest frame
    origin = [0.0 if lockstep else time.monotonic()]
    wall0 = time.time()
    say = on_progress or (lambda m: log.info("%s", m))

    def clock() -> float:
        if lockstep:
            return (sim_now[0] or 0.0) - origin[0]
        return time.monotonic() - origin[0]

    frame_robots: list[list[int]] = [[]]

    def new_frame() -> bool:
        """Lock-step: take the newest frame; True if it is the first or a later one."""
        fr = io.next_frame()
        if fr is not None and (sim_now[0] is None or fr[0] > sim_now[0] + 1e-12):
            sim_now[0], frame_robots[0] = fr
            return True
        return False

    def frame_complete() -> bool:
        """Lock-step: the poses of the current frame have arrived for the robots it lists."""
        io.poll(clock, on_pose)
        return all(io.stamp[k] == sim_now[0] for k in frame_robots[0])

    rec = RunRecorder(names, topics.pose, topics.cmd, frame_id=frame_id, wall0=wall0)

    def event(kind: str, robot: str | None, message: str) -> None:
        ev = LoopEvent(max(clock(), 0.0) if loop._t_last is not None else 0.0, kind, robot, message)
        loop.events.append(ev)
        rec.events.append(ev)
        (log.error if kind in ("preflight_forced", "stop_all", "conflict") else log.warning)(
            "%s: %s", kind, message
        )

    outcome: RunOutcome | None = None
    io = None
    sent_any = [False]
    try:
        if preflight_check:
            outcome = _preflight_gate(
                problem, profile, rate_hz, duration, safety, names, v0, safety_filter, force,
                stop, say, event, rec,
            )  # fmt: skip
            if outcome is not None:
                return outcome
        kw = dict(io_kwargs or {})
        if lockstep:
            kw["lockstep"] = True
        io = open_controller_io(transport, names, topics, **kw)
        if transport == "ros1":
            io.clock = clock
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

        ok = _wait(
            endpoints_ok,
            wait_timeout_s,
            stop,
            progress=lambda el: say(
                f"waiting for endpoints ({el:.0f} of {wait_timeout_s:g} s): {missing_text()}"
            ),
        )
        if others:
            msg = _conflict_message(others, "before the start")
            event("conflict", None, msg + " Refusing to start.")
            outcome = RunOutcome("conflict", msg + " Refusing to start.", rec)
            return outcome
        pubs, subs = io.matched()
        log.info("matched pose publishers %s, command subscribers %s", pubs, subs)
        if stop.is_set():
            outcome = RunOutcome(
                "interrupted",
                f"interrupted ({stop.reason()}) while waiting for endpoints: {missing_text()}",
                rec,
            )
            return outcome
        if not ok:
            status = "no_poses" if any(p == 0 for p in pubs) else "no_subscribers"
            outcome = RunOutcome(
                status, f"timed out after {wait_timeout_s:g} s: {missing_text()}", rec
            )
            return outcome

        def on_pose(k, t, sample):
            rec.pose_sample(t, k, sample)

        def have_all() -> bool:
            if lockstep:
                new_frame()
            io.poll(clock, on_pose)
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
            wait_timeout_s,
            stop,
            0.01,
            progress=lambda el: say(
                f"waiting for first poses ({el:.0f} of {wait_timeout_s:g} s): {no_pose_text()}"
            ),
        )
        if stop.is_set():
            outcome = RunOutcome(
                "interrupted",
                f"interrupted ({stop.reason()}) while waiting for poses: {no_pose_text()}",
                rec,
            )
            return outcome
        if not got:
            outcome = RunOutcome(
                "no_poses", f"timed out after {wait_timeout_s:g} s: {no_pose_text()}", rec
            )
            return outcome
        others = io.other_command_writers()
        if others:
            msg = _conflict_message(others, "before the start") + " Refusing to start."
            event("conflict", None, msg)
            outcome = RunOutcome("conflict", msg, rec)
            return outcome
        try:
            loop.check_start(io.x, io.y, io.yaw)
        except InfeasibleStartError as exc:
            log.error("%s", exc)
            outcome = RunOutcome("refused", str(exc), rec)
            _send_zeros(io, loop, rec, clock)
            return outcome
        if lockstep:  # the first tick is at the newest frame (the fleet waits for it)
            if sim_now[0] is None and not _wait(new_frame, wait_timeout_s, stop, 0.001):
                outcome = RunOutcome(
                    "interrupted" if stop.is_set() else "no_poses",
                    f"lock-step: no new frame from the fleet within {wait_timeout_s:g} s",
                    rec,
                )
                return outcome
        # loop time 0 = first tick: shift the clock and what was stamped with it
        shift = clock()
        origin[0] += shift
        rec.wall0 = wall0 + shift
        io.t_rx = io.t_rx - shift
        rec.poses = [(t - shift, *rest) for t, *rest in rec.poses]
        t_start = 0.0
        if on_start is not None:
            on_start(
                f"controller running: {len(names)} robots at {rate_hz:g} Hz over {transport}"
                + (" with the safety filter" if safety_filter is not None else "")
            )
        dt = 1.0 / rate_hz
        i = 0
        status, msg = "completed", ""
        stop_since = None
        next_writer_check = writer_check_s
        while True:
            target = t_start + i * dt
            if lockstep:
                if i > 0 and not _wait(new_frame, wait_timeout_s, stop, 0.0005):
                    status = "interrupted" if stop.is_set() else "error"
                    msg = (
                        stop.reason()
                        if stop.is_set()
                        else f"lock-step: no frame from the fleet for {wait_timeout_s:g} s"
                    )
                    break
                if not _wait(frame_complete, wait_timeout_s, stop, 0.0002):
                    status = "interrupted" if stop.is_set() else "error"
                    msg = stop.reason() if stop.is_set() else "lock-step: poses of a frame missing"
                    break
            else:
                now = clock()
                if target > now:
                    time.sleep(target - now)
            now = clock()
            io.poll(clock, on_pose)
            out = loop.step(now, io.x, io.y, io.yaw, io.t_rx)
            rec.tick(out, io.x, io.y, io.yaw)
            for k in range(len(names)):
                io.publish(k, float(out.v[k]), float(out.omega[k]))
                rec.command(now, k, float(out.v[k]), float(out.omega[k]))
            sent_any[0] = True
            i += 1
            if not lockstep and clock() - target > dt:  # fell behind: skip missed ticks
                i = int(math.floor((clock() - t_start) / dt)) + 1
            if now >= next_writer_check:
                next_writer_check = now + writer_check_s
                # DDS: writers that actually publish (a controller that starts, sees this one
                # and refuses does not stop this one); ROS 1: registered publishers
                others = getattr(io, "other_command_publishers", io.other_command_writers)()
                if others:
                    msg = _conflict_message(others, "while running") + " All robots stopped."
                    event("conflict", None, msg)
                    if loop.stop_all is None:
                        loop.stop_all = rec.events[-1]
                    status = "conflict"
                    break
            if loop.stop_all is not None:
                stop_since = now if stop_since is None else stop_since
                if now - stop_since >= stop_hold_s:
                    status, msg = "safety_stop", loop.stop_all.message
                    break
            if stop.is_set():
                status = "interrupted"
                msg = stop.reason()
                break
            if duration is not None and now - t_start >= duration:
                msg = f"duration {duration:g} s reached"
                break
        _send_zeros(io, loop, rec, clock)
        log.info("controller stopped: %s %s", status, msg)
        outcome = RunOutcome(status, msg, rec)
        return outcome
    except BaseException as exc:
        if outcome is None:
            outcome = RunOutcome("error", f"{type(exc).__name__}: {exc}", rec)
        if io is not None and sent_any[0]:
            try:
                _send_zeros(io, loop, rec, clock)
            except Exception as exc2:  # noqa: BLE001
                log.error("could not send the zero twists: %s", exc2)
        raise
    finally:
        if io is not None:
            try:
                io.close()
            except Exception:  # noqa: BLE001
                pass
        if record_dir is not None and outcome is not None:
            outcome.files = write_run(problem, rec, record_dir, loop, profile)
            run = {
                "status": outcome.status,
                "message": outcome.message,
                "exit_code": outcome.exit_code,
                "robots": names,
                "transport": transport,
                "rate_hz": rate_hz,
                "profile": profile.summary(),
                "safety_filter": None if safety_filter is None else safety_filter.summary(),
                "topics": {"pose": topics.pose, "cmd": topics.cmd},
                "lockstep": lockstep,
                "n_ticks": len(rec.ticks),
                "tick_lateness_s": _lateness(rec, rate_hz),
                "n_poses": len(rec.poses),
                "n_commands": len(rec.commands),
                "files": outcome.files,
            }
            _write_atomic(Path(record_dir) / "run.json", json.dumps(run, indent=2) + "\n")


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
    event, rec,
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
) -> dict:
    """Run the simulated fleet in real time: robots start at the scenario's initial poses, at
    rest, and follow the ``cmd_vel`` they receive; poses go out at ``mocap_rate_hz``.

    ``lockstep_rate_hz``: ROS 2 only, run lock-stepped with ``robots --lockstep`` instead of in
    real time: each frame (of ``1 / lockstep_rate_hz`` simulated seconds, the controller's
    rate) publishes the poses stamped with the simulated time, announces the frame once they
    are delivered, waits for one command per robot, then moves the robots.

    ``blackouts``: no poses for a robot in a window; ``invalid``: NaN poses (position and
    quaternion, as a motion-capture system sends for a lost body) in a window.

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
    if lockstep and transport != "ros2":
        raise ValueError(f"lockstep: only over ros2 (Cyclone DDS), not {transport!r}")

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

    def publish_poses(stamp: float | None) -> list[int]:
        """One MoCap frame: poses of the robots not blacked out (NaN in ``invalid``)."""
        tc = None if first_cmd[0] is None else fleet.t - first_cmd[0]
        x, y, yaw, ok = fleet.measured()
        sent = []
        for k, name in enumerate(names):
            dark = tc is not None and any(
                b.robot == name and b.t0 <= tc < b.t1 for b in blackouts or []
            )
            nan = tc is not None and any(
                b.robot == name and b.t0 <= tc < b.t1 for b in invalid or []
            )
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
        }
        if log_path is not None:
            Path(log_path).write_text(json.dumps(out))
    return out
