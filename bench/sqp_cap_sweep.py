"""
The SQP's iteration cap before IPOPT takes over, swept on one road (issue 11, "tried and dropped").

Drives ``bench_solvers.run_loop`` (ideal tracking, iterations only, default
configuration) once per cap, in one process, and prints the solve-time
percentiles, the failures and how many ticks each solver finished.  The QP
budget (``rti.SQP_MAX_QP``) is lifted unless ``--max-qp`` is given, so that
the cap alone decides (the results in docs/performance.md predate the budget).

Usage::

    .venv/bin/python bench/sqp_cap_sweep.py [--road alps_spluegen_pass_south] [--rate-hz 10] \\
        [--caps 6,15,30] [--ticks 1500] [--max-qp N]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_solvers as bs  # noqa: E402

from ms_speed_planner.config import load_config  # noqa: E402
from ms_speed_planner.core import ocp, rti  # noqa: E402
from ms_speed_planner.io.road_files import load_road  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    """Run one loop per cap and print one JSON line each."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--road", default="alps_spluegen_pass_south")
    parser.add_argument("--rate-hz", type=float, default=10.0)
    parser.add_argument("--caps", default="6,15,30", help="comma-separated SQP iteration caps")
    parser.add_argument("--ticks", type=int, default=1500)
    parser.add_argument("--max-qp", type=int, default=10**9, help="QP calls per solve (default: no budget)")
    args = parser.parse_args(argv)
    cfg = load_config(None).replace(solve_timeout_s=0.0)
    road = load_road(bs.ROUTES / f"{args.road}.csv")
    rti.SQP_MAX_QP = args.max_qp  # read when run_loop builds its SqpSolver
    for cap in (int(c) for c in args.caps.split(",")):
        ocp.SQP_MAX_ITER = cap  # read by SpeedOptimizer.solve at each call
        r = bs.run_loop(road, cfg, "sqp", args.rate_hz, args.ticks, None, 0)
        print(json.dumps({"sqp_max_iter": cap, **{k: r[k] for k in ("ticks", "solve_ms", "failures", "solver_used")}}),
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
