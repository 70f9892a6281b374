"""
Bags without ROS: make-bag and its human-like driver, reading (MCAP, SQLite3, plain .mcap), the
independent mcap reader, bad inputs, the planned-profile conversion, atomic outputs and the
closed-loop vehicle model.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from ms_speed_planner import interface as iface
from ms_speed_planner.io import analysis as A, atomic, messages as M
from ms_speed_planner.io import bag as B
from ms_speed_planner.tools import make_bag as MB
from ms_speed_planner.tools.cli import DEMO_BAG, DEMO_ROUTE, DEMO_SECTION_M, main
from ms_speed_planner.core.driver import human_drive
from ms_speed_planner.core.tracking import HOLD_SPEED_MPS, TrackingVehicle
from ms_speed_planner.errors import BagError, InputError
from ms_speed_planner.core.road import Road
from ms_speed_planner.io.road_files import load_road

pytestmark = pytest.mark.timeout(120)

ROUTE = DEMO_ROUTE
SECTION = ("--start-m", "7450", "--end-m", "7650")   # 200 m with a hairpin


@pytest.fixture(scope="module")
def road() -> Road:
    return load_road(ROUTE).slice(7450.0, 7650.0)


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> dict[str, Path]:
    """The same drive made by the CLI as a rosbag2 MCAP directory, a SQLite3 one and a plain .mcap."""
    base = tmp_path_factory.mktemp("bags")
    out = {"mcap": base / "drive", "sqlite3": base / "drive_db", "file": base / "drive.mcap"}
    for kind, path in out.items():
        args = ["make-bag", "--route", str(ROUTE), *SECTION, "--out", str(path)]
        if kind == "sqlite3":
            args += ["--storage", "sqlite3"]
        assert main(args) == 0
    return out


def _mcap_counts(path: Path) -> dict[str, tuple[str, int]]:
    """Decode every message with the independent reader (mcap + mcap-ros2-support)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    counts: dict[str, list] = {}
    with open(path, "rb") as fh:
        for schema, channel, _, msg in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            entry = counts.setdefault(channel.topic, [schema.name, 0])
            entry[1] += 1
            assert msg is not None
    return {k: (v[0], v[1]) for k, v in counts.items()}


# --- the human-like driver ---------------------------------------------------------------------------

def test_human_drive_is_comfortable_and_from_rest_to_rest(road):
    d = human_drive(road, a_lat_max_mps2=2.0, v_max_mps=20.0, a_accel_mps2=1.0, a_decel_mps2=1.5)
    assert np.allclose(np.diff(d.t_s), 0.05)
    assert d.v_mps[0] == 0.0 and d.v_mps[-1] == 0.0
    assert d.s_m[0] == 0.0 and d.s_m[-1] == pytest.approx(road.length_m)
    assert np.all(np.diff(d.s_m) >= -1e-9)
    assert d.v_mps.max() <= 20.0 + 1e-6
    assert np.abs(d.a_n_mps2).max() <= 2.0 * 1.03          # comfort bound (sampling tolerance)
    assert d.a_t_mps2.max() <= 1.0 + 1e-6 and d.a_t_mps2.min() >= -1.5 - 1e-6
    # the speed is the derivative of the distance
    assert np.allclose(np.gradient(d.s_m, d.t_s), d.v_mps, atol=0.05)
    # rests of 1 s before and 2 s after
    assert np.all(d.v_mps[d.t_s < 1.0] == 0.0) and np.all(d.v_mps[d.t_s > d.t_s[-1] - 2.0 + 1e-9] == 0.0)


def test_human_drive_rejects_bad_bounds(road):
    with pytest.raises(InputError, match="a_lat_max_mps2"):
        human_drive(road, a_lat_max_mps2=0.0)


# --- make-bag and reading it back ---------------------------------------------------------------------

def test_make_bag_contents(made, road):
    info = B.bag_info(made["mcap"])
    assert info.storage == "mcap" and info.layout == "rosbag2"
    assert {k: (t.msgtype, t.count) for k, t in info.topics.items()} == {
        "/path": (iface.PATH, 1), "/odom": (iface.ODOMETRY, info.topics["/odom"].count)}
    assert (made["mcap"] / "metadata.yaml").is_file()
    paths = B.read_paths(made["mcap"])
    assert len(paths) == 1 and paths[0].frame_id == "map"
    assert paths[0].t_ns == info.start_ns == int(MB.DEFAULT_START_TIME_S * 1e9)
    assert len(paths[0].x_m) == math.ceil(road.length_m / 2.0) + 1
    odom = B.read_odometry(made["mcap"])
    drive = human_drive(road)
    assert len(odom) == drive.t_s.size
    assert np.allclose(odom.t_s, drive.t_s, atol=1e-9)
    assert np.array_equal(odom.t_ns, odom.stamp_ns)
    assert np.allclose(odom.v_mps, drive.v_mps) and np.allclose(odom.yaw_rate_radps, drive.v_mps * drive.curvature_1pm)
    assert np.allclose(odom.x_m, drive.x_m) and np.allclose(odom.y_m, drive.y_m)
    assert np.allclose(np.cos(odom.yaw_rad - drive.heading_rad), 1.0)
    assert odom.frame_id == "map" and odom.child_frame_id == "base_link"
    # 20 Hz
    assert np.allclose(np.diff(odom.t_ns), 50_000_000)


def test_sqlite3_and_plain_mcap_read_like_the_mcap_directory(made):
    ref = B.read_odometry(made["mcap"])
    for kind in ("sqlite3", "file"):
        info = B.bag_info(made[kind])
        assert info.storage == ("sqlite3" if kind == "sqlite3" else "mcap")
        assert info.layout == ("file" if kind == "file" else "rosbag2")
        assert {k: t.count for k, t in info.topics.items()} == {"/path": 1, "/odom": len(ref)}
        odom = B.read_odometry(made[kind])
        assert np.array_equal(odom.t_ns, ref.t_ns) and np.array_equal(odom.v_mps, ref.v_mps)
        assert np.array_equal(B.read_paths(made[kind])[0].x_m, B.read_paths(made["mcap"])[0].x_m)
    assert made["file"].is_file()
    assert not [p for p in made["file"].parent.iterdir() if p.name.startswith(".")]   # no staging left


def test_independent_reader_decodes_the_made_bag(made):
    n = len(B.read_odometry(made["mcap"]))
    for path in (made["mcap"] / "drive.mcap", made["file"]):
        assert _mcap_counts(path) == {"/path": (iface.PATH, 1), "/odom": (iface.ODOMETRY, n)}


def test_make_bag_is_reproducible(made, tmp_path):
    again = tmp_path / "again"
    assert main(["make-bag", "--route", str(ROUTE), *SECTION, "--out", str(again)]) == 0
    def messages(path):
        return list(B.iter_messages(path, topics=["/path", "/odom"]))

    assert messages(again) == messages(made["mcap"])


def test_make_bag_repeats_the_path(tmp_path):
    out = tmp_path / "rep"
    assert main(["make-bag", "--route", str(ROUTE), *SECTION, "--out", str(out), "--path-period-s", "5",
                 "--path-topic", "/route", "--odom-topic", "/vehicle/odom"]) == 0
    paths = B.read_paths(out, topic="/route")
    assert len(paths) > 3
    assert np.allclose(np.diff([p.t_ns for p in paths]), 5e9)
    assert len(B.read_odometry(out, topic="/vehicle/odom")) > 0


def test_make_bag_refuses_an_existing_output(made, capsys):
    before = sorted(made["mcap"].iterdir())
    assert main(["make-bag", "--route", str(ROUTE), "--out", str(made["mcap"])]) == 2
    assert "already exists" in capsys.readouterr().err
    assert sorted(made["mcap"].iterdir()) == before


def test_bundled_bags_are_small_and_readable():
    bags_dir = DEMO_BAG.parent
    total = sum(f.stat().st_size for f in bags_dir.rglob("*") if f.is_file())
    assert total < 3 * 2**20
    assert (bags_dir / "README.md").is_file()
    for d in sorted(p for p in bags_dir.iterdir() if p.is_dir()):
        info = B.bag_info(d)
        B.require_topics(info, {"/path": iface.PATH, "/odom": iface.ODOMETRY})
    # the demo bag is (still, up to changes of the road fit) what make-bag gives for its section
    info = B.bag_info(DEMO_BAG)
    road = load_road(DEMO_ROUTE).slice(*DEMO_SECTION_M)
    assert info.topics["/odom"].count == pytest.approx(human_drive(road).t_s.size, rel=0.05)


# --- bad inputs -------------------------------------------------------------------------------------

def test_unreadable_and_truncated_bags(made, tmp_path):
    with pytest.raises(BagError, match="no such bag"):
        B.bag_info(tmp_path / "missing")
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(BagError, match="no metadata.yaml"):
        B.bag_info(tmp_path / "empty_dir")
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(os.urandom(5000))
    with pytest.raises(BagError, match="garbage.mcap: not a readable bag"):
        B.bag_info(garbage)
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    with pytest.raises(BagError, match="not a bag"):
        B.bag_info(text)
    cut = tmp_path / "cut.mcap"
    data = made["file"].read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match="cut.mcap"):
        list(B.iter_messages(cut, topics=["/odom"]))
    # a truncated rosbag2 SQLite3 directory
    db_dir = tmp_path / "db"
    db_dir.mkdir()
    (db_dir / "metadata.yaml").write_text((made["sqlite3"] / "metadata.yaml").read_text())
    db = (made["sqlite3"] / "drive_db.db3").read_bytes()
    (db_dir / "drive_db.db3").write_bytes(db[: len(db) // 3])
    with pytest.raises(BagError, match="db"):
        list(B.iter_messages(db_dir, topics=["/odom"]))


def test_missing_topic_and_wrong_type(made, tmp_path):
    info = B.bag_info(made["mcap"])
    with pytest.raises(BagError, match=r"no topic /nope \(the bag has: /path \(nav_msgs/msg/Path\), /odom"):
        B.require_topics(info, {"/nope": iface.ODOMETRY})
    with pytest.raises(BagError, match="topic /path has messages of type nav_msgs/msg/Path, expected "
                                      "nav_msgs/msg/Odometry"):
        B.require_topics(info, {"/path": iface.ODOMETRY})
    wrong = tmp_path / "wrong"
    with B.BagWriter(wrong) as w:
        w.add_topic("/odom", iface.FLOAT64)
        w.write_msg("/odom", 1, M.typestore().types[iface.FLOAT64](data=1.0))
    with pytest.raises(BagError, match="std_msgs/msg/Float64, expected nav_msgs/msg/Odometry"):
        B.read_odometry(wrong)



def test_a_status_of_another_version_is_a_clear_error(tmp_path):
    """A replay recorded before PlannerStatus had tick_due_ns: its 8 bytes missing, a BagError that says so."""
    T = M.typestore().types
    stamp = T["builtin_interfaces/msg/Time"](sec=1, nanosec=0)
    status = T[iface.PLANNER_STATUS](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="map"), level=0, input="odometry", accepted=True,
        ticked=False, mode="planning", message="", solver_status="", solver_success=False, fallback="",
        solve_time_ms=math.nan, iterations=0, s_m=0.0, lateral_offset_m=0.0, remaining_m=1.0,
        speed_limit_mps=1.0, target_speed_mps=math.nan, msi_pct=0.0, path_poses=2,
        predicted_arrival_msi_pct=math.nan, tick_due_ns=0)
    data = M.serialize(status, iface.PLANNER_STATUS)
    bag = tmp_path / "old"
    with B.BagWriter(bag) as w:
        w.add_topic(iface.STATUS.resolved, iface.PLANNER_STATUS)
        w.write(iface.STATUS.resolved, 1, data)
        w.write(iface.STATUS.resolved, 2, data[:-8])
    with pytest.raises(BagError, match="cannot decode.*another version of ms_speed_planner.*replay its input bag"):
        A.read_statuses(bag)


# --- outputs ----------------------------------------------------------------------------------------

def test_staged_output_is_all_or_nothing(tmp_path):
    dest = tmp_path / "out"
    with pytest.raises(RuntimeError):
        with atomic.StagedOutput(dest, error=BagError) as staged:
            staged.path.mkdir()
            (staged.path / "half").write_text("x")
            raise RuntimeError("boom")
    assert not dest.exists() and list(tmp_path.iterdir()) == []
    with atomic.StagedOutput(dest, error=BagError) as staged:
        staged.path.mkdir()
        (staged.path / "whole").write_text("x")
        staged.commit()
    assert (dest / "whole").read_text() == "x" and list(tmp_path.iterdir()) == [dest]
    with pytest.raises(BagError, match="already exists"):
        atomic.StagedOutput(dest, error=BagError)


def test_driven_motion_evaluates_the_trip(made):
    odom = B.read_odometry(made["mcap"])
    m = A.driven_motion(odom)
    d = human_drive(load_road(ROUTE).slice(7450.0, 7650.0))
    moving = d.t_s[d.v_mps > A.STOP_SPEED_MPS]
    assert m.departure_s == pytest.approx(moving[0] - 0.05) and m.arrival_s == pytest.approx(moving[-1] + 0.05)
    assert m.arrived and m.travel_time_s == pytest.approx(moving[-1] - moving[0] + 0.1)
    assert m.s_m[-1] == pytest.approx(200.0, rel=0.01)
    assert m.evaluation.t_s[0] == m.departure_s and m.evaluation.t_s[-1] == m.arrival_s
    assert 0.0 < m.evaluation.msi_max_pct < 1.0


# --- the closed-loop vehicle ------------------------------------------------------------------------

def test_ideal_tracking_meets_each_command(road):
    """A command consistent with the state (constant jerk in time) is driven exactly: closed forms."""
    v = TrackingVehicle(road, s_m=10.0, v_mps=2.0)
    j, T = 2.0, 0.1
    v.command(v_mps=2.0 + 0.5 * j * T**2, horizon_s=T, a_mps2=j * T)
    v.advance(0.05)
    assert v.j_mps3 == pytest.approx(j) and v.a_t_mps2 == pytest.approx(j * 0.05)
    v.advance(0.05)
    assert (v.v_mps, v.a_t_mps2) == pytest.approx((2.0 + 0.5 * j * T**2, j * T))
    assert v.s_m == pytest.approx(10.0 + 2.0 * T + j * T**3 / 6.0)
    x, y, heading, yaw_rate = v.pose()
    assert (x, y) == pytest.approx(tuple(float(c) for c in road.position(v.s_m)))
    assert yaw_rate == pytest.approx(v.v_mps * float(road.curvature(v.s_m)))
    # beyond the end of the road: straight on along the last heading, until commanded to stop
    v.set_road(road, s_m=road.length_m - 1.0)
    v.advance(1.5)
    x, y, heading, yaw_rate = v.pose()
    x1, y1 = (float(c) for c in road.position(road.length_m))
    h1 = float(road.heading(road.length_m))
    assert v.s_m > road.length_m and yaw_rate == 0.0 and heading == pytest.approx(h1)
    assert (x, y) == pytest.approx((x1 + (v.s_m - road.length_m) * math.cos(h1),
                                    y1 + (v.s_m - road.length_m) * math.sin(h1)))
    # a command it cannot meet within the bounds (rest within 0.1 s) is driven within them
    before = v.v_mps
    v.command(v_mps=0.0, horizon_s=0.1)
    v.advance(0.1)
    assert 0.0 < v.v_mps < before
    assert v.max_j_mps3 <= 3.0 + 1e-9 and v.max_a_total_mps2 <= 2.94 + 1e-9


def test_ideal_tracking_moves_towards_a_command_out_of_reach_at_j_max(road):
    """
    A command 0.1 m/s beyond what |j| <= 3 m/s^3 reaches in 0.1 s: the vehicle drives j_max towards it.
    The clipped linear jerk (+3 to -3 m/s^3) averaged to none and held the acceleration it had.
    """
    v = TrackingVehicle(road, s_m=10.0, v_mps=5.0)
    v.command(v_mps=5.0, horizon_s=0.1, a_mps2=0.0)
    v.advance(0.1)
    v.command(v_mps=5.0 + 0.5 * 3.0 * 0.1**2 + 0.1, horizon_s=0.1, a_mps2=0.6)
    v.advance(0.1)
    assert v.a_t_mps2 == pytest.approx(3.0 * 0.1) and v.v_mps == pytest.approx(5.0 + 0.5 * 3.0 * 0.1**2)
    assert v.max_j_mps3 <= 3.0 + 1e-9


def test_ideal_tracking_commanded_to_stop_comes_to_rest():
    """
    From 0.1 mm/s, commanded (0, 0): the Hermite meets rest only tangentially, and in floats the speed
    fell 100-fold a tick without reaching 0, so a closed loop waited for rest until its time limit.
    """
    road = Road.from_points(np.array([0.0, 100.0, 200.0]), np.zeros(3), source="<straight>")
    v = TrackingVehicle(road, s_m=10.0, v_mps=1e-4)
    v.command(v_mps=0.0, horizon_s=0.1, a_mps2=0.0)
    v.advance(0.1)
    assert (v.v_mps, v.a_t_mps2) == (0.0, 0.0)


def test_lag_tracking_follows_a_braking_ramp_a_time_constant_behind(road):
    """
    Commands every 0.1 s along v_ref(t) = 10 - 2 t: a first-order lag settles at the ramp's slope,
    tau * 2 m/s above it (closed form).  The reference used to restart from the vehicle's speed at every
    command, and the vehicle braked at a quarter of what it was commanded.
    """
    tau, a = 0.5, 2.0
    v = TrackingVehicle(road, s_m=0.0, v_mps=10.0, time_constant_s=tau)
    t = 0.0
    speeds = []
    while t < 4.0 - 1e-9:
        v.command(v_mps=10.0 - a * (t + 0.1), horizon_s=0.1)
        v.advance(0.1)
        t += 0.1
        speeds.append(v.v_mps)
    assert (speeds[-11] - speeds[-1]) / 1.0 == pytest.approx(a, rel=0.02)
    assert speeds[-1] - (10.0 - a * t) == pytest.approx(a * tau, rel=0.05)


def test_lag_tracking_keeps_the_bounds_and_a_commanded_stop_comes_to_rest(road):
    """
    tau = 0.5 s: the speed approaches the command without overshoot, within the bounds.  Stop
    commands every 0.1 s, as the session sends them, bring it to rest: the demand decays with the
    speed, and the vehicle used to creep on at ever lower speed for minutes (a replay then never
    ended).
    """
    v = TrackingVehicle(road, s_m=0.0, v_mps=0.0, time_constant_s=0.5)
    speeds = []
    for _ in range(100):
        v.command(v_mps=4.0, horizon_s=0.1)
        v.advance(0.1)
        speeds.append(v.v_mps)
    assert np.all(np.diff(speeds) >= -1e-12) and 3.99 < speeds[-1] <= 4.0
    # the curvature changes within an integration step: a_n by a few 1e-6 m/s^2
    assert v.max_j_mps3 <= 3.0 + 1e-9 and v.max_a_total_mps2 <= 2.94 * (1 + 1e-5)
    ticks = 0
    while v.v_mps > 0.0 and ticks < 600:
        v.command(v_mps=0.0, horizon_s=0.1)
        v.advance(0.1)
        ticks += 1
    assert v.v_mps == 0.0 and ticks < 100, ticks   # at rest within 10 s
    s_rest = v.s_m
    v.command(v_mps=0.0, horizon_s=0.1)
    v.advance(1.0)
    assert (v.v_mps, v.a_t_mps2, v.s_m) == (0.0, 0.0, s_rest)
    assert HOLD_SPEED_MPS <= 0.01
