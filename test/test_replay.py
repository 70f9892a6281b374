"""
The bag replay harness with the real node (rclpy + Fast DDS, one ROS domain per test).

Round trip: a bag made by make-bag, replayed, gives an output bag that the independent reader
(mcap + mcap-ros2-support) decodes, with the expected topics, counts and recorded QoS.  Closed
loop: equal to the offline closed loop of the same session to 1e-9, the same twice, and within
the comfort bounds on the driven motion, on the Furka and on a motorway.  Bad inputs, a dead node,
Ctrl-C and a killed harness all end cleanly.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ms_speed_planner import interface as iface
from ms_speed_planner.config import load_config
from ms_speed_planner.core.simulation import simulate_closed_loop
from ms_speed_planner.errors import BagError, ReplayError
from ms_speed_planner.io import bag as B
from ms_speed_planner.io import messages as M
from ms_speed_planner.io.bag import read_odometry, read_paths
from ms_speed_planner.io.road_files import BUNDLED_ROUTES_DIR
from ms_speed_planner.ros.path_road import road_from_points
from ms_speed_planner.ros.replay import REPLAY_OVERRIDES, replay
from ms_speed_planner.tools.cli import DEMO_ROUTE, main
from rosutil import ros_domain

pytestmark = [pytest.mark.ros, pytest.mark.slow]

SECTION = ("--start-m", "7450", "--end-m", "7650")      # 200 m of the Furka pass with a hairpin
BAGS = Path(__file__).resolve().parent.parent / "bags"
MOTORWAY_ROUTE = BUNDLED_ROUTES_DIR / "a16_e_baiano_avellino.csv"
MOTORWAY_SECTION = ("--start-m", "14000", "--end-m", "16500")  # the first 2.5 km of bags/a16_monteforte
SHORT_BAG = BAGS / "furka_hairpins"          # 1 km, three hairpins: the replays of the fault tests
NS = 1_000_000_000


@pytest.fixture
def ros_env(tmp_path, monkeypatch):
    """This test's own ROS domain (1..101), loopback discovery and a private ROS_LOG_DIR."""
    with ros_domain(tmp_path) as domain:
        for name in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR"):
            monkeypatch.setenv(name, domain.env[name])
        monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
        yield domain


def _make(out: Path, *extra: str, section: tuple[str, ...] = SECTION, route: Path = DEMO_ROUTE) -> Path:
    assert main(["make-bag", "--route", str(route), *section, "--out", str(out), *extra]) == 0
    return out


def _decode_all(mcap_file: Path) -> dict[str, list]:
    """Every message of an MCAP file decoded by mcap + mcap-ros2-support: {topic: [(schema, t, msg), ...]}."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list] = {}
    with open(mcap_file, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((schema.name, message.log_time, msg))
    return out


def _assert_within_bounds(m: dict) -> None:
    """A summary's driven maxima keep |a| <= a_max and |j| <= j_max."""
    assert m["a_total_mps2"] <= m["a_max_mps2"] * (1 + 1e-6) and m["j_mps3"] <= m["j_max_mps3"] * (1 + 1e-9)


def _assert_stopped_at_the_end(e: dict) -> None:
    """A summary's ``end_of_road``: the vehicle stopped at the end of the path, neither short nor beyond."""
    assert e["final_speed_mps"] < 1e-9 and abs(e["final_past_end_m"]) <= 0.05, e


def _no_staging(parent: Path) -> bool:
    return not [p for p in parent.iterdir() if p.name.startswith(".") and p.name.endswith(".partial")]


def _commands(out: Path) -> list[tuple[int, float, float]]:
    msgs = _decode_all(next(out.glob("*.mcap")))[iface.COMMAND.resolved]
    return [(m.header.stamp.sec * NS + m.header.stamp.nanosec, m.target_speed_mps, m.target_acceleration_mps2)
            for _, _, m in msgs]


def _offline(bag: Path, overrides: dict | None = None, time_constant_s: float = 0.0):
    """The offline closed loop of the same session, road and start as a closed-loop replay of ``bag``."""
    cfg = load_config(None, {**(overrides or {}), **REPLAY_OVERRIDES})
    path = read_paths(bag)[0]
    road = road_from_points(np.column_stack([path.x_m, path.y_m]), cfg, source="offline")
    odom = read_odometry(bag)
    first = int(np.flatnonzero(odom.t_ns >= path.t_ns)[0])
    s0, _ = road.project(float(odom.x_m[first]), float(odom.y_m[first]))
    return simulate_closed_loop(road, cfg, start_s_m=s0, start_v_mps=abs(float(odom.v_mps[first])),
                                start_stamp_ns=int(odom.t_ns[first]), frame_id=path.frame_id,
                                time_constant_s=time_constant_s)


def test_open_loop_round_trip_read_back_independently(ros_env, tmp_path):
    bag = _make(tmp_path / "drive.mcap")                 # a plain .mcap file as input
    result = replay(bag=bag, out=tmp_path / "out", replay_speed=0.0)
    s = result.summary
    assert s["complete"] and s["mode"] == "open_loop" and s["replay"]["rejected_inputs"] == []
    assert s["replay"]["odometry_sent_ahead"] > 0           # not all awaited, and yet nothing is missing:
    msgs = _decode_all(next((tmp_path / "out").glob("*.mcap")))
    odom_in = B.read_odometry(bag)
    assert len(msgs["/odom"]) == len(odom_in) and len(msgs["/path"]) == 1
    status = [m for _, _, m in msgs[iface.STATUS.resolved]]
    assert sum(1 for m in status if m.input == "odometry") == len(odom_in)       # one status per message
    commands = msgs[iface.COMMAND.resolved]
    assert len(commands) == sum(1 for m in status if m.ticked) > 10
    for topic in iface.PER_TICK_OUTPUTS:
        assert len(msgs[topic.resolved]) == len(commands), topic.name
    profiles = msgs[iface.PLANNED_PROFILE_OUTPUT.resolved]
    assert profiles[0][0] == iface.PLANNED_PROFILE and len(profiles[0][2].v_mps) == 41
    # every output is logged at the stamp of the odometry it answers
    assert all(t == m.header.stamp.sec * NS + m.header.stamp.nanosec for _, t, m in commands)
    # the offered QoS is recorded: the path stays latched on playback
    meta = (tmp_path / "out" / "metadata.yaml").read_text()
    assert "transient_local" in meta.lower() or "durability: 1" in meta
    assert s["node"]["odometry_taken"] == len(odom_in) and s["node"]["solver_failures"] <= 2
    assert _no_staging(tmp_path)


def test_closed_loop_equals_the_offline_session_and_keeps_the_bounds(ros_env, tmp_path):
    """200 m of the Furka with a hairpin: the replay through the node is the offline closed loop, to 1e-9."""
    bag = _make(tmp_path / "drive")
    result = replay(bag=bag, out=tmp_path / "closed", closed_loop=True, replay_speed=0.0)
    s = result.summary
    assert s["complete"] and s["arrived"] and s["tracking"] == {"model": "ideal"}
    got = _commands(tmp_path / "closed")
    offline = _offline(bag)
    want = [(st.command.stamp_ns, st.command.v_mps, st.command.a_mps2) for st in offline.steps if st.command]
    assert [g[0] for g in got] == [w[0] for w in want]
    np.testing.assert_allclose(np.array([g[1:] for g in got]), np.array([w[1:] for w in want]), rtol=0, atol=1e-9)
    # half the odometry went ahead of the next tick without waiting; each has its status, as offline
    assert s["replay"]["odometry_sent_ahead"] >= len(offline.steps) // 3
    statuses = [(m.header.stamp.sec * NS + m.header.stamp.nanosec, m.mode, m.ticked) for _, _, m in
                _decode_all(next((tmp_path / "closed").glob("*.mcap")))[iface.STATUS.resolved] if m.input == "odometry"]
    assert statuses == [(st.odometry.stamp_ns, st.mode, st.command is not None) for st in offline.steps]
    m = s["driven_maxima"]
    print(f"demo closed loop: {s['travel_time_s']:.1f} s, max MSI {s['msi_max_pct']:.3f} %, driven |a| max "
          f"{m['a_total_mps2']:.4f}, |j| max {m['j_mps3']:.4f}; {s['replay']['speed_sim_s_per_wall_s']:.2f} x real "
          f"time")
    _assert_within_bounds(m)
    assert offline.max_a_total_mps2 == pytest.approx(m["a_total_mps2"], abs=1e-12)
    e = s["end_of_road"]
    assert e["final_past_end_m"] == pytest.approx(offline.final_past_end_m, abs=1e-9)
    _assert_stopped_at_the_end(e)


def test_a_lagging_vehicle_keeps_the_bounds_through_the_node(ros_env, tmp_path):
    """
    tau = 0.2 s on 1 km of Furka hairpins: the node plans from its plan while the vehicle follows within
    2 m/s.  Planned from the measured speed, the same replay drove |a| up to 16 m/s^2, with 15 solver
    failures, and stopped 11.6 m beyond the end.  The replay is the offline loop with the same lag.
    """
    result = replay(bag=SHORT_BAG, out=tmp_path / "lag", closed_loop=True, replay_speed=0.0,
                    tracking_time_constant_s=0.2)
    s = result.summary
    assert s["complete"] and s["arrived"] and s["node"]["solver_failures"] == 0
    _assert_within_bounds(s["driven_maxima"])
    assert 0.0 <= s["end_of_road"]["final_past_end_m"] <= 1.0, s["end_of_road"]
    offline = _offline(SHORT_BAG, time_constant_s=0.2)
    want = [(st.command.stamp_ns, st.command.v_mps, st.command.a_mps2) for st in offline.steps if st.command]
    got = _commands(result.out)
    assert [g[0] for g in got] == [w[0] for w in want]
    np.testing.assert_allclose(np.array([g[1:] for g in got]), np.array([w[1:] for w in want]), rtol=0, atol=1e-9)


def _children_cpus() -> list[set[int]]:
    """CPU affinity of this process's child processes (Linux /proc)."""
    out = []
    for pid in (int(p) for p in os.listdir("/proc") if p.isdigit()):
        try:
            if int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1]) == os.getpid():
                out.append(os.sched_getaffinity(pid))
        except (OSError, ValueError, IndexError):
            pass
    return out


def test_the_same_bag_replayed_twice_gives_the_same_commands(ros_env, tmp_path):
    """Once with the node and the loop on CPUs of their own (the default), once free: the same commands."""
    bag = _make(tmp_path / "drive")
    mine = os.sched_getaffinity(0)
    seen = []
    a = replay(bag=bag, out=tmp_path / "a", closed_loop=True, replay_speed=0.0,
               progress=lambda *_: seen.append((os.sched_getaffinity(0), _children_cpus())))
    b = replay(bag=bag, out=tmp_path / "b", closed_loop=True, replay_speed=0.0, pin_cpus=False)
    ca, cb = _commands(a.out), _commands(b.out)
    assert len(ca) > 50 and ca == cb
    assert os.sched_getaffinity(0) == mine
    if len(mine) >= 2:
        assert seen and all(loop == mine - {max(mine)} and nodes == [{max(mine)}] for loop, nodes in seen), seen


def test_motorway_closed_loop_keeps_the_bounds(ros_env, tmp_path):
    bag = _make(tmp_path / "a16", section=MOTORWAY_SECTION, route=MOTORWAY_ROUTE)
    result = replay(bag=bag, out=tmp_path / "mw", closed_loop=True, replay_speed=0.0)
    m = result.summary["driven_maxima"]
    assert result.summary["arrived"]
    _assert_within_bounds(m)
    _assert_stopped_at_the_end(result.summary["end_of_road"])


def test_bad_inputs_fail_cleanly_and_nan_odometry_is_reported(ros_env, tmp_path, capsys):
    bag = _make(tmp_path / "drive")

    def fails(args, expected):
        assert main(["replay", *args]) == 2
        err = capsys.readouterr().err
        assert expected in err, err

    existing = tmp_path / "existing"
    existing.mkdir()
    fails(["--bag", str(bag), "--out", str(existing)], "already exists")
    fails(["--bag", str(bag), "--out", str(tmp_path / "o1"), "--odom-topic", "/nope"],
          "no topic /nope (the bag has: /path (nav_msgs/msg/Path), /odom (nav_msgs/msg/Odometry))")
    fails(["--bag", str(bag), "--out", str(tmp_path / "o2"), "--odom-topic", "/path"],
          "--path-topic and --odom-topic are both /path")
    fails(["--bag", str(tmp_path / "missing"), "--out", str(tmp_path / "o3")], "no such bag")
    cut = tmp_path / "cut.mcap"
    data = (bag / "drive.mcap").read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    fails(["--bag", str(cut), "--out", str(tmp_path / "o4")], "cut.mcap: not a readable bag")
    fails(["--bag", str(bag), "--out", str(tmp_path / "o5"), "--param", "rate_hz:=0.0"], "rate_hz")
    assert not any((tmp_path / f"o{k}").exists() for k in range(1, 6))
    with pytest.raises(BagError, match="expected nav_msgs/msg/Odometry"):
        replay(bag=bag, out=tmp_path / "o8", odom_topic="/path")
    # one NaN odometry message: the node rejects it, the summary names its topic and time
    odom = B.read_odometry(bag)
    path = B.read_paths(bag)[0]
    nan_bag = tmp_path / "nan"
    with B.BagWriter(nan_bag) as w:
        w.add_topic("/path", iface.PATH)
        w.add_topic("/odom", iface.ODOMETRY)
        w.write_msg("/path", path.t_ns, M.path_message(stamp_ns=path.t_ns, frame_id="map", x_m=path.x_m,
                                                       y_m=path.y_m, yaw_rad=path.yaw_rad))
        for k in range(len(odom)):
            msg = odom.message(k)
            if k == 30:
                msg.twist.twist.linear.x = float("nan")
            w.write_msg("/odom", int(odom.t_ns[k]), msg)
    result = replay(bag=nan_bag, out=tmp_path / "nan_out", replay_speed=0.0)
    bad = result.summary["replay"]["non_finite_odometry_in_bag"]
    assert len(bad) == 1 and bad[0].startswith("/odom at 1.500 s") and "twist.linear.x" in bad[0]
    assert any("NaN" in r for r in result.summary["replay"]["rejected_inputs"])
    assert _no_staging(tmp_path)


def test_a_replay_that_cannot_be_evaluated_is_kept_and_a_bag_from_time_0_is_refused(ros_env, tmp_path, capsys):
    bag = _make(tmp_path / "drive")
    odom, path = B.read_odometry(bag), B.read_paths(bag)[0]

    def write(out: Path, count: int, shift_ns: int = 0) -> Path:
        with B.BagWriter(out) as w:
            w.add_topic("/path", iface.PATH)
            w.add_topic("/odom", iface.ODOMETRY)
            w.write_msg("/path", path.t_ns - shift_ns, M.path_message(stamp_ns=path.t_ns, frame_id="map",
                                                                    x_m=path.x_m, y_m=path.y_m, yaw_rad=path.yaw_rad))
            for k in range(count):
                w.write_msg("/odom", int(odom.t_ns[k]) - shift_ns, odom.message(k))
        return out

    short = write(tmp_path / "short", 3)                 # two odometry messages after the Path: nothing to show
    assert main(["replay", "--bag", str(short), "--out", str(tmp_path / "short_out"), "--replay-speed", "0",
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "short_out: the replay ran but cannot be evaluated" in err and ".partial" not in err, err
    summary = json.loads((tmp_path / "short_out" / "summary.json").read_text())
    assert summary["complete"] and "analysis_error" in summary
    zero = write(tmp_path / "zero", len(odom), shift_ns=min(path.t_ns, int(odom.t_ns[0])))
    with pytest.raises(BagError, match="after time 0"):
        replay(bag=zero, out=tmp_path / "zero_out")
    with pytest.raises(BagError, match="is the input"):
        replay(bag=bag, out=bag, force=True)
    assert len(B.read_odometry(bag)) == len(odom) and _no_staging(tmp_path)


def test_a_dead_node_is_named_and_the_bag_is_kept_incomplete(ros_env, tmp_path):
    """The node killed mid-replay: a ReplayError naming it; the output is closed and marked incomplete."""
    import threading

    out = tmp_path / "dead"

    def killer():
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            kids = subprocess.run(["pgrep", "-P", str(os.getpid())], capture_output=True, text=True).stdout.split()
            logs = list(tmp_path.glob(".dead.*.partial/dead/node.log"))
            if kids and logs and "new path" in logs[0].read_text(errors="replace"):
                time.sleep(2.0)
                for p in kids:
                    os.kill(int(p), signal.SIGKILL)
                return
            time.sleep(0.2)

    t = threading.Thread(target=killer, daemon=True)
    t.start()
    with pytest.raises(ReplayError, match="speed_planner_node .* exited with code -9") as info:
        replay(bag=SHORT_BAG, out=out, closed_loop=True, replay_speed=0.0)
    assert "marked incomplete" in str(info.value)
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False and "exited" in s["error"]
    assert B.bag_info(out).message_count > 0
    assert _no_staging(tmp_path)


def test_ctrl_c_leaves_a_closed_readable_bag_and_kill_9_leaves_no_node(ros_env, tmp_path):
    out = tmp_path / "partial"
    cmd = [sys.executable, "-m", "ms_speed_planner.tools.cli", "replay", "--bag", str(SHORT_BAG), "--out", str(out),
           "--closed-loop", "--replay-speed", "1.0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:      # until the node plans (its start-up time varies with the load)
        logs = list(tmp_path.glob(".partial.*.partial/partial/node.log"))
        if logs and "new path" in logs[0].read_text(errors="replace"):
            break
        time.sleep(0.2)
    time.sleep(3.0)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "interrupted; the replay so far is in" in stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] is True and s["complete"] is False
    msgs = _decode_all(next(out.glob("*.mcap")))
    assert len(msgs.get(iface.COMMAND.resolved, [])) >= 5, (s.get("message_counts"), stderr[-2000:])
    assert _no_staging(tmp_path)
    # SIGKILL of the harness: its node goes too (parent-death signal and pid watchdog)
    cmd = [sys.executable, "-m", "ms_speed_planner.tools.cli", "replay", "--bag", str(SHORT_BAG), "--out",
           str(tmp_path / "killed"), "--closed-loop", "--replay-speed", "1.0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 40.0
    child = None
    while time.monotonic() < deadline and child is None:
        kids = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
        child = int(kids[0]) if kids else None
        time.sleep(0.2)
    assert child is not None
    time.sleep(3.0)
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and _alive(child):
        time.sleep(0.2)
    assert not _alive(child), "the node outlived its harness"


def _alive(pid: int) -> bool:
    status = Path(f"/proc/{pid}/status")
    try:
        return "zombie" not in status.read_text()
    except OSError:
        return False


def test_the_demo_tells_the_story(ros_env, tmp_path, capsys):
    """make demo: the planner is not slower than the recorded drive and its passengers are less sick."""
    assert main(["demo", "--out", str(tmp_path / "demo"), "--quiet"]) == 0
    out = capsys.readouterr().out
    verdict = next(line for line in out.splitlines() if line.startswith("planner: "))
    s = json.loads((tmp_path / "demo" / "summary.json").read_text())
    c = s["comparison"]
    print(verdict)
    assert "against recorded drive" in verdict
    assert c["travel_time_planned_s"] <= c["travel_time_recorded_s"]
    assert c["msi_max_planned_pct"] < c["msi_max_recorded_pct"]
    assert s["parameters"]["cost"] == "ms" and (tmp_path / "demo" / "replay.png").is_file()
    m = s["driven_maxima"]  # the 4 km of the Furka climb: the driven motion keeps the bounds
    _assert_within_bounds(m)
    _assert_stopped_at_the_end(s["end_of_road"])
    assert "end: the vehicle stopped" in out
