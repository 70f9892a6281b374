"""The pure core stays pure: only the ROS adapters import rclpy or message types."""

from __future__ import annotations

import re

from conftest import ROOT

ROS_ADAPTERS = {"node.py", "replay.py"}
ROS_IMPORT = re.compile(r"^\s*(import rclpy|from rclpy|from \w+_msgs\.msg import|import \w+_msgs\b)", re.M)


def test_only_the_ros_adapters_import_rclpy_or_messages():
    offenders = [p.name for p in sorted((ROOT / "ms_speed_planner").glob("*.py"))
                 if p.name not in ROS_ADAPTERS and ROS_IMPORT.search(p.read_text())]
    offenders += [p.name for p in (ROOT / "ms_speed_msgs_py").glob("*.py") if ROS_IMPORT.search(p.read_text())]
    assert offenders == []
    assert all(ROS_IMPORT.search((ROOT / "ms_speed_planner" / name).read_text()) for name in ROS_ADAPTERS)
