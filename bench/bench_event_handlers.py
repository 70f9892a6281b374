"""
What rclpy's default QoS event handlers cost each executor callback.

A node with the speed planner's shape (10 publishers, 5 subscriptions, no
traffic) and a timer of period 0; the time per timer callback is the
executor's overhead of one spin.  Three variants, each in its own process:
every endpoint with rclpy's default event handlers (``default``), the
publishers without them (``pubs``; the replay harness's endpoints are made so,
``ros/replay/link.py``), and no endpoint with them (``none``).

Usage::

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=91 .venv/bin/python bench/bench_event_handlers.py
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

VARIANTS = ("default", "pubs", "none")


def one(variant: str, duration_s: float) -> tuple[int, float]:
    """Waitables of the node and microseconds per callback for ``variant`` (in this process)."""
    import rclpy
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64

    rclpy.init()
    try:
        node = rclpy.create_node("event_handler_bench")
        pub_events = PublisherEventCallbacks(use_default_callbacks=False) if variant in ("pubs", "none") else None
        sub_events = SubscriptionEventCallbacks(use_default_callbacks=False) if variant == "none" else None
        for i in range(10):
            node.create_publisher(Float64, f"out_{i}", 10, event_callbacks=pub_events)
        for i in range(5):
            node.create_subscription(Float64, f"in_{i}", lambda _msg: None, 10, event_callbacks=sub_events)
        calls = [0]

        def on_timer() -> None:
            calls[0] += 1

        node.create_timer(0.0, on_timer)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < duration_s:
            executor.spin_once(timeout_sec=0.1)
        elapsed = time.perf_counter() - t0
        return len(list(node.waitables)), 1e6 * elapsed / max(calls[0], 1)
    finally:
        rclpy.try_shutdown()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration-s", type=float, default=4.0, help="spinning time per variant [s]")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--variant", choices=VARIANTS, help=argparse.SUPPRESS)  # one variant, in a child
    args = parser.parse_args(argv)
    if args.variant:
        waitables, us = one(args.variant, args.duration_s)
        print(f"{args.variant}: {waitables} waitables, {us:.0f} us per callback", flush=True)
        return 0
    for _ in range(args.repeats):
        for variant in VARIANTS:
            subprocess.run([sys.executable, __file__, "--variant", variant, "--duration-s", str(args.duration_s)],
                           check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
