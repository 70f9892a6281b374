"""
The harness's side of the DDS graph: it plays the inputs, waits for the node's answers and records them.

One participant: publishers of ``/clock`` and the inputs, and reliable
subscriptions to every output, which are written to the output bag as they
arrive.

Lock-step: the link publishes one input and waits for the node's
PlannerStatus carrying its stamp; when that status says a command was
published, it also waits for the command (the node publishes it first).
The tick's plan outputs, which the node publishes after the status, are
owed until the next answer, which waits for them too (and :meth:`Link.settle`
at the end), so the harness moves its vehicle on while the node builds them.
There are no sleeps: how long the node takes changes how long the replay
takes, never what it records.  Every output is written at the
stamp of the input it answers (its header stamp, or the tick's for
std_msgs/Float64), so a bag replayed twice is the same bag.
"""

from __future__ import annotations

import threading
import time
from typing import Any, Callable

from ms_speed_planner import interface as iface
from ms_speed_planner.errors import ReplayError
from ms_speed_planner.io.bag import BagWriter
from ms_speed_planner.io.messages import clock_cdr, header_stamp_ns
from ms_speed_planner.io.messages import stamp_ns as time_ns  # answer() has a parameter stamp_ns
from ms_speed_planner.ros.replay.process import NodeProcess

STOP_REQUESTED = threading.Event()
"""Set by Ctrl-C (SIGINT); every wait checks it and raises KeyboardInterrupt from a safe place."""
PER_TICK = tuple(t.resolved for t in iface.PER_TICK_OUTPUTS)
PER_PLAN = tuple(t.resolved for t in iface.PER_PLAN_OUTPUTS)


class Link:
    """
    Publishers, recorded subscriptions and the lock-step waits of one replay.

    Parameters
    ----------
    writer : BagWriter
        The output bag; the link declares the node's outputs in it (with their offered QoS).
    node : NodeProcess
        The node (checked while waiting, so that its death is reported at once).
    input_topics : dict
        kind -> topic name of the inputs the harness publishes (path, odometry, speed limits).
    answer_timeout_s : float
        Longest wall time to wait for one answer before the replay fails.
    """

    def __init__(self, *, writer: BagWriter, node: NodeProcess, input_topics: dict, answer_timeout_s: float) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions

        self._rclpy = rclpy
        self.writer = writer
        self.node_process = node
        self.input_topics = dict(input_topics)
        self.answer_timeout_s = answer_timeout_s
        self.ctx = Context()
        rclpy.init(args=[], context=self.ctx, signal_handler_options=SignalHandlerOptions.NO)  # not our argv
        self.node = Node("ms_speed_planner_replay", context=self.ctx, start_parameter_services=False,
                         enable_rosout=False)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.counts: dict[str, int] = {}
        self.lost: dict[str, int] = {}
        self.statuses: list = []            # decoded PlannerStatus, in arrival order
        self._plans_upto: list[int] = []    # for each of them: how many statuses up to it reported a plan
        self.commands: dict[int, Any] = {}  # stamp -> decoded SpeedCommand
        self.diagnostics: list = []         # decoded DiagnosticArray
        self.tick_stamps: list[int] = []    # stamps of the commands, in order (Float64 outputs follow them)
        self._tick_index: dict[int, int] = {}  # command stamp -> its place in tick_stamps
        self._pending_floats: dict[str, list[tuple[int, bytes]]] = {}
        self._owed: tuple[int, int, int] | None = None   # (stamp, ticks, plans) the outputs must reach
        self._subs: dict[str, Any] = {}
        self._publishers: dict[str, Any] = {}
        self.clock_ns = 0

    # ------------------------------------------------------------------------------ set-up
    def connect(self, timeout_s: float) -> None:
        """Create the publishers and the recorded subscriptions; wait until the node is matched both ways."""
        from nav_msgs.msg import Odometry, Path
        from rclpy.event_handler import PublisherEventCallbacks
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        from ms_speed_msgs_py.msg import RoadSpeedLimits, SpeedLimit

        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                              durability=DurabilityPolicy.VOLATILE)
        # No QoS event handlers on the harness's own endpoints: each is a waitable that every spin puts
        # in the wait set, and the harness spins several times a tick (docs/performance.md).
        quiet = PublisherEventCallbacks(use_default_callbacks=False)
        self.pub_clock = self.node.create_publisher(Clock, "/clock", QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST), event_callbacks=quiet)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        types = {"path": Path, "odometry": Odometry, "speed_limit": SpeedLimit, "road_speed_limits": RoadSpeedLimits}
        for kind, topic in self.input_topics.items():
            self._publishers[kind] = self.node.create_publisher(types[kind], topic,
                                                                latched if kind == "path" else reliable,
                                                                event_callbacks=quiet)
        deadline = time.monotonic() + timeout_s
        for topic in [t.resolved for t in iface.OUTPUTS]:
            self._subscribe(topic)
        while True:
            if STOP_REQUESTED.is_set():
                raise KeyboardInterrupt
            self.node_process.check()
            pubs_ok = all(p.get_subscription_count() >= 1 for k, p in self._publishers.items())
            subs_ok = all(s.get_publisher_count() >= 1 for s in self._subs.values())
            if pubs_ok and subs_ok and self.pub_clock.get_subscription_count() >= 1:
                break
            if time.monotonic() > deadline:
                missing = [t for t, s in self._subs.items() if s.get_publisher_count() < 1]
                raise ReplayError(f"the node did not come up within {timeout_s:g} s (outputs not seen: "
                                  f"{', '.join(missing) or 'none'}):\n{self.node_process.log_tail()}")
            self.executor.spin_once(timeout_sec=0.05)
        for topic in self._subs:
            self.writer.add_topic(topic, self._types[topic], qos=self._offered_qos(topic))

    def _subscribe(self, topic: str) -> None:
        import importlib

        from rclpy.event_handler import SubscriptionEventCallbacks
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        msgtype = next(t.msgtype for t in iface.OUTPUTS if t.resolved == topic)
        pkg, _, name = msgtype.split("/")
        cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
        if not hasattr(self, "_types"):
            self._types, self._classes = {}, {}
        self._types[topic], self._classes[topic] = msgtype, cls
        self.counts[topic], self.lost[topic] = 0, 0
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)

        def lost(info, topic=topic):
            self.lost[topic] += int(getattr(info, "total_count_change", 1) or 1)

        self._subs[topic] = self.node.create_subscription(
            cls, topic, lambda data, topic=topic: self._on_output(topic, data), qos, raw=True,
            event_callbacks=SubscriptionEventCallbacks(message_lost=lost, use_default_callbacks=False))

    def _offered_qos(self, topic: str) -> list:
        """The QoS the node offers on ``topic``, as rosbags Qos (recorded in the bag's metadata)."""
        from ms_speed_planner.ros.replay.recorded_qos import offered_qos

        return offered_qos(self.node, topic)

    # ------------------------------------------------------------------------------ outputs
    def _on_output(self, topic: str, data: bytes) -> None:
        from rclpy.serialization import deserialize_message

        self.counts[topic] += 1
        cls = self._classes[topic]
        if topic in (iface.TARGET_SPEED.resolved, iface.TARGET_ACCELERATION.resolved, iface.MSI.resolved):
            k = self.counts[topic] - 1        # the k-th of these answers the k-th command
            if k < len(self.tick_stamps):
                self.writer.write(topic, self.tick_stamps[k], data)
            else:
                self._pending_floats.setdefault(topic, []).append((k, data))
            return
        if topic in PER_PLAN:   # recorded at their header stamp; decoding a Path costs about 0.5 ms
            stamp = header_stamp_ns(data, in_first_element=topic == iface.PLANNED_SPEED_MARKERS.resolved)
            self.writer.write(topic, stamp or self.clock_ns, data)
            return
        msg = deserialize_message(data, cls)
        if topic == iface.STATUS.resolved:
            plans = self._plans_upto[-1] if self._plans_upto else 0
            self._plans_upto.append(plans + int(bool(msg.ticked and msg.solver_status)))
            self.statuses.append(msg)
        elif topic == iface.COMMAND.resolved:
            stamp = time_ns(msg.header.stamp)
            self.commands[stamp] = msg
            self._tick_index.setdefault(stamp, len(self.tick_stamps))
            self.tick_stamps.append(stamp)
            self._flush_floats()
        elif topic == iface.DIAGNOSTICS_OUTPUT.resolved:
            self.diagnostics.append(msg)
        header = msg.header if hasattr(msg, "header") else None
        stamp = time_ns(header.stamp) if header is not None else self.clock_ns
        self.writer.write(topic, stamp or self.clock_ns, data)

    def _flush_floats(self) -> None:
        for topic, items in self._pending_floats.items():
            keep = []
            for k, data in items:
                if k < len(self.tick_stamps):
                    self.writer.write(topic, self.tick_stamps[k], data)
                else:
                    keep.append((k, data))
            self._pending_floats[topic] = keep

    # ------------------------------------------------------------------------------ inputs
    def publish_clock(self, t_ns: int) -> None:
        """Move the node's clock (use_sim_time) to ``t_ns``."""
        self.pub_clock.publish(clock_cdr(t_ns))
        self.clock_ns = t_ns

    def publish(self, kind: str, data: bytes) -> None:
        """Publish the CDR bytes of an input."""
        self._publishers[kind].publish(data)

    def wait(self, predicate: Callable[[], Any], what: str) -> Any:
        """Spin until ``predicate()`` is truthy; raise ReplayError naming ``what`` after the timeout."""
        deadline = time.monotonic() + self.answer_timeout_s
        checked = time.monotonic()
        while True:
            if STOP_REQUESTED.is_set():
                raise KeyboardInterrupt
            value = predicate()
            if value:
                return value
            now = time.monotonic()
            if now - checked > 0.2:
                self.node_process.check()
                checked = now
            if now > deadline:
                self.node_process.check()
                raise ReplayError(f"the node did not answer {what} within {self.answer_timeout_s:g} s:\n"
                                  f"{self.node_process.log_tail()}")
            self.executor.spin_once(timeout_sec=0.01)

    def answer(self, kind: str, stamp_ns: int, seen: int) -> Any:
        """
        Wait for the status of an input (``kind`` and stamp, after the ``seen`` first statuses).

        Returns the PlannerStatus; when it says a command went out, the
        command has arrived too, and the tick's other outputs are owed.  The
        outputs owed by the tick before have arrived.
        """
        def status():
            for i in range(seen, len(self.statuses)):
                msg = self.statuses[i]
                if msg.input == kind and time_ns(msg.header.stamp) == stamp_ns:
                    return i + 1, msg
            return None

        upto, msg = self.wait(status, f"the {kind} at {stamp_ns} ns (no PlannerStatus with its stamp)")
        self.take_owed()
        if msg.ticked:
            self.wait(lambda: stamp_ns in self.commands, f"the command of the odometry at {stamp_ns} ns")
            # kept as the statuses arrive: no scan of all of them a tick
            self._owed = (stamp_ns, self._tick_index[stamp_ns] + 1, self._plans_upto[upto - 1])
        return msg

    def answer_any(self, kind: str, seen: int) -> Any:
        """Wait for the next status of an unstamped input of ``kind`` (the node dates it on receipt)."""
        msg = self.wait(lambda: next((m for m in self.statuses[seen:] if m.input == kind), None),
                        f"the unstamped {kind} (no PlannerStatus for it)")
        self.take_owed()
        return msg

    def take_owed(self) -> None:
        """Wait for the outputs owed by the last tick answered (each per-tick output, and its plan's)."""
        if self._owed is None:
            return
        stamp_ns, ticks, plans = self._owed
        self.wait(lambda: all(self.counts[t] >= ticks for t in PER_TICK)
                  and all(self.counts[t] >= plans for t in PER_PLAN), f"the outputs of the tick at {stamp_ns} ns")
        self._owed = None

    # ------------------------------------------------------------------------------ end
    def settle(self, seconds: float = 0.3) -> None:
        """Wait for the outputs owed, and spin a little so that the last asynchronous ones (diagnostics) arrive."""
        self.take_owed()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)
        self._flush_floats()

    def close(self) -> None:
        """Shut the participant down (idempotent, never raises)."""
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
            self.ctx.try_shutdown()
        except Exception:  # noqa: BLE001 - best effort at shutdown
            pass
