"""A stock ROS 2 fleet node (``rclpy``, ROS 2 Jazzy, its default middleware Fast DDS): the other
end of ``mobius-formation robots`` when the robots run real ROS 2, for the interop tests
(tests/test_robot_rclpy.py) and as a lab check (docs/how-to/ros2-interop.md).

It imports nothing from this project: run it with the Python of a ROS 2 install, e.g. the
``.venv-rclpy`` made by ``bash scripts/setup-rclpy.sh``::

    .venv-rclpy/bin/python tests/rclpy_fleet.py --robots k1,k2,k3,k4 --log fleet.json

Each robot ``kN`` publishes ``geometry_msgs/PoseStamped`` on ``/vrpn_mocap/kN/pose``
(``--pose-topic``) and follows the ``geometry_msgs/Twist`` it receives on ``/kN/cmd_vel``
(``--cmd-topic``): unicycle kinematics, exact arcs, no saturation.  Two clocks:

* real time (default): poses at ``--rate`` Hz, the robots move with the wall clock;
* ``--lockstep RATE``: against ``robots --lockstep``; each frame publishes the poses stamped
  with the simulated time and announces the frame on ``/mobius_formation/fleet_frame``
  (``std_msgs/Header``: ``stamp`` = the frame's time, ``frame_id`` = the comma-separated agent
  indices whose poses were sent), waits for one command per robot, then moves the robots by
  ``1 / RATE`` s.  No wall-clock timing at all.

``--invalid ROBOT:T0:T1`` sends NaN poses for that robot from ``T0`` to ``T1`` [s after the
first command]; ``--blackout ROBOT:T0:T1`` sends none.  On SIGINT / SIGTERM it writes
``--log`` (JSON: per robot the commands received, ``[t, v, omega]`` with ``t`` from the first
command, and the final poses) and exits 0.  It prints ``fleet ready`` once its endpoints
exist and ``first command`` at the first command.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time

import rclpy
from geometry_msgs.msg import PoseStamped, Twist
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Header

FRAME_TOPIC = "/mobius_formation/fleet_frame"


def _windows(specs: list[str]) -> list[tuple[str, float, float]]:
    out = []
    for s in specs:
        name, t0, t1 = s.split(":")
        out.append((name, float(t0), float(t1)))
    return out


def arc(x: float, y: float, yaw: float, v: float, w: float, h: float):
    """Exact unicycle step (a circular arc) of length ``h`` [s]."""
    if abs(w) < 1e-12:
        return x + v * h * math.cos(yaw), y + v * h * math.sin(yaw), yaw
    yaw1 = yaw + w * h
    r = v / w
    return x + r * (math.sin(yaw1) - math.sin(yaw)), y - r * (math.cos(yaw1) - math.cos(yaw)), yaw1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", default="k1,k2,k3,k4")
    ap.add_argument("--pose-topic", default="/vrpn_mocap/{name}/pose")
    ap.add_argument("--cmd-topic", default="/{name}/cmd_vel")
    ap.add_argument("--init", default=None, help="JSON [[x, y, yaw], ...] (default: a row)")
    ap.add_argument("--rate", type=float, default=100.0, help="pose rate in real time [Hz]")
    ap.add_argument("--lockstep", type=float, default=None, metavar="RATE")
    ap.add_argument("--invalid", action="append", default=[])
    ap.add_argument("--blackout", action="append", default=[])
    ap.add_argument("--best-effort", action="store_true", help="best-effort pose publishers")
    ap.add_argument("--frame-id", default="world")
    ap.add_argument("--log", default=None)
    a = ap.parse_args(argv)
    names = a.robots.split(",")
    n = len(names)
    init = json.loads(a.init) if a.init else [[0.5 * k, 0.0, 0.0] for k in range(n)]
    pose = [list(map(float, p)) for p in init]
    cmd = [(0.0, 0.0)] * n
    cmds: list[list] = [[] for _ in names]
    invalid, blackout = _windows(a.invalid), _windows(a.blackout)
    first = [None]  # the fleet's time of the first command
    t_sim = [0.0]
    stop = [False]

    def on_signal(signum, frame):
        stop[0] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("rclpy_fleet")
    t0 = time.monotonic()

    def now() -> float:
        return t_sim[0] if a.lockstep else time.monotonic() - t0

    ten = [False]

    def on_cmd(k: int, m: Twist) -> None:
        t = now()
        if first[0] is None:
            first[0] = t
            print("first command", flush=True)
        cmds[k].append([t - first[0], m.linear.x, m.angular.z])
        if all(len(c) >= 10 for c in cmds) and not ten[0]:
            ten[0] = True
            print("ten commands each", flush=True)
        cmd[k] = (m.linear.x, m.angular.z)

    pq = QoSProfile(depth=10)
    if a.best_effort:
        pq.reliability = ReliabilityPolicy.BEST_EFFORT
    pubs = [node.create_publisher(PoseStamped, a.pose_topic.format(name=nm), pq) for nm in names]
    subs = [
        node.create_subscription(
            Twist, a.cmd_topic.format(name=nm), lambda m, k=k: on_cmd(k, m), 10
        )
        for k, nm in enumerate(names)
    ]
    frames = node.create_publisher(Header, FRAME_TOPIC, 10) if a.lockstep else None
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    print(f"fleet ready: {n} robots, {'lock-step' if a.lockstep else 'real time'}", flush=True)

    def publish(stamp: float) -> list[int]:
        tc = None if first[0] is None else now() - first[0]
        sent = []
        for k, nm in enumerate(names):
            if tc is not None and any(r == nm and t0 <= tc < t1 for r, t0, t1 in blackout):
                continue
            m = PoseStamped()
            m.header.frame_id = a.frame_id
            m.header.stamp.sec = int(math.floor(stamp))
            m.header.stamp.nanosec = min(int(round((stamp - math.floor(stamp)) * 1e9)), 999999999)
            x, y, yaw = pose[k]
            if tc is not None and any(r == nm and t0 <= tc < t1 for r, t0, t1 in invalid):
                x = y = yaw = math.nan
                m.pose.orientation.w = math.nan
            else:
                m.pose.orientation.z = math.sin(yaw / 2)
                m.pose.orientation.w = math.cos(yaw / 2)
            m.pose.position.x, m.pose.position.y = x, y
            pubs[k].publish(m)
            sent.append(k)
        return sent

    def move(h: float) -> None:
        for k in range(n):
            pose[k] = list(arc(*pose[k], *cmd[k], h))

    try:
        if a.lockstep:
            h = 1.0 / a.lockstep
            while not stop[0]:
                T = t_sim[0]
                sec = int(math.floor(T))
                sent = publish(T)
                hd = Header(frame_id=",".join(map(str, sent)))
                hd.stamp.sec, hd.stamp.nanosec = sec, min(int(round((T - sec) * 1e9)), 999999999)
                frames.publish(hd)
                base = [len(c) for c in cmds]
                t_pub = time.monotonic()
                while not stop[0] and any(len(c) <= b for c, b in zip(cmds, base, strict=True)):
                    ex.spin_once(timeout_sec=0.001)
                    if time.monotonic() - t_pub > (0.1 if first[0] is None else 1.0):
                        publish(T)  # no controller yet (or it missed the frame): again
                        frames.publish(hd)
                        t_pub = time.monotonic()
                if not stop[0]:
                    move(h)
                    t_sim[0] = round((T + h) * a.lockstep) / a.lockstep
        else:
            period = 1.0 / a.rate
            last = now()
            nxt = last
            while not stop[0]:
                ex.spin_once(timeout_sec=max(0.0, min(period, nxt - now())))
                t = now()
                if t >= nxt:
                    move(t - last)
                    last = t
                    publish(time.time())
                    nxt += period
                    if nxt < t:
                        nxt = t + period
        # let the last commands (the controller's zeros on its way out) arrive
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.01)
    finally:
        out = {
            "robots": names,
            "commands": cmds,
            "n_commands": [len(c) for c in cmds],
            "final_pose": pose,
            "lockstep": a.lockstep,
        }
        if a.log:
            with open(a.log, "w") as f:
                json.dump(out, f)
        del subs
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
