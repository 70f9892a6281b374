"""
Point-mass vehicle constrained to the road (model.md section 1).

State: tangential speed v [m/s] and acceleration a_t [m/s^2]; input: jerk
j [m/s^3]; lateral acceleration a_n = v^2 rho(s).  This module holds the
closed-form pieces the optimiser and planner need around the NMPC: the
speed envelope that keeps the horizon's end recoverable, the jerk-limited
deceleration used as a fallback command, and the final stop below v_min.
"""

from __future__ import annotations

import dataclasses

import numpy as np


def lateral_acceleration(v_mps, curvature_1pm):
    """Return a_n = v^2 rho [m/s^2] (signed like the curvature)."""
    return np.asarray(v_mps) ** 2 * np.asarray(curvature_1pm)


def curve_speed_limit(curvature_1pm, *, a_max_mps2: float, v_max_mps: float) -> np.ndarray:
    """
    Return the speed at which the lateral acceleration alone reaches a_max: sqrt(a_max/|rho|).

    Capped at ``v_max_mps`` (also where the road is straight).
    """
    rho = np.abs(np.asarray(curvature_1pm, dtype=float))
    with np.errstate(divide="ignore"):
        v = np.sqrt(a_max_mps2 / rho)
    return np.minimum(v, v_max_mps)


def braking_envelope(s_m: np.ndarray, v_limit_mps: np.ndarray, *, decel_mps2: float) -> np.ndarray:
    """
    Return the highest speed at each s from which every later limit can be met.

    Backward pass v_i = min(v_limit_i, sqrt(v_{i+1}^2 + 2 d (s_{i+1} - s_i))), as
    the backward filter of Autoware's velocity smoother; ``decel_mps2`` should
    leave margin for the jerk limit and the lateral share of the acceleration.
    """
    v = np.array(v_limit_mps, dtype=float)
    ds = np.diff(np.asarray(s_m, dtype=float))
    for i in range(v.size - 2, -1, -1):
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2.0 * decel_mps2 * ds[i]))
    return v


@dataclasses.dataclass(frozen=True)
class TimeProfile:
    """
    A time-sampled longitudinal motion.

    Attributes
    ----------
    t_s, s_m, v_mps, a_mps2, j_mps3 : numpy.ndarray
        Time [s], distance from the start of the profile [m], speed, acceleration, jerk.
    """

    t_s: np.ndarray
    s_m: np.ndarray
    v_mps: np.ndarray
    a_mps2: np.ndarray
    j_mps3: np.ndarray


def final_stop_duration_s(v0_mps: float, *, a_max_mps2: float, j_max_mps3: float) -> float:
    """
    Return the duration T of the smooth stop v(t) = v0 (1 - 3 tau^2 + 2 tau^3), tau = t/T.

    The cubic has a = 0 at both ends, peak deceleration 1.5 v0/T and peak
    jerk 6 v0/T^2, so T is the shortest that respects both limits; it stops
    in v0 T / 2 metres.
    """
    return max(np.sqrt(6.0 * v0_mps / j_max_mps3), 1.5 * v0_mps / a_max_mps2, 1e-3)


def final_stop(v0_mps: float, distance_m: float, *, a_max_mps2: float, j_max_mps3: float,
               dt_s: float = 0.1) -> TimeProfile:
    """
    Return the smooth stop from ``v0_mps`` (with a = 0) over exactly ``distance_m``.

    The duration is 2 d / v0; when that is shorter than
    :func:`final_stop_duration_s` the limits would be exceeded, so the
    caller must start the stop early enough (:func:`final_stop_distance_m`).
    """
    v0 = float(v0_mps)
    if v0 <= 0.0 or distance_m <= 0.0:
        z = np.zeros(1)
        return TimeProfile(z, z, np.full(1, max(v0, 0.0)), z, z)
    big_t = 2.0 * distance_m / v0
    n = max(2, int(np.ceil(big_t / dt_s)) + 1)
    tau = np.linspace(0.0, 1.0, n)
    return TimeProfile(
        t_s=tau * big_t,
        s_m=v0 * big_t * (tau - tau**3 + tau**4 / 2.0),
        v_mps=v0 * (1.0 - 3.0 * tau**2 + 2.0 * tau**3),
        a_mps2=v0 / big_t * (-6.0 * tau + 6.0 * tau**2),
        j_mps3=v0 / big_t**2 * (-6.0 + 12.0 * tau),
    )


def final_stop_distance_m(v0_mps: float, *, a_max_mps2: float, j_max_mps3: float) -> float:
    """Return the distance of the shortest limit-respecting :func:`final_stop` from v0."""
    return 0.5 * v0_mps * final_stop_duration_s(v0_mps, a_max_mps2=a_max_mps2, j_max_mps3=j_max_mps3)


def deceleration_profile(v0_mps: float, a0_mps2: float, s_nodes_m: np.ndarray, *, decel_mps2: float,
                         j_max_mps3: float, v_min_mps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return (v, a, j) at the given distances of a jerk-limited braking manoeuvre.

    From (v0, a0) the jerk is -j_max until a = -decel, the deceleration is
    held, and it is released with +j_max so that v settles at v_min.  This is
    the fallback command when no optimised plan is available: it respects
    |j| <= j_max and |a_t| <= max(|a0|, decel).  Integrated in time with a
    fine step and sampled at ``s_nodes_m`` (distances from the start).
    """
    dt = 0.02
    v, a, s = float(v0_mps), float(a0_mps2), 0.0
    s_end = float(np.max(s_nodes_m))
    s_hist, v_hist, a_hist, j_hist = [], [], [], []
    while True:
        if v <= v_min_mps and a <= 0.0:
            v, a, j = v_min_mps, 0.0, 0.0
        elif a < 0.0 and v - a * a / (2.0 * j_max_mps3) <= v_min_mps:
            j = min(j_max_mps3, -a / dt)  # release: a ramps back to 0 as v reaches v_min
        elif a > -decel_mps2:
            j = max(-j_max_mps3, (-decel_mps2 - a) / dt)
        else:
            j = 0.0
        s_hist.append(s), v_hist.append(v), a_hist.append(a), j_hist.append(j)
        if s >= s_end or len(s_hist) > 10**6:
            break
        v_new = max(v + a * dt + 0.5 * j * dt * dt, v_min_mps)
        s += 0.5 * (v + v_new) * dt
        v, a = v_new, a + j * dt
    nodes = np.asarray(s_nodes_m, dtype=float)
    return (np.interp(nodes, s_hist, v_hist), np.interp(nodes, s_hist, a_hist),
            np.interp(nodes, s_hist, j_hist))
