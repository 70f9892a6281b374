"""
The vehicle of a closed-loop run: a point mass on the road that follows speed commands.

Both the replay harness (with the real node) and the offline closed-loop run
(:func:`ms_speed_planner.core.simulation.simulate_closed_loop`) drive this
class, so a replay can be checked against the same loop without ROS.

The vehicle never breaks the comfort bounds on the motion the passenger
feels: its jerk is limited to ``j_max_mps3`` and its tangential acceleration
to what leaves sqrt(a_t^2 + a_n^2) <= ``a_max_mps2``, whatever it is
commanded (the commands keep them too; this is the actuator side).  Two models:

ideal (``time_constant_s = 0``)
    A command (v1, a1, T) is met exactly: from the current (v0, a0) the jerk
    varies linearly over T so that both v and a arrive (a cubic Hermite in
    v).  A command consistent with the vehicle's state (the planner's are: a
    plan's first step has a constant jerk in time) gives a constant jerk, so
    the vehicle drives the plan.  Commanded to stop, it is held at rest
    once below :data:`HOLD_SPEED_MPS`.  A command that no |j| <= j_max meets is
    driven with the constant jerk towards its speed, clipped to j_max.  Past
    T without a new command the acceleration returns to 0 at j_max (the
    speed is held).
first-order lag (``time_constant_s > 0``)
    The acceleration demand (v_ref(t) - v) / tau follows a speed reference
    that ramps linearly to the command over T, rate-limited by j_max and
    clipped to a_max, in steps of :data:`LAG_STEP_S`.  Commanded to stop, it
    is held at rest once below :data:`HOLD_SPEED_MPS`.

Beyond the end of the road it goes on straight along the last heading; it
stops only when commanded to, and never reverses.
"""

from __future__ import annotations

import math

import numpy as np

from ms_speed_planner.errors import InputError

LAG_STEP_S = 0.01
"""Integration step of the lagging vehicle [s]."""
SAMPLE_STEP_S = 0.01
"""Step at which the driven maxima are sampled [s]."""
HOLD_SPEED_MPS = 0.01
"""Below this speed [m/s], a commanded stop holds the vehicle at rest (its brake)."""


def pose_on_road(road, s_m: float, v_mps: float) -> tuple[float, float, float, float]:
    """
    Return (x [m], y [m], heading [rad], yaw rate [rad/s]) of a vehicle at ``s_m`` on ``road`` at ``v_mps``.

    Beyond the end of the road the vehicle goes on straight along the
    road's last heading (it stops only when commanded to).
    """
    s = min(s_m, float(road.length_m))
    x, y = road.position(s)
    heading = float(road.heading(s))
    beyond = s_m - s
    if beyond > 0.0:
        return (float(x) + beyond * math.cos(heading), float(y) + beyond * math.sin(heading), heading, 0.0)
    return float(x), float(y), heading, v_mps * float(road.curvature(s))


class TrackingVehicle:
    """
    A point mass on a road that tracks commanded speeds within jerk and acceleration limits.

    Parameters
    ----------
    road : ms_speed_planner.core.road.Road
        The road it drives on (position, heading and curvature come from it).
    s_m : float
        Start position along the road [m].
    v_mps : float
        Start speed [m/s].
    a_max_mps2, j_max_mps3 : float
        Limits of the tangential acceleration [m/s^2] and jerk [m/s^3].
    time_constant_s : float
        0 for ideal tracking, else the lag of the speed tracking [s].

    Attributes
    ----------
    s_m, v_mps, a_t_mps2, j_mps3 : float
        The state now.
    max_a_total_mps2, max_a_t_mps2, max_j_mps3 : float
        Largest sqrt(a_t^2 + a_n^2), |a_t| and |j| driven so far (sampled every
        :data:`SAMPLE_STEP_S` and at every command).
    """

    def __init__(self, road, *, s_m: float, v_mps: float = 0.0, a_max_mps2: float = 2.94,
                 j_max_mps3: float = 3.0, time_constant_s: float = 0.0) -> None:
        for name, value in (("tracking time constant", time_constant_s),):
            if not (value >= 0.0 and math.isfinite(value)):
                raise InputError(f"{name} {value!r} s must be >= 0")
        for name, value in (("a_max_mps2", a_max_mps2), ("j_max_mps3", j_max_mps3)):
            if not (value > 0.0 and math.isfinite(value)):
                raise InputError(f"tracking {name} {value!r} must be > 0")
        self.road = road
        self.s_m = float(np.clip(s_m, 0.0, road.length_m))
        self.v_mps = max(float(v_mps), 0.0)
        self.a_t_mps2 = 0.0
        self.j_mps3 = 0.0
        self.a_max_mps2 = float(a_max_mps2)
        self.j_max_mps3 = float(j_max_mps3)
        self.time_constant_s = float(time_constant_s)
        self.max_a_total_mps2 = 0.0
        self.max_a_t_mps2 = 0.0
        self.max_j_mps3 = 0.0
        self._v_start = self.v_mps      # lag model: the speed reference ramps from here ...
        self._v_cmd = self.v_mps        # ... to the command ...
        self._ramp_s = 0.0              # ... over this time ...
        self._since_s = 0.0             # ... of which this much has passed
        self._j_a = self._j_b = 0.0     # ideal model: jerk j_a + j_b t over the command's horizon
        self._note()

    def set_road(self, road, *, s_m: float) -> None:
        """Continue on another road (a new path), from position ``s_m`` on it."""
        self.road = road
        self.s_m = float(np.clip(s_m, 0.0, road.length_m))

    def command(self, *, v_mps: float, horizon_s: float, a_mps2: float | None = None) -> None:
        """
        Take a command: reach ``v_mps`` (and ``a_mps2``) after ``horizon_s``.

        Parameters
        ----------
        v_mps : float
            Commanded speed [m/s] (negative values are taken as 0).
        horizon_s : float
            Time in which to reach it (the node's tick period) [s].
        a_mps2 : float, optional
            Commanded acceleration at that time [m/s^2]; default: the one of a
            constant jerk that meets ``v_mps``.
        """
        v_cmd = max(float(v_mps), 0.0)
        big_t = max(float(horizon_s), 1e-9)
        v0, a0 = self.v_mps, self.a_t_mps2
        if a_mps2 is None:
            a_mps2 = a0 + 2.0 * (v_cmd - v0 - a0 * big_t) / big_t
        a1 = float(np.clip(a_mps2, -self.a_max_mps2, self.a_max_mps2))
        # jerk j(t) = j_a + j_b t over [0, T] meeting (v1, a1); j_b = 0 for a consistent command
        j_b = -12.0 * (v_cmd - v0 - 0.5 * (a0 + a1) * big_t) / big_t**3
        j_a = (a1 - a0) / big_t - 0.5 * j_b * big_t
        lim = self.j_max_mps3
        j_end = j_a + j_b * big_t
        if max(abs(j_a), abs(j_end)) <= lim * (1.0 + 1e-9):
            self._j_a, self._j_b = j_a, j_b
        else:
            # out of reach within |j| <= j_max: a constant jerk towards the speed (a clipped linear jerk
            # from +j_max to -j_max would average to none and leave the vehicle where it is)
            self._j_a, self._j_b = float(np.clip(2.0 * (v_cmd - v0 - a0 * big_t) / big_t**2, -lim, lim)), 0.0
        # lag model: the reference goes on from where it is, not from the vehicle's speed, so that the
        # vehicle settles a time constant behind the commands (a reference re-anchored at the vehicle's
        # speed would pull it only a fraction of the way each tick)
        v_ref = self._v_reference(self._since_s) if self.time_constant_s > 0.0 else v0
        self._v_start, self._v_cmd, self._ramp_s, self._since_s = v_ref, v_cmd, big_t, 0.0

    def advance(self, dt_s: float) -> None:
        """Move on by ``dt_s`` seconds."""
        left = float(dt_s)
        while left > 1e-12:
            step = min(left, SAMPLE_STEP_S if self.time_constant_s == 0.0 else LAG_STEP_S)
            if self.time_constant_s == 0.0:
                if self._since_s < self._ramp_s - 1e-12:
                    step = min(step, self._ramp_s - self._since_s)
                    mid = self._since_s + 0.5 * step      # the jerk is linear: its mean over the step
                    self.j_mps3 = self._j_a + self._j_b * mid
                else:   # no new command: the acceleration back to 0, the speed held
                    self.j_mps3 = float(np.clip(-self.a_t_mps2 / step, -self.j_max_mps3, self.j_max_mps3))
                self._ideal_step(step)
                if self._brake_holds():
                    # a stop met only tangentially (v and a both 0 at T) would leave float dust that shrinks
                    # 100-fold a tick and never reaches rest
                    self.v_mps, self.a_t_mps2, self.j_mps3 = 0.0, 0.0, 0.0
            else:
                self._lag_step(step)
            self._since_s += step
            left -= step
            self._note()

    def place(self, *, s_m: float, v_mps: float, a_mps2: float, j_mps3: float = 0.0) -> None:
        """Put the vehicle in a given state (ideal tracking of a plan: it is where the plan says)."""
        self.s_m, self.v_mps, self.a_t_mps2, self.j_mps3 = float(s_m), max(float(v_mps), 0.0), float(a_mps2), \
            float(j_mps3)
        self._v_start = self._v_cmd = self.v_mps
        self._j_a, self._j_b, self._ramp_s, self._since_s = self.j_mps3, 0.0, math.inf, 0.0
        self._note()

    def _ideal_step(self, dt: float) -> None:
        """Constant jerk over ``dt``, with the events |a_t| = its limit (jerk to 0) and v = 0 (stop)."""
        while dt > 1e-12:
            j, a, v = self.j_mps3, self.a_t_mps2, self.v_mps
            lim = self._a_t_limit()
            tau = dt
            if j > 0.0 and a < lim:
                tau = min(tau, (lim - a) / j)
            elif j < 0.0 and a > -lim:
                tau = min(tau, (-lim - a) / j)
            t_stop = _time_to_zero(v, a, j, tau)
            if t_stop is not None:
                tau = t_stop
            self.s_m += v * tau + a * tau**2 / 2.0 + j * tau**3 / 6.0
            self.v_mps = max(v + a * tau + j * tau**2 / 2.0, 0.0)
            self.a_t_mps2 = float(np.clip(a + j * tau, -lim, lim))
            if t_stop is not None:      # stopped: it stays so until a command moves it
                self.v_mps, self.a_t_mps2, self.j_mps3 = 0.0, 0.0, 0.0
                return
            if abs(self.a_t_mps2) >= lim and self.j_mps3 * self.a_t_mps2 > 0.0:
                self.j_mps3 = 0.0
            dt -= tau

    def _a_t_limit(self) -> float:
        """The largest |a_t| that keeps sqrt(a_t^2 + a_n^2) <= a_max here (a traction-limited actuator)."""
        return math.sqrt(max(self.a_max_mps2**2 - self.a_n_mps2**2, 0.0))

    def _brake_holds(self) -> bool:
        """Commanded to stop and below :data:`HOLD_SPEED_MPS`: its brake holds it at rest."""
        return self._v_cmd == 0.0 and self.v_mps < HOLD_SPEED_MPS

    def _v_reference(self, since_s: float) -> float:
        """The lag model's speed reference ``since_s`` after the last command [m/s]."""
        frac = min(since_s / self._ramp_s, 1.0) if self._ramp_s > 0.0 else 1.0
        return self._v_start + (self._v_cmd - self._v_start) * frac

    def _lag_step(self, dt: float) -> None:
        v_ref = self._v_reference(self._since_s + dt)
        a_des = float(np.clip((v_ref - self.v_mps) / self.time_constant_s, -self.a_max_mps2, self.a_max_mps2))
        j = float(np.clip((a_des - self.a_t_mps2) / dt, -self.j_max_mps3, self.j_max_mps3))
        # the demand decays with v, so a commanded stop would only approach rest, never reach it
        if (self.v_mps <= 0.0 and self.a_t_mps2 + j * dt <= 0.0 and v_ref <= 0.0) or self._brake_holds():
            self.v_mps, self.a_t_mps2, self.j_mps3 = 0.0, 0.0, 0.0
            return
        self.j_mps3 = j
        self._ideal_step(dt)

    def _note(self) -> None:
        rho = float(self.road.curvature(min(self.s_m, self.road.length_m))) if self.s_m <= self.road.length_m else 0.0
        a_n = self.v_mps**2 * rho
        self.max_a_total_mps2 = max(self.max_a_total_mps2, math.hypot(self.a_t_mps2, a_n))
        self.max_a_t_mps2 = max(self.max_a_t_mps2, abs(self.a_t_mps2))
        self.max_j_mps3 = max(self.max_j_mps3, abs(self.j_mps3))

    @property
    def a_n_mps2(self) -> float:
        """Lateral acceleration v^2 rho now [m/s^2] (0 beyond the end of the road)."""
        if self.s_m > self.road.length_m:
            return 0.0
        return self.v_mps**2 * float(self.road.curvature(self.s_m))

    def pose(self) -> tuple[float, float, float, float]:
        """Return (x [m], y [m], heading [rad], yaw rate [rad/s]) now (:func:`pose_on_road`)."""
        return pose_on_road(self.road, self.s_m, self.v_mps)


def _time_to_zero(v: float, a: float, j: float, tau: float) -> float | None:
    """Return the first time in [0, tau] at which v + a t + j t^2 / 2 reaches 0, or None if it does not."""
    if v <= 0.0:   # at rest: it stays so unless it is pushed forward
        return None if (a > 0.0 or (a == 0.0 and j > 0.0)) else 0.0
    if j == 0.0:
        roots = [-v / a] if a < 0.0 else []
    else:
        disc = a * a - 2.0 * j * v
        roots = [] if disc < 0.0 else [(-a - math.sqrt(disc)) / j, (-a + math.sqrt(disc)) / j]
    inside = [t for t in roots if 0.0 < t <= tau]
    return min(inside) if inside else None
