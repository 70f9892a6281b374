"""
Messages to and from the planner's domain types, and the parameter descriptors.

rclpy message objects, and CDR bytes for the plan's Path and markers; nothing here knows about a node.
"""

from __future__ import annotations

import array
import dataclasses
import math
import sys
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry as OdometryMsg
from nav_msgs.msg import Path
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

from ms_speed_msgs_py.msg import PlannedProfile, PlannerStatus, SpeedCommand
from ms_speed_planner.core.session import Command, Odometry, TickResult
from ms_speed_planner.core.simulation import quaternion_from_yaw, yaw_from_quaternion
from ms_speed_planner.interface import DIAGNOSTIC_NAME
from ms_speed_planner.io import messages
from ms_speed_planner.io.messages import NS, stamp_ns


def time_msg(ns: int) -> Time:
    """Return integer nanoseconds as a builtin_interfaces/Time."""
    return Time(sec=int(ns // NS), nanosec=int(ns % NS))


def odometry_from_msg(msg: OdometryMsg) -> Odometry:
    """Return the planner's view of a nav_msgs/Odometry (the heading from its orientation, NaN if it has none)."""
    p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    yaw = yaw_from_quaternion(q.x, q.y, q.z, q.w) if all(map(math.isfinite, (q.x, q.y, q.z, q.w))) else math.nan
    return Odometry(stamp_ns=stamp_ns(msg.header.stamp), x_m=float(p.x), y_m=float(p.y), v_mps=float(tw.linear.x),
                    yaw_rad=yaw, yaw_rate_radps=float(tw.angular.z), frame_id=msg.header.frame_id)


def odometry_to_msg(odom: Odometry, *, child_frame_id: str = "base_link") -> OdometryMsg:
    """Return a planar nav_msgs/Odometry of ``odom`` (covariances zero: unknown)."""
    msg = OdometryMsg()
    msg.header.stamp = time_msg(odom.stamp_ns)
    msg.header.frame_id = odom.frame_id
    msg.child_frame_id = child_frame_id
    msg.pose.pose.position.x, msg.pose.pose.position.y = float(odom.x_m), float(odom.y_m)
    q = msg.pose.pose.orientation
    q.x, q.y, q.z, q.w = quaternion_from_yaw(odom.yaw_rad if math.isfinite(odom.yaw_rad) else 0.0)
    msg.twist.twist.linear.x = float(odom.v_mps)
    msg.twist.twist.angular.z = float(odom.yaw_rate_radps)
    return msg


def path_points(msg: Path) -> np.ndarray:
    """Return the (n, 2) positions of a nav_msgs/Path's poses."""
    return np.array([(p.pose.position.x, p.pose.position.y) for p in msg.poses], dtype=float).reshape(-1, 2)


def command_msg(command: Command, frame_id: str) -> SpeedCommand:
    """Return the SpeedCommand of a command (stamped with its odometry's stamp)."""
    msg = SpeedCommand(target_speed_mps=command.v_mps, target_acceleration_mps2=command.a_mps2,
                       horizon_s=command.horizon_s, msi_pct=command.msi_pct, mode=command.mode)
    msg.header.stamp = time_msg(command.stamp_ns)
    msg.header.frame_id = frame_id
    return msg


def command_from_msg(msg: SpeedCommand) -> Command:
    """Return the domain command of a SpeedCommand (the closed loop of a replay takes it back)."""
    return Command(stamp_ns=stamp_ns(msg.header.stamp), v_mps=msg.target_speed_mps,
                   a_mps2=msg.target_acceleration_mps2, horizon_s=msg.horizon_s, mode=msg.mode, msi_pct=msg.msi_pct)


def status_msg(result: TickResult, *, frame_id: str, path_poses: int, kind: str | None = None) -> PlannerStatus:
    """Return the PlannerStatus of one input's result."""
    msg = PlannerStatus(level=int(result.level), input=kind or result.input, accepted=bool(result.accepted),
                        ticked=result.command is not None, mode=result.mode, message=result.message,
                        solver_status=result.solver_status, solver_success=bool(result.solver_success),
                        fallback=result.fallback, solve_time_ms=float(result.solve_time_ms),
                        iterations=int(result.iterations), s_m=float(result.s_m),
                        lateral_offset_m=float(result.lateral_offset_m), remaining_m=float(result.remaining_m),
                        speed_limit_mps=float(result.speed_limit_mps),
                        target_speed_mps=result.command.v_mps if result.command is not None else math.nan,
                        msi_pct=float(result.msi_pct), path_poses=int(path_poses),
                        predicted_arrival_msi_pct=float(result.predicted_arrival_msi_pct),
                        tick_due_ns=int(result.tick_due_ns))
    msg.header.stamp = time_msg(result.stamp_ns)
    msg.header.frame_id = frame_id
    return msg


def simple_status_msg(*, stamp: int, kind: str, accepted: bool, level: int, mode: str, message: str,
                      frame_id: str, path_poses: int, msi_pct: float) -> PlannerStatus:
    """Return a PlannerStatus for an input that did not go through a tick (a Path, a speed limit)."""
    msg = PlannerStatus(level=int(level), input=kind, accepted=accepted, ticked=False, mode=mode, message=message,
                        solve_time_ms=math.nan, s_m=math.nan, lateral_offset_m=math.nan, remaining_m=math.nan,
                        speed_limit_mps=math.nan, target_speed_mps=math.nan, msi_pct=float(msi_pct),
                        path_poses=int(path_poses), predicted_arrival_msi_pct=math.nan)
    msg.header.stamp = time_msg(stamp)
    msg.header.frame_id = frame_id
    return msg


def profile_msg(result: TickResult, *, frame_id: str, cost: str) -> PlannedProfile:
    """Return the PlannedProfile of a tick's plan (arc length along the path in use)."""
    sol = result.plan
    msg = PlannedProfile(s_m=_float64s(result.plan_s0_m + sol.s_m), t_s=_float64s(sol.t_s), v_mps=_float64s(sol.v_mps),
                         a_t_mps2=_float64s(sol.a_t_mps2), a_n_mps2=_float64s(sol.a_n_mps2),
                         j_mps3=_float64s(sol.j_mps3), h=_float64s(sol.h), msi_pct=_float64s(sol.msi_pct), cost=cost,
                         success=bool(sol.success), fallback=sol.fallback, solve_time_s=float(sol.solve_time_s))
    msg.header.stamp = time_msg(result.stamp_ns)
    msg.header.frame_id = frame_id
    return msg


def _float64s(values: Any) -> array.array:
    """A float64[] field's value as an array.array: the message takes it without checking each element."""
    return array.array("d", np.ascontiguousarray(values, dtype=float).tobytes())


def plan_path_and_markers(result: TickResult, road: Any, *, frame_id: str, v_max_mps: float
                          ) -> tuple[bytes, bytes]:
    """
    Return the CDR bytes of the plan as a nav_msgs/Path and as a line strip coloured by speed.

    The colour runs from blue (slow) to red (v_max).  Bytes, for
    ``Publisher.publish``: for a 41-node plan, building the two messages as
    objects took 0.66 ms and rclpy's serialisation of them 0.3 ms more,
    against 0.13 ms for this, road lookups included (docs/performance.md).
    """
    sol = result.plan
    s_on_road = np.clip(result.plan_s0_m + sol.s_m, 0.0, road.length_m)
    x, y = (np.atleast_1d(c) for c in road.position(s_on_road))
    heading = np.atleast_1d(road.heading(s_on_road))
    f = np.clip(np.asarray(sol.v_mps, dtype=float) / v_max_mps, 0.0, 1.0)
    rgba = np.column_stack([f, np.full_like(f, 0.2), 1.0 - f, np.ones_like(f)])
    path = messages.path_cdr(stamp_ns=result.stamp_ns, frame_id=frame_id, x_m=x, y_m=y, yaw_rad=heading)
    markers = messages.line_strip_markers_cdr(stamp_ns=result.stamp_ns, frame_id=frame_id, ns="planned_speed",
                                              marker_id=0, width_m=0.6, x_m=x, y_m=y, rgba=rgba)
    return path, markers


def diagnostic_array(*, stamp: Time, level: int, message: str, hardware_id: str, values: dict) -> DiagnosticArray:
    """Return one DiagnosticStatus named DIAGNOSTIC_NAME in diagnostic_updater's shape (values as strings)."""
    status = DiagnosticStatus(level=bytes([int(level)]), name=DIAGNOSTIC_NAME, message=message,
                              hardware_id=hardware_id)
    status.values = [KeyValue(key=k, value=_text(v)) for k, v in values.items()]
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = stamp
    return msg


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return repr(value)
    return str(value)


def descriptor(field: dataclasses.Field, default: Any) -> ParameterDescriptor:
    """Return the ParameterDescriptor of one PlannerConfig field (range, choices, read-only)."""
    meta = field.metadata
    desc = ParameterDescriptor(name=field.name, description=meta["description"], read_only=bool(meta["read_only"]))
    lo, hi = meta["lo"], meta["hi"]
    if isinstance(default, bool):
        desc.type = ParameterType.PARAMETER_BOOL
    elif isinstance(default, float):
        desc.type = ParameterType.PARAMETER_DOUBLE
        if lo is not None or hi is not None:
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(lo) if lo is not None else -sys.float_info.max,
                to_value=float(hi) if hi is not None else sys.float_info.max, step=0.0)]
    elif isinstance(default, int):
        desc.type = ParameterType.PARAMETER_INTEGER
        if lo is not None or hi is not None:
            desc.integer_range = [IntegerRange(from_value=int(lo) if lo is not None else -2**63,
                                               to_value=int(hi) if hi is not None else 2**63 - 1, step=1)]
    else:
        desc.type = ParameterType.PARAMETER_STRING
        if meta["choices"]:
            desc.additional_constraints = "one of: " + ", ".join(map(str, meta["choices"]))
    return desc
