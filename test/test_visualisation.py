"""
The viewer configs (RViz, Foxglove) and the replay pictures of ms_speed_planner.io.visualisation.

- config/speed_planner.rviz parses as YAML in RViz2's layout, uses rviz_default_plugins displays,
  and every topic it names is one of the node's (ms_speed_planner.interface) with the type its
  display draws, subscribed with a QoS that can match the node's publisher;
- config/speed_planner.foxglove.json parses as a Foxglove layout (configById + a layout tree of
  its panels), and every topic and message path of its 3D and Plot panels exists in the interface
  and in the message definitions;
- the figures are drawn from a small bag with the node's topics (synthetic plans), and the
  committed PNGs of docs/visualisation.md stay small.
"""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest
import yaml

from conftest import ROOT
from ms_speed_planner import interface as iface
from ms_speed_planner.io import visualisation as vis
from ms_speed_planner.io.bag import BagWriter
from ms_speed_planner.io.messages import NS, odometry_message, path_message, typestore

pytestmark = pytest.mark.unit

RVIZ = ROOT / "config" / "speed_planner.rviz"
FOXGLOVE = ROOT / "config" / "speed_planner.foxglove.json"
DOC = ROOT / "docs" / "visualisation.md"
MAX_PNG_BYTES = 150_000
TOPICS = {t.resolved: t for t in iface.INPUTS + iface.OUTPUTS}
SHOWN = {iface.DEFAULT_PATH_TOPIC, iface.PLANNED_PATH.resolved, iface.PLANNED_SPEED_MARKERS.resolved}
# RViz display class -> the message type it subscribes to
RVIZ_TYPES = {"rviz_default_plugins/Path": iface.PATH, "rviz_default_plugins/MarkerArray": iface.MARKERS,
              "rviz_default_plugins/Odometry": iface.ODOMETRY}
RVIZ_NO_TOPIC = {"rviz_default_plugins/Grid"}
RVIZ_QOS = {"Reliability Policy": {"Reliable", "Best Effort", "System Default"},
            "Durability Policy": {"Volatile", "Transient Local", "System Default"},
            "History Policy": {"Keep Last", "Keep All", "System Default"}}
# Foxglove 3D panel: the message types it draws
FOXGLOVE_3D_TYPES = {iface.PATH, iface.MARKERS, iface.ODOMETRY}


def _displays(displays):
    for d in displays:
        if d.get("Class") == "rviz_common/Group":
            yield from _displays(d.get("Displays", []))
        else:
            yield d


def test_topics_shown_are_the_nodes():
    assert SHOWN <= set(TOPICS)
    assert TOPICS[iface.DEFAULT_PATH_TOPIC] is iface.PATH_INPUT


def test_rviz_config():
    config = yaml.safe_load(RVIZ.read_text())
    manager = config["Visualization Manager"]
    assert manager["Global Options"]["Fixed Frame"] == "map"
    assert manager["Views"]["Current"]["Class"] == "rviz_default_plugins/TopDownOrtho"
    assert {p["Class"] for p in config["Panels"]} >= {"rviz_common/Displays"}
    seen = {}
    for display in _displays(manager["Displays"]):
        cls = display["Class"]
        assert cls.startswith("rviz_default_plugins/"), cls
        if cls in RVIZ_NO_TOPIC:
            continue
        assert cls in RVIZ_TYPES, f"display {cls} is not checked here"
        qos = display["Topic"]
        topic = qos["Value"]
        assert topic in TOPICS, f"RViz shows {topic}, which the node neither publishes nor subscribes to"
        assert TOPICS[topic].msgtype == RVIZ_TYPES[cls], f"{topic}: {cls} draws {RVIZ_TYPES[cls]}"
        for policy, allowed in RVIZ_QOS.items():
            assert qos[policy] in allowed, f"{topic}: {policy} {qos[policy]!r}"
        assert isinstance(qos["Depth"], int) and qos["Depth"] >= 1
        if TOPICS[topic] in iface.OUTPUTS:   # the node publishes reliable + volatile (ros/node.py)
            assert qos["Durability Policy"] == "Volatile", f"{topic}: transient local never matches the node"
        seen[topic] = display
    assert SHOWN <= set(seen)
    assert seen[iface.DEFAULT_ODOM_TOPIC]["Topic"]["Reliability Policy"] == "Best Effort"
    markers = seen[iface.PLANNED_SPEED_MARKERS.resolved]
    assert markers["Namespaces"] == {"planned_speed": True}


def _message_fields(msgtype: str) -> set[str]:
    """Return the field names of a message type of the typestore (Jazzy's and the package's messages)."""
    return {f.name for f in dataclasses.fields(typestore().types[msgtype])}


def _check_message_path(path: str) -> tuple[str, str]:
    """Check a Foxglove message path ``/topic.field[...]`` against the interface; return (topic, field)."""
    match = re.fullmatch(r"(/[\w/]+)\.(\w+)(\[:?\])?", path)
    assert match, f"unexpected message path {path!r}"
    topic, field, _ = match.groups()
    assert topic in TOPICS, f"Foxglove plots {topic}, which is not a topic of the node"
    fields = _message_fields(TOPICS[topic].msgtype)
    assert field in fields, f"{TOPICS[topic].msgtype} has no field {field}"
    return topic, field


def _panel_ids(node):
    if isinstance(node, str):
        yield node
    elif isinstance(node, dict):
        yield from _panel_ids(node["first"])
        yield from _panel_ids(node["second"])
        assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100


def test_foxglove_layout():
    layout = json.loads(FOXGLOVE.read_text())
    assert set(layout) >= {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"}
    panels = layout["configById"]
    assert sorted(_panel_ids(layout["layout"])) == sorted(panels)
    kinds = {pid.split("!")[0] for pid in panels}
    assert kinds >= {"3D", "Plot"}

    three_d = [cfg for pid, cfg in panels.items() if pid.startswith("3D!")]
    assert len(three_d) == 1
    topics = three_d[0]["topics"]
    assert SHOWN <= set(topics)
    for topic, settings in topics.items():
        assert topic in TOPICS and TOPICS[topic].msgtype in FOXGLOVE_3D_TYPES, topic
        assert settings["visible"] is True
    assert three_d[0]["followMode"] in ("follow-pose", "follow-position", "follow-none")

    plotted = set()
    for pid, cfg in panels.items():
        if not pid.startswith("Plot!"):
            continue
        assert cfg["xAxisVal"] in ("timestamp", "index", "custom", "currentCustom")
        for series in cfg["paths"] + ([cfg["xAxisPath"]] if "xAxisPath" in cfg else []):
            topic, field = _check_message_path(series["value"])
            method = series.get("timestampMethod", "receiveTime")
            assert method in ("receiveTime", "headerStamp")
            if method == "headerStamp":
                assert "header" in _message_fields(TOPICS[topic].msgtype), f"{topic} has no header"
            if series["enabled"]:
                plotted.add(f"{topic}.{field}")
    assert plotted & {f"{iface.TARGET_SPEED.resolved}.data", f"{iface.COMMAND.resolved}.target_speed_mps"}
    assert f"{iface.MSI.resolved}.data" in plotted
    for pid, cfg in panels.items():
        if pid.startswith("DiagnosticSummary!"):
            assert TOPICS[cfg["topicToRender"]] is iface.DIAGNOSTICS_OUTPUT


def _small_replay_bag(path, *, plans: int = 6):
    """A bag with the node's topics: a 200-m S-bend, a vehicle on it and synthetic plans (1 Hz)."""
    T = typestore().types
    s = np.linspace(0.0, 200.0, 81)
    x, y = s, 20.0 * np.sin(s / 40.0)
    yaw = np.arctan2(np.gradient(y), np.gradient(x))
    t0 = 1_700_000_000 * NS
    with BagWriter(path) as w:
        for topic in (iface.DEFAULT_PATH_TOPIC, iface.DEFAULT_ODOM_TOPIC, iface.PLANNED_PATH.resolved,
                      iface.PLANNED_PROFILE_OUTPUT.resolved, iface.TARGET_SPEED.resolved, iface.MSI.resolved,
                      iface.STATUS.resolved):
            w.add_topic(topic, TOPICS[topic].msgtype)
        w.write_msg(iface.DEFAULT_PATH_TOPIC, t0, path_message(stamp_ns=t0, frame_id="map", x_m=x, y_m=y, yaw_rad=yaw))
        for k in range(plans):
            t = t0 + k * NS
            i0 = 8 * k
            w.write_msg(iface.DEFAULT_ODOM_TOPIC, t, odometry_message(
                stamp_ns=t, frame_id="map", child_frame_id="base_link", x_m=float(x[i0]), y_m=float(y[i0]),
                yaw_rad=float(yaw[i0]), v_mps=10.0, yaw_rate_radps=0.0))
            n = 21
            idx = np.arange(i0, i0 + n)
            idx = idx[idx < s.size]
            v = np.linspace(8.0, 14.0, idx.size)
            header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t // NS, nanosec=t % NS),
                                              frame_id="map")
            w.write_msg(iface.PLANNED_PATH.resolved, t, path_message(stamp_ns=t, frame_id="map", x_m=x[idx], y_m=y[idx],
                                                                     yaw_rad=yaw[idx]))
            zeros = np.zeros(idx.size)
            w.write_msg(iface.PLANNED_PROFILE_OUTPUT.resolved, t, T[iface.PLANNED_PROFILE](
                header=header, s_m=s[idx], t_s=np.cumsum(np.r_[0.0, np.diff(s[idx]) / v[1:]]), v_mps=v,
                a_t_mps2=zeros, a_n_mps2=zeros, j_mps3=zeros[:-1], h=zeros, msi_pct=zeros, cost="ms", success=True,
                fallback="none", solve_time_s=0.01))
            w.write_msg(iface.TARGET_SPEED.resolved, t, T[iface.FLOAT64](data=float(v[1])))
            w.write_msg(iface.MSI.resolved, t, T[iface.FLOAT64](data=0.01 * k))
            w.write_msg(iface.STATUS.resolved, t, T[iface.PLANNER_STATUS](
                header=header, level=0, input="odometry", accepted=True, ticked=True, mode="planning", message="",
                solver_status="Solve_Succeeded", solver_success=True, fallback="none", solve_time_ms=10.0,
                iterations=5, s_m=float(s[i0]), lateral_offset_m=0.0, remaining_m=float(200.0 - s[i0]),
                speed_limit_mps=20.0, target_speed_mps=float(v[1]), msi_pct=0.01 * k, path_poses=81,
                    predicted_arrival_msi_pct=float("nan"), tick_due_ns=t + NS // 10 - NS // 1000))
    return path


def test_read_replay_pairs_paths_with_profiles(tmp_path):
    bag = _small_replay_bag(tmp_path / "bag")
    view = vis.read_replay(bag)
    assert view.path is not None and view.path.x_m.size == 81
    assert len(view.plans) == 6
    assert [p.t_s for p in view.plans] == pytest.approx([0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    assert all(p.x_m.size == p.v_mps.size == 21 for p in view.plans)
    assert view.target_mps.size == view.msi_pct.size == view.limit_mps.size == view.vehicle_v_mps.size == 6
    assert view.msi_pct[-1] == pytest.approx(0.05) and set(view.limit_mps) == {20.0}
    chosen = vis.pick_plans(view, 3)
    assert [p.t_s for p in chosen] == pytest.approx([0.0, 2.0, 5.0])
    assert vis.pick_plans(view, 100) == view.plans


def test_draw_writes_small_pngs(tmp_path):
    bag = _small_replay_bag(tmp_path / "bag")
    files = vis.draw(bag, tmp_path / "out", instants=3)
    for png in files.values():
        data = png.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and 5_000 < len(data) < MAX_PNG_BYTES


def test_command_line(tmp_path, capsys):
    bag = _small_replay_bag(tmp_path / "bag", plans=2)
    assert vis.main([str(bag), str(tmp_path / "out"), "--instants", "2", "--v-max-mps", "36.11"]) == 0
    assert (tmp_path / "out" / "top_view.png").is_file() and (tmp_path / "out" / "time_plots.png").is_file()
    assert vis.main([str(tmp_path / "no_such_bag"), str(tmp_path / "out2")]) == 1
    assert "no such bag" in capsys.readouterr().err


def test_a_bag_without_plans_still_draws(tmp_path):
    """An open-loop input bag (make-bag) has only /path and /odom: the road and empty plots."""
    bag = _small_replay_bag(tmp_path / "bag", plans=0)
    view = vis.read_replay(bag)
    assert view.plans == [] and view.path is not None
    files = vis.draw(bag, tmp_path / "out")
    assert all(p.stat().st_size > 0 for p in files.values())


def test_documented_pictures_are_small_and_embedded():
    text = DOC.read_text()
    pngs = sorted((ROOT / "docs" / "visualisation").glob("*.png"))
    assert {p.name for p in pngs} >= {"top_view.png", "time_plots.png"}
    for png in pngs:
        assert png.stat().st_size < MAX_PNG_BYTES, f"{png.name}: {png.stat().st_size} bytes"
        assert f"visualisation/{png.name}" in text, f"{png.name} is not shown in docs/visualisation.md"
    assert "python -m ms_speed_planner.io.visualisation" in text
