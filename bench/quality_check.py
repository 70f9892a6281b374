"""
Quality re-check of a solver against the IPOPT reference on the sweep's runs (issue 11).

Run with ``.venv/bin/python bench/quality_check.py [--roads a1,furka] [--runs adaptive-30,...]``;
writes ``bench/results_quality.json`` (merged with earlier runs of other roads or runs).

For each road and each of the sweep's 14 runs (docs/comparison/runs), the
whole road is planned with :func:`ms_speed_planner.core.simulation.plan_route`
twice, with ``solver=ipopt`` (the reference) and with the solver under test,
both bounded by iterations only (``solve_timeout_s = 0``).  Compared:

- the objective of the driven profile: the stage cost of the run's cost
  (docs/science.md §5) integrated over the road up to 500 m before its end
  (``objective``).  The last metres are left out: there the session decides
  tick by tick when the final stop (a closed form planned in time) begins, a
  threshold that a difference of 1e-10 in a plan can move by one tick, and at
  a few m/s one tick more of jerk changes the jerk cost of a whole road by
  per cent.  ``objective_full`` (over the whole road where v >= v_min) is
  reported too;
- the largest MSI [%] and the travel time [s].

The criteria: objective within 0.5 %, max MSI within 0.1 percentage point,
travel time within 0.5 %.

``--reference-tol 1e-7`` tightens the reference's IPOPT tolerances (the
solver under test keeps the package's): how far the reference itself moves
with its own accuracy shows what a closed loop's sensitivity allows.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path

import numpy as np

from ms_speed_planner.config import load_config
from ms_speed_planner.core import ocp
from ms_speed_planner.core.cost import stage_cost, weight_parameter, weights_from_config
from ms_speed_planner.core.simulation import plan_route
from ms_speed_planner.io.road_files import load_road

ROOT = Path(__file__).resolve().parent.parent
ROUTES = ROOT / "ms_speed_planner" / "data" / "routes"
ROADS = {"a1": "a1_s_firenze_arezzo_chiusi", "furka": "alps_furka_pass_west"}
RUNS = ("min_time-0", "jerk-5", "jerk-50", "jerk-500", "acceleration-0.01", "acceleration-0.03", "acceleration-0.1",
        "ms-0.05", "ms-0.1", "ms-0.3", "adaptive-10", "adaptive-30", "adaptive-100", "adaptive-300")
LIMITS = {"objective_rel": 0.005, "msi_max_pt": 0.1, "travel_time_rel": 0.005}


def run_config(run: str):
    cost, weight = run.rsplit("-", 1)
    over = {"cost": cost, "solve_timeout_s": 0.0}
    if weight_parameter(cost):
        over[weight_parameter(cost)] = float(weight)
    return load_config(overrides=over)


END_EXCLUDED_M = 500.0
"""The final approach left out of ``objective`` [m] (see the module docstring)."""


@contextlib.contextmanager
def reference_tolerance(tol: float | None):
    """IPOPT's tolerances set from ``tol`` for the solvers built inside (none: the package's)."""
    saved = dict(ocp.IPOPT_TOLERANCES)
    if tol is not None:
        ocp.IPOPT_TOLERANCES.update(tol=tol, constr_viol_tol=tol / 10.0, acceptable_tol=tol * 10.0)
    try:
        yield
    finally:
        ocp.IPOPT_TOLERANCES.update(saved)


def objective(plan, cfg, end_m: float | None = None) -> float:
    """Stage cost of ``cfg`` integrated over the driven profile where v >= v_min (and s <= end_m)."""
    ev = plan.evaluation
    keep = plan.v_mps >= cfg.v_min_mps * (1 - 1e-9)
    if end_m is not None:
        keep &= plan.s_m <= end_m
    v = plan.v_mps[keep]
    cost = stage_cost(weights_from_config(cfg).as_array(), v, plan.j_mps3[keep], plan.a_t_mps2[keep],
                      plan.a_n_mps2[keep], ev.h[keep], ev.msi_pct[keep])
    return float(np.trapezoid(cost, plan.s_m[keep]))


def per_tick(road, cfg, solver: str, ticks: int, starts_m) -> dict:
    """
    Largest relative difference of the horizon objective between ``solver`` and IPOPT on identical problems.

    From each start, IPOPT drives ``ticks`` ticks of ideal tracking; at each tick both solvers (each with its
    own warm start) solve the same window from the same state.
    """
    from ms_speed_planner.core.ocp import IX_V, N_X, SpeedOptimizer
    from ms_speed_planner.core.planner import HorizonPlanner, limits_from_config

    worst, dv_max, n, used, relaxed = 0.0, 0.0, 0, 0, 0
    w = weights_from_config(cfg)
    for s0 in starts_m:
        hp = HorizonPlanner(road, cfg.replace(solver="ipopt"))
        other = SpeedOptimizer(horizon_steps=cfg.horizon_steps, solver=solver)
        x = np.zeros(N_X)
        x[IX_V] = float(min(hp.speed_bound(np.array([s0]), cfg)[0], 15.0))
        s = float(s0)
        for _ in range(ticks):
            ds, rho, rho_b, vmax = hp.window(s, float(x[IX_V]), cfg)
            shift = 1.0 if hp._previous is None else float(np.interp(s, hp._previous[0],
                                                                     np.arange(hp._previous[0].size)))
            b = other.solve(x0=x, ds_m=ds, curvature_1pm=rho, v_max_mps=vmax, curvature_bound_1pm=rho_b,
                            warm_shift=shift, weights=w, limits=limits_from_config(cfg),
                            susceptibility=cfg.susceptibility, max_iter=cfg.max_iter, timeout_s=None)
            ds, rho, a = hp.solve(s, x, cfg)
            if a.success and b.success and ("relaxed" in a.status or "relaxed" in b.status):
                relaxed += 1  # not the same problem: IPOPT's one slack against one per node (core/rti.py)
            elif a.success and b.success:
                fa, fb = (float(np.sum(ds * (0.5 * (c[1:] + c[:-1]) + w.w_u * sol.j_mps3**2)))
                          for sol, c in ((sol, stage_cost(w.as_array(), sol.v_mps, 0.0, sol.a_t_mps2, sol.a_n_mps2,
                                                          sol.h, sol.msi_pct)) for sol in (a, b)))
                worst = max(worst, abs(fb - fa) / abs(fa))
                dv_max = max(dv_max, float(np.max(np.abs(a.v_mps - b.v_mps))))
                n += 1
                used += b.solver_used == solver
            x = a.states[1].copy()
            s += float(ds[0])
    return {"problems": n, "objective_rel_max": worst, "dv_max_mps": dv_max, "solved_by_solver": used,
            "relaxed_left_out": relaxed}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--roads", default="a1,furka")
    parser.add_argument("--runs", default=",".join(RUNS))
    parser.add_argument("--solver", default="sqp")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results_quality.json"))
    parser.add_argument("--reference-tol", type=float, default=None,
                        help="IPOPT's tol for the reference only (constr_viol_tol a tenth, acceptable_tol ten times "
                             "it; default the package's 1e-5)")
    parser.add_argument("--reuse-reference", action="store_true",
                        help="take the reference's row of each run from --out when it is there (with the same "
                             "--reference-tol): IPOPT's plans are deterministic, so only the solver under test is "
                             "run again; valid while the reference's code is unchanged")
    parser.add_argument("--per-tick", type=int, default=0,
                        help="instead of whole roads: this many identical problems from each of 3 starts per run")
    args = parser.parse_args()
    if args.per_tick:
        out = {}
        for key in args.roads.split(","):
            road = load_road(ROUTES / f"{ROADS[key]}.csv")
            starts = np.linspace(0.1, 0.7, 3) * road.length_m
            for run in args.runs.split(","):
                r = per_tick(road, run_config(run), args.solver, args.per_tick, starts)
                out[f"{key}/{run}"] = r
                print(f"{key} {run}: {r['problems']} problems, objective within {r['objective_rel_max']:.2e}, "
                      f"|dv| <= {r['dv_max_mps']:.2e} m/s, {r['solved_by_solver']} by {args.solver}, "
                      f"{r['relaxed_left_out']} relaxed left out", flush=True)
        old = json.loads(Path(args.out).read_text()) if Path(args.out).is_file() else {}
        Path(args.out).write_text(json.dumps({**old, **out}, indent=2) + "\n")
        return 0
    out_path = Path(args.out)
    results = json.loads(out_path.read_text()) if out_path.is_file() else {"limits": LIMITS, "runs": {}}
    for key in args.roads.split(","):
        road = load_road(ROUTES / f"{ROADS[key]}.csv")
        for run in args.runs.split(","):
            cfg = run_config(run)
            row = {}
            old = results["runs"].get(f"{key}/{run}", {})
            if args.reuse_reference and "ipopt" in old and old.get("reference_tol") == args.reference_tol:
                row["ipopt"] = old["ipopt"]
                row["reference_reused"] = True
            for solver in ("ipopt", args.solver):
                if solver in row:
                    continue
                t0 = time.perf_counter()
                with reference_tolerance(args.reference_tol if solver == "ipopt" else None):
                    plan = plan_route(road, cfg.replace(solver=solver))
                row[solver] = {"objective": objective(plan, cfg, road.length_m - END_EXCLUDED_M),
                               "objective_full": objective(plan, cfg), "msi_max_pct": plan.evaluation.msi_max_pct,
                               "travel_time_s": plan.travel_time_s, "ticks": plan.ticks,
                               "solver_failures": plan.solver_failures, "wall_time_s": time.perf_counter() - t0}
            ref, new = row["ipopt"], row[args.solver]
            row["objective_rel"] = abs(new["objective"] - ref["objective"]) / abs(ref["objective"])
            row["objective_full_rel"] = abs(new["objective_full"] - ref["objective_full"]) / abs(ref["objective_full"])
            row["msi_max_pt"] = abs(new["msi_max_pct"] - ref["msi_max_pct"])
            row["travel_time_rel"] = abs(new["travel_time_s"] - ref["travel_time_s"]) / ref["travel_time_s"]
            row["pass"] = all(row[k] <= v for k, v in LIMITS.items())
            if args.reference_tol is not None:
                row["reference_tol"] = args.reference_tol
            results["runs"][f"{key}/{run}"] = row
            print(f"{key} {run}: objective {row['objective_rel'] * 100:.3f} % "
                  f"(whole road {row['objective_full_rel'] * 100:.3f} %), msi {row['msi_max_pt']:.3f} pt, "
                  f"time {row['travel_time_rel'] * 100:.3f} %, wall ipopt {ref['wall_time_s']:.0f} s / "
                  f"{args.solver} {new['wall_time_s']:.0f} s, {'ok' if row['pass'] else 'FAIL'}", flush=True)
            out_path.write_text(json.dumps(results, indent=2) + "\n")
    bad = [k for k, r in results["runs"].items() if not r["pass"]]
    print(f"{len(results['runs'])} runs, {len(bad)} outside the limits: {', '.join(bad) or 'none'}")
    return 0 if not bad else 1


if __name__ == "__main__":
    sys.exit(main())
