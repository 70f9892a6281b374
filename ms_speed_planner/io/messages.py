"""
ROS messages as rosbags objects and CDR bytes: the type store, conversions to and from arrays.

Pure module (rosbags and numpy, no rclpy).  CDR bytes are what rclpy's
``serialize_message`` produces and ``Publisher.publish(bytes)`` sends.  The
package's own messages (``ms_speed_msgs_py/msg/*``) are registered from their
``.msg`` text, so both rosbags and the independent mcap + mcap-ros2-support
reader decode them from the schema embedded in a bag.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import struct
import sys
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from ms_speed_planner.errors import BagError
from ms_speed_planner.interface import ODOMETRY, PATH

NS = 1_000_000_000
"""Nanoseconds per second."""

MSGS_PACKAGE = "ms_speed_msgs_py"
"""The rosidl interface package that holds the package's ``.msg`` files."""


def _msgs_package_candidates() -> list[Path]:
    """
    Return the folders that may hold ms_speed_msgs_py's ``package.xml`` and ``msg/``, best first.

    The source tree (this checkout: an editable install, the tests), then the
    ``share/ms_speed_msgs_py`` folder of each ROS prefix: ``AMENT_PREFIX_PATH``
    (a sourced workspace or ROS install), the colcon install space this module
    was installed into (merged or isolated, sourced or not), and the venv (the
    set-up installs the built package into it).
    """
    here = Path(__file__).resolve()
    candidates = [here.parents[2] / MSGS_PACKAGE]
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if len(here.parents) > 5 and here.parents[2].name in ("site-packages", "dist-packages"):
        install_prefix = here.parents[5]  # <prefix>/lib/pythonX.Y/site-packages/ms_speed_planner/io/
        prefixes += [install_prefix, install_prefix.parent / MSGS_PACKAGE]
    prefixes.append(Path(sys.prefix))
    return candidates + [prefix / "share" / MSGS_PACKAGE for prefix in prefixes]


def msgs_package_dir() -> Path:
    """
    Return the first folder of :func:`_msgs_package_candidates` with ``package.xml`` and ``msg/*.msg``.

    rosidl installs both into ``share/ms_speed_msgs_py/``, so this works from
    the source tree (no build needed), the venv and a colcon install alike.

    Raises
    ------
    FileNotFoundError
        No such folder.
    """
    candidates = _msgs_package_candidates()
    for folder in candidates:
        if (folder / "package.xml").is_file() and any((folder / "msg").glob("*.msg")):
            return folder
    raise FileNotFoundError(f"no {MSGS_PACKAGE} message definitions (package.xml and msg/*.msg) in any of: "
                            + ", ".join(map(str, candidates)))


def msg_definitions() -> dict[str, str]:
    """Return ``{full type name: .msg text}`` of every message of ms_speed_msgs_py (:func:`msgs_package_dir`)."""
    return {f"{MSGS_PACKAGE}/msg/{p.stem}": p.read_text()
            for p in sorted((msgs_package_dir() / "msg").glob("*.msg"))}


@functools.lru_cache(maxsize=1)
def typestore():
    """
    Return the rosbags type store of ROS 2 Jazzy with this package's messages registered.

    Returns
    -------
    rosbags.typesys.store.Typestore
        Standard Jazzy types plus the messages of ``ms_speed_msgs_py``
        (from their ``.msg`` text, :func:`msg_definitions`).
    """
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for name, text in msg_definitions().items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def serialize(msg: Any, msgtype: str) -> bytes:
    """Return the CDR bytes of the rosbags message ``msg`` of type ``msgtype``."""
    return bytes(typestore().serialize_cdr(msg, msgtype))


def deserialize(data: bytes | memoryview, msgtype: str, *, source: str = "<message>") -> Any:
    """
    Decode CDR bytes into a rosbags message object.

    Raises
    ------
    BagError
        The bytes are not a valid ``msgtype`` message (``source`` names them in the message).
    """
    try:
        return typestore().deserialize_cdr(bytes(data), msgtype)
    except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds on bad bytes
        raise BagError(f"{source}: cannot decode a {msgtype} message ({type(exc).__name__}: {exc})") from None


def header_stamp_ns(data: bytes | memoryview, *, in_first_element: bool = False) -> int | None:
    """
    Return the header stamp [ns] of a CDR message without decoding it, or None if it has none.

    The message must begin with a ``std_msgs/Header`` (nav_msgs/Path, the
    package's PlannedProfile, ...); with ``in_first_element`` it begins with
    a sequence whose elements begin with one (visualization_msgs/MarkerArray),
    and the first element's stamp is returned (None for an empty sequence).
    Layout: the 4-byte encapsulation header (byte 1: 1 little-endian, 0 big),
    then int32 sec and uint32 nanosec, after the uint32 sequence length when
    ``in_first_element`` (OMG CDR; every field here is 4-byte aligned).
    """
    raw = bytes(data[:16])
    if len(raw) < 8 or raw[0] != 0 or raw[1] not in (0, 1):
        raise BagError(f"not a CDR message: {len(bytes(data))} bytes, encapsulation {raw[:4].hex()}")
    order = "<" if raw[1] == 1 else ">"
    offset = 4
    if in_first_element:
        if struct.unpack_from(f"{order}I", raw, 4)[0] == 0:
            return None
        offset = 8
    if len(raw) < offset + 8:
        raise BagError(f"CDR message of {len(bytes(data))} bytes ends inside its header stamp")
    sec, nanosec = struct.unpack_from(f"{order}iI", raw, offset)
    return sec * NS + nanosec


_CDR_LE = b"\x00\x01\x00\x00"
"""The CDR encapsulation header of little-endian plain CDR."""


def clock_cdr(t_ns: int) -> bytes:
    """
    Return the CDR bytes of a rosgraph_msgs/Clock at ``t_ns`` (for ``Publisher.publish(bytes)``).

    The encapsulation header, then int32 sec and uint32 nanosec: the layout
    that :func:`header_stamp_ns` reads.  The replay harness moves the node's
    clock with these bytes once an input, without a Python message to convert.

    Raises
    ------
    BagError
        ``t_ns`` is negative or beyond builtin_interfaces/Time's int32 seconds.
    """
    if not 0 <= t_ns < 2**31 * NS:
        raise BagError(f"clock time {t_ns} ns is outside the int32 seconds of builtin_interfaces/Time")
    return _CDR_LE + struct.pack("<iI", t_ns // NS, t_ns % NS)


class _Cdr:
    """
    A little-endian plain-CDR writer (OMG CDR as Fast DDS writes it for ROS 2).

    Every primitive is aligned to its own size, counted from the end of the
    4-byte encapsulation header; strings are a uint32 length (with the NUL)
    and the bytes; sequences a uint32 count and the elements.
    """

    def __init__(self) -> None:
        self.buf = bytearray(_CDR_LE)

    def align(self, size: int) -> None:
        self.buf.extend(b"\x00" * (-(len(self.buf) - 4) % size))

    def pack(self, fmt: str, *values: Any, size: int) -> None:
        self.align(size)
        self.buf.extend(struct.pack("<" + fmt, *values))

    def string(self, text: str) -> None:
        data = text.encode()
        self.pack("I", len(data) + 1, size=4)
        self.buf.extend(data + b"\x00")

    def header(self, stamp_ns: int, frame_id: str) -> None:
        self.pack("iI", stamp_ns // NS, stamp_ns % NS, size=4)
        self.string(frame_id)

    def doubles(self, values: np.ndarray) -> None:
        """A run of float64 values (a struct of doubles, or a sequence's elements after its count)."""
        data = np.ascontiguousarray(values, dtype="<f8")
        if data.size:   # an empty sequence has no element to align
            self.align(8)
            self.buf.extend(data.tobytes())


def path_cdr(*, stamp_ns: int, frame_id: str, x_m: np.ndarray, y_m: np.ndarray, yaw_rad: np.ndarray) -> bytes:
    """
    Return the CDR bytes of a nav_msgs/Path: one PoseStamped per point, all with the Path's header.

    Byte for byte what rclpy's ``serialize_message`` gives for the same
    message but for the padding (``test_msgs.py``), without one PoseStamped
    object a point (:func:`ms_speed_planner.ros.convert.plan_path_and_markers`).
    """
    x, y, yaw = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (x_m, y_m, yaw_rad))
    poses = np.zeros((x.size, 7))
    poses[:, 0], poses[:, 1] = x, y
    poses[:, 5], poses[:, 6] = np.sin(0.5 * yaw), np.cos(0.5 * yaw)
    w = _Cdr()
    w.header(stamp_ns, frame_id)
    w.pack("I", x.size, size=4)
    for row in poses:
        w.header(stamp_ns, frame_id)
        w.doubles(row)
    return bytes(w.buf)


def line_strip_markers_cdr(*, stamp_ns: int, frame_id: str, ns: str, marker_id: int, width_m: float,
                           x_m: np.ndarray, y_m: np.ndarray, rgba: np.ndarray) -> bytes:
    """
    Return the CDR bytes of a visualization_msgs/MarkerArray of one LINE_STRIP marker (ADD).

    Points (x, y, 0) with one colour per point (``rgba``: shape (n, 4), 0-1);
    identity pose, every other field at its default.  Byte for byte what
    rclpy's ``serialize_message`` gives but for the padding (``test_msgs.py``).
    """
    x, y = np.atleast_1d(np.asarray(x_m, dtype=float)), np.atleast_1d(np.asarray(y_m, dtype=float))
    rgba = np.asarray(rgba, dtype="<f4").reshape(x.size, 4)
    w = _Cdr()
    w.pack("I", 1, size=4)                     # one marker
    w.header(stamp_ns, frame_id)
    w.string(ns)
    w.pack("iii", marker_id, 4, 0, size=4)     # id, LINE_STRIP, ADD
    w.doubles(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, width_m, 0.0, 0.0]))  # pose, scale
    w.pack("ffff", 0.0, 0.0, 0.0, 0.0, size=4)  # color
    w.pack("iI", 0, 0, size=4)                 # lifetime
    w.pack("?", False, size=1)                 # frame_locked
    w.pack("I", x.size, size=4)
    w.doubles(np.column_stack([x, y, np.zeros_like(x)]).ravel())
    w.pack("I", x.size, size=4)
    w.buf.extend(rgba.tobytes())
    w.string("")                               # texture_resource
    w.header(0, "")                            # texture: sensor_msgs/CompressedImage
    w.string("")
    w.pack("I", 0, size=4)
    w.pack("I", 0, size=4)                     # uv_coordinates
    w.string("")                               # text
    w.string("")                               # mesh_resource
    w.string("")                               # mesh_file: filename and data
    w.pack("I", 0, size=4)
    w.pack("?", False, size=1)                 # mesh_use_embedded_materials
    return bytes(w.buf)


def _stamp(ns: int) -> Any:
    t = typestore().types["builtin_interfaces/msg/Time"]
    return t(sec=int(ns // NS), nanosec=int(ns % NS))


def stamp_ns(stamp: Any) -> int:
    """Return a builtin_interfaces/Time (rosbags or rclpy object) as integer nanoseconds."""
    return int(stamp.sec) * NS + int(stamp.nanosec)


def _quaternion(yaw_rad: float) -> Any:
    q = typestore().types["geometry_msgs/msg/Quaternion"]
    return q(x=0.0, y=0.0, z=math.sin(0.5 * yaw_rad), w=math.cos(0.5 * yaw_rad))


def yaw_of(q: Any) -> float:
    """Return the yaw [rad] of a quaternion message (rotation about z; roll and pitch ignored)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


# ================================================================================================
# message contents as arrays


@dataclasses.dataclass(frozen=True, eq=False)
class OdometrySeries:
    """
    A time series of nav_msgs/Odometry in the plane (one entry per message).

    Attributes
    ----------
    t_ns : numpy.ndarray
        Bag timestamps (int64 nanoseconds); :attr:`t_s` is relative to the first.
    stamp_ns : numpy.ndarray
        Header stamps (int64 nanoseconds).
    x_m, y_m : numpy.ndarray
        Position in ``frame_id`` [m].
    yaw_rad : numpy.ndarray
        Heading from the orientation quaternion [rad].
    v_mps : numpy.ndarray
        Forward speed, ``twist.twist.linear.x`` [m/s].
    yaw_rate_radps : numpy.ndarray
        ``twist.twist.angular.z`` [rad/s]; the lateral acceleration is v * yaw_rate.
    frame_id, child_frame_id : str
        Frames of the first message.
    """

    t_ns: np.ndarray
    stamp_ns: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    v_mps: np.ndarray
    yaw_rate_radps: np.ndarray
    frame_id: str = "map"
    child_frame_id: str = "base_link"

    def __len__(self) -> int:
        return int(self.t_ns.size)

    @property
    def t_s(self) -> np.ndarray:
        """Bag time from the first message [s]."""
        return (self.t_ns - self.t_ns[0]).astype(float) / NS if len(self) else np.zeros(0)

    @classmethod
    def from_messages(cls, items: Iterable[tuple[int, Any]]) -> "OdometrySeries":
        """Build from ``(bag timestamp ns, rosbags Odometry)`` pairs."""
        rows, frames = [], None
        for t, m in items:
            p, tw = m.pose.pose, m.twist.twist
            rows.append((t, stamp_ns(m.header.stamp), p.position.x, p.position.y, yaw_of(p.orientation),
                         tw.linear.x, tw.angular.z))
            if frames is None:
                frames = (m.header.frame_id, m.child_frame_id)
        a = np.array(rows, dtype=float).reshape(-1, 7)
        ints = np.array([(r[0], r[1]) for r in rows], dtype=np.int64).reshape(-1, 2)
        f, c = frames or ("map", "base_link")
        return cls(t_ns=ints[:, 0], stamp_ns=ints[:, 1], x_m=a[:, 2], y_m=a[:, 3], yaw_rad=a[:, 4],
                   v_mps=a[:, 5], yaw_rate_radps=a[:, 6], frame_id=f, child_frame_id=c)

    def message(self, k: int) -> Any:
        """Return entry ``k`` as a rosbags nav_msgs/Odometry."""
        return odometry_message(stamp_ns=int(self.stamp_ns[k]), frame_id=self.frame_id,
                                child_frame_id=self.child_frame_id, x_m=float(self.x_m[k]),
                                y_m=float(self.y_m[k]), yaw_rad=float(self.yaw_rad[k]),
                                v_mps=float(self.v_mps[k]), yaw_rate_radps=float(self.yaw_rate_radps[k]))


@dataclasses.dataclass(frozen=True, eq=False)
class PathSample:
    """
    One nav_msgs/Path: its bag timestamp, frame and poses in the plane.

    Attributes
    ----------
    t_ns : int
        Bag timestamp [ns].
    frame_id : str
    x_m, y_m, yaw_rad : numpy.ndarray
        Pose positions [m] and headings [rad].
    """

    t_ns: int
    frame_id: str
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray

    @classmethod
    def from_message(cls, t_ns: int, msg: Any) -> "PathSample":
        """Build from a bag timestamp and a rosbags nav_msgs/Path."""
        poses = [p.pose for p in msg.poses]
        return cls(t_ns=int(t_ns), frame_id=msg.header.frame_id,
                   x_m=np.array([p.position.x for p in poses], dtype=float),
                   y_m=np.array([p.position.y for p in poses], dtype=float),
                   yaw_rad=np.array([yaw_of(p.orientation) for p in poses], dtype=float))


def odometry_message(*, stamp_ns: int, frame_id: str, child_frame_id: str, x_m: float, y_m: float,
                     yaw_rad: float, v_mps: float, yaw_rate_radps: float) -> Any:
    """
    Return a planar nav_msgs/Odometry (rosbags object): pose with heading, forward speed and yaw rate.

    Covariances are zero (unknown).
    """
    T = typestore().types
    zero = np.zeros(36)
    return T[ODOMETRY](
        header=T["std_msgs/msg/Header"](stamp=_stamp(stamp_ns), frame_id=frame_id),
        child_frame_id=child_frame_id,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=float(x_m), y=float(y_m), z=0.0),
                                             orientation=_quaternion(float(yaw_rad))),
            covariance=zero),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](
                linear=T["geometry_msgs/msg/Vector3"](x=float(v_mps), y=0.0, z=0.0),
                angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=float(yaw_rate_radps))),
            covariance=zero))


def path_message(*, stamp_ns: int, frame_id: str, x_m: Sequence[float], y_m: Sequence[float],
                 yaw_rad: Sequence[float]) -> Any:
    """Return a nav_msgs/Path (rosbags object) with one PoseStamped per point, all stamped ``stamp_ns``."""
    T = typestore().types
    header = T["std_msgs/msg/Header"](stamp=_stamp(stamp_ns), frame_id=frame_id)
    poses = [T["geometry_msgs/msg/PoseStamped"](
        header=header,
        pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
                                         orientation=_quaternion(float(h))))
        for x, y, h in zip(x_m, y_m, yaw_rad)]
    return T[PATH](header=header, poses=poses)
