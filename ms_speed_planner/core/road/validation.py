"""
Checks shared by every way of building a road, and the construction itself.

Every problem raises :class:`~ms_speed_planner.errors.RoadError` naming the
source and the waypoint.
"""

from __future__ import annotations

import math
import warnings
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from ms_speed_planner.core.road.geodesy import MAX_DLON_DEG, latlon_to_local
from ms_speed_planner.core.road.smoothing import smooth_polyline, wrap
from ms_speed_planner.errors import RoadError

if TYPE_CHECKING:
    from ms_speed_planner.core.road.geometry import Road

DUPLICATE_M = 1e-3           # consecutive points closer than this are one point
MAX_TURN_DEG = 175.0         # a larger turn at one waypoint means the path doubles back


def finite(value: Any, name: str, source: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise RoadError(f"{source}: {name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise RoadError(f"{source}: {name} must be finite, got {value!r}")
    return number


def positive(value: Any, name: str, source: str) -> float:
    number = finite(value, name, source)
    if number <= 0.0:
        raise RoadError(f"{source}: {name} must be > 0, got {value!r}")
    return number


def _vector(values: Any, name: str, source: str) -> np.ndarray:
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise RoadError(f"{source}: {name} must be numbers") from None
    if array.ndim != 1:
        raise RoadError(f"{source}: {name} must be one-dimensional, got shape {array.shape}")
    return array


def _speed_limits(values: Any, n: int, source: str, label: Callable[[int], str]) -> np.ndarray:
    if values is None:
        return np.full(n, np.inf)
    try:
        limits = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise RoadError(f"{source}: speed_limit_mps must be numbers") from None
    if limits.ndim == 0:
        limits = np.full(n, float(limits))
    if limits.shape != (n,):
        raise RoadError(f"{source}: speed limits of shape {limits.shape} for {n} waypoints (need one per waypoint)")
    bad = np.flatnonzero(np.isnan(limits) | (limits <= 0.0))
    if len(bad):
        i = int(bad[0])
        raise RoadError(f"{source}: {label(i)}: speed limit {float(limits[i]):g} m/s must be a positive number "
                        f"(or inf for none)")
    return limits


def build(cls: type, x_m: Any, y_m: Any, speed_limit_mps: Any, *, smoothing_m: float, max_gap_m: float,
           source: str, label: Callable[[int], str]) -> "Road":
    """Check the waypoints, drop duplicates, smooth and return the road (see Road.from_points)."""
    x = _vector(x_m, "x_m", source)
    y = _vector(y_m, "y_m", source)
    if len(x) != len(y):
        raise RoadError(f"{source}: {len(x)} x values but {len(y)} y values")
    smoothing = finite(smoothing_m, "smoothing_m", source)
    if smoothing < 0.0:
        raise RoadError(f"{source}: smoothing_m must be >= 0, got {smoothing_m!r}")
    max_gap = positive(max_gap_m, "max_gap_m", source)
    if len(x) < 2:
        raise RoadError(f"{source}: a road needs at least two points, got {len(x)}")
    bad = np.flatnonzero(~(np.isfinite(x) & np.isfinite(y)))
    if len(bad):
        i = int(bad[0])
        raise RoadError(f"{source}: {label(i)}: coordinate is NaN or infinite (x={float(x[i]):g}, y={float(y[i]):g}); "
                        f"{len(bad)} such point(s)")
    limits = _speed_limits(speed_limit_mps, len(x), source, label)

    step = np.hypot(np.diff(x), np.diff(y))
    keep = np.concatenate([[True], step >= DUPLICATE_M])
    kept = np.flatnonzero(keep)
    if len(kept) < len(x):
        first = int(np.flatnonzero(~keep)[0])
        warnings.warn(f"{source}: dropped {len(x) - len(kept)} consecutive duplicate point(s), "
                      f"the first at {label(first)}", stacklevel=3)
    if len(kept) < 2:
        raise RoadError(f"{source}: fewer than two distinct points ({len(x)} points, all at "
                        f"({x[0]:g}, {y[0]:g}))")
    # of a run of duplicates the position of the first and the limit of the last are kept
    limits = limits[np.append(kept[1:], len(x)) - 1]
    x, y = x[kept], y[kept]
    step = np.hypot(np.diff(x), np.diff(y))
    jumps = np.flatnonzero(step > max_gap)
    if len(jumps):
        i = int(jumps[0])
        raise RoadError(f"{source}: jump of {step[i]:.1f} m between {label(int(kept[i]))} and "
                        f"{label(int(kept[i + 1]))} is larger than max_gap_m = {max_gap:g} m")
    heading = np.arctan2(np.diff(y), np.diff(x))
    turn = np.degrees(np.abs(wrap(np.diff(heading))))
    back = np.flatnonzero(turn > MAX_TURN_DEG)
    if len(back):
        i = int(back[0])
        raise RoadError(f"{source}: the path doubles back at {label(int(kept[i + 1]))} "
                        f"(turn of {turn[i]:.1f} deg)")
    g = smooth_polyline(x, y, smoothing)
    limit_s = np.maximum.accumulate(g.waypoint_s_m)
    limit_s[0] = 0.0
    return cls(source, g.s_m, g.x_m, g.y_m, g.heading_rad, g.curvature_1pm, limit_s, limits, g.waypoint_s_m)


def build_latlon(cls: type, lat_deg: Any, lon_deg: Any, speed_limit_mps: Any, *, smoothing_m: float,
                  max_gap_m: float, source: str, label: Callable[[int], str]) -> "Road":
    lat = _vector(lat_deg, "lat_deg", source)
    lon = _vector(lon_deg, "lon_deg", source)
    if len(lat) != len(lon):
        raise RoadError(f"{source}: {len(lat)} latitudes but {len(lon)} longitudes")
    if len(lat) < 2:
        raise RoadError(f"{source}: a road needs at least two points, got {len(lat)}")
    bad = np.flatnonzero(~(np.isfinite(lat) & np.isfinite(lon)))
    if len(bad):
        i = int(bad[0])
        raise RoadError(f"{source}: {label(i)}: coordinate is NaN or infinite (lat={float(lat[i]):g}, "
                        f"lon={float(lon[i]):g}); {len(bad)} such point(s)")
    for values, name, bound in ((lat, "latitude", 90.0), (lon, "longitude", 180.0)):
        out = np.flatnonzero(np.abs(values) > bound)
        if len(out):
            i = int(out[0])
            raise RoadError(f"{source}: {label(i)}: {name} {values[i]:g} deg is outside "
                            f"[-{bound:g}, {bound:g}]; {len(out)} such point(s)")
    far = np.flatnonzero(np.abs((lon - lon[0] + 180.0) % 360.0 - 180.0) > MAX_DLON_DEG)
    if len(far):
        i = int(far[0])
        raise RoadError(f"{source}: {label(i)} is {abs(lon[i] - lon[0]):.1f} deg of longitude from the first "
                        f"point, too far for a local projection")
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = latlon_to_local(lat, lon, lat0_deg=float(lat[0]), lon0_deg=float(lon[0]))
    return build(cls, x, y, speed_limit_mps, smoothing_m=smoothing_m, max_gap_m=max_gap_m, source=source,
                  label=label)
