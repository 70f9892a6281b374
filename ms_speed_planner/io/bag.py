"""
Bags: read recorded drives and write drives and replay results (rosbag2, MCAP or SQLite3).

Pure module: rosbags (and numpy) only, no rclpy, so everything here runs and
is tested without a ROS graph.

Inputs read
    rosbag2 directories (``metadata.yaml`` with MCAP or SQLite3 storage) and
    plain storage files (``*.mcap``, ``*.db3``), through
    :class:`rosbags.rosbag2.Reader`.  Any failure of the reader (missing,
    unreadable, truncated, wrong type) becomes a :class:`BagError` naming
    the file and the problem.

Outputs written
    rosbag2 directories in MCAP storage, version 9 (``metadata.yaml``
    included), or a plain ``.mcap`` file, through
    :class:`rosbags.rosbag2.Writer`, staged by
    :class:`~ms_speed_planner.io.atomic.StagedOutput` so that a destination
    never holds a half-written result.

Bag timestamps are nanoseconds of the recording's clock (simulated time in a
replay).
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from ms_speed_planner.errors import BagError, InputError
from ms_speed_planner.interface import DEFAULT_ODOM_TOPIC, DEFAULT_PATH_TOPIC, FLOAT64, ODOMETRY, PATH
from ms_speed_planner.io.atomic import StagedOutput
from ms_speed_planner.io.messages import (NS, OdometrySeries, PathSample, deserialize, path_message, serialize,
                                          typestore)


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


class BagReader:
    """An open rosbags Reader whose failures are BagErrors naming the bag."""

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

    def __enter__(self) -> "BagReader":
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
            storage = "sqlite3" if any(p.suffix == ".db3" for p in self.path.iterdir()) else "mcap"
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
    with BagReader(path) as bag:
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
    with BagReader(path) as bag:
        yield from bag.messages(topics)


def read_messages(path: str | os.PathLike, *, topic: str, msgtype: str) -> list[tuple[int, Any]]:
    """
    Return ``[(timestamp_ns, rosbags message)]`` of one topic, checked against ``msgtype``.

    Raises
    ------
    BagError
        The bag is unreadable, lacks the topic, or the topic has another type.
    """
    with BagReader(path) as bag:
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

    def add_topic(self, topic: str, msgtype: str, *, qos: Sequence = ()) -> None:
        """
        Declare a topic (once; again with the same type is a no-op).

        ``qos``: the offered QoS profiles (rosbags ``Qos``) recorded in the
        metadata, so that a player offers them again (a latched topic stays latched).
        """
        if topic in self._connections:
            if self.types[topic] != msgtype:
                raise BagError(f"{self.path}: topic {topic} already declared as {self.types[topic]}, not {msgtype}")
            return
        self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=typestore(),
                                                               offered_qos_profiles=list(qos))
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
        step = int(round(path_period_s * NS))
        while path_times[-1] + step <= int(odometry.t_ns[-1]):
            path_times.append(path_times[-1] + step)
    with StagedOutput(out, error=BagError) as staged:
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

