"""
Where the SQP's time goes in a closed loop: solves by outcome, QPs, IPOPT takeovers (issue 11).

Runs the in-process closed loop of a bag (:func:`bench_replay.offline`, the
replay's configuration: 10 Hz, iterations only) with timers around the SQP
(:meth:`ms_speed_planner.core.rti.SqpSolver.solve`), its QP step (HPIPM and
the check of its solution, one CasADi call; the convexified QP's apart), the
convexification, its linearisation and line search evaluations, and IPOPT.
Reported: the time of the solves that converged in 1-2 iterations, in 3-6,
and of those that gave up (IPOPT then takes over), the number of QP calls per
solve (regularisation retries included) and the mean time of each evaluation.

Usage::

    .venv/bin/python bench/sqp_time_share.py [--bag bags/furka_climb] [--param cost:=ms ...]
        [--out bench/results_sqp_time_share.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

import bench_replay  # noqa: E402

from ms_speed_planner.config import parse_override  # noqa: E402
from ms_speed_planner.core import ocp, rti  # noqa: E402


def instrument() -> tuple[list, list, dict, Counter]:
    """Wrap the SQP, its evaluations and IPOPT with timers; return where they record."""
    solves, ipopt, eval_time, eval_calls = [], [], defaultdict(float), Counter()
    init, solve, solve_ipopt = rti.SqpSolver.__init__, rti.SqpSolver.solve, ocp.SpeedOptimizer._solve_ipopt

    def timed(fn, name):
        def run():
            t0 = time.perf_counter()
            fn()
            eval_time[name] += time.perf_counter() - t0
            eval_calls[name] += 1
        return run

    def init_timed(self, *args, **kwargs):
        init(self, *args, **kwargs)
        self._lin_eval = timed(self._lin_eval, "linearisation")
        for (convexified, accurate), (buf, evaluate) in list(self._steps.items()):
            name = ("qp_convexified" if convexified else "qp") + ("_accurate" if accurate else "")
            self._steps[convexified, accurate] = (buf, timed(evaluate, name))
        self._merit_eval = timed(self._merit_eval, "line_search")
        convexify = self._convexify

        def convexify_timed(*a):
            t0 = time.perf_counter()
            r = convexify(*a)
            eval_time["convexify"] += time.perf_counter() - t0
            eval_calls["convexify"] += 1
            return r
        self._convexify = convexify_timed

    def qp_calls():
        return sum(n for name, n in eval_calls.items() if name.startswith("qp"))

    def solve_timed(self, **kwargs):
        qp_before = qp_calls()
        t0 = time.perf_counter()
        res = solve(self, **kwargs)
        solves.append((time.perf_counter() - t0, res["iterations"], res["ok"], qp_calls() - qp_before))
        return res

    def ipopt_timed(self, *args, **kwargs):
        t0 = time.perf_counter()
        res = solve_ipopt(self, *args, **kwargs)
        ipopt.append(time.perf_counter() - t0)
        return res

    rti.SqpSolver.__init__, rti.SqpSolver.solve = init_timed, solve_timed
    ocp.SpeedOptimizer._solve_ipopt = ipopt_timed
    return solves, ipopt, eval_time, eval_calls


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bag", type=Path, default=ROOT / "bags" / "furka_climb")
    parser.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                        help="a planner parameter for the loop, as the replay's --param (repeatable)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results_sqp_time_share.json")
    args = parser.parse_args(argv)
    overrides = dict(parse_override(text) for text in args.param)
    solves, ipopt, eval_time, eval_calls = instrument()
    wall, sim = bench_replay.offline(args.bag, overrides)
    t, iters, ok, qps = (np.array(c) for c in zip(*solves))
    ok = ok.astype(bool)
    groups = {"converged_in_1_2": ok & (iters <= 2), "converged_in_3_6": ok & (iters > 2), "gave_up": ~ok}
    out = {
        "bag": str(args.bag), "parameters": overrides, "loop_wall_s": wall, "sim_duration_s": sim, "solves": int(t.size),
        "by_outcome": {name: {"solves": int(m.sum()), "total_s": float(t[m].sum()),
                              "mean_ms": float(1e3 * t[m].mean()) if m.any() else None,
                              "qp_calls_mean": float(qps[m].mean()) if m.any() else None}
                       for name, m in groups.items()},
        "ipopt": {"calls": len(ipopt), "total_s": float(sum(ipopt)),
                  "mean_ms": float(1e3 * np.mean(ipopt)) if ipopt else None},
        "evaluations": {name: {"calls": eval_calls[name], "mean_ms": 1e3 * eval_time[name] / eval_calls[name]}
                        for name in eval_calls},
        "iterations_histogram": np.bincount(iters).tolist(),
    }
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(f"{args.bag.name}: loop {wall:.1f} s for {sim:.1f} s simulated ({sim / wall:.1f}x), {t.size} solves")
    for name, g in out["by_outcome"].items():
        if g["solves"]:
            print(f"  {name:17s} {g['solves']:5d} solves  {g['total_s']:6.1f} s ({100 * g['total_s'] / wall:4.1f} %)  "
                  f"mean {g['mean_ms']:6.2f} ms  {g['qp_calls_mean']:.2f} QP calls")
    ip = out["ipopt"]
    if ip["calls"]:
        print(f"  IPOPT takeovers   {ip['calls']:5d}        {ip['total_s']:6.1f} s ({100 * ip['total_s'] / wall:4.1f} %)  "
              f"mean {ip['mean_ms']:6.2f} ms")
    for name, e in out["evaluations"].items():
        print(f"  {name:17s} {e['calls']:6d} calls, {e['mean_ms']:.3f} ms each")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
