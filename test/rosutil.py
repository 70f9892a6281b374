"""
Helpers for tests that run real ROS 2 (rclpy + Fast DDS) across processes.

* :func:`ros_domain` gives each test its own ``ROS_DOMAIN_ID`` (1..101, held
  with a lock file so concurrent runs on the machine do not share one) and
  the environment for its subprocesses (loopback discovery, a private
  ``ROS_LOG_DIR``).
* :class:`NodeProcess` starts the node through its console-script entry point
  and stops it with a signal.
* :class:`Peer` is the test's side: an rclpy context on the same domain with
  a node spinning in a background thread, publishers, recorded subscriptions
  and :meth:`Peer.wait_for`.
* :func:`road_path_msg` / :func:`odometry_msg` build the input messages.
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

NODE_EXECUTABLE = Path(sys.executable).parent / "speed_planner_node"
ROOT = Path(__file__).resolve().parent.parent
LOCK_DIR = Path("/tmp/ms_speed_planner_ros_domains")
_used_domains: set[int] = set()


@dataclass
class RosDomain:
    """A ROS domain reserved for one test, and the environment that selects it."""

    domain_id: int
    env: dict[str, str]
    log_dir: Path


@contextlib.contextmanager
def ros_domain(tmp_path: Path) -> Iterator[RosDomain]:
    """
    Reserve a ROS_DOMAIN_ID in 1..101 for the duration of a test.

    The id is locked with ``flock`` on a file under /tmp, so two test runs on
    the same machine (and the tests of one run) never share a domain.
    """
    LOCK_DIR.mkdir(exist_ok=True)
    candidates = [d for d in range(1, 102) if d not in _used_domains] or list(range(1, 102))
    random.shuffle(candidates)
    for domain_id in candidates:
        handle = open(LOCK_DIR / f"{domain_id}.lock", "w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        break
    else:
        raise RuntimeError("all ROS domain ids 1..101 are in use")
    _used_domains.add(domain_id)
    log_dir = tmp_path / "ros_log"
    log_dir.mkdir(exist_ok=True)
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(log_dir), PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0")
    env.pop("ROS_LOCALHOST_ONLY", None)
    # the node under test is the working tree's code, as for the test process itself (python -m pytest
    # puts the project root on sys.path); an editable install made before a package was added misses it
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    try:
        yield RosDomain(domain_id, env, log_dir)
    finally:
        fcntl.flock(handle, fcntl.LOCK_UN)
        handle.close()


class NodeProcess:
    """
    The planner node in a subprocess, started through its entry point.

    Parameters
    ----------
    domain : RosDomain
        Domain and environment.
    params : dict, optional
        ``-p name:=value`` overrides (floats written with a decimal point).
    extra_args : list of str, optional
        More ``--ros-args`` arguments (remaps, ``--params-file``...).
    command : list of str, optional
        Another program to run in its place (a benchmark's stand-in node); ``params`` and
        ``extra_args`` then do not apply.
    """

    def __init__(self, domain: RosDomain, params: dict[str, Any] | None = None,
                 extra_args: list[str] | None = None, command: list[str] | None = None) -> None:
        args = [str(NODE_EXECUTABLE), "--ros-args"]
        for name, value in (params or {}).items():
            args += ["-p", f"{name}:={_ros_value(value)}"]
        args += extra_args or []
        if command is not None:
            args = list(command)
        self.output = domain.log_dir / "node_output.txt"
        self._out = open(self.output, "w")
        # own process group: the signals of a test do not reach pytest
        self.proc = subprocess.Popen(args, env=domain.env, stdout=self._out, stderr=subprocess.STDOUT,
                                     start_new_session=True)

    def text(self) -> str:
        """Return everything the node printed so far."""
        if not self._out.closed:
            self._out.flush()
        return self.output.read_text(errors="replace")

    def alive(self) -> bool:
        """True while the process runs."""
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 15.0) -> int:
        """Send ``sig``, wait for the exit and return the exit code (kills it after the timeout)."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(f"node did not exit {timeout_s} s after signal {sig}:\n{self.text()[-3000:]}")
        finally:
            self._out.close()

    def __enter__(self) -> "NodeProcess":
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        if not self._out.closed:
            self._out.close()


def _ros_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


@dataclass
class Recorded:
    """Messages of one topic with their arrival time (time.monotonic)."""

    messages: list = field(default_factory=list)
    times: list = field(default_factory=list)

    def values(self) -> list:
        """Return ``msg.data`` of each message."""
        return [m.data for m in self.messages]


class Peer:
    """
    The test's ROS side: a context and node on the test's domain, spun in a thread.

    Parameters
    ----------
    domain : RosDomain
        The domain of the test.
    name : str
        Node name.
    """

    def __init__(self, domain: RosDomain, name: str = "test_peer") -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain.domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.cond = threading.Condition()
        self.recorded: dict[str, Recorded] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - shutting down
                if self._stop.is_set():
                    return
                raise

    def record(self, msg_type: Any, topic: str, qos: Any = 10,
               on_message: Callable[[Any], None] | None = None) -> Recorded:
        """Subscribe to ``topic`` and record every message (optionally calling ``on_message``)."""
        rec = self.recorded.setdefault(topic, Recorded())

        def callback(msg: Any) -> None:
            with self.cond:
                rec.messages.append(msg)
                rec.times.append(time.monotonic())
                self.cond.notify_all()
            if on_message is not None:
                on_message(msg)

        self.node.create_subscription(msg_type, topic, callback, qos)
        return rec

    def wait_for(self, predicate: Callable[[], Any], timeout_s: float, what: str = "condition") -> Any:
        """Wait until ``predicate()`` is truthy (checked on every message); return its value."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while True:
                value = predicate()
                if value:
                    return value
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
                self.cond.wait(min(left, 0.05))

    def wait_for_subscribers(self, publisher: Any, count: int = 1, timeout_s: float = 20.0) -> None:
        """Wait until ``publisher`` is matched by ``count`` subscriptions (discovery done)."""
        deadline = time.monotonic() + timeout_s
        while publisher.get_subscription_count() < count:
            if time.monotonic() > deadline:
                raise AssertionError(f"no subscriber on {publisher.topic_name} after {timeout_s} s")
            time.sleep(0.02)

    def close(self) -> None:
        """Stop the spin thread and shut the context down."""
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> "Peer":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def diagnostic_status(msg: Any, name: str = "speed_planner: planner") -> Any | None:
    """Return the DiagnosticStatus named ``name`` in a DiagnosticArray, or None."""
    for status in msg.status:
        if status.name == name:
            return status
    return None


def diagnostic_values(status: Any) -> dict[str, str]:
    """Return the key/values of a DiagnosticStatus as a dict."""
    return {kv.key: kv.value for kv in status.values}


def level_of(status: Any) -> int:
    """Return the level of a DiagnosticStatus as an int (it is a byte in rclpy)."""
    level = status.level
    return level[0] if isinstance(level, (bytes, bytearray)) else int(level)


def road_path_msg(road: Any, *, frame_id: str = "map", step_m: float = 10.0, stamp: Any = None) -> Any:
    """Return a nav_msgs/Path sampling ``road`` every ``step_m`` (last point included)."""
    s = np.r_[np.arange(0.0, road.length_m, step_m), road.length_m]
    x, y = road.position(s)
    heading = road.heading(s)
    return path_msg(np.asarray(x), np.asarray(y), np.asarray(heading), frame_id=frame_id, stamp=stamp)


def path_msg(x: Any, y: Any, heading: Any = None, *, frame_id: str = "map", stamp: Any = None) -> Any:
    """Return a nav_msgs/Path through the points (x, y)."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path as PathMsg

    msg = PathMsg()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    heading = np.zeros(len(x)) if heading is None else heading
    for xi, yi, hi in zip(x, y, heading):
        pose = PoseStamped()
        pose.header = msg.header
        pose.pose.position.x, pose.pose.position.y = float(xi), float(yi)
        pose.pose.orientation.z, pose.pose.orientation.w = math.sin(0.5 * hi), math.cos(0.5 * hi)
        msg.poses.append(pose)
    return msg


def odometry_msg(x_m: float, y_m: float, yaw_rad: float, v_mps: float, yaw_rate_radps: float = 0.0, *,
                 frame_id: str = "map", stamp: Any = None) -> Any:
    """Return a nav_msgs/Odometry of a vehicle at (x, y, yaw) driving at v with yaw rate."""
    from nav_msgs.msg import Odometry

    msg = Odometry()
    msg.header.frame_id = frame_id
    msg.child_frame_id = "base_link"
    if stamp is not None:
        msg.header.stamp = stamp
    msg.pose.pose.position.x, msg.pose.pose.position.y = float(x_m), float(y_m)
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = math.sin(0.5 * yaw_rad), math.cos(0.5 * yaw_rad)
    msg.twist.twist.linear.x = float(v_mps)
    msg.twist.twist.angular.z = float(yaw_rate_radps)
    return msg


def time_msg(t_s: float) -> Any:
    """Return a builtin_interfaces/Time for ``t_s`` seconds (exact nanoseconds)."""
    from builtin_interfaces.msg import Time

    ns = int(round(t_s * 1e9))
    return Time(sec=ns // 10**9, nanosec=ns % 10**9)
