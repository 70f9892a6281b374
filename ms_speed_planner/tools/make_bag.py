"""
Recorded drives made from a road file: the human-like driver's drive written as a bag (``make-bag``).
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Callable, Mapping

import numpy as np

from ms_speed_planner.core.driver import human_drive
from ms_speed_planner.errors import BagError, InputError, MsSpeedPlannerError
from ms_speed_planner.interface import DEFAULT_ODOM_TOPIC, DEFAULT_PATH_TOPIC
from ms_speed_planner.io.atomic import StagedOutput
from ms_speed_planner.io.bag import write_drive_bag
from ms_speed_planner.io.messages import NS, OdometrySeries, PathSample

DEFAULT_START_TIME_S = 1_735_689_600.0
"""Bag time of the first message of a made bag: 2025-01-01T00:00:00Z [s since the epoch]."""

MIN_ODOM_RATE_HZ, MAX_ODOM_RATE_HZ = 0.1, 1000.0
"""Odometry rates of a made bag [Hz] (the replay's closed-loop odometry has the same upper bound)."""

MAX_ODOM_MESSAGES = 2_000_000
"""Most odometry messages in one made bag (about 1.5 GB uncompressed; 28 h of driving at 20 Hz)."""

MAX_PATH_POSES = 1_000_000
"""Most poses in one Path message."""

MAX_PATH_MESSAGES = 100_000
"""Most Path messages (a Path repeated every ``path_period_s``)."""

MAX_BAG_TIME_S = float(2**31 - 1)
"""Last time a bag may reach [s since the epoch]: header stamps hold int32 seconds (2038-01-19T03:14:07Z)."""

DRIVER_RANGES = {"a_lat_max_mps2": (0.05, 50.0), "v_max_mps": (0.5, 100.0), "a_accel_mps2": (0.05, 50.0),
                 "a_decel_mps2": (0.05, 50.0)}
"""Accepted ranges of the driver's bounds [SI] (beyond them the drive is not a car's, or never ends)."""

_PROBE_RATE_HZ = 0.01
"""Rate of the drive made first to learn the duration: a sample every 100 s costs no memory [Hz]."""


OPTION_NAMES = {name: name for name in ("rate_hz", "path_spacing_m", "path_period_s", "start_time_s",
                                         *DRIVER_RANGES)}
"""How messages name the options (the command line passes its own names: --odom-rate-hz, ...)."""


def check_drive_bag_size(*, duration_s: float, rate_hz: float, road_length_m: float, path_spacing_m: float,
                         path_period_s: float, start_time_s: float, names: Mapping[str, str] | None = None) -> int:
    """
    Check that a bag of this drive can be written, and return its number of odometry messages.

    ``names`` maps the keyword names of :data:`OPTION_NAMES` to the names messages use.

    Raises
    ------
    InputError
        Naming the option to change: a rate or spacing out of range, more messages or poses than
        the bounds above (memory), or a bag time past what int64 nanoseconds hold.
    """
    n = {**OPTION_NAMES, **(names or {})}
    if not MIN_ODOM_RATE_HZ <= rate_hz <= MAX_ODOM_RATE_HZ:
        raise InputError(f"{n['rate_hz']} {rate_hz:g}: the odometry rate must be in [{MIN_ODOM_RATE_HZ:g}, "
                         f"{MAX_ODOM_RATE_HZ:g}] Hz")
    if not (path_spacing_m > 0.0 and math.isfinite(path_spacing_m)):
        raise InputError(f"{n['path_spacing_m']} {path_spacing_m:g}: the distance between Path poses must be > 0 m")
    if not (path_period_s >= 0.0 and math.isfinite(path_period_s)):
        raise InputError(f"{n['path_period_s']} {path_period_s:g}: the Path's period must be >= 0 s (0: once)")
    if not (start_time_s > 0.0 and math.isfinite(start_time_s)):
        raise InputError(f"{n['start_time_s']} {start_time_s:g}: the bag's start time must be > 0 s (bag time 0 "
                         f"means 'unset' in ROS)")
    if start_time_s + duration_s >= MAX_BAG_TIME_S:
        raise InputError(f"{n['start_time_s']} {start_time_s:g}: the {duration_s:.0f} s drive would end after "
                         f"{MAX_BAG_TIME_S:.0f} s since the epoch (2038-01-19T03:14:07Z), the last time the int32 "
                         f"seconds of a header stamp hold; choose an earlier start")
    n_odom = math.floor(duration_s * rate_hz) + 1
    if n_odom > MAX_ODOM_MESSAGES:
        raise InputError(f"{n['rate_hz']} {rate_hz:g}: the {duration_s:.0f} s drive would be {n_odom:,} odometry "
                         f"messages, more than {MAX_ODOM_MESSAGES:,}; lower the rate or drive a shorter section")
    poses = math.ceil(road_length_m / path_spacing_m) + 1
    if poses > MAX_PATH_POSES:
        raise InputError(f"{n['path_spacing_m']} {path_spacing_m:g}: {road_length_m:.0f} m of road would be "
                         f"{poses:,} poses in one Path, more than {MAX_PATH_POSES:,}; choose a larger spacing")
    n_path = math.floor(duration_s / path_period_s) + 1 if path_period_s > 0.0 else 1
    if n_path > MAX_PATH_MESSAGES:
        raise InputError(f"{n['path_period_s']} {path_period_s:g}: the {duration_s:.0f} s drive would have "
                         f"{n_path:,} Path messages, more than {MAX_PATH_MESSAGES:,}; choose a longer period")
    if n_path * poses > 20 * MAX_PATH_POSES:
        raise InputError(f"{n['path_period_s']} {path_period_s:g}: {n_path:,} Path messages of {poses:,} poses "
                         f"each are {n_path * poses:,} poses, more than {20 * MAX_PATH_POSES:,}; choose a longer "
                         f"period or a larger spacing ({n['path_spacing_m']})")
    return n_odom


@dataclasses.dataclass(frozen=True, eq=False)
class _ReportedOdometry(OdometrySeries):
    """An OdometrySeries that reports, every ``every`` messages, how many have been taken (to write them)."""

    report: Callable[[int, int], None] | None = None
    every: int = 1000

    def message(self, k: int):
        if self.report is not None and k % self.every == 0:
            self.report(k, len(self))
        return super().message(k)


def make_drive_bag(road, out: str | os.PathLike, *, path_spacing_m: float = 2.0, path_period_s: float = 0.0,
                   start_time_s: float = DEFAULT_START_TIME_S, frame_id: str = "map",
                   child_frame_id: str = "base_link", path_topic: str = DEFAULT_PATH_TOPIC,
                   odom_topic: str = DEFAULT_ODOM_TOPIC, storage: str = "mcap", compress: bool = True,
                   custom_data: Mapping[str, str] | None = None, overwrite: bool = False,
                   progress: Callable[[int, int], None] | None = None, option_names: Mapping[str, str] | None = None,
                   **driver: float):
    """
    Drive a road with the human-like driver and write the drive as a bag.

    Parameters
    ----------
    road : ms_speed_planner.core.road.Road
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
    overwrite : bool
        Replace an existing ``out`` once the new bag is complete.
    progress : callable, optional
        Called as ``progress(messages_written, messages)`` every thousand odometry messages.
    option_names : mapping, optional
        Names of the options in messages (see :func:`check_drive_bag_size`).
    **driver
        Keyword arguments of :func:`ms_speed_planner.core.driver.human_drive`
        (a_lat_max_mps2, v_max_mps, a_accel_mps2, a_decel_mps2, rate_hz, ...).

    Returns
    -------
    drive : ms_speed_planner.core.driver.DriveProfile
        The drive written.

    Raises
    ------
    InputError
        A bad option, or a bag too large (see :func:`check_drive_bag_size`), before any work.
    BagError
        ``out`` exists (and not ``overwrite``) or cannot be written.
    """
    rate_hz = float(driver.get("rate_hz", 20.0))
    names = {**OPTION_NAMES, **(option_names or {})}
    for key, (lo, hi) in DRIVER_RANGES.items():
        if key in driver and not lo <= driver[key] <= hi:
            raise InputError(f"{names[key]} {driver[key]:g}: must be in [{lo:g}, {hi:g}]")
    with StagedOutput(out, overwrite=overwrite, error=BagError) as staged:   # the output is checked first
        duration_s = 0.0
        if MIN_ODOM_RATE_HZ <= rate_hz <= MAX_ODOM_RATE_HZ:
            # the duration does not depend on the rate: a drive sampled every 100 s gives it (to within 50 s)
            # without the memory of the real one
            probe = human_drive(road, **{**driver, "rate_hz": _PROBE_RATE_HZ})
            duration_s = float(probe.t_s[-1]) + 0.5 / _PROBE_RATE_HZ
        check_drive_bag_size(duration_s=duration_s, rate_hz=rate_hz, road_length_m=float(road.length_m),
                             path_spacing_m=path_spacing_m, path_period_s=path_period_s,
                             start_time_s=start_time_s, names=names)
        drive = _write(road, staged, drive_options=driver, path_spacing_m=path_spacing_m,
                       path_period_s=path_period_s, start_time_s=start_time_s, frame_id=frame_id,
                       child_frame_id=child_frame_id, path_topic=path_topic, odom_topic=odom_topic,
                       storage=storage, compress=compress, custom_data=custom_data, progress=progress)
        staged.commit()
    return drive


def _write(road, staged: StagedOutput, *, drive_options: Mapping[str, float], path_spacing_m: float,
           path_period_s: float, start_time_s: float, frame_id: str, child_frame_id: str, path_topic: str,
           odom_topic: str, storage: str, compress: bool, custom_data: Mapping[str, str] | None,
           progress: Callable[[int, int], None] | None):
    drive = human_drive(road, **drive_options)
    t0 = int(round(start_time_s * NS))
    samples = road.resample(path_spacing_m)
    path = PathSample(t_ns=t0, frame_id=frame_id, x_m=samples.x_m, y_m=samples.y_m, yaw_rad=samples.heading_rad)
    t_ns = t0 + np.round(drive.t_s * NS).astype(np.int64)
    odom = _ReportedOdometry(t_ns=t_ns, stamp_ns=t_ns.copy(), x_m=drive.x_m, y_m=drive.y_m,
                             yaw_rad=drive.heading_rad, v_mps=drive.v_mps, yaw_rate_radps=drive.yaw_rate_radps,
                             frame_id=frame_id, child_frame_id=child_frame_id, report=progress)
    # written whole into the staging directory (write_drive_bag stages it once more, inside), then committed
    try:
        write_drive_bag(staged.path, odometry=odom, path=path, path_period_s=path_period_s, path_topic=path_topic,
                        odom_topic=odom_topic, storage=storage, compress=compress, custom_data=custom_data)
    except MsSpeedPlannerError as exc:   # "disk full writing <the staging path>": name the destination
        raise type(exc)(str(exc).replace(str(staged.path), str(staged.destination))) from None
    if progress is not None:
        progress(len(odom), len(odom))
    return drive
