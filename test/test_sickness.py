"""UniPG model: closed-form properties, the two model forms, and the McCauley data."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from conftest import ROOT
from ms_speed_planner.core import sickness
from ms_speed_planner.errors import ConfigError, ProfileError

pytestmark = pytest.mark.unit

P = sickness.SicknessParams()


def _smooth_noise(rng, n, width=6, scale=1.0):
    return scale * np.convolve(rng.normal(0.0, 1.0, n), np.ones(width) / width, "same")


def test_band_pass_has_zero_dc_gain_and_peak_gain_k():
    # d/a = k s / (tau s^2 + s + K): peak |H| = k at w0 = sqrt(K/tau) (closed form)
    a, b = sickness.band_pass_matrices(P.tau_s, P.stiffness_1ps)
    c = np.array([0.0, P.gain])
    for w, expected in [(1e-6, 0.0), (np.sqrt(P.stiffness_1ps / P.tau_s), P.gain)]:
        hjw = c @ np.linalg.solve(1j * w * np.eye(2) - a, b)
        assert abs(abs(hjw) - expected) < 1e-5


def test_steady_curve_alone_makes_no_disturbance():
    t = np.arange(0.0, 600.0, 0.1)
    a_lat = np.full_like(t, 2.0)  # constant 2 m/s^2 from t = 0: a step, then steady
    r = sickness.simulate(t, np.zeros_like(t), a_lat)
    assert r.h[t > 60.0].max() < 1e-6
    assert r.h.max() > 0.1  # the entry (the step) is felt


def test_msi_bounded_by_susceptibility_and_decays_after_stimulus():
    t = np.arange(0.0, 4.0 * 3600.0, 0.25)
    w0 = np.sqrt(P.stiffness_1ps / P.tau_s)
    a = np.where(t < 3.0 * 3600.0, 4.0 * np.sin(w0 * t), 0.0)  # strong stimulus at the centre frequency
    r = sickness.simulate(t, a, a)
    assert r.msi_pct.max() <= 100.0 * P.susceptibility + 1e-9
    assert r.msi_pct.max() > 60.0
    after = r.msi_pct[t >= 3.0 * 3600.0 + 900.0]
    assert np.all(np.diff(after) < 0.0)  # decays once the stimulus has stopped
    assert after[-1] < 0.8 * r.msi_pct.max()


def test_uniform_and_nonuniform_paths_agree_and_continuation_is_exact():
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 1800.0, 0.5)
    a, b = _smooth_noise(rng, t.size), _smooth_noise(rng, t.size)
    ref = sickness.simulate(t, a, b)
    jitter = np.concatenate([[0.0], rng.uniform(-1e-3, 1e-3, t.size - 2), [0.0]])
    other = sickness.simulate(t + jitter, a, b)
    assert np.abs(ref.msi_pct - other.msi_pct).max() < 0.01
    half = t.size // 2
    first = sickness.simulate(t[: half + 1], a[: half + 1], b[: half + 1])
    second = sickness.simulate(t[half:], a[half:], b[half:], initial_state=first.final_state)
    np.testing.assert_allclose(second.msi_pct, ref.msi_pct[half:], atol=1e-8)


def test_simulator_and_casadi_dynamics_agree_on_60_min_random_profile():
    rng = np.random.default_rng(7)
    dt = 0.5
    t = np.arange(0.0, 3600.0 + dt / 2, dt)
    a_long, a_lat = _smooth_noise(rng, t.size, scale=1.5), _smooth_noise(rng, t.size, scale=2.0)
    ref = sickness.simulate(t, a_long, a_lat)

    f = sickness.casadi_time_dynamics(P)
    x, u0, u1 = ca.SX.sym("x", 6), ca.SX.sym("u0", 2), ca.SX.sym("u1", 2)

    def rhs(xx, uu):
        return f(xx, uu[0], uu[1], P.susceptibility)[0]

    um = (u0 + u1) / 2  # inputs piecewise linear between samples, as the simulator assumes
    k1 = rhs(x, u0)
    k2 = rhs(x + dt / 2 * k1, um)
    k3 = rhs(x + dt / 2 * k2, um)
    k4 = rhs(x + dt * k3, u1)
    step = ca.Function("rk4", [x, u0, u1], [x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    roll = step.mapaccum(t.size - 1)
    u = np.vstack([a_long, a_lat])
    xs = np.array(roll(np.zeros(6), u[:, :-1], u[:, 1:]))
    msi_casadi = np.concatenate([[0.0], xs[4]])
    assert ref.msi_pct.max() > 10.0  # a profile that actually makes people sick
    gap = np.abs(msi_casadi - ref.msi_pct).max()
    print(f"simulator vs CasADi RK4 over 60 min: max |dMSI| {gap:.4f} points (max MSI {ref.msi_pct.max():.1f} %)")
    assert gap < 0.2

    # the space-domain form is the time-domain one divided by v
    fs = sickness.casadi_space_dynamics(P)
    x0 = rng.normal(size=6)
    dxdt, h_t = f(x0, 0.3, -1.2, 0.85)
    dxds, h_s = fs(x0, 0.3, -1.2, 25.0, 0.85)
    np.testing.assert_allclose(np.array(dxds), np.array(dxdt) / 25.0, rtol=1e-12)
    assert float(h_t) == pytest.approx(float(h_s))


def _mccauley():
    data = np.loadtxt(ROOT / "test" / "data" / "mccauley_vertical_2h.csv", delimiter=",", comments="#",
                      skiprows=4)
    assert data.shape == (25, 3)
    return data


def test_vertical_channel_reproduces_mccauley_within_12_points_rms():
    errors = []
    for a_rms_g, f_hz, msi_measured in _mccauley():
        dt = min(0.05, 1.0 / (40.0 * f_hz))
        t = np.arange(0.0, 7200.0 + dt / 2, dt)
        a_z = np.sqrt(2.0) * 9.81 * a_rms_g * np.sin(2.0 * np.pi * f_hz * t)
        zero = np.zeros_like(t)
        r = sickness.simulate(t, zero, zero, a_vert_mps2=a_z)
        errors.append(r.msi_pct[-1] - msi_measured)
    rms = float(np.sqrt(np.mean(np.square(errors))))
    print(f"McCauley vertical 2 h: RMS error {rms:.2f} percentage points")
    assert rms <= 12.0


def test_bad_inputs_are_named():
    t = np.arange(5.0)
    with pytest.raises(ProfileError, match="strictly increasing"):
        sickness.simulate(t[::-1], t, t)
    with pytest.raises(ProfileError, match="a_lat_mps2"):
        sickness.simulate(t, t, np.array([0.0, np.nan, 0.0, 0.0, 0.0]))
    with pytest.raises(ProfileError, match="shape"):
        sickness.simulate(t, t[:3], t)
    with pytest.raises(ProfileError, match="initial_state"):
        sickness.simulate(t, t, t, initial_state=np.zeros(3))
    with pytest.raises(ConfigError, match="mu_s"):
        sickness.SicknessParams(mu_s=-1.0)


def test_passenger_estimator_one_message_at_a_time_matches_the_simulator():
    """The node's case (one sample a call, irregular intervals): the scalar step equals simulate()."""
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.01, 0.08, 4000))
    v = 15.0 + 4.0 * np.sin(2.0 * np.pi * 0.12 * t)
    a_lat = 2.0 * np.sin(2.0 * np.pi * 0.09 * t) + 0.3 * rng.standard_normal(t.size)
    params = sickness.SicknessParams(susceptibility=0.6, hill_exponent=1.7)
    est = sickness.PassengerEstimator()
    for ti, vi, ai in zip(t, v, a_lat):
        est.update([ti], [vi], [ai], params)
    a_long = np.concatenate([[0.0], np.diff(v) / np.diff(t)])
    ref = sickness.simulate(t, a_long, a_lat, params=params)
    np.testing.assert_allclose(est.state, ref.final_state, rtol=1e-9, atol=1e-12)
    assert est.msi_pct > 0.5


def test_passenger_estimator_matches_the_simulator_on_odometry_samples():
    # odometry at 20 Hz: speed oscillating, lateral acceleration given; fed in chunks as the node does
    t = np.arange(0.0, 300.0, 0.05)
    v = 20.0 + 3.0 * np.sin(2.0 * np.pi * 0.15 * t)
    a_lat = 1.5 * np.sin(2.0 * np.pi * 0.1 * t)
    est = sickness.PassengerEstimator()
    for start in range(0, t.size, 7):
        est.update(list(t[start:start + 7]), list(v[start:start + 7]), list(a_lat[start:start + 7]), P)
    a_long = np.concatenate([[0.0], np.diff(v) / np.diff(t)])  # backward differences, as the estimator
    ref = sickness.simulate(t, a_long, a_lat)
    assert est.msi_pct == pytest.approx(ref.msi_pct[-1], rel=1e-9)
    assert est.msi_pct > 1.0


def test_the_single_matrix_exponential_equals_scipys_bit_for_bit_and_the_closed_form():
    from scipy.linalg import expm

    rng = np.random.default_rng(3)
    params = sickness.SicknessParams()
    matrices = [rng.normal(size=(4, 4)) * scale for scale in (1e-3, 0.3, 3.0, 30.0)]
    for a, b in (sickness.band_pass_matrices(params.tau_s, params.stiffness_1ps),
                 sickness.integrator_matrices(params.mu_s)):
        for dt in (0.02, 0.1, 0.5123, 7.0):  # the estimator's augmented first-order-hold matrix
            m = np.zeros((4, 4))
            m[:2, :2], m[:2, 2], m[2, 3] = a * dt, b * dt, 1.0
            matrices.append(m)
    matrices += [np.triu(rng.normal(size=(4, 4))), np.diag([1.0, -2.0, 0.5])]  # scipy's own branches
    for m in matrices:
        assert np.array_equal(sickness._expm(m), expm(m))
    t = 0.7
    rotation = sickness._expm(np.array([[0.0, -t], [t, 0.0]]))
    np.testing.assert_allclose(rotation, [[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]], rtol=0, atol=1e-15)
