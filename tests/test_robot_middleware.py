"""End to end over real middleware: the simulated fleet and the controller as separate
processes, over ROS 2 (Cyclone DDS, loopback only) and ROS 1 (rospy + rosmaster on loopback).

In CI (``CI=true``) missing middleware is a failure, never a silent skip.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

#: Real-time runs (ROS 2 without lock-step, ROS 1) depend on the machine's load: by default
#: they assert only what load cannot break (events, their order, zeros to a stopped robot,
#: the record); their timing windows, from the jitter measured in the run, are checked only
#: with MOBIUS_REALTIME_STRICT=1 (an idle machine).  The exact timing is tested lock-stepped.
STRICT_RT = os.environ.get("MOBIUS_REALTIME_STRICT") == "1"

ROOT = Path(__file__).resolve().parents[1]
ROS1_PY = ROOT / ".venv-ros1" / "bin" / "python"
CYCLONE_XML = ROOT / "config" / "cyclonedds-loopback.xml"
IN_CI = os.environ.get("CI", "").lower() == "true"
NAMES = ["k1", "k2", "k3", "k4"]


def _require(ok: bool, why: str) -> None:
    if not ok:
        if IN_CI:
            pytest.fail(f"middleware missing in CI: {why}")
        pytest.skip(why)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ros2_env():
    try:
        import cyclonedds  # noqa: F401
    except ImportError:
        _require(False, "cyclonedds is not installed (pip install -e '.[test]')")
    env = dict(os.environ)
    env["CYCLONEDDS_URI"] = CYCLONE_XML.as_uri()
    env["ROS_DOMAIN_ID"] = str(100 + os.getpid() % 100)  # private domain per test run
    return {"env": env, "python": sys.executable, "transport": "ros2"}


@pytest.fixture(scope="module")
def ros1_env(tmp_path_factory):
    _require(
        ROS1_PY.exists(),
        f"ROS 1 is not set up ({ROS1_PY} missing): rospy comes from Debian's packages, a "
        "system install; run `bash scripts/setup-ros.sh` once (as root or with sudo)",
    )
    _require(shutil.which("rosmaster") is not None, "rosmaster missing (python3-rosmaster)")
    r = subprocess.run(
        [str(ROS1_PY), "-c", "import rospy, geometry_msgs.msg"], capture_output=True, text=True
    )
    _require(r.returncode == 0, f"rospy does not import in .venv-ros1: {r.stderr[-300:]}")
    port = _free_port()
    home = tmp_path_factory.mktemp("roshome")
    env = dict(
        os.environ,
        ROS_MASTER_URI=f"http://127.0.0.1:{port}",
        ROS_IP="127.0.0.1",
        ROS_HOME=str(home),
        ROS_LOG_DIR=str(home / "log"),
    )
    env.pop("ROS_HOSTNAME", None)
    master = subprocess.Popen(
        ["rosmaster", "--core", "-p", str(port)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        stdin=subprocess.DEVNULL,
    )
    t_end = time.monotonic() + 20
    while time.monotonic() < t_end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                break
        time.sleep(0.1)
    else:
        master.terminate()
        pytest.fail("rosmaster did not start")
    yield {"env": env, "python": str(ROS1_PY), "transport": "ros1"}
    master.send_signal(signal.SIGTERM)  # SIGINT is ignored when it runs in background
    try:
        master.wait(10)
    except subprocess.TimeoutExpired:
        master.kill()


def _cli(mw, *args, log: Path) -> subprocess.Popen:
    cmd = [
        mw["python"],
        "-m",
        "mobius_formation.cli.core",
        *args,
        "--transport",
        mw["transport"],
        "--robots",
        ",".join(NAMES),
    ]
    return subprocess.Popen(
        cmd,
        env=mw["env"],
        cwd=ROOT,
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
    )


def _stop(proc: subprocess.Popen, sig=signal.SIGTERM, timeout=20) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def _events(rec: Path) -> list[dict]:
    return [json.loads(line) for line in (rec / "events.jsonl").read_text().splitlines()]


@pytest.fixture(params=["ros2", "ros1"])
def mw(request):
    return request.getfixturevalue(f"{request.param}_env")


def _mode(request):
    name = request.param
    mw = request.getfixturevalue(f"{name.split('-')[0]}_env")
    return {**mw, "lockstep": name.endswith("lockstep")}


@pytest.fixture(params=["ros2-lockstep", "ros2", "ros1"])
def mode(request):
    """Lock-stepped ROS 2 (the fleet's simulated clock: no wall-clock dependence, exact), and
    real-time smoke runs over ROS 2 and ROS 1."""
    return _mode(request)


@pytest.fixture(params=["ros2-lockstep", "ros1"])
def mode2(request):
    """Lock-stepped ROS 2 and real-time ROS 1 (no lock-step there)."""
    return _mode(request)


@pytest.mark.slow
def test_paper_experiment_over_middleware(mode, tmp_path):
    """Paper experiment over the middleware: the loop follows the pre-flight's sampled-data
    trajectory, V decreases, robots stay inside the geofence, and (as the pre-flight predicts
    for these gains at 50 Hz) the barrier-margin safety stop fires before the barrier is
    crossed, after which only zero twists are sent.

    Lock-stepped (ROS 2): the same trajectory as the virtual-time pre-flight to 1e-9 m and the
    same stop tick.  Real time (smoke test): the trajectory within a tolerance set from the
    jitter measured in this very run (``run.json`` ``tick_lateness_s``, the ticks' lateness
    against their 20 ms grid): 2 cm (pose age: MoCap at 100 Hz, seen 2 cm on an idle machine)
    plus the largest speed (0.6 m/s) times the largest lateness; the stop within 1.5 s."""
    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.config.scenario import load_scenario
    from mobius_formation.robot.preflight import preflight
    from mobius_formation.robot.record import read_bag

    lock = mode["lockstep"]
    problem = load_scenario("paper-experiment")
    pre = preflight(problem, KHEPERA4, 50.0, duration=25, names=NAMES)
    assert pre.safety_stop_at is not None
    rec = tmp_path / "rec"
    extra = ["--lockstep", "50"] if lock else []
    fleet = _cli(mode, "fleet-sim", "paper-experiment", *extra, "--log",
                 str(tmp_path / "fleet.json"), log=tmp_path / "fleet.out")  # fmt: skip
    try:
        ctl = _cli(
            mode,
            "robots",
            "paper-experiment",
            "--duration",
            "25",
            "--record",
            str(rec),
            "--wait",
            "60",
            "--force",  # pre-flight NO-GO at 50 Hz: start anyway, the live safety layer stops
            *(["--lockstep"] if lock else []),
            "-v",
            log=tmp_path / "ctl.out",
        )
        rc = ctl.wait(300)
    finally:
        _stop(fleet)
    out = (tmp_path / "ctl.out").read_text()
    assert rc == 3, out[-3000:]  # safety stop
    run = json.loads((rec / "run.json").read_text())
    assert run["status"] == "safety_stop" and "barrier margin" in run["message"]
    stop = [e for e in _events(rec) if e["kind"] == "stop_all"]
    assert len(stop) == 1
    log = json.loads((tmp_path / "fleet.json").read_text())
    assert log["min_fence_clearance_m"] > 0  # inside C' throughout
    a = pre.recorder.tick_arrays()
    traj = [r for r in log["trajectory"] if r[1] is not None]
    if lock:
        assert run["lockstep"] and run["tick_lateness_s"]["max"] < 1e-9
        assert abs(stop[0]["t"] - pre.safety_stop_at) < 1e-9, (stop[0], pre.safety_stop_at)
        n = 0
        for row in traj:
            i = int(round(row[1] * 50))
            if abs(row[1] - i / 50) < 1e-9 and row[1] <= pre.safety_stop_at:
                err = np.hypot(np.array(row[2]) - a["x"][i], np.array(row[3]) - a["y"][i]).max()
                assert err < 1e-9, (row[1], err)
                n += 1
        assert n > 150
        # the commands too, to rounding over the first 15 s (closer to the barrier the
        # controller's gain amplifies 1e-14 m differences)
        cmds = np.array(log["commands"][0])
        assert np.allclose(cmds[:750, 1], a["v_cmd"][:750, 0], rtol=0, atol=1e-10)
        assert np.allclose(cmds[:750, 2], a["omega_cmd"][:750, 0], rtol=0, atol=1e-10)
    elif STRICT_RT:
        assert abs(stop[0]["t"] - pre.safety_stop_at) < 1.5, (stop[0], pre.safety_stop_at)
        late = run["tick_lateness_s"]["max"]
        tol = 0.02 + 0.6 * late
        for T in (2.0, 3.5, 5.0):
            row = min(traj, key=lambda r: abs(r[1] - T))
            i = int(round(row[1] * 50))
            err = np.hypot(np.array(row[2]) - a["x"][i], np.array(row[3]) - a["y"][i]).max()
            assert err < tol, (T, err, tol, run["tick_lateness_s"])
    # after the stop only zeros reached the robots
    for k in range(4):
        after = [c for c in log["commands"][k] if c[0] > stop[0]["t"] + 0.2]
        assert after and all(c[1] == 0.0 and c[2] == 0.0 for c in after)
    # the bag holds the messages; the results reload (and plot, when plotting exists)
    msgs = read_bag(rec / "bag")
    n_ticks = len(log["commands"][0])
    for name in NAMES:
        assert len(msgs[f"/{name}/cmd_vel"]) >= n_ticks - 5
        assert len(msgs[f"/vrpn_client_node/{name}/pose"]) > 50 * stop[0]["t"]
    assert "/mobius_formation/events" in msgs
    from mobius_formation.results import load_results

    res = load_results(rec / "results")
    assert res.V[np.isfinite(res.V)][-1] < res.V[0]  # V decreased
    assert np.all(np.isfinite(res.x))
    try:
        import matplotlib

        matplotlib.use("Agg")
        from mobius_formation.plotting.figures import plot_result
    except ImportError:
        return
    plot_result(res, tmp_path / "fig")
    assert any((tmp_path / "fig").iterdir())


def test_blackout_lockstepped_exact_timing(ros2_env, tmp_path):
    """Lock-stepped pose blackout of k2 from 3 to 5 s: the watchdog fires at exactly the tick
    where its last pose (t = 2.98 s) becomes older than 0.2 s, and k2 resumes at the first
    tick with a pose again (5.00 s); the others run on; the run ends at its duration."""
    rec = tmp_path / "rec"
    fleet = _cli(ros2_env, "fleet-sim", "paper-experiment", "--lockstep", "50", "--blackout",
                 "k2:3:5", "--log", str(tmp_path / "fleet.json"),
                 log=tmp_path / "fleet.out")  # fmt: skip
    try:
        ctl = _cli(ros2_env, "robots", "paper-experiment", "--lockstep", "--force", "--duration",
                   "7", "--record", str(rec), "--wait", "60", log=tmp_path / "ctl.out")  # fmt: skip
        rc = ctl.wait(300)
    finally:
        _stop(fleet)
    assert rc == 0, (tmp_path / "ctl.out").read_text()[-3000:]
    ev = _events(rec)
    stale = [e for e in ev if e["kind"] == "pose_stale"]
    res = [e for e in ev if e["kind"] == "pose_resumed"]
    assert [e["robot"] for e in stale] == ["k2"] and [e["robot"] for e in res] == ["k2"]
    # last pose at the 2.98 s frame; stale once older than 0.2 s: the tick at 3.18 s or 3.20 s
    # (0.2 s exactly, up to the rounding of the simulated clock); poses again from the 5.00 s
    # frame (or 5.02 s by the same rounding)
    assert 3.18 - 1e-9 < stale[0]["t"] < 3.20 + 1e-9, stale
    assert 5.00 - 1e-9 < res[0]["t"] < 5.02 + 1e-9, res
    log = json.loads((tmp_path / "fleet.json").read_text())
    c = np.array(log["commands"][1])
    dark = (c[:, 0] > stale[0]["t"] - 1e-9) & (c[:, 0] < res[0]["t"] - 1e-9)
    assert 90 <= dark.sum() <= 92 and np.all(c[dark, 1:] == 0.0)
    assert np.all(c[(c[:, 0] > 3.0) & (c[:, 0] < 3.17), 1] > 0)
    assert np.all(c[(c[:, 0] > res[0]["t"] + 1e-9) & (c[:, 0] < 6.9), 1] > 0)


@pytest.mark.slow
def test_watchdog_and_shutdown_over_middleware(mw, tmp_path):
    """Real time (smoke test): poses of k2 stop for 2 s: k2 alone is stopped, then resumes; on
    SIGINT (ROS 2) or SIGTERM (ROS 1) every robot's last command is a zero twist and the record
    is complete."""
    rec = tmp_path / "rec"
    fleet = _cli(
        mw,
        "fleet-sim",
        "paper-experiment",
        "--blackout",
        "k2:3:5",
        "--log",
        str(tmp_path / "fleet.json"),
        log=tmp_path / "fleet.out",
    )
    try:
        ctl = _cli(
            mw,
            "robots",
            "paper-experiment",
            "--record",
            str(rec),
            "--wait",
            "60",
            "--force",
            "-v",
            log=tmp_path / "ctl.out",
        )
        # wait for the loop to run ~8 s (the fleet log only appears at exit: poll the output)
        t_end = time.monotonic() + 90
        started = None
        while time.monotonic() < t_end and ctl.poll() is None:
            if started is None and "controller running" in (tmp_path / "ctl.out").read_text():
                started = time.monotonic()
            if started is not None and time.monotonic() - started > 9.0:
                break
            time.sleep(0.2)
        assert ctl.poll() is None, (tmp_path / "ctl.out").read_text()[-3000:]
        sig = signal.SIGINT if mw["transport"] == "ros2" else signal.SIGTERM
        rc = _stop(ctl, sig)
        time.sleep(1.0)
    finally:
        _stop(fleet)
    out = (tmp_path / "ctl.out").read_text()
    assert rc == 0, out[-3000:]
    run = json.loads((rec / "run.json").read_text())
    assert run["status"] == "interrupted"
    ev = _events(rec)
    stale = [e for e in ev if e["kind"] == "pose_stale"]
    resumed = [e for e in ev if e["kind"] == "pose_resumed"]
    assert [e["robot"] for e in stale] == ["k2"] and [e["robot"] for e in resumed] == ["k2"]
    # real time: the window is set from the jitter measured in this run (tick lateness) plus
    # 0.1 s for MoCap period and delivery (the exact timing is tested lock-stepped)
    slack = 0.1 + run["tick_lateness_s"]["max"]
    assert 3.0 < stale[0]["t"] < resumed[0]["t"] and resumed[0]["t"] > 5.0, ev
    if STRICT_RT:
        assert stale[0]["t"] < 3.2 + slack and resumed[0]["t"] < 5.0 + slack, (ev, slack)
    assert not [e for e in ev if e["kind"] == "stop_all"]
    log = json.loads((tmp_path / "fleet.json").read_text())
    cmds = [np.array(c) for c in log["commands"]]
    # windows from the events (loop clock) and the measured jitter (the fleet's clock starts
    # at its first command)
    t_st, t_re = stale[0]["t"], resumed[0]["t"]
    dark = (cmds[1][:, 0] > t_st + slack) & (cmds[1][:, 0] < t_re - slack)
    assert np.all(cmds[1][dark, 1:] == 0.0)  # k2 stopped
    later = (cmds[1][:, 0] > t_re + 0.2 + slack) & (cmds[1][:, 0] < t_re + 2.5)
    assert np.all(cmds[1][later, 1] > 0)  # k2 resumed
    if STRICT_RT:
        assert dark.sum() > 30 and later.sum() > 30
    for k in (0, 2, 3):
        mid = (cmds[k][:, 0] > t_st + slack) & (cmds[k][:, 0] < t_re - slack)
        assert np.all(cmds[k][mid, 1] > 0)  # the others ran on
    for k in range(4):
        assert cmds[k][-1, 1] == 0.0 and cmds[k][-1, 2] == 0.0  # shutdown: zeros
        assert np.all(cmds[k][-5:, 1:] == 0.0)
    for c in cmds:
        assert np.all(np.isfinite(c))


# ---------------------------------------------------------------- faults a lab will hit


def _wait_for(path: Path, text: str, proc: subprocess.Popen, timeout: float = 90.0) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if path.exists() and text in path.read_text():
            return
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    raise AssertionError(f"{text!r} not seen: {path.read_text()[-3000:] if path.exists() else ''}")


def _run_json(rec: Path) -> dict:
    return json.loads((rec / "run.json").read_text())


def test_refuses_a_no_go_start(ros2_env, tmp_path):
    """`robots` runs the pre-flight itself: paper-experiment at 50 Hz without the filter is
    NO-GO, so it refuses (exit 1) before touching the middleware, naming the failed checks;
    run.json says so."""
    rec = tmp_path / "rec"
    p = _cli(ros2_env, "robots", "paper-experiment", "--record", str(rec), "--wait", "2",
             log=tmp_path / "out")  # fmt: skip
    rc = p.wait(120)
    out = (tmp_path / "out").read_text()
    assert rc == 1, out[-2000:]
    assert "NO-GO" in out and "CROSSED" in out and "--force" in out
    run = _run_json(rec)
    assert run["status"] == "refused" and run["n_commands"] == 0


@pytest.mark.slow
def test_interrupt_while_waiting_and_timeouts_name_topics(mw, tmp_path):
    """No robots: the wait reports progress without -v; Ctrl-C during the wait is exit 0
    'interrupted' (run.json written); a time-out is exit 4 naming the missing topics."""
    rec = tmp_path / "rec"
    p = _cli(mw, "robots", "paper-experiment", "--force", "--record", str(rec), "--wait", "60",
             log=tmp_path / "out")  # fmt: skip
    _wait_for(tmp_path / "out", "waiting for endpoints", p)
    rc = _stop(p, signal.SIGINT)
    out = (tmp_path / "out").read_text()
    assert rc == 0, out[-2000:]
    assert "interrupted" in out and "SIGINT" in out
    assert "no pose publisher on /vrpn_client_node/k1/pose (k1)" in out
    run = _run_json(rec)
    assert run["status"] == "interrupted" and run["exit_code"] == 0
    p = _cli(mw, "robots", "paper-experiment", "--force", "--record", str(rec), "--wait", "2",
             log=tmp_path / "out2")  # fmt: skip
    rc = p.wait(120)
    out = (tmp_path / "out2").read_text()
    assert rc == 4, out[-2000:]
    assert "no_poses: timed out after 2 s" in out
    assert "/vrpn_client_node/k4/pose (k4)" in out and "/k4/cmd_vel (k4)" in out
    assert _run_json(rec)["status"] == "no_poses"


def _dds(ros2_env, monkeypatch):
    """In-process Cyclone DDS on the test's private domain and loopback."""
    monkeypatch.setenv("CYCLONEDDS_URI", ros2_env["env"]["CYCLONEDDS_URI"])
    from cyclonedds.domain import DomainParticipant

    return DomainParticipant(int(ros2_env["env"]["ROS_DOMAIN_ID"]))


def test_missing_command_subscribers_is_its_own_status(ros2_env, tmp_path, monkeypatch):
    """Poses arrive but nobody subscribes to the commands: exit 5 'no_subscribers' naming the
    command topics (not 'no_poses')."""
    import threading

    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    from mobius_formation.robot.transports import PoseSample
    from mobius_formation.robot.transports.dds import DdsFleetIO
    from mobius_formation.robot.transports.ros2_types import PoseStamped_, ros2_topic

    dp = _dds(ros2_env, monkeypatch)
    fio = DdsFleetIO.__new__(DdsFleetIO)  # pose writers only, no command readers
    fio.dp, fio.frame_id = dp, "world"
    fio.writers = [
        DataWriter(dp, Topic(dp, ros2_topic(f"/vrpn_client_node/{n}/pose"), PoseStamped_))
        for n in NAMES
    ]
    done = threading.Event()

    def pump():
        while not done.is_set():
            for k in range(4):
                fio.publish_sample(k, PoseSample(1, 2, "world", 0.1 * k, 0, 0, 0, 0, 0, 1))
            time.sleep(0.05)

    th = threading.Thread(target=pump, daemon=True)
    th.start()
    try:
        p = _cli(ros2_env, "robots", "paper-experiment", "--force", "--wait", "4",
                 log=tmp_path / "out")  # fmt: skip
        rc = p.wait(120)
    finally:
        done.set()
        th.join()
    out = (tmp_path / "out").read_text()
    assert rc == 5, out[-2000:]
    assert "no_subscribers" in out and "no command subscriber on /k1/cmd_vel (k1)" in out
    assert "no pose publisher" not in out.splitlines()[-1]


@pytest.mark.slow
def test_nan_pose_stops_that_robot_over_middleware(mode2, tmp_path):
    """The fleet sends NaN poses (position and quaternion) for k2 from 2 to 3 s: k2 gets zero
    twists from the next tick (event pose_invalid, not the watchdog's pose_stale), the others
    run on, k2 resumes after; no NaN ever reaches a robot; the record holds the NaN poses.
    Lock-stepped (ROS 2) to the tick; real time (ROS 1) within the measured jitter."""
    from mobius_formation.robot.record import read_bag

    mw, lock = mode2, mode2["lockstep"]
    rec = tmp_path / "rec"
    fleet = _cli(mw, "fleet-sim", "paper-experiment", "--invalid-pose", "k2:2:3", "--log",
                 str(tmp_path / "fleet.json"), *(["--lockstep", "50"] if lock else []),
                 log=tmp_path / "fleet.out")  # fmt: skip
    try:
        ctl = _cli(mw, "robots", "paper-experiment", "--force", "--duration", "5", "--record",
                   str(rec), "--wait", "60", *(["--lockstep"] if lock else []),
                   log=tmp_path / "ctl.out")  # fmt: skip
        rc = ctl.wait(300)
        time.sleep(0.5)
    finally:
        _stop(fleet)
    out = (tmp_path / "ctl.out").read_text()
    assert rc == 0, out[-3000:]
    run = _run_json(rec)
    assert run["status"] == "completed"
    ev = _events(rec)
    inv = [e for e in ev if e["kind"] == "pose_invalid"]
    res = [e for e in ev if e["kind"] == "pose_resumed"]
    assert [e["robot"] for e in inv] == ["k2"] and [e["robot"] for e in res] == ["k2"], ev
    assert not [e for e in ev if e["kind"] in ("pose_stale", "stop_all")], ev
    # the first NaN frame is 2.00 s (2.02 s by the rounding of the simulated clock); real time:
    # the fleet's clock starts at its first command, plus the measured jitter
    slack = 0.02 + 1e-9 if lock else 0.1 + run["tick_lateness_s"]["max"]
    assert 2.0 - 1e-9 < inv[0]["t"] < res[0]["t"] and res[0]["t"] > 3.0 - 1e-9, ev
    if lock or STRICT_RT:
        assert inv[0]["t"] < 2.0 + slack and res[0]["t"] < 3.0 + slack, ev
    log = json.loads((tmp_path / "fleet.json").read_text())
    cmds = [np.array(c) for c in log["commands"]]
    dark = (cmds[1][:, 0] > inv[0]["t"] + 0.1) & (cmds[1][:, 0] < res[0]["t"] - 0.05)
    counts = lock or STRICT_RT  # how many ticks fall in a window depends on load in real time
    assert (dark.sum() > 30 or not counts) and np.all(cmds[1][dark, 1:] == 0.0)
    later = (cmds[1][:, 0] > res[0]["t"] + 0.2) & (cmds[1][:, 0] < 4.8)
    assert (later.sum() > 30 or not counts) and np.all(cmds[1][later, 1] > 0)
    for k in (0, 2, 3):
        mid = (cmds[k][:, 0] > 2.2) & (cmds[k][:, 0] < 2.8)
        assert (mid.sum() > 20 or not counts) and np.all(cmds[k][mid, 1] > 0)
    for c in cmds:
        assert np.all(np.isfinite(c)) and np.all(c[-5:, 1:] == 0.0)
    poses = read_bag(rec / "bag")["/vrpn_client_node/k2/pose"]
    nan = [m for _, m in poses if not np.isfinite(m.pose.position.x)]
    assert len(nan) >= 45 and all(not np.isfinite(m.pose.orientation.w) for m in nan)


def test_full_pose_recorded_bit_identical_over_dds(ros2_env, tmp_path, monkeypatch):
    """Poses with z, a tilted quaternion and integer stamps go over Cyclone DDS into the
    controller's transport and recorder; the bag holds them bit for bit."""
    from mobius_formation.robot.record import RunRecorder, read_bag
    from mobius_formation.robot.transports import PoseSample, default_topics
    from mobius_formation.robot.transports.dds import DdsControllerIO, DdsFleetIO

    monkeypatch.setenv("CYCLONEDDS_URI", ros2_env["env"]["CYCLONEDDS_URI"])
    dom = int(ros2_env["env"]["ROS_DOMAIN_ID"]) + 1
    tp = default_topics(NAMES)
    ctl = DdsControllerIO(NAMES, tp, domain=dom)
    fl = DdsFleetIO(NAMES, tp, lambda *a: None, domain=dom)
    try:
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end and min(ctl.matched()[0]) == 0:
            time.sleep(0.05)
        rng = np.random.default_rng(5)
        sent = []
        for i in range(40):
            s = PoseSample(1_765_432_100 + i, int(rng.integers(0, 10**9)), "mocap",
                           *rng.normal(size=7))  # fmt: skip
            sent.append((i % 4, s))
            fl.publish_sample(i % 4, s)
            time.sleep(0.002)
        rec = RunRecorder(NAMES, tp.pose, tp.cmd)
        got = []
        t_end = time.monotonic() + 10
        while len(got) < 40 and time.monotonic() < t_end:
            ctl.poll(time.monotonic, lambda k, t, s: (got.append((k, s)), rec.pose_sample(t, k, s)))
            time.sleep(0.01)
    finally:
        ctl.close()
        fl.close()
    assert sorted(got, key=lambda g: g[1].sec) == sent  # exact equality of every field
    msgs = read_bag(rec.write_bag(tmp_path / "bag"))
    for k, n in enumerate(NAMES):
        bag = [m for _, m in msgs[tp.pose[n]]]
        exp = [s for kk, s in sent if kk == k]
        assert [(m.header.stamp.sec, m.header.stamp.nanosec) for m in bag] == [
            (s.sec, s.nanosec) for s in exp
        ]
        for m, s in zip(bag, exp, strict=True):
            vals = (m.pose.position.x, m.pose.position.y, m.pose.position.z,
                    m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                    m.pose.orientation.w)  # fmt: skip
            assert np.array(vals).tobytes() == np.array(s[3:]).tobytes()


@pytest.mark.slow
def test_second_controller_is_refused_and_a_rogue_writer_stops_all(ros2_env, tmp_path, monkeypatch):
    """Controller A runs; a second controller B refuses to start (exit 6, naming the command
    topics) and A runs on; then another writer appears on /k3/cmd_vel: A stops all robots with
    a 'conflict' event naming it (exit 6); the robots' last commands are zeros; A's record is
    complete."""
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    from mobius_formation.robot.transports.ros2_types import Twist_, Vector3_, ros2_topic

    mw = ros2_env
    ra, rb = tmp_path / "ra", tmp_path / "rb"
    # the robots' poses go dark after 0.5 s: A keeps running (robots stopped by its watchdog)
    # however long the second controller takes to start on a loaded machine
    dark = [a for n in NAMES for a in ("--blackout", f"{n}:0.5:1000")]
    fleet = _cli(mw, "fleet-sim", "paper-experiment", "--log", str(tmp_path / "fleet.json"),
                 *dark, log=tmp_path / "fleet.out")  # fmt: skip
    dp = None
    try:
        a = _cli(mw, "robots", "paper-experiment", "--force", "--record", str(ra), "--wait", "60",
                 log=tmp_path / "a.out")  # fmt: skip
        _wait_for(tmp_path / "a.out", "controller running", a)
        b = _cli(mw, "robots", "paper-experiment", "--duration", "1", "--record", str(rb),
                 "--wait", "60", log=tmp_path / "b.out")  # fmt: skip
        rcb = b.wait(120)
        outb = (tmp_path / "b.out").read_text()
        assert rcb == 6, outb[-2000:]
        assert "Refusing to start" in outb and "/k1/cmd_vel" in outb and "/k4/cmd_vel" in outb
        assert _run_json(rb)["status"] == "conflict" and _run_json(rb)["n_commands"] == 0
        time.sleep(1.5)
        assert a.poll() is None, (tmp_path / "a.out").read_text()[-2000:]
        dp = _dds(mw, monkeypatch)
        rogue = DataWriter(dp, Topic(dp, ros2_topic("/k3/cmd_vel"), Twist_))
        t_end = time.monotonic() + 60  # a rogue controller publishes at 20 Hz until A stops
        while a.poll() is None and time.monotonic() < t_end:
            rogue.write(Twist_(linear=Vector3_(0.05, 0.0, 0.0), angular=Vector3_(0.0, 0.0, 0.0)))
            time.sleep(0.05)
        del rogue
        rca = a.wait(30)
        time.sleep(1.0)
    finally:
        if dp is not None:
            del dp
        _stop(fleet)
    outa = (tmp_path / "a.out").read_text()
    assert rca == 6, outa[-2000:]
    run = _run_json(ra)
    assert run["status"] == "conflict" and "/k3/cmd_vel" in run["message"]
    assert "while running" in run["message"]
    assert [e for e in _events(ra) if e["kind"] == "conflict"]
    log = json.loads((tmp_path / "fleet.json").read_text())
    for k in (0, 1, 3):
        assert np.all(np.array(log["commands"][k])[-5:, 1:] == 0.0)
    # k3 also got the rogue's twists (which this controller cannot stop): A's are zeros
    c3 = np.array(log["commands"][2])
    late = c3[c3[:, 0] > 1.0, 1:]
    assert np.all((late == 0.0).all(axis=1) | np.isclose(late, [0.05, 0.0]).all(axis=1))
    assert (ra / "bag").exists() and (ra / "results").exists()
