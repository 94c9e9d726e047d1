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
    _require(ROS1_PY.exists(), f"{ROS1_PY} missing (run scripts/setup-ros.sh)")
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
        "mobius_formation.cli",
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


def test_paper_experiment_over_middleware(mw, tmp_path):
    """Paper experiment, real time: the loop follows the same sampled-data trajectory as the
    pre-flight simulation, the Lyapunov function decreases, robots stay inside the geofence,
    and (as the pre-flight predicts for these gains at 50 Hz) the barrier-margin safety stop
    fires before the barrier is crossed, after which only zero twists are sent."""
    from mobius_formation.robot.preflight import preflight
    from mobius_formation.robot.profiles import KHEPERA4
    from mobius_formation.robot.record import read_bag
    from mobius_formation.scenario import load_scenario

    problem = load_scenario("paper-experiment")
    pre = preflight(problem, KHEPERA4, 50.0, duration=25, names=NAMES)
    assert pre.safety_stop_at is not None
    rec = tmp_path / "rec"
    fleet = _cli(
        mw,
        "fleet-sim",
        "paper-experiment",
        "--log",
        str(tmp_path / "fleet.json"),
        log=tmp_path / "fleet.out",
    )
    try:
        ctl = _cli(
            mw,
            "robots",
            "paper-experiment",
            "--duration",
            "25",
            "--record",
            str(rec),
            "--wait",
            "60",
            "--force",  # pre-flight NO-GO at 50 Hz: start anyway, the live safety layer stops
            "-v",
            log=tmp_path / "ctl.out",
        )
        rc = ctl.wait(120)
    finally:
        _stop(fleet)
    out = (tmp_path / "ctl.out").read_text()
    assert rc == 3, out[-3000:]  # safety stop
    run = json.loads((rec / "run.json").read_text())
    assert run["status"] == "safety_stop" and "barrier margin" in run["message"]
    stop = [e for e in _events(rec) if e["kind"] == "stop_all"]
    assert len(stop) == 1
    assert abs(stop[0]["t"] - pre.safety_stop_at) < 1.5, (stop[0], pre.safety_stop_at)
    log = json.loads((tmp_path / "fleet.json").read_text())
    assert log["min_fence_clearance_m"] > 0  # inside C' throughout
    # trajectory matches the virtual-time run of the same loop over the first seconds (later,
    # real-time jitter and pose age, amplified near the barrier, separate them by centimetres)
    a = pre.recorder.tick_arrays()
    traj = [r for r in log["trajectory"] if r[1] is not None]
    for T in (2.0, 3.5, 5.0):
        row = min(traj, key=lambda r: abs(r[1] - T))
        i = int(round(row[1] * 50))
        err = np.hypot(np.array(row[2]) - a["x"][i], np.array(row[3]) - a["y"][i]).max()
        # 2 cm on an idle machine; real-time scheduling under load (2 shared cores) has been
        # seen to shift the start by ~0.2 s, i.e. ~7 cm at these speeds
        assert err < 0.1, (T, err)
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
        from mobius_formation.plotting import plot_result
    except ImportError:
        return
    plot_result(res, tmp_path / "fig")
    assert any((tmp_path / "fig").iterdir())


def test_watchdog_and_shutdown_over_middleware(mw, tmp_path):
    """Poses of k2 stop for 2 s: k2 alone is stopped, then resumes; on SIGINT (ROS 2) or
    SIGTERM (ROS 1) every robot's last command is a zero twist."""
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
    assert 3.0 < stale[0]["t"] < 3.6 and 5.0 < resumed[0]["t"] < 5.6, ev
    assert not [e for e in ev if e["kind"] == "stop_all"]
    log = json.loads((tmp_path / "fleet.json").read_text())
    cmds = [np.array(c) for c in log["commands"]]
    dark = (cmds[1][:, 0] > 3.5) & (cmds[1][:, 0] < 4.9)
    assert dark.sum() > 40 and np.all(cmds[1][dark, 1:] == 0.0)  # k2 stopped
    later = (cmds[1][:, 0] > 5.8) & (cmds[1][:, 0] < 8.0)
    assert later.sum() > 40 and np.all(cmds[1][later, 1] > 0)  # k2 resumed
    for k in (0, 2, 3):
        mid = (cmds[k][:, 0] > 3.5) & (cmds[k][:, 0] < 4.9)
        assert np.all(cmds[k][mid, 1] > 0)  # the others ran on
    for k in range(4):
        assert cmds[k][-1, 1] == 0.0 and cmds[k][-1, 2] == 0.0  # shutdown: zeros
        assert np.all(cmds[k][-5:, 1:] == 0.0)
    for c in cmds:
        assert np.all(np.isfinite(c))
