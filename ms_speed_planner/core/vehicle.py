"""
Point-mass vehicle constrained to the road (docs/science.md §1).

State: tangential speed v [m/s] and acceleration a_t [m/s^2]; input: jerk
j [m/s^3]; lateral acceleration a_n = v^2 rho(s).  This module holds the
closed-form pieces the optimiser and planner need around the NMPC: the
speed envelope that keeps the horizon's end recoverable, the jerk-limited
deceleration used as a fallback command, and the final stop below v_min.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ms_speed_planner.errors import InputError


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


def stop_approach_speed(to_go_m: np.ndarray, *, v_min_mps: float, decel_mps2: float,
                        j_max_mps3: float) -> np.ndarray:
    """
    Return the highest speed [m/s] from which a jerk-limited approach reaches v_min ``to_go_m`` ahead with a = 0.

    Backwards from the point where v_min is reached (``to_go_m`` <= 0: v_min):
    the deceleration is released at j_max over tau_r = decel / j_max, so
    v = v_min + j tau^2 / 2 over x = v_min tau + j tau^3 / 6 (tau the time to
    go, solved in closed form by Cardano's formula; one real root, as the
    cubic is monotonic); beyond x_r = x(tau_r) the deceleration ``decel_mps2``
    is held, v^2 = v_r^2 + 2 d (x - x_r).  Followed exactly, it keeps
    |a| <= decel and |j| <= j_max (the envelope v^2 = v_min^2 + 2 d x does
    not: its deceleration drops from d to 0 at v_min, which no jerk-limited
    motion can follow).
    """
    x = np.maximum(np.asarray(to_go_m, dtype=float), 0.0)
    v0, d, big_j = float(v_min_mps), float(decel_mps2), float(j_max_mps3)
    tau_r = d / big_j
    x_r = v0 * tau_r + big_j * tau_r**3 / 6.0
    v_r = v0 + big_j * tau_r**2 / 2.0
    # tau^3 + p tau - q = 0 with p = 6 v_min / j, q = 6 x / j
    p, q = 6.0 * v0 / big_j, 6.0 * np.minimum(x, x_r) / big_j
    root = np.sqrt(q**2 / 4.0 + p**3 / 27.0)
    tau = np.cbrt(q / 2.0 + root) + np.cbrt(q / 2.0 - root)
    release = v0 + big_j * tau**2 / 2.0
    held = np.sqrt(v_r**2 + 2.0 * d * np.maximum(x - x_r, 0.0))
    return np.where(x <= x_r, release, held)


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


def final_stop_duration_s(v0_mps: float, a0_mps2: float, distance_m: float) -> float:
    """
    Return the duration T [s] of the :func:`final_stop` from (v0, a0) over ``distance_m``.

    The stop is the cubic Hermite v(tau) = v0 (1 - 3 tau^2 + 2 tau^3) +
    T a0 (tau - 2 tau^2 + tau^3), tau = t/T, which ends with v = a = 0; its
    length T (v0/2 + T a0/12) fixes T.  Returns nan when no T fits.
    """
    disc = v0_mps**2 / 4.0 + a0_mps2 * distance_m / 3.0
    if v0_mps <= 0.0 or distance_m <= 0.0 or disc < 0.0:
        return float("nan")
    return 2.0 * distance_m / (v0_mps / 2.0 + np.sqrt(disc))


def final_stop(v0_mps: float, a0_mps2: float, distance_m: float, *, dt_s: float = 0.1) -> TimeProfile:
    """
    Return the smooth stop from (v0, a0) that ends with v = a = 0 after exactly ``distance_m``.

    See :func:`final_stop_duration_s`; check the limits with
    :func:`final_stop_feasible` first.
    """
    _check_dt(dt_s)
    big_t = final_stop_duration_s(v0_mps, a0_mps2, distance_m)
    if not np.isfinite(big_t):
        z = np.zeros(1)
        return TimeProfile(z, z, np.full(1, max(v0_mps, 0.0)), np.full(1, a0_mps2), z)
    n = max(2, int(np.ceil(big_t / dt_s)) + 1)
    tau = np.linspace(0.0, 1.0, n)
    return _hermite_stop(float(v0_mps), float(a0_mps2), 0.0, big_t, tau)


def _quartic_stop(v0: float, a0: float, distance_m: float, big_t: float, tau: np.ndarray) -> TimeProfile:
    """The quartic in time from (v0, a0) to v = a = 0 over ``distance_m`` in ``big_t`` (:func:`move_to_stop`)."""
    return _hermite_stop(v0, a0, 30.0 * (distance_m / big_t - v0 / 2.0 - big_t * a0 / 12.0), big_t, tau)


def _hermite_stop(v0: float, a0: float, c: float, big_t: float, tau: np.ndarray) -> TimeProfile:
    """
    The stop v(tau) = v0 (1 - 3 tau^2 + 2 tau^3) + T a0 (tau - 2 tau^2 + tau^3) + c tau^2 (1 - tau)^2.

    c = 0 is the cubic of :func:`final_stop`; c != 0 the quartic of :func:`move_to_stop`.
    """
    ta = big_t * a0
    return TimeProfile(
        t_s=tau * big_t,
        s_m=big_t * (v0 * (tau - tau**3 + tau**4 / 2.0) + ta * (tau**2 / 2.0 - 2.0 * tau**3 / 3.0 + tau**4 / 4.0)
                     + c * (tau**3 / 3.0 - tau**4 / 2.0 + tau**5 / 5.0)),
        v_mps=v0 * (1.0 - 3.0 * tau**2 + 2.0 * tau**3) + ta * (tau - 2.0 * tau**2 + tau**3)
        + c * (tau**2 - 2.0 * tau**3 + tau**4),
        a_mps2=(v0 * (-6.0 * tau + 6.0 * tau**2) + ta * (1.0 - 4.0 * tau + 3.0 * tau**2)
                + c * (2.0 * tau - 6.0 * tau**2 + 4.0 * tau**3)) / big_t,
        j_mps3=(v0 * (-6.0 + 12.0 * tau) + ta * (-4.0 + 6.0 * tau) + c * (2.0 - 12.0 * tau + 12.0 * tau**2))
        / big_t**2,
    )


def move_to_stop(v0_mps: float, a0_mps2: float, distance_m: float, *, a_max_mps2: float, j_max_mps3: float,
                 dt_s: float = 0.1) -> TimeProfile | None:
    """
    Return the quickest quartic move from (v0, a0) that ends at rest after exactly ``distance_m``.

    The speed is the cubic of :func:`final_stop` plus c tau^2 (1 - tau)^2,
    a bump with zero speed and acceleration at both ends, so that v0 = 0
    works too (the cubic then cannot move at all): the length is
    T (v0/2 + T a0/12 + c/30), and for each T that fixes c.  The shortest T
    on a geometric grid (refined between its neighbours) with v >= 0, |a| <= a_max and
    |j| <= j_max is taken.  From rest, T = (60 d / j_max)^(1/3) when the jerk
    bounds it.  Returns None when no T up to 120 s fits (or ``distance_m``
    <= 0).  This is the move of the last metres below v_min, where the
    space-domain NMPC cannot plan.
    """
    _check_dt(dt_s)
    v0, a0, d = max(float(v0_mps), 0.0), float(a0_mps2), float(distance_m)
    if not (d > 0.0 and math.isfinite(d) and math.isfinite(v0) and math.isfinite(a0)):
        return None
    check = np.linspace(0.0, 1.0, 201)

    def fits(big_t: np.ndarray) -> np.ndarray:   # for each T (a column) at once
        p = _quartic_stop(v0, a0, d, big_t[None, :], check[:, None])
        return ((p.v_mps.min(axis=0) >= -1e-9) & (np.abs(p.a_mps2).max(axis=0) <= a_max_mps2 * (1 + 1e-9))
                & (np.abs(p.j_mps3).max(axis=0) <= j_max_mps3 * (1 + 1e-9)))

    grid = np.geomspace(0.05, 120.0, 60)
    ok = np.flatnonzero(fits(grid))
    if not ok.size:
        return None
    hi = float(grid[ok[0]])
    lo = float(grid[ok[0] - 1]) if ok[0] > 0 else hi
    for _ in range(5 if lo < hi else 0):   # 5 x 15 candidates: T to 1e-7 of the grid's 14 % steps
        cand = np.linspace(lo, hi, 17)[1:-1]
        good = fits(cand)
        k = int(np.argmax(good)) if good.any() else cand.size
        lo, hi = (float(cand[k - 1]) if k > 0 else lo), (float(cand[k]) if k < cand.size else hi)
    n = max(2, int(np.ceil(hi / dt_s)) + 1)
    return _quartic_stop(v0, a0, d, hi, np.linspace(0.0, 1.0, n))


def final_stop_feasible(v0_mps: float, a0_mps2: float, distance_m: float, *, a_max_mps2: float,
                        j_max_mps3: float) -> bool:
    """
    Return whether the :func:`final_stop` over ``distance_m`` is a monotone stop within the limits.

    Monotone: v never rises; limits: v >= 0, |a| <= a_max, |j| <= j_max.
    """
    stop = final_stop(v0_mps, a0_mps2, distance_m, dt_s=0.02)
    if stop.t_s.size < 2:
        return False
    return bool(np.all(stop.v_mps >= -1e-9) and np.all(np.diff(stop.v_mps) <= 1e-9)
                and np.max(np.abs(stop.a_mps2)) <= a_max_mps2 * (1 + 1e-9)
                and np.max(np.abs(stop.j_mps3)) <= j_max_mps3 * (1 + 1e-9))


def final_stop_distance_m(v0_mps: float, *, a_max_mps2: float, j_max_mps3: float) -> float:
    """
    Return the shortest distance of a limit-respecting :func:`final_stop` from v0 with a0 = 0.

    With a0 = 0 the peak jerk is 6 v0/T^2 and the peak deceleration 1.5 v0/T.
    """
    big_t = max(np.sqrt(6.0 * v0_mps / j_max_mps3), 1.5 * v0_mps / a_max_mps2, 1e-3)
    return 0.5 * v0_mps * big_t


def deceleration_profile(v0_mps: float, a0_mps2: float, s_nodes_m: np.ndarray, *, decel_mps2: float,
                         j_max_mps3: float, v_min_mps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return (v, a, j) at the given distances of a jerk-limited braking manoeuvre.

    From (v0, a0) the jerk is -j_max until a = -decel (an a0 below -decel is
    held), the deceleration is held, and it is released with +j_max exactly
    when a release ends at v_min with a = 0; then v_min is held.  This is
    the fallback command when no optimised plan is available: it respects
    |j| <= j_max and |a_t| <= max(|a0|, decel).  Each phase is a polynomial
    in time (closed form), sampled and read at ``s_nodes_m`` (distances from
    the start).
    """
    big_j, d = float(j_max_mps3), float(decel_mps2)
    v, a = float(v0_mps), float(a0_mps2)
    phases = []   # (duration [s], jerk [m/s^3]) from the start
    if not (v <= v_min_mps and a <= 0.0):
        if a > -d:
            t_a = (a + d) / big_j
            # the release begins when v(t) - a(t)^2 / (2 j) = v_min, with a(t) = a - j t < 0
            disc = a * a / 2.0 + big_j * (v - v_min_mps)
            t_r = (a + math.sqrt(disc)) / big_j if disc >= 0.0 else 0.0
            t_r = max(t_r, max(a, 0.0) / big_j)
            if t_r < t_a:
                phases.append((t_r, -big_j))
                v, a = v + a * t_r - big_j * t_r**2 / 2.0, a - big_j * t_r
            else:
                phases.append((t_a, -big_j))
                v, a = v + a * t_a - big_j * t_a**2 / 2.0, -d
        if a < 0.0:
            t_b = max((v - a * a / (2.0 * big_j) - v_min_mps) / -a, 0.0)
            phases.append((t_b, 0.0))
            v += a * t_b
            phases.append((-a / big_j, big_j))
    # sample every phase, then read the speed (and a, j) at the nodes' distances
    v, a, s = float(v0_mps), float(a0_mps2), 0.0
    s_hist, v_hist, a_hist, j_hist = [s], [v], [a], [phases[0][1] if phases else 0.0]
    for duration, jerk in phases:
        # read back by linear interpolation in s: 20 ms samples keep the chord of the concave v(s) within
        # 1e-3 m/s of it, so that a braking envelope built on it stays reachable
        t = np.linspace(0.0, duration, max(16, int(duration / 0.02) + 2))[1:]
        s_hist.extend(s + v * t + a * t**2 / 2.0 + jerk * t**3 / 6.0)
        v_hist.extend(np.maximum(v + a * t + jerk * t**2 / 2.0, min(v_min_mps, float(v0_mps))))
        a_hist.extend(a + jerk * t)
        j_hist.extend(np.full(t.size, jerk))
        s, v, a = s_hist[-1], v_hist[-1], a_hist[-1]
    s_end = float(np.max(s_nodes_m)) if np.size(s_nodes_m) else 0.0
    if s_end > s:   # then v_min held: from just after the release on, a = j = 0 (not interpolated into it)
        v_hold = max(v_min_mps, v) if phases else v
        start = min(s + 1e-9 * max(1.0, s), s_end)
        for x in ((start, s_end) if start < s_end else (s_end,)):
            s_hist.append(x)
            v_hist.append(v_hold)
            a_hist.append(0.0)
            j_hist.append(0.0)
    nodes = np.asarray(s_nodes_m, dtype=float)
    return (np.interp(nodes, s_hist, v_hist), np.interp(nodes, s_hist, a_hist),
            np.interp(nodes, s_hist, j_hist))


RAMP_STEP_S = 0.005
MAX_RAMP_S = 60.0
"""Longest ``dt_s`` of :func:`ramp_state` (its steps are :data:`RAMP_STEP_S`): a tick is a fraction of a second [s]."""


def _check_dt(dt_s: float, *, upper_s: float = math.inf) -> float:
    dt = float(dt_s)
    if not (dt > 0.0 and dt <= upper_s and math.isfinite(dt)):
        raise InputError(f"dt_s {dt_s!r} must be > 0 and finite" + (f" and <= {upper_s:g} s"
                                                                     if math.isfinite(upper_s) else ""))
    return dt
"""Integration step of :func:`ramp_state` [s]."""


def ramp_state(v0_mps: float, a0_mps2: float, v_target_mps: float, dt_s: float, *, accel_mps2: float,
               decel_mps2: float, j_max_mps3: float) -> tuple[float, float]:
    """
    Return (v, a) after ``dt_s`` of a jerk-limited approach from (v0, a0) to ``v_target_mps``.

    The acceleration moves towards +``accel_mps2`` (below the target) or
    -``decel_mps2`` (above it) at most at ``j_max_mps3`` and is released in
    time to arrive with a = 0: in each step of :data:`RAMP_STEP_S` the jerk is
    the one nearest the bang-bang choice that still lets a release at j_max
    end at the target.  This is the launch and the safe stop of
    :class:`~ms_speed_planner.core.session.PlannerSession`; the speed never
    goes below 0.
    """
    v, a = float(v0_mps), float(a0_mps2)
    left = _check_dt(dt_s, upper_s=MAX_RAMP_S)
    big_j = float(j_max_mps3)
    while left > 1e-12:
        h = min(RAMP_STEP_S, left)
        if abs(v_target_mps - v) <= 1e-9 and abs(a) <= big_j * h:
            v, a = float(v_target_mps), 0.0
            left -= h
            continue
        up = v_target_mps > v or (v_target_mps == v and a < 0.0)
        sign = 1.0 if up else -1.0
        # mirrored so that the target lies above: speed x, acceleration b, limit on b
        x, b, x_t = sign * v, sign * a, sign * v_target_mps
        b_lim = accel_mps2 if up else decel_mps2
        j = max(-big_j, min(big_j, (b_lim - b) / h))
        if _coast(x, b, j, h, big_j) > x_t:
            j = _release_jerk(x, b, h, big_j, x_t)
        v_new = sign * (x + b * h + 0.5 * j * h * h)
        a = sign * (b + j * h)
        if v_new <= 0.0:
            v, a = 0.0, max(a, 0.0) if v_target_mps > 0.0 else 0.0
        else:
            v = v_new
        left -= h
    return v, a


def _coast(x: float, b: float, j: float, h: float, big_j: float) -> float:
    """Speed reached after one step of jerk j, then releasing the acceleration at big_j."""
    b1 = b + j * h
    return x + b * h + 0.5 * j * h * h + b1 * abs(b1) / (2.0 * big_j)


def _release_jerk(x: float, b: float, h: float, big_j: float, x_t: float) -> float:
    """The jerk in [-big_j, big_j] whose :func:`_coast` is nearest ``x_t`` from below (bisection)."""
    lo, hi = -big_j, big_j
    if _coast(x, b, lo, h, big_j) >= x_t:
        return lo
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if _coast(x, b, mid, h, big_j) > x_t:
            hi = mid
        else:
            lo = mid
    return lo
