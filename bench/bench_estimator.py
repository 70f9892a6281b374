"""
Cost of one passenger-estimator update (one odometry message), the scalar step against simulate().

The node and the replay feed :class:`ms_speed_planner.core.sickness.PassengerEstimator`
one message at a time (50 Hz odometry: five a tick).  Since 2026-12-20 such an
update runs :func:`ms_speed_planner.core.sickness._one_interval` (scalar
arithmetic) instead of :func:`~ms_speed_planner.core.sickness.simulate` on two
samples.  This times both on the same 10,000 messages, alternately, in one
process, and checks that they end in the same state.

Usage::

    .venv/bin/python bench/bench_estimator.py
"""

from __future__ import annotations

import sys
import time

import numpy as np

from ms_speed_planner.core import sickness


class _SimulateEstimator(sickness.PassengerEstimator):
    """The estimator as before: every interval through simulate()."""

    def _integrate(self, times, a_long, a_lat, params) -> None:
        if len(times) >= 2:
            series = sickness.simulate(times, a_long, a_lat, params=params, initial_state=self.state)
            self.state = np.asarray(series.final_state[: sickness.N_STATES], dtype=float)


def _time(cls: type, t: np.ndarray, v: np.ndarray, a_lat: np.ndarray, params) -> tuple[float, np.ndarray]:
    est = cls()
    t0 = time.perf_counter()
    for ti, vi, ai in zip(t.tolist(), v.tolist(), a_lat.tolist()):
        est.update([ti], [vi], [ai], params)
    return (time.perf_counter() - t0) / t.size, est.state


def main() -> int:
    """Print the cost per update of both paths, two rounds alternating."""
    params = sickness.SicknessParams()
    t = np.arange(0.0, 200.0, 0.02)
    v = 15.0 + 3.0 * np.sin(t)
    a_lat = np.sin(0.5 * t)
    for _ in range(2):
        slow, s_slow = _time(_SimulateEstimator, t, v, a_lat, params)
        fast, s_fast = _time(sickness.PassengerEstimator, t, v, a_lat, params)
        print(f"simulate(): {1e6 * slow:.1f} us an update; scalar step: {1e6 * fast:.1f} us ({slow / fast:.1f}x); "
              f"largest state difference {np.max(np.abs(s_slow - s_fast)):.1e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
