"""ROS 2 messages over Zenoh: CDR through `rosbags` (its typestore of ROS 2 Jazzy's message definitions),
never packed by hand, and the Zenoh key a topic travels on.

Keys, `robot.keys`:
- `bridge` (zenoh-bridge-ros2dds): the topic name without its leading slash, under the namespace:
  `cmd_vel`, or `tb3_0/cmd_vel` with robot.namespace=tb3_0.
- `rmw_zenoh`: `<domain_id>/<namespace/topic>/<pkg>::msg::dds_::<Type>_/<RIHS01 type hash>` (the hash by
  rosbags from the message definition). `Node` then speaks rmw_zenoh's profile as well: each sample
  carries the attachment every rmw_zenoh subscriber requires (it drops a sample without one), and the
  node and its endpoints announce themselves with liveliness tokens (`ros2 node list`, `ros2 topic
  list` on the robot see them). Read from rmw_zenoh's liveliness_utils.cpp and attachment_helpers.cpp
  (Jazzy); no rmw_zenoh process runs in the tests, so they check the format, not interoperation.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass

import cv2
import numpy as np
import xxhash
import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_typestore

from common import transport
from common.config import RobotConfig

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
IMAGE, ODOMETRY, POSE_STAMPED = "sensor_msgs/msg/Image", "nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped"
TWIST, STRING = "geometry_msgs/msg/Twist", "std_msgs/msg/String"
ENCODINGS = ("rgb8", "bgr8")
MAX_IMAGE_SIDE = 8192  # a camera frame larger than this is malformed, not a camera


class MessageError(ValueError):
    """A message that cannot be read as its type says: counted and dropped by the runtime."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason  # cdr, encoding, size


def _t(name: str):
    return TYPESTORE.types[name]


def encode(msg, typename: str) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(msg, typename))


def decode(raw: bytes, typename: str):
    try:
        return TYPESTORE.deserialize_cdr(np.frombuffer(raw, np.uint8) if raw else raw, typename)
    except Exception as e:  # rosbags raises several kinds on short or garbled bytes
        raise MessageError("cdr", f"not a CDR {typename}: {type(e).__name__}: {e}") from None


def _namespaced(cfg: RobotConfig, topic: str) -> str:
    return f"{cfg.namespace}/{topic}" if cfg.namespace else topic  # ROS's name without its leading slash


def key(cfg: RobotConfig, topic: str, typename: str) -> str:
    """The Zenoh key of `topic` (a RobotConfig topic name) carrying `typename`, as robot.keys says."""
    name = _namespaced(cfg, topic)
    if cfg.keys == "bridge":
        return name
    pkg, _, msg = typename.split("/")
    return f"{cfg.domain_id}/{name}/{pkg}::msg::dds_::{msg}_/{TYPESTORE.hash_rihs01(typename)}"


# ---- rmw_zenoh's node profile --------------------------------------------------------------------
LIVELINESS = "@ros2_lv"
# rclcpp's default profile (reliable, volatile, keep last 10) as rmw_zenoh writes QoS in a token: each
# field empty where it equals rmw_zenoh's own default (keep last 42, reliable, volatile, automatic)
QOS_DEPTH_10 = "::,10:,:,:,,"


def _mangle(name: str) -> str:
    return name.replace("/", "%")  # tokens are key expressions: a name's slashes would split them


def gid(token: str) -> bytes:
    """An entity's GID as rmw_zenoh makes it: XXH3-128 of its liveliness token, low then high 64 bits, LE."""
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")


def attachment(seq: int, stamp_ns: int, gid16: bytes) -> zenoh.ZBytes:
    """rmw_zenoh's sample attachment: sequence number, source time (ns since the epoch) and the publisher's
    GID, in zenoh-ext's serialization (33 bytes; a shorter or foreign one aborts an rmw_zenoh subscriber)."""
    return zenoh.ext.z_serialize((zenoh.ext.Int64(seq), zenoh.ext.Int64(stamp_ns), gid16))


def read_attachment(raw: zenoh.ZBytes) -> tuple[int, int, bytes]:
    return zenoh.ext.z_deserialize(tuple[zenoh.ext.Int64, zenoh.ext.Int64, bytes], raw)


class Publisher:
    """One topic's publisher; under rmw_zenoh keys each sample carries its attachment."""

    def __init__(self, session: zenoh.Session, key_expr: str, token: str | None):
        self.key_expr, self.token = key_expr, token
        self.gid = gid(token) if token else None
        self._pub = session.declare_publisher(key_expr)
        self._seq = itertools.count(1)  # rmw_zenoh numbers each publisher's samples from 1

    def put(self, payload: bytes) -> None:
        if self.gid is None:
            return self._pub.put(payload)
        self._pub.put(payload, attachment=attachment(next(self._seq), time.time_ns(), self.gid))

    def undeclare(self) -> None:
        self._pub.undeclare()


class Node:
    """A ROS 2 node's topics on a Zenoh session, keyed as robot.keys says. Under rmw_zenoh keys the node
    and each publisher and subscriber hold a liveliness token, and publishers attach rmw_zenoh's
    attachment; under the bridge's keys the bridge does both for us and this adds nothing."""

    def __init__(self, session: zenoh.Session, cfg: RobotConfig, name: str):
        self.session, self.cfg, self.name = session, cfg, name
        self._ids = itertools.count(1)  # entity ids within the node (the node itself is 0)
        self._declared: list = []
        self._rmw = cfg.keys == "rmw_zenoh"
        zid = str(session.info.zid())
        ns = f"/{cfg.namespace}" if cfg.namespace else "/"
        # <admin>/<domain>/<zid>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node name>[/<topic>...]
        self._head, self._tail = f"{LIVELINESS}/{cfg.domain_id}/{zid}/0", f"%/{_mangle(ns)}/{name}"
        if self._rmw:
            self._declared.append(session.liveliness().declare_token(f"{self._head}/0/NN/{self._tail}"))

    def token(self, kind: str, topic: str, typename: str) -> str:
        """The liveliness token of this node's publisher (MP) or subscriber (MS) of `topic`."""
        pkg, _, msg = typename.split("/")
        full = "/" + _namespaced(self.cfg, topic)
        return (f"{self._head}/{next(self._ids)}/{kind}/{self._tail}/{_mangle(full)}/{pkg}::msg::dds_::{msg}_/"
                f"{TYPESTORE.hash_rihs01(typename)}/{QOS_DEPTH_10}")

    def publisher(self, topic: str, typename: str) -> Publisher:
        token = self.token("MP", topic, typename) if self._rmw else None
        pub = Publisher(self.session, key(self.cfg, topic, typename), token)
        self._declared.append(pub)
        if token:
            self._declared.append(self.session.liveliness().declare_token(token))
        return pub

    def subscriber(self, topic: str, typename: str, callback, in_order: bool = False):
        """`in_order`: on Zenoh's receiving thread, in wire order with the node's other such subscribers
        (`common.transport.in_order`)."""
        handler = transport.in_order(callback) if in_order else callback
        sub = self.session.declare_subscriber(key(self.cfg, topic, typename), handler)
        self._declared.append(sub)
        if self._rmw:
            self._declared.append(self.session.liveliness().declare_token(self.token("MS", topic, typename)))
        return sub

    def close(self) -> None:
        for d in reversed(self._declared):
            d.undeclare()
        self._declared = []


def _header(stamp_s: float, frame_id: str):
    sec = int(math.floor(stamp_s))
    return _t("std_msgs/msg/Header")(stamp=_t("builtin_interfaces/msg/Time")(sec=sec, nanosec=int(
        (stamp_s - sec) * 1e9)), frame_id=frame_id)


def stamp_of(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


# ---- the five message types -------------------------------------------------------------------

def image_msg(rgb: np.ndarray, stamp_s: float, frame_id: str = "camera", encoding: str = "rgb8") -> bytes:
    """An (H, W, 3) uint8 RGB image as sensor_msgs/msg/Image (rgb8, or bgr8 with the channels swapped)."""
    pixels = rgb if encoding == "rgb8" else rgb[..., ::-1]
    h, w = pixels.shape[:2]
    return encode(_t(IMAGE)(header=_header(stamp_s, frame_id), height=h, width=w, encoding=encoding,
                            is_bigendian=0, step=3 * w, data=np.ascontiguousarray(pixels, np.uint8).reshape(-1)), IMAGE)


def image_rgb(raw: bytes) -> tuple[np.ndarray, float]:
    """sensor_msgs/msg/Image bytes -> ((H, W, 3) uint8 RGB, stamp); MessageError when it is not one we read."""
    m = decode(raw, IMAGE)
    if m.encoding not in ENCODINGS:
        raise MessageError("encoding", f"image encoding {m.encoding!r}: one of {ENCODINGS}")
    if not (0 < m.height <= MAX_IMAGE_SIDE and 0 < m.width <= MAX_IMAGE_SIDE) or m.step < 3 * m.width \
            or len(m.data) < m.step * m.height:
        raise MessageError("size", f"image {m.width}x{m.height}, step {m.step}: {len(m.data)} bytes do not fit")
    rows = np.asarray(m.data[:m.step * m.height], np.uint8).reshape(m.height, m.step)[:, :3 * m.width]
    rgb = rows.reshape(m.height, m.width, 3)
    return (rgb if m.encoding == "rgb8" else rgb[..., ::-1]).copy(), stamp_of(m)


def to_model_input(rgb: np.ndarray, size: int) -> np.ndarray:
    """A camera frame as the policy's camera saw it: the centred square crop (the sim's camera is square,
    sim.fov_deg across), resized to size x size. The sim's own frames pass unchanged."""
    h, w = rgb.shape[:2]
    side = min(h, w)
    top, left = (h - side) // 2, (w - side) // 2
    square = rgb[top:top + side, left:left + side]
    if side == size:
        return np.ascontiguousarray(square)
    return cv2.resize(square, (size, size), interpolation=cv2.INTER_AREA if side > size else cv2.INTER_LINEAR)


@dataclass(frozen=True)
class Odom:
    x: float
    y: float
    yaw: float
    v: float   # body-frame linear x, m/s
    w: float   # yaw rate, rad/s
    stamp_s: float


def odometry_msg(o: Odom, frame_id: str = "odom", child_frame_id: str = "base_footprint") -> bytes:
    V, Q = _t("geometry_msgs/msg/Vector3"), _t("geometry_msgs/msg/Quaternion")
    pose = _t("geometry_msgs/msg/PoseWithCovariance")(
        pose=_t("geometry_msgs/msg/Pose")(position=_t("geometry_msgs/msg/Point")(x=o.x, y=o.y, z=0.0),
                                          orientation=Q(x=0.0, y=0.0, z=math.sin(o.yaw / 2), w=math.cos(o.yaw / 2))),
        covariance=np.zeros(36))
    twist = _t("geometry_msgs/msg/TwistWithCovariance")(
        twist=_t(TWIST)(linear=V(x=o.v, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=o.w)), covariance=np.zeros(36))
    return encode(_t(ODOMETRY)(header=_header(o.stamp_s, frame_id), child_frame_id=child_frame_id, pose=pose,
                               twist=twist), ODOMETRY)


def yaw_of(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def odometry(raw: bytes) -> Odom:
    m = decode(raw, ODOMETRY)
    p, t = m.pose.pose, m.twist.twist
    values = (p.position.x, p.position.y, yaw_of(p.orientation), t.linear.x, t.angular.z)
    if not all(math.isfinite(v) for v in values):
        raise MessageError("cdr", f"odometry with a non-finite value: {values}")
    return Odom(*values, stamp_of(m))


def goal_msg(x: float, y: float, stamp_s: float, frame_id: str = "odom") -> bytes:
    pose = _t("geometry_msgs/msg/Pose")(position=_t("geometry_msgs/msg/Point")(x=x, y=y, z=0.0),
                                        orientation=_t("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0))
    return encode(_t(POSE_STAMPED)(header=_header(stamp_s, frame_id), pose=pose), POSE_STAMPED)


def goal(raw: bytes) -> tuple[float, float]:
    p = decode(raw, POSE_STAMPED).pose.position
    if not (math.isfinite(p.x) and math.isfinite(p.y)):
        raise MessageError("cdr", f"goal with a non-finite position: {p.x}, {p.y}")
    return p.x, p.y


def twist_msg(v: float, w: float) -> bytes:
    V = _t("geometry_msgs/msg/Vector3")
    return encode(_t(TWIST)(linear=V(x=v, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=w)), TWIST)


def twist(raw: bytes) -> tuple[float, float]:
    m = decode(raw, TWIST)
    if not (math.isfinite(m.linear.x) and math.isfinite(m.angular.z)):
        raise MessageError("cdr", f"twist with a non-finite value: {m.linear.x}, {m.angular.z}")
    return m.linear.x, m.angular.z


def is_stop(status: str) -> bool:
    """Whether `sesa robot`'s status (waiting, driving, stopped:<cause>, reached) is one it stops the robot in."""
    return status.startswith("stopped:") or status == "reached"


def string_msg(text: str) -> bytes:
    return encode(_t(STRING)(data=text), STRING)


def string(raw: bytes) -> str:
    return decode(raw, STRING).data
