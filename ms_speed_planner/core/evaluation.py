"""
Evaluation of a driven profile: the one function every report goes through.

A profile is a time series of tangential and normal accelerations.
:func:`evaluate_profile` checks it, runs the UniPG simulator
(:func:`ms_speed_planner.core.sickness.simulate`, docs/science.md §3) and the ISO
2631-1 cross-check (:func:`ms_speed_planner.core.iso2631.msi_iso_pct`, docs/science.md
§4), and returns both series with their summary figures.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ms_speed_planner.core import iso2631
from ms_speed_planner.errors import ProfileError
from ms_speed_planner.core.sickness import SicknessParams, simulate

PROFILE_COLUMNS = ("t_s", "a_t_mps2", "a_n_mps2")
"""Names of the profile's inputs (and the columns of a profile CSV file), in order."""

MAX_ACCELERATION_MPS2 = 1.0e6
"""Largest |a_t| and |a_n| of a profile [m/s^2]: 100,000 g, far beyond any vehicle or sensor glitch (a jump
of 1000 m/s within 1 ms), and far below where the models overflow (about 1e150 m/s^2, NaN results)."""


@dataclasses.dataclass(frozen=True)
class ProfileEvaluation:
    """
    Motion-sickness figures of one driven profile.

    Attributes
    ----------
    t_s : numpy.ndarray
        Sample times [s].
    h : numpy.ndarray
        UniPG instantaneous disturbance h(t) [1], in [0, 1).
    msi_pct : numpy.ndarray
        UniPG motion-sickness incidence MSI(t) [%].
    msi_iso_pct : numpy.ndarray
        ISO 2631-1 incidence MSI_ISO(t) = MSDV(t)/3 [%], non-decreasing.
    duration_s : float
        t_s[-1] - t_s[0] [s].
    msi_max_pct : float
        Largest MSI [%].
    msi_final_pct : float
        MSI at the last sample [%].
    msi_iso_max_pct : float
        Largest (that is, final) MSI_ISO [%].
    h_max : float
        Largest h [1].
    """

    t_s: np.ndarray
    h: np.ndarray
    msi_pct: np.ndarray
    msi_iso_pct: np.ndarray
    duration_s: float
    msi_max_pct: float
    msi_final_pct: float
    msi_iso_max_pct: float
    h_max: float


def _column(values, name: str, source: str) -> np.ndarray:
    """Return ``values`` as a 1-D float array, or raise ProfileError naming the bad row."""
    try:
        a = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        try:
            items = list(values)
        except TypeError:
            items = []
        for row, item in enumerate(items, start=1):
            try:
                float(item)
            except (TypeError, ValueError):
                raise ProfileError(f"{source}: {name} in row {row} is not a number: {item!r}") from None
        raise ProfileError(f"{source}: {name} must be a 1-D sequence of numbers") from None
    if a.ndim != 1:
        raise ProfileError(f"{source}: {name} must be 1-D, got shape {a.shape}")
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise ProfileError(f"{source}: {name} in row {bad[0] + 1} is not finite ({float(a[bad[0]])}); "
                           f"{bad.size} non-finite value(s) in all")
    return a


def check_profile(t_s, a_t_mps2, a_n_mps2, *, source: str = "<arrays>"
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Check a profile and return it as three float arrays.

    Parameters
    ----------
    t_s : array_like
        Sample times [s].
    a_t_mps2, a_n_mps2 : array_like
        Tangential and normal acceleration [m/s^2].
    source : str
        Name of the profile's origin (a file name), put first in messages.

    Returns
    -------
    t_s, a_t_mps2, a_n_mps2 : numpy.ndarray

    Raises
    ------
    ProfileError
        Unless all three are 1-D, numeric, finite and of one length of at
        least 2 samples, the accelerations are within
        +-:data:`MAX_ACCELERATION_MPS2`, and t_s is strictly increasing.  Messages name the
        source, the column and the row (rows are the samples, numbered from 1:
        row k of a CSV file is its k-th line after the header).
    """
    t, a_t, a_n = (_column(v, name, source) for v, name in zip((t_s, a_t_mps2, a_n_mps2), PROFILE_COLUMNS))
    if not (t.size == a_t.size == a_n.size):
        raise ProfileError(f"{source}: columns differ in length: t_s {t.size}, a_t_mps2 {a_t.size}, "
                           f"a_n_mps2 {a_n.size} samples")
    if t.size < 2:
        raise ProfileError(f"{source}: a profile needs at least 2 samples, got {t.size}")
    for a, name in ((a_t, PROFILE_COLUMNS[1]), (a_n, PROFILE_COLUMNS[2])):
        big = np.flatnonzero(np.abs(a) > MAX_ACCELERATION_MPS2)
        if big.size:
            raise ProfileError(f"{source}: {name} in row {big[0] + 1} is {float(a[big[0]]):g} m/s^2, beyond "
                               f"+-{MAX_ACCELERATION_MPS2:g} m/s^2, which no vehicle reaches; "
                               f"{big.size} such value(s) in all")
    bad = np.flatnonzero(np.diff(t) <= 0.0)
    if bad.size:
        k = bad[0]
        raise ProfileError(f"{source}: t_s is not strictly increasing at row {k + 2} "
                           f"({float(t[k + 1])!r} s after {float(t[k])!r} s in row {k + 1})")
    return t, a_t, a_n


def evaluate_profile(t_s, a_t_mps2, a_n_mps2, *, sickness: SicknessParams | None = None,
                     iso_filter: str = "exact", source: str = "<arrays>") -> ProfileEvaluation:
    """
    Evaluate the motion sickness of a driven profile.

    Parameters
    ----------
    t_s : array_like
        Sample times [s], strictly increasing, at least two.
    a_t_mps2 : array_like
        Tangential (longitudinal) acceleration [m/s^2] at the samples.
    a_n_mps2 : array_like
        Normal (lateral) acceleration [m/s^2] at the samples.
    sickness : SicknessParams, optional
        UniPG model parameters (default ``SicknessParams()``, docs/science.md §3).
    iso_filter : {"exact", "zuo_nayfeh_5"}
        Wf realisation of the ISO 2631-1 cross-check.
    source : str
        Name of the profile's origin (a file name), used in error messages.

    Returns
    -------
    ProfileEvaluation
        UniPG h and MSI (all states at 0 at ``t_s[0]``) and MSI_ISO.

    Raises
    ------
    ProfileError
        On a malformed profile (see :func:`check_profile`).
    ConfigError
        On an unknown ``iso_filter``.
    """
    t, a_t, a_n = check_profile(t_s, a_t_mps2, a_n_mps2, source=source)
    params = SicknessParams() if sickness is None else sickness
    series = simulate(t, a_t, a_n, params=params)
    msi_iso = iso2631.msi_iso_pct(t, a_t, a_n, realisation=iso_filter)

    def frozen(x: np.ndarray) -> np.ndarray:   # the result's own read-only copy, not the caller's array
        out = np.array(x, dtype=float)
        out.setflags(write=False)
        return out

    return ProfileEvaluation(
        t_s=frozen(t),
        h=frozen(series.h),
        msi_pct=frozen(series.msi_pct),
        msi_iso_pct=frozen(msi_iso),
        duration_s=float(t[-1] - t[0]),
        msi_max_pct=float(series.msi_pct.max()),
        msi_final_pct=float(series.msi_pct[-1]),
        msi_iso_max_pct=float(msi_iso.max()),
        h_max=float(series.h.max()),
    )
