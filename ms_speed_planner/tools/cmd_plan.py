"""
``ms-speed-planner plan`` and ``sweep``: whole-road plans, and the cost comparison over roads and weights.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
from pathlib import Path

from ms_speed_planner.errors import ConfigError, InputError, OutputError
from ms_speed_planner.io.atomic import check_output
from ms_speed_planner.tools.options import (
    PROG,
    _add_force_argument,
    _add_progress_arguments,
    _add_section_arguments,
    _section,
    _signals,
)
from ms_speed_planner.tools.progress import Progress, progress_mode

# --- plan and sweep --------------------------------------------------------------------------------

def _add_config_arguments(p) -> None:
    p.add_argument("--config", type=Path, default=None, metavar="FILE.yaml",
                   help="parameter file (default: the package's config/ms_speed_planner.yaml)")
    p.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                   help="override one parameter (repeatable), e.g. --param v_max_mps:=30.0")


def _config_from_args(args: argparse.Namespace, **extra):
    from ms_speed_planner.config import load_config, parse_override

    overrides = dict(parse_override(text) for text in args.param)
    overrides.update(extra)
    return load_config(args.config, overrides)


def _add_plan(subparsers) -> None:
    from ms_speed_planner.config import COST_NAMES

    p = subparsers.add_parser(
        "plan", help="plan the speed along a whole road (the paper's receding-horizon simulation)",
        description="Plan the speed along a road with the spatial NMPC and ideal tracking, and write "
                    "DIR/profile.csv, DIR/summary.json and DIR/profile.png. A speed limit of the road file "
                    "below v_min_mps is an error (the planner never drives slower than v_min).")
    p.add_argument("--route", required=True, type=Path, metavar="FILE", help="road: CSV, GPX or GeoJSON")
    _add_section_arguments(p, "plan")
    p.add_argument("--cost", choices=COST_NAMES, default=None, help="cost function (default: the config's)")
    p.add_argument("--weight", type=float, default=None,
                   help="the cost's weight (C_j for jerk, C_a for acceleration, C_MS for ms and adaptive)")
    p.add_argument("--msi-target", type=float, default=None, metavar="X",
                   help="comfort budget: the fastest profile whose peak MSI stays at or below X %% (searches the ms "
                        "cost's weight, then a weight schedule along the road; --cost and --weight do not apply); "
                        "DIR/budget.json records the search")
    p.add_argument("--budget-method", choices=("schedule", "weight"), default=None,
                   help="with --msi-target: schedule (a C_MS schedule along the road, the default) or weight (one "
                        "C_MS for the whole road, the floor)")
    p.add_argument("--msi-after-arrival", action="store_true",
                   help="with --msi-target: the peak also counts the MSI the passengers build up after arrival")
    p.add_argument("--out", type=Path, default=Path("results/plan"), metavar="DIR",
                   help="output directory (default: %(default)s)")
    _add_force_argument(p)
    p.add_argument("--no-plot", action="store_true", help="skip the PNG")
    _add_progress_arguments(p)
    _add_config_arguments(p)
    p.set_defaults(handler=_cmd_plan)


def _cmd_plan(args: argparse.Namespace) -> int:
    from ms_speed_planner.core.cost import weight_parameter
    from ms_speed_planner.core.simulation import plan_route
    from ms_speed_planner.io.results import write_plan
    from ms_speed_planner.io.road_files import load_road

    extra = {"cost": args.cost} if args.cost else {}
    config = _config_from_args(args, **extra)
    if args.weight is not None:
        field = weight_parameter(config.cost)
        if not field:
            raise ConfigError("min_time has no weight to set: drop --weight")
        try:
            config = config.replace(**{field: args.weight})
        except ConfigError as exc:
            raise ConfigError(f"--weight {args.weight:g}: {exc}") from None
    if args.msi_target is None and (args.budget_method is not None or args.msi_after_arrival):
        raise ConfigError("--budget-method and --msi-after-arrival belong to --msi-target: add it, or drop them")
    if args.msi_target is not None:
        if args.cost is not None or args.weight is not None:
            raise ConfigError("--msi-target chooses the cost and its weight: drop --cost/--weight")
        try:  # the range check of msi_target_pct, with its message
            config.replace(msi_target_pct=args.msi_target)
        except ConfigError as exc:
            raise ConfigError(f"--msi-target {args.msi_target:g}: {exc}") from None
        if not args.msi_target > 0.0:
            raise ConfigError(f"--msi-target {args.msi_target:g}: must be > 0 %")
    _signals.will_write(args.out, force=args.force, inputs=[args.route, args.config])
    road = load_road(args.route, smoothing_m=config.road_smoothing_m, max_gap_m=config.road_max_gap_m,
                     v_min_mps=config.v_min_mps)
    road, section = _section(road, args.start_m, args.end_m)
    if args.msi_target is not None:
        return _plan_budget(args, config, road, section)
    progress = Progress(f"plan {config.cost}", road.length_m / 1000.0, unit="km", decimals=2,
                        mode=progress_mode(args.quiet), interval_s=args.progress_interval_s)

    def tick(s_m: float, length_m: float) -> None:
        _signals.check()   # between ticks: an interrupt swallowed inside a solve is raised here
        progress.update(s_m / 1000.0, length_m / 1000.0)

    with progress:
        result = plan_route(road, config, progress=tick)
        _signals.check()
    write_plan(result, args.out, config=config, route=args.route.stem, plot=not args.no_plot,
               overwrite=args.force, section_m=section)
    s = result.summary()
    where = f" [{section[0]:.0f}-{section[1]:.0f} m]" if section else ""
    print(f"{args.route.stem}{where}: {config.cost}, {s['distance_m'] / 1000:.1f} km in "
          f"{s['travel_time_s'] / 60:.1f} min, max MSI {s['msi_max_pct']:.2f} %, max ISO MSI "
          f"{s['msi_iso_max_pct']:.2f} %, {s['ticks']} ticks, {s['solver_failures']} solver failures, median solve "
          f"{s['solve_ms']['median']:.1f} ms")
    print(f"wrote {args.out}/profile.csv, summary.json" + ("" if args.no_plot else ", profile.png"))
    return 0


def _plan_budget(args: argparse.Namespace, config, road, section) -> int:
    """``plan --msi-target X``: the comfort budget (core/budget.py), written like a plan, with DIR/budget.json."""
    import json

    from ms_speed_planner.core.budget import plan_to_target
    from ms_speed_planner.io.atomic import StagedOutput
    from ms_speed_planner.io.results import write_plan

    quiet = progress_mode(args.quiet) == "off"

    def trial(t) -> None:
        _signals.check()
        if not quiet:
            print(f"budget {args.msi_target:g} %: {t.stage} C_MS {t.c_ms:.4g}: peak {t.msi_max_pct:.3f} %, "
                  f"{t.travel_time_s / 60:.2f} min", file=sys.stderr, flush=True)

    plan = plan_to_target(road, config.replace(msi_target_pct=0.0), args.msi_target, method=args.budget_method or "schedule",
                          after_arrival=args.msi_after_arrival, progress=trial)
    _signals.check()
    used = plan.schedule.config(config)
    write_plan(plan.result, args.out, config=used, route=args.route.stem, plot=not args.no_plot,
               overwrite=args.force, section_m=section)
    with StagedOutput(args.out / "budget.json", overwrite=True) as staged:
        staged.path.write_text(json.dumps({**plan.summary(), "route": args.route.stem,
                                           "section_m": list(section) if section else None}, indent=2) + "\n")
        staged.commit()
    s = plan.result.summary()
    where = f" [{section[0]:.0f}-{section[1]:.0f} m]" if section else ""
    print(f"{args.route.stem}{where}: comfort budget {args.msi_target:g} % ({plan.method}"
          f"{'' if plan.met else ', NOT met'}): {s['distance_m'] / 1000:.1f} km in {s['travel_time_s'] / 60:.2f} min, "
          f"max MSI {plan.msi_max_pct:.3f} % (after arrival {plan.msi_after_arrival_pct:.3f} %), max ISO MSI "
          f"{s['msi_iso_max_pct']:.2f} %, {len(plan.trials)} whole-road plans in {plan.wall_time_s:.0f} s")
    print(f"wrote {args.out}/profile.csv, summary.json, budget.json" + ("" if args.no_plot else ", profile.png"))
    return 0 if plan.met else 1


def _parse_weights(texts: list[str]) -> dict[str, list[float]] | None:
    """Parse ``cost=w1,w2`` items (a bare ``cost``: its built-in grid) into a mapping (None when there are none)."""
    from ms_speed_planner.errors import ConfigError
    from ms_speed_planner.tools.sweep import DEFAULT_BASELINES, DEFAULT_WEIGHTS

    if not texts:
        return None
    grid = {**DEFAULT_WEIGHTS, **DEFAULT_BASELINES}
    weights: dict[str, list[float]] = {}
    for text in texts:
        cost, sep, values = text.partition("=")
        try:
            weights[cost] = [float(v) for v in values.split(",")] if sep else list(grid.get(cost, (0.0,)))
        except ValueError:
            raise ConfigError(f"--weights {text!r}: expected cost=w1,w2,... with numbers") from None
    return weights


def _add_sweep(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep", help="run costs x weights x passenger groups over one road or many, on Dask",
        description="Plan every road with each cost, weight and passenger susceptibility as a Dask task: on an "
                    "embedded local cluster (one single-threaded worker process per core) or, with --scheduler, "
                    "on an existing cluster whose workers see DIR and the roads at the same paths. Each run is "
                    "written whole to DIR/runs/<route>/<cost>-<weight>[-s<P>]/ (one --route alone: "
                    "DIR/runs/<cost>-<weight>[-s<P>]/); then DIR/table.csv (one row per run, failed runs with "
                    "their error; the baselines human and lateral_cap too, unless --no-baselines), table.md and the Pareto "
                    "figures (one --route: the paper's comparison plots; "
                    "several roads: pareto/<route>.png and pareto_all.png). Exit code 1 if some run failed, "
                    "130 on Ctrl-C (the runs completed are kept: finish with --resume).")
    p.add_argument("--route", action="append", default=[], type=Path, metavar="FILE",
                   help="road: CSV, GPX or GeoJSON (repeatable)")
    p.add_argument("--routes", action="append", default=[], type=Path, metavar="DIR",
                   help="every *.csv, *.gpx and *.geojson road in DIR (repeatable)")
    p.add_argument("--out", type=Path, default=Path("results/sweep"), metavar="DIR",
                   help="output directory (default: %(default)s)")
    p.add_argument("--costs", action="append", default=[], metavar="COST,COST",
                   help="costs to run, each with its --weights or the built-in grid (default: the costs of "
                        "--weights, or all five)")
    p.add_argument("--weights", action="append", default=[], metavar="COST=W1,W2",
                   help="weights of one cost (repeatable; default: the built-in grid of every cost)")
    p.add_argument("--susceptibility", default=None, metavar="P1,P2",
                   help="passenger susceptibilities to sweep (default: the config's, no -s suffix)")
    p.add_argument("--start-m", type=float, default=None, help="plan every road from this arc length [m]")
    p.add_argument("--end-m", type=float, default=None,
                   help="plan every road up to this arc length [m] (a shorter road: to its end)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                   help="run on this Dask scheduler's workers (default: an embedded local cluster)")
    p.add_argument("--jobs", type=int, default=None,
                   help="worker processes of the embedded cluster (default: the number of cores)")
    p.add_argument("--resume", action="store_true",
                   help="keep the runs already complete in DIR for the same road file and parameters")
    p.add_argument("--force", action="store_true",
                   help="delete an existing DIR first; without it (or --resume) an existing, non-empty DIR is an "
                        "error")
    p.add_argument("--no-profile", action="store_true",
                   help="write only each run's summary.json (no profile.csv, profile.png or MSI curve plots)")
    p.add_argument("--no-plot", action="store_true", help="no profile.png per run")
    p.add_argument("--no-baselines", action="store_true",
                   help="leave out the baseline rows (the human-like driver, and naive lateral-acceleration caps "
                        "at 1.0/1.5/2.0 m/s^2: rows human and lateral_cap, weight = the cap), which every sweep "
                        "adds by default")
    p.add_argument("--quiet", action="store_true", help="no progress bar or progress lines")
    _add_config_arguments(p)
    p.set_defaults(handler=_cmd_sweep)


def _cmd_sweep(args: argparse.Namespace) -> int:
    from ms_speed_planner.errors import ConfigError
    from ms_speed_planner.tools.fleet import (
        FleetInterrupted,
        RunProgress,
        check_scheduler_address,
        find_roads,
        plan_fleet,
        run_fleet,
        write_fleet_outputs,
    )
    from ms_speed_planner.tools.sweep import DEFAULT_BASELINES, DEFAULT_WEIGHTS, sweep_runs

    config = _config_from_args(args)
    weights = _parse_weights(args.weights)
    if args.costs:
        costs = [c.strip() for text in args.costs for c in text.split(",") if c.strip()]
        stray = sorted(set(weights or {}) - set(costs))
        if stray:
            raise ConfigError(f"--weights for {', '.join(stray)}: not among --costs {','.join(costs)}")
        grid = {**DEFAULT_WEIGHTS, **DEFAULT_BASELINES}
        weights = {c: (weights or {}).get(c, grid.get(c, (0.0,))) for c in costs}
    runs = sweep_runs(weights, baselines=not args.no_baselines)
    susceptibilities = None
    if args.susceptibility is not None:
        try:
            susceptibilities = [float(v) for v in args.susceptibility.split(",")]
        except ValueError:
            raise ConfigError(f"--susceptibility {args.susceptibility!r}: expected P1,P2,... with numbers") from None
    if args.jobs is not None and (args.scheduler is not None or args.jobs < 1):
        raise ConfigError("--jobs sets the embedded cluster's workers (>= 1); with --scheduler the cluster's "
                          "workers run the sweep: drop --jobs" if args.scheduler else f"--jobs {args.jobs}: must be >= 1")
    for option, value in (("--start-m", args.start_m), ("--end-m", args.end_m)):
        if value is not None and not math.isfinite(value):
            raise ConfigError(f"{option} {value}: must be a finite arc length [m]")
    if (args.start_m is not None and args.start_m < 0) or (
            args.start_m is not None and args.end_m is not None and args.end_m <= args.start_m):
        raise ConfigError(f"--start-m {args.start_m} / --end-m {args.end_m}: need 0 <= start < end")
    if args.scheduler is not None:
        check_scheduler_address(args.scheduler)
    if args.resume and args.force:
        raise ConfigError("--resume keeps the runs in DIR, --force deletes them: choose one")
    if args.out.exists() and not args.out.is_dir():
        raise InputError(f"--out {args.out}: exists and is not a directory")
    flat = len(args.route) == 1 and not args.routes
    roads = find_roads(args.route, args.routes)
    if args.start_m is not None:   # every road must reach the section's start, as plan checks it
        from ms_speed_planner.io.road_files import load_road

        for road_file in roads:
            length = load_road(road_file.path, smoothing_m=config.road_smoothing_m, max_gap_m=config.road_max_gap_m,
                               v_min_mps=config.v_min_mps).length_m
            if args.start_m >= length:
                raise ConfigError(f"--start-m {args.start_m:g}: beyond the end of {road_file.path} ({length:.1f} m)")
    if args.out.is_dir() and any(args.out.iterdir()) and not args.resume:
        if not args.force:
            raise OutputError(f"{args.out}: already exists; pass --resume to finish that sweep, --force to "
                              "replace it, or choose another --out")
        check_output(args.out, overwrite=True, inputs=[*(r.path for r in roads), args.config])
        shutil.rmtree(args.out)
    fleet = plan_fleet(roads, runs, base=config, susceptibilities=susceptibilities, start_m=args.start_m,
                       end_m=args.end_m, flat=flat)
    profiles = not args.no_profile
    try:  # Ctrl-C and SIGTERM raise CommandInterrupted (main's _Signals); a second one exits at once
        result = run_fleet(fleet, args.out, start_m=args.start_m, end_m=args.end_m, scheduler=args.scheduler,
                           workers=args.jobs, resume=args.resume, profile=profiles, plot=not args.no_plot,
                           progress=lambda total: RunProgress(total, mode="off" if args.quiet else "auto"))
        written = write_fleet_outputs(result.rows, args.out, flat=flat, profiles=profiles)
    except FleetInterrupted as exc:
        print(f"{PROG}: interrupted; {exc.complete} of {exc.total} runs are complete in {args.out}/runs (each "
              f"one whole), no table was written; run the same command with --resume to finish",
              file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; the runs in {args.out}/runs are each whole, the table may be missing: "
              f"run the same command with --resume to finish", file=sys.stderr)
        return 130
    if flat:
        print((args.out / "table.md").read_text())
    names = ", ".join(str(p.relative_to(args.out)) for p in written if p.parent == args.out)
    print(f"wrote {args.out}/: {names}, {sum(p.parent.name == 'pareto' for p in written)} per-road figures in "
          f"pareto/ and {len(result.rows)} runs under runs/ ({result.ran} run, {result.resumed} kept from a "
          f"previous sweep, {result.failed} failed) in {result.wall_time_s:.1f} s"
          if not flat else f"wrote {args.out}/{names} and {len(result.rows)} runs under {args.out}/runs/ "
          f"({result.ran} run, {result.resumed} kept, {result.failed} failed) in {result.wall_time_s:.1f} s")
    if result.failed:
        print(f"{PROG}: {result.failed} run(s) failed; their errors are in the error column of "
              f"{args.out}/table.csv", file=sys.stderr)
        return 1
    return 0


