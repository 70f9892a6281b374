"""evaluate_profile: consistency with the two models, and the checks of its input."""

from __future__ import annotations

import numpy as np
import pytest

from ms_speed_planner.core import iso2631, sickness
from ms_speed_planner.errors import ConfigError, ProfileError
from ms_speed_planner.core.evaluation import ProfileEvaluation, evaluate_profile

pytestmark = pytest.mark.unit


def _profile(seed=0, duration_s=900.0, dt_s=0.1):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, dt_s)
    smooth = np.ones(25) / 25
    a_t = 1.5 * np.convolve(rng.normal(0.0, 1.0, t.size), smooth, "same")
    a_n = 2.5 * np.convolve(rng.normal(0.0, 1.0, t.size), smooth, "same")
    return t, a_t, a_n


def test_shapes_and_summary_figures_are_consistent():
    t, a_t, a_n = _profile()
    ev = evaluate_profile(t, a_t, a_n)
    assert isinstance(ev, ProfileEvaluation)
    for series in (ev.t_s, ev.h, ev.msi_pct, ev.msi_iso_pct):
        assert isinstance(series, np.ndarray) and series.shape == t.shape
    np.testing.assert_array_equal(ev.t_s, t)
    assert ev.duration_s == pytest.approx(t[-1] - t[0])
    assert ev.msi_max_pct == ev.msi_pct.max()
    assert ev.msi_final_pct == ev.msi_pct[-1]
    assert ev.msi_iso_max_pct == ev.msi_iso_pct.max() == ev.msi_iso_pct[-1]
    assert ev.h_max == ev.h.max()
    assert 0.0 <= ev.h.min() and ev.h_max < 1.0
    assert 0.0 < ev.msi_max_pct <= 85.0
    assert np.all(np.diff(ev.msi_iso_pct) >= 0.0)
    for value in (ev.duration_s, ev.msi_max_pct, ev.msi_final_pct, ev.msi_iso_max_pct, ev.h_max):
        assert type(value) is float


def test_maximum_and_final_msi_differ_once_the_stimulus_stops():
    t, a_t, a_n = _profile(seed=4)
    quiet = t > 300.0
    a_t[quiet], a_n[quiet] = 0.0, 0.0
    ev = evaluate_profile(t, a_t, a_n, sickness=sickness.SicknessParams(mu_s=60.0))
    assert ev.msi_max_pct == ev.msi_pct.max() > 1.5 * ev.msi_final_pct
    assert ev.msi_final_pct == ev.msi_pct[-1]
    assert ev.msi_iso_max_pct == ev.msi_iso_pct[-1]   # the ISO dose never decreases


def test_msi_is_that_of_sickness_simulate_and_iso_that_of_iso2631():
    t, a_t, a_n = _profile(seed=1)
    ev = evaluate_profile(list(t), list(a_t), list(a_n))   # sequences are accepted too
    ref = sickness.simulate(t, a_t, a_n)
    np.testing.assert_array_equal(ev.h, ref.h)
    np.testing.assert_array_equal(ev.msi_pct, ref.msi_pct)
    np.testing.assert_array_equal(ev.msi_iso_pct, iso2631.msi_iso_pct(t, a_t, a_n))


def test_sickness_parameters_and_iso_filter_are_passed_through():
    t, a_t, a_n = _profile(seed=2)
    params = sickness.SicknessParams(mu_s=720.0, susceptibility=0.5)
    ev = evaluate_profile(t, a_t, a_n, sickness=params, iso_filter="zuo_nayfeh_5")
    np.testing.assert_array_equal(ev.msi_pct, sickness.simulate(t, a_t, a_n, params=params).msi_pct)
    np.testing.assert_array_equal(ev.msi_iso_pct,
                                  iso2631.msi_iso_pct(t, a_t, a_n, realisation="zuo_nayfeh_5"))
    default = evaluate_profile(t, a_t, a_n)
    assert ev.msi_max_pct != default.msi_max_pct
    assert ev.msi_iso_max_pct != default.msi_iso_max_pct


def test_nonuniform_time_is_accepted():
    t, a_t, a_n = _profile(seed=3, duration_s=60.0)  # sickness.simulate steps slowly off-grid
    t = t + np.random.default_rng(3).uniform(0.0, 0.05, t.size)   # steps stay > 0
    ev = evaluate_profile(t, a_t, a_n)
    np.testing.assert_array_equal(ev.msi_pct, sickness.simulate(t, a_t, a_n).msi_pct)


_T = [0.0, 0.1, 0.2, 0.3]
_Z = [0.0, 0.0, 0.0, 0.0]


@pytest.mark.parametrize(("t_s", "a_t", "a_n", "expected"), [
    (_T, _Z, [0.0, 0.1, np.nan, 0.0], r"a_n_mps2 in row 3 is not finite \(nan\)"),
    (_T, [0.0, np.inf, 0.0, 0.0], _Z, r"a_t_mps2 in row 2 is not finite \(inf\)"),
    ([0.0, np.nan, 0.2, 0.3], _Z, _Z, r"t_s in row 2 is not finite"),
    ([0.0, 0.1, 0.1, 0.3], _Z, _Z, r"t_s is not strictly increasing at row 3"),
    ([0.0, 0.2, 0.1, 0.3], _Z, _Z, r"t_s is not strictly increasing at row 3 \(0.1 s after 0.2 s"),
    (_T, ["0", "0", "abc", "0"], _Z, r"a_t_mps2 in row 3 is not a number: 'abc'"),
    (_T, _Z, _Z[:3], r"columns differ in length: t_s 4, a_t_mps2 4, a_n_mps2 3"),
    ([0.0], [0.0], [0.0], r"a profile needs at least 2 samples, got 1"),
    ([], [], [], r"a profile needs at least 2 samples, got 0"),
    (np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)), r"t_s must be 1-D, got shape \(2, 2\)"),
    (1.0, 1.0, 1.0, r"t_s must be 1-D"),
])
def test_bad_profiles_raise_profile_error_naming_source_and_problem(t_s, a_t, a_n, expected):
    with pytest.raises(ProfileError, match=r"^drive\.csv: " + expected):
        evaluate_profile(t_s, a_t, a_n, source="drive.csv")


def test_default_source_and_unknown_iso_filter():
    with pytest.raises(ProfileError, match=r"^<arrays>: "):
        evaluate_profile([1.0, 0.0], [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ConfigError, match="butterworth"):
        evaluate_profile(_T, _Z, _Z, iso_filter="butterworth")
