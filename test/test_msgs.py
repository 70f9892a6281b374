"""
The message package ms_speed_msgs_py as the set-up builds it into the venv.

* The five types import in the venv's Python from the generated package,
  without sourcing anything, and match the ``.msg`` files of this checkout.
* A real rclpy publisher in another process sends a SpeedCommand and a
  PlannerStatus that a subscriber here receives with every field equal.
* rosbags (registering the types from the ``.msg`` text, as the bag tools
  do) writes the same CDR bytes as rclpy's ``serialize_message``, but for
  the alignment padding, which Fast CDR leaves uninitialised (rosbags
  zeroes it); each reads the other's bytes.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import ROOT
from ms_speed_planner.io import messages as M
from rosutil import Peer, path_msg, ros_domain

pytestmark = pytest.mark.ros

PACKAGE = "ms_speed_msgs_py"
TYPES = ("SpeedCommand", "PlannedProfile", "PlannerStatus", "SpeedLimit", "RoadSpeedLimits")


def _header(sec: int, nanosec: int, frame_id: str) -> dict[str, Any]:
    return {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": frame_id}


# every field of every type, none at its default value
VALUES: dict[str, dict[str, Any]] = {
    "SpeedCommand": {
        "header": _header(1712, 345_678_901, "map"), "target_speed_mps": 13.75,
        "target_acceleration_mps2": -0.3125, "horizon_s": 0.1, "msi_pct": 2.5, "mode": "planning"},
    "PlannerStatus": {
        "header": _header(1713, 5, "odom_frame"), "level": 1, "input": "odometry", "accepted": True,
        "ticked": True, "mode": "planning", "message": "path of 12 poses; ü", "solver_status": "Solve_Succeeded",
        "solver_success": True, "fallback": "shifted", "solve_time_ms": 41.25, "iterations": -17,
        "s_m": 1234.5, "lateral_offset_m": -0.75, "remaining_m": float("nan"), "speed_limit_mps": 27.78,
        "target_speed_mps": 12.0, "msi_pct": 3.0625, "path_poses": 4_000_000_000,
        "predicted_arrival_msi_pct": 7.25, "tick_due_ns": 1713_100_000_005},
    "PlannedProfile": {
        "header": _header(7, 8, "map"), "s_m": [0.0, 1.5, 3.0], "t_s": [0.0, 0.25, 0.5],
        "v_mps": [10.0, 10.5, 11.0], "a_t_mps2": [0.5, 0.25, 0.0], "a_n_mps2": [0.1, -0.2, 0.3],
        "j_mps3": [-1.0, 2.0], "h": [0.01, 0.02, 0.03], "msi_pct": [0.0, 0.001, 0.002], "cost": "adaptive",
        "success": True, "fallback": "none", "solve_time_s": 0.0425},
    "SpeedLimit": {"header": _header(9, 10, "base_link"), "percentage": True, "speed_limit": 80.0},
    "RoadSpeedLimits": {
        "header": _header(11, 12, "map"), "s_start_m": [0.0, 100.0], "s_end_m": [100.0, 250.5],
        "speed_limit_mps": [13.89, 8.33]},
}


def _full_name(cls: type) -> str:
    """Return the ROS name of an rclpy message class (``ms_speed_msgs_py/msg/SpeedCommand``)."""
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


def _build(cls: type, values: dict[str, Any]) -> tuple[Any, Any]:
    """Return the message ``values`` as an rclpy message of ``cls`` and as the rosbags message of the same type."""
    rosbags_types = M.typestore().types
    msg = cls()
    assert set(values) == set(cls.get_fields_and_field_types()), f"VALUES must set every field of {cls.__name__}"
    kwargs = {}
    for name, value in values.items():
        if isinstance(value, dict):
            value, kwargs[name] = _build(type(getattr(msg, name)), value)
        else:
            kwargs[name] = np.array(value, dtype=np.float64) if isinstance(value, list) else value
        setattr(msg, name, value)
    return msg, rosbags_types[_full_name(cls)](**kwargs)


def _as_dict(msg: Any) -> dict[str, Any]:
    """Return an rclpy message as nested dicts of plain values (sequences as lists)."""
    out = {}
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if hasattr(value, "get_fields_and_field_types"):
            value = _as_dict(value)
        elif not isinstance(value, (str, bytes, bool, int, float)):
            value = list(value)
        out[name] = value
    return out


def _same(a: Any, b: Any) -> bool:
    """Equality of nested values where NaN equals NaN."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


_SIZES = {"bool": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2, "int32": 4, "uint32": 4,
          "float32": 4, "int64": 8, "uint64": 8, "float64": 8}


def _data_mask(msgtype: str, msg: Any) -> bytes:
    """
    Return one byte per byte of the CDR of ``msg`` (rosbags): 1 where it carries data, 0 for alignment padding.

    Fast CDR (rclpy) leaves the padding uninitialised, so only the data bytes are compared.
    """
    store = M.typestore()
    mask = bytearray(b"\x01" * 4)  # the encapsulation header; alignment counts from its end

    def put(size: int, count: int = 1) -> None:
        mask.extend(b"\x00" * ((-(len(mask) - 4)) % size))
        mask.extend(b"\x01" * (size * count))

    def value(kind: Any, detail: Any, v: Any) -> None:
        if kind.name == "BASE" and detail[0] == "string":
            put(4)
            mask.extend(b"\x01" * (len(v.encode()) + 1))
        elif kind.name == "BASE":
            put(_SIZES[detail[0]])
        elif kind.name == "NAME":
            fields(detail, v)
        else:  # SEQUENCE (a length first) or ARRAY
            if kind.name == "SEQUENCE":
                put(4)
            (sub_kind, sub_detail), _ = detail
            for item in v:
                value(sub_kind, sub_detail, item)

    def fields(t: str, m: Any) -> None:
        for name, (kind, detail) in store.fielddefs[t][1]:
            value(kind, detail, getattr(m, name))

    fields(msgtype, msg)
    return bytes(mask)


def test_the_five_types_import_from_the_generated_package():
    import ms_speed_msgs_py
    import ms_speed_msgs_py.msg as msg

    # the generated package (the set-up's colcon build, in the venv), not the source folder of the same name
    assert ms_speed_msgs_py.__file__ is not None, "ms_speed_msgs_py is the source folder: is the package built?"
    assert Path(ms_speed_msgs_py.__file__).resolve().is_relative_to(Path(sys.prefix).resolve())
    assert not (ROOT / PACKAGE / "__init__.py").exists(), "the source folder must not shadow the generated package"
    store = M.typestore()
    for name in TYPES:
        cls = getattr(msg, name)
        assert _full_name(cls) == f"{PACKAGE}/msg/{name}"
        # the built types have the fields of this checkout's .msg files (the venv's build is not stale)
        fields = [f for f, _ in store.fielddefs[f"{PACKAGE}/msg/{name}"][1]]
        assert list(cls.get_fields_and_field_types()) == fields, name
    assert (msg.PlannerStatus.OK, msg.PlannerStatus.WARN, msg.PlannerStatus.ERROR) == (0, 1, 2)


def test_the_types_import_without_sourcing_anything(tmp_path):
    """A fresh process of the venv's Python, outside the checkout and with no ROS variables, imports and serialises."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "LD_LIBRARY_PATH", "PYTHONPATH",
                        "_ROS_WHEELS_BOOTSTRAP_COMPLETE", "CMAKE_PREFIX_PATH")}
    code = ("from ms_speed_msgs_py.msg import SpeedCommand, PlannedProfile, PlannerStatus, SpeedLimit, "
            "RoadSpeedLimits\n"
            "from rclpy.serialization import deserialize_message, serialize_message\n"
            "m = SpeedCommand(mode='planning', target_speed_mps=3.5)\n"
            "assert deserialize_message(serialize_message(m), SpeedCommand) == m\n"
            "import ms_speed_msgs_py; print(ms_speed_msgs_py.__file__)\n")
    run = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    assert Path(run.stdout.strip()).resolve().is_relative_to(Path(sys.prefix).resolve())


def test_msg_definitions_are_the_packages_and_the_venv_has_the_same():
    definitions = M.msg_definitions()
    assert sorted(definitions) == sorted(f"{PACKAGE}/msg/{name}" for name in TYPES)
    share = Path(sys.prefix) / "share" / PACKAGE / "msg"
    for name in TYPES:
        source = (ROOT / PACKAGE / "msg" / f"{name}.msg").read_text()
        assert definitions[f"{PACKAGE}/msg/{name}"] == source
        # what the set-up installed is this checkout's definition (rebuilt when a .msg changes)
        assert (share / f"{name}.msg").read_text() == source, f"{share} is stale: run make"


@pytest.mark.parametrize("name", TYPES)
def test_rosbags_writes_the_same_cdr_as_rclpy(name):
    from rclpy.serialization import deserialize_message, serialize_message

    import ms_speed_msgs_py.msg as msg

    cls = getattr(msg, name)
    rclpy_msg, rosbags_msg = _build(cls, VALUES[name])
    data = serialize_message(rclpy_msg)
    ours = M.serialize(rosbags_msg, _full_name(cls))
    mask = _data_mask(_full_name(cls), rosbags_msg)
    assert len(ours) == len(data) == len(mask)
    differ = [k for k in range(len(data)) if data[k] != ours[k] and mask[k]]
    assert differ == [], f"CDR of {name} differs at data bytes {differ}:\n{data.hex(' ')}\n{ours.hex(' ')}"
    assert all(b == 0 for b, m in zip(ours, mask) if not m)  # rosbags zeroes the padding
    # and each side reads the other's bytes back
    assert _same(_as_dict(deserialize_message(ours, cls)), VALUES[name])
    assert M.serialize(M.deserialize(data, _full_name(cls)), _full_name(cls)) == ours


def test_header_stamp_is_read_from_the_cdr_bytes_as_rclpy_wrote_them():
    import struct

    from nav_msgs.msg import Path as PathMsg
    from rclpy.serialization import serialize_message
    from visualization_msgs.msg import Marker, MarkerArray

    import ms_speed_msgs_py.msg as msg
    from ms_speed_planner.errors import BagError

    stamp = (1_797_000_123, 456_789_012)
    path = PathMsg()
    path.header.stamp.sec, path.header.stamp.nanosec = stamp
    path.header.frame_id = "map"
    profile = msg.PlannedProfile(s_m=[0.0, 1.0])
    profile.header.stamp.sec, profile.header.stamp.nanosec = stamp
    marker = Marker()
    marker.header.stamp.sec, marker.header.stamp.nanosec = stamp
    expected = stamp[0] * 1_000_000_000 + stamp[1]
    assert M.header_stamp_ns(serialize_message(path)) == expected
    assert M.header_stamp_ns(serialize_message(profile)) == expected
    assert M.header_stamp_ns(serialize_message(MarkerArray(markers=[marker, Marker()])),
                             in_first_element=True) == expected
    assert M.header_stamp_ns(serialize_message(MarkerArray()), in_first_element=True) is None
    assert M.header_stamp_ns(b"\x00\x00\x00\x00" + struct.pack(">iI", 5, 7)) == 5_000_000_007  # big-endian CDR
    with pytest.raises(BagError, match="not a CDR message"):
        M.header_stamp_ns(b"\x00\x07\x00\x00" + bytes(8))


def test_clock_bytes_equal_rclpys_serialisation():
    from rclpy.serialization import deserialize_message, serialize_message
    from rosgraph_msgs.msg import Clock

    from ms_speed_planner.errors import BagError

    for t_ns in (0, 1, 1_797_000_123_456_789_012, (2**31 - 1) * 1_000_000_000 + 999_999_999):
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = t_ns // 1_000_000_000, t_ns % 1_000_000_000
        assert M.clock_cdr(t_ns) == serialize_message(msg)
        back = deserialize_message(M.clock_cdr(t_ns), Clock)
        assert back.clock.sec * 1_000_000_000 + back.clock.nanosec == t_ns
    for bad in (-1, 2**31 * 1_000_000_000):
        with pytest.raises(BagError, match="outside the int32 seconds"):
            M.clock_cdr(bad)


PUBLISHER = """
import json, sys, time
import rclpy
from ms_speed_msgs_py.msg import PlannerStatus, SpeedCommand

values = json.loads(sys.argv[1])

def fill(msg, values):
    for name, value in values.items():
        if isinstance(value, dict):
            fill(getattr(msg, name), value)
        else:
            setattr(msg, name, value)
    return msg

rclpy.init()
node = rclpy.create_node("msgs_test_publisher")
outputs = [(node.create_publisher(cls, topic, 10), fill(cls(), values[cls.__name__]))
           for cls, topic in ((SpeedCommand, "test_speed_command"), (PlannerStatus, "test_planner_status"))]
deadline = time.monotonic() + 60.0
while rclpy.ok() and time.monotonic() < deadline:
    for publisher, msg in outputs:
        if publisher.get_subscription_count():
            publisher.publish(msg)
    time.sleep(0.05)
node.destroy_node()
rclpy.try_shutdown()
"""


@pytest.mark.timeout(120)
def test_speed_command_and_status_cross_processes_with_every_field(tmp_path):
    from ms_speed_msgs_py.msg import PlannerStatus, SpeedCommand

    with ros_domain(tmp_path) as domain, Peer(domain, "msgs_test_subscriber") as peer:
        commands = peer.record(SpeedCommand, "/test_speed_command")
        statuses = peer.record(PlannerStatus, "/test_planner_status")
        out = open(domain.log_dir / "publisher.txt", "w+")
        proc = subprocess.Popen([sys.executable, "-c", PUBLISHER, json.dumps(VALUES)], env=domain.env,
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            try:
                peer.wait_for(lambda: commands.messages and statuses.messages, 45.0, "both messages")
            except AssertionError:
                out.seek(0)
                raise AssertionError(f"publisher exited {proc.poll()}:\n{out.read()[-3000:]}") from None
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            out.close()
        with peer.cond:
            command, status = commands.messages[0], statuses.messages[0]
    assert isinstance(command, SpeedCommand) and isinstance(status, PlannerStatus)
    assert _same(_as_dict(command), VALUES["SpeedCommand"]), _as_dict(command)
    assert _same(_as_dict(status), VALUES["PlannerStatus"]), _as_dict(status)
    assert math.isnan(status.remaining_m) and status.level == PlannerStatus.WARN


@pytest.mark.parametrize("frame_id, points", [("map", 41), ("odom_frame", 7), ("", 0)])
def test_plan_path_and_markers_bytes_equal_rclpys_serialisation(frame_id, points):
    """The node publishes the plan's Path and markers as bytes it writes itself: rclpy's bytes, but for the padding."""
    from builtin_interfaces.msg import Time
    from nav_msgs.msg import Path as PathMsg
    from rclpy.serialization import deserialize_message, serialize_message
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker, MarkerArray

    rng = np.random.default_rng(points)
    x, y, yaw = rng.uniform(-1e4, 1e4, points), rng.uniform(-1e4, 1e4, points), rng.uniform(-4, 4, points)
    rgba = rng.uniform(0, 1, (points, 4))
    stamp = 1_797_000_123_456_789_012
    sec, nanosec = divmod(stamp, 1_000_000_000)
    path = path_msg(x, y, yaw, frame_id=frame_id, stamp=Time(sec=sec, nanosec=nanosec))
    marker = Marker(ns="strip", id=3, type=Marker.LINE_STRIP, action=Marker.ADD)
    marker.header = path.header
    marker.scale.x = 0.6
    marker.pose.orientation.w = 1.0
    marker.points = [p.pose.position for p in path.poses]
    marker.colors = [ColorRGBA(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=float(c[3])) for c in rgba]
    cases = [
        (path, PathMsg, "nav_msgs/msg/Path",
         M.path_cdr(stamp_ns=stamp, frame_id=frame_id, x_m=x, y_m=y, yaw_rad=yaw)),
        (MarkerArray(markers=[marker]), MarkerArray, "visualization_msgs/msg/MarkerArray",
         M.line_strip_markers_cdr(stamp_ns=stamp, frame_id=frame_id, ns="strip", marker_id=3, width_m=0.6,
                                  x_m=x, y_m=y, rgba=rgba)),
    ]
    for msg, cls, msgtype, ours in cases:
        data = serialize_message(msg)
        mask = _data_mask(msgtype, M.deserialize(ours, msgtype))
        assert len(ours) == len(data) == len(mask), msgtype
        differ = [k for k in range(len(data)) if data[k] != ours[k] and mask[k]]
        assert differ == [], f"{msgtype} differs at data bytes {differ}"
        assert all(b == 0 for b, m in zip(ours, mask) if not m)
        assert deserialize_message(ours, cls) == deserialize_message(data, cls)


def test_the_planned_profile_carries_the_plans_arrays_exactly():
    from types import SimpleNamespace

    from ms_speed_msgs_py.msg import PlannedProfile
    from ms_speed_planner.ros import convert

    rng = np.random.default_rng(5)
    names = ("s_m", "t_s", "v_mps", "a_t_mps2", "a_n_mps2", "h", "msi_pct")
    plan = SimpleNamespace(**{n: rng.normal(size=41) for n in names}, j_mps3=rng.normal(size=40), success=True,
                           fallback="none", solve_time_s=0.004)
    plan.h = plan.h.tolist()   # h may come as a sequence
    result = SimpleNamespace(plan=plan, plan_s0_m=1234.5, stamp_ns=7 * 10**9 + 11)
    msg = convert.profile_msg(result, frame_id="map", cost="adaptive")
    expected = PlannedProfile(s_m=(1234.5 + plan.s_m).tolist(), t_s=plan.t_s.tolist(), v_mps=plan.v_mps.tolist(),
                              a_t_mps2=plan.a_t_mps2.tolist(), a_n_mps2=plan.a_n_mps2.tolist(),
                              j_mps3=plan.j_mps3.tolist(), h=list(plan.h), msi_pct=plan.msi_pct.tolist(),
                              cost="adaptive", success=True, fallback="none", solve_time_s=0.004)
    expected.header.stamp.sec, expected.header.stamp.nanosec = 7, 11
    expected.header.frame_id = "map"
    assert msg == expected   # (their CDR bytes may differ in the alignment padding, which is not initialised)
