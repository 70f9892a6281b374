"""
HPIPM's iterations per QP along a receding horizon: a load-independent A/B of HPIPM's options (issue 11).

Wall times on this shared machine vary by up to 2x between runs of the same
loop; iteration counts do not.  For each road and rate this drives the
``sqp`` loop of :func:`bench_solvers.run_loop` (iterations only) and, after
every QP the SQP solves, solves the same QP once more with a bare call of
the solver's HPIPM instance, whose ``stats()`` give its iteration count.
Reported per case: QPs, HPIPM iterations (total, mean, how many reached
``iter_max``), how many QPs passed the SQP's check of their solution, and the
IPOPT takeovers.  Each ``--hpipm`` option set runs as its own case.

Usage::

    .venv/bin/python bench/qp_iterations.py [--cases furka:10:300,a16:10:500] \
        [--hpipm '{"mode": "speed", "iter_max": 50}' ...] [--out bench/results_qp_iterations.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_solvers as bs  # noqa: E402

from ms_speed_planner.config import load_config  # noqa: E402
from ms_speed_planner.core import rti  # noqa: E402
from ms_speed_planner.io.road_files import load_road  # noqa: E402

ROADS = {"furka": "alps_furka_pass_west", "susten": "alps_susten_pass_east", "spluegen": "alps_spluegen_pass_south",
         "a1": "a1_s_firenze_arezzo_chiusi", "a16": "a16_e_baiano_avellino"}
DEFAULT_CASES = "furka:10:300,spluegen:10:300,a16:10:500,a1:2:300"


def count_iterations() -> list:
    """Make every SqpSolver record (HPIPM iterations, passed the check, convexified) of each QP it solves."""
    records = []
    init = rti.SqpSolver.__init__

    def init_counting(self, *args, **kwargs):
        init(self, *args, **kwargs)

        def counted(evaluate, buf, convexified, qp):
            def run():
                evaluate()
                hnz = self.c_hnz if convexified else self.o_hnz + self.b_reg[0] * self.reg_diag
                grad = self.c_grad if convexified else self.o_grad
                qp(h=ca.DM(self.Hsp, hnz), g=grad, a=ca.DM(self.Jsp, self.o_jnz), lba=self.lbg - self.o_g,
                   uba=-self.o_g, lbx=self.b_dlb, ubx=self.b_dub)
                passed = (buf.ret() == 0 and np.isfinite(self.o_qpres[0]) and self.o_qpres[0] <= rti.QP_TOL
                          and self.o_curv[0] >= 0.0)
                records.append((int(qp.stats()["iter_count"]), bool(passed), convexified))
            return run

        def counted_riccati(step):  # HPIPM through its C API reports its own iterations
            def run():
                step.run()
                passed = (step.ret() == 0 and np.isfinite(self.o_qpres[0]) and self.o_qpres[0] <= rti.QP_TOL
                          and self.o_curv[0] >= 0.0)
                records.append((step.iterations, bool(passed), False))
            return run

        for (convexified, accurate), (buf, evaluate) in list(self._steps.items()):
            if isinstance(buf, rti._RiccatiStep):
                self._steps[convexified, accurate] = (buf, counted_riccati(buf))
                continue
            qp = self.qp_accurate if accurate else self.qp if convexified else self.qp_exact
            self._steps[convexified, accurate] = (buf, counted(evaluate, buf, convexified, qp))

    rti.SqpSolver.__init__ = init_counting
    return records


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", default=DEFAULT_CASES, help="road:rate_hz:ticks, comma-separated; roads: "
                        + ", ".join(ROADS))
    parser.add_argument("--hpipm", action="append", default=None,
                        help="HPIPM options as JSON (repeat for an A/B; default: rti.HPIPM_OPTIONS)")
    parser.add_argument("--accurate-share", action="append", type=float, default=None,
                        help="rti.ACCURATE_SHARE (repeat for an A/B; inf: never the accurate QP)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results_qp_iterations.json")
    args = parser.parse_args(argv)
    option_sets = [json.loads(h) for h in args.hpipm] if args.hpipm else [dict(rti.HPIPM_OPTIONS)]
    shares = args.accurate_share or [rti.ACCURATE_SHARE]
    records = count_iterations()
    cfg = load_config(overrides={"solve_timeout_s": 0.0})
    results = []
    for case in args.cases.split(","):
        name, rate, ticks = case.split(":")
        road = load_road(bs.ROUTES / f"{ROADS[name]}.csv")
        for options, share in [(o, a) for o in option_sets for a in shares]:
            rti.HPIPM_OPTIONS, rti.ACCURATE_SHARE = options, share
            records.clear()
            r = bs.run_loop(road, cfg, "sqp", float(rate), int(ticks), None, 0)
            its = np.array([it for it, _, _ in records])
            out = {"road": ROADS[name], "rate_hz": float(rate), "ticks": r["ticks"], "hpipm": options,
                   "accurate_share": share, "solve_s": r["solve_ms"]["total"] / 1e3,
                   "qps": int(its.size), "hpipm_iterations": int(its.sum()), "mean": float(its.mean()),
                   "at_iter_max": int(np.sum(its >= options.get("iter_max", 50))),
                   "passed_check": int(sum(p for _, p, _ in records)),
                   "convexified": int(sum(c for _, _, c in records)),
                   "ipopt_took_over": r["solver_used"].get("ipopt", 0), "failures": r["failures"]}
            results.append(out)
            print(f"{name} {rate} Hz {json.dumps(options)} accurate share {share:g}: {out['ticks']} ticks, {out['qps']} QPs "
                  f"({out['convexified']} convexified, {out['passed_check']} passed), HPIPM iterations "
                  f"{out['hpipm_iterations']} (mean {out['mean']:.1f}, {out['at_iter_max']} at iter_max), IPOPT "
                  f"took over {out['ipopt_took_over']}, failures {out['failures']}, solving {out['solve_s']:.1f} s", flush=True)
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
