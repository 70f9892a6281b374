"""
Solver benchmark (issue 11): every solver in one run, as ratios to a plain Opti + IPOPT (expand) reference.

Run with ``.venv/bin/python bench/bench_solvers.py [--quick] [--no-route]``; writes
``bench/results_solvers.json`` and prints Markdown.

For each road and tick rate, each solver (``sqp``, ``ipopt``) drives its own
receding horizon with ideal tracking (default configuration: adaptive cost):

- ``2 Hz`` (``plan``): each optimisation starts at the second node of the
  previous one, as :func:`ms_speed_planner.core.simulation.plan_route`;
- ``10 Hz`` (the node): each tick starts 0.1 s later along the previous plan
  (its state interpolated in time), so the warm start is read a fraction of a
  step later.

Every solve is bounded by iterations only (``solve_timeout_s = 0``), so that
the counts do not depend on the machine's load; times are wall times of
:meth:`SpeedOptimizer.solve`.  The reference solves the same problems as the
``sqp`` loop (same windows and initial states, on its first ``--ref-ticks``
ticks), warm-started from its own previous solution: a straightforward
``casadi.Opti`` + IPOPT formulation with ``expand`` (bench/bench_ocp.py).
The machine is shared, so only ratios measured in this run are meaningful.
Finally the whole 129-km adaptive plan (``plan_route``) is timed per solver.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_ocp import OptiBaseline  # noqa: E402

from ms_speed_planner.config import load_config  # noqa: E402
from ms_speed_planner.core.cost import weights_from_config  # noqa: E402
from ms_speed_planner.core import rti  # noqa: E402
from ms_speed_planner.core.ocp import IX_V, N_X, SpeedOptimizer  # noqa: E402
from ms_speed_planner.core.planner import HorizonPlanner, limits_from_config, sickness_params  # noqa: E402
from ms_speed_planner.core.simulation import plan_route  # noqa: E402
from ms_speed_planner.io.road_files import load_road  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
ROUTES = ROOT / "ms_speed_planner" / "data" / "routes"
MOTORWAYS = ("a1_s_firenze_arezzo_chiusi", "a16_e_baiano_avellino")
PASSES = ("alps_furka_pass_west", "alps_susten_pass_east", "alps_spluegen_pass_south")
SOLVERS = ("sqp", "ipopt")
NODE_DT_S = 0.1


def stats_ms(values_s) -> dict:
    ms_ = np.asarray(values_s) * 1e3
    return {"median": float(np.median(ms_)), "p95": float(np.percentile(ms_, 95)),
            "p99": float(np.percentile(ms_, 99)), "max": float(np.max(ms_)), "n": int(ms_.size),
            "total": float(np.sum(ms_))}


def run_loop(road, cfg, solver: str, rate_hz: float, ticks: int, ref: OptiBaseline | None, ref_ticks: int,
             shadow: str | None = None, hessians: tuple | None = None) -> dict:
    """
    Drive one receding horizon; return timings, counts and the reference's timings on the same problems.

    ``shadow``: another solver (its own optimizer and warm start) solves every problem too, interleaved with
    the driving solver and the reference, so that the three see the same load (``--interleaved``).
    ``hessians``: the SQP's sequence of QP Hessians (default :data:`rti.QP_HESSIANS`; ``--hessians``).
    """
    cfg = cfg.replace(solver=solver)
    hp = HorizonPlanner(road, cfg)
    if hessians is not None and hp.optimizer._sqp is not None:
        hp.optimizer._sqp.hessians = hessians
    other = None if shadow is None else SpeedOptimizer(horizon_steps=cfg.horizon_steps, solver=shadow,
                                                        sickness=sickness_params(cfg))
    shadow_times, shadow_fb = [], collections.Counter()
    x = np.zeros(N_X)
    x[IX_V] = cfg.v_min_mps
    s = 0.0
    times, ref_times, iters = [], [], []
    fallbacks, used, status = collections.Counter(), collections.Counter(), collections.Counter()
    ref_failures = 0
    real_time = 0
    weights, limits = weights_from_config(cfg).as_array(), limits_from_config(cfg)
    for tick in range(ticks):
        if s > road.length_m - 100.0:  # the last metres are the final stop, planned in time
            break
        ds, rho, _, vmax = hp.window(s, float(x[IX_V]), cfg)
        if ref is not None and tick < ref_ticks:
            shift = 1.0 if rate_hz <= 2.0 or hp._previous is None else float(
                np.interp(s, hp._previous[0], np.arange(hp._previous[0].size)))
            ref_times.append(ref.solve(x.copy(), ds, rho, vmax, weights, limits, cfg.susceptibility, shift=shift))
            ref_failures += int(ref.failed)
        if other is not None:
            _, _, rho_b, _ = hp.window(s, float(x[IX_V]), cfg)
            shift = 1.0 if hp._previous is None else float(
                np.interp(s, hp._previous[0], np.arange(hp._previous[0].size)))
            o = other.solve(x0=x, ds_m=ds, curvature_1pm=rho, v_max_mps=vmax, curvature_bound_1pm=rho_b,
                            warm_shift=shift, weights=weights_from_config(cfg), limits=limits, max_iter=cfg.max_iter,
                            susceptibility=cfg.susceptibility, timeout_s=None)
            shadow_times.append(o.solve_time_s)
            shadow_fb[o.fallback] += 1
        ds, rho, sol = hp.solve(s, x, cfg)
        times.append(sol.solve_time_s)
        iters.append(sol.iterations)
        fallbacks[sol.fallback] += 1
        used[sol.solver_used or "-"] += 1
        real_time += int(rti.REAL_TIME_ITERATE in sol.status)
        if not sol.success or sol.solver_used != solver:
            status[sol.status[:120]] += 1
        if rate_hz <= 2.0:
            x = sol.states[1].copy()
            s += float(ds[0])
        else:  # 0.1 s later along the plan
            frac = min(NODE_DT_S / float(sol.t_s[1]), 1.0)
            x = sol.states[0] + frac * (sol.states[1] - sol.states[0])
            s += frac * float(ds[0])
    n = len(times)
    out = {"solver": solver, "rate_hz": rate_hz, "ticks": n, "distance_m": s, "solve_ms": stats_ms(times),
           "iterations_median": float(np.median(iters)), "failures": n - fallbacks["none"],
           "shifted": fallbacks["shifted"], "deceleration": fallbacks["deceleration"],
           "shifted_pct": 100.0 * fallbacks["shifted"] / max(n, 1), "solver_used": dict(used),
           "real_time_iterates": real_time,
           "status": dict(status.most_common(8))}
    if ref_times:
        out["reference"] = {**stats_ms(ref_times), "failures": ref_failures}
    if shadow_times:
        out["shadow"] = {"solver": shadow, **stats_ms(shadow_times), "failures": len(shadow_times) - shadow_fb["none"],
                         "shifted": shadow_fb["shifted"], "deceleration": shadow_fb["deceleration"]}
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--motorway-ticks", type=int, default=1000)
    parser.add_argument("--pass-ticks", type=int, default=100000, help="ticks per pass at 2 Hz (default: whole road)")
    parser.add_argument("--pass-ticks-10hz", type=int, default=3000, help="ticks per pass at 10 Hz (from its start)")
    parser.add_argument("--ref-ticks", type=int, default=300, help="ticks solved by the reference per case")
    parser.add_argument("--rates", default="2,10")
    parser.add_argument("--roads", default=",".join(MOTORWAYS + PASSES))
    parser.add_argument("--solvers", default=",".join(SOLVERS))
    parser.add_argument("--no-route", action="store_true", help="skip the whole 129-km plan")
    parser.add_argument("--quick", action="store_true", help="300 ticks per case, no whole-road plan")
    parser.add_argument("--interleaved", type=int, default=0,
                        help="instead: this many ticks per case, sqp driving, ipopt and the reference solving every "
                             "same problem in turn (the fairest ratios on a loaded machine)")
    parser.add_argument("--hessians", choices=("convexified", "identity"), default="convexified",
                        help="the SQP's QP Hessians after an exact one fails: convexified first (the default), or "
                             "only multiples of the identity added (the sequence before 2026-12-20), for A/B runs")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results_solvers.json"))
    args = parser.parse_args()
    hessians = rti.IDENTITY_ONLY if args.hessians == "identity" else None
    if args.quick:
        args.motorway_ticks = args.pass_ticks = args.pass_ticks_10hz = 300
        args.no_route = True
    cfg = load_config(overrides={"solve_timeout_s": 0.0})
    results = {"machine": f"{platform.machine()} cores={os.cpu_count()} load={os.getloadavg()[0]:.1f}",
               "config": {"cost": cfg.cost, "c_ms": cfg.c_ms, "horizon_steps": cfg.horizon_steps,
                          "hessians": args.hessians},
               "cases": []}
    if args.interleaved:
        for name in args.roads.split(","):
            road = load_road(ROUTES / f"{name}.csv")
            for rate in (float(r) for r in args.rates.split(",")):
                ref = OptiBaseline(cfg.horizon_steps, sickness_params(cfg), expand=True)
                r = run_loop(road, cfg, "sqp", rate, args.interleaved, ref, args.interleaved, shadow="ipopt",
                             hessians=hessians)
                case = {"road": name, "kind": "motorway" if name in MOTORWAYS else "pass", "rate_hz": rate,
                        "sqp": r, "reference": r.pop("reference"), "ipopt": r.pop("shadow")}
                ref_med = case["reference"]["median"]
                for key in ("sqp", "ipopt"):
                    sm = case[key]["solve_ms"] if key == "sqp" else case[key]
                    case[key]["ratio_median"] = ref_med / sm["median"]
                    case[key]["ratio_p99"] = ref_med / sm["p99"]
                results["cases"].append(case)
                print(f"{name} {rate:g} Hz: ref median {ref_med:.2f} ms; sqp median {r['solve_ms']['median']:.2f} "
                      f"p99 {r['solve_ms']['p99']:.2f} (x{case['sqp']['ratio_median']:.1f}, ref/p99 "
                      f"{case['sqp']['ratio_p99']:.2f}), ipopt median {case['ipopt']['median']:.2f} p99 "
                      f"{case['ipopt']['p99']:.2f}; sqp failures {r['failures']}, IPOPT took over "
                      f"{r['solver_used'].get('ipopt', 0)}, real-time iterates {r['real_time_iterates']}", flush=True)
        Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
        return 0
    for name in args.roads.split(","):
        road = load_road(ROUTES / f"{name}.csv")
        for rate in (float(r) for r in args.rates.split(",")):
            ticks = args.motorway_ticks if name in MOTORWAYS else (args.pass_ticks if rate <= 2.0
                                                                    else args.pass_ticks_10hz)
            case = {"road": name, "kind": "motorway" if name in MOTORWAYS else "pass", "rate_hz": rate}
            ref = OptiBaseline(cfg.horizon_steps, sickness_params(cfg), expand=True)
            for solver in args.solvers.split(","):
                r = run_loop(road, cfg, solver, rate, ticks, ref if solver == "sqp" else None, args.ref_ticks,
                             hessians=hessians)
                case[solver] = r
                if "reference" in r:
                    case["reference"] = r.pop("reference")
                print(f"{name} {rate:g} Hz {solver}: {r['ticks']} ticks, median {r['solve_ms']['median']:.2f} ms, "
                      f"p99 {r['solve_ms']['p99']:.2f} ms, failures {r['failures']}", flush=True)
            if "reference" in case:
                ref_med = case["reference"]["median"]
                for solver in args.solvers.split(","):
                    sm = case[solver]["solve_ms"]
                    case[solver]["ratio_median"] = ref_med / sm["median"]
                    case[solver]["ratio_p99"] = ref_med / sm["p99"]
            results["cases"].append(case)
    if not args.no_route:
        road = load_road(ROUTES / f"{MOTORWAYS[0]}.csv")
        results["whole_route"] = {}
        for solver in args.solvers.split(","):
            t0 = time.perf_counter()
            plan = plan_route(road, cfg.replace(solver=solver))
            wall = time.perf_counter() - t0
            results["whole_route"][solver] = {"wall_time_s": wall, "ticks": plan.ticks,
                                              "solver_failures": plan.solver_failures,
                                              "travel_time_s": plan.travel_time_s,
                                              "msi_max_pct": plan.evaluation.msi_max_pct,
                                              "solve_ms": stats_ms(plan.solve_time_s)}
            print(f"whole A1 plan, {solver}: {wall:.1f} s, {plan.ticks} ticks", flush=True)
    lines = ["| road | rate | solver | ticks | median ms | p99 ms | max ms | ref median ms | ×median | "
             "ref/p99 | failures | shifted | decel. | IPOPT used | real-time iterates |", "|" + "---|" * 15]
    for c in results["cases"]:
        for solver in args.solvers.split(","):
            r = c[solver]
            sm = r["solve_ms"]
            ref = c.get("reference", {})
            lines.append(f"| {c['road']} | {c['rate_hz']:g} Hz | {solver} | {r['ticks']} | {sm['median']:.2f} | "
                         f"{sm['p99']:.2f} | {sm['max']:.1f} | {ref.get('median', float('nan')):.2f} | "
                         f"{r.get('ratio_median', float('nan')):.1f} | {r.get('ratio_p99', float('nan')):.1f} | "
                         f"{r['failures']} | {r['shifted']} | {r['deceleration']} | "
                         f"{r['solver_used'].get('ipopt', 0) if solver == 'sqp' else '-'} | "
                         f"{r['real_time_iterates'] if solver == 'sqp' else '-'} |")
    if "whole_route" in results:
        for solver, w in results["whole_route"].items():
            lines.append(f"\nwhole 129-km adaptive plan, {solver}: {w['wall_time_s']:.1f} s, {w['ticks']} ticks, "
                         f"median {w['solve_ms']['median']:.2f} ms, p99 {w['solve_ms']['p99']:.2f} ms, "
                         f"{w['solver_failures']} failures")
    print("\n".join(lines))
    Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
