"""ROS 1 transport over rospy (Debian's ``python3-rospy``; import only under Debian's Python,
e.g. in a venv made with ``--system-site-packages``).

``rospy.init_node`` works once per process, so the controller and the simulated fleet run as
separate processes.  Signals are left to this package (``disable_signals=True``): on SIGINT /
SIGTERM the controller sends zero twists before the node shuts down.  The master is
``ROS_MASTER_URI``; set ``ROS_IP=127.0.0.1`` (or ``ROS_HOSTNAME=localhost``) to keep
traffic on loopback.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque

import numpy as np
import rospy
from geometry_msgs.msg import PoseStamped, Twist

from ..fleet import quaternion_to_yaw, yaw_to_quaternion
from . import Topics

__all__ = ["Ros1ControllerIO", "Ros1FleetIO", "init_node"]

_init_lock = threading.Lock()


def init_node(name: str) -> None:
    """``rospy.init_node`` once per process, without rospy's signal handlers."""
    with _init_lock:
        if not rospy.core.is_initialized():
            rospy.init_node(name, anonymous=False, disable_signals=True)


class Ros1ControllerIO:
    """Controller side: ``PoseStamped`` subscribers and ``Twist`` publishers per robot."""

    def __init__(
        self,
        names: list[str],
        topics: Topics,
        node_name: str = "mobius_formation",
        clock=time.monotonic,
    ):
        init_node(node_name)
        self.names = list(names)
        n = len(names)
        self.clock = clock
        self._q: deque = deque()
        self.subs = [
            rospy.Subscriber(
                topics.pose[nm],
                PoseStamped,
                self._cb,
                callback_args=k,
                queue_size=10,
                tcp_nodelay=True,
            )
            for k, nm in enumerate(names)
        ]
        self.pubs = [
            rospy.Publisher(topics.cmd[nm], Twist, queue_size=10, tcp_nodelay=True) for nm in names
        ]
        self.x = np.full(n, np.nan)
        self.y = np.full(n, np.nan)
        self.yaw = np.full(n, np.nan)
        self.t_rx = np.full(n, np.nan)
        self.stamp = np.full(n, np.nan)
        self.n_rx = np.zeros(n, dtype=int)

    def _cb(self, msg, k: int) -> None:
        self._q.append((k, self.clock(), msg))

    def matched(self) -> tuple[list[int], list[int]]:
        """Connected pose publishers and command subscribers per robot."""
        return (
            [s.get_num_connections() for s in self.subs],
            [p.get_num_connections() for p in self.pubs],
        )

    def poll(self, clock=None, on_pose=None) -> None:
        """Apply every pose received since the last call (receive time taken in the callback)."""
        while self._q:
            k, t, msg = self._q.popleft()
            p, q = msg.pose.position, msg.pose.orientation
            yaw = quaternion_to_yaw(q.x, q.y, q.z, q.w)
            stamp = msg.header.stamp.to_sec()
            self.n_rx[k] += 1
            if on_pose is not None:
                on_pose(k, t, stamp, p.x, p.y, yaw)
            if math.isfinite(p.x) and math.isfinite(p.y) and math.isfinite(yaw):
                self.x[k], self.y[k], self.yaw[k], self.t_rx[k] = p.x, p.y, yaw, t
                self.stamp[k] = stamp

    def publish(self, k: int, v: float, omega: float) -> None:
        """Send ``Twist(linear.x = v, angular.z = omega)`` to robot ``k`` (finite only)."""
        if not (math.isfinite(v) and math.isfinite(omega)):
            raise ValueError(
                f"robot {self.names[k]}: refusing to publish a non-finite twist ({v}, {omega})"
            )
        m = Twist()
        m.linear.x = float(v)
        m.angular.z = float(omega)
        self.pubs[k].publish(m)

    def flush(self, timeout_s: float = 0.3) -> None:
        """Give rospy's sender threads time to deliver queued messages."""
        time.sleep(timeout_s)

    def close(self) -> None:
        """Shut the node down."""
        rospy.signal_shutdown("mobius-formation done")


class Ros1FleetIO:
    """Fleet side: ``Twist`` subscribers and ``PoseStamped`` publishers per robot."""

    def __init__(
        self,
        names: list[str],
        topics: Topics,
        on_cmd,
        node_name: str = "mobius_fleet_sim",
        frame_id: str = "world",
    ):
        init_node(node_name)
        self.names = list(names)
        self.on_cmd = on_cmd
        self.frame_id = frame_id
        self._q: deque = deque()
        self.subs = [
            rospy.Subscriber(
                topics.cmd[nm], Twist, self._cb, callback_args=k, queue_size=50, tcp_nodelay=True
            )
            for k, nm in enumerate(names)
        ]
        self.pubs = [
            rospy.Publisher(topics.pose[nm], PoseStamped, queue_size=10, tcp_nodelay=True)
            for nm in names
        ]
        self._seq = 0

    def _cb(self, msg, k: int) -> None:
        self._q.append((k, msg.linear.x, msg.angular.z))

    def matched(self) -> tuple[list[int], list[int]]:
        """Connected command publishers and pose subscribers per robot."""
        return (
            [s.get_num_connections() for s in self.subs],
            [p.get_num_connections() for p in self.pubs],
        )

    def poll(self) -> None:
        """Deliver every command received, in order, to ``on_cmd``."""
        while self._q:
            self.on_cmd(*self._q.popleft())

    def publish_pose(
        self, k: int, x: float, y: float, yaw: float, stamp: float | None = None
    ) -> None:
        """Publish robot ``k``'s pose (``PoseStamped``, frame ``frame_id``)."""
        m = PoseStamped()
        m.header.stamp = rospy.Time.from_sec(time.time() if stamp is None else stamp)
        m.header.frame_id = self.frame_id
        m.pose.position.x, m.pose.position.y = float(x), float(y)
        (m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w) = (
            yaw_to_quaternion(yaw)
        )
        self.pubs[k].publish(m)

    def close(self) -> None:
        """Shut the node down."""
        rospy.signal_shutdown("fleet-sim done")
