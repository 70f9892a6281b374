"""
Whole plans of random short pieces of a bundled road: solver failures, constraint excess and the stop.

Each piece (5 to 250 m, from a random start) is planned from rest with
:func:`ms_speed_planner.core.simulation.plan_route`, the costs taking turns
(min_time, adaptive, ms 0.1, jerk 50, acceleration 0.03). A piece is *bad*
when a tick failed, when the plan exceeds a bound by more than 1e-3, or when it
stops more than 5 cm from the end. On such pieces the horizon reaches far
beyond the end of the road (docs/performance.md, "A road shorter than the
horizon").

Usage::

    .venv/bin/python bench/short_roads.py --route alps_furka_pass_west --seed 1 --count 30
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ms_speed_planner.config import PlannerConfig
from ms_speed_planner.core.simulation import plan_route
from ms_speed_planner.io.road_files import load_road

ROUTES = Path(__file__).resolve().parent.parent / "ms_speed_planner" / "data" / "routes"
COSTS = (dict(cost="min_time"), dict(cost="adaptive"), dict(cost="ms", c_ms=0.1), dict(cost="jerk", c_j=50.0),
         dict(cost="acceleration", c_a=0.03))
LENGTHS_M = (5.0, 10.0, 20.0, 40.0, 60.0, 100.0, 150.0, 250.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--route", default="alps_furka_pass_west", help="a bundled road, without .csv")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--count", type=int, default=30)
    args = parser.parse_args()
    road = load_road(ROUTES / f"{args.route}.csv")
    rng = np.random.default_rng(args.seed)
    bad = 0
    for k in range(args.count):
        length = float(rng.choice(LENGTHS_M))
        start = float(rng.uniform(0.0, road.length_m - length))
        cost = COSTS[k % len(COSTS)]
        piece = road.slice(start, start + length)
        t0 = time.monotonic()
        r = plan_route(piece, PlannerConfig(**cost))
        past_end = float(r.s_m[-1] - piece.length_m)
        is_bad = r.solver_failures > 0 or r.max_constraint_violation > 1e-3 or abs(past_end) > 0.05
        bad += is_bad
        print(f"{start:8.1f} m + {length:3.0f} m  {cost['cost']:12s} {time.monotonic() - t0:5.1f} s  failures "
              f"{r.solver_failures}/{r.ticks}  excess {r.max_constraint_violation:.1e}  past the end "
              f"{past_end:+.3f} m{'  BAD' if is_bad else ''}", flush=True)
    print(f"{args.route}: {bad} of {args.count} pieces bad")


if __name__ == "__main__":
    main()
