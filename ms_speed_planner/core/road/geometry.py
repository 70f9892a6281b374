"""
The road: position, heading, curvature and speed limit as functions of arc length.

A :class:`Road` is built from waypoints (local x/y metres or WGS84 lat/lon;
files are read by :mod:`ms_speed_planner.io.road_files`) and answers, for an
arc length ``s_m``, the position, heading, signed curvature (left positive)
and speed limit, all by table look-up (``np.interp``), plus the projection
of a point onto the road.  How the waypoints become a smooth curve is in
``docs/road_geometry.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ms_speed_planner.core.road.smoothing import wrap
from ms_speed_planner.core.road.validation import build, build_latlon, finite, positive
from ms_speed_planner.errors import RoadError

__all__ = ["Road", "RoadSamples"]

_DEFAULT_WINDOW_M = 100.0     # default search half-window of Road.project around a guess
MAX_SAMPLES = 50_000_000
"""Most samples :meth:`Road.resample` makes (1 cm over 500 km): beyond, a spacing is a mistake."""
MIN_SLICE_M = 0.01
"""Shortest :meth:`Road.slice` [m]: the road tables need two distinct arc lengths."""


@dataclass(frozen=True, eq=False)
class RoadSamples:
    """
    A road sampled at given arc lengths; all arrays have the same length.

    Attributes
    ----------
    s_m : numpy.ndarray
        Arc length from the start of the road [m].
    x_m, y_m : numpy.ndarray
        Position, local East and North [m].
    heading_rad : numpy.ndarray
        Direction of travel, anticlockwise from East, wrapped to [-pi, pi) [rad].
    curvature_1pm : numpy.ndarray
        Signed curvature, positive where the road turns left [1/m].
    speed_limit_mps : numpy.ndarray
        Speed limit [m/s]; ``np.inf`` where the road gives none.
    """

    s_m: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    heading_rad: np.ndarray
    curvature_1pm: np.ndarray
    speed_limit_mps: np.ndarray



def _table(values: Any) -> np.ndarray:
    # a private copy, left writable: np.interp copies read-only inputs, which costs 50 us per call
    return np.array(values, dtype=float)


@dataclass(frozen=True, eq=False, repr=False)
class Road:
    """
    A planar road: position, heading, curvature and speed limit as functions of arc length.

    Build it with :meth:`from_points`, :meth:`from_latlon` or
    :func:`load_road`; the constructor takes the internal tables.  A road is
    immutable (attributes cannot be set, arrays handed out are read-only)
    and can be pickled.  Every query clips the arc length ``s_m`` to
    [0, ``length_m``] and is vectorised: an array in gives arrays of the
    same shape out, a scalar gives a scalar.

    Attributes
    ----------
    source : str
        Where the road came from (file name, ``"<arrays>"``, ``"<Path message>"``), for messages.
    length_m : float
        Arc length of the road [m].
    waypoint_s_m : numpy.ndarray
        Arc length where the road passes each distinct input waypoint [m]
        (first 0, last ``length_m``); speed limits change there.
    """

    source: str
    _s: np.ndarray           # table, spacing <= 1 m
    _x: np.ndarray
    _y: np.ndarray
    _heading: np.ndarray     # unwrapped
    _curvature: np.ndarray
    _limit_s: np.ndarray     # where each speed limit starts (first 0)
    _limit_mps: np.ndarray
    _waypoint_s: np.ndarray

    def __post_init__(self) -> None:
        for name in ("_s", "_x", "_y", "_heading", "_curvature", "_limit_s", "_limit_mps", "_waypoint_s"):
            object.__setattr__(self, name, _table(getattr(self, name)))
        if len(self._s) < 2 or not len(self._s) == len(self._x) == len(self._y) == len(self._heading) \
                == len(self._curvature) or len(self._limit_s) != len(self._limit_mps) or len(self._limit_s) < 1:
            raise RoadError(f"{self.source}: inconsistent road tables")

    # --- construction -------------------------------------------------------------------------
    @classmethod
    def from_points(cls, x_m, y_m, *, speed_limit_mps=None, smoothing_m: float = 2.0,
                    max_gap_m: float = 10000.0, source: str = "<arrays>") -> "Road":
        """
        Build a road from waypoints in local metres, in driving order.

        Parameters
        ----------
        x_m, y_m : array_like
            Waypoints, East and North [m].
        speed_limit_mps : float or array_like, optional
            Speed limit [m/s] per waypoint, holding from that waypoint to the
            next; ``np.inf`` for none.  One value applies to the whole road.
            Default: no limit anywhere.
        smoothing_m : float, optional
            Tolerance of the smoothing [m]: how far the road may move away
            from the corner-rounded polyline to spread its curvature (module
            docstring).  ``PlannerConfig.road_smoothing_m``.
        max_gap_m : float, optional
            Largest distance allowed between consecutive waypoints [m].
            ``PlannerConfig.road_max_gap_m``.
        source : str, optional
            Name of the input, used in error messages.

        Raises
        ------
        RoadError
            On malformed input; the message names ``source`` and the waypoint.
        """
        return build(cls, x_m, y_m, speed_limit_mps, smoothing_m=smoothing_m, max_gap_m=max_gap_m,
                      source=source, label=lambda i: f"point {i}")

    @classmethod
    def from_latlon(cls, lat_deg, lon_deg, *, speed_limit_mps=None, smoothing_m: float = 2.0,
                    max_gap_m: float = 10000.0, source: str = "<arrays>") -> "Road":
        """
        Build a road from WGS84 waypoints, in driving order.

        The waypoints are projected with :func:`latlon_to_local` about the
        first one (transverse Mercator, WGS84, scale 1), which becomes (0, 0).
        Other parameters as in :meth:`from_points`.

        Parameters
        ----------
        lat_deg, lon_deg : array_like
            Latitude in [-90, 90] and longitude in [-180, 180] [deg].
        """
        return build_latlon(cls, lat_deg, lon_deg, speed_limit_mps, smoothing_m=smoothing_m,
                             max_gap_m=max_gap_m, source=source, label=lambda i: f"point {i}")

    # --- queries ------------------------------------------------------------------------------
    @property
    def length_m(self) -> float:
        """Arc length of the road [m]."""
        return float(self._s[-1])

    @property
    def waypoint_s_m(self) -> np.ndarray:
        """Arc length where the road passes each distinct input waypoint [m] (read-only)."""
        view = self._waypoint_s.view()
        view.setflags(write=False)
        return view

    def position(self, s_m) -> tuple[np.ndarray, np.ndarray]:
        """
        Return the position at arc length ``s_m`` [m].

        Returns
        -------
        x_m, y_m : numpy.ndarray or float
            East and North [m].
        """
        s = np.asarray(s_m, dtype=float)
        return np.interp(s, self._s, self._x), np.interp(s, self._s, self._y)

    def heading(self, s_m) -> np.ndarray:
        """Return the direction of travel at ``s_m`` [rad], anticlockwise from East, in [-pi, pi)."""
        return wrap(np.interp(np.asarray(s_m, dtype=float), self._s, self._heading))

    def curvature(self, s_m) -> np.ndarray:
        """Return the signed curvature at ``s_m`` [1/m], positive where the road turns left."""
        return np.interp(np.asarray(s_m, dtype=float), self._s, self._curvature)

    def speed_limit(self, s_m) -> np.ndarray:
        """Return the speed limit at ``s_m`` [m/s]; ``np.inf`` where there is none."""
        k = np.searchsorted(self._limit_s, np.asarray(s_m, dtype=float), side="right") - 1
        return self._limit_mps[np.maximum(k, 0)]

    def resample(self, ds_m: float) -> RoadSamples:
        """
        Sample the road every ``ds_m`` metres from 0, with both ends included.

        Parameters
        ----------
        ds_m : float
            Spacing [m], > 0.  The last interval is the remainder, in (0, ``ds_m``].

        Returns
        -------
        RoadSamples
            Arc length, position, heading, curvature and speed limit at each sample.
        """
        ds = positive(ds_m, "ds_m", self.source)
        if self.length_m / ds > MAX_SAMPLES:
            raise RoadError(f"{self.source}: ds_m {ds_m!r} gives {self.length_m / ds:.3g} samples over "
                            f"{self.length_m:.1f} m (at most {MAX_SAMPLES:,})")
        count = int(math.floor(self.length_m / ds + 1e-9))
        s = ds * np.arange(count + 1, dtype=float)
        if self.length_m - s[-1] > 1e-9 * max(1.0, self.length_m):
            s = np.append(s, self.length_m)
        else:
            s[-1] = self.length_m
        x, y = self.position(s)
        return RoadSamples(s, x, y, self.heading(s), self.curvature(s), self.speed_limit(s))

    def project(self, x_m, y_m, *, s_guess_m=None, window_m=None) -> tuple[float, float]:
        """
        Return the arc length of the point of the road nearest to (x_m, y_m) and the offset from it.

        Parameters
        ----------
        x_m, y_m : float
            Point, East and North [m].
        s_guess_m : float, optional
            Where to look [m]: only ``[s_guess_m - window_m, s_guess_m +
            window_m]`` is searched (fast, and it keeps to the right branch
            where the road passes near itself).  Without it the whole road is
            searched.
        window_m : float, optional
            Half width of the searched stretch around the guess [m]; default 100 m.

        Returns
        -------
        s_m : float
            Arc length of the nearest point [m] (the end of the searched
            stretch if the nearest point lies beyond it).
        offset_m : float
            Signed distance from the road [m], positive to the left of the
            direction of travel (beyond an end: the offset from the end's tangent).
        """
        px = finite(x_m, "x_m", self.source)
        py = finite(y_m, "y_m", self.source)
        s_tab, x_tab, y_tab = self._s, self._x, self._y
        last = len(s_tab) - 1
        if s_guess_m is None:
            lo, hi = 0, last + 1
        else:
            guess = finite(s_guess_m, "s_guess_m", self.source)
            half = _DEFAULT_WINDOW_M if window_m is None else positive(window_m, "window_m", self.source)
            lo = max(int(np.searchsorted(s_tab, guess - half)) - 1, 0)
            hi = min(int(np.searchsorted(s_tab, guess + half, side="right")) + 1, last + 1)
            if hi - lo < 2:   # guess far beyond an end
                lo, hi = (0, 2) if guess < 0.0 else (last - 1, last + 1)
        dx = x_tab[lo:hi] - px
        dy = y_tab[lo:hi] - py
        i = lo + int(np.argmin(dx * dx + dy * dy))
        best = None
        for a in (i - 1, i):
            if a < max(lo - 1, 0) or a + 1 > min(hi, last):
                continue
            ex, ey = x_tab[a + 1] - x_tab[a], y_tab[a + 1] - y_tab[a]
            seg2 = ex * ex + ey * ey
            t = min(max(((px - x_tab[a]) * ex + (py - y_tab[a]) * ey) / seg2, 0.0), 1.0) if seg2 > 0 else 0.0
            fx, fy = x_tab[a] + t * ex, y_tab[a] + t * ey
            d2 = (px - fx) ** 2 + (py - fy) ** 2
            if best is None or d2 < best[0]:
                best = (d2, a, t, fx, fy, ex, ey, seg2)
        _, a, t, fx, fy, ex, ey, seg2 = best
        s = float(s_tab[a] + t * (s_tab[a + 1] - s_tab[a]))
        offset = float((ex * (py - fy) - ey * (px - fx)) / math.sqrt(seg2)) if seg2 > 0 else 0.0
        return s, offset

    def same_geometry(self, other: "Road") -> bool:
        """Return whether ``other`` is the same road: equal tables of position, heading, curvature and limits."""
        names = ("_s", "_x", "_y", "_heading", "_curvature", "_limit_s", "_limit_mps")
        return other is self or all(np.array_equal(getattr(self, n), getattr(other, n)) for n in names)

    def with_speed_limits(self, s_start_m, s_end_m, speed_limit_mps) -> "Road":
        """
        Return this road with extra speed limits over intervals of arc length (the lower limit wins).

        Parameters
        ----------
        s_start_m, s_end_m, speed_limit_mps : array_like
            Interval k is [s_start_m[k], s_end_m[k]) with the limit speed_limit_mps[k] [m/s] (> 0).

        Raises
        ------
        RoadError
            Arrays of different lengths, an empty or reversed interval, a limit that is not > 0.
        """
        try:
            a = np.atleast_1d(np.asarray(s_start_m, dtype=float))
            b = np.atleast_1d(np.asarray(s_end_m, dtype=float))
            lim = np.atleast_1d(np.asarray(speed_limit_mps, dtype=float))
        except (TypeError, ValueError):
            raise RoadError(f"{self.source}: speed-limit intervals must be numbers") from None
        if not a.shape == b.shape == lim.shape or a.ndim != 1:
            raise RoadError(f"{self.source}: speed-limit intervals need arrays of one length, got "
                            f"{a.shape}, {b.shape}, {lim.shape}")
        bad = np.flatnonzero(~(np.isfinite(a) & np.isfinite(b) & (b > a) & (lim > 0.0) & ~np.isnan(lim)))
        if bad.size:
            k = int(bad[0])
            raise RoadError(f"{self.source}: speed-limit interval {k} [{a[k]:g}, {b[k]:g}) m at {lim[k]:g} m/s: "
                            "the interval must be non-empty and the limit > 0")
        edges = np.unique(np.clip(np.concatenate([self._limit_s, a, b]), 0.0, self.length_m))
        values = self.speed_limit(edges)
        for lo, hi, v in zip(a, b, lim):
            inside = (edges >= lo) & (edges < hi)
            values[inside] = np.minimum(values[inside], v)
        return Road(self.source, self._s, self._x, self._y, self._heading, self._curvature, edges, values,
                    self._waypoint_s)

    def slice(self, s_start_m, s_end_m) -> "Road":
        """
        Return the part of the road between two arc lengths [m]; its arc length restarts at 0.

        The geometry is that of this road (not smoothed again).  The speed
        limit in force at ``s_start_m`` holds from the new start.
        """
        a = finite(s_start_m, "s_start_m", self.source)
        b = finite(s_end_m, "s_end_m", self.source)
        tol = 1e-6 * max(1.0, self.length_m)
        if a < -tol or b > self.length_m + tol or b - a < MIN_SLICE_M:
            raise RoadError(f"{self.source}: cannot slice [{a:g}, {b:g}] m out of a road of "
                            f"{self.length_m:.3f} m (need 0 <= start, start + {MIN_SLICE_M:g} m <= end <= length)")
        a, b = max(a, 0.0), min(b, self.length_m)
        inner = (self._s > a) & (self._s < b)
        s = np.concatenate([[a], self._s[inner], [b]])
        x, y = self.position(s)
        heading = np.interp(s, self._s, self._heading)
        keep = (self._limit_s > a) & (self._limit_s < b)
        limit_s = np.concatenate([[0.0], self._limit_s[keep] - a])
        limit = np.concatenate([[float(self.speed_limit(a))], self._limit_mps[keep]])
        inside = self._waypoint_s[(self._waypoint_s > a) & (self._waypoint_s < b)] - a
        waypoints = np.concatenate([[0.0], inside, [b - a]])   # first 0, last the length, as documented
        return Road(f"{self.source}[{a:.1f}:{b:.1f} m]", s - a, x, y, heading, self.curvature(s),
                    limit_s, limit, waypoints)

    def __repr__(self) -> str:
        return f"Road(source={self.source!r}, length_m={self.length_m:.1f}, waypoints={len(self._waypoint_s)})"
