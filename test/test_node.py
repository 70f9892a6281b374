"""
The ``speed_planner`` node across processes, on real rclpy and Fast DDS.

Each test reserves its own ROS_DOMAIN_ID (test/rosutil.py), starts the node
through its console-script entry point and talks to it from a plain rclpy
peer in the pytest process: a bundled real road as a Path, odometry, speed
limits, the parameter and lifecycle services exactly as ``ros2 param set``
and ``ros2 lifecycle set`` use them.
"""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

from conftest import ROUTES  # noqa: E402
from rosutil import NodeProcess, Peer, odometry_msg, road_path_msg, ros_domain  # noqa: E402

from ms_speed_planner import interface as iface  # noqa: E402
from ms_speed_planner.config import PlannerConfig  # noqa: E402
from ms_speed_planner.io.road_files import load_road  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

DEFAULTS = PlannerConfig()
OK, WARN, ERROR = iface.OK, iface.WARN, iface.ERROR
NS = 1_000_000_000


def winding_slice(start_m: float = 1000.0, length_m: float = 600.0):
    """A slice of the Furka pass west ramp (tight hairpins)."""
    return load_road(ROUTES / "alps_furka_pass_west.csv").slice(start_m, start_m + length_m)


def qos(depth: int = 10, *, latched: bool = False, best_effort: bool = False):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT if best_effort
                      else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class Client:
    """The test's side of one node: publishers, recorded outputs and small actions."""

    def __init__(self, peer: Peer, *, odom_best_effort: bool = False) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry
        from nav_msgs.msg import Path as PathMsg

        from ms_speed_msgs_py.msg import PlannedProfile, PlannerStatus, SpeedCommand, SpeedLimit

        self.peer = peer
        node = peer.node
        self.pub_path = node.create_publisher(PathMsg, "/path", qos(1))
        self.pub_odom = node.create_publisher(Odometry, "/odom", qos(10, best_effort=odom_best_effort))
        self.pub_limit = node.create_publisher(SpeedLimit, iface.SPEED_LIMIT_INPUT.resolved, qos(1))
        self.command = peer.record(SpeedCommand, iface.COMMAND.resolved)
        self.status = peer.record(PlannerStatus, iface.STATUS.resolved)
        self.profile = peer.record(PlannedProfile, iface.PLANNED_PROFILE_OUTPUT.resolved)
        self.planned_path = peer.record(PathMsg, iface.PLANNED_PATH.resolved)
        self.diag = peer.record(DiagnosticArray, "/diagnostics")

    def wait_connected(self, timeout_s: float = 40.0) -> None:
        self.peer.wait_for_subscribers(self.pub_odom, timeout_s=timeout_s)
        self.peer.wait_for_subscribers(self.pub_path, timeout_s=timeout_s)
        self.peer.wait_for(lambda: self.diag.messages, timeout_s, "the node's first diagnostics")

    def wait_status(self, predicate, timeout_s: float, what: str, since: int = 0):
        def find():
            return next((m for m in self.status.messages[since:] if predicate(m)), None)
        try:
            return self.peer.wait_for(find, timeout_s, what)
        except AssertionError:
            last = [(m.input, m.mode, m.level, m.message) for m in self.status.messages[-3:]]
            raise AssertionError(f"timed out waiting for {what}; last statuses: {last}") from None

    def wait_count(self, rec, count: int, timeout_s: float, what: str) -> None:
        self.peer.wait_for(lambda: len(rec.messages) >= count, timeout_s, what)


class Vehicle:
    """Odometry at 20 Hz (wall clock): held at one point, or following the commands ideally."""

    def __init__(self, client: Client, road, s_m: float, v_mps: float, *, follow: bool = False) -> None:
        self.client, self.road = client, road
        self.s_m, self.v_mps, self.follow = s_m, v_mps, follow
        self.offset_m = 0.0
        self.frame_id = "map"
        self.v_override: float | None = None
        self.running = True
        self._timer = client.peer.node.create_timer(0.05, self._publish)

    def _publish(self) -> None:
        if not self.running:
            return
        if self.follow and self.client.command.messages:
            self.v_mps = self.client.command.messages[-1].target_speed_mps
            self.s_m += self.v_mps * 0.05
        s = min(self.s_m, self.road.length_m)
        x, y = (float(c) for c in self.road.position(s))
        yaw = float(self.road.heading(s))
        x -= self.offset_m * math.sin(yaw)
        y += self.offset_m * math.cos(yaw)
        v = self.v_mps if self.v_override is None else self.v_override
        stamp = self.client.peer.node.get_clock().now().to_msg()
        self.client.pub_odom.publish(odometry_msg(x, y, yaw, v, v * float(self.road.curvature(s)),
                                                  frame_id=self.frame_id, stamp=stamp))

    def stop(self) -> None:
        self.running = False
        self._timer.cancel()


def _set_params(peer: Peer, client, params: dict, timeout_s: float = 10.0):
    from rclpy.parameter import Parameter

    future = client.set_parameters([Parameter(name, value=value) for name, value in params.items()])
    peer.wait_for(future.done, timeout_s, f"set_parameters {params}")
    return future.result().results


def _get_param(peer: Peer, client, name: str, timeout_s: float = 10.0):
    from rclpy.parameter import parameter_value_to_python

    future = client.get_parameters([name])
    peer.wait_for(future.done, timeout_s, f"get_parameters {name}")
    return parameter_value_to_python(future.result().values[0])


def _call(peer: Peer, srv_type, name: str, request, timeout_s: float = 10.0):
    cli = peer.node.create_client(srv_type, name)
    assert cli.wait_for_service(timeout_sec=timeout_s), f"no service {name}"
    future = cli.call_async(request)
    peer.wait_for(future.done, timeout_s, f"the answer of {name}")
    return future.result()


# ================================================================================================


@pytest.mark.timeout(150)
def test_event_driven_stamped_commands_a_status_per_input_and_a_latched_path(tmp_path):
    """
    A Path latched before the node exists is heard; best-effort odometry at 20 Hz gives commands at
    rate_hz, each stamped with the odometry it was computed from; one status per input; a new path
    keeps the passengers' MSI; diagnostics come at about 1 Hz.
    """
    road = winding_slice()
    with ros_domain(tmp_path) as domain, Peer(domain) as peer:
        from nav_msgs.msg import Path as PathMsg

        latched = peer.node.create_publisher(PathMsg, "/path", qos(1, latched=True))
        latched.publish(road_path_msg(road, step_m=5.0))
        c = Client(peer, odom_best_effort=True)
        with NodeProcess(domain) as proc:
            c.wait_connected()
            st = c.wait_status(lambda m: m.input == "path", 20.0, "the latched path's status")
            assert st.accepted and st.level == OK
            vehicle = Vehicle(c, road, s_m=20.0, v_mps=4.0, follow=True)
            c.wait_count(c.command, 40, 30.0, "commands")
            stamps = [m.header.stamp.sec * NS + m.header.stamp.nanosec for m in c.command.messages]

            def odo_stamps():
                return {m.header.stamp.sec * NS + m.header.stamp.nanosec for m in c.status.messages
                        if m.input == "odometry" and m.ticked}
            # each command carries the stamp of the odometry it was computed from (its status follows it)
            peer.wait_for(lambda: set(stamps) <= odo_stamps(), 5.0, "a ticked status for every command")
            gaps = np.diff(stamps) / NS
            assert np.median(gaps) == pytest.approx(1.0 / DEFAULTS.rate_hz, abs=0.03)
            ticked = [m for m in c.status.messages if m.ticked]
            assert len(ticked) >= len(c.command.messages) - 2 and all(m.input == "odometry" for m in ticked)
            prof = c.profile.messages[-1]
            n = DEFAULTS.horizon_steps + 1
            assert len(prof.v_mps) == n and len(prof.j_mps3) == n - 1 and prof.cost == DEFAULTS.cost
            assert np.all(np.diff(prof.s_m) > 0) and max(prof.v_mps) <= DEFAULTS.v_max_mps + 1e-6
            assert len(c.planned_path.messages[-1].poses) == n
            msi = c.command.messages[-1].msi_pct
            since = len(c.status.messages)
            c.pub_path.publish(road_path_msg(road, step_m=5.0))  # the same road again, volatile this time
            c.wait_status(lambda m: m.input == "path" and m.accepted, 10.0, "the second path", since=since)
            c.wait_count(c.command, len(c.command.messages) + 5, 10.0, "commands after the new path")
            assert c.command.messages[-1].msi_pct >= msi
            vehicle.stop()
            t_diag = [t for t in c.diag.times]
            assert len(t_diag) >= 3 and np.median(np.diff(t_diag)) > 0.5     # aggregated: <= 2 Hz
            assert proc.stop(signal.SIGTERM) == 0


@pytest.mark.timeout(150)
def test_faults_stop_the_vehicle_and_commands_stay_bounded(tmp_path):
    """
    1000 m/s odometry, a position jump, a vehicle far off the path and NaN odometry: ERROR statuses and
    a jerk-limited stop, never a command above the limit; an external 8 m/s limit is honoured; the
    node stays alive and recovers.
    """
    road = winding_slice(start_m=3000.0, length_m=1500.0)
    with ros_domain(tmp_path) as domain, Peer(domain) as peer, NodeProcess(domain) as proc:
        from ms_speed_msgs_py.msg import SpeedLimit

        c = Client(peer)
        c.wait_connected()
        c.pub_path.publish(road_path_msg(road, step_m=10.0))
        vehicle = Vehicle(c, road, s_m=100.0, v_mps=12.0)
        c.wait_count(c.command, 10, 30.0, "commands from valid inputs")

        def faults(what, setup, undo, words):
            since, n_cmd = len(c.status.messages), len(c.command.messages)
            setup()
            st = c.wait_status(lambda m: m.level == ERROR and m.input == "odometry", 10.0, what, since=since)
            assert any(w in st.message for w in words), (what, st.message)
            time.sleep(1.0)
            undo()
            cmds = [m.target_speed_mps for m in c.command.messages[n_cmd:]]
            assert cmds and max(cmds) <= DEFAULTS.v_max_mps and min(cmds) >= 0.0, (what, cmds)
            assert any(m.mode == "fault" for m in c.command.messages[n_cmd:]), what
            c.wait_status(lambda m: m.input == "odometry" and m.level == OK and m.mode == "planning", 15.0,
                          f"recovery after {what}", since=len(c.status.messages))
            assert proc.alive(), proc.text()[-3000:]

        faults("1000 m/s odometry", lambda: setattr(vehicle, "v_override", 1000.0),
               lambda: setattr(vehicle, "v_override", None), ("above v_max",))
        faults("10 km off the path", lambda: setattr(vehicle, "offset_m", 10000.0),
               lambda: setattr(vehicle, "offset_m", 0.0), ("from the path", "jumped"))
        s_before = vehicle.s_m
        faults("a position jump of 900 m", lambda: setattr(vehicle, "s_m", s_before + 900.0),
               lambda: setattr(vehicle, "s_m", s_before), ("jumped",))

        # the node keeps only the latest odometry (depth 1): the vehicle pauses so that it cannot
        # overwrite the NaN message before the node takes it
        vehicle.running = False
        since = len(c.status.messages)
        c.pub_odom.publish(odometry_msg(1.0, 2.0, 0.0, float("nan"), stamp=peer.node.get_clock().now().to_msg()))
        st = c.wait_status(lambda m: not m.accepted and "NaN" in m.message, 10.0, "the NaN odometry rejected",
                           since=since)
        assert "twist.linear.x" in st.message
        vehicle.running = True

        since = len(c.status.messages)
        c.pub_limit.publish(SpeedLimit(percentage=False, speed_limit=8.0))
        try:
            c.wait_status(lambda m: m.input == "speed_limit" and m.accepted, 10.0, "the speed limit taken",
                          since=since)
        except AssertionError:
            raise AssertionError(proc.text()[-4000:]) from None
        n_cmd = len(c.command.messages)
        c.wait_count(c.command, n_cmd + 10, 10.0, "commands under the limit")
        assert max(m.target_speed_mps for m in c.command.messages[n_cmd:]) <= 8.0 + 1e-9
        vehicle.stop()
        assert proc.alive()
        assert proc.stop(signal.SIGTERM) == 0


@pytest.mark.timeout(150)
def test_live_parameters_lifecycle_and_reset_msi(tmp_path):
    """
    C_MS raised live slows the plan; changes that could stall the loop, use_sim_time and read-only ones are
    refused with a reason; max_iter 0 gives the fallback with WARN; inactive means no commands;
    reset_msi starts a new trip.
    """
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    from rclpy.parameter_client import AsyncParameterClient
    from std_srvs.srv import Trigger

    road = winding_slice(start_m=1000.0, length_m=1200.0)
    with ros_domain(tmp_path) as domain, Peer(domain) as peer, \
            NodeProcess(domain, {"cost": "ms", "c_ms": 0.05}) as proc:
        c = Client(peer)
        c.wait_connected()
        client = AsyncParameterClient(peer.node, "/" + iface.NODE_NAME)
        assert client.wait_for_services(timeout_sec=20.0)
        c.pub_path.publish(road_path_msg(road, step_m=10.0))
        vehicle = Vehicle(c, road, s_m=50.0, v_mps=12.0)
        c.wait_count(c.profile, 5, 30.0, "planned profiles")

        def mean_planned_speed(count: int = 5) -> float:
            start = len(c.profile.messages)
            c.wait_count(c.profile, start + count, 20.0, "planned profiles")
            return float(np.mean([np.mean(m.v_mps) for m in c.profile.messages[start:start + count]]))

        v_low = mean_planned_speed()
        assert _set_params(peer, client, {"c_ms": 50.0})[0].successful
        # A 1000x jump in C_MS can take the solver a few ticks (each publishing the shifted previous plan,
        # more of them under load); the slower plan must appear within seconds all the same.
        deadline = time.monotonic() + 20.0
        while (v_high := mean_planned_speed()) >= 0.95 * v_low and time.monotonic() < deadline:
            pass
        assert v_high < 0.95 * v_low, (v_low, v_high)
        for params, word in (({"c_ms": -1.0}, "c_ms"), ({"v_max_mps": 0.8}, "v_min_mps"),
                             ({"horizon_steps": 50}, "read-only"), ({"solve_timeout_s": 1.0}, "tick period"),
                             ({"max_iter": 5000}, "stall"), ({"use_sim_time": True}, "use_sim_time")):
            result = _set_params(peer, client, params)[0]
            assert not result.successful and word in result.reason, (params, result.reason)
        assert _get_param(peer, client, "c_ms") == 50.0

        assert _set_params(peer, client, {"max_iter": 0})[0].successful
        st = c.wait_status(lambda m: m.fallback in ("shifted", "deceleration"), 10.0, "a fallback plan",
                           since=len(c.status.messages))
        assert st.level == WARN and not st.solver_success
        assert _set_params(peer, client, {"max_iter": 200})[0].successful
        c.wait_status(lambda m: m.solver_success, 10.0, "converged again", since=len(c.status.messages))

        node = "/" + iface.NODE_NAME
        state = _call(peer, GetState, f"{node}/get_state", GetState.Request())
        assert state.current_state.label == "active"
        ok = _call(peer, ChangeState, f"{node}/change_state",
                   ChangeState.Request(transition=Transition(id=Transition.TRANSITION_DEACTIVATE)))
        assert ok.success
        stop = c.peer.wait_for(lambda: next((m for m in c.command.messages if m.mode == "inactive"), None), 5.0,
                               "the last stop request")
        assert stop.target_speed_mps == 0.0
        n_cmd = len(c.command.messages)
        time.sleep(1.0)
        assert len(c.command.messages) == n_cmd                    # no commands while inactive
        assert _call(peer, ChangeState, f"{node}/change_state",
                     ChangeState.Request(transition=Transition(id=Transition.TRANSITION_ACTIVATE))).success
        c.wait_count(c.command, n_cmd + 5, 10.0, "commands once active again")

        msi_before = c.command.messages[-1].msi_pct
        reply = _call(peer, Trigger, f"{node}/reset_msi", Trigger.Request())
        assert reply.success and "new trip" in reply.message
        c.wait_count(c.command, len(c.command.messages) + 3, 10.0, "commands after the reset")
        assert c.command.messages[-1].msi_pct <= msi_before
        vehicle.stop()
        node_log = proc.text()
        assert proc.stop(signal.SIGTERM) == 0
    assert "parameter c_ms: 0.05 -> 50.0" in node_log


@pytest.mark.timeout(180)
def test_inputs_taken_before_configure_are_used_and_a_percentage_limit_follows_v_max(tmp_path):
    """
    A lifecycle manager configures late: the latched Path and the SpeedLimit taken before are used; a
    percentage limit follows v_max; one that rounds to 0 m/s is rejected and the node lives on; while
    inactive an input's status says so.
    """
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    from rclpy.parameter_client import AsyncParameterClient

    from ms_speed_msgs_py.msg import SpeedLimit

    road = load_road(ROUTES / "a16_e_baiano_avellino.csv").slice(14000.0, 16000.0)
    node = "/" + iface.NODE_NAME

    def transition(t: int) -> None:
        assert _call(peer, ChangeState, f"{node}/change_state",
                     ChangeState.Request(transition=Transition(id=t)), timeout_s=60.0).success

    def commands_after(count: int):
        start = len(c.command.messages)
        c.wait_count(c.command, start + count, 20.0, "commands")
        return [m.target_speed_mps for m in c.command.messages[start + 2:start + count]]

    with ros_domain(tmp_path) as domain, Peer(domain) as peer, NodeProcess(domain, {"autostart": False}) as proc:
        c = Client(peer)
        c.wait_connected()
        c.pub_path.publish(road_path_msg(road, step_m=10.0))
        c.wait_status(lambda m: m.input == "path" and m.accepted and "once the node is configured" in m.message,
                      30.0, "the path kept before configure")
        c.pub_limit.publish(SpeedLimit(percentage=True, speed_limit=25.0))
        c.wait_status(lambda m: m.input == "speed_limit" and m.accepted, 10.0, "the speed limit taken")
        transition(Transition.TRANSITION_CONFIGURE)
        c.wait_status(lambda m: m.input == "path" and m.accepted and not m.message, 30.0, "the path built")
        transition(Transition.TRANSITION_ACTIVATE)
        vehicle = Vehicle(c, road, s_m=50.0, v_mps=12.0)     # held above the limit: every command clamped
        cap = 0.25 * DEFAULTS.v_max_mps
        v = commands_after(10)
        assert cap - 0.5 <= max(v) <= cap + 1e-6, (cap, v)
        client = AsyncParameterClient(peer.node, node)
        assert client.wait_for_services(timeout_sec=20.0)
        assert _set_params(peer, client, {"v_max_mps": 20.0})[0].successful
        v = commands_after(10)
        assert 4.5 <= max(v) <= 5.0 + 1e-6, v                 # 25 % of the new v_max
        since = len(c.status.messages)
        c.pub_limit.publish(SpeedLimit(percentage=True, speed_limit=5e-324))   # 0.0 m/s once scaled
        st = c.wait_status(lambda m: m.input == "speed_limit", 10.0, "the tiny limit's status", since=since)
        assert not st.accepted and st.level == ERROR and "0.0 m/s" in st.message
        v = commands_after(5)                                  # alive, and the limit in force unchanged
        assert max(v) <= 5.0 + 1e-6
        transition(Transition.TRANSITION_DEACTIVATE)
        since = len(c.status.messages)
        c.pub_limit.publish(SpeedLimit(percentage=False, speed_limit=0.0))
        st = c.wait_status(lambda m: m.input == "speed_limit", 10.0, "a status while inactive", since=since)
        assert st.accepted and st.mode == "inactive"
        vehicle.stop()
        assert proc.stop(signal.SIGTERM) == 0


@pytest.mark.timeout(150)
def test_a_heavy_path_is_built_off_the_tick(tmp_path):
    """A 100,000-pose Path takes a while to become a road; odometry keeps being answered meanwhile."""
    road = load_road(ROUTES / "a16_e_baiano_avellino.csv").slice(1000.0, 6000.0)
    with ros_domain(tmp_path) as domain, Peer(domain) as peer, NodeProcess(domain) as proc:
        c = Client(peer)
        c.wait_connected()
        c.pub_path.publish(road_path_msg(road, step_m=10.0))
        vehicle = Vehicle(c, road, s_m=100.0, v_mps=20.0)
        c.wait_count(c.command, 10, 30.0, "commands on the light path")
        heavy = road_path_msg(road, step_m=0.05)
        assert len(heavy.poses) >= 100_000
        since, n_cmd = len(c.status.messages), len(c.command.messages)
        t_sent = time.monotonic()
        c.pub_path.publish(heavy)
        st = c.wait_status(lambda m: m.input == "path", 60.0, "the heavy path's status", since=since)
        build_s = time.monotonic() - t_sent
        assert st.accepted and st.path_poses == len(heavy.poses)
        during = [t for t in c.command.times[n_cmd:] if t <= t_sent + build_s]
        gaps = np.diff([t_sent] + during)
        print(f"heavy path: {len(heavy.poses)} poses accepted after {build_s:.2f} s; {len(during)} commands "
              f"meanwhile, longest gap {gaps.max() if gaps.size else float('nan'):.2f} s")
        assert build_s > 0.3 and len(during) >= 0.5 * build_s * DEFAULTS.rate_hz
        assert not any(m.mode == "stale" for m in c.status.messages[since:])
        vehicle.stop()
        assert proc.stop(signal.SIGTERM) == 0


@pytest.mark.timeout(90)
def test_waits_for_inputs_then_stops_on_stale_odometry_and_exits_on_sigterm(tmp_path):
    """No path: no command and a status saying why; stale odometry: WARN and a jerk-limited ramp to 0."""
    road = winding_slice(start_m=200.0, length_m=800.0)
    with ros_domain(tmp_path) as domain, Peer(domain) as peer, NodeProcess(domain) as proc:
        c = Client(peer)
        c.wait_connected()
        vehicle = Vehicle(c, road, s_m=20.0, v_mps=6.0)
        st = c.wait_status(lambda m: m.input == "odometry" and "waiting for a path" in m.message, 20.0,
                           "a status naming the missing path")
        assert st.level == WARN and not st.ticked and not c.command.messages
        c.pub_path.publish(road_path_msg(road, step_m=10.0))
        c.wait_count(c.command, 5, 20.0, "commands once both inputs are there")
        vehicle.stop()
        n_cmd = len(c.command.messages)
        st = c.wait_status(lambda m: m.input == "watchdog" and m.mode == "stale", 5.0, "a stale status",
                           since=len(c.status.messages))
        assert st.level == WARN
        peer.wait_for(lambda: c.command.messages[-1].target_speed_mps < 0.5, 15.0, "the safe stop")
        ramp = [m for m in c.command.messages[n_cmd:] if m.mode == "stale"]
        a = np.array([m.target_acceleration_mps2 for m in ramp])
        assert a.min() >= -DEFAULTS.safe_decel_mps2 - 1e-9
        assert np.all(np.abs(np.diff(a)) <= DEFAULTS.j_max_mps3 / DEFAULTS.rate_hz * 1.01 + 1e-9)  # jerk-limited
        assert proc.stop(signal.SIGTERM) == 0
        assert "Traceback" not in proc.text()


@pytest.mark.timeout(60)
def test_sigint_twice_exits_cleanly(tmp_path):
    """SIGINT (twice, as ``ros2 launch`` does on Ctrl-C) ends the node with exit code 0."""
    with ros_domain(tmp_path) as domain, Peer(domain) as peer, NodeProcess(domain) as proc:
        c = Client(peer)
        c.wait_connected()
        proc.proc.send_signal(signal.SIGINT)
        time.sleep(0.05)
        assert proc.stop(signal.SIGINT) == 0, proc.text()[-3000:]
        assert "Traceback" not in proc.text()


@pytest.mark.timeout(60)
def test_a_configuration_that_could_stall_the_loop_is_refused_at_start(tmp_path):
    with ros_domain(tmp_path) as domain, NodeProcess(domain, {"solve_timeout_s": 2.0}) as proc:
        code = proc.proc.wait(timeout=50.0)
        assert code == 1 and "tick period" in proc.text(), proc.text()[-2000:]
    missing = tmp_path / "no_such_params.yaml"
    with ros_domain(tmp_path) as domain, NodeProcess(domain, extra_args=["--params-file", str(missing)]) as proc:
        code = proc.proc.wait(timeout=50.0)
        text = proc.text()
        assert code == 1 and "cannot start" in text and str(missing) in text and "Traceback" not in text, text
