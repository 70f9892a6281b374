"""
Odometry-to-command latency of the ``speed_planner`` node, across processes (real rclpy + Fast DDS).

Starts the node through its entry point on a private ROS domain, publishes a
bundled motorway (a 5 km slice of the A16) as a Path and odometry at
``--odom-hz`` of a vehicle that follows the commanded speed (wall clock).
Each ``~/command`` carries the stamp of the odometry it was computed from,
so the latency is exact: the command's arrival time minus the publish time
of the odometry message with that stamp.  The node's solve time comes from
its ``~/status`` of the same odometry, so the latency can be read against
the solve: median latency minus median solve is what the rest costs.

``--echo`` runs, in place of the node, a bare rclpy node that answers every fifth
odometry message at once with a ``SpeedCommand`` of its stamp: the two hops and
the executors without any planning, the floor under "the rest".

Usage::

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST .venv/bin/python bench/bench_node_latency.py [--duration-s 30]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "test"))

from rosutil import NodeProcess, Peer, odometry_msg, road_path_msg, ros_domain  # noqa: E402

from ms_speed_planner import interface as iface  # noqa: E402
from ms_speed_planner.io.road_files import load_road  # noqa: E402

NS = 1_000_000_000


def _percentiles(values_s: list[float]) -> dict[str, float]:
    ms = 1e3 * np.asarray(values_s, dtype=float)
    if ms.size == 0:
        return {"count": 0}
    return {"count": int(ms.size), "median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(np.max(ms))}


def _echo_node() -> int:
    """Answer every fifth odometry message with a SpeedCommand of its stamp, from the callback (``--echo``)."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from ms_speed_msgs_py.msg import SpeedCommand

    rclpy.init()
    node = rclpy.create_node("echo")
    pub = node.create_publisher(SpeedCommand, iface.COMMAND.resolved,
                                QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    count = [0]

    def on_odom(msg: Odometry) -> None:
        count[0] += 1
        if count[0] % 5 == 0:
            out = SpeedCommand()
            out.header.stamp = msg.header.stamp
            out.target_speed_mps = 15.0
            pub.publish(out)

    node.create_subscription(Odometry, "/odom", on_odom, QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print a summary (JSON with ``--json``)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration-s", type=float, default=30.0, help="measured time [s]")
    parser.add_argument("--warmup-s", type=float, default=3.0, help="time ignored at the start [s]")
    parser.add_argument("--odom-hz", type=float, default=50.0, help="odometry rate [Hz]")
    parser.add_argument("--rate-hz", type=float, default=10.0, help="the node's tick rate [Hz]")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--echo", action="store_true", help="a bare echo node in place of the planner")
    parser.add_argument("--echo-node", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.echo_node:
        return _echo_node()

    from nav_msgs.msg import Odometry
    from nav_msgs.msg import Path as PathMsg
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from ms_speed_msgs_py.msg import PlannerStatus, SpeedCommand

    road = load_road(ROOT / "ms_speed_planner" / "data" / "routes" / "a16_e_baiano_avellino.csv").slice(
        1000.0, 6000.0)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    lock = threading.Lock()
    sent: dict[int, float] = {}        # odometry stamp -> monotonic publish time
    arrived: dict[int, float] = {}     # command stamp -> monotonic arrival time (in the callback)
    sent_wall: dict[int, int] = {}     # odometry stamp -> system-clock publish time [ns]
    received: dict[int, int] = {}      # command stamp -> system-clock arrival at this reader (middleware) [ns]
    solve_ms: dict[int, float] = {}
    last_v = [0.0]
    with tempfile.TemporaryDirectory() as tmp, ros_domain(Path(tmp)) as domain, Peer(domain, "bench") as peer, \
            NodeProcess(domain, {"rate_hz": float(args.rate_hz)},
                        command=[sys.executable, str(Path(__file__).resolve()), "--echo-node"] if args.echo
                        else None) as proc:
        node = peer.node
        pub_path = node.create_publisher(PathMsg, "/path", QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        pub_odom = node.create_publisher(Odometry, "/odom", qos)

        def on_command(msg: SpeedCommand, info: dict) -> None:
            now = time.monotonic()
            stamp_ns = msg.header.stamp.sec * NS + msg.header.stamp.nanosec
            with lock:
                arrived[stamp_ns] = now
                received[stamp_ns] = int(info["received_timestamp"])
                last_v[0] = msg.target_speed_mps

        def on_status(msg: PlannerStatus) -> None:
            if msg.ticked and msg.solver_status:
                with lock:
                    solve_ms[msg.header.stamp.sec * NS + msg.header.stamp.nanosec] = msg.solve_time_ms * 1e-3

        node.create_subscription(SpeedCommand, iface.COMMAND.resolved, on_command, qos)
        node.create_subscription(PlannerStatus, iface.STATUS.resolved, on_status, qos)
        if not args.echo:
            peer.wait_for_subscribers(pub_path, timeout_s=60.0)
        peer.wait_for_subscribers(pub_odom, timeout_s=60.0)
        pub_path.publish(road_path_msg(road, step_m=10.0))

        s_m, v_mps, t_prev = 0.0, 0.0, time.monotonic()
        period = 1.0 / args.odom_hz
        t_start = time.monotonic()
        next_t = t_start
        while time.monotonic() - t_start < args.warmup_s + args.duration_s:
            now = time.monotonic()
            with lock:
                v_cmd = last_v[0]
            s_m = min(s_m + 0.5 * (v_mps + v_cmd) * (now - t_prev), road.length_m)
            v_mps, t_prev = v_cmd, now
            x, y = road.position(s_m)
            stamp = node.get_clock().now()
            msg = odometry_msg(float(x), float(y), float(road.heading(s_m)), v_mps,
                               v_mps * float(road.curvature(s_m)), stamp=stamp.to_msg())
            t_pub, t_pub_wall = time.monotonic(), time.time_ns()
            pub_odom.publish(msg)
            if t_pub - t_start >= args.warmup_s:
                with lock:
                    sent[stamp.nanoseconds] = t_pub
                    sent_wall[stamp.nanoseconds] = t_pub_wall
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
        time.sleep(0.5)
        assert proc.stop() == 0, proc.text()[-2000:]

    with lock:
        latency = [arrived[s] - sent[s] for s in sent if s in arrived]
        at_reader = [(received[s] - sent_wall[s]) / NS for s in sent if s in received]
        solves = [solve_ms[s] for s in sent if s in solve_ms]
        stamps = sorted(s for s in arrived if s in sent)
    gaps = np.diff(np.array(stamps, dtype=float)) / NS
    summary = {
        "odometry_to_command": _percentiles(latency),
        "odometry_to_command_at_reader": _percentiles(at_reader),
        "solve_time": _percentiles(solves),
        "command_period_by_stamp": _percentiles(gaps.tolist()),
        "odometry_sent": len(sent), "commands": len(latency),
        "rate_hz": args.rate_hz, "odom_hz": args.odom_hz, "duration_s": args.duration_s, "distance_m": s_m,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        lat, sol = summary["odometry_to_command"], summary["solve_time"]
        print(f"odometry -> ~/command with its stamp, {args.odom_hz:g} Hz odometry, {args.rate_hz:g} Hz ticks "
              f"({lat['count']} commands of {len(sent)} odometry messages): median {lat['median_ms']:.1f} ms, "
              f"p99 {lat['p99_ms']:.1f} ms, max {lat['max_ms']:.1f} ms")
        rd = summary["odometry_to_command_at_reader"]
        print(f"  the same, to the command's arrival at this reader (middleware receive time, before this "
              f"process's executor): median {rd['median_ms']:.1f} ms, p99 {rd['p99_ms']:.1f} ms, "
              f"max {rd['max_ms']:.1f} ms")
        if sol["count"]:
            print(f"solve time of those ticks: median {sol['median_ms']:.1f} ms, p99 {sol['p99_ms']:.1f} ms; "
                  f"latency median - solve median = {lat['median_ms'] - sol['median_ms']:.1f} ms")
        else:
            print("no solve: the echo node answers at once")
        gap = summary["command_period_by_stamp"]
        print(f"command period by stamp: median {gap['median_ms']:.1f} ms, p99 {gap['p99_ms']:.1f} ms; drove "
              f"{s_m:.0f} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
