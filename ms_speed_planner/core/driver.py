"""
The simulated human driver of ``make-bag`` (the closed-loop vehicle is :mod:`.tracking`).

Pure module (numpy and the road only).

:func:`human_drive`
    A plain, comfortable human driver along a road, as a time series: the
    speed is bounded by a lateral-acceleration comfort limit
    (v <= sqrt(a_lat_max / |curvature|)), by the road's speed limit and by a
    maximum speed, with bounded acceleration and deceleration; the drive
    starts and ends at rest.  Nothing here optimises motion sickness: it is
    the recorded drive the planner is compared with.

How the human-like speed profile is made
----------------------------------------
On a grid of arc length, q = v^2 is capped by the comfort and speed limits,
then made reachable by a forward pass (acceleration bound) and a backward
pass (deceleration bound), with q = 0 at both ends.  Such a profile has
corners (jumps of acceleration); a driver rounds them by looking ahead.  The
corners are rounded by a morphological opening over ``preview_m`` of road:
first the smallest q within the window (the driver slows before, and stays
slow after, every limit in view), then the window's mean.  Both operations
keep q below the limits and keep its slope dq/ds = 2 a_t within the bounds,
and the mean makes a_t continuous (jerk at most about 2 a v / preview_m).
Windows shrink towards the ends of the road so that the drive still starts
and ends at rest.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ms_speed_planner.errors import InputError


@dataclasses.dataclass(frozen=True, eq=False)
class DriveProfile:
    """
    A drive along a road sampled in time.

    Attributes
    ----------
    t_s : numpy.ndarray
        Time from the first sample [s], uniformly spaced.
    s_m : numpy.ndarray
        Arc length along the road [m].
    x_m, y_m : numpy.ndarray
        Position [m] (the road's frame).
    heading_rad : numpy.ndarray
        Direction of travel [rad].
    v_mps : numpy.ndarray
        Speed [m/s].
    a_t_mps2 : numpy.ndarray
        Tangential acceleration [m/s^2].
    curvature_1pm : numpy.ndarray
        Road curvature at the vehicle [1/m].
    """

    t_s: np.ndarray
    s_m: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    heading_rad: np.ndarray
    v_mps: np.ndarray
    a_t_mps2: np.ndarray
    curvature_1pm: np.ndarray

    @property
    def yaw_rate_radps(self) -> np.ndarray:
        """Yaw rate v * curvature [rad/s]."""
        return self.v_mps * self.curvature_1pm

    @property
    def a_n_mps2(self) -> np.ndarray:
        """Lateral acceleration v^2 * curvature [m/s^2]."""
        return self.v_mps ** 2 * self.curvature_1pm

    @property
    def travel_time_s(self) -> float:
        """Duration of the whole series, standstills included [s]."""
        return float(self.t_s[-1] - self.t_s[0])


def _window_half_widths(n: int, half: int) -> np.ndarray:
    """Half-widths (in samples) of centred windows that shrink to 0 at both ends (at most half the distance)."""
    i = np.arange(n)
    return np.minimum(half, np.minimum(i, n - 1 - i) // 2)


def _running_min(q: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Minimum of q over [i - k_i, i + k_i] for every i."""
    out = q.copy()
    n = q.size
    for j in range(1, int(k.max(initial=0)) + 1):
        sel = k >= j
        lo = np.flatnonzero(sel)
        out[lo] = np.minimum(out[lo], np.minimum(q[np.maximum(lo - j, 0)], q[np.minimum(lo + j, n - 1)]))
    return out


def _running_mean(q: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Mean of q over [i - k_i, i + k_i] for every i."""
    c = np.concatenate([[0.0], np.cumsum(q)])
    i = np.arange(q.size)
    return (c[i + k + 1] - c[i - k]) / (2 * k + 1)


def _rest_cap(s_m: np.ndarray, length_m: float, *, j_mps3: float, a_accel_mps2: float,
              a_decel_mps2: float) -> np.ndarray:
    """
    Return the largest v^2 at ``s_m`` of a departure from rest at 0 and an arrival at rest at ``length_m``.

    Both ramp the acceleration at ``j_mps3`` up to its bound, then hold it:
    from rest with jerk j, s = j t^3 / 6 and v = j t^2 / 2, so
    v^2 = (j^2 / 4) (6 s / j)^(4/3) until a = j t reaches the bound a at
    s1 = a^3 / (6 j^2); beyond, v^2 grows by 2 a per metre.
    """
    def from_rest(d, a):
        d = np.maximum(d, 0.0)
        s1 = a ** 3 / (6.0 * j_mps3 ** 2)
        v1_sq = (a * a / (2.0 * j_mps3)) ** 2
        return np.where(d <= s1, 0.25 * j_mps3 ** 2 * (6.0 * d / j_mps3) ** (4.0 / 3.0),
                        v1_sq + 2.0 * a * (d - s1))

    return np.minimum(from_rest(s_m, a_accel_mps2), from_rest(length_m - s_m, a_decel_mps2))


def comfort_speed_limit(curvature_1pm, speed_limit_mps, *, a_lat_max_mps2: float, v_max_mps: float) -> np.ndarray:
    """
    Return min(sqrt(a_lat_max / |curvature|), speed limit, v_max) [m/s].

    Parameters
    ----------
    curvature_1pm : array_like
        Road curvature [1/m].
    speed_limit_mps : array_like
        Road speed limit [m/s] (``np.inf`` where none).
    a_lat_max_mps2 : float
        Comfort bound on the lateral acceleration [m/s^2].
    v_max_mps : float
        Highest speed the driver chooses [m/s].
    """
    rho = np.abs(np.asarray(curvature_1pm, dtype=float))
    with np.errstate(divide="ignore"):
        v_curve = np.sqrt(a_lat_max_mps2 / rho)
    return np.minimum(np.minimum(v_curve, np.asarray(speed_limit_mps, dtype=float)), v_max_mps)


def human_speed_profile(s_m: np.ndarray, v_limit_mps: np.ndarray, *, a_accel_mps2: float,
                        a_decel_mps2: float, preview_m: float, j_end_mps3: float = 1.0) -> np.ndarray:
    """
    Return a comfortable speed profile under ``v_limit_mps`` on the grid ``s_m``, at rest at both ends.

    Parameters
    ----------
    s_m : numpy.ndarray
        Uniform grid of arc length [m].
    v_limit_mps : numpy.ndarray
        Speed the driver never exceeds at each grid point [m/s].
    a_accel_mps2, a_decel_mps2 : float
        Bounds on acceleration and deceleration (positive numbers) [m/s^2].
    preview_m : float
        Length of road over which the driver rounds speed changes [m] (0: no rounding).
    j_end_mps3 : float
        Jerk of the departure from rest and of the arrival [m/s^3]: near the
        ends q is at most that of the motion v = j t^2 / 2 from rest.

    Returns
    -------
    numpy.ndarray
        Speed at each grid point [m/s] (see the module docstring).
    """
    n = s_m.size
    ds = float(s_m[1] - s_m[0])
    q = np.minimum(np.asarray(v_limit_mps, dtype=float), 1.0e3) ** 2
    q = np.minimum(q, _rest_cap(s_m - s_m[0], s_m[-1] - s_m[0], j_mps3=j_end_mps3, a_accel_mps2=a_accel_mps2,
                                a_decel_mps2=a_decel_mps2))
    q[0] = q[-1] = 0.0
    for i in range(1, n):                       # forward: reachable with a_accel
        q[i] = min(q[i], q[i - 1] + 2.0 * a_accel_mps2 * ds)
    for i in range(n - 2, -1, -1):              # backward: can still slow down with a_decel
        q[i] = min(q[i], q[i + 1] + 2.0 * a_decel_mps2 * ds)
    half = int(round(0.5 * preview_m / ds))
    if half > 0:
        k = _window_half_widths(n, half)
        q = _running_mean(_running_min(q, k), k)
    q[0] = q[-1] = 0.0
    return np.sqrt(np.maximum(q, 0.0))


def human_drive(road, *, a_lat_max_mps2: float = 2.0, v_max_mps: float = 36.11, a_accel_mps2: float = 1.0,
                a_decel_mps2: float = 1.5, preview_m: float = 60.0, j_end_mps3: float = 1.0,
                rate_hz: float = 20.0,
                hold_start_s: float = 1.0, hold_end_s: float = 2.0, ds_m: float = 0.5) -> DriveProfile:
    """
    Drive a road like a plain, comfortable human driver.

    Parameters
    ----------
    road : ms_speed_planner.core.road.Road
        The road (curvature, speed limit, position and heading are read from it).
    a_lat_max_mps2 : float
        Comfort bound on the lateral acceleration v^2 |curvature| [m/s^2].
    v_max_mps : float
        Highest speed the driver chooses where the road allows more [m/s].
    a_accel_mps2, a_decel_mps2 : float
        Largest acceleration and deceleration [m/s^2].
    preview_m : float
        Road length over which speed changes are rounded [m] (see the module docstring).
    j_end_mps3 : float
        Jerk of the departure and the arrival [m/s^3].
    rate_hz : float
        Sampling rate of the result [Hz].
    hold_start_s, hold_end_s : float
        Time at rest before departure and after arrival [s].
    ds_m : float
        Grid of the speed profile [m].

    Returns
    -------
    DriveProfile
        Sampled at ``rate_hz`` from the first standstill to the last.

    Raises
    ------
    InputError
        A bound is not positive, or the road is shorter than two grid steps.
    """
    for name, value in (("a_lat_max_mps2", a_lat_max_mps2), ("v_max_mps", v_max_mps),
                        ("a_accel_mps2", a_accel_mps2), ("a_decel_mps2", a_decel_mps2), ("rate_hz", rate_hz),
                        ("j_end_mps3", j_end_mps3),
                        ("ds_m", ds_m)):
        if not (value > 0.0 and math.isfinite(value)):
            raise InputError(f"human driver: {name} must be a positive number, got {value!r}")
    for name, value in (("preview_m", preview_m), ("hold_start_s", hold_start_s), ("hold_end_s", hold_end_s)):
        if not (value >= 0.0 and math.isfinite(value)):
            raise InputError(f"human driver: {name} must be >= 0, got {value!r}")
    length = float(road.length_m)
    if length < 2.0 * ds_m:
        raise InputError(f"human driver: road {getattr(road, 'source', '')} is {length:.2f} m long, too short")
    n = int(math.ceil(length / ds_m)) + 1
    s = np.linspace(0.0, length, n)
    v_lim = comfort_speed_limit(road.curvature(s), road.speed_limit(s), a_lat_max_mps2=a_lat_max_mps2,
                                v_max_mps=v_max_mps)
    v = human_speed_profile(s, v_lim, a_accel_mps2=a_accel_mps2, a_decel_mps2=a_decel_mps2, preview_m=preview_m,
                            j_end_mps3=j_end_mps3)
    # departure and arrival last a fraction of a grid step: refine the grid there
    refine = np.linspace(0.0, min(5.0, 0.5 * length), 1001)
    s_fine = np.unique(np.concatenate([s, refine, length - refine]))
    q = np.minimum(np.interp(s_fine, s, v ** 2), _rest_cap(
        s_fine, length, j_mps3=j_end_mps3, a_accel_mps2=a_accel_mps2, a_decel_mps2=a_decel_mps2))
    s, v = s_fine, np.sqrt(np.maximum(q, 0.0))
    # time at each grid point: exact for constant acceleration between points
    dt = 2.0 * np.diff(s) / np.maximum(v[1:] + v[:-1], 1e-9)
    t_grid = np.concatenate([[0.0], np.cumsum(dt)])
    a_grid = 0.5 * np.gradient(v ** 2, s)
    drive_s = float(t_grid[-1])
    step = 1.0 / rate_hz
    t = np.arange(0.0, hold_start_s + drive_s + hold_end_s + 0.5 * step, step)
    tau = np.clip(t - hold_start_s, 0.0, drive_s)
    s_t = np.interp(tau, t_grid, s)
    v_t = np.interp(s_t, s, v)
    a_t = np.interp(s_t, s, a_grid)
    moving = (t > hold_start_s) & (t < hold_start_s + drive_s)
    v_t = np.where(moving, v_t, 0.0)
    a_t = np.where(moving, a_t, 0.0)
    x, y = road.position(s_t)
    return DriveProfile(t_s=t, s_m=s_t, x_m=np.asarray(x, dtype=float), y_m=np.asarray(y, dtype=float),
                        heading_rad=np.asarray(road.heading(s_t), dtype=float), v_mps=v_t, a_t_mps2=a_t,
                        curvature_1pm=np.asarray(road.curvature(s_t), dtype=float))
