"""Real-time runs: the controller against robots (or the simulated fleet), and the fleet node.

:func:`run_controller` waits for matched publishers/subscribers and for a first pose of every
robot, refuses infeasible starts, then ticks :class:`~.loop.ControlLoop` at its rate on the
monotonic clock, publishing ``Twist`` and recording everything.  On SIGINT/SIGTERM, at the end
of ``duration`` or after a latched safety stop, it sends zero twists to every robot (several
times, then waits for delivery) before returning.  :func:`run_fleet` is the simulated fleet.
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

from ..problem import Problem
from .fleet import FleetModel, FleetOptions
from .loop import ControlLoop, InfeasibleStartError, SafetyConfig
from .profiles import RobotProfile
from .record import RunRecorder, run_to_result
from .transports import Topics, open_controller_io, open_fleet_io

__all__ = ["RunOutcome", "run_controller", "run_fleet", "StopFlag", "Blackout"]

log = logging.getLogger("mobius_formation.robot")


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


@dataclass
class RunOutcome:
    """How a controller run ended.

    ``status``: ``"completed"`` (duration reached), ``"interrupted"`` (signal),
    ``"safety_stop"``, ``"refused"`` (infeasible start) or ``"no_poses"``.
    """

    status: str
    message: str
    recorder: RunRecorder
    files: dict[str, str] = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        return {"completed": 0, "interrupted": 0, "safety_stop": 3, "refused": 1, "no_poses": 4}[
            self.status
        ]


def _wait(pred, timeout: float, stop: StopFlag, period: float = 0.05) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        if stop.is_set():
            return False
        time.sleep(period)
    return pred()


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
        ``events.jsonl`` and ``run.json`` there.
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

    Returns
    -------
    RunOutcome
    """
    stop = stop or StopFlag().install()
    loop = ControlLoop(problem, names, profile, rate_hz, safety, v0=v0)
    origin = [time.monotonic()]
    wall0 = time.time()

    def clock() -> float:
        return time.monotonic() - origin[0]

    rec = RunRecorder(names, topics.pose, topics.cmd, frame_id=frame_id, wall0=wall0)
    io = open_controller_io(transport, names, topics, **(io_kwargs or {}))
    if transport == "ros1":
        io.clock = clock
    outcome: RunOutcome
    try:
        ok = _wait(
            lambda: all(a > 0 for a in io.matched()[0]) and all(b > 0 for b in io.matched()[1]),
            wait_timeout_s,
            stop,
        )
        pubs, subs = io.matched()
        log.info("matched pose publishers %s, command subscribers %s", pubs, subs)
        if not ok:
            missing = [
                f"{n} (pose publishers {p}, cmd subscribers {s})"
                for n, p, s in zip(names, pubs, subs, strict=True)
                if p == 0 or s == 0
            ]
            return RunOutcome(
                "no_poses",
                "no matched endpoints within "
                f"{wait_timeout_s:g} s for robots: {', '.join(missing)}",
                rec,
            )

        def on_pose(k, t, stamp, x, y, yaw):
            rec.pose(t, k, stamp, x, y, yaw)

        def have_all() -> bool:
            io.poll(clock, on_pose)
            return bool(np.all(np.isfinite(io.t_rx)))

        if not _wait(have_all, wait_timeout_s, stop, 0.01):
            missing = [n for n, t in zip(names, io.t_rx, strict=True) if not np.isfinite(t)]
            return RunOutcome(
                "no_poses",
                f"no pose within {wait_timeout_s:g} s from robots: {', '.join(missing)}",
                rec,
            )
        try:
            loop.check_start(io.x, io.y, io.yaw)
        except InfeasibleStartError as exc:
            log.error("%s", exc)
            outcome = RunOutcome("refused", str(exc), rec)
            _send_zeros(io, loop, rec, clock)
            return outcome
        # loop time 0 = first tick: shift the clock and what was stamped with it
        shift = clock()
        origin[0] += shift
        rec.wall0 = wall0 + shift
        io.t_rx = io.t_rx - shift
        rec.poses = [(t - shift, *rest) for t, *rest in rec.poses]
        t_start = 0.0
        if on_start is not None:
            on_start(f"controller running: {len(names)} robots at {rate_hz:g} Hz over {transport}")
        dt = 1.0 / rate_hz
        i = 0
        status, msg = "completed", ""
        stop_since = None
        while True:
            target = t_start + i * dt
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
            i += 1
            if clock() - target > dt:  # fell behind: skip missed ticks, keep the grid
                i = int(math.floor((clock() - t_start) / dt)) + 1
            if loop.stop_all is not None:
                stop_since = now if stop_since is None else stop_since
                if now - stop_since >= stop_hold_s:
                    status, msg = "safety_stop", loop.stop_all.message
                    break
            if stop.is_set():
                status = "interrupted"
                msg = f"signal {stop.signal}" if stop.signal else "stop requested"
                break
            if duration is not None and now - t_start >= duration:
                msg = f"duration {duration:g} s reached"
                break
        _send_zeros(io, loop, rec, clock)
        log.info("controller stopped: %s %s", status, msg)
        outcome = RunOutcome(status, msg, rec)
        return outcome
    finally:
        try:
            io.close()
        except Exception:  # noqa: BLE001
            pass
        if record_dir is not None:
            files = write_run(problem, rec, record_dir, loop, profile)
            if "outcome" in locals():
                outcome.files = files
                (Path(record_dir) / "run.json").write_text(
                    json.dumps(
                        {
                            "status": outcome.status,
                            "message": outcome.message,
                            "robots": names,
                            "transport": transport,
                            "rate_hz": rate_hz,
                            "profile": profile.summary(),
                            "topics": {"pose": topics.pose, "cmd": topics.cmd},
                            "files": files,
                        },
                        indent=2,
                    )
                    + "\n"
                )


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
    from ..results import write_results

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
    stop: StopFlag | None = None,
    frame_id: str = "world",
    io_kwargs: dict | None = None,
) -> dict:
    """Run the simulated fleet in real time: robots start at the scenario's initial poses, at
    rest, and follow the ``cmd_vel`` they receive; poses go out at ``mocap_rate_hz``.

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

    def now() -> float:
        return time.monotonic() - t0

    def on_cmd(k, v, w):
        t = now()
        if first_cmd[0] is None:
            first_cmd[0] = t
        if not (math.isfinite(v) and math.isfinite(w)):
            log.error("robot %s: received a non-finite twist (%s, %s); stopping it", names[k], v, w)
            v, w = 0.0, 0.0
        cmds[k].append([t - first_cmd[0], float(v), float(w)])
        fleet.command(k, v, w, fleet.t)

    io = open_fleet_io(transport, names, topics, on_cmd, frame_id=frame_id, **(io_kwargs or {}))
    geom = problem.geometry
    traj = []
    min_clear = math.inf
    hp = 1.0 / physics_rate_hz
    mocap_every = max(1, int(round(physics_rate_hz / mocap_rate_hz)))
    i = 0
    try:
        while not stop.is_set():
            target = i * hp
            lag = target - now()
            if lag > 0:
                time.sleep(lag)
            io.poll()
            fleet.advance(hp)
            i += 1
            clr = geom.fence_clearance(fleet.x + 1j * fleet.y)
            min_clear = min(min_clear, float(np.min(clr)))
            tc = None if first_cmd[0] is None else fleet.t - first_cmd[0]
            if i % mocap_every == 0:
                x, y, yaw, ok = fleet.measured()
                for k, name in enumerate(names):
                    dark = tc is not None and any(
                        b.robot == name and b.t0 <= tc < b.t1 for b in blackouts or []
                    )
                    if ok[k] and not dark:
                        io.publish_pose(k, x[k], y[k], yaw[k])
            if i % int(physics_rate_hz / 10) == 0:
                traj.append(
                    [
                        fleet.t,
                        tc,
                        fleet.x.tolist(),
                        fleet.y.tolist(),
                        fleet.yaw.tolist(),
                        fleet.v.tolist(),
                    ]
                )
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
            "min_fence_clearance_m": min_clear,
            "first_command_t": first_cmd[0],
            "n_commands": [len(c) for c in cmds],
        }
        if log_path is not None:
            Path(log_path).write_text(json.dumps(out))
    return out
