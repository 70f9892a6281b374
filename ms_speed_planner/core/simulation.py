"""
Offline runs of the planning session: the paper's whole-road plan and the closed loop of a replay.

:func:`plan_route` is the paper's simulation: ideal tracking, a tick every
``step_time_s`` (so that each optimisation starts about where the second
node of the previous one was), exact accelerations for the passenger
estimator, from v_min until the vehicle stops at the last metre.
:class:`ClosedLoop` is the loop of a closed-loop replay (a vehicle, its
odometry at a fixed rate, the commands taken back); :func:`simulate_closed_loop`
runs it against a :class:`~ms_speed_planner.core.session.PlannerSession` in
this process, and the replay harness runs the very same loop against the
node, so the two can be compared to the last digit.  Both drive the session
without a wall-time limit on the solver, so their results do not depend on
the machine's load.  Memory grows only with the output.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import TYPE_CHECKING, Callable

import numpy as np

from ms_speed_planner.config import PlannerConfig
from ms_speed_planner.core.evaluation import ProfileEvaluation, evaluate_profile
from ms_speed_planner.core.planner import sickness_params
from ms_speed_planner.core.rti import REAL_TIME_ITERATE
from ms_speed_planner.core.session import NS, Command, Odometry, PlannerSession, TickResult
from ms_speed_planner.core.tracking import TrackingVehicle
from ms_speed_planner.core.vehicle import final_stop_distance_m
from ms_speed_planner.errors import InputError, SolverError

if TYPE_CHECKING:
    from ms_speed_planner.core.road import Road

START_STAMP_NS = NS
"""Stamp of the first odometry of an offline run (a stamp of 0 means unstamped) [ns]."""


@dataclasses.dataclass(frozen=True)
class PlanResult:
    """
    A whole-road plan: one row per tick, then the final stop.

    Attributes
    ----------
    t_s, s_m, x_m, y_m, v_mps, a_t_mps2, a_n_mps2, j_mps3, curvature_1pm : numpy.ndarray
        The driven profile (time, arc length, position, speed, accelerations, jerk, curvature).
    evaluation : ProfileEvaluation
        h, MSI and ISO MSI of the profile (:func:`ms_speed_planner.core.evaluation.evaluate_profile`).
    ticks : int
        Number of NMPC solves.
    solver_failures : int
        Solves that did not converge (a fallback was used).
    failure_status : dict
        Number of failed solves per solver status.
    solve_time_s : numpy.ndarray
        Wall time of each solve [s].
    iterations : numpy.ndarray
        Solver iterations of each solve.
    max_constraint_violation : float
        Largest excess over |a| <= a_max [m/s^2], |j| <= j_max [m/s^3] and the speed bounds [m/s].
    wall_time_s : float
        Wall time of the whole plan [s].
    real_time_iterates : int
        Solves cut short whose iterate was the plan, its first steps feasible
        (:data:`ms_speed_planner.core.rti.REAL_TIME_STAGES`); they count as successful solves, not as failures.
    """

    t_s: np.ndarray
    s_m: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    v_mps: np.ndarray
    a_t_mps2: np.ndarray
    a_n_mps2: np.ndarray
    j_mps3: np.ndarray
    curvature_1pm: np.ndarray
    evaluation: ProfileEvaluation
    ticks: int
    solver_failures: int
    failure_status: dict
    solve_time_s: np.ndarray
    iterations: np.ndarray
    max_constraint_violation: float
    wall_time_s: float
    real_time_iterates: int = 0

    @property
    def travel_time_s(self) -> float:
        """Time from start to stop [s]."""
        return float(self.t_s[-1] - self.t_s[0])

    @property
    def distance_m(self) -> float:
        """Distance driven [m]."""
        return float(self.s_m[-1] - self.s_m[0])

    def summary(self) -> dict:
        """Return the summary.json content (SI units in the keys)."""
        ms_ = self.solve_time_s * 1e3
        return {
            "travel_time_s": self.travel_time_s,
            "distance_m": self.distance_m,
            "msi_max_pct": self.evaluation.msi_max_pct,
            "msi_iso_max_pct": self.evaluation.msi_iso_max_pct,
            "msi_final_pct": self.evaluation.msi_final_pct,
            "ticks": self.ticks,
            "solver_failures": self.solver_failures,
            "solver_failure_status": dict(self.failure_status),
            "real_time_iterates": self.real_time_iterates,
            "solve_ms": {"median": float(np.median(ms_)), "p95": float(np.percentile(ms_, 95)),
                         "p99": float(np.percentile(ms_, 99)), "max": float(np.max(ms_))},
            "iterations_median": float(np.median(self.iterations)),
            "max_constraint_violation": self.max_constraint_violation,
            "wall_time_s": self.wall_time_s,
        }


def plan_route(road: Road, config: PlannerConfig, *,
               progress: Callable[[float, float], None] | None = None,
               max_ticks: int | None = None, budget=None) -> PlanResult:
    """
    Plan the speed along the whole road with ideal tracking (the paper's simulation).

    The trip starts at v_min with a = 0 and zero MSI.  A
    :class:`~ms_speed_planner.core.session.PlannerSession` ticks every
    ``step_time_s`` on the odometry of an ideal
    :class:`~ms_speed_planner.core.tracking.TrackingVehicle` (with its exact
    accelerations), as the node does; once the session begins the final
    stop, its smooth stop is appended and the trip ends stopped at the last
    metre.

    Parameters
    ----------
    road : Road
        The road.
    config : PlannerConfig
        Cost, weights, limits and optimiser settings.
    progress : callable, optional
        Called as ``progress(s_m, length_m)`` after each tick.
    max_ticks : int, optional
        Safety bound on the number of solves (default: from the road length).
    budget : WeightSchedule or BudgetPlan, optional
        A comfort budget to follow (:meth:`PlannerSession.set_budget`, core/budget.py).

    Raises
    ------
    InputError
        The road is shorter than one step at v_min plus the final stop, a
        speed limit on it is below v_min (the space-domain model cannot
        plan below v_min), or ``max_ticks`` < 1.
    SolverError
        The trip did not reach the final stop within ``max_ticks``.
    """
    length = road.length_m
    if max_ticks is not None and not (isinstance(max_ticks, int) and max_ticks >= 1):
        raise InputError(f"max_ticks {max_ticks!r} must be an integer >= 1")
    lowest = float(np.min(road.speed_limit(road.waypoint_s_m)))
    if lowest < config.v_min_mps:
        raise InputError(f"road {road.source}: a speed limit of {lowest:g} m/s is below v_min_mps "
                         f"{config.v_min_mps:g} m/s; lower v_min_mps or raise the limit")
    d_stop = final_stop_distance_m(config.v_min_mps, a_max_mps2=config.a_max_mps2,
                                   j_max_mps3=config.j_max_mps3)
    if length < config.v_min_mps * config.step_time_s + d_stop:
        raise InputError(f"road {road.source} is {length:.2f} m long: shorter than one step at v_min plus "
                         f"the final stop ({config.v_min_mps * config.step_time_s + d_stop:.2f} m)")
    wall0 = time.perf_counter()
    big_t = config.step_time_s
    session = PlannerSession(config, tick_period_s=big_t, wall_time_limit=False, ideal_tracking=True)
    session.set_road(road)
    if budget is not None:
        session.set_budget(budget)
    vehicle = TrackingVehicle(road, s_m=0.0, v_mps=config.v_min_mps, a_max_mps2=config.a_max_mps2,
                              j_max_mps3=config.j_max_mps3)
    rows = []  # (t, s, v, a_t, a_n, j, rho)
    solve_times, iters, failures, real_time = [], [], 0, 0
    failure_status: dict[str, int] = {}
    limit = max_ticks if max_ticks is not None else int(20 * length / (config.v_min_mps * big_t)) + 100
    violation = 0.0
    t = 0.0
    stop = None
    for k in range(limit + 1):
        x, y, heading, yaw_rate = vehicle.pose()
        s, v, a, a_n = vehicle.s_m, vehicle.v_mps, vehicle.a_t_mps2, vehicle.a_n_mps2
        odom = Odometry(stamp_ns=START_STAMP_NS + int(round(t * NS)), x_m=x, y_m=y, v_mps=v, yaw_rad=heading,
                        yaw_rate_radps=yaw_rate, a_long_mps2=a, a_lat_mps2=a_n)
        result = session.step(odom)
        if result.mode in ("stopping", "stopped"):
            stop = session.final_stop
            break
        if k == limit:
            raise SolverError(f"plan of {road.source}: no final stop within {limit} ticks (at s = {s:.1f} m of "
                              f"{length:.1f} m, {v:.2f} m/s)")
        if result.command is None:
            raise InputError(f"plan of {road.source}: the session gave no command at s = {s:.1f} m "
                             f"({result.mode}: {result.message})")
        if result.plan is not None:
            solve_times.append(result.solve_time_ms * 1e-3)
            iters.append(result.iterations)
            if not result.solver_success:
                failures += 1
                failure_status[result.solver_status] = failure_status.get(result.solver_status, 0) + 1
            real_time += REAL_TIME_ITERATE in result.solver_status
        rho = float(road.curvature(min(s, length)))
        cmd = result.command
        if result.plan is not None:
            # ideal tracking: the vehicle is at the plan's second node, its time later
            j = float(result.plan.j_mps3[0])
            vehicle.place(s_m=result.plan_s0_m + float(result.plan.s_m[1]), v_mps=cmd.v_mps, a_mps2=cmd.a_mps2,
                          j_mps3=j)
        else:
            vehicle.command(v_mps=cmd.v_mps, horizon_s=cmd.horizon_s, a_mps2=cmd.a_mps2)
            vehicle.advance(cmd.horizon_s)
            j = vehicle.j_mps3
        rows.append((t, s, v, a, a_n, j, rho))
        vbound = session.speed_limit_at(s)
        violation = max(violation, math.hypot(a, a_n) - config.a_max_mps2, abs(j) - config.j_max_mps3,
                        v - max(vbound, config.v_min_mps))
        t += cmd.horizon_s
        if progress is not None:
            progress(min(vehicle.s_m, length), length)
    s0 = vehicle.s_m
    arr = np.array(rows, dtype=float).reshape(-1, 7)
    if stop is not None and stop.t_s.size > 1:
        tail_s = s0 + stop.s_m[1:]
        rho_tail = road.curvature(np.minimum(tail_s, length))
        tail = np.column_stack([t + stop.t_s[1:], tail_s, stop.v_mps[1:], stop.a_mps2[1:],
                                stop.v_mps[1:] ** 2 * rho_tail, stop.j_mps3[1:], rho_tail])
        violation = max(violation, float(np.max(np.abs(stop.j_mps3)) - config.j_max_mps3),
                        float(np.max(np.hypot(stop.a_mps2[1:], stop.v_mps[1:] ** 2 * rho_tail))
                              - config.a_max_mps2))
        # the row where the stop begins
        rows_all = np.vstack([arr, [[t, s0, vehicle.v_mps, vehicle.a_t_mps2, vehicle.a_n_mps2,
                                     float(stop.j_mps3[0]), float(road.curvature(min(s0, length)))]], tail])
    else:
        rows_all = np.vstack([arr, [[t, s0, vehicle.v_mps, vehicle.a_t_mps2, vehicle.a_n_mps2, 0.0,
                                     float(road.curvature(min(s0, length)))]]])
    t_all, s_all, v_all, at_all, an_all, j_all, rho_all = rows_all.T
    x_all, y_all = road.position(np.minimum(s_all, length))
    evaluation = evaluate_profile(t_all, at_all, an_all, sickness=sickness_params(config),
                                  iso_filter=config.iso_filter, source=f"plan of {road.source}")
    return PlanResult(t_s=t_all, s_m=s_all, x_m=np.asarray(x_all), y_m=np.asarray(y_all), v_mps=v_all,
                      a_t_mps2=at_all, a_n_mps2=an_all, j_mps3=j_all, curvature_1pm=rho_all,
                      evaluation=evaluation, ticks=len(rows), solver_failures=failures,
                      failure_status=failure_status,
                      solve_time_s=np.array(solve_times), iterations=np.array(iters),
                      max_constraint_violation=max(violation, 0.0),
                      wall_time_s=time.perf_counter() - wall0, real_time_iterates=real_time)


# ================================================================================================
# the closed loop of a replay


def quaternion_from_yaw(yaw_rad: float) -> tuple[float, float, float, float]:
    """Return (x, y, z, w) of a rotation by ``yaw_rad`` about z."""
    return 0.0, 0.0, math.sin(0.5 * yaw_rad), math.cos(0.5 * yaw_rad)


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """
    Return the yaw [rad] of a quaternion (rotation about z; roll and pitch ignored).

    NaN for a quaternion of (near) zero norm, which carries no orientation.
    """
    if x * x + y * y + z * z + w * w < 0.25:
        return math.nan
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@dataclasses.dataclass(frozen=True)
class LoopStep:
    """
    One step of a closed loop: the odometry sent and what came back.

    Attributes
    ----------
    odometry : Odometry
        As the planner receives it (the heading through its quaternion, as in a message).
    command : Command or None
        The command computed from it, if a tick was due.
    mode : str
        The planner's mode after it.
    """

    odometry: Odometry
    command: Command | None
    mode: str


class ClosedLoop:
    """
    A vehicle that drives on a planner's commands, and its odometry at a fixed rate.

    The loop is: :meth:`odometry` (the vehicle's state now), hand it to the
    planner, :meth:`take` its answer, :meth:`advance` one odometry period.

    Parameters
    ----------
    road : Road
        The road the vehicle drives on (the planner's road).
    config : PlannerConfig
        For the vehicle's limits and the tick period.
    start_s_m, start_v_mps : float
        Where and how fast the vehicle starts.
    start_stamp_ns : int
        Stamp of the first odometry [ns] (> 0).
    odom_rate_hz : float
        Odometry rate [Hz].
    time_constant_s : float
        0 for ideal tracking, else the vehicle's lag [s].
    frame_id : str
        ``header.frame_id`` of the odometry.
    """

    def __init__(self, road: Road, config: PlannerConfig, *, start_s_m: float, start_v_mps: float,
                 start_stamp_ns: int, odom_rate_hz: float = 20.0, time_constant_s: float = 0.0,
                 frame_id: str = "map") -> None:
        if not (odom_rate_hz > 0.0 and math.isfinite(odom_rate_hz)):
            raise InputError(f"odometry rate {odom_rate_hz!r} Hz must be > 0")
        if start_stamp_ns <= 0:
            raise InputError(f"start stamp {start_stamp_ns} ns must be > 0 (0 means unstamped)")
        self.vehicle = TrackingVehicle(road, s_m=start_s_m, v_mps=start_v_mps, a_max_mps2=config.a_max_mps2,
                                       j_max_mps3=config.j_max_mps3, time_constant_s=time_constant_s)
        self.period_ns = int(round(NS / odom_rate_hz))
        self.tick_period_s = 1.0 / config.rate_hz
        self.stamp_ns = int(start_stamp_ns)
        self.frame_id = frame_id
        self.steps: list[LoopStep] = []
        self._pending: Odometry | None = None

    def set_road(self, road: Road) -> None:
        """A new path: the vehicle continues on it from where it is."""
        x, y, _, _ = self.vehicle.pose()
        self.vehicle.set_road(road, s_m=road.project(x, y)[0])

    def odometry(self) -> Odometry:
        """Return the odometry of the vehicle now, as a message would carry it."""
        x, y, heading, yaw_rate = self.vehicle.pose()
        yaw = yaw_from_quaternion(*quaternion_from_yaw(heading))
        self._pending = Odometry(stamp_ns=self.stamp_ns, x_m=x, y_m=y, v_mps=self.vehicle.v_mps, yaw_rad=yaw,
                                 yaw_rate_radps=yaw_rate, frame_id=self.frame_id)
        return self._pending

    def take(self, command: Command | None, mode: str) -> None:
        """Take the planner's answer to the last :meth:`odometry` (a command, if it ticked)."""
        if command is not None:
            self.vehicle.command(v_mps=command.v_mps, horizon_s=command.horizon_s, a_mps2=command.a_mps2)
        self.steps.append(LoopStep(self._pending, command, mode))

    @property
    def past_end_m(self) -> float:
        """How far the vehicle is beyond the end of its road now [m] (negative: short of it)."""
        return self.vehicle.s_m - float(self.vehicle.road.length_m)

    def advance(self) -> None:
        """Move the vehicle on by one odometry period."""
        self.vehicle.advance(self.period_ns / NS)
        self.stamp_ns += self.period_ns


@dataclasses.dataclass(frozen=True)
class ClosedLoopResult:
    """
    A closed-loop run: every odometry, command and mode, and the vehicle's driven maxima.

    Attributes
    ----------
    steps : list of LoopStep
    results : list of TickResult
        The session's answer to each odometry.
    arrived : bool
        The vehicle stopped at the end of the road.
    max_a_total_mps2, max_a_t_mps2, max_j_mps3 : float
        Largest sqrt(a_t^2 + a_n^2), |a_t| and |j| the vehicle drove.
    final_past_end_m : float
        Where the vehicle ended, measured from the end of the road [m]:
        positive beyond it (an overrun), negative short of it.
    """

    steps: list
    results: list
    arrived: bool
    max_a_total_mps2: float
    max_a_t_mps2: float
    max_j_mps3: float
    final_past_end_m: float


def simulate_closed_loop(road: Road, config: PlannerConfig, *, start_s_m: float = 0.0, start_v_mps: float = 0.0,
                         start_stamp_ns: int = START_STAMP_NS, odom_rate_hz: float = 20.0,
                         time_constant_s: float = 0.0, frame_id: str = "map", max_duration_s: float = 3600.0,
                         end_hold_s: float = 2.0) -> ClosedLoopResult:
    """
    Run the closed loop of a replay in this process: the vehicle on a session's commands.

    The session ticks at ``config.rate_hz`` on the odometry stamps, bounded
    by iterations (not wall time), exactly as the node in a replay; the run
    ends ``end_hold_s`` after the vehicle has stopped at the end of the road,
    or after ``max_duration_s``.
    """
    session = PlannerSession(config, wall_time_limit=False)
    session.set_road(road, frame_id=frame_id)
    loop = ClosedLoop(road, config, start_s_m=start_s_m, start_v_mps=start_v_mps, start_stamp_ns=start_stamp_ns,
                      odom_rate_hz=odom_rate_hz, time_constant_s=time_constant_s, frame_id=frame_id)
    results: list[TickResult] = []
    end_ns = start_stamp_ns + int(max_duration_s * NS)
    stopped_at = None
    arrived = False
    while loop.stamp_ns <= end_ns:
        result = session.step(loop.odometry())
        results.append(result)
        loop.take(result.command, result.mode)
        if result.mode == "stopped" and loop.vehicle.v_mps == 0.0 and stopped_at is None:
            stopped_at = loop.stamp_ns
            arrived = True
            end_ns = min(end_ns, stopped_at + int(end_hold_s * NS))
        loop.advance()
    v = loop.vehicle
    return ClosedLoopResult(steps=loop.steps, results=results, arrived=arrived,
                            max_a_total_mps2=v.max_a_total_mps2, max_a_t_mps2=v.max_a_t_mps2,
                            max_j_mps3=v.max_j_mps3, final_past_end_m=loop.past_end_m)
