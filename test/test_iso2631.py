"""ISO 2631-1 Wf weighting and MSDV: the standard's table, closed forms, and scipy as a reference."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from ms_speed_planner.core import iso2631
from ms_speed_planner.errors import ConfigError, ProfileError

pytestmark = pytest.mark.unit

# ISO 2631-1:1997 Table 3, weighting Wf (docs/science.md §4): f [Hz] -> factor
TABLE3_WF = {0.1: 0.695, 0.16: 1.006, 0.2: 0.992, 0.25: 0.854, 0.5: 0.224, 1.0: 0.0235}


def _steady_amplitude(t, y, f_hz, t_from_s):
    """Least-squares amplitude of the f_hz sinusoid in y(t) for t >= t_from_s."""
    m = t >= t_from_s
    w = 2.0 * np.pi * f_hz * t[m]
    coef = np.linalg.lstsq(np.column_stack([np.sin(w), np.cos(w)]), y[m], rcond=None)[0]
    return float(np.hypot(*coef))


@pytest.mark.parametrize("f_hz", sorted(TABLE3_WF))
def test_exact_wf_gain_matches_iso_table_3_within_1_percent(f_hz, record_property):
    gain = iso2631.wf_gain(f_hz)
    deviation = gain / TABLE3_WF[f_hz] - 1.0
    record_property("wf_exact_deviation", deviation)
    print(f"Wf exact {f_hz:5.2f} Hz: {gain:.5f} vs table {TABLE3_WF[f_hz]} ({100 * deviation:+.3f} %)")
    assert abs(deviation) < 0.01


@pytest.mark.parametrize("f_hz", sorted(TABLE3_WF))
def test_zuo_nayfeh_deviation_from_iso_table_3(f_hz, record_property):
    # recorded for the report; the fit is within 1.7 % up to 0.5 Hz and 12 % off at 1 Hz
    gain = iso2631.wf_gain(f_hz, realisation="zuo_nayfeh_5")
    deviation = gain / TABLE3_WF[f_hz] - 1.0
    record_property("wf_zuo_nayfeh_deviation", deviation)
    print(f"Wf Zuo-Nayfeh {f_hz:5.2f} Hz: {gain:.5f} vs table {TABLE3_WF[f_hz]} ({100 * deviation:+.3f} %)")
    assert abs(deviation) < (0.02 if f_hz <= 0.5 else 0.15)


def test_zuo_nayfeh_fit_is_close_to_exact_in_the_sickness_band():
    f = np.linspace(0.1, 0.5, 401)
    rel = iso2631.wf_gain(f, realisation="zuo_nayfeh_5") / iso2631.wf_gain(f) - 1.0
    print(f"Zuo-Nayfeh vs exact, 0.1-0.5 Hz: max |deviation| {100 * np.abs(rel).max():.2f} % "
          f"at {f[np.abs(rel).argmax()]:.3f} Hz")
    assert np.abs(rel).max() < 0.02  # measured 1.70 % (at 0.103 Hz)


def test_dc_gain_is_zero_for_exact_and_0_05_for_zuo_nayfeh():
    assert iso2631.wf_gain(0.0) == 0.0
    assert iso2631.wf_gain(1e-4) < 1e-5  # s^2 high-pass: gain ~ f^2 at low frequency
    assert iso2631.wf_gain(0.0, realisation="zuo_nayfeh_5") == pytest.approx(0.3596 / 7.230, rel=1e-12)
    assert abs(iso2631.wf_gain(0.0, realisation="zuo_nayfeh_5") - 0.05) < 1e-3


def test_exact_transfer_function_orders_and_peak():
    num, den = iso2631.wf_transfer_function()
    assert (len(num) - 1, len(den) - 1) == (4, 8)
    f = np.logspace(-2, 1, 30001)
    g = iso2631.wf_gain(f)
    assert g.shape == f.shape
    assert g.max() == pytest.approx(1.014, abs=1e-3)   # docs/science.md §4: peak about 1.014 near 0.17 Hz
    assert f[g.argmax()] == pytest.approx(0.17, abs=0.01)


@pytest.mark.parametrize("realisation", iso2631.REALISATIONS)
@pytest.mark.parametrize("f_hz", [0.1, 0.16, 0.25, 0.5, 1.0])
def test_weighted_sinusoid_has_steady_amplitude_ratio_wf_gain(realisation, f_hz):
    # closed form: a linear filter scales a sinusoid by |Wf(j 2 pi f)| once the transient is gone
    t = np.arange(0.0, 200.0, 0.01)
    a_w = iso2631.weight_acceleration(t, 2.0 * np.sin(2.0 * np.pi * f_hz * t), realisation=realisation)
    ratio = _steady_amplitude(t, a_w, f_hz, 100.0) / 2.0
    assert ratio == pytest.approx(iso2631.wf_gain(f_hz, realisation=realisation), rel=0.01)


@pytest.mark.parametrize("realisation", iso2631.REALISATIONS)
@pytest.mark.parametrize("dt_s", [0.002, 0.05, 0.5])
def test_weighting_equals_scipy_lsim_on_a_uniform_grid(realisation, dt_s):
    # lsim also holds the input linearly between samples, via a matrix exponential
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 120.0, dt_s)
    a = rng.normal(0.0, 1.0, t.size)
    _, ref, _ = signal.lsim(iso2631.wf_transfer_function(realisation=realisation), a, t)
    a_w = iso2631.weight_acceleration(t, a, realisation=realisation)
    np.testing.assert_allclose(a_w, ref, rtol=0.0, atol=1e-10 * np.abs(ref).max())


@pytest.mark.parametrize("realisation", iso2631.REALISATIONS)
def test_nonuniform_grid_is_stepped_exactly(realisation):
    # an input linear between the knots of a non-uniform grid is also linear between the
    # samples of a fine uniform grid containing those knots: both must give the same a_w
    rng = np.random.default_rng(4)
    fine = np.arange(0, 60001) * 0.01                                   # 600 s at 0.01 s
    knots = np.unique(np.concatenate([[0], np.cumsum(rng.integers(1, 60, 3000)), [fine.size - 1]]))
    knots = knots[knots < fine.size]
    values = rng.normal(0.0, 1.0, knots.size)
    a_fine = np.interp(fine, fine[knots], values)
    ref = iso2631.weight_acceleration(fine, a_fine, realisation=realisation)
    a_w = iso2631.weight_acceleration(fine[knots], values, realisation=realisation)
    np.testing.assert_allclose(a_w, ref[knots], rtol=0.0, atol=1e-9 * np.abs(ref).max())


@pytest.mark.parametrize("f_hz", [0.1, 0.2, 0.5])
def test_msdv_of_a_sinusoid(f_hz):
    # closed form: MSDV(T) = A |Wf(f)| sqrt(T/2) for a_w = A |Wf| sin(...) over T >> 1/f
    amplitude, duration = 1.5, 1800.0
    t = np.arange(0.0, duration + 0.025, 0.05)
    a_w = iso2631.weight_acceleration(t, amplitude * np.sin(2.0 * np.pi * f_hz * t))
    dose = iso2631.msdv(t, a_w)
    assert dose[0] == 0.0
    assert np.all(np.diff(dose) >= 0.0)
    expected = amplitude * iso2631.wf_gain(f_hz) * np.sqrt(duration / 2.0)
    assert dose[-1] == pytest.approx(expected, rel=0.01)


def test_msdv_of_a_constant_is_exact_and_the_rule_is_trapezoidal():
    t = np.linspace(0.0, 100.0, 11)
    np.testing.assert_allclose(iso2631.msdv(t, np.full(11, 0.4)), 0.4 * np.sqrt(t), rtol=1e-14)
    # one step of 2 s from a_w = 1 to 3 m/s^2: (1 + 9) / 2 * 2 = 10 m^2/s^3
    np.testing.assert_allclose(iso2631.msdv([0.0, 2.0], [1.0, 3.0]), [0.0, np.sqrt(10.0)], rtol=1e-15)


@pytest.mark.parametrize("realisation", iso2631.REALISATIONS)
def test_msi_iso_is_msdv_of_the_weighted_vector_over_3_and_monotone(realisation):
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 600.0, 0.1)
    a_t = np.convolve(rng.normal(0.0, 1.0, t.size), np.ones(20) / 20, "same")
    a_n = np.convolve(rng.normal(0.0, 1.0, t.size), np.ones(40) / 40, "same")
    msi = iso2631.msi_iso_pct(t, a_t, a_n, realisation=realisation)
    assert msi[0] == 0.0
    assert np.all(np.diff(msi) >= 0.0)
    w_t = iso2631.weight_acceleration(t, a_t, realisation=realisation)
    w_n = iso2631.weight_acceleration(t, a_n, realisation=realisation)
    dose = np.sqrt(iso2631.msdv(t, w_t) ** 2 + iso2631.msdv(t, w_n) ** 2)
    np.testing.assert_allclose(msi, dose / 3.0, rtol=1e-12)
    # one axis alone, the same axis on both, and Km
    zero = np.zeros_like(t)
    np.testing.assert_allclose(iso2631.msi_iso_pct(t, a_t, zero, realisation=realisation),
                               iso2631.msdv(t, w_t) / 3.0, rtol=1e-12)
    np.testing.assert_allclose(iso2631.msi_iso_pct(t, a_t, a_t, realisation=realisation),
                               np.sqrt(2.0) * iso2631.msdv(t, w_t) / 3.0, rtol=1e-12)
    np.testing.assert_allclose(iso2631.msi_iso_pct(t, a_t, a_n, realisation=realisation, km=0.5),
                               1.5 * msi, rtol=1e-12)


def test_steady_curve_inflates_zuo_nayfeh_dose_only():
    t = np.arange(0.0, 600.0, 0.1)
    a_n = np.full_like(t, 2.0)  # a steady curve from t = 0
    exact = iso2631.msi_iso_pct(t, np.zeros_like(t), a_n)
    fit = iso2631.msi_iso_pct(t, np.zeros_like(t), a_n, realisation="zuo_nayfeh_5")
    assert exact[-1] - exact[t.searchsorted(60.0)] < 1e-6   # exact Wf forgets the steady part
    assert fit[-1] > 2.0 * exact[-1]


def test_bad_arguments_raise():
    t = np.arange(5.0)
    with pytest.raises(ConfigError, match="realisation"):
        iso2631.wf_gain(0.1, realisation="butterworth")
    with pytest.raises(ConfigError, match="realisation"):
        iso2631.weight_acceleration(t, t, realisation="wk")
    with pytest.raises(ProfileError, match="strictly increasing"):
        iso2631.weight_acceleration(t[::-1], t)
    with pytest.raises(ProfileError, match="shape"):
        iso2631.msdv(t, t[:-1])
    with pytest.raises(ProfileError, match="not finite"):
        iso2631.msi_iso_pct(t, t, np.array([0.0, 1.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ConfigError, match="km"):
        iso2631.msi_iso_pct(t, t, t, km=0.0)
