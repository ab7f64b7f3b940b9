"""A ROS 2 robot over Zenoh: `geometry_msgs/Twist` out on `cmd_vel`, `nav_msgs/Odometry` in from `odom`.

No ROS installation is needed: messages are CDR-encoded and decoded with the `rosbags`
serializer, and carried on the key expressions a ROS 2 robot's Zenoh side uses:

* `rmw_zenoh` (the robot runs ROS 2 with `RMW_IMPLEMENTATION=rmw_zenoh_cpp`): a topic's
  key is `<domain>/<fully qualified topic without the leading '/'>/<DDS type name>/<type
  hash>`, e.g. `0/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45...`.  The
  type hash is REP-2016's RIHS01 hash of the type description (computed by rosbags for the
  chosen distro; rmw_zenoh on Humble, which has no type hashes, uses
  `TypeHashNotSupported`).  Every sample carries rmw_zenoh's attachment: int64 sequence
  number and int64 source timestamp (ns), little endian, then the 16-byte publisher GID
  prefixed by its length; rmw_zenoh subscriptions drop samples without it.
* `bridge` (zenoh-bridge-ros2dds next to a DDS robot): the key is the topic name without
  the leading '/', e.g. `robot1/cmd_vel` (the bridge's own `--namespace` is part of it).

The odometry's subscription accepts any type hash (`*`), so a robot of another distro is
still heard; publications use the exact key.
"""

from __future__ import annotations

import logging
import math
import os
import struct
import threading
import time
from dataclasses import dataclass
from functools import lru_cache

from services.common.session import undeclare_all
from services.robot.body import Body, BodyReading, yaw_of_quaternion

log = logging.getLogger("overseer.robot.ros2")

TWIST = "geometry_msgs/msg/Twist"
ODOMETRY = "nav_msgs/msg/Odometry"
FALL_ANGLE = 0.5  # rad: |roll| or |pitch| beyond this is a fall (as in the original work)
FORMATS = ("rmw_zenoh", "bridge")
DISTROS = ("humble", "iron", "jazzy", "kilted", "rolling")


@lru_cache(maxsize=None)
def typestore(distro: str = "jazzy"):
    from rosbags.typesys import Stores, get_typestore

    store = {"humble": Stores.ROS2_HUMBLE, "iron": Stores.ROS2_IRON, "jazzy": Stores.ROS2_JAZZY,
             "kilted": Stores.ROS2_KILTED, "rolling": Stores.LATEST}.get(distro)
    if store is None:
        raise ValueError(f"unknown ROS 2 distro {distro!r}: use one of {', '.join(DISTROS)}")
    return get_typestore(store)


def dds_type_name(msgtype: str) -> str:
    """'geometry_msgs/msg/Twist' -> 'geometry_msgs::msg::dds_::Twist_' (the DDS/CDR type name)."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def type_hash(msgtype: str, distro: str = "jazzy") -> str:
    """REP-2016 RIHS01 hash of a message type, as rmw_zenoh puts it in its keys."""
    if distro == "humble":
        return "TypeHashNotSupported"
    return typestore(distro).hash_rihs01(msgtype)


def qualified_topic(topic: str, namespace: str = "") -> str:
    """The fully qualified topic name without the leading '/': ('cmd_vel', '/robot1') -> 'robot1/cmd_vel'."""
    if topic.startswith("/"):
        full = topic
    else:
        ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
        full = f"{ns}/{topic}"
    parts = [p for p in full.split("/") if p]
    if not parts:
        raise ValueError(f"empty topic name {topic!r}")
    for p in parts:
        if not all(c.isalnum() or c == "_" for c in p):
            raise ValueError(f"invalid ROS 2 name part {p!r} in {full!r}: use letters, digits and '_'")
    return "/".join(parts)


def topic_key(topic: str, msgtype: str, *, fmt: str = "rmw_zenoh", domain: int = 0, namespace: str = "",
              distro: str = "jazzy", any_hash: bool = False) -> str:
    """The Zenoh key expression of a ROS 2 topic in the chosen format."""
    name = qualified_topic(topic, namespace)
    if fmt == "bridge":
        return name
    if fmt != "rmw_zenoh":
        raise ValueError(f"unknown key format {fmt!r}: use one of {', '.join(FORMATS)}")
    if not 0 <= int(domain) <= 232:
        raise ValueError(f"ROS_DOMAIN_ID must be 0..232, got {domain}")
    return f"{int(domain)}/{name}/{dds_type_name(msgtype)}/{'*' if any_hash else type_hash(msgtype, distro)}"


def encode_twist(vx: float, vy: float, wz: float, distro: str = "jazzy") -> bytes:
    ts = typestore(distro)
    V = ts.types["geometry_msgs/msg/Vector3"]
    T = ts.types[TWIST]
    msg = T(linear=V(x=float(vx), y=float(vy), z=0.0), angular=V(x=0.0, y=0.0, z=float(wz)))
    return bytes(ts.serialize_cdr(msg, TWIST))


def decode_twist(raw: bytes, distro: str = "jazzy"):
    return typestore(distro).deserialize_cdr(raw, TWIST)


def encode_odometry(t: float, x: float, y: float, yaw: float, vx: float, wz: float, *, z: float = 0.0,
                    frame: str = "odom", child: str = "base_link", distro: str = "jazzy") -> bytes:
    """An Odometry message of a planar pose and body-frame velocities (stand-ins and tests)."""
    import math

    ts = typestore(distro)
    ty = ts.types
    sec = int(t)
    header = ty["std_msgs/msg/Header"](stamp=ty["builtin_interfaces/msg/Time"](sec=sec, nanosec=int((t - sec) * 1e9)),
                                       frame_id=frame)
    import numpy as np

    pose = ty["geometry_msgs/msg/Pose"](
        position=ty["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(z)),
        orientation=ty["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))
    twist = ty["geometry_msgs/msg/Twist"](linear=ty["geometry_msgs/msg/Vector3"](x=float(vx), y=0.0, z=0.0),
                                          angular=ty["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=float(wz)))
    msg = ty[ODOMETRY](header=header, child_frame_id=child,
                       pose=ty["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                       twist=ty["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))
    return bytes(ts.serialize_cdr(msg, ODOMETRY))


def decode_odometry(raw: bytes, distro: str = "jazzy"):
    return typestore(distro).deserialize_cdr(raw, ODOMETRY)


class Attachment:
    """rmw_zenoh's per-sample attachment: sequence number, source timestamp, publisher GID."""

    def __init__(self, gid: bytes | None = None):
        self.gid = gid or os.urandom(16)
        self.seq = 0
        self._lock = threading.Lock()

    def next(self) -> bytes:
        with self._lock:
            self.seq += 1
            return struct.pack("<qqB", self.seq, time.time_ns(), len(self.gid)) + self.gid

    @staticmethod
    def parse(raw: bytes) -> tuple[int, int, bytes]:
        if len(raw) < 17:
            raise ValueError(f"rmw_zenoh attachment too short: {len(raw)} bytes")
        seq, stamp, n = struct.unpack_from("<qqB", raw)
        return seq, stamp, bytes(raw[17:17 + n])


@dataclass
class Ros2Options:
    """How to reach the robot: key format, domain, namespace, topics, distro (type hashes)."""

    format: str = "rmw_zenoh"
    domain: int = 0
    namespace: str = ""
    cmd_topic: str = "cmd_vel"
    odom_topic: str = "odom"
    distro: str = "jazzy"

    def __post_init__(self):
        if self.format not in FORMATS:
            raise ValueError(f"unknown ROS 2 key format {self.format!r}: use one of {', '.join(FORMATS)}")
        typestore(self.distro)  # validates the distro
        qualified_topic(self.cmd_topic, self.namespace)
        qualified_topic(self.odom_topic, self.namespace)

    def cmd_key(self) -> str:
        return topic_key(self.cmd_topic, TWIST, fmt=self.format, domain=self.domain, namespace=self.namespace,
                         distro=self.distro)

    def odom_key(self, any_hash: bool = True) -> str:
        return topic_key(self.odom_topic, ODOMETRY, fmt=self.format, domain=self.domain,
                         namespace=self.namespace, distro=self.distro, any_hash=any_hash)


class Ros2Body(Body):
    """The robot's body as a ROS 2 robot offers it: velocity in, odometry out.

    Twist has no posture: `lie`/`stand` only stop the robot (a robot-specific posture
    service would be added here); a fall is detected from the odometry's attitude;
    a fallen robot is stood up by an operator (`recover` says so).
    """

    has_posture = False
    can_recover = False
    kind = "ros2"

    def __init__(self, session, options: Ros2Options | None = None):
        super().__init__()
        self.session = session
        self.options = options or Ros2Options()
        self._attachment = Attachment() if self.options.format == "rmw_zenoh" else None
        self._decls: list = []
        self._bad = 0
        self._warned_posture = False

    def start(self) -> None:
        o = self.options
        self._pub = self.session.declare_publisher(o.cmd_key())
        self._decls += [self._pub, self.session.declare_subscriber(o.odom_key(), self._on_odom)]
        log.info("ROS 2 body: Twist -> %s, Odometry <- %s", o.cmd_key(), o.odom_key())

    def _on_odom(self, sample) -> None:
        try:
            m = decode_odometry(sample.payload.to_bytes(), self.options.distro)
        except Exception as exc:
            self._bad += 1
            if self._bad <= 5:
                log.warning("ignoring an undecodable Odometry on %s: %s", sample.key_expr, exc)
            return
        p, q = m.pose.pose.position, m.pose.pose.orientation
        tw = m.twist.twist
        numbers = (p.x, p.y, p.z, q.w, q.x, q.y, q.z, tw.linear.x, tw.linear.y, tw.angular.z)
        if not all(math.isfinite(v) for v in numbers):  # a NaN pose would reach the tracker and the planner
            self._bad += 1
            if self._bad <= 5:
                log.warning("ignoring an Odometry with a non-finite pose or twist on %s: %s", sample.key_expr,
                            numbers)
            return
        roll, pitch, yaw = yaw_of_quaternion(q.w, q.x, q.y, q.z)
        t = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
        fallen = abs(roll) > FALL_ANGLE or abs(pitch) > FALL_ANGLE
        self._got(BodyReading(t=t, x=p.x, y=p.y, z=p.z, yaw=yaw, roll=roll, pitch=pitch, vx=tw.linear.x,
                              vy=tw.linear.y, wz=tw.angular.z, fallen=fallen, received=time.monotonic()))

    def _send(self, vx, vy, wz, height, mode, tray=0.0) -> None:
        if mode != "walk" and (height is not None or mode == "lie") and not self._warned_posture:
            log.warning("ROS 2 body: posture '%s' cannot be sent as a Twist; the robot only stops", mode)
            self._warned_posture = True
        if mode != "walk":
            vx = vy = wz = 0.0
        raw = encode_twist(vx, vy, wz, self.options.distro)
        try:
            if self._attachment is not None:
                self._pub.put(raw, attachment=self._attachment.next())
            else:
                self._pub.put(raw)
        except Exception as exc:
            log.warning("Twist not sent: %s", exc)

    def close(self) -> None:
        undeclare_all(self._decls)
