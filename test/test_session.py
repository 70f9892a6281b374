"""
The planning session without ROS: ticks, modes, the safety envelope and the passenger guards.

Every fault test asserts the command bound (never above the limit in force, never negative, within
the jerk-limited ramp), the status level, and that the session keeps answering afterwards.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest
from conftest import ROUTES

from ms_speed_planner.config import PlannerConfig
from ms_speed_planner.core.road import Road
from ms_speed_planner.core.session import NS, Odometry, PlannerSession
from ms_speed_planner.core.simulation import simulate_closed_loop
from ms_speed_planner.interface import ERROR, OK, WARN
from ms_speed_planner.io.road_files import load_road

pytestmark = pytest.mark.unit

T0 = 1_000 * NS
CFG = PlannerConfig()


def straight(length_m: float = 3000.0, **kw) -> Road:
    x = np.linspace(0.0, length_m, int(length_m // 1000.0) + 2)
    return Road.from_points(x, np.zeros_like(x), source="<straight>", **kw)


def spiral() -> Road:
    """165 m of a widening spiral, curving all the way."""
    t = np.linspace(0.0, 0.75 * math.pi, 30)
    return Road.from_points(60.0 * np.cos(t) * (1 + 0.2 * t), 60.0 * np.sin(t), source="<spiral>")


class Drive:
    """Feeds a session odometry of a vehicle moving along the x axis, and checks every command."""

    def __init__(self, session: PlannerSession, *, v_mps: float = 15.0, x_m: float = 100.0, rate_hz: float = 20.0):
        self.session, self.v, self.x, self.t_ns = session, v_mps, x_m, T0
        self.period_ns = int(NS / rate_hz)
        self.results = []

    def send(self, *, v=None, x=None, yaw=0.0, y=0.0, stamp_ns=None, now_ns=None, frame="map"):
        odom = Odometry(stamp_ns=self.t_ns if stamp_ns is None else stamp_ns, x_m=self.x if x is None else x,
                        y_m=y, v_mps=self.v if v is None else v, yaw_rad=yaw, frame_id=frame)
        result = self.session.step(odom, now_ns=self.t_ns if now_ns is None else now_ns)
        self.results.append(result)
        check_bounds(self.session, result)
        return result

    def advance(self, n: int = 1, *, below_mps: float = 0.0, **kw):
        """n messages at the odometry rate, the vehicle following the commands ideally (reported ``below_mps`` slower)."""
        out = []
        for _ in range(n):
            r = self.send(v=self.v - below_mps, **kw) if below_mps else self.send(**kw)
            out.append(r)
            if r.command is not None and "v" not in kw:
                self.v = r.command.v_mps
            self.x += self.v * self.period_ns / NS
            self.t_ns += self.period_ns
        return out


def stop_bound(command) -> float:
    """Highest speed a jerk-limited stop from ``command`` may reach: it first has to release a > 0."""
    a = max(command.a_mps2, 0.0)
    return command.v_mps + a * a / (2.0 * CFG.j_max_mps3) + 1e-9


def check_bounds(session: PlannerSession, result) -> None:
    cmd = result.command
    if cmd is None:
        return
    assert cmd.stamp_ns == result.stamp_ns
    assert 0.0 <= cmd.v_mps
    assert cmd.v_mps <= session.speed_limit_at(result.s_m) + 1e-9
    assert abs(cmd.a_mps2) <= session.config.a_max_mps2 + 1e-9


@pytest.fixture
def session() -> PlannerSession:
    s = PlannerSession(CFG, wall_time_limit=False)
    s.set_road(straight(), frame_id="map", poses=2)
    return s


def test_waits_for_a_path_then_ticks_at_rate_hz_by_the_stamps():
    s = PlannerSession(CFG, wall_time_limit=False)
    d = Drive(s, rate_hz=50.0)
    r = d.advance(1)[0]
    assert r.accepted and r.command is None and r.mode == "waiting" and r.level == WARN
    s.set_road(straight(), frame_id="map")
    results = d.advance(50)                       # 1 s of odometry at 50 Hz
    ticks = [r for r in results if r.command is not None]
    assert len(ticks) == 10                       # rate_hz = 10 by the odometry's own stamps
    assert all(r.mode == "planning" and r.level == OK for r in ticks)
    assert np.all(np.diff([r.stamp_ns for r in ticks]) == NS // 10)


def test_each_result_says_from_which_stamp_the_next_tick_is_due(session):
    """tick_due_ns, which the replay trusts to send odometry ahead: exact at 50 Hz, and 0 after a watchdog stop."""
    d = Drive(session, rate_hz=50.0)
    results = d.advance(60)
    assert results[0].command is not None
    for before, r in zip(results, results[1:]):
        assert before.tick_due_ns > 0
        assert (r.command is not None) == (r.stamp_ns >= before.tick_due_ns)
    tick = next(r for r in results[1:] if r.command is not None)
    assert tick.tick_due_ns == tick.stamp_ns + NS // 10 - NS // 1000   # a period on, less the 1-ms tolerance
    stop = session.watchdog(d.results[-1].stamp_ns + NS)
    assert stop is not None and stop.tick_due_ns == 0 and session.tick_due_ns == 0
    assert d.advance(1)[0].command is not None                          # the next odometry ticks


def test_stamps_out_of_order_duplicated_or_from_the_future_are_rejected(session):
    d = Drive(session)
    d.advance(3)
    last = d.results[-1]
    for stamp, why in ((last.stamp_ns, "duplicate"), (last.stamp_ns - NS // 20, "goes back"),
                       (d.t_ns + NS, "future")):
        r = d.send(stamp_ns=stamp)
        assert not r.accepted and r.command is None and why in r.message and r.level >= WARN
    old = d.send(stamp_ns=d.t_ns - 100 * NS)      # 100 s in the past: rejected, not integrated
    assert not old.accepted and "too old" in old.message
    assert d.advance(2)[0].accepted               # and the session goes on


def test_a_stamp_100_s_in_the_past_does_not_poison_the_passenger_estimate():
    """Without the guard one such message made MSI x10 in one tick."""
    s = PlannerSession(CFG, wall_time_limit=False)
    s.set_road(straight(20000.0), frame_id="map")
    d = Drive(s, v_mps=20.0)
    rng = np.random.default_rng(1)
    for k in range(200):
        d.advance(1, v=20.0 + 0.5 * math.sin(k / 3.0) + 0.05 * rng.standard_normal())
    before = s.estimator.msi_pct
    d.send(stamp_ns=d.t_ns - 100 * NS, now_ns=d.t_ns)
    assert s.estimator.msi_pct == before
    # nor does a gap: 10 s without odometry is not 10 s of exposure
    d.t_ns += 10 * NS
    d.advance(1)
    assert s.estimator.gaps == 1 and s.estimator.msi_pct == pytest.approx(before, rel=1e-6)


def test_1000_mps_odometry_never_gives_a_1000_mps_command(session):
    d = Drive(session, v_mps=17.0)
    d.advance(20)
    good = [r.command for r in d.results if r.command is not None][-1]
    bad = d.advance(20, v=1000.0)                 # 1 s of nonsense
    assert all(r.level == ERROR for r in bad)
    cmds = [r.command.v_mps for r in bad if r.command is not None]
    assert cmds and max(cmds) <= stop_bound(good)  # a jerk-limited stop from the last command
    last = [r.command for r in bad if r.command is not None][-1]
    assert last.a_mps2 < -0.5 and last.v_mps < max(cmds) - 0.2
    assert all(r.mode == "fault" for r in bad if r.command is not None)
    rec = d.advance(20, v=cmds[-1])               # plausible again: recovers after recovery_samples
    assert rec[-1].mode == "planning" and rec[-1].level == OK


def test_negative_speed_is_a_fault_not_a_positive_speed(session):
    d = Drive(session, v_mps=10.0)
    d.advance(10)
    good = [x.command for x in d.results if x.command is not None][-1]
    r = d.advance(4, v=-20.0)
    assert all(x.level == ERROR and "negative speed" in x.message for x in r)
    assert all(x.command.v_mps <= stop_bound(good) for x in r if x.command)


def test_position_jump_far_off_path_and_reversed_heading_stop_the_vehicle(session):
    for fault, kwargs in (("position", {"x": 2100.0}), ("from the path", {"y": 10000.0}),
                          ("heading", {"yaw": math.pi})):
        s = PlannerSession(CFG, wall_time_limit=False)
        s.set_road(straight(), frame_id="map")
        d = Drive(s, v_mps=17.0)
        d.advance(20)
        good = [r.command for r in d.results if r.command is not None][-1]
        bad = d.advance(30, v=17.0, **kwargs)
        assert all(r.level == ERROR for r in bad), fault
        assert any(fault in r.message for r in bad), (fault, bad[0].message)
        cmds = [r.command for r in bad if r.command is not None]
        assert max(c.v_mps for c in cmds) <= stop_bound(good), fault          # braking, not 21 m/s
        assert cmds[-1].a_mps2 <= -CFG.safe_decel_mps2 + 1e-6 and cmds[-1].v_mps < good.v_mps - 0.5, fault


def test_the_command_never_exceeds_the_external_or_road_limit():
    x = np.array([0.0, 1000.0, 3000.0])
    road = Road.from_points(x, np.zeros(3), speed_limit_mps=[25.0, 12.0, 12.0], source="<limits>")
    s = PlannerSession(CFG, wall_time_limit=False)
    s.set_road(road, frame_id="map")
    d = Drive(s, v_mps=20.0, x_m=200.0)
    d.advance(10)
    s.set_speed_limit(8.0)                          # a limit below the current speed: clamped at once
    after = d.advance(6)
    assert all(r.command.v_mps <= 8.0 for r in after if r.command)
    s.set_speed_limit(None)
    d.x = 1100.0                                    # a jump inside the 12 m/s zone would be a fault: restart
    s.set_road(road, frame_id="map")
    s._reset_motion()
    far = d.advance(10, v=11.0)
    assert all(r.command.v_mps <= 12.0 for r in far if r.command)


def test_stale_odometry_gives_a_jerk_limited_safe_stop(session):
    d = Drive(session, v_mps=15.0)
    d.advance(20)
    last = d.results[-1]
    assert session.watchdog(last.stamp_ns + NS // 10) is None
    good = [r.command for r in d.results if r.command is not None][-1]
    stops = [session.watchdog(last.stamp_ns + int((0.6 + 0.1 * k) * NS)) for k in range(30)]
    assert all(r is not None and r.mode == "stale" and r.level == WARN for r in stops)
    v = [r.command.v_mps for r in stops if r.command]
    a = [good.a_mps2] + [r.command.a_mps2 for r in stops if r.command]
    assert len(v) == 30 and max(v) <= stop_bound(good) and v[-1] < good.v_mps - 2.5
    assert np.all(np.abs(np.diff(a)) <= CFG.j_max_mps3 * 0.1 + 1e-9)      # jerk-limited
    assert min(a) >= -CFG.safe_decel_mps2 - 1e-9


def test_path_replaced_keeps_the_passengers_and_replans(session):
    d = Drive(session)
    d.advance(40)
    msi = session.estimator.msi_pct
    session.set_road(straight(5000.0), frame_id="map", poses=3)
    r = d.advance(2)
    assert session.estimator.msi_pct >= msi and session.road_poses == 3
    assert any(x.command is not None and x.mode == "planning" for x in r)


def test_a_new_path_is_planned_from_the_measured_speed():
    """The last plan's positions are on the old path: after a new one, the tick starts from the measurement."""
    s = PlannerSession(CFG, wall_time_limit=False)
    s.set_road(straight(), frame_id="map", poses=2)
    d = Drive(s, v_mps=15.0)
    d.advance(40)
    for k in range(1, 21):                   # the vehicle drifts 1 m/s below its commands
        d.advance(1, below_mps=0.05 * k)

    def next_tick() -> tuple[float, float]:
        """The next command's speed, and the speed measured for it."""
        while True:
            measured = d.v - 1.0
            r = d.advance(1, below_mps=1.0)[0]
            if r.command is not None:
                return r.command.v_mps, measured

    command, measured = next_tick()
    assert abs(command - measured) > 0.8     # planned from the plan
    x = np.linspace(-1.0, 3000.0, 5)         # the same line, its arc length 1 m further on
    s.set_road(Road.from_points(x, np.zeros_like(x), source="<longer>"), frame_id="map", poses=5)
    command, measured = next_tick()
    assert abs(command - measured) < 0.3, (command, measured)


def test_solver_failure_falls_back_and_is_reported():
    s = PlannerSession(CFG.replace(max_iter=0), wall_time_limit=False)
    s.set_road(straight(), frame_id="map")
    d = Drive(s)
    r = [x for x in d.advance(10) if x.command is not None]
    assert r and all(x.level == WARN and not x.solver_success and x.fallback in ("shifted", "deceleration")
                     for x in r)


def test_a_frame_mismatch_is_rejected(session):
    r = Drive(session).send(frame="odom")
    assert not r.accepted and "frame" in r.message


@pytest.mark.slow
def test_closed_loop_keeps_the_bounds_between_nodes_and_stops_at_the_end():
    """The motion the passenger feels, on a winding road: |a| <= a_max and |j| <= j_max, then the stop."""
    road = spiral()
    res = simulate_closed_loop(road, CFG, start_v_mps=0.0)
    assert res.arrived and abs(res.final_past_end_m) <= 0.05
    assert res.max_a_total_mps2 <= CFG.a_max_mps2 * (1 + 1e-3)
    assert res.max_j_mps3 <= CFG.j_max_mps3 + 1e-9
    stamps = [st.command.stamp_ns for st in res.steps if st.command is not None]
    assert stamps == sorted(set(stamps))


def test_a_lagging_vehicle_leaves_the_launch_comes_to_rest_and_the_run_ends():
    """
    tau = 0.5 s: the vehicle lags the commands, within the bounds.  It used to approach v_min from
    below for ever, so the session launched it for the whole road at 1 m/s; and commanded to stop it
    crept on below 1e-6 m/s, so every closed loop with a lag ran to its time limit.  Now it is planned
    from v_min within 2 % of it and held at rest below 1 cm/s.  The planner does not know the lag,
    which carries the vehicle a little beyond the end (docs/replay.md).
    """
    road = spiral()
    res = simulate_closed_loop(road, CFG, start_v_mps=0.0, time_constant_s=0.5, max_duration_s=600.0)
    assert max(st.odometry.v_mps for st in res.steps) > 5.0 * CFG.v_min_mps
    assert res.arrived and res.steps[-1].odometry.v_mps == 0.0
    driven_s = (res.steps[-1].odometry.stamp_ns - res.steps[0].odometry.stamp_ns) / 1e9
    assert driven_s < 60.0, driven_s
    assert res.final_past_end_m >= 0.0
    assert res.max_a_total_mps2 <= CFG.a_max_mps2 * (1 + 1e-3)
    assert res.max_j_mps3 <= CFG.j_max_mps3 + 1e-9


@pytest.mark.parametrize("offset_mps, followed", [(0.8, True), (3.0, False)])
def test_a_vehicle_within_the_replan_deviation_is_planned_from_the_plan(offset_mps, followed):
    """
    Two sessions on the same road, one told the speed it was commanded, the other a speed that drifts
    below it (as a lagging vehicle's).  Within replan_speed_deviation_mps (2 m/s) both plan from the
    plan's state and command the same; beyond it the second replans from its measurement.
    """
    cfg = CFG.replace(replan_speed_deviation_mps=2.0)     # the default
    exact, lagging = (PlannerSession(cfg, wall_time_limit=False) for _ in range(2))
    for s in (exact, lagging):
        s.set_road(straight(), frame_id="map", poses=2)
    d = Drive(exact, v_mps=15.0)
    offset, gaps = 0.0, []
    for _ in range(120):
        r = d.send()
        r_lag = lagging.step(Odometry(stamp_ns=d.t_ns, x_m=d.x, y_m=0.0, v_mps=d.v - offset, yaw_rad=0.0,
                                      frame_id="map"), now_ns=d.t_ns)
        assert r_lag.accepted and r_lag.mode == "planning", r_lag.message
        assert (r.command is None) == (r_lag.command is None)
        if r.command is not None:
            gaps.append(r.command.v_mps - r_lag.command.v_mps)
            d.v = r.command.v_mps
        d.x += d.v * d.period_ns / NS
        d.t_ns += d.period_ns
        offset = min(offset + 0.05, offset_mps)
    if followed:
        assert max(abs(g) for g in gaps) < 0.05, gaps
    else:
        assert gaps[-1] > 0.5 * offset_mps, gaps


@pytest.mark.parametrize("odom_rate_hz", [20.0, 12.0])
def test_a_lagging_vehicle_brakes_for_a_hairpin_in_time_and_stops_at_the_end(odom_rate_hz):
    """
    tau = 0.2 s through a Furka hairpin.  Planned from its measured speed, the vehicle fell ever further
    behind the plan's braking: |a| 4.95 m/s^2 in the hairpin and a stop 8.8 m beyond the end.  Planned
    from the plan while it follows within replan_speed_deviation_mps, it keeps a_max and stops within 0.5 m.
    At 12 Hz odometry the ticks come 1/15 s after the command was due: with a window of half a tick
    for that, the session planned from the measurement there, and reached 4.77 m/s^2.
    """
    road = load_road(ROUTES / "alps_furka_pass_west.csv").slice(7450.0, 7650.0)
    cfg = CFG
    res = simulate_closed_loop(road, cfg, start_v_mps=0.0, time_constant_s=0.2, odom_rate_hz=odom_rate_hz,
                               max_duration_s=120.0)
    assert res.arrived and 0.0 <= res.final_past_end_m <= 0.6, res.final_past_end_m
    assert res.max_a_total_mps2 <= cfg.a_max_mps2 * (1 + 1e-3), res.max_a_total_mps2
    assert res.max_j_mps3 <= cfg.j_max_mps3 + 1e-9
    assert not [x.message for x in res.results if "did not converge" in x.message]


@pytest.mark.slow
def test_closed_loop_is_deterministic():
    road = straight(150.0)
    a = simulate_closed_loop(road, CFG, start_v_mps=0.0)
    b = simulate_closed_loop(road, CFG, start_v_mps=0.0)
    ca = [(s.command.stamp_ns, s.command.v_mps, s.command.a_mps2) for s in a.steps if s.command]
    cb = [(s.command.stamp_ns, s.command.v_mps, s.command.a_mps2) for s in b.steps if s.command]
    assert ca == cb and len(ca) > 30


def test_the_passenger_state_survives_a_restart(tmp_path, session):
    """state_file: what the node writes and reads at configure (a restart mid-trip keeps the MSI)."""
    from ms_speed_planner.errors import InputError
    from ms_speed_planner.io.state_file import load_passenger_state, save_passenger_state

    d = Drive(session, v_mps=20.0)
    for k in range(100):
        d.advance(1, v=20.0 + 0.8 * math.sin(k / 2.0))
    msi = session.estimator.msi_pct
    assert msi > 0.0
    path = tmp_path / "state" / "passengers.json"
    save_passenger_state(path, session.passenger_state())
    fresh = PlannerSession(CFG, wall_time_limit=False)
    fresh.restore_passenger_state(load_passenger_state(path))
    assert fresh.estimator.msi_pct == msi
    assert load_passenger_state(tmp_path / "none.json") is None
    (tmp_path / "bad.json").write_text('{"format": "something else"}')
    with pytest.raises(InputError, match="not a passenger state"):
        load_passenger_state(tmp_path / "bad.json")
    fresh.reset_trip()
    assert fresh.estimator.msi_pct == 0.0


def test_the_stop_approach_releases_the_braking_within_the_jerk_limit():
    """stop_approach_speed against its closed form, and the motion along it within |a| <= d, |j| <= j_max."""
    from ms_speed_planner.core.vehicle import stop_approach_speed

    v_min, d, j = 1.0, 1.47, 3.0
    tau_r = d / j
    x_r = v_min * tau_r + j * tau_r**3 / 6.0
    f = functools.partial(stop_approach_speed, v_min_mps=v_min, decel_mps2=d, j_max_mps3=j)
    assert f(np.array([-5.0, 0.0])) == pytest.approx([v_min, v_min], abs=1e-12)
    assert f(np.array([x_r]))[0] == pytest.approx(v_min + d**2 / (2 * j), rel=1e-12)
    tau = 0.2  # inside the release: x(tau), v(tau) in closed form
    assert f(np.array([v_min * tau + j * tau**3 / 6]))[0] == pytest.approx(v_min + j * tau**2 / 2, rel=1e-12)
    x = np.array([x_r + 20.0])
    assert f(x)[0] == pytest.approx(math.sqrt((v_min + d**2 / (2 * j)) ** 2 + 2 * d * 20.0), rel=1e-12)
    # followed towards v_min (to go falling): a = -v dv/dx, jerk = da/dt = -v da/dx
    xs = np.linspace(0.0, 30.0, 300_001)
    for v0 in (v_min, 0.0):
        v = stop_approach_speed(xs, v_min_mps=v0, decel_mps2=d, j_max_mps3=j)
        a = -v * np.gradient(v, xs)
        jerk = -v * np.gradient(a, xs)
        assert a.min() >= -d * (1 + 1e-4) and a.max() <= 1e-9
        assert np.abs(jerk[100:-1]).max() <= j * (1 + 1e-4)  # from 1 cm: the differences are exact enough
    # the envelope without the release drops its deceleration from d to 0 at v_min
    xs = np.linspace(-1.0, 30.0, 310_001)
    v = np.sqrt(v_min**2 + 2 * d * np.maximum(xs, 0.0))
    jerk = -v * np.gradient(-v * np.gradient(v, xs), xs)
    assert np.abs(jerk).max() > 100 * j


def test_a_min_time_approach_to_the_end_of_the_road_always_has_a_solution():
    """Riding the stop envelope to the final stop: every tick solved (without the release: 7 failures)."""
    cfg = dataclasses.replace(CFG, cost="min_time", rate_hz=10.0)
    res = simulate_closed_loop(straight(300.0), cfg, start_v_mps=10.0)
    assert res.arrived and abs(res.final_past_end_m) <= 0.05
    solves = [r for r in res.results if r.solver_status]
    assert len(solves) > 100
    assert [r.solver_status for r in solves if not r.solver_success] == []
    assert {r.fallback for r in solves} == {"none"}
    assert res.max_j_mps3 <= cfg.j_max_mps3 + 1e-9


def test_move_to_stop_from_rest_against_its_closed_form():
    """From rest, bounded by the jerk: T = (60 d / j_max)^(1/3), peak speed 1.875 d / T, length exact."""
    from ms_speed_planner.core.vehicle import move_to_stop

    for d in (0.1, 0.3, 1.0):
        move = move_to_stop(0.0, 0.0, d, a_max_mps2=1.47, j_max_mps3=3.0, dt_s=0.001)
        big_t = (60.0 * d / 3.0) ** (1.0 / 3.0)
        assert move.t_s[-1] == pytest.approx(big_t, rel=1e-6)
        assert move.s_m[-1] == pytest.approx(d, rel=1e-12) and move.v_mps[-1] == pytest.approx(0.0, abs=1e-12)
        assert move.v_mps.max() == pytest.approx(1.875 * d / big_t, rel=1e-5)
        assert np.abs(move.j_mps3).max() <= 3.0 * (1 + 1e-9) and move.v_mps.min() >= -1e-12
    # moving already, and braking: ends at rest after exactly d, within the limits
    move = move_to_stop(0.5, -0.4, 0.3, a_max_mps2=1.47, j_max_mps3=3.0, dt_s=0.01)
    assert move.s_m[-1] == pytest.approx(0.3, rel=1e-12) and move.v_mps[0] == 0.5 and move.a_mps2[0] == -0.4
    assert move_to_stop(0.0, 0.0, 0.0, a_max_mps2=1.47, j_max_mps3=3.0) is None


def _to_rest(d: Drive, n: int = 1200) -> None:
    for _ in range(n):
        if d.advance(1)[0].mode == "stopped" and d.v == 0.0:
            return


@pytest.mark.parametrize("to_go_m", [0.3, 1.0, 1.6])
def test_at_rest_just_before_the_end_it_moves_there_and_stops_below_v_min(to_go_m):
    """Nearer the end than a launch to v_min and a stop: one move, never above v_min, ending at the end."""
    s = PlannerSession(CFG, wall_time_limit=False)
    s.set_road(straight(200.0), frame_id="map")
    d = Drive(s, v_mps=0.0, x_m=200.0 - to_go_m)
    _to_rest(d)
    cmds = [r.command.v_mps for r in d.results if r.command]
    assert s.mode == "stopped" and d.x == pytest.approx(200.0, abs=0.05)
    assert 0.0 < max(cmds) <= CFG.v_min_mps


def test_below_v_min_near_the_end_the_move_keeps_an_external_limit():
    s = PlannerSession(CFG, wall_time_limit=False)
    s.set_road(straight(200.0), frame_id="map")
    s.set_speed_limit(0.3)
    d = Drive(s, v_mps=0.0, x_m=190.0)
    _to_rest(d, 2000)
    assert s.mode == "stopped" and d.x == pytest.approx(200.0, abs=0.05)
    assert max(r.command.v_mps for r in d.results if r.command) <= 0.3 + 1e-9


def test_stopped_at_the_end_stays_stopped_after_a_stale_spell_a_fault_or_the_same_path_again():
    s = PlannerSession(CFG, wall_time_limit=False)
    road = straight(200.0)
    s.set_road(road, frame_id="map")
    d = Drive(s, v_mps=10.0, x_m=20.0)
    _to_rest(d, 4000)
    assert s.mode == "stopped"
    x_end = d.x
    last = d.results[-1].stamp_ns
    assert all(s.watchdog(last + int((0.6 + 0.1 * k) * NS)) is not None for k in range(5))   # stale
    d.t_ns = last + NS
    d.advance(40)
    d.advance(1, yaw=math.pi)                                     # one implausible message: a fault
    d.advance(40)
    s.set_road(straight(200.0), frame_id="map")                 # the same path, published again
    d.advance(40)
    assert s.mode == "stopped" and d.x == x_end
    assert max(r.command.v_mps for r in d.results[-121:] if r.command) == 0.0


def test_the_same_path_again_keeps_a_final_stop_in_progress():
    """A planner that republishes its path: the stop goes on exactly as without the second copy."""
    ends = []
    for again in (False, True):
        s = PlannerSession(CFG, wall_time_limit=False)
        s.set_road(straight(200.0), frame_id="map")
        d = Drive(s, v_mps=10.0, x_m=20.0)
        for _ in range(4000):
            if d.advance(1)[0].mode == "stopping":
                break
        stop = s.final_stop
        if again:
            s.set_road(straight(200.0), frame_id="map", poses=7)
            assert s.final_stop is stop and s.road_poses == 7
        _to_rest(d)
        ends.append(d.x)
    assert ends[1] == ends[0] and ends[0] == pytest.approx(200.0, abs=0.25)


def test_a_huge_yaw_rate_or_a_vehicle_far_before_the_path_is_a_fault_not_an_exception(session):
    d = Drive(session, v_mps=15.0)
    d.advance(20)
    odom = Odometry(stamp_ns=d.t_ns, x_m=d.x, y_m=0.0, v_mps=15.0, yaw_rad=0.0, yaw_rate_radps=1e160,
                    frame_id="map")
    r = session.step(odom, now_ns=d.t_ns)
    assert r.accepted and r.level == ERROR and "lateral acceleration" in r.message
    s = PlannerSession(CFG, wall_time_limit=False)
    s.set_road(straight(), frame_id="map")
    r = Drive(s, v_mps=15.0, x_m=-1000.0).advance(3)
    assert all(x.level == ERROR and "from the path" in x.message for x in r)


def test_a_new_path_s_limits_bound_the_watchdog_stop_before_any_odometry_on_it(session):
    d = Drive(session, v_mps=20.0)
    d.advance(40)
    x = np.array([0.0, 3000.0])
    session.set_road(Road.from_points(x, np.zeros(2), speed_limit_mps=[5.0, 5.0], source="<5 m/s>"),
                     frame_id="map")
    last = d.results[-1].stamp_ns
    stops = [session.watchdog(last + int((0.6 + 0.1 * k) * NS)) for k in range(5)]
    assert all(r.mode == "stale" and r.command.v_mps <= 5.0 + 1e-9 for r in stops)


def test_the_final_stop_does_not_wait_for_a_next_state_from_which_no_stop_keeps_the_limits():
    """
    Stopping is possible now, and from the next planned state, still accelerating, neither the cubic
    nor the quartic reaches the end within the limits: the stop begins now.  It used to wait whenever
    the next state accelerated, and on a 3-m road the plan then stopped 0.29 m beyond the end.
    """
    from ms_speed_planner.core.session import final_stop_due, final_stop_ok, move_to_stop_ok

    road, s, step = straight(3.0), 1.853, 0.624
    assert final_stop_ok(road, 1.248, -1.007, 3.0 - s, CFG)
    assert not final_stop_ok(road, 1.0, 0.146, 3.0 - s - step, CFG)
    assert not move_to_stop_ok(road, 1.0, 0.146, 3.0 - s - step, CFG)
    assert final_stop_due(road, s, 1.248, -1.007, v_next_mps=1.0, a_next_mps2=0.146, step_m=step, config=CFG)


@pytest.mark.parametrize("length_m", [3.0, 5.0])
def test_a_plan_on_a_road_of_a_few_metres_ends_at_its_end_within_the_jerk_limit(length_m):
    """Still accelerating where the cubic stop cannot keep the limits: the quartic does (it used to restart
    from a = 0, a jerk of 9.8 m/s^3 that the plan did not report)."""
    from ms_speed_planner.core.simulation import plan_route

    plan = plan_route(straight(length_m), CFG.replace(horizon_steps=20))
    a, t = np.asarray(plan.a_t_mps2), np.asarray(plan.t_s)
    assert float(plan.s_m[-1]) == pytest.approx(length_m, abs=1e-6)
    assert np.abs(np.diff(a) / np.diff(t)).max() <= CFG.j_max_mps3 * (1 + 1e-6)
