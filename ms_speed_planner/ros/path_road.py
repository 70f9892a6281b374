"""
The road of a nav_msgs/Path, built away from the node's executor thread.

A Path arrives serialised (a raw subscription), so that taking it in costs the
executor thread a copy and nothing more.  A small Path is deserialised and
smoothed in the path thread; a heavy one (more than :data:`HEAVY_PATH_BYTES`) in
a worker process, because deserialising and smoothing 100,000 poses holds the
interpreter for seconds and would starve the tick of the thread next to it.
The old road serves meanwhile.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import warnings
from concurrent.futures import ProcessPoolExecutor

from ms_speed_planner.config import PlannerConfig
from ms_speed_planner.core.road import Road
from ms_speed_planner.errors import RoadError
from ms_speed_planner.ros.convert import path_points, stamp_ns

# ~80 bytes per PoseStamped: above ~3,000 poses a Path is built in the worker process
HEAVY_PATH_BYTES = 256 * 1024


@dataclasses.dataclass(frozen=True)
class PathRoad:
    """
    A Path's road and what the node reports about it.

    Attributes
    ----------
    road : Road or None
        The road; None if the Path is not one (``error`` says why).
    frame_id : str
        The Path's frame.
    stamp_ns : int
        The Path's header stamp (0 if unset).
    poses : int
        Number of poses.
    warnings : tuple of str
        What the road construction warned about.
    error : str
        Why the Path was rejected ('' if it was not).
    in_worker : bool
        Whether it was built in the worker process.
    """

    road: Road | None
    frame_id: str
    stamp_ns: int
    poses: int
    warnings: tuple[str, ...] = ()
    error: str = ""
    in_worker: bool = False


def road_from_points(xy, cfg: PlannerConfig, *, source: str) -> Road:
    """Build the road of a Path's points with the configuration's smoothing (the node, replay and tests)."""
    return Road.from_points(xy[:, 0], xy[:, 1], smoothing_m=cfg.road_smoothing_m, max_gap_m=cfg.road_max_gap_m,
                            source=source)


def build_path_road(raw: bytes, cfg: PlannerConfig, *, topic: str, odom_frame: str | None = None) -> PathRoad:
    """
    Deserialise a Path and build its road; a Path that is not a road comes back with ``error`` set.

    Parameters
    ----------
    raw : bytes
        The serialised nav_msgs/Path.
    cfg : PlannerConfig
        Smoothing and gap settings.
    topic : str
        The topic it came on (named in the road's source).
    odom_frame : str, optional
        The odometry's frame: a Path in another frame is rejected (the planner does not transform).
    """
    from nav_msgs.msg import Path
    from rclpy.serialization import deserialize_message

    try:
        msg = deserialize_message(raw, Path)
    except Exception as exc:  # noqa: BLE001 - a foreign publisher's bytes
        return PathRoad(None, "", 0, 0, error=f"cannot deserialise the Path: {exc}")
    frame, n = msg.header.frame_id, len(msg.poses)
    stamp = stamp_ns(msg.header.stamp)
    if n == 0:
        return PathRoad(None, frame, stamp, 0, error="the Path has no poses (empty path)")
    if odom_frame and frame != odom_frame:
        return PathRoad(None, frame, stamp, n,
                        error=f"the Path is in frame '{frame}' but the odometry is in frame '{odom_frame}'; "
                              "the planner does not transform: publish both in one frame")
    xy = path_points(msg)
    del msg
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            road = road_from_points(xy, cfg, source=f"Path on {topic} ({n} poses)")
        except RoadError as exc:
            return PathRoad(None, frame, stamp, n, error=str(exc))
    return PathRoad(road, frame, stamp, n, warnings=tuple(str(w.message) for w in caught))


def _build_in_worker(raw: bytes, cfg: PlannerConfig, topic: str, odom_frame: str | None) -> PathRoad:
    return dataclasses.replace(build_path_road(raw, cfg, topic=topic, odom_frame=odom_frame), in_worker=True)


def _worker_init() -> None:
    """In the worker process: die with the node (Linux); the node's process group covers the rest."""
    from ms_speed_planner.processes import die_with_parent

    die_with_parent()


class PathRoadBuilder:
    """
    Build Path roads in the calling thread, heavy ones in a worker process started on first use.

    Call :meth:`build` from a thread other than the executor's; :meth:`close` ends the worker.
    """

    def __init__(self, *, heavy_bytes: int = HEAVY_PATH_BYTES) -> None:
        self.heavy_bytes = int(heavy_bytes)
        self._pool: ProcessPoolExecutor | None = None
        self._closed = False

    def build(self, raw: bytes, cfg: PlannerConfig, *, topic: str, odom_frame: str | None = None) -> PathRoad:
        """Return the PathRoad of ``raw`` (see :func:`build_path_road`); blocks until it is built."""
        if len(raw) <= self.heavy_bytes or self._closed:
            return build_path_road(raw, cfg, topic=topic, odom_frame=odom_frame)
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_worker_init)
        try:
            return self._pool.submit(_build_in_worker, raw, cfg, topic, odom_frame).result()
        except Exception as exc:  # noqa: BLE001 - the worker died (OOM killer, signal): build it here instead
            if self._closed:
                raise
            self._pool = None
            result = build_path_road(raw, cfg, topic=topic, odom_frame=odom_frame)
            return dataclasses.replace(result, warnings=result.warnings + (
                f"the path worker process failed ({exc!r}); the Path was built in the node's process",))

    def close(self) -> None:
        """End the worker process (a build under way is abandoned)."""
        self._closed = True
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
