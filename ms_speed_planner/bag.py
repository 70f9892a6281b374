"""
Bags: read recorded drives, write drives and replay results, summarise a replay.

Pure module: rosbags (and numpy) only, no rclpy, so everything here runs and
is tested without a ROS graph.  Messages are handled as CDR bytes (what
rclpy's ``serialize_message`` produces and ``Publisher.publish(bytes)``
sends) or as rosbags message objects of :func:`typestore`.

Inputs read
    rosbag2 directories (``metadata.yaml`` with MCAP or SQLite3 storage) and
    plain storage files (``*.mcap``, ``*.db3``), through
    :class:`rosbags.rosbag2.Reader`.  Any failure of the reader (missing,
    unreadable, truncated, wrong type) becomes a :class:`BagError` naming
    the file and the problem.

Outputs written
    rosbag2 directories in MCAP storage, version 9 (``metadata.yaml``
    included), or a plain ``.mcap`` file, through
    :class:`rosbags.rosbag2.Writer`.  Every output goes to a staging
    directory next to its destination and is renamed into place only when
    complete (:class:`StagedOutput`), so a destination never holds a half
    written result.

Bag timestamps are nanoseconds of the recording's clock (simulated time in a
replay).  The custom ``ms_speed_msgs_py/msg/PlannedProfile`` is registered
from its ``.msg`` text, so both rosbags and the independent mcap +
mcap-ros2-support reader decode it from the schema embedded in the file.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np

from ms_speed_planner.errors import BagError, InputError

ODOMETRY = "nav_msgs/msg/Odometry"
PATH = "nav_msgs/msg/Path"
FLOAT64 = "std_msgs/msg/Float64"
FLOAT64_ARRAY = "std_msgs/msg/Float64MultiArray"
DIAGNOSTICS = "diagnostic_msgs/msg/DiagnosticArray"
MARKERS = "visualization_msgs/msg/MarkerArray"

DEFAULT_PATH_TOPIC = "/path"
DEFAULT_ODOM_TOPIC = "/odom"
RECORDED_PREFIX = "/recorded"
"""In a closed-loop replay the bag's own odometry is kept under this prefix (``/recorded/odom``)."""

NODE_TOPICS = {
    "/speed_planner/target_speed": FLOAT64,
    "/speed_planner/target_acceleration": FLOAT64,
    "/speed_planner/msi": FLOAT64,
    "/speed_planner/planned_profile": FLOAT64_ARRAY,
    "/speed_planner/planned_path": PATH,
    "/speed_planner/planned_speed_markers": MARKERS,
    "/diagnostics": DIAGNOSTICS,
}
"""Outputs of the speed_planner node and their live types (the profile is stored as PlannedProfile)."""

PROFILE_TOPIC = "/speed_planner/planned_profile"
TARGET_SPEED_TOPIC = "/speed_planner/target_speed"
MSI_TOPIC = "/speed_planner/msi"

STOP_SPEED_MPS = 0.05
"""A vehicle slower than this is standing still (departure and arrival of a drive) [m/s]."""

_NS = 1_000_000_000


# ================================================================================================
# types


@functools.lru_cache(maxsize=1)
def typestore():
    """
    Return the rosbags type store of ROS 2 Jazzy with this package's messages registered.

    Returns
    -------
    rosbags.typesys.store.Typestore
        Standard Jazzy types plus ``ms_speed_msgs_py/msg/PlannedProfile``
        (from its ``.msg`` text, :func:`ms_speed_msgs_py.msg_definitions`).
    """
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    import ms_speed_msgs_py

    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for name, text in ms_speed_msgs_py.msg_definitions().items():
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


def _stamp(ns: int) -> Any:
    t = typestore().types["builtin_interfaces/msg/Time"]
    return t(sec=int(ns // _NS), nanosec=int(ns % _NS))


def stamp_ns(stamp: Any) -> int:
    """Return a builtin_interfaces/Time (rosbags or rclpy object) as integer nanoseconds."""
    return int(stamp.sec) * _NS + int(stamp.nanosec)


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
    yaw_rate_rps : numpy.ndarray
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
    yaw_rate_rps: np.ndarray
    frame_id: str = "map"
    child_frame_id: str = "base_link"

    def __len__(self) -> int:
        return int(self.t_ns.size)

    @property
    def t_s(self) -> np.ndarray:
        """Bag time from the first message [s]."""
        return (self.t_ns - self.t_ns[0]).astype(float) / _NS if len(self) else np.zeros(0)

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
                   v_mps=a[:, 5], yaw_rate_rps=a[:, 6], frame_id=f, child_frame_id=c)

    def message(self, k: int) -> Any:
        """Return entry ``k`` as a rosbags nav_msgs/Odometry."""
        return odometry_message(stamp_ns=int(self.stamp_ns[k]), frame_id=self.frame_id,
                                child_frame_id=self.child_frame_id, x_m=float(self.x_m[k]),
                                y_m=float(self.y_m[k]), yaw_rad=float(self.yaw_rad[k]),
                                v_mps=float(self.v_mps[k]), yaw_rate_rps=float(self.yaw_rate_rps[k]))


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
                     yaw_rad: float, v_mps: float, yaw_rate_rps: float) -> Any:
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
                angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=float(yaw_rate_rps))),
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


# --- the planned profile ---------------------------------------------------------------------------


def profile_message(array_msg: Any, *, stamp_ns: int, frame_id: str = "map", cost: str = "",
                    success: bool = True, fallback: str = "none", solve_time_s: float = 0.0,
                    source: str = PROFILE_TOPIC) -> Any:
    """
    Convert the node's live std_msgs/Float64MultiArray profile into a PlannedProfile (rosbags object).

    Parameters
    ----------
    array_msg
        The Float64MultiArray (rosbags object): rows
        :data:`ms_speed_msgs_py.PROFILE_ARRAY_FIELDS`, ``dim[0]`` "field" of
        size 8 and ``dim[1]`` "node" of size N+1; ``j_mps3`` is padded with
        a last 0 (dropped here, PlannedProfile has N jerks).
    stamp_ns, frame_id
        Header of the result.
    cost, success, fallback, solve_time_s
        Scalar fields of PlannedProfile (the array does not carry them).
    source : str
        Name of the message's origin, for errors.

    Raises
    ------
    BagError
        The layout is not the documented one.
    """
    from ms_speed_msgs_py import PLANNED_PROFILE, PROFILE_ARRAY_FIELDS

    dims = list(array_msg.layout.dim)
    data = np.asarray(array_msg.data, dtype=float)
    n_fields = len(PROFILE_ARRAY_FIELDS)
    if len(dims) != 2 or dims[0].label != "field" or dims[1].label != "node" or dims[0].size != n_fields:
        got = ", ".join(f"{d.label}:{d.size}" for d in dims)
        raise BagError(f"{source}: expected a Float64MultiArray with dims field:{n_fields}, node:N+1; got [{got}]")
    n_nodes = int(dims[1].size)
    offset = int(array_msg.layout.data_offset)
    stride0 = int(dims[0].stride) if dims[0].stride else n_fields * n_nodes
    stride1 = int(dims[1].stride) if dims[1].stride else n_nodes
    if stride0 != n_fields * stride1 or stride1 < n_nodes or offset + stride0 > data.size:
        raise BagError(f"{source}: Float64MultiArray of {data.size} values does not fit its layout "
                       f"(offset {offset}, strides {stride0}/{stride1}, {n_nodes} nodes)")
    table = data[offset:offset + stride0].reshape(n_fields, stride1)[:, :n_nodes]
    rows = dict(zip(PROFILE_ARRAY_FIELDS, table))
    T = typestore().types
    return T[PLANNED_PROFILE](
        header=T["std_msgs/msg/Header"](stamp=_stamp(stamp_ns), frame_id=frame_id),
        s_m=rows["s_m"].copy(), t_s=rows["t_s"].copy(), v_mps=rows["v_mps"].copy(),
        a_t_mps2=rows["a_t_mps2"].copy(), a_n_mps2=rows["a_n_mps2"].copy(),
        j_mps3=rows["j_mps3"][:max(n_nodes - 1, 0)].copy(), h=rows["h"].copy(), msi_pct=rows["msi_pct"].copy(),
        cost=str(cost), success=bool(success), fallback=str(fallback), solve_time_s=float(solve_time_s))


# ================================================================================================
# reading


@dataclasses.dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag: name, message type and number of messages."""

    name: str
    msgtype: str
    count: int


@dataclasses.dataclass(frozen=True)
class BagInfo:
    """
    What a bag holds.

    Attributes
    ----------
    path : pathlib.Path
    storage : str
        ``"mcap"`` or ``"sqlite3"``.
    layout : str
        ``"rosbag2"`` (a directory with metadata.yaml) or ``"file"`` (a plain storage file).
    start_ns, end_ns : int
        Timestamps of the first and last message [ns].
    message_count : int
    topics : Mapping[str, TopicInfo]
    """

    path: Path
    storage: str
    layout: str
    start_ns: int
    end_ns: int
    message_count: int
    topics: Mapping[str, TopicInfo]


def _bag_error(path: Path, exc: BaseException) -> BagError:
    text = str(exc) or type(exc).__name__
    return BagError(f"{path}: not a readable bag: {text}")


class _Bag:
    """An open rosbags Reader with errors turned into BagError (internal)."""

    def __init__(self, path: str | os.PathLike) -> None:
        from rosbags.rosbag2 import Reader

        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag (file or directory)")
        if self.path.is_dir():
            if not (self.path / "metadata.yaml").is_file():
                raise BagError(f"{self.path}: not a rosbag2 directory (no metadata.yaml)")
        elif self.path.suffix not in (".mcap", ".db3"):
            raise BagError(f"{self.path}: not a bag: expected a rosbag2 directory, a .mcap or a .db3 file")
        try:
            self.reader = Reader(self.path)
            self.reader.open()
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - rosbags raises many kinds on bad files
            raise _bag_error(self.path, exc) from None

    def close(self) -> None:
        """Close the reader (never raises)."""
        try:
            self.reader.close()
        except Exception:  # noqa: BLE001
            pass

    def __enter__(self) -> "_Bag":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def info(self) -> BagInfo:
        """Return the bag's :class:`BagInfo`."""
        r = self.reader
        topics = {}
        for conn in r.connections:
            prev = topics.get(conn.topic)
            if prev is not None and prev.msgtype != conn.msgtype:
                raise BagError(f"{self.path}: topic {conn.topic} has two types, {prev.msgtype} and {conn.msgtype}")
            count = (prev.count if prev else 0) + int(conn.msgcount)
            topics[conn.topic] = TopicInfo(conn.topic, conn.msgtype, count)
        if self.path.is_dir():
            storage = "sqlite3" if any(self.path.glob("*.db3*")) else "mcap"
            layout = "rosbag2"
        else:
            storage = "mcap" if self.path.suffix == ".mcap" else "sqlite3"
            layout = "file"
        count = int(r.message_count)
        return BagInfo(path=self.path, storage=storage, layout=layout,
                       start_ns=int(r.start_time) if count else 0,
                       end_ns=max(int(r.end_time) - 1, 0) if count else 0,
                       message_count=count, topics=topics)

    def messages(self, topics: Sequence[str]) -> Iterator[tuple[str, str, int, bytes]]:
        """Yield (topic, type, timestamp, CDR bytes) of ``topics``; reading errors become BagError."""
        conns = [c for c in self.reader.connections if c.topic in set(topics)]
        if not conns:
            return
        try:
            for conn, t, data in self.reader.messages(connections=conns):
                yield conn.topic, conn.msgtype, int(t), bytes(data)
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise BagError(f"{self.path}: cannot read its messages (truncated or corrupt?): "
                           f"{str(exc) or type(exc).__name__}") from None


def bag_info(path: str | os.PathLike) -> BagInfo:
    """
    Return what a bag holds (topics, types, counts, time span).

    Parameters
    ----------
    path : path-like
        A rosbag2 directory (MCAP or SQLite3 storage) or a plain ``.mcap``/``.db3`` file.

    Raises
    ------
    BagError
        The bag does not exist or cannot be read.
    """
    with _Bag(path) as bag:
        return bag.info()


def require_topics(info: BagInfo, expected: Mapping[str, str]) -> None:
    """
    Check that a bag has each topic of ``expected`` ({topic: message type}) with messages.

    Raises
    ------
    BagError
        Naming the bag, the missing or empty topic (and the topics it has)
        or the topic of the wrong type.
    """
    for topic, msgtype in expected.items():
        have = info.topics.get(topic)
        if have is None:
            listing = ", ".join(f"{t.name} ({t.msgtype})" for t in info.topics.values()) or "none"
            raise BagError(f"{info.path}: no topic {topic} (the bag has: {listing})")
        if have.msgtype != msgtype:
            raise BagError(f"{info.path}: topic {topic} has messages of type {have.msgtype}, expected {msgtype}")
        if have.count == 0:
            raise BagError(f"{info.path}: topic {topic} has no messages")


def iter_messages(path: str | os.PathLike, *, topics: Sequence[str]) -> Iterator[tuple[str, str, int, bytes]]:
    """
    Yield ``(topic, msgtype, timestamp_ns, cdr_bytes)`` of the given topics in time order.

    Raises
    ------
    BagError
        The bag cannot be opened, or reading stops on a truncated or corrupt part.
    """
    with _Bag(path) as bag:
        yield from bag.messages(topics)


def read_messages(path: str | os.PathLike, *, topic: str, msgtype: str) -> list[tuple[int, Any]]:
    """
    Return ``[(timestamp_ns, rosbags message)]`` of one topic, checked against ``msgtype``.

    Raises
    ------
    BagError
        The bag is unreadable, lacks the topic, or the topic has another type.
    """
    with _Bag(path) as bag:
        require_topics(bag.info(), {topic: msgtype})
        return [(t, deserialize(d, msgtype, source=f"{path}: {topic}")) for _, _, t, d in bag.messages([topic])]


def read_odometry(path: str | os.PathLike, *, topic: str = DEFAULT_ODOM_TOPIC) -> OdometrySeries:
    """Return the nav_msgs/Odometry messages of ``topic`` as an :class:`OdometrySeries`."""
    return OdometrySeries.from_messages(read_messages(path, topic=topic, msgtype=ODOMETRY))


def read_paths(path: str | os.PathLike, *, topic: str = DEFAULT_PATH_TOPIC) -> list[PathSample]:
    """Return the nav_msgs/Path messages of ``topic`` as :class:`PathSample` objects."""
    return [PathSample.from_message(t, m) for t, m in read_messages(path, topic=topic, msgtype=PATH)]


def read_float64(path: str | os.PathLike, *, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(timestamps_ns, values)`` of a std_msgs/Float64 topic."""
    items = read_messages(path, topic=topic, msgtype=FLOAT64)
    return (np.array([t for t, _ in items], dtype=np.int64), np.array([m.data for _, m in items], dtype=float))


# ================================================================================================
# writing


class StagedOutput:
    """
    A result directory or file that appears at its destination only when complete.

    Work happens in :attr:`path`, inside a hidden staging directory next to
    the destination (same file system, so :meth:`commit` is one rename);
    :meth:`discard` removes everything.  Use as a context manager: leaving
    it by an exception discards, unless :meth:`commit` was called.

    Parameters
    ----------
    destination : path-like
        Where the result goes; it must not exist yet.

    Raises
    ------
    BagError
        The destination exists, or the staging directory cannot be made.
    """

    def __init__(self, destination: str | os.PathLike) -> None:
        self.destination = Path(destination)
        if self.destination.exists() or self.destination.is_symlink():
            raise BagError(f"{self.destination}: already exists; choose another output or remove it")
        parent = self.destination.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self._staging = Path(tempfile.mkdtemp(prefix=f".{self.destination.name}.", suffix=".partial",
                                                  dir=parent))
        except OSError as exc:
            raise BagError(f"{self.destination}: cannot create the output ({exc.strerror})") from None
        self.path = self._staging / self.destination.name
        self.committed = False

    def commit(self) -> Path:
        """Move the result into place and return its destination."""
        if not self.path.exists():
            raise BagError(f"{self.destination}: nothing was written")
        if self.destination.exists():
            self.discard()
            raise BagError(f"{self.destination}: appeared while the output was written; result discarded")
        os.rename(self.path, self.destination)
        shutil.rmtree(self._staging, ignore_errors=True)
        self.committed = True
        return self.destination

    def discard(self) -> None:
        """Remove the staging directory and everything in it."""
        shutil.rmtree(self._staging, ignore_errors=True)

    def __enter__(self) -> "StagedOutput":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self.committed:
            self.discard()


class BagWriter:
    """
    A rosbag2 writer (rosbags, version 9) addressed by topic name.

    Parameters
    ----------
    path : path-like
        The bag directory to create (must not exist).
    storage : {"mcap", "sqlite3"}
    compress : bool
        Zstd-compress the MCAP chunks (transparent to every MCAP reader; ignored for SQLite3).

    Notes
    -----
    :attr:`counts` holds the number of messages written per topic.
    """

    def __init__(self, path: str | os.PathLike, *, storage: str = "mcap", compress: bool = False) -> None:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

        if storage not in ("mcap", "sqlite3"):
            raise InputError(f"storage {storage!r}: choose mcap or sqlite3")
        self.path = Path(path)
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        try:
            self._writer = Writer(self.path, version=9, storage_plugin=plugin)
            if compress and storage == "mcap":
                self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            self._writer.open()
        except Exception as exc:  # noqa: BLE001 - WriterError, OSError
            raise BagError(f"{self.path}: cannot create bag ({exc})") from None
        self._connections: dict[str, Any] = {}
        self.types: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self.closed = False

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Declare a topic (once; again with the same type is a no-op)."""
        if topic in self._connections:
            if self.types[topic] != msgtype:
                raise BagError(f"{self.path}: topic {topic} already declared as {self.types[topic]}, not {msgtype}")
            return
        self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=typestore())
        self.types[topic] = msgtype
        self.counts[topic] = 0

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Write CDR bytes on a declared topic."""
        self._writer.write(self._connections[topic], int(timestamp_ns), data)
        self.counts[topic] += 1

    def write_msg(self, topic: str, timestamp_ns: int, msg: Any) -> None:
        """Serialise a rosbags message of the topic's type and write it."""
        self.write(topic, timestamp_ns, serialize(msg, self.types[topic]))

    def set_custom_data(self, key: str, value: str) -> None:
        """Store a string in the bag's ``custom_data`` (metadata.yaml)."""
        self._writer.set_custom_data(key, value)

    def close(self) -> None:
        """Finish the bag (index, summary, metadata.yaml); idempotent."""
        if not self.closed:
            self.closed = True
            self._writer.close()

    def abort(self) -> None:
        """Stop writing without finishing the bag (it is to be discarded)."""
        if not self.closed:
            self.closed = True
            try:
                self._writer.abort()
            except Exception:  # noqa: BLE001
                pass

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def write_drive_bag(out: str | os.PathLike, *, odometry: OdometrySeries, path: PathSample,
                    path_period_s: float = 0.0, path_topic: str = DEFAULT_PATH_TOPIC,
                    odom_topic: str = DEFAULT_ODOM_TOPIC, storage: str = "mcap", compress: bool = True,
                    custom_data: Mapping[str, str] | None = None) -> Path:
    """
    Write a recorded drive: the Path (at ``path.t_ns``, repeated) and the odometry.

    Parameters
    ----------
    out : path-like
        Destination: a rosbag2 directory, or a plain ``.mcap`` file if the
        name ends in ``.mcap`` (MCAP storage only).  Must not exist; it
        appears only once complete.
    odometry : OdometrySeries
        The vehicle, written at its ``t_ns``.
    path : PathSample
        The route, written first at ``path.t_ns``.
    path_period_s : float
        Repeat the Path every this many seconds until the last odometry (0: once).
    path_topic, odom_topic : str
    storage : {"mcap", "sqlite3"}
    compress : bool
        Zstd chunk compression (MCAP).
    custom_data : mapping, optional
        Strings for metadata.yaml ``custom_data`` (for example the source road).

    Returns
    -------
    pathlib.Path
        ``out``.
    """
    out = Path(out)
    plain = out.suffix == ".mcap"
    if plain and storage != "mcap":
        raise InputError(f"{out}: a plain .mcap file needs storage mcap, not {storage}")
    if path_period_s < 0.0 or not math.isfinite(path_period_s):
        raise InputError(f"path period {path_period_s} s must be >= 0")
    path_msg = path_message(stamp_ns=path.t_ns, frame_id=path.frame_id, x_m=path.x_m, y_m=path.y_m,
                            yaw_rad=path.yaw_rad)
    path_times = [path.t_ns]
    if path_period_s > 0.0 and len(odometry):
        step = int(round(path_period_s * _NS))
        while path_times[-1] + step <= int(odometry.t_ns[-1]):
            path_times.append(path_times[-1] + step)
    with StagedOutput(out) as staged:
        bag_dir = staged.path.with_suffix("") if plain else staged.path
        with BagWriter(bag_dir, storage=storage, compress=compress) as w:
            w.add_topic(path_topic, PATH)
            w.add_topic(odom_topic, ODOMETRY)
            for key, value in (custom_data or {}).items():
                w.set_custom_data(key, str(value))
            path_bytes = serialize(path_msg, PATH)
            k_path = 0
            for k in range(len(odometry)):
                t = int(odometry.t_ns[k])
                while k_path < len(path_times) and path_times[k_path] <= t:
                    if k_path:  # repeats carry their own stamp
                        path_bytes = serialize(path_message(
                            stamp_ns=path_times[k_path], frame_id=path.frame_id, x_m=path.x_m, y_m=path.y_m,
                            yaw_rad=path.yaw_rad), PATH)
                    w.write(path_topic, path_times[k_path], path_bytes)
                    k_path += 1
                w.write_msg(odom_topic, t, odometry.message(k))
        if plain:
            (bag_dir / f"{bag_dir.name}.mcap").rename(staged.path)
            shutil.rmtree(bag_dir)
        return staged.commit()


# ================================================================================================
# evaluation of a driven motion and the replay summary


@dataclasses.dataclass(frozen=True, eq=False)
class DrivenMotion:
    """
    The motion of an odometry series with its motion-sickness evaluation.

    Attributes
    ----------
    t_s : numpy.ndarray
        Time from the first sample [s].
    s_m : numpy.ndarray
        Distance driven (cumulative chord of the positions) [m].
    v_mps, a_t_mps2, a_n_mps2 : numpy.ndarray
        Speed, tangential acceleration (dv/dt) and lateral acceleration (v * yaw rate).
    evaluation : ProfileEvaluation
        UniPG and ISO MSI of (t, a_t, a_n) from departure to arrival, by
        :func:`~ms_speed_planner.evaluation.evaluate_profile` (its ``t_s`` are
        those of the trip; MS states at 0 at departure).  The standstills
        before and after are left out: they add no motion, and the MSI
        integrator, a second-order system, would keep rising for a while
        after the stop (plan_route's profile also ends at the stop).
    departure_s, arrival_s : float
        Last sample at rest before the first motion, and first sample at rest
        after the last (the last sample if the series ends moving) [s].
    arrived : bool
        The motion ends at rest.
    """

    t_s: np.ndarray
    s_m: np.ndarray
    v_mps: np.ndarray
    a_t_mps2: np.ndarray
    a_n_mps2: np.ndarray
    evaluation: Any
    departure_s: float
    arrival_s: float
    arrived: bool

    @property
    def travel_time_s(self) -> float:
        """Time from departure to arrival [s]."""
        return self.arrival_s - self.departure_s

    def figures(self) -> dict:
        """Return the summary figures (SI units in the keys)."""
        ev = self.evaluation
        return {"travel_time_s": self.travel_time_s, "distance_m": float(self.s_m[-1]),
                "msi_max_pct": ev.msi_max_pct, "msi_iso_max_pct": ev.msi_iso_max_pct,
                "msi_final_pct": ev.msi_final_pct, "v_max_mps": float(self.v_mps.max()),
                "a_t_max_mps2": float(np.abs(self.a_t_mps2).max()),
                "a_n_max_mps2": float(np.abs(self.a_n_mps2).max()),
                "departure_s": self.departure_s, "arrival_s": self.arrival_s, "arrived": self.arrived}


def driven_motion(odometry: OdometrySeries, *, sickness=None, iso_filter: str = "exact",
                  source: str = "odometry") -> DrivenMotion:
    """
    Evaluate the motion sickness of a drive given as odometry.

    a_t is the time derivative of the forward speed (second-order central
    differences), a_n = v * yaw rate; both go through
    :func:`~ms_speed_planner.evaluation.evaluate_profile` from the first sample.

    Raises
    ------
    InputError
        Fewer than two samples, or time not increasing.
    """
    from ms_speed_planner.evaluation import evaluate_profile

    if len(odometry) < 2:
        raise InputError(f"{source}: a drive needs at least 2 odometry messages, got {len(odometry)}")
    t = odometry.t_s
    keep = np.concatenate([[True], np.diff(t) > 0.0])  # drop repeated timestamps
    t = t[keep]
    v = odometry.v_mps[keep]
    a_t = np.gradient(v, t) if t.size > 2 else np.diff(v, prepend=v[0]) / max(t[-1] - t[0], 1e-9)
    a_n = v * odometry.yaw_rate_rps[keep]
    x, y = odometry.x_m[keep], odometry.y_m[keep]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    moving = np.flatnonzero(np.abs(v) > STOP_SPEED_MPS)
    if moving.size:
        k0, k1 = max(int(moving[0]) - 1, 0), min(int(moving[-1]) + 1, t.size - 1)
        arrived = int(moving[-1]) + 1 < t.size
    else:
        k0, k1, arrived = 0, t.size - 1, True
    if k1 - k0 < 1:
        k0, k1 = 0, t.size - 1
    # the trip only: standstills before and after add nothing (and the MSI integrator would keep rising)
    w = slice(k0, k1 + 1)
    ev = evaluate_profile(t[w], a_t[w], a_n[w], sickness=sickness, iso_filter=iso_filter, source=source)
    return DrivenMotion(t_s=t, s_m=s, v_mps=v, a_t_mps2=a_t, a_n_mps2=a_n, evaluation=ev,
                        departure_s=float(t[k0]), arrival_s=float(t[k1]), arrived=arrived)


def read_diagnostics(path: str | os.PathLike, *, name: str = "speed_planner: planner",
                     topic: str = "/diagnostics") -> list[tuple[int, int, str, dict[str, str]]]:
    """
    Return the statuses called ``name`` on a diagnostics topic as ``(timestamp_ns, level, message, values)``.

    ``values`` maps each KeyValue key to its string value.  An absent topic gives an empty list.
    """
    with _Bag(path) as bag:
        have = bag.info().topics.get(topic)
        if have is None:
            return []
        if have.msgtype != DIAGNOSTICS:
            raise BagError(f"{path}: topic {topic} has type {have.msgtype}, expected {DIAGNOSTICS}")
        out = []
        for _, _, t, data in bag.messages([topic]):
            msg = deserialize(data, DIAGNOSTICS, source=f"{path}: {topic}")
            for st in msg.status:
                if st.name == name:
                    level = st.level if isinstance(st.level, int) else int.from_bytes(bytes(st.level), "little")
                    out.append((t, int(level), st.message, {kv.key: kv.value for kv in st.values}))
        return out


def _finite_or_none(x: Any) -> Any:
    """Return ``x`` with non-finite floats (also nested in dicts and lists) replaced by None (valid JSON)."""
    if isinstance(x, dict):
        return {k: _finite_or_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite_or_none(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def json_ready(summary: Mapping[str, Any]) -> dict:
    """Return a summary with NaN/Inf as null and numpy scalars as Python numbers (strict JSON)."""
    return _finite_or_none(dict(summary))


@dataclasses.dataclass(frozen=True, eq=False)
class ReplayAnalysis:
    """
    What a replay's output bag shows: the driven motion, the recorded one and the node's outputs.

    Attributes
    ----------
    closed_loop : bool
    driven : DrivenMotion
        The motion the node saw on the odometry topic (recorded in open loop, simulated in closed loop).
    recorded : DrivenMotion
        The recorded drive of the input bag.
    t0_ns : int
        Bag time of the first driven odometry; every ``*_t_s`` array counts from it.
    target_t_s, target_v_mps : numpy.ndarray
        The node's commanded speeds and when they were published.
    node_msi_t_s, node_msi_pct : numpy.ndarray
        The node's own MSI estimate.
    diagnostics : list
        :func:`read_diagnostics` of the node's status.
    message_counts : dict
        Messages per topic in the output bag.
    recorded_t_offset_s : float
        Time of the recorded drive's first odometry on the same time axis [s].
    preview_s : float
        How far ahead the planner's advice is read from each planned profile [s].
    preview_t_s, preview_s_m, preview_v_mps : numpy.ndarray
        For each planned profile: the time ``preview_s`` after its tick, and
        where (arc length along the path) and how fast the plan meant to be then.
    """

    closed_loop: bool
    driven: DrivenMotion
    recorded: DrivenMotion
    recorded_t_offset_s: float
    t0_ns: int
    target_t_s: np.ndarray
    target_v_mps: np.ndarray
    node_msi_t_s: np.ndarray
    node_msi_pct: np.ndarray
    diagnostics: list
    message_counts: dict
    preview_s: float = 5.0
    preview_t_s: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    preview_s_m: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    preview_v_mps: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))

    def summary(self, *, tick_period_s: float) -> dict:
        """
        Return the summary.json figures (SI units in the keys).

        Top level: travel_time_s, msi_max_pct, msi_iso_max_pct (the driven
        motion, through evaluate_profile), then ``driven``, ``recorded``,
        ``comparison`` (recorded versus planned), ``node`` and
        ``message_counts``.
        """
        d = self.driven.figures()
        r = self.recorded.figures()
        out: dict[str, Any] = {
            "mode": "closed_loop" if self.closed_loop else "open_loop",
            "travel_time_s": d["travel_time_s"], "distance_m": d["distance_m"],
            "msi_max_pct": d["msi_max_pct"], "msi_iso_max_pct": d["msi_iso_max_pct"],
            "msi_final_pct": d["msi_final_pct"], "arrived": d["arrived"],
            "driven": dict(d, source="simulated vehicle tracking the node's commands" if self.closed_loop
                           else "recorded odometry"),
            "recorded": r,
        }
        comp: dict[str, Any] = {}
        if self.closed_loop:
            comp.update({
                "travel_time_recorded_s": r["travel_time_s"], "travel_time_planned_s": d["travel_time_s"],
                "travel_time_ratio": d["travel_time_s"] / r["travel_time_s"] if r["travel_time_s"] > 0 else math.nan,
                "msi_max_recorded_pct": r["msi_max_pct"], "msi_max_planned_pct": d["msi_max_pct"],
                "msi_iso_max_recorded_pct": r["msi_iso_max_pct"], "msi_iso_max_planned_pct": d["msi_iso_max_pct"],
                "msi_max_delta_pct": d["msi_max_pct"] - r["msi_max_pct"],
                "msi_iso_max_delta_pct": d["msi_iso_max_pct"] - r["msi_iso_max_pct"],
            })
        if self.target_t_s.size:
            # a command at t is the speed planned for t + one tick: compare with the speed driven then
            v_then = np.interp(self.target_t_s + tick_period_s, self.driven.t_s, self.driven.v_mps)
            diff = self.target_v_mps - v_then
            comp.update({"target_minus_driven_mean_mps": float(diff.mean()),
                         "target_minus_driven_rms_mps": float(np.sqrt(np.mean(diff ** 2))),
                         "target_minus_driven_max_abs_mps": float(np.abs(diff).max())})
        if self.preview_t_s.size:
            # what the plan meant to do preview_s ahead against what was driven then, at the same place
            ok = self.preview_t_s <= self.driven.t_s[-1]
            v_there = np.interp(self.preview_s_m[ok], self.driven.s_m, self.driven.v_mps)
            diff = self.preview_v_mps[ok] - v_there
            if diff.size:
                comp.update({"preview_s": self.preview_s,
                             "planned_ahead_minus_driven_mean_mps": float(diff.mean()),
                             "planned_ahead_minus_driven_rms_mps": float(np.sqrt(np.mean(diff ** 2))),
                             "planned_ahead_faster_fraction": float(np.mean(diff > 0.0))})
        out["comparison"] = comp
        ticks = [v for _, _, _, v in self.diagnostics if "mode" in v]
        modes: dict[str, int] = {}
        for v in ticks:
            modes[v["mode"]] = modes.get(v["mode"], 0) + 1
        solves = [float(v["solve_time_ms"]) for v in ticks if v.get("mode") == "planning"
                  and _is_float(v.get("solve_time_ms"))]
        failures = sum(1 for v in ticks if v.get("mode") == "planning" and v.get("success") == "false")
        out["node"] = {
            "ticks": len(ticks), "ticks_by_mode": modes, "commands": int(self.target_t_s.size),
            "solver_failures": failures,
            "solve_ms": ({"median": float(np.median(solves)), "p95": float(np.percentile(solves, 95)),
                          "max": float(np.max(solves))} if solves else None),
            "msi_max_pct": float(self.node_msi_pct.max()) if self.node_msi_pct.size else math.nan,
            # the node's own estimate of the driven motion at arrival (compare with msi_final_pct)
            "msi_at_arrival_pct": (float(np.interp(self.driven.arrival_s, self.node_msi_t_s, self.node_msi_pct))
                                   if self.node_msi_pct.size else math.nan),
            "errors": sorted({m for _, level, m, _ in self.diagnostics if level >= 2}),
        }
        out["message_counts"] = dict(self.message_counts)
        return out


def _is_float(text: Any) -> bool:
    try:
        return math.isfinite(float(text))
    except (TypeError, ValueError):
        return False


def analyse_replay(out_bag: str | os.PathLike, *, closed_loop: bool, odom_topic: str = DEFAULT_ODOM_TOPIC,
                   recorded_bag: str | os.PathLike | None = None, recorded_topic: str | None = None,
                   sickness=None, iso_filter: str = "exact") -> ReplayAnalysis:
    """
    Read a replay's output bag and evaluate what it shows.

    Parameters
    ----------
    out_bag : path-like
        The output bag of a replay.
    closed_loop : bool
        Whether the odometry in it is the simulated vehicle.
    odom_topic : str
        The odometry topic the node saw.
    recorded_bag, recorded_topic
        Where the recorded drive is (default: ``out_bag`` and, in closed
        loop, ``RECORDED_PREFIX + odom_topic``, else ``odom_topic``).
    sickness, iso_filter
        UniPG parameters and ISO filter of :func:`driven_motion`.

    Returns
    -------
    ReplayAnalysis
        :meth:`ReplayAnalysis.summary` gives the figures of summary.json.

    Raises
    ------
    BagError
        The bag is unreadable or lacks the odometry.
    InputError
        Too little odometry to evaluate.
    """
    source = Path(out_bag)
    driven_odom = read_odometry(source, topic=odom_topic)
    rec_bag = Path(recorded_bag) if recorded_bag is not None else source
    rec_topic = recorded_topic or (RECORDED_PREFIX + odom_topic if closed_loop else odom_topic)
    recorded_odom = driven_odom if (rec_bag == source and rec_topic == odom_topic) else read_odometry(
        rec_bag, topic=rec_topic)
    driven = driven_motion(driven_odom, sickness=sickness, iso_filter=iso_filter,
                           source=f"{source}: {odom_topic}")
    recorded = driven if recorded_odom is driven_odom else driven_motion(
        recorded_odom, sickness=sickness, iso_filter=iso_filter, source=f"{rec_bag}: {rec_topic}")
    t0 = int(driven_odom.t_ns[0])
    info = bag_info(source)
    counts = {name: t.count for name, t in sorted(info.topics.items())}

    def series(topic):
        if topic not in info.topics:
            return np.zeros(0), np.zeros(0)
        t, v = read_float64(source, topic=topic)
        return (t - t0).astype(float) / _NS, v

    tt, tv = series(TARGET_SPEED_TOPIC)
    preview = 5.0
    rows = []
    if PROFILE_TOPIC in info.topics:
        from ms_speed_msgs_py import PLANNED_PROFILE

        for t, msg in read_messages(source, topic=PROFILE_TOPIC, msgtype=PLANNED_PROFILE):
            pt = np.asarray(msg.t_s, dtype=float)
            if pt.size >= 2 and pt[-1] >= preview:
                rows.append(((t - t0) / _NS + preview, float(np.interp(preview, pt, msg.s_m)),
                             float(np.interp(preview, pt, msg.v_mps))))
    prev = np.array(rows, dtype=float).reshape(-1, 3)
    mt, mv = series(MSI_TOPIC)
    return ReplayAnalysis(closed_loop=closed_loop, driven=driven, recorded=recorded,
                          recorded_t_offset_s=float(int(recorded_odom.t_ns[0]) - t0) / _NS, t0_ns=t0,
                          target_t_s=tt, target_v_mps=tv, node_msi_t_s=mt, node_msi_pct=mv,
                          diagnostics=read_diagnostics(source), message_counts=counts, preview_s=preview,
                          preview_t_s=prev[:, 0], preview_s_m=prev[:, 1], preview_v_mps=prev[:, 2])


DEFAULT_START_TIME_S = 1_735_689_600.0
"""Bag time of the first message of a made bag: 2025-01-01T00:00:00Z [s since the epoch]."""


def make_drive_bag(road, out: str | os.PathLike, *, path_spacing_m: float = 2.0, path_period_s: float = 0.0,
                   start_time_s: float = DEFAULT_START_TIME_S, frame_id: str = "map",
                   child_frame_id: str = "base_link", path_topic: str = DEFAULT_PATH_TOPIC,
                   odom_topic: str = DEFAULT_ODOM_TOPIC, storage: str = "mcap", compress: bool = True,
                   custom_data: Mapping[str, str] | None = None, **driver: float):
    """
    Drive a road with the human-like driver and write the drive as a bag.

    Parameters
    ----------
    road : ms_speed_planner.road.Road
        The road; the Path holds its points every ``path_spacing_m``.
    out : path-like
        Destination (rosbag2 directory, or a plain ``.mcap`` file); must not exist.
    path_spacing_m : float
        Distance between the Path's poses [m].
    path_period_s : float
        Repeat the Path every this many seconds (0: once, at the start).
    start_time_s : float
        Bag time of the first message [s since the epoch].
    frame_id, child_frame_id : str
        Frames of the Path and Odometry (``header.frame_id``) and of the vehicle.
    path_topic, odom_topic, storage, compress, custom_data
        As in :func:`write_drive_bag`.
    **driver
        Keyword arguments of :func:`ms_speed_planner.driver.human_drive`
        (a_lat_max_mps2, v_max_mps, a_accel_mps2, a_decel_mps2, rate_hz, ...).

    Returns
    -------
    drive : ms_speed_planner.driver.DriveProfile
        The drive written.
    """
    from ms_speed_planner.driver import human_drive

    if not (path_spacing_m > 0.0 and math.isfinite(path_spacing_m)):
        raise InputError(f"path spacing {path_spacing_m!r} m must be > 0")
    if not (start_time_s > 0.0 and math.isfinite(start_time_s)):
        raise InputError(f"start time {start_time_s!r} s must be > 0 (bag time 0 means 'unset' in ROS)")
    drive = human_drive(road, **driver)
    t0 = int(round(start_time_s * _NS))
    samples = road.resample(path_spacing_m)
    path = PathSample(t_ns=t0, frame_id=frame_id, x_m=samples.x_m, y_m=samples.y_m, yaw_rad=samples.heading_rad)
    t_ns = t0 + np.round(drive.t_s * _NS).astype(np.int64)
    odom = OdometrySeries(t_ns=t_ns, stamp_ns=t_ns.copy(), x_m=drive.x_m, y_m=drive.y_m, yaw_rad=drive.heading_rad,
                          v_mps=drive.v_mps, yaw_rate_rps=drive.yaw_rate_rps, frame_id=frame_id,
                          child_frame_id=child_frame_id)
    write_drive_bag(out, odometry=odom, path=path, path_period_s=path_period_s, path_topic=path_topic,
                    odom_topic=odom_topic, storage=storage, compress=compress, custom_data=custom_data)
    return drive
