"""
HPIPM on BLASFEO's AVX2 build against CasADi's own BLASFEO: the same loops, alternating processes (issue 11).

The library is chosen once per process (``MS_SPEED_PLANNER_BLASFEO``,
core/blasfeo.py), so each loop runs in a child interpreter, the two libraries
taking turns ``--pairs`` times on this shared machine. A loop is
:func:`bench_solvers.run_loop` of the ``sqp`` solver (iterations only, no
reference), or ``demo``: the demo bag's closed loop in one process
(:func:`bench_replay.offline`, the replay's configuration). Reported per loop
and library: the solve time in total, median, p99, the IPOPT takeovers, and the
ratio of the totals within each pair.

Usage::

    .venv/bin/python bench/bench_blasfeo.py [--cases demo,furka:10:1000,a16:10:1000] [--pairs 2] \
        [--out bench/results_blasfeo.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROADS = {"furka": "alps_furka_pass_west", "susten": "alps_susten_pass_east", "spluegen": "alps_spluegen_pass_south",
         "a1": "a1_s_firenze_arezzo_chiusi", "a16": "a16_e_baiano_avellino"}
DEFAULT_CASES = "demo,furka:10:1000,spluegen:10:600,a16:10:1000,a1:2:1000"
LIBRARIES = ("casadi", "auto")


def child(case: str) -> dict:
    """Run one loop in this process; return its solve times and counts."""
    import time

    sys.path.insert(0, str(HERE))
    from ms_speed_planner.core import blasfeo, ocp

    times, used = [], {"sqp": 0, "ipopt": 0, "": 0}
    solve = ocp.SpeedOptimizer.solve

    def timed(self, **kwargs):
        sol = solve(self, **kwargs)
        times.append(sol.solve_time_s)
        used[sol.solver_used] = used.get(sol.solver_used, 0) + 1
        return sol

    ocp.SpeedOptimizer.solve = timed
    t0 = time.perf_counter()
    if case == "demo":
        import bench_replay

        bench_replay.offline(bench_replay.ROOT / "bags" / "furka_climb")
    else:
        import bench_solvers as bs
        from ms_speed_planner.config import load_config
        from ms_speed_planner.io.road_files import load_road

        name, rate, ticks = case.split(":")
        cfg = load_config(overrides={"solve_timeout_s": 0.0})
        bs.run_loop(load_road(bs.ROUTES / f"{ROADS[name]}.csv"), cfg, "sqp", float(rate), int(ticks), None, 0)
    loop_s = time.perf_counter() - t0
    ms = 1e3 * np.asarray(times)
    return {"blasfeo": blasfeo.in_use(), "ticks": int(ms.size), "total_s": float(ms.sum() / 1e3),
            "median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
            "ipopt": used["ipopt"], "loop_s": loop_s}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", default=DEFAULT_CASES, help="demo and road:rate_hz:ticks, comma-separated")
    parser.add_argument("--pairs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=HERE / "results_blasfeo.json")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child)))
        return 0
    results = []
    for case in args.cases.split(","):
        runs = {lib: [] for lib in LIBRARIES}
        for _ in range(args.pairs):
            for lib in LIBRARIES:
                env = {**os.environ, "MS_SPEED_PLANNER_BLASFEO": lib}
                done = subprocess.run([sys.executable, __file__, "--child", case], env=env, capture_output=True,
                                      text=True, check=True)
                r = json.loads(done.stdout.strip().splitlines()[-1])
                runs[lib].append(r)
                print(f"{case:18s} {lib:6s} {r['blasfeo']}: {r['ticks']} ticks, loop {r['loop_s']:.1f} s, solving "
                      f"{r['total_s']:.2f} s, "
                      f"median {r['median_ms']:.2f} ms, p99 {r['p99_ms']:.1f} ms, IPOPT {r['ipopt']}", flush=True)
        ratios = [a["total_s"] / c["total_s"] for a, c in zip(runs["auto"], runs["casadi"])]
        loops = [a["loop_s"] / c["loop_s"] for a, c in zip(runs["auto"], runs["casadi"])]
        results.append({"case": case, "runs": runs, "solve_ratio_avx2_to_casadi": ratios,
                        "loop_ratio_avx2_to_casadi": loops})
        print(f"{case}: with AVX2 / with CasADi's, per pair: solving " + ", ".join(f"{x:.2f}" for x in ratios)
              + "; the loop " + ", ".join(f"{x:.2f}" for x in loops))
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
