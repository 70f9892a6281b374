"""
ROS 2 node ``speed_planner``: the planning session on live topics, as a managed (lifecycle) node.

An adapter of :class:`~ms_speed_planner.core.session.PlannerSession`:
parameters to the configuration, messages to the session's inputs, its
results to messages.  The topics, types and names are those of
:mod:`ms_speed_planner.interface`; ``docs/node.md`` has the tables.

Event-driven: every odometry message goes to the session at once (the
passenger estimator takes each one); at most ``rate_hz`` times per second by
the odometry's own stamps the session plans, and the command, stamped with
that odometry's stamp, goes out before anything else.  The subscription
keeps only the latest message, so a slow solve never builds a backlog.  A
watchdog on the node clock stops the vehicle when odometry stops.  Every
input taken gets one ``~/status`` message (PlannerStatus), which is what the
replay harness waits for; ``/diagnostics`` aggregates them every
``diagnostics_period_s``.  A Path is turned into a road in its own thread
while the old road serves.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import traceback
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import rclpy
from nav_msgs.msg import Odometry as OdometryMsg
from nav_msgs.msg import Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from ms_speed_msgs_py.msg import PlannedProfile, PlannerStatus, RoadSpeedLimits, SpeedCommand, SpeedLimit
from ms_speed_planner import interface as iface
from ms_speed_planner.config import PlannerConfig, parameter_specs
from ms_speed_planner.core import blasfeo
from ms_speed_planner.core.session import Command, PlannerSession, TickResult
from ms_speed_planner.errors import ConfigError, MsSpeedPlannerError, RoadError
from ms_speed_planner.interface import ERROR, NODE_NAME, OK, WARN
from ms_speed_planner.io.state_file import load_passenger_state, save_passenger_state
from ms_speed_planner.processes import single_threaded_blas
from ms_speed_planner.ros import convert
from ms_speed_planner.ros.path_road import PathRoadBuilder

MAX_LIVE_ITERATIONS = 1000
"""Largest max_iter the live node accepts: more could stall a tick [1]."""
STATE_SAVE_PERIOD_S = 5.0
"""How often the passengers' state is written to ``state_file`` [s of the node clock]."""
SHUTDOWN_WAIT_S = 2.0
"""How long the shutdown waits for a running tick [s]."""
PATH_TWIN_S = 2.0
"""A Path equal to the last one, through the other of the two path subscriptions within this time, is the
same message delivered twice [s]."""
LOG_THROTTLE_S = 2.0
"""Repeated log lines of the same kind are throttled to one per this many seconds."""


def _speed_limit_mps(value: float, percentage: bool, v_max_mps: float) -> float | None:
    """nav2's SpeedLimit in m/s: None for 0 (no limit), nan for a value that is none (negative, > 100 %...)."""
    if not math.isfinite(value) or value < 0.0 or (percentage and value > 100.0):
        return math.nan
    if value == 0.0:
        return None
    return v_max_mps * value / 100.0 if percentage else value


def live_problems(cfg: PlannerConfig) -> list[str]:
    """Return the reasons why ``cfg`` could stall the live loop (empty if none)."""
    problems = []
    period = 1.0 / cfg.rate_hz
    if cfg.solve_timeout_s > period:
        problems.append(f"solve_timeout_s = {cfg.solve_timeout_s:g} s is longer than the tick period "
                        f"1/rate_hz = {period:g} s: a slow solve would stall the loop")
    if cfg.max_iter > MAX_LIVE_ITERATIONS:
        problems.append(f"max_iter = {cfg.max_iter} is above {MAX_LIVE_ITERATIONS}: a solve could stall the loop")
    return problems


class SpeedPlannerNode(LifecycleNode):
    """
    The speed planner node: path, odometry and speed limits in; commands, plans and status out.

    Parameters
    ----------
    **kwargs
        Passed to :class:`rclpy.lifecycle.LifecycleNode` (context, parameter overrides...).

    Raises
    ------
    ConfigError
        The parameters (defaults, ``--params-file``, ``-p``) do not form a valid configuration.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._names = {f.name for f in parameter_specs()}
        self._config = self._declare_parameters()
        problems = live_problems(self._config)
        if problems:
            raise ConfigError("; ".join(problems))
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._commit_parameters)

        cfg = self._config
        self._lock = threading.RLock()          # the session and the counters
        self._session: PlannerSession | None = None
        self._active = False
        self._closing = False
        self._path_seq = 0                      # paths taken in, so that an older build cannot win
        self._last_path_key: tuple | None = None
        self._last_path_raw: bytes | None = None  # kept for a (re)configure: a latched Path arrives only once
        self._speed_limit: tuple[float, bool] | None = None   # the last SpeedLimit taken: (value, percentage)
        self._logged: dict[str, float] = {}
        self._window = _Window()
        self._last_result: TickResult | None = None
        self._last_saved_ns = 0

        # one executor thread for every callback (a multi-threaded executor spins hot while a callback
        # of a busy group waits, and takes the interpreter from the solve); the only slow input, a Path,
        # is built in its own thread
        self._path_thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="path-builder")
        self._path_roads = PathRoadBuilder()
        reliable = ReliabilityPolicy.RELIABLE
        odom_qos = QoSProfile(depth=cfg.odom_queue_depth, history=HistoryPolicy.KEEP_LAST,
                              reliability=reliable if cfg.odom_reliability == "reliable"
                              else ReliabilityPolicy.BEST_EFFORT)
        self.create_subscription(OdometryMsg, iface.ODOM_INPUT.name, self._on_odom, odom_qos)
        durabilities = {"both": (DurabilityPolicy.TRANSIENT_LOCAL, DurabilityPolicy.VOLATILE),
                        "transient_local": (DurabilityPolicy.TRANSIENT_LOCAL,),
                        "volatile": (DurabilityPolicy.VOLATILE,)}[cfg.path_durability]
        for k, durability in enumerate(durabilities):
            self.create_subscription(Path, iface.PATH_INPUT.name, lambda raw, k=k: self._on_path(raw, k),
                                     QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=reliable,
                                                durability=durability), raw=True)
        limit_qos = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=reliable)
        self.create_subscription(SpeedLimit, iface.SPEED_LIMIT_INPUT.name, self._on_speed_limit, limit_qos)
        self.create_subscription(RoadSpeedLimits, iface.ROAD_SPEED_LIMITS_INPUT.name, self._on_road_limits,
                                 limit_qos)
        out = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=reliable)
        self._pub_command = self.create_publisher(SpeedCommand, iface.COMMAND.name, out)
        self._pub_status = self.create_publisher(PlannerStatus, iface.STATUS.name, out)
        self._pub_speed = self.create_publisher(Float64, iface.TARGET_SPEED.name, out)
        self._pub_accel = self.create_publisher(Float64, iface.TARGET_ACCELERATION.name, out)
        self._pub_msi = self.create_publisher(Float64, iface.MSI.name, out)
        self._pub_profile = self.create_publisher(PlannedProfile, iface.PLANNED_PROFILE_OUTPUT.name, out)
        self._pub_path = self.create_publisher(Path, iface.PLANNED_PATH.name, out)
        from visualization_msgs.msg import MarkerArray

        self._pub_markers = self.create_publisher(MarkerArray, iface.PLANNED_SPEED_MARKERS.name, out)
        from diagnostic_msgs.msg import DiagnosticArray

        self._pub_diag = self.create_publisher(DiagnosticArray, iface.DIAGNOSTICS_OUTPUT.name, out)
        self.create_service(Trigger, iface.RESET_MSI.name, self._on_reset_msi)
        self._watchdog = self.create_timer(1.0 / cfg.rate_hz, self._on_watchdog)
        self._diag_timer = self.create_timer(cfg.diagnostics_period_s, self._on_diagnostics)
        self.get_logger().info(
            f"speed planner up ({'autostart' if cfg.autostart else 'waiting for a lifecycle manager'}): "
            f"{cfg.rate_hz:g} Hz, cost {cfg.cost}, c_ms {cfg.c_ms:g}; inputs "
            f"'{self.resolve_topic_name(iface.PATH_INPUT.name)}' and "
            f"'{self.resolve_topic_name(iface.ODOM_INPUT.name)}'")
        if cfg.autostart:
            self.trigger_configure()
            if self._session is not None:
                self.trigger_activate()

    # ---------------------------------------------------------------------------------- lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Build the solver (once), restore the passengers from ``state_file``."""
        cfg = self._config
        try:
            # solve_timeout_s 0 is no wall-time limit: the session then passes it on unchanged, and a later
            # change of the parameter applies
            session = PlannerSession(cfg, wall_time_limit=True)
            session.warm_up()
        except MsSpeedPlannerError as exc:
            self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        if cfg.state_file:
            try:
                snapshot = load_passenger_state(cfg.state_file)
            except MsSpeedPlannerError as exc:
                self.get_logger().warn(f"state_file: {exc}; the passengers start at 0 %")
                snapshot = None
            if snapshot is not None:
                session.restore_passenger_state(snapshot)
                self.get_logger().info(f"resumed the passengers' state from {cfg.state_file}: MSI "
                                       f"{session.estimator.msi_pct:.3f} %")
        with self._lock:
            self._session = session
            self._apply_speed_limit()
            raw = self._last_path_raw
            if raw is not None:   # a Path taken before: build it for this session
                self._path_seq += 1
                self._path_thread.submit(self._adopt_path, raw, self._path_seq, cfg, None)
        blas = f" (HPIPM on BLASFEO: {blasfeo.select()})" if cfg.solver == "sqp" else ""
        self.get_logger().info(f"configured: solver built{blas}" + ("; building the path taken before" if raw else ""))
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start commanding."""
        with self._lock:
            self._active = True
        self.get_logger().info("active: commanding")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop commanding; publish a last stop request (target speed 0)."""
        with self._lock:
            self._active = False
            session = self._session
            if session is not None and session.road is not None:
                now = self._now_ns()
                stop = Command(stamp_ns=now, v_mps=0.0, a_mps2=0.0, horizon_s=session.tick_period_s,
                               mode="inactive", msi_pct=session.estimator.msi_pct)
                self._pub_command.publish(convert.command_msg(stop, session.road_frame))
                self._pub_speed.publish(Float64(data=0.0))
                self._pub_accel.publish(Float64(data=0.0))
            self._save_state(force=True)
        self.get_logger().info("inactive: no commands (a stop request was sent)")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Drop the session (the solver is built again at the next configure)."""
        with self._lock:
            self._save_state(force=True)
            if self._session is not None:
                self._session.budget.cancel()
            self._session = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Keep the passengers' state for a restart."""
        with self._lock:
            self._save_state(force=True)
            self._active = False
        return TransitionCallbackReturn.SUCCESS

    # ---------------------------------------------------------------------------------- parameters
    def _declare_parameters(self) -> PlannerConfig:
        """Declare every PlannerConfig field with its descriptor; return the resulting config."""
        defaults = PlannerConfig()
        values = {}
        for field in parameter_specs():
            default = getattr(defaults, field.name)
            self.declare_parameter(field.name, default, convert.descriptor(field, default))
            values[field.name] = self.get_parameter(field.name).value
        return PlannerConfig(**values)

    def _validate_parameters(self, params: list) -> SetParametersResult:
        """Accept a change only if the whole configuration stays valid and cannot stall the loop."""
        for p in params:
            if p.name == "use_sim_time":
                return SetParametersResult(successful=False, reason=(
                    "use_sim_time cannot change while the node runs (its clock and every stamp check would "
                    "jump); restart the node with -p use_sim_time:=true"))
        changes = {p.name: p.value for p in params if p.name in self._names}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            candidate = self._config.replace(**changes)
            problems = live_problems(candidate)
            if problems:
                raise ConfigError("; ".join(problems))
        except ConfigError as exc:
            self.get_logger().warn(f"rejected parameter change {changes}: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _commit_parameters(self, params: list) -> None:
        """Use the validated values from the next input on (solver limits are per-solve values: no rebuild)."""
        changes = {p.name: p.value for p in params if p.name in self._names}
        if not changes:
            return
        old = self._config
        new = old.replace(**changes)
        with self._lock:
            self._config = new
            if self._session is not None:
                self._session.set_config(new)
                if new.v_max_mps != old.v_max_mps:
                    self._apply_speed_limit()   # a percentage limit is a share of v_max
        for name in changes:
            if getattr(old, name) != getattr(new, name):
                self.get_logger().info(f"parameter {name}: {getattr(old, name)!r} -> {getattr(new, name)!r}")

    # ---------------------------------------------------------------------------------- inputs
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_odom(self, msg: OdometryMsg) -> None:
        """One odometry message: to the session; publish the command (first) and the status."""
        if self._closing:
            return
        try:
            odom = convert.odometry_from_msg(msg)
            with self._lock:
                session = self._session
                if session is None:
                    return
                result = session.step(odom, now_ns=self._now_ns())
                self._publish_result(session, result)
        except Exception as exc:  # noqa: BLE001 - a bad message or a bug must not stop the executor
            if self._shutting_down():
                return
            self._log(ERROR, "odom-callback", f"odometry handler failed: {exc!r}\n{traceback.format_exc()}")

    def _on_watchdog(self) -> None:
        """Every tick period: stop the vehicle when odometry has stopped coming."""
        if self._closing:
            return
        try:
            with self._lock:
                session = self._session
                if session is None:
                    return
                result = session.watchdog(self._now_ns())
                if result is not None:
                    self._publish_result(session, result)
                self._save_state()
        except Exception as exc:  # noqa: BLE001
            if self._shutting_down():
                return
            self._log(ERROR, "watchdog", f"watchdog failed: {exc!r}\n{traceback.format_exc()}")

    def _on_path(self, raw: bytes, subscription: int = 0) -> None:
        """Take a serialised Path in; its road is built in the path thread (see :mod:`.path_road`)."""
        if self._closing:
            return
        import time

        key = hash(raw)
        last = self._last_path_key
        now = time.monotonic()
        if last is not None and last[0] == key and last[1] != subscription and now - last[2] < PATH_TWIN_S:
            return   # the same message through the other (latched/volatile) subscription
        self._last_path_key = (key, subscription, now)
        self._last_path_raw = raw
        with self._lock:
            self._path_seq += 1
            seq = self._path_seq
            cfg = self._config
            odom_frame = self._session.last_odometry_frame if self._session is not None else None
        self._path_thread.submit(self._adopt_path, raw, seq, cfg, odom_frame)

    def _adopt_path(self, raw: bytes, seq: int, cfg: PlannerConfig, odom_frame: str | None) -> None:
        """In the path thread: build the road of a Path and hand it to the session (a newer Path wins)."""
        if self._closing:
            return
        try:
            built = self._path_roads.build(raw, cfg, topic=self.resolve_topic_name(iface.PATH_INPUT.name),
                                           odom_frame=odom_frame)
        except Exception as exc:  # noqa: BLE001
            if not self._closing:
                self._path_status(self._now_ns(), "", False, ERROR, f"rejected path: unexpected error {exc!r}")
            return
        stamp = built.stamp_ns or self._now_ns()
        if built.road is None:
            self._path_status(stamp, built.frame_id, False, ERROR, f"rejected path: {built.error}")
            return
        for text in built.warnings:
            self._log(WARN, "path-warning", f"path: {text}")
        with self._lock:
            session = self._session
            if seq != self._path_seq or self._closing:
                return   # a newer path came in meanwhile
            if session is None:
                kept = True
            else:
                kept = False
                session.set_road(built.road, frame_id=built.frame_id, poses=built.poses)
        if kept:
            self._path_status(stamp, built.frame_id, True, OK, "path kept: it is used once the node is configured")
            return
        self.get_logger().info(f"new path: {built.poses} poses, {built.road.length_m:.1f} m, frame "
                               f"'{built.frame_id}'{' (built in the path worker)' if built.in_worker else ''}")
        self._path_status(stamp, built.frame_id, True, OK, "")

    def _path_status(self, stamp: int, frame: str, accepted: bool, level: int, message: str) -> None:
        with self._lock:
            session = self._session
            self._window.note(level, message, kind="path")
            mode = self._input_mode(session)
            poses = session.road_poses if session is not None else 0
            msi = session.estimator.msi_pct if session is not None else 0.0
        if message:
            self._log(level, "path", message)
        self._pub_status.publish(convert.simple_status_msg(stamp=stamp, kind="path", accepted=accepted, level=level,
                                                           mode=mode, message=message, frame_id=frame,
                                                           path_poses=poses, msi_pct=msi))

    def _on_speed_limit(self, msg: SpeedLimit) -> None:
        """nav2's semantics: a percentage of v_max or m/s; 0 means no limit; applied from the next tick."""
        stamp = convert.stamp_ns(msg.header.stamp) or self._now_ns()
        with self._lock:
            session = self._session
            cfg = self._config
            value = float(msg.speed_limit)
            limit = _speed_limit_mps(value, bool(msg.percentage), cfg.v_max_mps)
            if limit is not None and not (limit > 0.0 and math.isfinite(limit)):
                unit = "%" if msg.percentage else "m/s"
                level, accepted, text = ERROR, False, (f"rejected speed limit {value!r} {unit}: must be 0 (none) or "
                                                       f"> 0 {'and <= 100 %' if msg.percentage else 'm/s'}"
                                                       + (f" (it is {limit!r} m/s)" if math.isfinite(limit) else ""))
            else:
                self._speed_limit = None if limit is None else (value, bool(msg.percentage))
                self._apply_speed_limit()
                level, accepted = OK, True
                text = "external speed limit cleared" if limit is None else f"external speed limit {limit:.2f} m/s"
                if session is None:
                    text += " (applied once configured)"
            self._window.note(level, text, kind="speed_limit")
            mode = self._input_mode(session)
            frame = session.road_frame if session is not None else ""
            poses = session.road_poses if session is not None else 0
        self._log(level if level != OK else WARN, "speed-limit", text, throttle=False)
        self._pub_status.publish(convert.simple_status_msg(stamp=stamp, kind="speed_limit", accepted=accepted,
                                                           level=level, mode=mode, message=text, frame_id=frame,
                                                           path_poses=poses, msi_pct=0.0))

    def _apply_speed_limit(self) -> None:
        """Give the session the last SpeedLimit taken, in m/s of the v_max in use (with the lock held)."""
        if self._session is None:
            return
        request = self._speed_limit
        self._session.set_speed_limit(None if request is None else
                                      _speed_limit_mps(*request, self._config.v_max_mps))

    def _input_mode(self, session: PlannerSession | None) -> str:
        """The mode an input's status reports: the session's, 'inactive' while deactivated."""
        if session is None:
            return "waiting"
        return session.mode if self._active else "inactive"

    def _on_road_limits(self, msg: RoadSpeedLimits) -> None:
        """Speed limits along the path in use (an empty message clears them)."""
        stamp = convert.stamp_ns(msg.header.stamp) or self._now_ns()
        with self._lock:
            session = self._session
            if session is None or session.road is None:
                level, accepted, text = WARN, False, "road speed limits before any path: ignored"
            else:
                try:
                    base = session.base_road
                    road = base if len(msg.s_start_m) == 0 else base.with_speed_limits(
                        msg.s_start_m, msg.s_end_m, msg.speed_limit_mps)
                    session.set_road_limits(road)
                    level, accepted, text = OK, True, f"{len(msg.s_start_m)} road speed limit interval(s)"
                except RoadError as exc:
                    level, accepted, text = ERROR, False, f"rejected road speed limits: {exc}"
            self._window.note(level, text, kind="road_speed_limits")
            frame = session.road_frame if session is not None else ""
            mode = self._input_mode(session)
        self._log(level if level != OK else WARN, "road-limits", text, throttle=False)
        self._pub_status.publish(convert.simple_status_msg(stamp=stamp, kind="road_speed_limits", accepted=accepted,
                                                           level=level, mode=mode, message=text, frame_id=frame,
                                                           path_poses=0, msi_pct=0.0))

    def _on_reset_msi(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Start a new trip with new passengers."""
        with self._lock:
            if self._session is None:
                response.success, response.message = False, "not configured"
                return response
            before = self._session.estimator.msi_pct
            self._session.reset_trip()
            self._save_state(force=True)
        response.success, response.message = True, f"new trip: MSI {before:.3f} % -> 0 %"
        self.get_logger().info(response.message)
        return response

    # ---------------------------------------------------------------------------------- outputs
    def _publish_result(self, session: PlannerSession, result: TickResult) -> None:
        """
        Publish a result: the command first, then the simple topics, the status, and the plan last.

        The plan's topics come after the status, so that a replay can move
        its vehicle on while the node builds them (docs/replay.md).
        """
        frame = session.road_frame
        cfg = self._config
        command = result.command if self._active else None
        if command is not None:
            self._pub_command.publish(convert.command_msg(command, frame))
            self._pub_speed.publish(Float64(data=command.v_mps))
            self._pub_accel.publish(Float64(data=command.a_mps2))
            self._pub_msi.publish(Float64(data=result.msi_pct))
        status = convert.status_msg(result, frame_id=frame, path_poses=session.road_poses)
        if not self._active:
            status.ticked = False
            status.mode = "inactive"
        self._pub_status.publish(status)
        if command is not None and result.plan is not None:
            self._pub_profile.publish(convert.profile_msg(result, frame_id=frame, cost=cfg.cost))
            # the Path and the markers are for viewers: built as CDR bytes, and only while someone listens
            if self._pub_path.get_subscription_count() or self._pub_markers.get_subscription_count():
                path, markers = convert.plan_path_and_markers(result, session.road, frame_id=frame,
                                                              v_max_mps=cfg.v_max_mps)
                self._pub_path.publish(path)
                self._pub_markers.publish(markers)
        self._window.add(result, ticked=command is not None)
        self._last_result = result
        for level, text in result.events:
            self._log(level if level != OK else WARN, f"event:{text[:24]}", text)
        if result.level >= WARN and result.message and not result.events:
            self._log(result.level, f"{result.input}:{result.mode}", result.message)

    def _on_diagnostics(self) -> None:
        """Publish the aggregated status: the worst level of the period and its counts."""
        if self._closing:
            return
        with self._lock:
            session = self._session
            level, message, counts = self._window.take()
            last = self._last_result
            state = "active" if self._active else ("inactive" if session is not None else "unconfigured")
            values = dict(lifecycle=state, mode=session.mode if session is not None else "waiting", **counts,
                          msi_pct=session.estimator.msi_pct if session is not None else 0.0,
                          s_m=last.s_m if last is not None else math.nan,
                          remaining_m=last.remaining_m if last is not None else math.nan,
                          speed_limit_mps=last.speed_limit_mps if last is not None else math.nan,
                          path_poses=session.road_poses if session is not None else 0,
                          path_frame=session.road_frame if session is not None else "",
                          cost=self._config.cost, c_ms=self._config.c_ms)
            budget = session.budget_status if session is not None else None
            if budget is not None:
                values.update({f"budget_{k}": v for k, v in budget.items()})
        if not message:
            message = {"unconfigured": "not configured", "inactive": "inactive: no commands"}.get(state, "") or \
                ("waiting for a path and odometry" if values["mode"] == "waiting" else values["mode"])
            if values["mode"] == "waiting":
                level = max(level, WARN)
        self._pub_diag.publish(convert.diagnostic_array(stamp=self.get_clock().now().to_msg(), level=level,
                                                        message=message, hardware_id=self.get_fully_qualified_name(),
                                                        values=values))

    def _save_state(self, *, force: bool = False) -> None:
        cfg = self._config
        session = self._session
        if not cfg.state_file or session is None:
            return
        now = self._now_ns()
        if not force and now - self._last_saved_ns < STATE_SAVE_PERIOD_S * 1e9:
            return
        self._last_saved_ns = now
        try:
            save_passenger_state(cfg.state_file, session.passenger_state())
        except MsSpeedPlannerError as exc:
            self._log(WARN, "state-file", f"state_file: {exc}")

    def _log(self, level: int, key: str, text: str, *, throttle: bool = True) -> None:
        """Log a transition or a problem once per LOG_THROTTLE_S per kind (wall clock: logs are for people)."""
        import time

        now = time.monotonic()
        if throttle and now - self._logged.get(key, -math.inf) < LOG_THROTTLE_S:
            return
        self._logged[key] = now
        logger = self.get_logger()
        try:   # one call site per severity: rclpy refuses a site whose severity changes
            if level >= ERROR:
                logger.error(text)
            elif level == WARN:
                logger.warn(text)
            else:
                logger.info(text)
        except Exception:  # noqa: BLE001 - logging must never take the node down
            pass

    # ---------------------------------------------------------------------------------- shutdown
    def _shutting_down(self) -> bool:
        """True once SIGINT/SIGTERM has begun the shutdown (publishing may then fail; that is no error)."""
        return self._closing or not self.context.ok()

    def close(self) -> None:
        """Stop taking inputs and wait (bounded) for a running tick; keep the passengers' state."""
        if self._closing:
            return
        self._closing = True
        self._watchdog.cancel()
        self._diag_timer.cancel()
        self._path_thread.shutdown(wait=False, cancel_futures=True)
        self._path_roads.close()
        if self._lock.acquire(timeout=SHUTDOWN_WAIT_S + max(self._config.solve_timeout_s, 0.0)):
            try:
                self._save_state(force=True)
                if self._session is not None:
                    self._session.budget.cancel()  # a comfort-budget pre-plan still running
            finally:
                self._lock.release()


class _Window:
    """What happened since the last diagnostics message (internal)."""

    def __init__(self) -> None:
        self.take()

    def note(self, level: int, message: str, *, kind: str) -> None:
        self.inputs += 1
        if level >= self.level and message:
            self.level, self.message = level, message

    def add(self, result: TickResult, *, ticked: bool) -> None:
        self.inputs += 1
        if result.input == "odometry":
            self.odometry_taken += int(result.accepted)
            self.odometry_rejected += int(not result.accepted)
        self.commands += int(ticked)
        if result.plan is not None:
            self.solver_failures += int(not result.solver_success)
            self.solve_ms_max = max(self.solve_ms_max, result.solve_time_ms)
        self.faults += int(result.mode in ("fault", "stale", "error"))
        if result.level >= self.level and result.message:
            self.level, self.message = result.level, result.message

    def take(self) -> tuple[int, str, dict]:
        out = (getattr(self, "level", OK), getattr(self, "message", ""),
               {k: getattr(self, k, 0) for k in ("inputs", "odometry_taken", "odometry_rejected", "commands",
                                                  "solver_failures", "solve_ms_max", "faults")})
        self.level, self.message = OK, ""
        self.inputs = self.odometry_taken = self.odometry_rejected = self.commands = 0
        self.solver_failures = self.faults = 0
        self.solve_ms_max = 0.0
        return out


def _ignore_termination_signals() -> None:
    """Ignore SIGINT/SIGTERM from here on: clean-up and interpreter exit must not be cut short.

    ``ros2 launch`` sends SIGINT twice on Ctrl-C; after rclpy's handlers are gone, and while
    Python finalises (it restores SIG_DFL for the signals it handled), a second one would kill
    the process with -2 instead of exit code 0.  SIG_IGN is left alone by the finalisation.
    """
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            signal.signal(sig, signal.SIG_IGN)
        except (ValueError, OSError):  # not the main thread (tests calling main in a thread)
            pass


def _watch_parent(pid: int) -> None:
    """Exit when process ``pid`` is gone (the replay harness that started this node was killed)."""
    import time

    while True:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            os.kill(os.getpid(), signal.SIGTERM)
            return
        except PermissionError:
            pass
        time.sleep(0.5)


def main(args: list[str] | None = None) -> int:
    """
    Run the node until SIGINT or SIGTERM (exit code 0); a bad configuration exits with 1.

    Parameters
    ----------
    args : list of str, optional
        Command line (default ``sys.argv``), ``--ros-args`` included.
    """
    single_threaded_blas()
    try:
        return _run(args)
    except KeyboardInterrupt:  # a second SIGINT before the clean-up could ignore it
        return 0


def _run(args: list[str] | None) -> int:
    """Initialise rclpy, spin the node on a SingleThreadedExecutor and clean up; return the exit code."""
    parent = os.environ.get("MS_SPEED_PLANNER_PARENT_PID")
    if parent and parent.isdigit():
        threading.Thread(target=_watch_parent, args=(int(parent),), name="parent-watch", daemon=True).start()
    try:
        rclpy.init(args=args)
    except Exception as exc:  # noqa: BLE001 - rcl's RCLError: a bad --ros-args (a missing --params-file...)
        print(f"[{NODE_NAME}] cannot start: {exc}", file=sys.stderr)
        return 1
    node = None
    executor = None
    code = 0
    try:
        node = SpeedPlannerNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (MsSpeedPlannerError, ParameterException) as exc:
        print(f"[{NODE_NAME}] cannot start: {exc}", file=sys.stderr)
        code = 1
    except Exception:  # noqa: BLE001 - a signal during start-up invalidates the context mid-construction
        if rclpy.ok():
            raise
    finally:
        while True:  # the second SIGINT of ros2 launch may land here, before the signals are ignored
            try:
                _ignore_termination_signals()
                break
            except KeyboardInterrupt:
                continue
        try:
            if node is not None:
                node.close()
            if executor is not None:
                executor.shutdown(timeout_sec=1.0)
            if node is not None:
                node.destroy_node()
        finally:
            rclpy.try_shutdown()
            _ignore_termination_signals()
    return code


if __name__ == "__main__":
    sys.exit(main())
