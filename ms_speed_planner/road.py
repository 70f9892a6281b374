"""
Road geometry: waypoints to a smooth planar curve with continuous curvature.

A :class:`Road` is built from waypoints (local x/y metres, WGS84 lat/lon, or
a CSV, GPX or GeoJSON file) and answers, for an arc length ``s_m``, the
position, heading, signed curvature (left positive) and speed limit, all by
table look-up (``np.interp``), plus the projection of a point onto the road.
Every input problem raises :class:`~ms_speed_planner.errors.RoadError`
naming the source and the problem.

Projection
----------
lat/lon go to local East/North metres with a transverse Mercator on WGS84
centred on the first waypoint, scale 1 (``+proj=tmerc +lat_0=lat[0]
+lon_0=lon[0] +k=1``), as in the bundled route files: their lat/lon give back
their ``x_m, y_m`` to 7 mm (the lat/lon are rounded to 5 decimals).

Geometry: why not a spline through the waypoints
------------------------------------------------
Real polylines are simplified: 30-100 m between waypoints in curves, up to
5.5 km on motorway straights, single waypoints with 15-28 deg corners, and
2-30 m with noise on mountain passes.  Measured on the bundled roads (minimum
radius of the curve, 1 m samples): an interpolating cubic spline in chord
length gives 224 m on the A1 and 4.8 m at the Furka; a smoothing spline of
the waypoints (``splprep``, RMS 2 m) 299 m, but 11 m on the A16 and 1.9 m at
the Furka; one of the polyline resampled every 5 m 303 m / 252 m / 1.9 m,
with waypoints up to 9.4 m off the curve (FITPACK puts 280 knots on 129 km).
A position spline also shrinks tight circles by about (l/R)^4 for a
smoothing length l.  So the curvature is built directly instead:

1. **Corner rounding.**  Each interior waypoint becomes a circular arc
   tangent to both of its segments.  Each segment is shared between its two
   end waypoints in proportion to their turns (at least 10 % each; a road
   end takes none), and a waypoint's tangent length is the smaller of its
   two shares, so arcs never overlap and neighbouring corners get about the
   same radius 2 L / (turn_a + turn_b): a sampled circle gives arcs of its
   own radius, and a 20 deg corner between kilometre-long segments an arc of
   kilometres, not a kink.  An arc tangent to both segments passes inside
   its waypoint (shrinking a sampled circle's radius by cos(turn/2), 2 % at
   20 m spacing on R = 50 m), so six fixed-point steps move each control
   vertex outward until the arcs pass through the waypoints, by at most
   15 % of the shorter segment.  The result is exact on lines and circles,
   G1, with piecewise-constant curvature.
2. **Curvature smoothing.**  The heading at s is the mean heading of the
   rounded polyline over a window [s - l/2, s + l/2].  This keeps straight
   lines and circular arcs exactly and the heading between curves, and turns
   each step of curvature into a linear ramp of length l, i.e. a clothoid as
   in road design.  The window starts at three local waypoint spacings (the
   scale of the rounding's artefacts: consecutive arcs of a sampled curve
   differ in curvature), at most 500 m, and is narrowed four times by
   sqrt(delta / deviation) where the finished road would be farther than the
   tolerance ``smoothing_m`` (delta) from the rounded polyline.  It is kept
   within 2-500 m, grows by at most 0.25 m per m, is averaged over +-5 m
   (three passes) so that its slope is continuous, which makes the
   curvature continuous, and it never reaches beyond the road's ends.
   Tying the window to the spacing makes the smoothing nearly idempotent:
   a road resampled every 2 m and built again from the samples (as the node
   does with a Path) keeps its length and curvature (A1: within 1e-5 1/m;
   Furka: 0.7 m shorter, curvature within 3 % of its peak).  A window as
   wide as the tolerance allows, tried first, smoothed again at every pass:
   the rebuilt Furka was 28 m shorter and its sharpest hairpin 20 % wider.
   The price: a dense noisy trace (GPS every metre) is not denoised beyond
   three spacings; resample it coarser first.
3. **Drift correction.**  Integrating that heading cuts every curve a
   little, and the cuts add up (about 0.5 m per hairpin, all the same way up
   a zig-zag pass).  The offset from the rounded polyline is constant except
   within half a window of a change of curvature, so a cubic smoothing
   spline of it (``make_smoothing_spline``), with a cut-off length of four
   windows there, falling by 1 m per m away from it and growing again in
   the middle of long straights (10-2000 m, set through the weights so that
   the spline stays C2 however the cut-off varies), pulls the road back
   without adding curvature kinks.
4. **Tables.**  The road is tabulated every 0.25-1 m (1/20 of the smallest
   corner radius), re-parameterised by its true arc length (sum of chords);
   heading and curvature come from finite differences of the positions.

So ``smoothing_m`` is the largest distance the smoothing may move the road
away from the rounded polyline (PlannerConfig.road_smoothing_m calls it an
RMS tolerance; here it is nearer a maximum): the distance to the waypoints
comes out at most 2.2 m for 2 m on the bundled roads.  At
``smoothing_m = 0`` the road is the rounded polyline with 2 m curvature
ramps.

Measured (``smoothing_m = 2``; curvature sampled every 1 m; the three-point
circle through consecutive waypoints is given for reference):

==========================  =======  ========  =====  ===========  =========  =======  ========
road                        length   |rho|     R min  3-pt circle  1 m with   largest  waypoint
                            vs poly  max       [m]    R min [m]    |rho| >    jump in  off road
                                     [1/m]                         1/250 m    1 m      max [m]
==========================  =======  ========  =====  ===========  =========  =======  ========
a1_s_firenze_arezzo_chiusi  -0.02 %  0.00360   278    285          0          6.3e-5   2.1
a16_e_baiano_avellino       +0.04 %  0.00601   166    293          106        7.9e-5   2.1
alps_furka_pass_west        -0.12 %  0.143     7.0    7.3          4195       1.0e-2   2.1
==========================  =======  ========  =====  ===========  =========  =======  ========

(Over the other shared routes: A1 northbound 292 m, A23 538 m / 644 m,
A27 291 m, A16 westbound 196 m, Susten 9.4 m, Grimsel 12 m, Splugen 2.8 m,
as its three-point radius.)  The A16's smallest radius is at waypoints
37-38, a 10 deg and a 23 deg corner 71 m apart between 481 m and 367 m
segments: taking the long segments as straight, as this method does, the
turn has to happen near those two waypoints; the three-point circle assumes
that the road curves all along the long segments.  The data cannot tell; a larger ``smoothing_m`` spreads such
corners more (A16 R min 257 m at 5 m, 281 m at 10 m, the waypoints then up
to 5 m / 10 m off the road; A1 307 m at either, where three spacings are
the limit; the Furka does not change).

Known limits: the first and last half segments are straight (a polyline's
first segment is a chord) and the end segments may turn by up to about a
degree as the corners next to them are fitted through their waypoints, so
curvature is not reliable within about one segment of either end.  Where a
straight meets a densely sampled curve, the fit through the waypoints
overshoots by a few per cent (a 90 deg, R = 100 m turn sampled every 20 m:
+4 % in the curve, -2 % reverse curvature before it; a 90 deg corner at a
single waypoint between collinear ones: -9 %).  An isolated corner
much sharper than its neighbours (83 deg at one Susten waypoint) is rounded
inside the waypoint by up to 15 % of the shorter segment plus
``smoothing_m`` (7.5 m there).

Cost: building the 129 km A1 takes about 0.35 s; ``curvature`` of 100
points 4 us, ``position`` 8 us, ``speed_limit`` 3 us, ``project`` 11 us with
a guess and 0.4 ms without.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
from scipy.interpolate import make_smoothing_spline

from ms_speed_planner.errors import RoadError

__all__ = ["Road", "RoadSamples", "latlon_to_local", "load_road"]

# --- WGS84 and Krueger's series for the transverse Mercator projection ---------------------------
_WGS84_A_M = 6378137.0
_WGS84_F = 1.0 / 298.257223563
_N = _WGS84_F / (2.0 - _WGS84_F)                  # third flattening
_ECC = math.sqrt(_WGS84_F * (2.0 - _WGS84_F))     # first eccentricity
_RECTIFYING_RADIUS_M = _WGS84_A_M / (1.0 + _N) * (1.0 + _N**2 / 4.0 + _N**4 / 64.0)
_KRUEGER_ALPHA = (
    _N / 2.0 - 2.0 * _N**2 / 3.0 + 5.0 * _N**3 / 16.0 + 41.0 * _N**4 / 180.0,
    13.0 * _N**2 / 48.0 - 3.0 * _N**3 / 5.0 + 557.0 * _N**4 / 1440.0,
    61.0 * _N**3 / 240.0 - 103.0 * _N**4 / 140.0,
    49561.0 * _N**4 / 161280.0,
)
_MAX_DLON_DEG = 60.0   # the series is meant for a local frame; farther points are refused

# --- geometry (the module docstring says why) -----------------------------------------------------
_GRID_MIN_M = 0.25            # finest internal table spacing
_GRID_MAX_M = 1.0             # coarsest internal table spacing
_GRID_PER_RADIUS = 0.05       # table spacing / smallest corner radius
_MAX_GRID_POINTS = 2_000_000
_DUPLICATE_M = 1e-3           # consecutive points closer than this are one point
_MAX_TURN_DEG = 175.0         # a larger turn at one waypoint means the path doubles back
_CORRECTION_ITERATIONS = 6
_MAX_SHIFT_FRACTION = 0.15    # largest move of a control vertex / its shorter segment
_MIN_SHARE = 0.1              # smallest share of a segment given to either end vertex
_SPACINGS_PER_WINDOW = 3.0    # heading-averaging window: widest, in waypoint spacings
_WINDOW_MIN_M = 2.0           # ... shortest
_WINDOW_MAX_M = 500.0         # ... longest
_WINDOW_SLOPE = 0.25          # ... fastest growth along the road [m/m]
_WINDOW_SMOOTHING_M = 5.0     # ... half width of the averages that make it smooth
_WINDOW_ITERATIONS = 4
_DRIFT_FACTOR = 4.0           # cut-off length of the drift correction / heading window
_DRIFT_MIN_M = 10.0
_DRIFT_MAX_M = 2000.0
_KNOTS_PER_SCALE = 8.0        # knots of the drift-correction spline per cut-off length
_DEFAULT_WINDOW_M = 100.0     # default search half-window of Road.project around a guess


def latlon_to_local(lat_deg, lon_deg, *, lat0_deg: float, lon0_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """
    Project WGS84 latitude/longitude to local East/North metres.

    Transverse Mercator on the WGS84 ellipsoid centred on
    ``(lat0_deg, lon0_deg)`` with scale factor 1 (``+proj=tmerc +lat_0=lat0
    +lon_0=lon0 +k=1 +ellps=WGS84``), the projection of the bundled route
    files.  It is evaluated with Krueger's series to fourth order in the third
    flattening, accurate to well below a millimetre within a few hundred
    kilometres of the centre; the scale error of the projection itself is
    below 1e-4 within 90 km east or west of the centre.

    Parameters
    ----------
    lat_deg, lon_deg : array_like
        Latitude and longitude [deg].
    lat0_deg, lon0_deg : float
        Centre of the projection [deg]; it maps to (0, 0).

    Returns
    -------
    x_m, y_m : numpy.ndarray
        East and North coordinates [m].
    """
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    dlon = np.radians((np.asarray(lon_deg, dtype=float) - lon0_deg + 180.0) % 360.0 - 180.0)
    xi_c, eta_c = _gauss_schreiber(lat, dlon)
    xi0_c, _ = _gauss_schreiber(np.radians(float(lat0_deg)), 0.0)
    xi, eta, xi0 = xi_c, eta_c, xi0_c
    for j, alpha in enumerate(_KRUEGER_ALPHA, start=1):
        xi = xi + alpha * np.sin(2 * j * xi_c) * np.cosh(2 * j * eta_c)
        eta = eta + alpha * np.cos(2 * j * xi_c) * np.sinh(2 * j * eta_c)
        xi0 = xi0 + alpha * np.sin(2 * j * xi0_c)
    return _RECTIFYING_RADIUS_M * eta, _RECTIFYING_RADIUS_M * (xi - xi0)


def _gauss_schreiber(lat_rad: Any, dlon_rad: Any) -> tuple[np.ndarray, np.ndarray]:
    """Return the spherical transverse Mercator coordinates (xi', eta') of the conformal latitude."""
    sin_lat = np.sin(lat_rad)
    tau = np.sinh(np.arctanh(sin_lat) - _ECC * np.arctanh(_ECC * sin_lat))
    xi = np.arctan2(tau, np.cos(dlon_rad))
    eta = np.arctanh(np.sin(dlon_rad) / np.sqrt(1.0 + tau * tau))
    return np.asarray(xi, dtype=float), np.asarray(eta, dtype=float)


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


# ================================================================================================
# geometry


def _wrap(angle_rad: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (angle_rad + np.pi) % (2.0 * np.pi) - np.pi


def _sinc(x: np.ndarray) -> np.ndarray:
    """Return sin(x)/x (1 at 0)."""
    return np.sinc(x / np.pi)


@dataclass(frozen=True, eq=False)
class _Pieces:
    """A G1 chain of lines and circular arcs: the polyline with its corners rounded."""

    u0_m: np.ndarray        # arc length at the start of each piece
    length_m: np.ndarray
    x0_m: np.ndarray
    y0_m: np.ndarray
    heading0_rad: np.ndarray  # unwrapped
    kappa_1pm: np.ndarray     # 0 on lines
    mid_u_m: np.ndarray       # arc length of the middle of the arc of each interior vertex
    mid_x_m: np.ndarray
    mid_y_m: np.ndarray

    @property
    def total_m(self) -> float:
        return float(self.u0_m[-1] + self.length_m[-1])

    def _locate(self, u_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = np.clip(np.searchsorted(self.u0_m, u_m, side="right") - 1, 0, len(self.u0_m) - 1)
        return k, u_m - self.u0_m[k]

    def evaluate(self, u_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the position (complex, x + iy) and unwrapped heading at arc lengths ``u_m``."""
        k, t = self._locate(u_m)
        half = 0.5 * self.kappa_1pm[k] * t
        z = (self.x0_m[k] + 1j * self.y0_m[k]) + t * _sinc(half) * np.exp(1j * (self.heading0_rad[k] + half))
        return z, self.heading0_rad[k] + self.kappa_1pm[k] * t

    def heading_integral(self, u_m: np.ndarray) -> np.ndarray:
        """Return the integral of the (piecewise-linear) heading from 0 to ``u_m`` [rad m]."""
        lengths = self.length_m
        at_start = np.concatenate([[0.0], np.cumsum(self.heading0_rad * lengths
                                                     + 0.5 * self.kappa_1pm * lengths**2)[:-1]])
        k, t = self._locate(np.clip(u_m, 0.0, self.total_m))
        return at_start[k] + self.heading0_rad[k] * t + 0.5 * self.kappa_1pm[k] * t * t


def _turns(q: np.ndarray) -> np.ndarray:
    """Return the signed turn at each interior vertex of the polygon ``q`` (n, 2) [rad], left positive."""
    seg = np.diff(q, axis=0)
    return _wrap(np.diff(np.arctan2(seg[:, 1], seg[:, 0])))


def _shares(turn: np.ndarray) -> np.ndarray:
    """
    Return the fraction of each segment that goes to its end vertex.

    Each segment is shared between its two end vertices in proportion to
    their turns, so that two neighbouring corners get about the same radius,
    2 L / (turn_a + turn_b).  Each vertex keeps at least ``_MIN_SHARE`` (a
    vertex on a straight may turn once its neighbour is moved); a road end
    takes none.
    """
    if len(turn) == 0:
        return np.array([0.5])
    weight = np.abs(turn)
    both = weight[:-1] + weight[1:]
    inner = np.where(both > 0.0, weight[1:] / np.where(both > 0.0, both, 1.0), 0.5)
    return np.concatenate([[1.0], _MIN_SHARE + (1.0 - 2.0 * _MIN_SHARE) * inner, [0.0]])


def _round_corners(q: np.ndarray, to_end: np.ndarray) -> _Pieces:
    """
    Replace each interior vertex of the polygon ``q`` (n, 2) by a circular arc tangent to both segments.

    A vertex's tangent length is the smaller of its shares of its two
    segments; ``to_end`` is the fraction of each segment given to its end
    vertex (:func:`_shares`).
    """
    seg = np.diff(q, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    turn = _turns(q)
    heading = math.atan2(seg[0, 1], seg[0, 0]) + np.concatenate([[0.0], np.cumsum(turn)])
    share_end = length * to_end           # share of segment j given to vertex j+1
    share_start = length - share_end      # share of segment j given to vertex j
    tangent = np.minimum(share_end[:-1], share_start[1:])
    half = 0.5 * np.abs(turn)
    arc = 2.0 * tangent * np.where(half < 1e-8, 1.0, half / np.tan(np.maximum(half, 1e-8)))
    direction = seg / length[:, None]
    arc_start = q[1:-1] - tangent[:, None] * direction[:-1]
    line_start = np.vstack([q[:1], q[1:-1] + tangent[:, None] * direction[1:]])
    line_len = np.maximum(length - np.concatenate([[0.0], tangent]) - np.concatenate([tangent, [0.0]]), 0.0)
    n_pieces = 2 * len(length) - 1       # line 0, arc 1, line 1, ..., arc n-2, line n-2
    lengths, x0, y0, h0, kappa = (np.zeros(n_pieces) for _ in range(5))
    lengths[0::2], lengths[1::2] = line_len, arc
    x0[0::2], y0[0::2] = line_start[:, 0], line_start[:, 1]
    x0[1::2], y0[1::2] = arc_start[:, 0], arc_start[:, 1]
    h0[0::2], h0[1::2] = heading, heading[:-1]
    kappa[1::2] = turn / np.maximum(arc, 1e-300)
    u0 = np.concatenate([[0.0], np.cumsum(lengths[:-1])])
    quarter = 0.25 * turn
    chord = 0.5 * arc * _sinc(quarter)
    return _Pieces(u0, lengths, x0, y0, h0, kappa, u0[1::2] + 0.5 * arc,
                   arc_start[:, 0] + chord * np.cos(heading[:-1] + quarter),
                   arc_start[:, 1] + chord * np.sin(heading[:-1] + quarter))


def _fit_corners(p: np.ndarray) -> _Pieces:
    """
    Round the corners of the polyline ``p`` so that the arcs pass through its vertices.

    An arc tangent to both segments passes inside its vertex, by
    T tan(turn/4); on a densely sampled curve that shrinks the radius by
    cos(turn/2) (2 % at 20 m spacing on R = 50 m).  A few fixed-point steps
    move each control vertex outward by the remaining miss, by at most
    ``_MAX_SHIFT_FRACTION`` of its shorter segment, so that densely sampled
    curves are interpolated and the shape of the polygon is kept.
    """
    # the shares come from the waypoints, not from the moving control polygon: the fixed point
    # would otherwise ring for several vertices after each change of curvature
    to_end = _shares(_turns(p))
    if len(p) < 3:
        return _round_corners(p, to_end)
    seg = np.hypot(*np.diff(p, axis=0).T)
    max_shift = _MAX_SHIFT_FRACTION * np.minimum(seg[:-1], seg[1:])
    q = p.copy()
    pieces = _round_corners(q, to_end)
    for _ in range(_CORRECTION_ITERATIONS):
        # moving the control vertex by the miss moves the arc by about as much
        shift = q[1:-1] - np.column_stack([pieces.mid_x_m, pieces.mid_y_m])
        norm = np.hypot(shift[:, 0], shift[:, 1])
        q[1:-1] = p[1:-1] + shift * np.minimum(1.0, max_shift / np.maximum(norm, 1e-300))[:, None]
        pieces = _round_corners(q, to_end)
    return pieces


def _lipschitz_min(values: np.ndarray, step_m: float, slope: float) -> np.ndarray:
    """Return the largest function <= ``values`` whose slope is at most ``slope`` (grid spacing ``step_m``)."""
    ramp = slope * step_m * np.arange(len(values))
    forward = np.minimum.accumulate(values - ramp) + ramp
    backward = np.minimum.accumulate((values + ramp)[::-1])[::-1] - ramp
    return np.minimum(forward, backward)


def _moving_average(values: np.ndarray, half_width: int, passes: int) -> np.ndarray:
    """Smooth with ``passes`` centred moving averages of 2*half_width+1 samples (ends held)."""
    for _ in range(passes):
        padded = np.concatenate([np.full(half_width + 1, values[0]), values, np.full(half_width, values[-1])])
        cum = np.cumsum(padded)
        values = (cum[2 * half_width + 1:] - cum[:-2 * half_width - 1]) / (2 * half_width + 1)
    return values


def _drift_correction(u_m: np.ndarray, e: np.ndarray, scale_m: np.ndarray) -> np.ndarray:
    """
    Low-pass the complex offset ``e(u)`` with a cubic smoothing spline of local cut-off length ``scale_m(u)``.

    The local cut-off comes from the weights (w = du / scale^4 with
    lambda = 1), so the result is a C2 spline however fast ``scale_m``
    varies; knots are spaced in proportion to ``scale_m``, which keeps the
    banded system well conditioned from metres to kilometres.
    """
    density = _KNOTS_PER_SCALE / scale_m
    count = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(u_m))])
    m = max(int(math.ceil(count[-1])), 6)
    us = np.interp(np.linspace(0.0, count[-1], m + 1), count, u_m)
    weight = np.gradient(us) / np.interp(us, u_m, scale_m) ** 4
    spline = make_smoothing_spline(us, np.column_stack([np.interp(us, u_m, e.real), np.interp(us, u_m, e.imag)]),
                                   w=weight, lam=1.0)
    fitted = spline(u_m)
    return fitted[:, 0] + 1j * fitted[:, 1]


@dataclass(frozen=True, eq=False)
class _Geometry:
    s_m: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    heading_rad: np.ndarray     # unwrapped
    curvature_1pm: np.ndarray
    waypoint_s_m: np.ndarray    # where the road passes each waypoint


def _smooth_polyline(x_m: np.ndarray, y_m: np.ndarray, smoothing_m: float) -> _Geometry:
    """Turn a cleaned polyline (distinct consecutive points) into dense tables; see the module docstring."""
    pieces = _fit_corners(np.column_stack([x_m, y_m]))
    total = pieces.total_m
    kappa_max = float(np.max(np.abs(pieces.kappa_1pm)))
    grid = min(_GRID_MAX_M, max(_GRID_MIN_M, _GRID_PER_RADIUS / max(kappa_max, 1e-12)))
    n = min(max(int(math.ceil(total / grid)), 8), _MAX_GRID_POINTS)
    u = np.linspace(0.0, total, n + 1)
    h = u[1] - u[0]
    r, theta_r = pieces.evaluate(u)
    two_to_end = np.maximum(2.0 * np.minimum(u, total - u), 1e-9)
    smooth_half = max(int(round(_WINDOW_SMOOTHING_M / h)), 1)

    def admissible(window_m: np.ndarray) -> np.ndarray:
        window_m = _lipschitz_min(np.clip(window_m, _WINDOW_MIN_M, _WINDOW_MAX_M), h, _WINDOW_SLOPE)
        window_m = _moving_average(window_m, smooth_half, 3)
        # soft minimum with twice the distance to the nearer end: every window stays on the road
        return (window_m**-4 + two_to_end**-4) ** -0.25

    def integrate(window_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # heading = mean of the rounded polyline's heading over the window: keeps straight lines and
        # circular arcs exactly, and the heading between curves
        mean = (pieces.heading_integral(u + 0.5 * window_m)
                - pieces.heading_integral(u - 0.5 * window_m)) / window_m
        theta = np.where(window_m > 0.01 * h, mean, theta_r)   # a vanishing window is all rounding error
        dtheta = np.diff(theta)
        step = h * _sinc(0.5 * dtheta) * np.exp(1j * (theta[:-1] + 0.5 * dtheta))
        return theta, r[0] + np.concatenate([[0.0], np.cumsum(step)])

    # offset of the integrated heading from the rounded polyline is constant except within half a
    # window of a change of curvature (lines and arcs keep their heading); there the correction
    # needs a cut-off of a few windows, elsewhere it may follow the offset closely
    kappa_steps = pieces.u0_m[1:][np.abs(np.diff(pieces.kappa_1pm)) > 0.0]

    def drift_scale(window_m: np.ndarray) -> np.ndarray:
        half = 0.5 * np.interp(kappa_steps, u, window_m)
        edges = np.zeros(len(u) + 1)
        np.add.at(edges, np.searchsorted(u, kappa_steps - half), 1.0)
        np.add.at(edges, np.searchsorted(u, kappa_steps + half, side="right"), -1.0)
        near = np.cumsum(edges)[:-1] > 0.5
        source = np.where(near, _DRIFT_FACTOR * window_m, 0.0)
        ramp = h * np.arange(len(u))      # the cut-off falls off by 1 m per m away from a change
        reach = np.maximum(np.maximum.accumulate(source + ramp) - ramp,
                           np.maximum.accumulate((source - ramp)[::-1])[::-1] + ramp)
        # farther on (the middle of a long straight) the offset is pinned on both sides and the
        # cut-off may grow again, which saves knots
        near[[0, -1]] = True
        index = np.arange(len(u))
        before = np.maximum.accumulate(np.where(near, index, 0))
        after = np.minimum.accumulate(np.where(near, index, len(u) - 1)[::-1])[::-1]
        free = h * np.minimum(index - before, after - index) - reach
        return np.clip(np.maximum(reach, 0.5 * free), _DRIFT_MIN_M, _DRIFT_MAX_M)

    # the window starts at a few waypoint spacings, the scale of the rounding's artefacts, and is
    # only ever narrowed from there: a dense polyline (a resampled road) is then hardly changed
    seg = np.diff(pieces.u0_m[0::2])
    spacing = np.interp(u, pieces.u0_m[0::2][:-1] + 0.5 * seg, seg) if len(seg) else np.full_like(u, total)
    widest = admissible(_SPACINGS_PER_WINDOW * spacing)
    window = widest
    for iteration in range(_WINDOW_ITERATIONS + 1):
        theta, c = integrate(window)
        z = c + _drift_correction(u, r - c, drift_scale(window))
        deviation = np.abs(z - r)
        if iteration == _WINDOW_ITERATIONS:
            break
        # narrow the window where the road is farther than smoothing_m from the polyline, widen it
        # (up to its start) where it is closer
        ratio = np.sqrt(smoothing_m / np.maximum(deviation, 1e-9))
        window = admissible(np.minimum(window * np.clip(ratio, 0.6, 1.6), widest))
    s = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(z)))])
    heading = np.unwrap(np.angle(np.gradient(z, s)))
    curvature = np.gradient(heading, s)
    waypoint_u = np.concatenate([[0.0], pieces.mid_u_m, [total]])
    return _Geometry(s, z.real.copy(), z.imag.copy(), heading, curvature, np.interp(waypoint_u, u, s))


# ================================================================================================
# the road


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
        return _build(cls, x_m, y_m, speed_limit_mps, smoothing_m=smoothing_m, max_gap_m=max_gap_m,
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
        return _build_latlon(cls, lat_deg, lon_deg, speed_limit_mps, smoothing_m=smoothing_m,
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
        return _wrap(np.interp(np.asarray(s_m, dtype=float), self._s, self._heading))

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
        ds = _positive(ds_m, "ds_m", self.source)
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
        px = _finite(x_m, "x_m", self.source)
        py = _finite(y_m, "y_m", self.source)
        s_tab, x_tab, y_tab = self._s, self._x, self._y
        last = len(s_tab) - 1
        if s_guess_m is None:
            lo, hi = 0, last + 1
        else:
            guess = _finite(s_guess_m, "s_guess_m", self.source)
            half = _DEFAULT_WINDOW_M if window_m is None else _positive(window_m, "window_m", self.source)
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

    def slice(self, s_start_m, s_end_m) -> "Road":
        """
        Return the part of the road between two arc lengths [m]; its arc length restarts at 0.

        The geometry is that of this road (not smoothed again).  The speed
        limit in force at ``s_start_m`` holds from the new start.
        """
        a = _finite(s_start_m, "s_start_m", self.source)
        b = _finite(s_end_m, "s_end_m", self.source)
        tol = 1e-6 * max(1.0, self.length_m)
        if a < -tol or b > self.length_m + tol or b - a <= 0.0:
            raise RoadError(f"{self.source}: cannot slice [{a:g}, {b:g}] m out of a road of "
                            f"{self.length_m:.3f} m (need 0 <= start < end <= length)")
        a, b = max(a, 0.0), min(b, self.length_m)
        inner = (self._s > a) & (self._s < b)
        s = np.concatenate([[a], self._s[inner], [b]])
        x, y = self.position(s)
        heading = np.interp(s, self._s, self._heading)
        keep = (self._limit_s > a) & (self._limit_s < b)
        limit_s = np.concatenate([[0.0], self._limit_s[keep] - a])
        limit = np.concatenate([[float(self.speed_limit(a))], self._limit_mps[keep]])
        waypoints = self._waypoint_s[(self._waypoint_s >= a) & (self._waypoint_s <= b)] - a
        return Road(f"{self.source}[{a:.1f}:{b:.1f} m]", s - a, x, y, heading, self.curvature(s),
                    limit_s, limit, waypoints)

    def __repr__(self) -> str:
        return f"Road(source={self.source!r}, length_m={self.length_m:.1f}, waypoints={len(self._waypoint_s)})"


# ================================================================================================
# checks shared by every input path


def _finite(value: Any, name: str, source: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise RoadError(f"{source}: {name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise RoadError(f"{source}: {name} must be finite, got {value!r}")
    return number


def _positive(value: Any, name: str, source: str) -> float:
    number = _finite(value, name, source)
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
        raise RoadError(f"{source}: {limits.size} speed limits for {n} waypoints")
    bad = np.flatnonzero(np.isnan(limits) | (limits <= 0.0))
    if len(bad):
        i = int(bad[0])
        raise RoadError(f"{source}: {label(i)}: speed limit {float(limits[i]):g} m/s must be a positive number "
                        f"(or inf for none)")
    return limits


def _build(cls: type, x_m: Any, y_m: Any, speed_limit_mps: Any, *, smoothing_m: float, max_gap_m: float,
           source: str, label: Callable[[int], str]) -> Road:
    """Check the waypoints, drop duplicates, smooth and return the road (see Road.from_points)."""
    x = _vector(x_m, "x_m", source)
    y = _vector(y_m, "y_m", source)
    if len(x) != len(y):
        raise RoadError(f"{source}: {len(x)} x values but {len(y)} y values")
    smoothing = _finite(smoothing_m, "smoothing_m", source)
    if smoothing < 0.0:
        raise RoadError(f"{source}: smoothing_m must be >= 0, got {smoothing_m!r}")
    max_gap = _positive(max_gap_m, "max_gap_m", source)
    if len(x) < 2:
        raise RoadError(f"{source}: a road needs at least two points, got {len(x)}")
    bad = np.flatnonzero(~(np.isfinite(x) & np.isfinite(y)))
    if len(bad):
        i = int(bad[0])
        raise RoadError(f"{source}: {label(i)}: coordinate is NaN or infinite (x={float(x[i]):g}, y={float(y[i]):g}); "
                        f"{len(bad)} such point(s)")
    limits = _speed_limits(speed_limit_mps, len(x), source, label)

    step = np.hypot(np.diff(x), np.diff(y))
    keep = np.concatenate([[True], step >= _DUPLICATE_M])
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
    turn = np.degrees(np.abs(_wrap(np.diff(heading))))
    back = np.flatnonzero(turn > _MAX_TURN_DEG)
    if len(back):
        i = int(back[0])
        raise RoadError(f"{source}: the path doubles back at {label(int(kept[i + 1]))} "
                        f"(turn of {turn[i]:.1f} deg)")
    g = _smooth_polyline(x, y, smoothing)
    limit_s = np.maximum.accumulate(g.waypoint_s_m)
    limit_s[0] = 0.0
    return cls(source, g.s_m, g.x_m, g.y_m, g.heading_rad, g.curvature_1pm, limit_s, limits, g.waypoint_s_m)


def _build_latlon(cls: type, lat_deg: Any, lon_deg: Any, speed_limit_mps: Any, *, smoothing_m: float,
                  max_gap_m: float, source: str, label: Callable[[int], str]) -> Road:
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
    far = np.flatnonzero(np.abs((lon - lon[0] + 180.0) % 360.0 - 180.0) > _MAX_DLON_DEG)
    if len(far):
        i = int(far[0])
        raise RoadError(f"{source}: {label(i)} is {abs(lon[i] - lon[0]):.1f} deg of longitude from the first "
                        f"point, too far for a local projection")
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = latlon_to_local(lat, lon, lat0_deg=float(lat[0]), lon0_deg=float(lon[0]))
    return _build(cls, x, y, speed_limit_mps, smoothing_m=smoothing_m, max_gap_m=max_gap_m, source=source,
                  label=label)


# ================================================================================================
# files


def load_road(path: str | os.PathLike, *, smoothing_m: float = 2.0, max_gap_m: float = 10000.0) -> Road:
    """
    Load a road from a file, chosen by its suffix.

    * ``.csv``: a header row, then one waypoint a row in driving order.
      Columns ``x_m, y_m`` (local East/North metres, used when present) or
      ``lat, lon`` (WGS84 degrees, projected as in :meth:`Road.from_latlon`);
      optional ``speed_limit_mps`` (an empty cell or ``inf``: no limit);
      other columns are ignored.
    * ``.gpx``: the ``trkpt`` of its tracks or, if there are none, the
      ``rtept`` of its routes, in document order (any GPX namespace).
    * ``.geojson`` or ``.json``: a LineString geometry, a Feature with one, or
      a FeatureCollection with exactly one LineString feature; coordinates are
      ``[lon, lat]`` or ``[lon, lat, elevation]``.

    Parameters
    ----------
    path : path-like
        The road file; UTF-8 text (GPX: any encoding its XML declaration names).
    smoothing_m, max_gap_m : float, optional
        As in :meth:`Road.from_points`.

    Raises
    ------
    RoadError
        If the file is missing, unreadable or malformed; the message names the
        file and, where it applies, the line or point.
    """
    file = Path(path)
    readers = {".csv": _read_csv, ".gpx": _read_gpx, ".geojson": _read_geojson, ".json": _read_geojson}
    suffix = file.suffix.lower()
    if suffix not in readers:
        raise RoadError(f"{file}: unknown road file type {suffix or '(no suffix)'!r}; "
                        f"use .csv, .gpx, .geojson or .json")
    try:
        data = file.read_bytes()
    except FileNotFoundError:
        raise RoadError(f"{file}: no such road file") from None
    except IsADirectoryError:
        raise RoadError(f"{file}: is a directory, not a road file") from None
    except OSError as exc:
        raise RoadError(f"{file}: cannot read it ({exc.strerror or exc})") from None
    if not data.strip():
        raise RoadError(f"{file}: the file is empty")
    return readers[suffix](data, str(file), smoothing_m=smoothing_m, max_gap_m=max_gap_m)


def _text(data: bytes, source: str) -> str:
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise RoadError(f"{source}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); "
                        f"save the file as UTF-8") from None


def _read_csv(data: bytes, source: str, **options: float) -> Road:
    reader = csv.reader(io.StringIO(_text(data, source), newline=""))
    try:
        header = next((row for row in reader if any(cell.strip() for cell in row)), None)
        if header is None:
            raise RoadError(f"{source}: the file has no header row")
        names = [cell.strip().lower() for cell in header]

        def column(*aliases: str) -> int | None:
            return next((names.index(a) for a in aliases if a in names), None)

        ix, iy = column("x_m"), column("y_m")
        ilat, ilon = column("lat", "latitude"), column("lon", "lng", "longitude")
        ilimit = column("speed_limit_mps")
        if ix is not None and iy is not None:
            wanted = {"x_m": ix, "y_m": iy}
        elif ilat is not None and ilon is not None:
            wanted = {"lat": ilat, "lon": ilon}
        else:
            found = ", ".join(repr(h.strip()) for h in header)
            hint = ""
            if all(_is_number(h) for h in header):
                hint = " (the first row must be a header)"
            raise RoadError(f"{source}: needs columns 'x_m' and 'y_m', or 'lat' and 'lon' (optional "
                            f"'speed_limit_mps'); the header has {found}{hint}")
        if ilimit is not None:
            wanted["speed_limit_mps"] = ilimit
        columns: dict[str, list[float]] = {name: [] for name in wanted}
        lines: list[int] = []
        for row in reader:
            if not any(cell.strip() for cell in row):
                continue
            line = reader.line_num
            for name, index in wanted.items():
                cell = row[index].strip() if index < len(row) else ""
                if not cell:
                    if name == "speed_limit_mps":
                        columns[name].append(math.inf)
                        continue
                    raise RoadError(f"{source}: line {line}: column {name!r} is empty or missing "
                                    f"({len(row)} cells, the header has {len(header)})")
                try:
                    columns[name].append(float(cell))
                except ValueError:
                    raise RoadError(f"{source}: line {line}: column {name!r} holds {cell!r}, "
                                    f"which is not a number") from None
            lines.append(line)
    except csv.Error as exc:
        raise RoadError(f"{source}: line {reader.line_num}: not valid CSV ({exc})") from None

    def label(i: int) -> str:
        return f"line {lines[i]}"

    limits = columns.get("speed_limit_mps")
    if "x_m" in columns:
        return _build(Road, columns["x_m"], columns["y_m"], limits, source=source, label=label, **options)
    return _build_latlon(Road, columns["lat"], columns["lon"], limits, source=source, label=label, **options)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _local_name(tag: Any) -> str:
    return tag.rsplit("}", 1)[-1] if isinstance(tag, str) else ""


def _read_gpx(data: bytes, source: str, **options: float) -> Road:
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise RoadError(f"{source}: not valid GPX/XML ({exc})") from None
    if _local_name(root.tag) != "gpx":
        raise RoadError(f"{source}: the root element is <{_local_name(root.tag)}>, not <gpx>")
    for kind in ("trkpt", "rtept"):
        points = [el for el in root.iter() if _local_name(el.tag) == kind]
        if points:
            break
    else:
        raise RoadError(f"{source}: no <trkpt> or <rtept> points (a GPX track or route is needed)")
    lat, lon = [], []
    for k, point in enumerate(points):
        for name, values in (("lat", lat), ("lon", lon)):
            text = point.get(name)
            if text is None:
                raise RoadError(f"{source}: {kind} {k} has no {name!r} attribute")
            try:
                values.append(float(text))
            except ValueError:
                raise RoadError(f"{source}: {kind} {k}: {name}={text!r} is not a number") from None
    return _build_latlon(Road, lat, lon, None, source=source, label=lambda i: f"{kind} {i}", **options)


def _read_geojson(data: bytes, source: str, **options: float) -> Road:
    try:
        doc = json.loads(_text(data, source))
    except json.JSONDecodeError as exc:
        raise RoadError(f"{source}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    line = _find_linestring(doc, source)
    coords = line.get("coordinates")
    if not isinstance(coords, list):
        raise RoadError(f"{source}: the LineString has no 'coordinates' list")
    lon, lat = [], []
    for k, c in enumerate(coords):
        if not (isinstance(c, (list, tuple)) and len(c) >= 2
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in c[:2])):
            raise RoadError(f"{source}: coordinate {k} is {c!r}, not [lon, lat] numbers")
        lon.append(float(c[0]))
        lat.append(float(c[1]))
    return _build_latlon(Road, lat, lon, None, source=source, label=lambda i: f"coordinate {i}", **options)


def _find_linestring(doc: Any, source: str) -> dict:
    need = "a LineString, a Feature with one, or a FeatureCollection with exactly one"
    if not isinstance(doc, dict):
        raise RoadError(f"{source}: the top level is not a GeoJSON object; need {need}")
    kind = doc.get("type")
    if kind == "LineString":
        return doc
    if kind == "Feature":
        geometry = doc.get("geometry")
        if isinstance(geometry, dict) and geometry.get("type") == "LineString":
            return geometry
        got = geometry.get("type") if isinstance(geometry, dict) else geometry
        raise RoadError(f"{source}: the Feature's geometry is {got!r}, not a LineString")
    if kind == "FeatureCollection":
        features = doc.get("features") if isinstance(doc.get("features"), list) else []
        lines = [f["geometry"] for f in features if isinstance(f, dict) and isinstance(f.get("geometry"), dict)
                 and f["geometry"].get("type") == "LineString"]
        if len(lines) == 1:
            return lines[0]
        raise RoadError(f"{source}: the FeatureCollection has {len(lines)} LineString features; need {need}")
    raise RoadError(f"{source}: GeoJSON type {kind!r} holds no LineString; need {need}")
