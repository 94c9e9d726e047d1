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

import rospy
from geometry_msgs.msg import PoseStamped, Twist

from mobius_formation.robot.fleet import yaw_to_quaternion
from mobius_formation.robot.transports import PoseSample, PoseTable, Topics, split_stamp

__all__ = ["Ros1ControllerIO", "Ros1FleetIO", "init_node"]

_init_lock = threading.Lock()


def init_node(name: str, anonymous: bool = False) -> None:
    """``rospy.init_node`` once per process, without rospy's signal handlers."""
    with _init_lock:
        if not rospy.core.is_initialized():
            rospy.init_node(name, anonymous=anonymous, disable_signals=True)


class Ros1ControllerIO(PoseTable):
    """Controller side: ``PoseStamped`` subscribers and ``Twist`` publishers per robot."""

    def __init__(
        self,
        names: list[str],
        topics: Topics,
        node_name: str = "mobius_formation",
        clock=time.monotonic,
    ):
        # anonymous: a second controller must not silently replace (shut down) the first one,
        # as a node of the same name would; it is detected by other_command_writers instead
        init_node(node_name, anonymous=True)
        self.names = list(names)
        n = len(names)
        self.clock = clock
        self.cmd_topics = [topics.cmd[nm] for nm in names]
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
        self._init_poses(n)

    def _cb(self, msg, k: int) -> None:
        self._q.append((k, self.clock(), msg))

    def matched(self) -> tuple[list[int], list[int]]:
        """Connected pose publishers and command subscribers per robot."""
        return (
            [s.get_num_connections() for s in self.subs],
            [p.get_num_connections() for p in self.pubs],
        )

    def other_command_writers(self) -> dict[str, int]:
        """Publishers on each robot's command topic other than this node (from the master's
        system state): ``{topic: n}`` for the topics that have any."""
        _, _, state = rospy.get_master().getSystemState()
        pubs = {t: nodes for t, nodes in state[0]}
        me = rospy.get_name()
        out = {}
        for topic in self.cmd_topics:
            others = [nd for nd in pubs.get(rospy.resolve_name(topic), []) if nd != me]
            if others:
                out[topic] = len(others)
        return out

    def poll(self, clock=None, on_pose=None) -> None:
        """Apply every pose received since the last call (receive time taken in the callback).

        ``on_pose(k, t_rx, sample)`` gets each :class:`PoseSample`; a non-finite pose is kept
        as the latest (NaN): a lost measurement.
        """
        while self._q:
            k, t, msg = self._q.popleft()
            p, q, h = msg.pose.position, msg.pose.orientation, msg.header
            sample = PoseSample(
                int(h.stamp.secs), int(h.stamp.nsecs), h.frame_id,
                p.x, p.y, p.z, q.x, q.y, q.z, q.w,
            )  # fmt: skip
            self._received(k, t, sample, on_pose)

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
        sec, ns = split_stamp(time.time() if stamp is None else stamp)
        qx, qy, qz, qw = yaw_to_quaternion(yaw)
        self.publish_sample(k, PoseSample(sec, ns, self.frame_id, x, y, 0.0, qx, qy, qz, qw))

    def publish_sample(self, k: int, s: PoseSample) -> None:
        """Publish robot ``k``'s pose exactly as given (any values, NaN included)."""
        m = PoseStamped()
        m.header.stamp = rospy.Time(int(s.sec), int(s.nanosec))
        m.header.frame_id = s.frame_id
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (
            float(s.px),
            float(s.py),
            float(s.pz),
        )
        o = m.pose.orientation
        o.x, o.y, o.z, o.w = float(s.qx), float(s.qy), float(s.qz), float(s.qw)
        self.pubs[k].publish(m)

    def close(self) -> None:
        """Shut the node down."""
        rospy.signal_shutdown("fleet-sim done")
