"""
Bad input to the Python API: the project's errors, naming the input, and results that cannot be changed.

Each case was a bare ValueError, IndexError, TypeError or hang, or a silently wrong result, before.
"""

from __future__ import annotations

import numpy as np
import pytest

from ms_speed_planner.config import PlannerConfig, read_parameter_file
from ms_speed_planner.core import sickness
from ms_speed_planner.core.evaluation import evaluate_profile
from ms_speed_planner.core.road import Road
from ms_speed_planner.core.simulation import plan_route
from ms_speed_planner.core.vehicle import deceleration_profile, final_stop, ramp_state
from ms_speed_planner.errors import ConfigError, InputError, ProfileError, RoadError
from ms_speed_planner.io.results import read_profile

pytestmark = pytest.mark.unit


def test_read_profile_names_the_file_and_keeps_one_row_1d(tmp_path):
    for name, text in (("missing.csv", None), ("empty.csv", ""), ("header.csv", "t_s,v_mps\n")):
        path = tmp_path / name
        if text is not None:
            path.write_text(text)
        with pytest.raises(ProfileError, match=name):
            read_profile(path)
    (tmp_path / "one.csv").write_text("t_s,v_mps\n1,2\n")
    assert read_profile(tmp_path / "one.csv")["v_mps"].shape == (1,)


def test_an_evaluation_is_its_own_read_only_copy():
    t = np.arange(0.0, 10.0, 0.1)
    ev = evaluate_profile(t, 0.3 * np.sin(t), 0.0 * t)
    t *= 100.0
    assert ev.t_s[-1] == pytest.approx(9.9) and ev.duration_s == pytest.approx(9.9)
    with pytest.raises(ValueError):
        ev.msi_pct[:] = 99.0


def test_the_passenger_estimator_refuses_ragged_or_non_finite_samples_and_stays_usable():
    params = sickness.SicknessParams()
    est = sickness.PassengerEstimator()
    with pytest.raises(ProfileError, match="differ in length"):
        est.update([0.0, 1.0, 2.0, 3.0], [1.0, 2.0], [0.0] * 4, params)
    with pytest.raises(ProfileError, match="v_mps has non-finite"):
        est.update([0.0, 1.0], [1.0, np.nan], [0.0, 0.0], params)
    assert est.update([2.0], [1.0], [0.0], params) == 1 and np.all(np.isfinite(est.state))
    with pytest.raises(ProfileError, match="initial_state has non-finite"):
        sickness.simulate([0.0, 1.0], [0.0, 0.0], [0.0, 0.0], initial_state=[np.nan] * 6)


def test_time_steps_must_be_positive_and_finite():
    with pytest.raises(InputError, match="dt_s"):
        ramp_state(0.0, 0.0, 10.0, np.inf, accel_mps2=1.0, decel_mps2=1.0, j_max_mps3=1.0)
    with pytest.raises(InputError, match="dt_s"):
        final_stop(10.0, 0.0, 50.0, dt_s=0.0)


def test_the_fallback_deceleration_holds_v_min_with_zero_jerk():
    v, a, j = deceleration_profile(10.0, 0.0, np.linspace(0.0, 100.0, 6), decel_mps2=1.47, j_max_mps3=3.0,
                                   v_min_mps=1.0)
    hold = np.isclose(v, 1.0, rtol=0.0, atol=1e-9)
    assert hold.sum() >= 3 and np.all(a[hold] == 0.0) and np.all(j[hold] == 0.0)


def test_road_slices_and_samples():
    road = Road.from_points(np.linspace(0.0, 200.0, 5), np.zeros(5))
    part = road.slice(50.0, 150.0)
    assert part.waypoint_s_m[0] == 0.0 and part.waypoint_s_m[-1] == pytest.approx(part.length_m)
    for call in (lambda: road.slice(10.0, 10.0 + 1e-12), lambda: road.resample(1e-300),
                 lambda: road.with_speed_limits(["a"], [1.0], [1.0])):
        with pytest.raises(RoadError, match="<arrays>"):
            call()


def test_config_errors_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="unknown parameter"):
        PlannerConfig().replace(foo=1)
    with pytest.raises(TypeError):
        PlannerConfig("min_time")   # keyword-only
    path = tmp_path / "p.yaml"
    path.write_text("planner:\n  ros__parameters: [1, 2]\n")
    with pytest.raises(ConfigError, match="must map parameter names"):
        read_parameter_file(path)


def test_plan_route_refuses_what_it_cannot_plan():
    cfg = PlannerConfig(horizon_steps=20)
    road = Road.from_points([0.0, 100.0, 200.0], [0.0] * 3, speed_limit_mps=0.3)
    with pytest.raises(InputError, match="below v_min_mps"):
        plan_route(road, cfg)
    with pytest.raises(InputError, match="max_ticks"):
        plan_route(Road.from_points([0.0, 200.0], [0.0, 0.0]), cfg, max_ticks=0)
