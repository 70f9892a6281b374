"""
Road geometry: waypoints to a smooth planar curve with continuous curvature.

(prototype: docstring written at the end)
"""

from __future__ import annotations

import csv
import json
import math
import os
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ms_speed_planner.errors import RoadError

# --- WGS84 and the Krueger series of the transverse Mercator projection ---------------------------
_WGS84_A_M = 6378137.0
_WGS84_F = 1.0 / 298.257223563
_N3 = _WGS84_F / (2.0 - _WGS84_F)
_E = math.sqrt(_WGS84_F * (2.0 - _WGS84_F))
_RECTIFYING_RADIUS_M = _WGS84_A_M / (1.0 + _N3) * (1.0 + _N3**2 / 4.0 + _N3**4 / 64.0)
_ALPHA = (
    _N3 / 2.0 - 2.0 * _N3**2 / 3.0 + 5.0 * _N3**3 / 16.0 + 41.0 * _N3**4 / 180.0,
    13.0 * _N3**2 / 48.0 - 3.0 * _N3**3 / 5.0 + 557.0 * _N3**4 / 1440.0,
    61.0 * _N3**3 / 240.0 - 103.0 * _N3**4 / 140.0,
    49561.0 * _N3**4 / 161280.0,
)

# --- geometry constants (see the module docstring for why) ----------------------------------------
_GRID_M = 0.5               # spacing of the internal table [m]
_MAX_GRID_POINTS = 1_000_000
_DUPLICATE_M = 1e-3         # consecutive points closer than this are duplicates [m]
_MAX_TURN_RAD = math.radians(175.0)
_CORRECTION_ITERATIONS = 6
_ELL_MIN_M = 2.0            # shortest curvature-averaging window [m]
_ELL_MAX_M = 500.0          # longest curvature-averaging window [m]
_ELL_SLOPE = 0.5            # how fast the window may grow along the road [m/m]
_ELL_ITERATIONS = 3
_DRIFT_FACTOR = 4.0         # cut-off length of the drift correction / curvature window
_DRIFT_MIN_M = 10.0
_DRIFT_MAX_M = 2000.0
_KNOTS_PER_SCALE = 8.0
_DEFAULT_WINDOW_M = 100.0


def latlon_to_local(lat_deg, lon_deg, *, lat0_deg: float, lon0_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """
    Project WGS84 latitude/longitude to local East/North metres.

    Transverse Mercator on the WGS84 ellipsoid, centred on ``(lat0_deg, lon0_deg)``
    with scale 1 (``+proj=tmerc +lat_0=lat0 +lon_0=lon0 +k=1``), evaluated with
    Krueger's series to fourth order in the third flattening (error well below
    1 mm within a few hundred km of the centre).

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
    xi_p, eta_p = _conformal(lat, dlon)
    xi0_p, _ = _conformal(np.radians(float(lat0_deg)), 0.0)
    xi, eta = xi_p.copy(), eta_p.copy()
    xi0 = xi0_p
    for j, a in enumerate(_ALPHA, start=1):
        xi = xi + a * np.sin(2 * j * xi_p) * np.cosh(2 * j * eta_p)
        eta = eta + a * np.cos(2 * j * xi_p) * np.sinh(2 * j * eta_p)
        xi0 = xi0 + a * np.sin(2 * j * xi0_p)
    return _RECTIFYING_RADIUS_M * eta, _RECTIFYING_RADIUS_M * (xi - xi0)


def _conformal(lat: Any, dlon: Any) -> tuple[np.ndarray, np.ndarray]:
    """Return the Gauss-Schreiber coordinates (xi', eta') of Krueger's series."""
    sin_lat = np.sin(lat)
    t = np.sinh(np.arctanh(sin_lat) - _E * np.arctanh(_E * sin_lat))
    xi_p = np.arctan2(t, np.cos(dlon))
    eta_p = np.arctanh(np.sin(dlon) / np.sqrt(1.0 + t * t))
    return np.asarray(xi_p, dtype=float), np.asarray(eta_p, dtype=float)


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
        Signed curvature, positive when the road turns left [1/m].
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


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _sinc(x: np.ndarray) -> np.ndarray:
    """sin(x)/x."""
    return np.sinc(x / np.pi)


@dataclass(frozen=True, eq=False)
class _Pieces:
    """A G1 chain of lines and circular arcs (constant curvature pieces)."""

    u0: np.ndarray        # arc length at the start of each piece [m]
    length: np.ndarray    # [m]
    x0: np.ndarray
    y0: np.ndarray
    heading0: np.ndarray  # unwrapped [rad]
    kappa: np.ndarray     # [1/m]
    mid_u: np.ndarray     # arc length of the middle of each corner arc (one per interior vertex)
    mid_x: np.ndarray
    mid_y: np.ndarray

    @property
    def total(self) -> float:
        return float(self.u0[-1] + self.length[-1])

    def evaluate(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return x, y, unwrapped heading at arc lengths ``u``."""
        k = np.clip(np.searchsorted(self.u0, u, side="right") - 1, 0, len(self.u0) - 1)
        t = u - self.u0[k]
        half = 0.5 * self.kappa[k] * t
        chord = t * _sinc(half)
        direction = self.heading0[k] + half
        return (self.x0[k] + chord * np.cos(direction), self.y0[k] + chord * np.sin(direction),
                self.heading0[k] + self.kappa[k] * t)

    def heading_breaks(self) -> tuple[np.ndarray, np.ndarray]:
        """Breakpoints of the piecewise-linear heading, extended beyond both ends."""
        big = 1.0e7
        u = np.concatenate([[-big], self.u0, [self.total, self.total + big]])
        end_heading = self.heading0[-1] + self.kappa[-1] * self.length[-1]
        th = np.concatenate([[self.heading0[0] - self.kappa[0] * big], self.heading0,
                             [end_heading, end_heading + self.kappa[-1] * big]])
        return u, th


def _round_corners(q: np.ndarray) -> _Pieces:
    """
    Replace each interior vertex of the polygon ``q`` (n, 2) by a tangent circular arc.

    The tangent length at a vertex is the smaller of the shares of its two
    segments: half an interior segment, the whole of an end segment.
    """
    seg = np.diff(q, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    turn = _wrap(np.diff(heading))
    heading = heading[0] + np.concatenate([[0.0], np.cumsum(turn)])
    n_seg = len(length)
    share = 0.5 * length
    share_end = share.copy()      # share of segment j given to its end vertex j+1
    share_start = share.copy()    # share of segment j given to its start vertex j
    share_end[0] = length[0]
    share_start[-1] = length[-1]
    tangent = np.minimum(share_end[:-1], share_start[1:])
    half = 0.5 * np.abs(turn)
    x_over_tan = np.where(half < 1e-8, 1.0, half / np.tan(np.maximum(half, 1e-8)))
    arc = 2.0 * tangent * x_over_tan
    kappa_arc = turn / arc
    d = seg / length[:, None]
    a = q[1:-1] - tangent[:, None] * d[:-1]        # arc starts
    b = q[1:-1] + tangent[:, None] * d[1:]         # arc ends
    # pieces: line 0, arc 1, line 1, arc 2, ..., arc n-2, line n-2
    line_start = np.vstack([q[:1], b])
    line_len = length - np.concatenate([[0.0], tangent]) - np.concatenate([tangent, [0.0]])
    line_len = np.maximum(line_len, 0.0)
    n_pieces = 2 * n_seg - 1
    lengths = np.empty(n_pieces)
    x0 = np.empty(n_pieces)
    y0 = np.empty(n_pieces)
    h0 = np.empty(n_pieces)
    kap = np.zeros(n_pieces)
    lengths[0::2] = line_len
    lengths[1::2] = arc
    x0[0::2], y0[0::2] = line_start[:, 0], line_start[:, 1]
    x0[1::2], y0[1::2] = a[:, 0], a[:, 1]
    h0[0::2] = heading
    h0[1::2] = heading[:-1]
    kap[1::2] = kappa_arc
    u0 = np.concatenate([[0.0], np.cumsum(lengths[:-1])])
    mid_u = u0[1::2] + 0.5 * arc
    quarter = 0.25 * turn
    chord = 0.5 * arc * _sinc(quarter)
    mid_x = a[:, 0] + chord * np.cos(heading[:-1] + quarter)
    mid_y = a[:, 1] + chord * np.sin(heading[:-1] + quarter)
    return _Pieces(u0, lengths, x0, y0, h0, kap, mid_u, mid_x, mid_y)


def _fit_corners(p: np.ndarray, *, max_shift_m: np.ndarray) -> _Pieces:
    """
    Round the corners of the polyline ``p``, moving its interior vertices so that the arcs pass through them.

    An arc tangent to both segments passes inside its vertex (by
    T tan(turn/4)); on a densely sampled curve that shrinks the radius by
    cos(turn/2).  A few fixed-point steps move each control vertex outward by
    the miss, at most ``max_shift_m``, so that dense curves are interpolated.
    """
    q = p.copy()
    pieces = _round_corners(q)
    for _ in range(_CORRECTION_ITERATIONS):
        miss = p[1:-1] - np.column_stack([pieces.mid_x, pieces.mid_y])
        shift = q[1:-1] + miss - p[1:-1]
        norm = np.hypot(shift[:, 0], shift[:, 1])
        scale = np.minimum(1.0, max_shift_m / np.maximum(norm, 1e-300))
        q[1:-1] = p[1:-1] + shift * scale[:, None]
        pieces = _round_corners(q)
    return pieces


def _lipschitz_min(values: np.ndarray, step: float, slope: float) -> np.ndarray:
    """Largest function <= ``values`` whose slope is at most ``slope`` (grid spacing ``step``)."""
    ramp = slope * step * np.arange(len(values))
    fwd = np.minimum.accumulate(values - ramp) + ramp
    bwd = (np.minimum.accumulate((values + ramp)[::-1]))[::-1] - ramp
    return np.minimum(fwd, bwd)


def _box(u: np.ndarray, cum_u: np.ndarray, cum: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Mean of a function over [u - width/2, u + width/2], given its running integral ``cum`` at ``cum_u``."""
    w = np.maximum(width, 1e-9)
    return (np.interp(u + 0.5 * w, cum_u, cum) - np.interp(u - 0.5 * w, cum_u, cum)) / w


def _drift_spline(u: np.ndarray, e: np.ndarray, scale_m: np.ndarray) -> np.ndarray:
    """
    Low-pass ``e(u)`` (complex) with a cubic smoothing spline of local cut-off length ``scale_m(u)``.

    The local cut-off comes from the weights (w = du / scale^4 with lambda = 1),
    so the result is a C2 spline however fast ``scale_m`` varies; the knots
    are spaced in proportion to it, which keeps the banded system well
    conditioned from metres to kilometres.
    """
    from scipy.interpolate import make_smoothing_spline

    density = _KNOTS_PER_SCALE / scale_m
    count = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(u))])
    m = max(int(math.ceil(count[-1])), 4)
    us = np.interp(np.linspace(0.0, count[-1], m + 1), count, u)
    es = np.interp(us, u, e.real) + 1j * np.interp(us, u, e.imag)
    du = np.gradient(us)
    w = du / np.interp(us, u, scale_m) ** 4
    sx = make_smoothing_spline(us, es.real, w=w, lam=1.0)
    sy = make_smoothing_spline(us, es.imag, w=w, lam=1.0)
    return sx(u) + 1j * sy(u)


def _spread_turn(u: np.ndarray, theta_r: np.ndarray, ell: np.ndarray) -> np.ndarray:
    """
    Heading at the nodes ``u`` after spreading each cell's turn uniformly over a window ``ell``.

    Cell j (between nodes j and j+1) turns by dtheta_j; that turn is spread
    uniformly over [m_j - ell_j/2, m_j + ell_j/2] around the cell middle m_j
    (the window of the cell, not of the receiving point, so that the total
    turn is kept exactly whatever ``ell`` does).  The heading is then a sum of
    ramps, evaluated exactly with sorted running sums.
    """
    dtheta = np.diff(theta_r)
    mid = 0.5 * (u[1:] + u[:-1])
    width = np.maximum(0.5 * (ell[1:] + ell[:-1]), 1e-9)
    slope = dtheta / width

    def ramps(start: np.ndarray) -> np.ndarray:
        order = np.argsort(start, kind="stable")
        a = start[order]
        c = slope[order]
        cum_c = np.concatenate([[0.0], np.cumsum(c)])
        cum_ca = np.concatenate([[0.0], np.cumsum(c * a)])
        k = np.searchsorted(a, u, side="right")
        return u * cum_c[k] - cum_ca[k]

    return theta_r[0] + ramps(mid - 0.5 * width) - ramps(mid + 0.5 * width)


def _smooth(x: np.ndarray, y: np.ndarray, smoothing_m: float, rule: str = "dev") -> dict[str, np.ndarray]:
    """Turn a cleaned polyline into dense tables (see the module docstring)."""
    p = np.column_stack([x, y])
    seg_len = np.hypot(np.diff(x), np.diff(y))
    max_shift = 0.25 * np.minimum(seg_len[:-1], seg_len[1:])
    pieces = _fit_corners(p, max_shift_m=max_shift) if len(x) > 2 else _round_corners(p)
    total = pieces.total
    n = min(max(int(math.ceil(total / _GRID_M)), 2), _MAX_GRID_POINTS)
    u = np.linspace(0.0, total, n + 1)
    h = u[1] - u[0]
    rx, ry, theta_r = pieces.evaluate(u)
    r = rx + 1j * ry
    to_end = np.maximum(np.minimum(u, total - u), h)

    def limit(ell):
        ell = np.clip(ell, _ELL_MIN_M, _ELL_MAX_M)
        return _lipschitz_min(np.minimum(ell, to_end), h, _ELL_SLOPE)

    def curve(ell):
        theta = _spread_turn(u, theta_r, ell)
        dth = np.diff(theta)
        step = h * _sinc(0.5 * dth) * np.exp(1j * (theta[:-1] + 0.5 * dth))
        c = complex(x[0], y[0]) + np.concatenate([[0.0], np.cumsum(step)])
        return theta, c

    # first guess: the clothoid rule ell = sqrt(24 delta / |kappa|) on curvature averaged at vertex scale
    seg_u = np.concatenate([[0.0], np.cumsum(seg_len)]) * (total / seg_len.sum())
    local = seg_len[np.clip(np.searchsorted(seg_u, u, side="right") - 1, 0, len(seg_len) - 1)]
    theta, _ = curve(limit(2.0 * local))
    k0 = np.gradient(theta, h)
    ell = limit(np.sqrt(24.0 * smoothing_m / np.maximum(np.abs(k0), 1e-12)))
    hist = []
    for it in range(_ELL_ITERATIONS + 1):
        theta, c = curve(ell)
        kappa = np.gradient(theta, h)
        f = c + _drift_spline(u, r - c, np.clip(_DRIFT_FACTOR * ell, _DRIFT_MIN_M, _DRIFT_MAX_M))
        dev = np.abs(f - r)
        hist.append((float(dev.max()), float(np.abs(kappa).max())))
        if it == _ELL_ITERATIONS:
            break
        if rule == "dev":
            ratio = np.sqrt(smoothing_m / np.maximum(dev, 1e-9))
            ell = limit(ell * np.clip(ratio, 0.6, 1.6))
        else:
            ell = limit(np.sqrt(24.0 * smoothing_m / np.maximum(np.abs(kappa), 1e-12)))
    ds = np.abs(np.diff(f))
    s = np.concatenate([[0.0], np.cumsum(ds)])
    g = np.gradient(f, s)
    heading = np.unwrap(np.angle(g))
    curv = np.gradient(heading, s)
    vertex_s = np.interp(np.concatenate([[0.0], pieces.mid_u, [total]]), u, s)
    return {"s": s, "x": f.real, "y": f.imag, "heading": heading, "kappa": curv, "hist": hist,
            "vertex_s": vertex_s, "u": u, "rx": rx, "ry": ry, "kappa_s": kappa, "ell": ell, "dev": dev}
