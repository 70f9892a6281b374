"""
The lock-step loop of a replay: the bag's inputs (or a vehicle on the node's commands) through the node.

Simulated time: the harness is the only source of ``/clock``; it moves the
clock to each input's bag time, publishes the input, and waits for the
node's answer (:meth:`~ms_speed_planner.ros.replay.link.Link.answer`).
An odometry message stamped before the node's next tick (the
``tick_due_ns`` of its last status) cannot give a command, so it is sent
ahead: the harness goes on without waiting and takes its status, in order,
with the next answer it waits for.
Closed loop: after the first recorded pose a
:class:`~ms_speed_planner.core.simulation.ClosedLoop` vehicle follows the
node's commands and its odometry is what the node sees; the loop is the very
one :func:`~ms_speed_planner.core.simulation.simulate_closed_loop` runs
against a session in-process.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Callable

import numpy as np

from ms_speed_planner import interface as iface
from ms_speed_planner.config import PlannerConfig
from ms_speed_planner.core.simulation import ClosedLoop
from ms_speed_planner.errors import MsSpeedPlannerError, ReplayError
from ms_speed_planner.io.bag import BagWriter
from ms_speed_planner.io.messages import NS, stamp_ns
from ms_speed_planner.ros import convert
from ms_speed_planner.ros.path_road import road_from_points
from ms_speed_planner.ros.replay.inputs import Inputs
from ms_speed_planner.ros.replay.link import STOP_REQUESTED, Link


@dataclasses.dataclass(frozen=True)
class _Ahead:
    """An odometry message sent without waiting for its status (internal)."""

    stamp_ns: int
    seen: int               # statuses received before it was published
    t_ns: int
    topic: str
    step: int | None        # closed loop: its step in the loop


class Harness:
    """
    One replay's loop over its inputs (internal to :func:`ms_speed_planner.ros.replay.replay`).

    Parameters
    ----------
    link : Link
        The connected DDS side.
    writer : BagWriter
        The output bag (inputs are written here as they are played).
    inputs : Inputs
        The bag's inputs.
    config : PlannerConfig
        The node's effective configuration.
    closed_loop : bool
        Drive a vehicle on the node's commands instead of playing the recorded odometry.
    """

    def __init__(self, *, link: Link, writer: BagWriter, inputs: Inputs, config: PlannerConfig, closed_loop: bool,
                 replay_speed: float, tracking_time_constant_s: float, odom_rate_hz: float, end_hold_s: float,
                 max_duration_s: float | None, progress: Callable[[float, float], None] | None) -> None:
        self.link, self.writer, self.inputs, self.config = link, writer, inputs, config
        self.closed_loop = closed_loop
        self.replay_speed = replay_speed
        self.tracking_time_constant_s = tracking_time_constant_s
        self.odom_rate_hz = odom_rate_hz
        self.end_hold_ns = int(end_hold_s * NS)
        self.max_duration_s = max_duration_s
        self.progress = progress
        self.period_ns = int(round(NS / config.rate_hz))
        self.loop: ClosedLoop | None = None
        self.rejected: list[str] = []
        self.odometry_sent = 0
        self.odometry_sent_ahead = 0
        self._ahead: list[_Ahead] = []
        self._tick_due_ns = 0       # from the last status taken: odometry stamped before it makes no tick
        self._t_end_ns = 0
        self.first_command_ns: int | None = None
        self.stopped_at_ns: int | None = None
        self.sim_start_ns = self.sim_end_ns = 0
        self.wall_start = self.wall_end = 0.0

    # ------------------------------------------------------------------------------ start
    def preroll(self, timeout_s: float) -> None:
        """Start the node's clock before the first input, and wait until the node is active on it."""
        first = self.inputs.messages[0].t_ns
        self.sim_start_ns = first - self.period_ns
        diag_ns = int(round(self.config.diagnostics_period_s * NS))
        deadline = time.monotonic() + timeout_s
        # The clock is said again every 0.2 s until the node reports active on it (a first /clock, or the
        # diagnostics it triggers, can be lost while discovery completes). The node's diagnostics timer
        # fires once the clock has moved by a whole period, so the pre-roll starts up to three periods
        # early and moves on by one at each retry; the last retries move by 1 ns and keep the inputs ahead.
        t = max(self.sim_start_ns - 3 * diag_ns, diag_ns)
        watch_from = t
        while not any(_diag_active(d, watch_from) for d in self.link.diagnostics):
            if STOP_REQUESTED.is_set():
                raise KeyboardInterrupt
            if time.monotonic() > deadline:
                raise ReplayError(f"the node did not run on the replay's clock within {timeout_s:g} s (no active "
                                  f"status on /diagnostics):\n{self.link.node_process.log_tail()}")
            self.link.publish_clock(t)
            t = t + diag_ns if t + diag_ns <= self.sim_start_ns else min(t + 1, first - 1)
            end = time.monotonic() + 0.2
            while time.monotonic() < end and not any(_diag_active(d, watch_from)
                                                     for d in self.link.diagnostics):
                if STOP_REQUESTED.is_set():
                    raise KeyboardInterrupt
                self.link.node_process.check()
                self.link.executor.spin_once(timeout_sec=0.02)

    # ------------------------------------------------------------------------------ the loop
    def run(self) -> None:
        """Play every input in bag-time order (open loop) or until the vehicle has stopped (closed loop)."""
        self.wall_start = time.monotonic()
        msgs = self.inputs.messages
        odoms = self.inputs.of("odometry")
        span_s = (odoms[-1].t_ns - odoms[0].t_ns) / NS
        if self.closed_loop:
            limit = self.max_duration_s if self.max_duration_s is not None else max(3.0 * span_s, span_s + 300.0)
            self._t_end_ns = odoms[0].t_ns + int(limit * NS)
        else:
            self._t_end_ns = msgs[-1].t_ns
        i = 0
        next_vehicle = None
        road = None
        last_progress = 0.0
        while True:
            if STOP_REQUESTED.is_set():
                raise KeyboardInterrupt
            t_input = msgs[i].t_ns if i < len(msgs) else None
            pending = [x for x in (t_input, next_vehicle) if x is not None]
            t = min(pending) if pending else None
            if t is None or t > self._t_end_ns:
                self._take_ahead()
                break
            self._pace(t)
            if t_input is not None and t_input <= t and (next_vehicle is None or t_input <= next_vehicle):
                m = msgs[i]
                i += 1
                if m.kind == "path" and self.closed_loop:
                    # the vehicle's road; a Path that is none is the node's to reject (the old road stays)
                    try:
                        road = road_from_points(convert_path_xy(m.msg), self.config,
                                                source=f"Path at {m.t_ns} ns on {m.topic}")
                    except MsSpeedPlannerError:
                        pass
                    else:
                        if self.loop is not None:
                            self.loop.set_road(road)
                if m.kind == "odometry" and self.closed_loop:
                    self.writer.write(iface.RECORDED_PREFIX + m.topic, m.t_ns, m.data)
                    if self.loop is None and road is not None:
                        next_vehicle = self._start_vehicle(road, m)
                    continue
                self._play(m.kind, m.t_ns, m.data, m.stamp_ns, topic=m.topic)
                if self.progress is not None and time.monotonic() - last_progress > 1.0:
                    last_progress = time.monotonic()
                    self.progress(min((t - odoms[0].t_ns) / NS, span_s), span_s)
                continue
            # the simulated vehicle's odometry
            odom = self.loop.odometry()
            msg = convert.odometry_to_msg(odom)
            from rclpy.serialization import serialize_message

            # at rest, its status can end the drive, so it is awaited
            at_rest = self.loop.vehicle.v_mps == 0.0
            status = self._play("odometry", t, serialize_message(msg), odom.stamp_ns,
                                topic=self.inputs.topics["odometry"], step=len(self.loop.steps), at_rest=at_rest)
            if status is None:      # sent ahead: no command can come of it; the mode is filled in later
                self.loop.take(None, "")
            else:
                command = self.link.commands.get(odom.stamp_ns) if status.ticked else None
                self.loop.take(convert.command_from_msg(command) if command is not None else None, status.mode)
                if status.mode == "stopped" and at_rest and self.stopped_at_ns is None:
                    self.stopped_at_ns = t
                    self._t_end_ns = min(self._t_end_ns, t + self.end_hold_ns)
            self.loop.advance()
            next_vehicle = self.loop.stamp_ns
            if (status is not None and self.first_command_ns is None
                    and t - odoms[0].t_ns > 30 * NS + 10 * self.period_ns):
                raise ReplayError(f"the node gave no command within 30 s of simulated time; its status: "
                                  f"{status.mode}: {status.message}")
            if self.progress is not None and time.monotonic() - last_progress > 1.0:
                last_progress = time.monotonic()
                self.progress(min((t - odoms[0].t_ns) / NS, span_s), span_s)
        self.sim_end_ns = self.link.clock_ns
        self.wall_end = time.monotonic()
        if self.closed_loop:   # the rest of the recorded drive, for comparison
            for m in msgs[i:]:
                if m.kind == "odometry":
                    self.writer.write(iface.RECORDED_PREFIX + m.topic, m.t_ns, m.data)

    def _start_vehicle(self, road: Any, m: Any) -> int:
        p = m.msg.pose.pose.position
        s0, _ = road.project(p.x, p.y)
        # the vehicle's odometry is stamped on the replay's clock (bag time), whatever the recording's stamps
        self.loop = ClosedLoop(road, self.config, start_s_m=s0, start_v_mps=abs(m.msg.twist.twist.linear.x),
                               start_stamp_ns=m.t_ns, odom_rate_hz=self.odom_rate_hz,
                               time_constant_s=self.tracking_time_constant_s, frame_id=m.msg.header.frame_id)
        return self.loop.stamp_ns

    def _play(self, kind: str, t_ns: int, data: bytes, stamp_ns: int, *, topic: str, step: int | None = None,
              at_rest: bool = False) -> Any | None:
        """
        Clock to t, publish the input, record it, and wait for the node's status (and outputs) of it.

        Returns the status, or None for an odometry message sent ahead: one
        stamped before the node's next tick, while the node's queue
        (``odom_queue_depth``) has room for it and the one awaited after it,
        and not ``at_rest``.  ``step``: its index in the closed loop's steps.
        """
        # The node takes its topics in no fixed order, so it must have taken every odometry before another
        # input. And the clock moves on with the messages while some are ahead: they stay far younger than
        # odom_timeout_s, past which the node would reject them as too old.
        if kind != "odometry" or (self._ahead and t_ns - self._ahead[0].t_ns
                                  >= self.config.odom_timeout_s * NS / 2):
            self._take_ahead()
        ahead = (kind == "odometry" and 0 < stamp_ns < self._tick_due_ns and not at_rest
                 and len(self._ahead) + 2 <= self.config.odom_queue_depth)
        # the clock moves at most every half tick: the node's stamp checks and its watchdog allow far more
        # than that, and each /clock message costs both sides; an unstamped message takes the clock's time
        # as its stamp, so for it the clock always moves
        if kind != "odometry" or not stamp_ns or t_ns - self.link.clock_ns >= self.period_ns // 2:
            self.link.publish_clock(t_ns)
        seen = len(self.link.statuses)
        self.link.publish(kind, data)
        self.writer.write(topic, t_ns, data)
        if kind == "odometry":
            self.odometry_sent += 1
        if ahead:
            self._ahead.append(_Ahead(stamp_ns, seen, t_ns, topic, step))
            self.odometry_sent_ahead += 1
            return None
        status = self.link.answer(kind, stamp_ns or t_ns, seen) if stamp_ns else \
            self.link.answer_any(kind, seen)
        self._take_ahead()          # their statuses came before this one
        self._taken(status, t_ns, topic)
        return status

    def _take_ahead(self) -> None:
        """Take the statuses of the odometry sent ahead, in order."""
        while self._ahead:
            a = self._ahead.pop(0)
            status = self.link.answer("odometry", a.stamp_ns, a.seen)
            if status.ticked:
                raise ReplayError(f"the node ticked on the odometry stamped {a.stamp_ns} ns, which it had said "
                                  f"comes before its next tick (due from {self._tick_due_ns} ns); the harness "
                                  "had not waited for it")
            self._taken(status, a.t_ns, a.topic)
            if a.step is not None:
                self.loop.steps[a.step] = dataclasses.replace(self.loop.steps[a.step], mode=status.mode)

    def _taken(self, status: Any, t_ns: int, topic: str) -> None:
        self._tick_due_ns = int(status.tick_due_ns)
        if not status.accepted:
            self.rejected.append(f"{topic} at {(t_ns - self.inputs.messages[0].t_ns) / NS:.3f} s: {status.message}")
        if status.ticked and self.first_command_ns is None:
            self.first_command_ns = t_ns

    def _pace(self, t_ns: int) -> None:
        """Spin until simulated time runs at most ``replay_speed`` times the wall clock."""
        if not (self.replay_speed > 0.0 and math.isfinite(self.replay_speed)):
            return
        target = self.wall_start + (t_ns - self.sim_start_ns) / NS / self.replay_speed
        while time.monotonic() < target:
            self.link.executor.spin_once(timeout_sec=min(target - time.monotonic(), 0.05))

    # ------------------------------------------------------------------------------ results
    def figures(self) -> dict:
        """The replay's own figures for summary.json."""
        wall = self.wall_end - self.wall_start
        sim_s = (self.sim_end_ns - self.sim_start_ns) / NS
        out = {"sim_duration_s": sim_s, "wall_time_s": wall,
               "speed_sim_s_per_wall_s": sim_s / wall if wall > 0 else math.nan,
               "replay_speed_cap": self.replay_speed if (self.replay_speed > 0 and
                                                         math.isfinite(self.replay_speed)) else None,
               "odometry_sent": self.odometry_sent, "odometry_sent_ahead": self.odometry_sent_ahead,
               "statuses": len(self.link.statuses),
               "commands": len(self.link.commands), "rejected_inputs": self.rejected,
               "non_finite_odometry_in_bag": self.inputs.non_finite}
        if self.loop is not None:
            v = self.loop.vehicle
            out["driven_maxima"] = {"a_total_mps2": v.max_a_total_mps2, "a_t_mps2": v.max_a_t_mps2,
                                    "j_mps3": v.max_j_mps3, "a_max_mps2": self.config.a_max_mps2,
                                    "j_max_mps3": self.config.j_max_mps3}
            out["end_of_road"] = {"road_length_m": float(v.road.length_m), "final_s_m": v.s_m,
                                  "final_past_end_m": self.loop.past_end_m, "final_speed_mps": v.v_mps}
        return out


def convert_path_xy(msg: Any) -> np.ndarray:
    """The (n, 2) positions of a rosbags nav_msgs/Path."""
    return np.array([(p.pose.position.x, p.pose.position.y) for p in msg.poses], dtype=float).reshape(-1, 2)


def _diag_active(msg: Any, after_ns: int) -> bool:
    stamp = stamp_ns(msg.header.stamp)
    if stamp < after_ns:
        return False
    for st in msg.status:
        if st.name == iface.DIAGNOSTIC_NAME and any(kv.key == "lifecycle" and kv.value == "active"
                                                    for kv in st.values):
            return True
    return False
