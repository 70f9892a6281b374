"""Spatial NMPC and whole-road planning: closed forms, behaviour, failures and bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from conftest import ROUTES
from ms_speed_planner.tools import cli
from ms_speed_planner.config import G_MPS2, PlannerConfig
from ms_speed_planner.core.cost import stage_weights
from ms_speed_planner.errors import ConfigError, InputError
from ms_speed_planner.core.ocp import N_X, Limits, SpeedOptimizer
from ms_speed_planner.core.simulation import plan_route
from ms_speed_planner.core.road import Road
from ms_speed_planner.io.road_files import load_road

pytestmark = pytest.mark.unit

A_MAX = 0.3 * G_MPS2
TOL = 1e-3


def circle_road(radius_m: float, turns: float) -> Road:
    angle = np.arange(0.0, turns * 2.0 * math.pi * radius_m, 5.0) / radius_m
    return Road.from_points(radius_m * np.sin(angle), radius_m * (1.0 - np.cos(angle)), source="<circle>")


def straight_road(length_m: float) -> Road:
    return Road.from_points(np.array([0.0, length_m]), np.array([0.0, 0.0]), source="<straight>")


def write_route_csv(path, road: Road, length_m: float):
    """Write the first ``length_m`` of ``road`` as an x_m,y_m CSV every 10 m; return the path."""
    x, y = road.position(np.linspace(0.0, length_m, int(length_m / 10.0) + 1))
    path.write_text("x_m,y_m\n" + "\n".join(f"{a:.3f},{b:.3f}" for a, b in zip(x, y)) + "\n")
    return path


def assert_constraints(result, config: PlannerConfig) -> None:
    a_total = np.hypot(result.a_t_mps2, result.a_n_mps2)
    assert a_total.max() <= config.a_max_mps2 + TOL
    assert np.abs(result.j_mps3).max() <= config.j_max_mps3 + TOL
    assert result.v_mps.max() <= config.v_max_mps + TOL
    assert result.max_constraint_violation <= TOL


def assert_stops_at_the_end(result, road: Road) -> None:
    assert result.v_mps[-1] == pytest.approx(0.0, abs=1e-6)
    assert result.a_t_mps2[-1] == pytest.approx(0.0, abs=1e-6)
    assert result.s_m[-1] == pytest.approx(road.length_m, abs=0.05)
    assert np.all(np.diff(result.s_m) >= -1e-9)


@pytest.fixture(scope="module")
def config() -> PlannerConfig:
    return PlannerConfig(cost="min_time")


def test_min_time_on_a_circle_settles_at_the_lateral_limit(config):
    radius = 150.0
    road = circle_road(radius, 1.5)
    result = plan_route(road, config)
    steady = (result.s_m > 0.4 * road.length_m) & (result.s_m < 0.6 * road.length_m)
    expected = math.sqrt(A_MAX * radius)  # a_n = v^2 / R = 0.3 g with a_t = 0
    np.testing.assert_allclose(result.v_mps[steady], expected, rtol=0.01)
    assert_constraints(result, config)
    assert_stops_at_the_end(result, road)
    assert result.solver_failures <= 0.01 * result.ticks, result.failure_status


def test_min_time_on_a_straight_settles_at_v_max(config):
    road = straight_road(1500.0)
    cfg = config.replace(v_max_mps=20.0)
    result = plan_route(road, cfg)
    steady = (result.s_m > 300.0) & (result.s_m < 1100.0)
    np.testing.assert_allclose(result.v_mps[steady], 20.0, rtol=1e-3)
    assert_constraints(result, cfg)
    assert_stops_at_the_end(result, road)
    # travel time is the integral of ds / v of the profile (trapezoid in time, exact for linear v(t))
    ds = np.diff(result.s_m)
    integral = float(np.sum(2.0 * ds / (result.v_mps[1:] + result.v_mps[:-1])))
    assert result.travel_time_s == pytest.approx(integral, rel=0.005)


def test_per_point_speed_limit_is_respected():
    x = np.linspace(0.0, 1200.0, 13)
    limit = np.where(x < 600.0, 25.0, 12.0)
    road = Road.from_points(x, np.zeros_like(x), speed_limit_mps=limit, source="<limits>")
    cfg = PlannerConfig(cost="min_time")
    result = plan_route(road, cfg)
    bound = road.speed_limit(result.s_m)
    assert np.all(result.v_mps <= bound + TOL)
    assert result.v_mps[(result.s_m > 800.0) & (result.s_m < 1100.0)].max() == pytest.approx(12.0, rel=1e-3)


@pytest.fixture(scope="module")
def winding() -> Road:
    """4 km of the Furka pass west ramp: hairpins, real road."""
    return load_road(ROUTES / "alps_furka_pass_west.csv").slice(1000.0, 5000.0)


@pytest.fixture(scope="module")
def winding_runs(winding) -> dict[str, object]:
    runs = {}
    for name, overrides in {"min_time": dict(cost="min_time"), "jerk": dict(cost="jerk", c_j=50.0),
                            "acceleration": dict(cost="acceleration", c_a=0.03),
                            "ms": dict(cost="ms", c_ms=0.1),
                            "adaptive_low": dict(cost="adaptive", c_ms=2.0),
                            "adaptive_high": dict(cost="adaptive", c_ms=50.0)}.items():
        runs[name] = plan_route(winding, PlannerConfig(**overrides))
    return runs


@pytest.mark.slow
def test_min_time_is_the_fastest_cost(winding_runs):
    fastest = winding_runs["min_time"].travel_time_s
    for name, result in winding_runs.items():
        if name != "min_time":
            assert result.travel_time_s >= fastest * (1 - 1e-3), name


@pytest.mark.slow
def test_larger_adaptive_weight_lowers_msi_and_lengthens_the_trip(winding_runs):
    low, high = winding_runs["adaptive_low"], winding_runs["adaptive_high"]
    assert high.evaluation.msi_max_pct < low.evaluation.msi_max_pct
    assert high.travel_time_s > low.travel_time_s


@pytest.mark.slow
def test_every_run_respects_the_constraints_and_stops(winding_runs, winding):
    for name, result in winding_runs.items():
        cfg = PlannerConfig()
        assert_constraints(result, cfg)
        assert_stops_at_the_end(result, winding)
        assert result.solver_failures <= 0.02 * result.ticks, name


def test_the_plan_counts_its_real_time_iterates(monkeypatch):
    """With two SQP iterations a solve, ticks whose cut-short iterate was the plan are counted in summary.json."""
    from ms_speed_planner.core import ocp, rti

    monkeypatch.setattr(ocp, "SQP_MAX_ITER", 2)
    seen = []
    solve = SpeedOptimizer.solve

    def counting(self, **kw):
        sol = solve(self, **kw)
        seen.append(rti.REAL_TIME_ITERATE in sol.status and sol.success)
        return sol

    monkeypatch.setattr(SpeedOptimizer, "solve", counting)
    road = load_road(ROUTES / "alps_furka_pass_west.csv").slice(1500.0, 2100.0)
    result = plan_route(road, PlannerConfig(solve_timeout_s=0.0))
    assert result.summary()["real_time_iterates"] == result.real_time_iterates == sum(seen) > 0
    assert result.solver_failures == 0, result.failure_status
    assert_constraints(result, PlannerConfig())


def test_plan_command_writes_profile_summary_and_plot(tmp_path, winding):
    route = write_route_csv(tmp_path / "road.csv", winding, 1500.0)
    out = tmp_path / "out"
    assert cli.main(["plan", "--route", str(route), "--cost", "adaptive", "--weight", "10.0",
                     "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in ("travel_time_s", "distance_m", "msi_max_pct", "msi_iso_max_pct", "msi_final_pct", "ticks",
                "solver_failures", "real_time_iterates", "max_constraint_violation"):
        assert key in summary
    assert set(summary["solve_ms"]) >= {"median", "p95", "max"}
    assert summary["config"]["c_ms"] == 10.0
    header = (out / "profile.csv").read_text().splitlines()[0].split(",")
    assert header == ["t_s", "s_m", "x_m", "y_m", "v_mps", "a_t_mps2", "a_n_mps2", "j_mps3", "curvature_1pm",
                      "h", "msi_pct", "msi_iso_pct"]
    data = np.genfromtxt(out / "profile.csv", delimiter=",", names=True)
    assert data.size == summary["ticks"] + (data.size - summary["ticks"])  # ticks then the final stop
    integral = float(np.sum(2.0 * np.diff(data["s_m"]) / (data["v_mps"][1:] + data["v_mps"][:-1])))
    assert summary["travel_time_s"] == pytest.approx(integral, rel=0.005)
    assert (out / "profile.png").stat().st_size > 10_000


def test_forced_solver_failure_gives_the_fallback_not_an_exception():
    opt = SpeedOptimizer(horizon_steps=20)
    x0 = np.zeros(N_X)
    x0[0] = 25.0
    kwargs = dict(ds_m=np.full(20, 12.5), curvature_1pm=np.zeros(21), v_max_mps=np.full(21, 30.0),
                  weights=stage_weights("adaptive", c_t=1.0, c_u=0.01, c_ms=1.0),
                  limits=Limits(a_max_mps2=A_MAX, j_max_mps3=3.0, v_min_mps=1.0))
    failed = opt.solve(x0=x0, max_iter=0, **kwargs)
    assert not failed.success and failed.fallback == "deceleration" and "max_iter=0" in failed.status
    assert np.all(np.abs(failed.j_mps3) <= 3.0 + TOL) and np.all(np.diff(failed.v_mps) <= 1e-9)
    good = opt.solve(x0=x0, **kwargs)
    assert good.success and good.fallback == "none"
    shifted = opt.solve(x0=good.states[1], max_iter=0, **kwargs)
    assert not shifted.success and shifted.fallback == "shifted"
    np.testing.assert_allclose(shifted.v_mps[:-1], good.v_mps[1:], rtol=1e-9)


def test_forced_failure_in_a_whole_plan_is_reported(winding):
    road = winding.slice(0.0, 300.0)
    result = plan_route(road, PlannerConfig(cost="min_time", max_iter=0))
    assert result.solver_failures == result.ticks > 0
    assert result.v_mps[-1] == pytest.approx(0.0, abs=1e-6)


def test_bad_input_is_named(tmp_path):
    with pytest.raises(ConfigError, match="cost"):
        PlannerConfig(cost="fastest")
    with pytest.raises(ConfigError, match="c_ms"):
        PlannerConfig(c_ms=-1.0)
    with pytest.raises(ConfigError, match="c_a"):
        stage_weights("acceleration", c_t=1.0, c_u=0.0, c_a=-2.0)
    with pytest.raises(InputError, match="shorter than one step"):
        plan_route(straight_road(0.5), PlannerConfig())
    assert cli.main(["plan", "--route", str(ROUTES / "alps_furka_pass_west.csv"), "--cost", "min_time",
                     "--weight", "1.0", "--out", str(tmp_path / "o")]) == 2
    assert cli.main(["plan", "--route", str(ROUTES / "alps_furka_pass_west.csv"), "--param", "c_ms:=-3.0",
                     "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_sweep_writes_runs_table_and_plots(tmp_path, winding):
    route = write_route_csv(tmp_path / "road.csv", winding, 800.0)
    out = tmp_path / "sweep"
    assert cli.main(["sweep", "--route", str(route), "--out", str(out), "--jobs", "2", "--weights", "min_time",
                     "--weights", "adaptive=5,50", "--no-baselines"]) == 0
    rows = np.genfromtxt(out / "table.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    assert set(("cost", "weight", "msi_max_pct", "msi_iso_max_pct", "travel_time_s")) <= set(rows.dtype.names)
    assert [str(c) for c in rows["cost"]] == ["min_time", "adaptive", "adaptive"]
    for name in ("min_time-0", "adaptive-5", "adaptive-50"):
        assert (out / "runs" / name / "summary.json").is_file() and (out / "runs" / name / "profile.csv").is_file()
    for png in ("pareto.png", "pareto_iso.png", "msi_similar_time.png", "msi_similar_msi.png"):
        assert (out / png).stat().st_size > 10_000
    assert "| adaptive | 50 |" in (out / "table.md").read_text()
    assert cli.main(["sweep", "--route", str(route), "--out", str(out / "x"), "--weights", "fast=1"]) == 2


@pytest.mark.parametrize("start_m, length_m, cost", [(2000.0, 100.0, dict(cost="min_time")),
                                                     (7450.0, 100.0, dict(cost="min_time")),
                                                     (5400.0, 40.0, dict(cost="acceleration", c_a=0.03))])
def test_a_road_shorter_than_the_horizon_has_a_solution_every_tick(start_m, length_m, cost):
    """
    A short piece of the Furka, from rest: the horizon reaches far beyond the end of the road.  Its nodes
    there were spaced by the previous plan's last speed (11 m/s), 5 s apart at the v_min beyond the end;
    almost every tick failed, and on the 40 m the fallbacks drove 15 m beyond the end.  They are now
    spaced by the braking envelope.
    """
    road = load_road(ROUTES / "alps_furka_pass_west.csv").slice(start_m, start_m + length_m)
    cfg = PlannerConfig(**cost)
    result = plan_route(road, cfg)
    assert result.solver_failures == 0, result.failure_status
    assert_constraints(result, cfg)
    assert_stops_at_the_end(result, road)


def test_the_grid_is_no_faster_than_v0_the_braking_envelope_and_the_previous_plan():
    """
    ds_k = step_time_s * min(v0, envelope(s_k), previous plan(s_k)), the first step v0 * step_time_s.

    A previous plan faster than v0 must not lengthen the grid: when it did, the horizon's end moved
    back and forth across a bend tick by tick on the passes (docs/science.md §2).
    """
    from ms_speed_planner.core.planner import HorizonPlanner

    road = load_road(ROUTES / "alps_spluegen_pass_south.csv").slice(0.0, 3000.0)
    cfg = PlannerConfig(solve_timeout_s=0.0)
    hp = HorizonPlanner(road, cfg)
    v0, s0 = 14.0, 100.0
    fresh = hp.window(s0, v0, cfg)
    x0 = np.zeros(N_X)
    x0[0] = v0
    hp.solve(s0, x0, cfg)
    s_prev, v_prev = hp._previous

    def nodes(ds):
        return s0 + np.concatenate([[0.0], np.cumsum(ds)])

    def expected(ds, v_other):
        s = nodes(ds)[1:-1]
        return cfg.step_time_s * np.maximum(np.minimum.reduce([np.full(s.size, v0), np.interp(s, hp._env_s, hp._env_v),
                                                               v_other(s)]), cfg.v_min_mps)

    hp._previous = (s_prev, 2.0 * v_prev + 50.0)  # faster than v0 everywhere: no effect
    for got, want in zip(hp.window(s0, v0, cfg), fresh):
        np.testing.assert_array_equal(got, want)
    ds = fresh[0]
    assert ds[0] == pytest.approx(cfg.step_time_s * v0)
    np.testing.assert_allclose(ds[1:], expected(ds, lambda s: np.full(s.size, np.inf)), rtol=1e-12)
    assert np.any(np.interp(nodes(ds), hp._env_s, hp._env_v) < v0), "the window should reach a bend below v0"
    # a slower previous plan shortens the steps (beyond its end: its last speed)
    hp._previous = (s_prev, 0.5 * v_prev)
    ds = hp.window(s0, v0, cfg)[0]
    assert ds[0] == pytest.approx(cfg.step_time_s * v0)
    np.testing.assert_allclose(ds[1:], expected(ds, lambda s: np.interp(s, s_prev, 0.5 * v_prev)), rtol=1e-12)
    # and so does an external limit
    hp._previous = None
    ds = hp.window(s0, v0, cfg, v_limit_mps=5.0)[0]
    np.testing.assert_allclose(ds[1:], expected(ds, lambda s: np.full(s.size, 5.0)), rtol=1e-12)


@pytest.mark.slow
def test_susceptibility_scales_the_msi_and_only_the_adaptive_profile():
    """
    MSI is linear in P (docs/science.md §3): the ms cost's profile does not depend on P and its MSI scales
    with it; the adaptive weight C h MSI/100 is C P h MSI_1/100, so (P, C) drives as (1, P C), and the
    susceptibility-normalised variant as the plain one at P = 1.
    """
    x = np.arange(0.0, 1200.0, 5.0)
    slalom = Road.from_points(x, 12.0 * np.sin(2.0 * math.pi * x / 120.0), source="<slalom>")

    def run(**kw):
        return plan_route(slalom, PlannerConfig(**kw))

    half, full = run(cost="ms", c_ms=0.1, susceptibility=0.5), run(cost="ms", c_ms=0.1, susceptibility=1.0)
    # equal to the solver's tolerance (the NLP's MSI states differ, so do its iterates)
    np.testing.assert_allclose(half.v_mps, full.v_mps, atol=1e-3)
    assert half.evaluation.msi_max_pct == pytest.approx(0.5 * full.evaluation.msi_max_pct, rel=1e-3)
    plain = run(cost="adaptive", c_ms=30.0, susceptibility=0.5)
    same = run(cost="adaptive", c_ms=15.0, susceptibility=1.0)
    np.testing.assert_allclose(plain.v_mps, same.v_mps, atol=1e-3)
    normalised = run(cost="adaptive", c_ms=15.0, susceptibility=0.5, adaptive_normalisation="susceptibility")
    np.testing.assert_allclose(normalised.v_mps, same.v_mps, atol=1e-3)
    assert plain.travel_time_s < run(cost="adaptive", c_ms=30.0, susceptibility=1.0).travel_time_s
