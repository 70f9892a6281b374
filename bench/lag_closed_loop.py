"""
The closed loop with a lagging vehicle: where it stops, and the acceleration it drives.

Runs :func:`ms_speed_planner.core.simulation.simulate_closed_loop` (the
replay's configuration: 10 Hz, iterations only) from rest on pieces of the
Furka, for ideal tracking and for first-order lags. The planner does not
know the lag; it plans from its last plan while the vehicle follows within
``replan_speed_deviation_mps`` (docs/replay.md, "A lagging vehicle").

Usage::

    .venv/bin/python bench/lag_closed_loop.py [--time-constants 0,0.2,0.3,0.5]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ms_speed_planner.config import load_config
from ms_speed_planner.core.simulation import simulate_closed_loop
from ms_speed_planner.io.road_files import load_road
from ms_speed_planner.ros.replay import REPLAY_OVERRIDES

ROUTE = Path(__file__).resolve().parent.parent / "ms_speed_planner" / "data" / "routes" / "alps_furka_pass_west.csv"
PIECES_M = ((7450.0, 7650.0), (1000.0, 2000.0))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--time-constants", default="0,0.2,0.3,0.5", help="tracking time constants [s], comma-separated")
    args = parser.parse_args()
    config = load_config(overrides=REPLAY_OVERRIDES)
    road = load_road(ROUTE)
    for start, end in PIECES_M:
        piece = road.slice(start, end)
        for tau in (float(x) for x in args.time_constants.split(",")):
            r = simulate_closed_loop(piece, config, start_v_mps=0.0, time_constant_s=tau, max_duration_s=900.0)
            run_s = (r.steps[-1].odometry.stamp_ns - r.steps[0].odometry.stamp_ns) / 1e9
            failed = sum(1 for x in r.results if x.message and "did not converge" in x.message)
            faults = sum(1 for x in r.results if x.mode == "fault")
            print(f"Furka {start:.0f}-{end:.0f} m, tau {tau:g} s: arrived {r.arrived}, {run_s:.1f} s, stopped "
                  f"{r.final_past_end_m:+.2f} m from the end, |a| max {r.max_a_total_mps2:.2f} m/s^2, |j| max "
                  f"{r.max_j_mps3:.2f} m/s^3, top speed {max(s.odometry.v_mps for s in r.steps):.2f} m/s, "
                  f"{failed} solves failed, {faults} odometry messages a fault", flush=True)


if __name__ == "__main__":
    main()
