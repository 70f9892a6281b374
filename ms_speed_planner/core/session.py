"""
The planning session: the online loop that the node, the replay and the offline runs share.

A :class:`PlannerSession` owns the road, the configuration, the horizon
planner, the passenger estimator, the warm start, the mode machine and the
safety envelope.  It is fed odometry (:meth:`PlannerSession.step`) and
answers each message with a :class:`TickResult`: whether the message was
taken, and, at most ``rate_hz`` times per second by the odometry's own
stamps, a command computed from it.  The ROS node is an adapter of this
class; the replay harness and :mod:`ms_speed_planner.core.simulation` drive
the same class, so offline, node and replay cannot diverge.

Modes (:data:`ms_speed_planner.interface.MODES`)::

    waiting   no road or no odometry yet: no command
    planning  the NMPC's command (a jerk-limited launch below v_min)
    stopping  the comfortable final stop at the end of the road
    stopped   at the end of the road: 0
    stale     no odometry for odom_timeout_s: jerk-limited safe stop
    fault     implausible odometry (speed, position, heading, off the path):
              jerk-limited safe stop until recovery_samples good ones in a row
    error     an internal error in a tick: jerk-limited safe stop

The safety envelope (docs/reliability.md) holds for every command whatever
produced it: never above min(v_max, the road's limit at s, the external
limit), never negative, and within the jerk- and acceleration-limited ramp
from the state the command starts from.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ms_speed_planner.config import PlannerConfig
from ms_speed_planner.core import sickness
from ms_speed_planner.core.budget import BudgetFollower
from ms_speed_planner.core.ocp import IX_A, IX_V, N_X, OcpSolution
from ms_speed_planner.core.planner import HorizonPlanner, sickness_params
from ms_speed_planner.core.road import Road
from ms_speed_planner.core.road.smoothing import wrap
from ms_speed_planner.core.vehicle import (TimeProfile, final_stop, final_stop_distance_m, final_stop_feasible,
                                           move_to_stop, ramp_state)
from ms_speed_planner.errors import InputError
from ms_speed_planner.interface import ERROR, OK, WARN

NS = 1_000_000_000
LAUNCH_ACCEL_SHARE = 0.5
"""Share of a_max used to reach v_min from a standstill (the launch) [1]."""
CLAMP_REPORT_MPS = 0.05
"""A command clamped by more than this is reported (smaller ones are the solver's tolerance) [m/s]."""
NO_WALL_TIME_LIMIT_S = 0.0
"""solve_timeout_s of a solve bounded by iterations only (replay and offline runs): 0 is no wall-time limit."""
RAMP_TOLERANCE = 0.01
"""Share of the jerk-limited band j_max T^2 by which a command may lie outside it unmoved [1]."""
PROJECTION_MARGIN_M = 20.0
"""Half-width added to the distance the speed allows when the projection searches near the last position [m]."""
END_TOLERANCE_M = 0.25
"""A vehicle at rest this close to the end of the path (or beyond it) has arrived; one at rest farther before
it moves on to it.  The value is nav2's default goal tolerance (``xy_goal_tolerance``) [m]."""
STANDSTILL_MPS = 0.05
"""Below this measured speed the vehicle is at rest [m/s]."""
V_MIN_TOLERANCE_SHARE = 0.02
"""A measured speed this share below v_min is planned from v_min: a vehicle that lags the launch's command
approaches v_min from below and would never reach it [1]."""
MAX_PLAUSIBLE_ACCEL_MPS2 = 15.0
"""Beyond about 1.5 g of lateral or longitudinal acceleration no road vehicle's tyres hold: a sensor fault [m/s^2]."""
_AHEAD_SHARES = np.linspace(0.0, 1.0, 6)  # where the command's curvature is read over the next tick's road

# ================================================================================================
# inputs and outputs


@dataclasses.dataclass(frozen=True)
class Odometry:
    """
    One odometry message in SI units (what the node takes from nav_msgs/Odometry).

    Attributes
    ----------
    stamp_ns : int
        Header stamp [ns]; 0 means unstamped (the session then uses ``now_ns``).
    x_m, y_m : float
        Position in the path's frame [m].
    v_mps : float
        Forward speed, ``twist.linear.x`` [m/s] (negative: reversing).
    yaw_rad : float
        Heading from the orientation [rad]; NaN when the message carries none.
    yaw_rate_radps : float
        ``twist.angular.z`` [rad/s]; the lateral acceleration is v * yaw rate.
    frame_id : str
        ``header.frame_id``.
    a_long_mps2, a_lat_mps2 : float
        Measured accelerations [m/s^2] when known (offline runs); NaN: the
        estimator takes a_long from speed differences and a_lat = v * yaw rate.
    """

    stamp_ns: int
    x_m: float
    y_m: float
    v_mps: float
    yaw_rad: float = math.nan
    yaw_rate_radps: float = 0.0
    frame_id: str = ""
    a_long_mps2: float = math.nan
    a_lat_mps2: float = math.nan


@dataclasses.dataclass(frozen=True)
class Command:
    """
    A speed command: the state to reach ``horizon_s`` after ``stamp_ns``.

    Attributes
    ----------
    stamp_ns : int
        Stamp of the odometry it was computed from (the node clock for the watchdog) [ns].
    v_mps, a_mps2 : float
        Target speed [m/s] (>= 0) and tangential acceleration [m/s^2].
    horizon_s : float
        When the targets apply, after the stamp (the tick period) [s].
    mode : str
        What produced it (a command mode of :data:`ms_speed_planner.interface.MODES`).
    msi_pct : float
        The passengers' estimated MSI at the stamp [%].
    """

    stamp_ns: int
    v_mps: float
    a_mps2: float
    horizon_s: float
    mode: str
    msi_pct: float


@dataclasses.dataclass(frozen=True)
class TickResult:
    """
    What the session did with one input (an odometry message, or a watchdog check).

    Attributes
    ----------
    stamp_ns : int
        The input's stamp [ns].
    input : str
        ``"odometry"`` or ``"watchdog"``.
    accepted : bool
        The message was taken (false: rejected, ``message`` says why).
    mode : str
        The mode after this input.
    level : int
        OK, WARN or ERROR (:mod:`ms_speed_planner.interface`).
    message : str
        The reasons, ``"; "``-separated (empty when all is well).
    command : Command or None
        The command computed from this input, if a tick was due.
    plan : OcpSolution or None
        The NMPC plan of this tick (mode planning only).
    plan_s0_m : float
        Arc length where the plan starts [m].
    s_m, lateral_offset_m, remaining_m : float
        Where the vehicle is on the road [m] (NaN when unknown).
    speed_limit_mps : float
        The bound in force at s: min(v_max, road limit, external limit) [m/s].
    msi_pct : float
        The passengers' estimated MSI after this input [%].
    solver_status, solver_success, fallback, solve_time_ms, iterations
        The solve of this tick (empty when there was none).
    events : tuple of (int, str)
        Transitions worth a log line: (level, text).
    tick_due_ns : int
        :attr:`PlannerSession.tick_due_ns` after this input [ns]: odometry
        stamped before it makes no tick (0: the next odometry taken does).
    """

    stamp_ns: int
    input: str
    accepted: bool
    mode: str
    level: int
    message: str
    command: Command | None = None
    plan: OcpSolution | None = None
    plan_s0_m: float = math.nan
    s_m: float = math.nan
    lateral_offset_m: float = math.nan
    remaining_m: float = math.nan
    speed_limit_mps: float = math.nan
    msi_pct: float = 0.0
    solver_status: str = ""
    solver_success: bool = False
    fallback: str = ""
    solve_time_ms: float = math.nan
    iterations: int = 0
    events: tuple = ()
    tick_due_ns: int = 0
    predicted_arrival_msi_pct: float = math.nan  # comfort budget (msi_target_pct > 0): MSI predicted at arrival

    @property
    def ticked(self) -> bool:
        """A command was computed from this input."""
        return self.command is not None


@dataclasses.dataclass
class _Report:
    """What one input did, built up while it is handled (internal)."""

    level: int = OK
    messages: list = dataclasses.field(default_factory=list)
    events: list = dataclasses.field(default_factory=list)

    def add(self, level: int, message: str) -> None:
        self.level = max(self.level, level)
        if message:
            self.messages.append(message)


# ================================================================================================
# the end of the road (shared by every driver of the planner)


def final_stop_ok(road: Road, v_mps: float, a_mps2: float, distance_m: float, config: PlannerConfig) -> bool:
    """
    Return whether the final stop from (v, a) over the last ``distance_m`` of the road keeps every limit.

    :func:`~ms_speed_planner.core.vehicle.final_stop_feasible` checks the
    tangential limits; this also keeps sqrt(a_t^2 + (v^2 rho)^2) <= a_max
    where the rest of the road curves.
    """
    if distance_m <= 0.0 or not final_stop_feasible(v_mps, a_mps2, distance_m, a_max_mps2=config.a_max_mps2,
                                                    j_max_mps3=config.j_max_mps3):
        return False
    return _keeps_a_max(road, final_stop(v_mps, a_mps2, distance_m, dt_s=0.05), distance_m, config)


def _keeps_a_max(road: Road, stop: TimeProfile, distance_m: float, config: PlannerConfig) -> bool:
    """Whether a stop over the last ``distance_m`` keeps sqrt(a_t^2 + (v^2 rho)^2) <= a_max where the road curves."""
    rho = road.curvature(np.clip(road.length_m - distance_m + stop.s_m, 0.0, road.length_m))
    return bool(np.max(np.hypot(stop.a_mps2, stop.v_mps**2 * rho)) <= config.a_max_mps2 * (1 + 1e-9))


def final_stop_due(road: Road, s_m: float, v_mps: float, a_mps2: float, *, v_next_mps: float,
                   a_next_mps2: float, step_m: float, config: PlannerConfig) -> bool:
    """
    Return whether the final stop must begin now rather than after the next step.

    It begins at the last state from which it keeps the limits: near the end
    (at most 5 v_min, within twice the stop distance plus one step), when it
    is possible now and would no longer be from the next planned state
    (``step_m`` ahead), or when it is already too late for one within the
    limits.
    """
    remaining = road.length_m - s_m
    d_stop = final_stop_distance_m(v_mps, a_max_mps2=config.a_max_mps2, j_max_mps3=config.j_max_mps3)
    # the stop is open loop and ignores the MS cost: it only takes over the last metres at low speed
    if v_mps > 5.0 * config.v_min_mps or remaining > 2.0 * d_stop + step_m:
        return False
    if final_stop_ok(road, v_mps, a_mps2, remaining, config):
        if final_stop_ok(road, v_next_mps, a_next_mps2, remaining - step_m, config):
            return False
        # a plan still accelerating may wait for the quartic of the next tick, but only if that one keeps the
        # limits: otherwise the stop would end beyond the end of the road
        return not (a_next_mps2 > 0.1 and move_to_stop_ok(road, v_next_mps, a_next_mps2, remaining - step_m, config))
    # the cubic does not keep the limits from here (a plan still accelerating on a short path): the quickest
    # quartic (what the stop then is) at the last state from which it reaches the end within the limits
    if move_to_stop_ok(road, v_mps, a_mps2, remaining, config):
        return remaining < d_stop or not move_to_stop_ok(road, v_next_mps, a_next_mps2, remaining - step_m, config)
    return remaining < d_stop


def move_to_stop_ok(road: Road, v_mps: float, a_mps2: float, distance_m: float, config: PlannerConfig) -> bool:
    """
    Return whether the :func:`~ms_speed_planner.core.vehicle.move_to_stop` over the last ``distance_m`` keeps limits.

    As :func:`final_stop_ok`: the tangential limits, and sqrt(a_t^2 + (v^2 rho)^2) <= a_max where the road curves.
    """
    move = move_to_stop(v_mps, a_mps2, distance_m, a_max_mps2=config.a_max_mps2, j_max_mps3=config.j_max_mps3,
                        dt_s=0.05) if distance_m > 0.0 else None
    return move is not None and _keeps_a_max(road, move, distance_m, config)


def plan_state_at(plan: OcpSolution, t_s: float) -> tuple[float, float, float]:
    """
    Return (s, v, a) of a plan ``t_s`` after its start, with the plan's constant jerk in time per step.

    Within step k the jerk j_k is constant in time (the model's da/dt = j),
    so a is linear and v quadratic in t from the node's (v_k, a_k): this is
    the motion a vehicle executing the plan drives, and what
    :class:`~ms_speed_planner.core.tracking.TrackingVehicle` reproduces.
    """
    t_nodes = plan.t_s
    k = int(np.clip(np.searchsorted(t_nodes, t_s, side="right") - 1, 0, plan.j_mps3.size - 1))
    tau = float(t_s - t_nodes[k])
    j = float(plan.j_mps3[k])
    v0, a0, s0 = float(plan.v_mps[k]), float(plan.a_t_mps2[k]), float(plan.s_m[k])
    return (s0 + v0 * tau + a0 * tau**2 / 2.0 + j * tau**3 / 6.0, v0 + a0 * tau + j * tau**2 / 2.0, a0 + j * tau)


# ================================================================================================
# the session


class PlannerSession:
    """
    The online planning loop, without ROS.

    Parameters
    ----------
    config : PlannerConfig
        Every parameter; replace with :meth:`set_config`.
    tick_period_s : float, optional
        Time between ticks by the odometry stamps [s]; default ``1 / config.rate_hz``
        (the offline whole-road plan uses ``config.step_time_s``).
    wall_time_limit : bool
        Bound each solve by ``config.solve_timeout_s`` of wall time (the live
        node).  False: by iterations only, so that the result is the same
        under any load (replay and offline runs).
    ideal_tracking : bool
        The paper's simulation (:func:`ms_speed_planner.core.simulation.plan_route`):
        each command is the plan's second node, and the next tick is due when
        the plan reaches it (``tick_period_s`` is then the nominal step).
    """

    def __init__(self, config: PlannerConfig, *, tick_period_s: float | None = None,
                 wall_time_limit: bool = True, ideal_tracking: bool = False) -> None:
        self._config = config
        self.tick_period_s = float(tick_period_s) if tick_period_s is not None else 1.0 / config.rate_hz
        if not (self.tick_period_s > 0.0 and math.isfinite(self.tick_period_s)):
            raise InputError(f"tick period {tick_period_s!r} s must be > 0")
        self._period_ns = int(round(self.tick_period_s * NS))
        self.wall_time_limit = wall_time_limit
        self.ideal_tracking = ideal_tracking
        # built once on a placeholder road, so that the first real solve costs no build time
        self._planner = HorizonPlanner(Road.from_points([0.0, 100.0], [0.0, 0.0], source="<start-up>"), config)
        self.estimator = sickness.PassengerEstimator(max_gap_s=config.max_odom_gap_s)
        self.road: Road | None = None
        self._base_road: Road | None = None
        self.road_frame = ""
        self.road_poses = 0
        self.external_limit_mps: float | None = None
        self.mode = "waiting"
        self._reset_motion()
        self._last_stamp_ns: int | None = None
        self._solve_values: dict | None = None
        self._solve_config: tuple[PlannerConfig, PlannerConfig] | None = None
        self.budget = BudgetFollower(inline=ideal_tracking)  # offline: the pre-plan at once; live: a child

    # ------------------------------------------------------------------------------ configuration
    @property
    def config(self) -> PlannerConfig:
        """The configuration in use."""
        return self._config

    def set_config(self, config: PlannerConfig) -> None:
        """Use ``config`` from the next input on (it was validated when built)."""
        previous = self._config
        self._config = config
        self.estimator.max_gap_s = config.max_odom_gap_s
        if config.msi_target_pct != previous.msi_target_pct:  # comfort budget: pre-plan the path again
            self._start_preplan()

    def warm_up(self) -> None:
        """Solve once on the placeholder road so that the solver's libraries are loaded before the first path."""
        x0 = np.zeros(N_X)
        x0[IX_V] = max(self._config.v_min_mps, 5.0)
        self._planner.solve(0.0, x0, self._config_for_solve())
        self._planner.optimizer.reset()

    def set_road(self, road: Road, *, frame_id: str = "", poses: int = 0) -> None:
        """
        Follow ``road`` from the next odometry on.

        The passengers' state is kept (they are the same people); the
        vehicle is projected anew, any final stop is cancelled and the warm
        start dropped, and the next tick plans from the measured speed.  The
        same path again (a planner that republishes it) changes nothing but
        the frame and pose count: the plan, the warm start, the road speed
        limits and a final stop in progress go on.
        """
        if self._base_road is not None and frame_id == self.road_frame and road.same_geometry(self._base_road):
            self.road_frame, self.road_poses = frame_id, int(poses)
            return
        self._planner.set_road(road, self._config)
        self.road, self._base_road, self.road_frame, self.road_poses = road, road, frame_id, int(poses)
        self._start_preplan()  # comfort budget (msi_target_pct > 0 only)
        last = self._last_sample   # where the vehicle was, on the new road: the limits there apply at once
        self._s_m = float(road.project(last.x_m, last.y_m)[0]) if last is not None else None
        self._stop = None
        self._stop_start_ns = 0
        self._planned_s_m = None   # a position on the old road
        if self.mode in ("stopping", "stopped", "waiting"):
            self.mode = "waiting" if self._last_sample is None else "planning"

    @property
    def optimizer(self):
        """The NMPC (:class:`~ms_speed_planner.core.ocp.SpeedOptimizer`), e.g. to prepare new solver limits."""
        return self._planner.optimizer

    @property
    def base_road(self) -> Road | None:
        """The road as last given to :meth:`set_road`, without the limits of :meth:`set_road_limits`."""
        return self._base_road

    @property
    def last_odometry_frame(self) -> str | None:
        """``frame_id`` of the last odometry taken (None before any)."""
        return self._last_sample.frame_id if self._last_sample is not None else None

    def set_road_limits(self, road: Road) -> None:
        """
        Use ``road``, the same geometry as the road in use with other speed limits, from the next tick.

        The position on the road and any final stop are kept (only the limits change).
        """
        if self.road is None or road.length_m != self.road.length_m:
            raise InputError("set_road_limits needs the geometry of the road in use (built by "
                             "Road.with_speed_limits from base_road)")
        self._planner.set_road(road, self._config)
        self.road = road

    @property
    def final_stop(self) -> TimeProfile | None:
        """The final stop in progress (from the tick it began), or None."""
        return self._stop

    def set_speed_limit(self, limit_mps: float | None) -> None:
        """Set (or clear, with None) the external speed limit [m/s], applied from the next tick."""
        if limit_mps is not None and not (limit_mps > 0.0 and math.isfinite(limit_mps)):
            raise InputError(f"external speed limit {limit_mps!r} m/s must be > 0 (None: no limit)")
        self.external_limit_mps = None if limit_mps is None else float(limit_mps)

    def reset_trip(self) -> None:
        """Start a new trip with new passengers: their motion-sickness state back to 0."""
        self.estimator.reset()

    def _reset_motion(self) -> None:
        self._s_m: float | None = None
        self._lateral_m = math.nan
        self._last_sample: Odometry | None = None     # last message taken (stamp order)
        self._fed_stamp_ns: int | None = None         # last message given to the estimator
        self._next_tick_ns: int | None = None
        self._command: Command | None = None          # last command
        self._planned_s_m: float | None = None     # where it is due, if the NMPC planned it
        self._stop: TimeProfile | None = None
        self._stop_start_ns = 0
        self._fault: str = ""
        self._good_in_row = 0
        self._stale = False

    # ------------------------------------------------------------------------------ odometry
    def step(self, odom: Odometry, *, now_ns: int | None = None) -> TickResult:
        """
        Take one odometry message; plan if a tick is due.

        Parameters
        ----------
        odom : Odometry
            The message.
        now_ns : int, optional
            The node clock [ns]: stamps too far in the future or too old are
            rejected against it, and an unstamped message gets it.  Offline
            runs give none.

        Returns
        -------
        TickResult
            Never raises for bad input: a rejection is a result with ``accepted = False``.
        """
        report = _Report()
        stamp = int(odom.stamp_ns)
        reason = self._check_stamp(odom, now_ns, report)
        if reason:
            report.add(WARN if self.mode not in ("fault", "error") else ERROR, f"rejected odometry: {reason}")
            return self._result(stamp if stamp > 0 else (now_ns or 0), "odometry", False, report)
        if stamp <= 0:
            stamp = int(now_ns)
            odom = dataclasses.replace(odom, stamp_ns=stamp)
        previous = self._last_sample
        self._last_sample = odom
        self._last_stamp_ns = stamp
        if self._stale:
            self._stale = False
            report.events.append((OK, "odometry is back"))
        if self._check_physics(odom, previous, report):
            self._feed_estimator(odom)
        due = stamp >= self.tick_due_ns
        if self.road is None:
            report.add(WARN, "waiting for a path: no command")
            self.mode = "waiting"
            return self._result(stamp, "odometry", True, report)
        if not due:
            return self._result(stamp, "odometry", True, report)
        self._next_tick_ns = (self._next_tick_ns + self._period_ns
                              if self._next_tick_ns is not None and stamp < self._next_tick_ns + self._period_ns
                              else stamp + self._period_ns)
        event = self.budget.poll()
        if event is not None:
            report.events.append(event)
        try:
            command, plan = self._tick(odom, report)
        except Exception as exc:  # noqa: BLE001 - a tick must never leave the vehicle without a command
            report.add(ERROR, f"internal error: {exc!r}; jerk-limited safe stop")
            report.events.append((ERROR, f"tick failed: {exc!r}"))
            self.mode = "error"
            command, plan = self._safe_stop(stamp, report), None
        if self.ideal_tracking and command is not None:
            self._next_tick_ns = stamp + int(round(command.horizon_s * NS))
        return self._result(stamp, "odometry", True, report, command=command, plan=plan)

    @property
    def tick_due_ns(self) -> int:
        """
        The earliest odometry stamp that makes the next tick [ns]; 0: the next odometry taken does.

        Ticks fall due ``1 / rate_hz`` apart on the odometry stamps, with a
        tolerance of a tenth of the period (at most 1 ms) for stamps rounded
        by their publisher.  Until a tick, a watchdog's safe stop or a reset
        changes it, an odometry stamped before it feeds the passenger
        estimator and gives no command: the replay sends such messages
        without waiting for their answers (docs/replay.md).
        """
        if self._next_tick_ns is None:
            return 0
        return self._next_tick_ns - min(NS // 1000, self._period_ns // 10)

    def _check_stamp(self, odom: Odometry, now_ns: int | None, report: _Report) -> str:
        """Return why the message cannot be taken at all (order, clock, non-finite values), or ''."""
        cfg = self._config
        # named as in nav_msgs/Odometry, which is where a user looks
        values = {"pose.position.x": odom.x_m, "pose.position.y": odom.y_m, "twist.linear.x": odom.v_mps,
                  "twist.angular.z": odom.yaw_rate_radps}
        bad = [name for name, value in values.items() if not math.isfinite(value)]
        if bad:
            return f"NaN/Inf in {', '.join(bad)}"
        if self.road is not None and self.road_frame and odom.frame_id and odom.frame_id != self.road_frame:
            return (f"the odometry is in frame '{odom.frame_id}' but the path is in frame '{self.road_frame}'; "
                    "the planner does not transform: publish both in one frame")
        stamp = int(odom.stamp_ns)
        if stamp <= 0:
            if now_ns is None:
                return "the odometry is not stamped (header.stamp is 0)"
            report.events.append((WARN, "odometry is not stamped: the node clock is used"))
            return ""
        if now_ns is not None:
            if stamp > now_ns + cfg.max_clock_skew_s * NS:
                return (f"stamped {(stamp - now_ns) / NS:.3f} s after the node clock (> max_clock_skew_s "
                        f"{cfg.max_clock_skew_s:g} s): a stamp from the future")
            if stamp < now_ns - cfg.odom_timeout_s * NS:
                return (f"stamped {(now_ns - stamp) / NS:.3f} s before the node clock (> odom_timeout_s "
                        f"{cfg.odom_timeout_s:g} s): too old to act on")
        last = self._last_stamp_ns
        if last is not None and stamp <= last:
            if now_ns is not None and now_ns < last - NS:
                # the clock itself went back (a bag loop, a simulator reset): a new beginning
                report.events.append((WARN, "the clock went back: odometry history and estimator timing reset"))
                self._reset_motion()
                self._last_stamp_ns = None
                self.estimator.t_s = None
                self.mode = "waiting"
                return ""
            return ("duplicate stamp" if stamp == last else
                    f"stamp goes back {(last - stamp) / NS:.3f} s from the previous odometry")
        return ""

    def _check_physics(self, odom: Odometry, previous: Odometry | None, report: _Report) -> bool:
        """Check speed, position and heading against physics and the road; handle the fault latch."""
        cfg = self._config
        problems = []
        v_cap = cfg.v_max_mps + cfg.speed_margin_mps
        if odom.v_mps < -cfg.speed_noise_mps:
            problems.append(f"negative speed {odom.v_mps:.2f} m/s (reversing is not planned)")
        elif odom.v_mps > v_cap:
            problems.append(f"speed {odom.v_mps:.2f} m/s above v_max_mps + speed_margin_mps ({v_cap:.2f} m/s)")
        a_lat = odom.a_lat_mps2 if math.isfinite(odom.a_lat_mps2) else odom.v_mps * odom.yaw_rate_radps
        for name, value in (("lateral acceleration", a_lat), ("longitudinal acceleration", odom.a_long_mps2)):
            if math.isfinite(value) and abs(value) > MAX_PLAUSIBLE_ACCEL_MPS2:
                problems.append(f"{name} {value:.3g} m/s^2 (> {MAX_PLAUSIBLE_ACCEL_MPS2:g} m/s^2: no road vehicle "
                                "holds that)")
        dt = (odom.stamp_ns - previous.stamp_ns) / NS if previous is not None else math.inf
        bridged = dt <= cfg.max_odom_gap_s
        if bridged:
            dv_max = cfg.a_max_mps2 * dt + cfg.speed_noise_mps
            if abs(odom.v_mps - previous.v_mps) > dv_max:
                problems.append(f"speed jumped {odom.v_mps - previous.v_mps:+.2f} m/s in {dt:.3f} s "
                                f"(> a_max dt + speed_noise_mps = {dv_max:.2f} m/s)")
            reach = max(abs(previous.v_mps), abs(odom.v_mps), 0.0) * dt + 0.5 * cfg.a_max_mps2 * dt**2 \
                + cfg.position_noise_m
            moved = math.hypot(odom.x_m - previous.x_m, odom.y_m - previous.y_m)
            if moved > reach:
                problems.append(f"position jumped {moved:.1f} m in {dt:.3f} s (the speed allows {reach:.1f} m)")
        if self.road is not None:
            problems += self._check_localisation(odom, dt if bridged else None)
        if problems:
            self._good_in_row = 0
            self._enter_fault("; ".join(problems), report)
            report.add(ERROR, "implausible odometry: " + "; ".join(problems))
            return False
        if self._fault:
            self._good_in_row += 1
            if self._good_in_row >= cfg.recovery_samples:
                report.events.append((OK, f"recovered from '{self._fault}' after {self._good_in_row} "
                                          "plausible odometry messages"))
                self._fault = ""
                if self.mode == "fault":
                    self.mode = "planning"
            else:
                report.add(ERROR, f"recovering from '{self._fault}': {self._good_in_row} of "
                                  f"{cfg.recovery_samples} plausible odometry messages")
        return True

    def _check_localisation(self, odom: Odometry, dt_s: float | None) -> list[str]:
        """Project the vehicle on the road (globally when the windowed search moved too far); check it."""
        cfg = self._config
        road = self.road
        problems = []
        if self._s_m is None or dt_s is None:
            s, lat = road.project(odom.x_m, odom.y_m)
        else:
            allowed = abs(odom.v_mps) * dt_s + 0.5 * cfg.a_max_mps2 * dt_s**2 + cfg.position_noise_m
            s, lat = road.project(odom.x_m, odom.y_m, s_guess_m=self._s_m, window_m=allowed + PROJECTION_MARGIN_M)
            if abs(s - self._s_m) > allowed or abs(lat) > cfg.max_lateral_offset_m:
                s_g, lat_g = road.project(odom.x_m, odom.y_m)
                if abs(lat_g) < abs(lat) - 1e-6:
                    s, lat = s_g, lat_g
                if abs(s - self._s_m) > allowed:
                    problems.append(f"position on the path jumped {s - self._s_m:+.1f} m in {dt_s:.3f} s "
                                    f"(the speed allows {allowed:.1f} m)")
        if s <= 0.0:   # before the start the projection's offset is from the start's tangent: use the distance
            x0, y0 = road.position(0.0)
            lat = math.copysign(math.hypot(odom.x_m - float(x0), odom.y_m - float(y0)), lat)
        self._s_m, self._lateral_m = float(s), float(lat)
        if abs(lat) > cfg.max_lateral_offset_m:
            problems.append(f"vehicle is {abs(lat):.2f} m from the path (> max_lateral_offset_m "
                            f"{cfg.max_lateral_offset_m:g} m)")
        if math.isfinite(odom.yaw_rad) and cfg.max_heading_error_deg < 180.0 and s < road.length_m:
            err = math.degrees(abs(float(wrap(np.array(odom.yaw_rad - float(road.heading(s)))))))
            if err > cfg.max_heading_error_deg:
                problems.append(f"heading is {err:.0f} deg from the path's (> max_heading_error_deg "
                                f"{cfg.max_heading_error_deg:g}): driving against the path?")
        return problems

    def _enter_fault(self, reason: str, report: _Report) -> None:
        if not self._fault:
            report.events.append((ERROR, f"fault: {reason}; jerk-limited safe stop"))
        self._fault = reason
        self._good_in_row = 0

    def _feed_estimator(self, odom: Odometry) -> None:
        """Give a plausible message to the passenger estimator (measured accelerations when known)."""
        cfg = self._config
        a_lat = odom.a_lat_mps2 if math.isfinite(odom.a_lat_mps2) else odom.v_mps * odom.yaw_rate_radps
        a_long = [odom.a_long_mps2] if math.isfinite(odom.a_long_mps2) else None
        self.estimator.update([odom.stamp_ns / NS], [max(odom.v_mps, 0.0)], [a_lat], sickness_params(cfg),
                              a_long_mps2=a_long)
        self._fed_stamp_ns = odom.stamp_ns

    # ------------------------------------------------------------------------------ the tick
    def _tick(self, odom: Odometry, report: _Report) -> tuple[Command | None, OcpSolution | None]:
        """Command from this message: safe stop on a fault, else plan, stop at the end, or stay stopped."""
        if self._fault:
            self.mode = "fault"
            return self._safe_stop(odom.stamp_ns, report), None
        cfg = self._config
        road = self.road
        stamp = odom.stamp_ns
        big_t = self.tick_period_s
        remaining = road.length_m - self._s_m
        v_meas = max(odom.v_mps, 0.0)
        at_rest = v_meas <= STANDSTILL_MPS
        if self.mode == "stopped" and at_rest and remaining > END_TOLERANCE_M:
            report.events.append((WARN, f"stopped {remaining:.2f} m before the end of the path: moving on to it"))
            self.mode = "planning"
        if self.mode == "stopped" or (at_rest and remaining <= END_TOLERANCE_M and self._stop is None):
            # at the end; or at rest there again (after a fault, a stale spell or a new path): stay
            self.mode = "stopped"
            report.add(OK, "stopped at the end of the path")
            return self._finish(self._make_command(stamp, 0.0, 0.0, "stopped", report, ref=(0.0, 0.0)), report), None
        v0, a0 = self._start_state(stamp, v_meas)
        if self._stop is not None:
            return self._follow_stop(stamp, report), None
        if remaining <= 0.5 * cfg.v_min_mps * big_t:
            return self._begin_stop(stamp, v0, a0, max(remaining, 0.0), report), None
        if v0 < cfg.v_min_mps * (1.0 - V_MIN_TOLERANCE_SHARE):
            # from rest the quickest move of d metres peaks at 1.875 d^(2/3) (j_max/60)^(1/3); within three
            # times the d that peaks at v_min, one move to the end (in time: the NMPC needs v >= v_min) is
            # shorter than a launch to v_min, the NMPC and a stop from it
            near = 3.0 * (cfg.v_min_mps / 1.875) ** 1.5 * math.sqrt(60.0 / cfg.j_max_mps3)
            move = move_to_stop(v0, a0, remaining, a_max_mps2=LAUNCH_ACCEL_SHARE * cfg.a_max_mps2,
                                j_max_mps3=cfg.j_max_mps3, dt_s=min(0.05, big_t)) if remaining <= near else None
            if move is not None:
                ahead = road.speed_limit(np.linspace(self._s_m, road.length_m, 21))
                cap = min(float(np.min(ahead)), self.speed_limit_at(self._s_m))
                if float(move.v_mps.max()) <= cap + 1e-9:
                    # the last metres in one move
                    self._stop, self._stop_start_ns = move, stamp
                    report.events.append((OK, f"end of path in {remaining:.2f} m: moving there from "
                                              f"{v0:.2f} m/s and stopping, {move.t_s[-1]:.1f} s"))
                    return self._follow_stop(stamp, report), None
            # below v_min the space-domain model cannot plan: a jerk-limited launch to v_min
            v1, a1 = ramp_state(v0, a0, cfg.v_min_mps, big_t, accel_mps2=LAUNCH_ACCEL_SHARE * cfg.a_max_mps2,
                                decel_mps2=cfg.safe_decel_mps2, j_max_mps3=cfg.j_max_mps3)
            self.mode = "planning"
            report.add(OK, "launch to v_min")
            return self._finish(self._make_command(stamp, v1, a1, "planning", report, ref=(v0, a0)),
                                report), None
        x0 = np.zeros(N_X)
        x0[IX_V], x0[IX_A] = max(v0, cfg.v_min_mps), a0
        x0[2:] = self.estimator.state
        solve_config = self.budget.config(self._config_for_solve(), self._s_m, self._msi_state())
        _, _, sol = self._planner.solve(self._s_m, x0, solve_config, v_limit_mps=self.external_limit_mps)
        if self.ideal_tracking:
            big_t = float(sol.t_s[1])
            s1, v1, a1 = float(sol.s_m[1]), float(sol.v_mps[1]), float(sol.a_t_mps2[1])
        else:
            s1, v1, a1 = plan_state_at(sol, big_t)
        if final_stop_due(road, self._s_m, v0, a0, v_next_mps=v1, a_next_mps2=a1, step_m=s1, config=cfg):
            return self._begin_stop(stamp, v0, a0, remaining, report), None
        self.mode = "planning"
        if sol.success:
            report.add(OK, "")
        else:
            report.add(WARN, f"solver did not converge ({sol.status}): using the {sol.fallback} fallback plan")
            report.events.append((WARN, f"solver did not converge ({sol.status}): {sol.fallback} fallback"))
        self._solve_values = {"solver_status": sol.status, "solver_success": bool(sol.success),
                              "fallback": sol.fallback, "solve_time_ms": sol.solve_time_s * 1e3,
                              "iterations": int(sol.iterations)}
        command = self._finish(self._make_command(stamp, v1, a1, "planning", report, ref=(v0, a0),
                                                  horizon_s=big_t), report)
        if command.v_mps > STANDSTILL_MPS:
            self._planned_s_m = self._s_m + s1
        return command, sol

    def _config_for_solve(self) -> PlannerConfig:
        """The configuration of a solve: without a wall-time limit unless the session has one."""
        cfg = self._config
        if self.wall_time_limit:
            return cfg
        if self._solve_config is None or self._solve_config[0] is not cfg:
            self._solve_config = (cfg, cfg.replace(solve_timeout_s=NO_WALL_TIME_LIMIT_S))
        return self._solve_config[1]

    def _start_state(self, stamp_ns: int, v_meas: float) -> tuple[float, float]:
        """
        Return the (v [m/s], a_t [m/s^2]) a tick starts from: the last plan's here while the vehicle follows it.

        Following means a planned command due within a tick of now (at
        rate_hz 10, odometry at 12 Hz ticks every 1/6 s, 1/15 s after the
        command was due) and a measured speed within
        ``replan_speed_deviation_mps`` of the plan's speed at the measured
        position (the command's, moved along the plan by dv/ds = a/v).
        Planning from the plan rather than the measurement keeps the plan
        going on where it was, as Autoware's smoother starts
        from its previous output: a vehicle that lags its commands would
        otherwise restart the braking from its higher speed every tick and
        fall ever further behind it.  Otherwise, and always in ideal tracking
        (the vehicle is where the plan put it), the measured speed, with the
        last command's acceleration while the speed is that close to the
        command, else the estimated acceleration.
        """
        cfg = self._config
        last = self._command
        if self._planned_s_m is not None and not self.ideal_tracking:   # ideal: the vehicle is where the plan put it
            late_s = (stamp_ns - last.stamp_ns) / NS - last.horizon_s
            if abs(late_s) <= self.tick_period_s:
                v_ref = max(last.v_mps + last.a_mps2 / last.v_mps * (self._s_m - self._planned_s_m), 0.0)
                if abs(v_meas - v_ref) <= cfg.replan_speed_deviation_mps:
                    return v_ref, float(np.clip(last.a_mps2, -cfg.a_max_mps2, cfg.a_max_mps2))
        if last is not None and abs(v_meas - last.v_mps) <= cfg.replan_speed_deviation_mps:
            a0 = last.a_mps2
        else:
            a0 = self.estimator.a_long_mps2
        return v_meas, float(np.clip(a0, -cfg.a_max_mps2, cfg.a_max_mps2))

    def _begin_stop(self, stamp: int, v: float, a: float, distance: float, report: _Report) -> Command:
        """Start the comfortable final stop from (v, a) over ``distance`` and command its first step."""
        cfg = self._config
        dt = min(0.05, self.tick_period_s)
        if final_stop_feasible(v, a, distance, a_max_mps2=cfg.a_max_mps2, j_max_mps3=cfg.j_max_mps3):
            self._stop = final_stop(max(v, 1e-3), a, max(distance, 1e-3), dt_s=dt)
        else:
            # the cubic does not keep the limits from here (a short path, or a plan still accelerating):
            # the quickest quartic from the same (v, a) that does, over the distance or, if the end is too
            # close for any, a little beyond it rather than brake harder than a_max / j_max
            need = max(distance, 1e-3)
            move = None
            while move is None and need < distance + 10.0 * final_stop_distance_m(
                    max(v, cfg.v_min_mps), a_max_mps2=cfg.a_max_mps2, j_max_mps3=cfg.j_max_mps3) + 1.0:
                move = move_to_stop(v, a, need, a_max_mps2=cfg.a_max_mps2, j_max_mps3=cfg.j_max_mps3, dt_s=dt)
                if move is None:
                    need = need * 1.1 + 0.01
            if move is None:   # not reached for a finite state within the limits; the old rule as a last resort
                a, need = 0.0, max(distance, final_stop_distance_m(v, a_max_mps2=cfg.a_max_mps2,
                                                                  j_max_mps3=cfg.j_max_mps3))
                move = final_stop(max(v, 1e-3), a, need, dt_s=dt)
            if need > distance + 1e-6:
                report.events.append((WARN, f"end of path too close for a comfortable stop: stopping over "
                                            f"{need:.2f} m, {need - distance:.2f} m beyond it"))
            self._stop, distance = move, need
        self._stop_start_ns = stamp
        report.events.append((OK, f"end of path in {self.road.length_m - self._s_m:.2f} m: final stop from "
                                  f"{v:.2f} m/s, {a:.2f} m/s^2 over {distance:.2f} m"))
        return self._follow_stop(stamp, report)

    def _follow_stop(self, stamp: int, report: _Report) -> Command:
        """Command the final stop's state one tick ahead (0 once it is over)."""
        stop = self._stop
        t = (stamp - self._stop_start_ns) / NS + self.tick_period_s
        if t >= stop.t_s[-1]:
            v, a = 0.0, 0.0
            self.mode = "stopped"
        else:
            v = float(np.interp(t, stop.t_s, stop.v_mps))
            a = float(np.interp(t, stop.t_s, stop.a_mps2))
            self.mode = "stopping"
        report.add(OK, f"final stop at the end of the path ({self.road.length_m - self._s_m:.2f} m left)")
        ref = self._reference()
        return self._finish(self._make_command(stamp, v, a, self.mode, report, ref=ref, ramp=False), report)

    def _safe_stop(self, stamp: int, report: _Report) -> Command | None:
        """A jerk-limited stop at safe_decel_mps2 from the last command (none if there never was one)."""
        cfg = self._config
        if self._command is None:
            report.add(WARN, "no command given yet: nothing to stop")
            return None
        v0, a0 = self._reference()
        v, a = ramp_state(v0, a0, 0.0, self.tick_period_s, accel_mps2=cfg.a_max_mps2, decel_mps2=cfg.safe_decel_mps2,
                          j_max_mps3=cfg.j_max_mps3)
        self._stop = None
        return self._finish(self._make_command(stamp, v, a, self.mode, report, ref=(v0, a0)), report)

    def _reference(self) -> tuple[float, float]:
        """The state the next command starts from when no measurement is trusted: the last command's."""
        last = self._command
        return (last.v_mps, last.a_mps2) if last is not None else (0.0, 0.0)

    # ------------------------------------------------------------------------------ the envelope
    def speed_limit_at(self, s_m: float) -> float:
        """Return min(v_max, the road's limit at s, the external limit) [m/s]."""
        cfg = self._config
        limit = cfg.v_max_mps
        if self.road is not None and math.isfinite(s_m):
            limit = min(limit, float(self.road.speed_limit(min(max(s_m, 0.0), self.road.length_m))))
        if self.external_limit_mps is not None:
            limit = min(limit, self.external_limit_mps)
        return limit

    def _make_command(self, stamp: int, v: float, a: float, mode: str, report: _Report, *,
                      ref: tuple[float, float], ramp: bool = True, horizon_s: float | None = None) -> Command:
        """
        Clamp (v, a) into the safety envelope and return the command.

        The ramp: with |j| <= j_max and |a| <= a_max over one tick from
        ``ref``, v lies in [v_ref + a_ref T + j_lo T^2/2, v_ref + a_ref T +
        j_hi T^2/2]; a command outside is moved to the nearest end.  Then the
        limit, which wins over the ramp (a limit that drops below what braking
        can reach is still never exceeded), and v >= 0.
        """
        cfg = self._config
        big_t = self.tick_period_s if horizon_s is None else horizon_s
        v_ref, a_ref = ref
        v_in = v
        if ramp:
            j_lo = max(-cfg.j_max_mps3, (-cfg.a_max_mps2 - a_ref) / big_t)
            j_hi = min(cfg.j_max_mps3, (cfg.a_max_mps2 - a_ref) / big_t)
            base = v_ref + a_ref * big_t
            lo, hi = base + j_lo * big_t**2 / 2.0, base + j_hi * big_t**2 / 2.0
            # a plan's node is integrated in space (RK4) and timed by the trapezoid rule: it may sit a
            # hair outside the constant-jerk band; only a real excess is moved
            tol = RAMP_TOLERANCE * cfg.j_max_mps3 * big_t**2
            if v < lo - tol or v > hi + tol:
                v = float(np.clip(v, lo, hi))
                a = a_ref + 2.0 * (v - base) / big_t
            a = float(np.clip(a, a_ref + j_lo * big_t - tol / big_t, a_ref + j_hi * big_t + tol / big_t))
        # the total acceleration: |a_t| leaves room for the lateral acceleration over the next tick
        a_lim = self._tangential_room(v, big_t)
        a = float(np.clip(a, -a_lim, a_lim))
        s_ahead = (self._s_m if self._s_m is not None else math.nan)
        cap = min(self.speed_limit_at(s_ahead), self.speed_limit_at(s_ahead + max(v, 0.0) * big_t))
        if v > cap:
            v, a = cap, min(a, 0.0)
        if v < 0.0:
            v, a = 0.0, max(a, 0.0) if v_in > 0.0 else 0.0
        if abs(v - v_in) > CLAMP_REPORT_MPS:
            report.add(WARN, f"command clamped from {v_in:.2f} to {v:.2f} m/s (limit {cap:.2f} m/s, "
                             f"jerk-limited ramp from {v_ref:.2f} m/s)")
        return Command(stamp_ns=int(stamp), v_mps=float(v), a_mps2=float(a), horizon_s=big_t, mode=mode,
                       msi_pct=self.estimator.msi_pct)

    def _tangential_room(self, v: float, horizon_s: float) -> float:
        """sqrt(a_max^2 - (v^2 |rho|_max)^2) over the road the vehicle covers in the next tick [m/s^2]."""
        cfg = self._config
        if self.road is None or self._s_m is None:
            return cfg.a_max_mps2
        ahead = np.clip(self._s_m + _AHEAD_SHARES * (max(v, 0.0) * horizon_s + 1.0), 0.0,
                        self.road.length_m)
        a_n = max(v, 0.0) ** 2 * float(np.max(np.abs(self.road.curvature(ahead))))
        return math.sqrt(max(cfg.a_max_mps2**2 - a_n**2, 0.0))

    def _finish(self, command: Command, report: _Report) -> Command:
        self._command = command
        self._planned_s_m = None
        return command

    # ------------------------------------------------------------------------------ watchdog
    def watchdog(self, now_ns: int) -> TickResult | None:
        """
        Check that odometry keeps coming; on silence, command a jerk-limited safe stop.

        Call it regularly (the node: every tick period on its clock).  Returns
        None while the odometry is fresh (or none ever came), else a result
        in mode ``stale`` with a command at most once per tick period.
        """
        cfg = self._config
        last = self._last_stamp_ns
        if last is None or self.road is None or now_ns - last <= cfg.odom_timeout_s * NS:
            return None
        report = _Report()
        age = (now_ns - last) / NS
        if not self._stale:
            self._stale = True
            report.events.append((WARN, f"odometry is stale ({age:.2f} s old > odom_timeout_s "
                                        f"{cfg.odom_timeout_s:g} s): jerk-limited safe stop"))
        report.add(WARN, f"odometry is stale ({age:.2f} s old > odom_timeout_s {cfg.odom_timeout_s:g} s): "
                         f"jerk-limited safe stop at {cfg.safe_decel_mps2:g} m/s^2")
        self.mode = "stale"
        command = None
        if self._command is None or now_ns - self._command.stamp_ns >= self._period_ns - self._period_ns // 10:
            command = self._safe_stop(now_ns, report)
        self._next_tick_ns = None   # the next odometry ticks at once
        return self._result(now_ns, "watchdog", True, report, command=command)

    # ------------------------------------------------------------------------------ results
    def _result(self, stamp: int, kind: str, accepted: bool, report: _Report, *, command: Command | None = None,
                plan: OcpSolution | None = None) -> TickResult:
        cfg = self._config
        s = self._s_m if self._s_m is not None else math.nan
        road_len = self.road.length_m if self.road is not None else math.nan
        solve = getattr(self, "_solve_values", None) if plan is not None else None
        self._solve_values = None
        return TickResult(
            stamp_ns=int(stamp), input=kind, accepted=accepted, mode=self.mode, level=report.level,
            message="; ".join(report.messages), command=command, plan=plan,
            plan_s0_m=s if plan is not None else math.nan, s_m=s, lateral_offset_m=self._lateral_m,
            remaining_m=road_len - s, speed_limit_mps=self.speed_limit_at(s) if self.road is not None else
            min(cfg.v_max_mps, self.external_limit_mps or math.inf),
            msi_pct=self.estimator.msi_pct, events=tuple(report.events), tick_due_ns=self.tick_due_ns,
            predicted_arrival_msi_pct=self.budget.track(self._s_m, self._msi_state())[1], **(solve or {}))

    # ------------------------------------------------------------------------------ passenger state
    def passenger_state(self) -> dict:
        """Return the passengers' state as plain numbers (for a state file)."""
        return self.estimator.snapshot()

    def restore_passenger_state(self, snapshot: dict) -> None:
        """Continue with a saved passenger state (the next odometry starts a new interval)."""
        self.estimator.restore(snapshot)

    # ------------------------------------------------------------------------------ comfort budget
    def set_budget(self, budget) -> None:
        """
        Follow a comfort budget from the next tick: a :class:`~ms_speed_planner.core.budget.WeightSchedule`
        or a :class:`~ms_speed_planner.core.budget.BudgetPlan` (with its prediction, tracked), or None.
        """
        self.budget.set(budget)

    @property
    def budget_status(self) -> dict | None:
        """The comfort budget's state (None while msi_target_pct is 0 and no budget is set)."""
        return self.budget.status(self._config, self._s_m, self._msi_state())

    def _msi_state(self) -> tuple[float, float]:
        state = self.estimator.state
        return float(state[sickness.MSI_INDEX]), float(state[sickness.MSI_INDEX + 1])

    def _start_preplan(self) -> None:
        self.budget.start(self.road, self._config, self._msi_state())  # an inline pre-plan's event: not needed
