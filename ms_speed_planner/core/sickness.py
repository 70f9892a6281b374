"""
UniPG motion-sickness model (Braccesi & Cianetti 2011), as publicly reconstructed.

Structure and parameters follow docs/science.md §3 (TU Berlin
reconstruction, files ParameterBarccesiUNIPG.m and UNIPG_Modell.slx). Per
horizontal axis i (longitudinal, lateral) a band-pass with zero DC gain::

    d_i / a_i = k s / (tau s^2 + s + K)
    c^2 = d_long^2 + d_lat^2 (+ d_vert^2 for the validation channel)
    h   = (c/b)^n / (1 + (c/b)^n)                      Hill function, in [0, 1)
    mu^2 MSI'' + 2 mu MSI' + MSI = 100 P h             MSI in percent

Two forms that agree (see ``test/test_sickness.py``):

* :func:`simulate`, the numerical simulator: exact discretisation of each
  linear block with a first-order hold (piecewise-linear input between
  samples), vectorised with ``scipy.signal.lfilter`` on a uniform grid.
* :func:`casadi_time_dynamics` and :func:`casadi_space_dynamics`, CasADi SX
  functions of the same ODE for the optimiser (d/ds = (1/v) d/dt).

State layout (:data:`STATE_NAMES`): the two filter states of the longitudinal
axis, the two of the lateral axis, then MSI [%] and its rate [%/s]. When a
vertical input is given to :func:`simulate`, its two filter states follow.
"""

from __future__ import annotations

import dataclasses
import math
from functools import lru_cache

import numpy as np
from scipy.linalg import bandwidth, expm
from scipy.signal import lfilter

try:  # the steps of scipy's expm, called without its per-call overhead (see _expm)
    from scipy.linalg._matfuncs_expm import pade_UV_calc, pick_pade_structure
except ImportError:  # pragma: no cover - a scipy without them: its public expm
    pade_UV_calc = pick_pade_structure = None
_bandwidth = getattr(bandwidth, "__wrapped__", bandwidth)  # without scipy's wrapper for stacks (7 us -> 1.5 us)

from ms_speed_planner.errors import ConfigError, ProfileError

STATE_NAMES = ("q1_long", "q2_long", "q1_lat", "q2_lat", "msi_pct", "msi_rate_pctps")
"""Names of the six horizontal-model states, in order."""
N_STATES = len(STATE_NAMES)
MSI_INDEX = 4


@dataclasses.dataclass(frozen=True)
class SicknessParams:
    """
    Parameters of the UniPG model (defaults: docs/science.md §3 table).

    Attributes
    ----------
    tau_s : float
        Horizontal band-pass coefficient tau [s].
    stiffness_1ps : float
        Horizontal band-pass coefficient K [1/s]; centre frequency sqrt(K/tau) rad/s.
    gain : float
        Horizontal band-pass gain k [1] (peak gain of the filter).
    tau_vertical_s, stiffness_vertical_1ps, gain_vertical : float
        The same for the vertical channel (validation only).
    hill_exponent : float
        Hill exponent n [1].
    hill_b_mps2 : float
        Hill half-saturation conflict b [m/s^2].
    mu_s : float
        Time constant mu of the second-order leaky integrator [s].
    susceptibility : float
        Susceptibility P [1]; MSI saturates at 100 P %.
    """

    tau_s: float = 0.6
    stiffness_1ps: float = 0.84
    gain: float = 1.414
    tau_vertical_s: float = 2.4
    stiffness_vertical_1ps: float = 3.36
    gain_vertical: float = 1.0
    hill_exponent: float = 2.0
    hill_b_mps2: float = 0.7
    mu_s: float = 900.0
    susceptibility: float = 0.85

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not np.isfinite(value) or value <= 0.0:
                raise ConfigError(f"SicknessParams.{f.name} must be finite and > 0, got {value!r}")
        if self.susceptibility > 1.0:
            raise ConfigError(f"SicknessParams.susceptibility must be <= 1, got {self.susceptibility!r}")


@dataclasses.dataclass(frozen=True)
class SicknessSeries:
    """
    Output of :func:`simulate`.

    Attributes
    ----------
    h : numpy.ndarray
        Instantaneous disturbance h(t) [1], in [0, 1).
    msi_pct : numpy.ndarray
        Motion-sickness incidence MSI(t) [%].
    final_state : numpy.ndarray
        Model state at the last sample (layout :data:`STATE_NAMES`, plus two
        vertical filter states when a vertical input was given); pass it as
        ``initial_state`` to continue the simulation.
    """

    h: np.ndarray
    msi_pct: np.ndarray
    final_state: np.ndarray


def band_pass_matrices(tau_s: float, stiffness_1ps: float) -> tuple[np.ndarray, np.ndarray]:
    """
    Return (A, B) of one band-pass axis: q1' = q2, q2' = (a - q2 - K q1) / tau.

    The output is d = k q2 (docs/science.md §3, state-space realisation).
    """
    a = np.array([[0.0, 1.0], [-stiffness_1ps / tau_s, -1.0 / tau_s]])
    b = np.array([0.0, 1.0 / tau_s])
    return a, b


def integrator_matrices(mu_s: float) -> tuple[np.ndarray, np.ndarray]:
    """
    Return (A, B) of the MSI stage m1' = m2, m2' = (u - m1 - 2 mu m2) / mu^2, u = 100 P h.
    """
    a = np.array([[0.0, 1.0], [-1.0 / mu_s**2, -2.0 / mu_s]])
    b = np.array([0.0, 1.0 / mu_s**2])
    return a, b


def hill(c2: np.ndarray, params: SicknessParams) -> np.ndarray:
    """
    Return the Hill function h = (c/b)^n / (1 + (c/b)^n) of the squared conflict c^2 [m^2/s^4].
    """
    r = (np.asarray(c2) / params.hill_b_mps2**2) ** (params.hill_exponent / 2.0)
    return r / (1.0 + r)


def _expm(m: np.ndarray) -> np.ndarray:
    """
    Matrix exponential of one square matrix, bit for bit as ``scipy.linalg.expm``.

    For a matrix neither diagonal nor triangular, it runs the same steps
    (Pade structure, Pade approximant, squarings) as scipy 1.17's expm, whose
    checks and loop over a stack cost about 10 us of its 15 us on a 4 x 4
    matrix; the passenger estimator calls it twice for each odometry
    message whose time step is new (docs/performance.md).  Any other matrix,
    or a scipy without those steps, goes to ``scipy.linalg.expm``.
    """
    if pick_pade_structure is None or m.ndim != 2 or m.dtype != np.float64 or 0 in _bandwidth(m):
        return expm(m)
    work = np.empty((5, *m.shape))
    work[0] = m
    order, squarings = pick_pade_structure(work)
    if order < 0 or pade_UV_calc(work, order) != 0:
        return expm(m)  # it raises the error
    out = work[0]
    for _ in range(squarings):
        out = out @ out
    return out


@lru_cache(maxsize=4096)
def _foh(a_key: tuple, b_key: tuple, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact first-order-hold discretisation: x+ = Phi x + G0 u_k + G1 (u_k+1 - u_k)."""
    a = np.array(a_key).reshape(2, 2)
    b = np.array(b_key)
    m = np.zeros((4, 4))
    m[:2, :2] = a * dt_s
    m[:2, 2] = b * dt_s
    m[2, 3] = 1.0
    e = _expm(m)
    return e[:2, :2], e[:2, 2], e[:2, 3]


def _foh_batch(a: np.ndarray, b: np.ndarray, dt_s: np.ndarray) -> tuple[np.ndarray, ...]:
    """Vectorised :func:`_foh` over an array of steps."""
    m = np.zeros((dt_s.size, 4, 4))
    m[:, :2, :2] = a[None] * dt_s[:, None, None]
    m[:, :2, 2] = b[None] * dt_s[:, None]
    m[:, 2, 3] = 1.0
    e = _expm_batch(m)
    return e[:, :2, :2], e[:, :2, 2], e[:, :2, 3]


def _expm_batch(m: np.ndarray, *, degree: int = 16) -> np.ndarray:
    """
    Matrix exponential of a stack of small matrices: Taylor series with scaling and squaring.

    Vectorised over the stack (scipy's expm loops over it in Python).  After
    scaling to a norm <= 0.5 the truncation error of degree 16 is below 1e-20.
    """
    norm = np.abs(m).sum(axis=-2).max(axis=-1).max() if m.size else 0.0
    squarings = max(0, int(np.ceil(np.log2(norm / 0.5)))) if norm > 0.5 else 0
    x = m / 2.0**squarings
    term = np.broadcast_to(np.eye(m.shape[-1]), m.shape).copy()
    out = term.copy()
    for k in range(1, degree + 1):
        term = term @ x / k
        out += term
    for _ in range(squarings):
        out = out @ out
    return out


def _lti2_uniform(phi: np.ndarray, v: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """
    States of x[k+1] = phi x[k] + v[k], x[0] = x0, for a 2x2 phi, via lfilter.

    ``v`` has shape (n-1, 2); returns shape (n, 2). Uses the adjugate form
    (zI - phi)^-1 = adj / det, which also holds for a repeated eigenvalue.
    """
    n = v.shape[0] + 1
    # x0 enters as an impulse one step before the first input
    u = np.vstack([x0[None, :], v, np.zeros((1, 2))])
    den = np.array([1.0, -np.trace(phi), np.linalg.det(phi)])
    x1 = lfilter([0.0, 1.0, -phi[1, 1]], den, u[:, 0]) + lfilter([0.0, 0.0, phi[0, 1]], den, u[:, 1])
    x2 = lfilter([0.0, 0.0, phi[1, 0]], den, u[:, 0]) + lfilter([0.0, 1.0, -phi[0, 0]], den, u[:, 1])
    return np.column_stack([x1, x2])[1:n + 1]


def _simulate_block(a: np.ndarray, b: np.ndarray, t_s: np.ndarray, u: np.ndarray, x0: np.ndarray,
                    uniform: bool) -> np.ndarray:
    """Exact FOH response of one 2-state LTI block to samples u(t); returns states (n, 2)."""
    dt = np.diff(t_s)
    du = np.diff(u)
    if dt.size == 1:   # one interval (the estimator's every message): no recursion to set up
        phi, g0, g1 = _foh(tuple(a.ravel()), tuple(b), float(dt[0]))
        return np.vstack([x0, phi @ x0 + u[0] * g0 + du[0] * g1])
    if uniform:
        phi, g0, g1 = _foh(tuple(a.ravel()), tuple(b), float(dt.mean()))
        v = u[:-1, None] * g0[None, :] + du[:, None] * g1[None, :]
        return _lti2_uniform(phi, v, x0)
    phi, g0, g1 = _foh_batch(a, b, dt)
    v = u[:-1, None] * g0 + du[:, None] * g1
    x = np.empty((t_s.size, 2))
    x[0] = x0
    for k in range(dt.size):
        x[k + 1] = phi[k] @ x[k] + v[k]
    return x


@lru_cache(maxsize=4096)
def _foh_floats(tau_s: float, stiffness_1ps: float, mu_s: float, dt_s: float) -> tuple[tuple, tuple]:
    """The band-pass's and the MSI stage's :func:`_foh` over ``dt_s``, as flat tuples of floats."""
    out = []
    for a, b in (band_pass_matrices(tau_s, stiffness_1ps), integrator_matrices(mu_s)):
        phi, g0, g1 = _foh(tuple(a.ravel()), tuple(b), dt_s)
        out.append((*phi.ravel().tolist(), *g0.tolist(), *g1.tolist()))
    return out[0], out[1]


def _one_interval(state: np.ndarray, dt_s: float, a_long: list, a_lat: list, params: SicknessParams) -> np.ndarray:
    """
    :func:`simulate` over one interval from ``state`` (horizontal model), in scalar arithmetic.

    The same first-order-hold steps as :func:`_simulate_block`, for the
    estimator's every message, where numpy's per-call overhead was most of
    the cost.
    """
    bp, mi = _foh_floats(params.tau_s, params.stiffness_1ps, params.mu_s, float(dt_s))

    def block(c, x1, x2, u0, u1):
        du = u1 - u0
        return (c[0] * x1 + c[1] * x2 + u0 * c[4] + du * c[6], c[2] * x1 + c[3] * x2 + u0 * c[5] + du * c[7])

    q1, q2, l1, l2, m1, m2 = (float(x) for x in state)
    filt = (*block(bp, q1, q2, float(a_long[0]), float(a_long[1])),
            *block(bp, l1, l2, float(a_lat[0]), float(a_lat[1])))  # q1, q2 long, q1, q2 lat
    scale = 100.0 * params.susceptibility
    m = block(mi, m1, m2, scale * conflict_from_state((q1, q2, l1, l2), params),
              scale * conflict_from_state(filt, params))
    return np.array([*filt, *m])


def simulate(t_s, a_long_mps2, a_lat_mps2, *, params: SicknessParams = SicknessParams(),
             a_vert_mps2=None, initial_state=None) -> SicknessSeries:
    """
    Simulate h(t) and MSI(t) of the UniPG model from sampled accelerations.

    Each linear block is discretised exactly with a first-order hold (the
    input is piecewise linear between samples); h is evaluated at the samples
    and held first-order into the MSI stage.  On a uniform grid the recursion
    runs in ``scipy.signal.lfilter``; otherwise each step has its own exact
    transition matrix.

    Parameters
    ----------
    t_s : array_like
        Sample times [s], strictly increasing, at least two.
    a_long_mps2, a_lat_mps2 : array_like
        Longitudinal and lateral acceleration [m/s^2] at the samples.
    params : SicknessParams, optional
        Model parameters.
    a_vert_mps2 : array_like, optional
        Vertical acceleration [m/s^2] for the vertical channel (validation).
    initial_state : array_like, optional
        State at ``t_s[0]`` (default zeros: start of a trip).

    Returns
    -------
    SicknessSeries
    """
    t = np.asarray(t_s, dtype=float)
    channels = [np.asarray(a_long_mps2, dtype=float), np.asarray(a_lat_mps2, dtype=float)]
    if a_vert_mps2 is not None:
        channels.append(np.asarray(a_vert_mps2, dtype=float))
    if t.ndim != 1 or t.size < 2:
        raise ProfileError(f"t_s must be a 1-D array of at least 2 samples, got shape {t.shape}")
    for name, ch in zip(("a_long_mps2", "a_lat_mps2", "a_vert_mps2"), channels):
        if ch.shape != t.shape:
            raise ProfileError(f"{name} has shape {ch.shape}, t_s has {t.shape}")
        if not np.all(np.isfinite(ch)):
            raise ProfileError(f"{name} has non-finite values (first at index {np.flatnonzero(~np.isfinite(ch))[0]})")
    dt = np.diff(t)
    if not np.all(np.isfinite(t)) or np.any(dt <= 0.0):
        raise ProfileError("t_s must be finite and strictly increasing")
    n_state = N_STATES + (2 if a_vert_mps2 is not None else 0)
    x0 = np.zeros(n_state) if initial_state is None else np.asarray(initial_state, dtype=float)
    if x0.shape != (n_state,):
        raise ProfileError(f"initial_state must have {n_state} entries, got shape {x0.shape}")
    if not np.all(np.isfinite(x0)):
        raise ProfileError(f"initial_state has non-finite values: {x0.tolist()}")
    uniform = bool(np.ptp(dt) <= 1e-9 * dt.mean())

    filt_a, filt_b = band_pass_matrices(params.tau_s, params.stiffness_1ps)
    q_long = _simulate_block(filt_a, filt_b, t, channels[0], x0[0:2], uniform)
    q_lat = _simulate_block(filt_a, filt_b, t, channels[1], x0[2:4], uniform)
    c2 = (params.gain * q_long[:, 1]) ** 2 + (params.gain * q_lat[:, 1]) ** 2
    finals = [q_long[-1], q_lat[-1]]
    if a_vert_mps2 is not None:
        va, vb = band_pass_matrices(params.tau_vertical_s, params.stiffness_vertical_1ps)
        q_vert = _simulate_block(va, vb, t, channels[2], x0[6:8], uniform)
        c2 = c2 + (params.gain_vertical * q_vert[:, 1]) ** 2
    h = hill(c2, params)
    ia, ib = integrator_matrices(params.mu_s)
    m = _simulate_block(ia, ib, t, 100.0 * params.susceptibility * h, x0[4:6], uniform)
    finals.append(m[-1])
    if a_vert_mps2 is not None:
        finals.append(q_vert[-1])
    return SicknessSeries(h=h, msi_pct=m[:, 0], final_state=np.concatenate(finals))


def conflict_from_state(x, params: SicknessParams = SicknessParams()):
    """
    Return h from a model state (numpy or CasADi): c^2 = (k q2_long)^2 + (k q2_lat)^2.
    """
    c2 = (params.gain * x[1]) ** 2 + (params.gain * x[3]) ** 2
    if params.hill_exponent == 2.0:
        b2 = params.hill_b_mps2**2
        return c2 / (b2 + c2)  # n = 2: smooth, no square root (docs/science.md §3)
    r = (c2 / params.hill_b_mps2**2) ** (params.hill_exponent / 2.0)
    return r / (1.0 + r)


def time_derivative(x, a_long, a_lat, susceptibility, params: SicknessParams = SicknessParams()):
    """
    Return (dx/dt, h) of the six-state horizontal model; works on numpy and CasADi SX/MX.

    Parameters
    ----------
    x : sequence
        State (layout :data:`STATE_NAMES`).
    a_long, a_lat : scalar or symbol
        Longitudinal and lateral acceleration [m/s^2].
    susceptibility : scalar or symbol
        P [1], kept an input so the optimiser can tune it at run time.
    """
    tau, stiff, mu = params.tau_s, params.stiffness_1ps, params.mu_s
    h = conflict_from_state(x, params)
    dx = [
        x[1],
        (a_long - x[1] - stiff * x[0]) / tau,
        x[3],
        (a_lat - x[3] - stiff * x[2]) / tau,
        x[5],
        (100.0 * susceptibility * h - x[4] - 2.0 * mu * x[5]) / mu**2,
    ]
    return dx, h


def casadi_time_dynamics(params: SicknessParams = SicknessParams()):
    """
    Return the CasADi SX function ``unipg_t(x[6], a_long, a_lat, P) -> (dx/dt[6], h)``.
    """
    import casadi as ca

    x = ca.SX.sym("x", N_STATES)
    a_long, a_lat, p = ca.SX.sym("a_long"), ca.SX.sym("a_lat"), ca.SX.sym("P")
    dx, h = time_derivative(x, a_long, a_lat, p, params)
    return ca.Function("unipg_t", [x, a_long, a_lat, p], [ca.vertcat(*dx), h],
                       ["x", "a_long", "a_lat", "P"], ["xdot", "h"])


def casadi_space_dynamics(params: SicknessParams = SicknessParams()):
    """
    Return the CasADi SX function ``unipg_s(x[6], a_long, a_lat, v, P) -> (dx/ds[6], h)``.

    Space domain (Gao et al. 2012): dx/ds = (dx/dt) / v, v [m/s] > 0.
    """
    import casadi as ca

    x = ca.SX.sym("x", N_STATES)
    a_long, a_lat, v, p = ca.SX.sym("a_long"), ca.SX.sym("a_lat"), ca.SX.sym("v"), ca.SX.sym("P")
    dx, h = time_derivative(x, a_long, a_lat, p, params)
    return ca.Function("unipg_s", [x, a_long, a_lat, v, p], [ca.vertcat(*dx) / v, h],
                       ["x", "a_long", "a_lat", "v", "P"], ["dxds", "h"])


class PassengerEstimator:
    """
    UniPG state of a passenger, integrated from measured motion.

    Longitudinal acceleration: given, or the speed change between consecutive
    samples divided by their time difference (backward differences).
    Lateral acceleration: as given (the node passes v * yaw rate).
    :func:`simulate` (exact, first-order hold) continues the state over each
    interval.  An interval longer than ``max_gap_s`` is a gap, not exposure:
    the state is held over it and integration restarts at the next sample.
    Samples not after the last one are ignored (the caller rejects them).

    Parameters
    ----------
    max_gap_s : float
        Longest interval between samples that is integrated [s].
    """

    def __init__(self, *, max_gap_s: float = math.inf) -> None:
        if not max_gap_s > 0.0:
            raise ProfileError(f"max_gap_s must be > 0, got {max_gap_s!r}")
        self.max_gap_s = float(max_gap_s)
        self.reset()

    def reset(self) -> None:
        """Start a new trip: every state at 0, no previous sample."""
        self.state = np.zeros(N_STATES)
        self.a_long_mps2 = 0.0
        self.a_lat_mps2 = 0.0
        self.t_s: float | None = None
        self._v_mps = 0.0
        self.gaps = 0

    @property
    def msi_pct(self) -> float:
        """Current MSI estimate [%]."""
        return float(self.state[MSI_INDEX])

    def update(self, t_s, v_mps, a_lat_mps2, params: SicknessParams, *, a_long_mps2=None) -> int:
        """
        Integrate over new samples; return how many were integrated.

        Parameters
        ----------
        t_s, v_mps, a_lat_mps2 : sequence of float
            Time [s], speed [m/s] and lateral acceleration [m/s^2] of each sample.
        params : SicknessParams
            Model parameters (read at every call: the susceptibility may change).
        a_long_mps2 : sequence of float, optional
            Measured longitudinal acceleration [m/s^2]; default: backward differences of the speed.
        """
        columns = {"t_s": t_s, "v_mps": v_mps, "a_lat_mps2": a_lat_mps2}
        if a_long_mps2 is not None:
            columns["a_long_mps2"] = a_long_mps2
        sizes = {name: len(values) for name, values in columns.items()}
        if len(set(sizes.values())) > 1:
            raise ProfileError(f"passenger estimator: the samples differ in length ({sizes})")
        for name, values in columns.items():   # checked before anything is stored: a bad call changes nothing
            if not all(math.isfinite(float(x)) for x in values):
                raise ProfileError(f"passenger estimator: {name} has non-finite values")
        times, a_long, a_lat = [], [], []
        if self.t_s is not None:
            times, a_long, a_lat = [self.t_s], [self.a_long_mps2], [self.a_lat_mps2]
        given = [None] * len(t_s) if a_long_mps2 is None else list(a_long_mps2)
        used = 0
        for t, v, an, al_given in zip(t_s, v_mps, a_lat_mps2, given):
            t, v, an = float(t), float(v), float(an)
            if self.t_s is not None and t <= self.t_s:
                continue
            if self.t_s is not None and t - self.t_s > self.max_gap_s:
                self._integrate(times, a_long, a_lat, params)   # up to the gap
                self.gaps += 1
                times, a_long, a_lat = [], [], []
                self.t_s = None
            if al_given is not None:
                al = float(al_given)
            else:
                al = 0.0 if self.t_s is None else (v - self._v_mps) / (t - self.t_s)
            times.append(t)
            a_long.append(al)
            a_lat.append(an)
            self.t_s, self._v_mps, self.a_long_mps2, self.a_lat_mps2 = t, v, al, an
            used += 1
        self._integrate(times, a_long, a_lat, params)
        return used

    def _integrate(self, times, a_long, a_lat, params: SicknessParams) -> None:
        if len(times) == 2 and all(map(math.isfinite, (*times, *a_long, *a_lat))) and times[1] > times[0]:
            self.state = _one_interval(self.state, times[1] - times[0], a_long, a_lat, params)
        elif len(times) >= 2:
            series = simulate(times, a_long, a_lat, params=params, initial_state=self.state)
            self.state = np.asarray(series.final_state[: N_STATES], dtype=float)

    def snapshot(self) -> dict:
        """Return the state as plain numbers (for a state file)."""
        return {"state": [float(x) for x in self.state], "t_s": self.t_s, "v_mps": self._v_mps,
                "a_long_mps2": self.a_long_mps2, "a_lat_mps2": self.a_lat_mps2}

    def restore(self, snapshot: dict) -> None:
        """
        Continue from a :meth:`snapshot`; the next sample starts a new interval.

        Raises
        ------
        ProfileError
            The snapshot is malformed.
        """
        try:
            state = np.asarray(snapshot["state"], dtype=float)
        except (KeyError, TypeError, ValueError):
            raise ProfileError("passenger state: no 'state' list of numbers") from None
        if state.shape != (N_STATES,) or not np.all(np.isfinite(state)):
            raise ProfileError(f"passenger state: 'state' must be {N_STATES} finite numbers, got {state.tolist()}")
        self.reset()
        self.state = state
