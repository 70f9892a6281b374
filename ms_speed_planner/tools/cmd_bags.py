"""
``ms-speed-planner make-bag``, ``replay`` and ``demo``: recorded drives, and drives through the node.
"""

from __future__ import annotations

import argparse
import signal
import sys
import tempfile
import threading
from pathlib import Path

from ms_speed_planner.core.evaluation import evaluate_profile
from ms_speed_planner.io.road_files import BUNDLED_ROUTES_DIR
from ms_speed_planner.tools.cmd_plan import _add_config_arguments, _config_from_args
from ms_speed_planner.tools.options import (
    EXIT_INTERRUPTED,
    PROG,
    _add_force_argument,
    _add_progress_arguments,
    _add_section_arguments,
    _Aliased,
    _distinct_topics,
    _nonnegative,
    _nonnegative_finite,
    _positive_seconds,
    _section,
    _signals,
    _topic_name,
)
from ms_speed_planner.tools.progress import Progress, progress_mode

# --- make-bag, replay, demo ------------------------------------------------------------------------

_REPO_ROOT = Path(__file__).resolve().parent.parent.parent
DEMO_BAG = _REPO_ROOT / "bags" / "furka_climb"
"""The demo's bag: 4.0 km of the Furka pass road's west ramp, driven by the human-like driver (5.5 min)."""
DEMO_ROUTE = BUNDLED_ROUTES_DIR / "alps_furka_pass_west.csv"
DEMO_SECTION_M = (3000.0, 7000.0)
DEMO_OVERRIDES = {"cost": "ms", "c_ms": 0.085}
"""The demo's cost and weight.  On a trip of minutes the passengers' MSI stays at a few per cent, so the
adaptive cost (h weighted by the current MSI) plans almost like minimum time: the ms cost, h weighted
directly, is the one that fits a short trip.  C_MS = 0.085 is the weight at which the planner is as fast as
the recorded drive or faster on this road (docs/replay.md, "The demo")."""

MAKE_BAG_PROGRESS_MESSAGES = 50_000
"""make-bag shows progress only for a bag of at least this many odometry messages (about 5 s of writing)."""


def _add_make_bag(subparsers) -> None:
    from ms_speed_planner.interface import DEFAULT_ODOM_TOPIC, DEFAULT_PATH_TOPIC
    from ms_speed_planner.tools.make_bag import (
        DEFAULT_START_TIME_S,
        MAX_ODOM_MESSAGES,
        MAX_ODOM_RATE_HZ,
        MIN_ODOM_RATE_HZ,
    )

    p = subparsers.add_parser(
        "make-bag", help="make a recorded drive (Path + 20 Hz Odometry) from a road file",
        description="Drive a road with a plain human-like driver (speed bounded by a lateral-acceleration "
                    "comfort limit, the speed limit and a maximum speed; bounded acceleration and deceleration; "
                    "from rest to rest) and write a bag: nav_msgs/Path once at the start (frame 'map'), "
                    "nav_msgs/Odometry at 20 Hz (child 'base_link', twist.linear.x = speed, twist.angular.z = "
                    "speed * curvature). BAG is a rosbag2 directory, or a plain MCAP file if it ends in .mcap.")
    p.add_argument("--route", required=True, type=Path, metavar="FILE", help="road: CSV, GPX or GeoJSON")
    p.add_argument("--out", required=True, type=Path, metavar="BAG", help="bag to write")
    _add_force_argument(p)
    _add_section_arguments(p, "use")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="rosbag2 storage (default: mcap)")
    p.add_argument("--no-compress", action="store_true", help="do not zstd-compress the MCAP chunks")
    p.add_argument("--a-lat-max-mps2", type=float, default=2.0, help="lateral comfort bound (default: %(default)s)")
    p.add_argument("--v-max-mps", type=float, default=36.11, help="highest speed chosen (default: %(default)s)")
    p.add_argument("--a-accel-mps2", type=float, default=1.0, help="largest acceleration (default: %(default)s)")
    p.add_argument("--a-decel-mps2", type=float, default=1.5, help="largest deceleration (default: %(default)s)")
    p.add_argument("--odom-rate-hz", "--rate-hz", dest="odom_rate_hz", type=float, default=20.0, action=_Aliased,
                   deprecated=("--rate-hz",),
                   help=f"odometry rate, {MIN_ODOM_RATE_HZ:g} to {MAX_ODOM_RATE_HZ:g} Hz and at most "
                        f"{MAX_ODOM_MESSAGES:,} messages (default: %(default)s; --rate-hz: the deprecated name)")
    p.add_argument("--path-spacing-m", type=float, default=2.0,
                   help="distance between Path poses (default: %(default)s)")
    p.add_argument("--path-period-s", type=float, default=0.0,
                   help="repeat the Path every this many seconds (default: 0, once)")
    p.add_argument("--path-topic", type=_topic_name, default=DEFAULT_PATH_TOPIC, help="default: %(default)s")
    p.add_argument("--odom-topic", type=_topic_name, default=DEFAULT_ODOM_TOPIC, help="default: %(default)s")
    _add_config_arguments(p)
    p.add_argument("--start-time-s", type=float, default=DEFAULT_START_TIME_S,
                   help="bag time of the first message, s since the epoch (default: 2025-01-01T00:00:00Z)")
    _add_progress_arguments(p)
    p.set_defaults(handler=_cmd_make_bag)


def _cmd_make_bag(args: argparse.Namespace) -> int:
    from ms_speed_planner.errors import BagError
    from ms_speed_planner.io.bag import bag_info
    from ms_speed_planner.io.road_files import load_road
    from ms_speed_planner.tools.make_bag import make_drive_bag

    _distinct_topics(path_topic=args.path_topic, odom_topic=args.odom_topic)
    _signals.will_write(args.out, force=args.force, error=BagError, inputs=[args.route, args.config])
    config = _config_from_args(args)  # the road's smoothing, gap and v_min checks, as plan reads it
    road = load_road(args.route, smoothing_m=config.road_smoothing_m, max_gap_m=config.road_max_gap_m,
                     v_min_mps=config.v_min_mps)
    full = road.length_m
    road, section = _section(road, args.start_m, args.end_m)
    section_text = f"{section[0]:.0f}-{section[1]:.0f} m" if section else f"0-{full:.0f} m"
    progress = Progress("make-bag", 0.0, unit="odometry messages", decimals=0, mode=progress_mode(args.quiet),
                        interval_s=args.progress_interval_s)

    def report(done: int, total: int) -> None:
        _signals.check()
        if total >= MAKE_BAG_PROGRESS_MESSAGES:
            progress.update(done, total)

    with progress:
        drive = make_drive_bag(
            road, args.out, path_spacing_m=args.path_spacing_m, path_period_s=args.path_period_s,
            start_time_s=args.start_time_s, path_topic=args.path_topic, odom_topic=args.odom_topic,
            storage=args.storage, compress=not args.no_compress, overwrite=args.force, progress=report,
            option_names={"rate_hz": "--odom-rate-hz", **{name: "--" + name.replace("_", "-") for name in (
                "path_spacing_m", "path_period_s", "start_time_s", "a_lat_max_mps2", "v_max_mps", "a_accel_mps2",
                "a_decel_mps2")}},
            custom_data={"ms_speed_planner.route": args.route.name, "ms_speed_planner.section_m": section_text,
                         "ms_speed_planner.core.driver": f"human-like: a_lat <= {args.a_lat_max_mps2:g} m/s^2, "
                                                         f"v <= {args.v_max_mps:g} m/s, a in [-{args.a_decel_mps2:g}, "
                                                         f"{args.a_accel_mps2:g}] m/s^2"},
            a_lat_max_mps2=args.a_lat_max_mps2, v_max_mps=args.v_max_mps, a_accel_mps2=args.a_accel_mps2,
            a_decel_mps2=args.a_decel_mps2, rate_hz=args.odom_rate_hz)
    ev = evaluate_profile(drive.t_s, drive.a_t_mps2, drive.a_n_mps2, iso_filter=config.iso_filter,
                          source=str(args.route))
    info = bag_info(args.out)
    size = sum(f.stat().st_size for f in ([args.out] if args.out.is_file() else args.out.iterdir()))
    counts = ", ".join(f"{t.count} x {name}" for name, t in info.topics.items())
    print(f"{args.route.stem} [{section_text}]: {road.length_m / 1000:.2f} km in {drive.travel_time_s:.1f} s "
          f"(max {drive.v_mps.max() * 3.6:.0f} km/h), max MSI {ev.msi_max_pct:.2f} %, "
          f"max ISO MSI {ev.msi_iso_max_pct:.2f} %")
    print(f"wrote {args.out} ({info.storage}, {size / 1024:.0f} KiB): {counts}")
    return 0


def _add_replay_arguments(p) -> None:
    from ms_speed_planner.interface import DEFAULT_ODOM_TOPIC, DEFAULT_PATH_TOPIC

    _add_force_argument(p)
    p.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                   help="override one node parameter (repeatable), e.g. --param c_ms:=0.1")
    p.add_argument("--config", type=Path, default=None, metavar="FILE.yaml",
                   help="parameter file of the node (default: the package's config/ms_speed_planner.yaml)")
    p.add_argument("--path-topic", type=_topic_name, default=DEFAULT_PATH_TOPIC,
                   help="nav_msgs/Path topic (default: %(default)s)")
    p.add_argument("--odom-topic", type=_topic_name, default=DEFAULT_ODOM_TOPIC,
                   help="nav_msgs/Odometry topic (default: %(default)s)")
    p.add_argument("--tracking-time-constant-s", type=_nonnegative_finite, default=0.0, metavar="TAU",
                   help="closed loop: first-order lag of the simulated vehicle (default: 0, ideal tracking)")
    p.add_argument("--max-duration-s", type=_positive_seconds, default=None,
                   help="closed loop: give up after this much simulated time (default: 3 x the recording, at least the recording + 300 s)")
    p.add_argument("--no-pin-cpus", dest="pin_cpus", action="store_false",
                   help="let the node and the replay's loop share all CPUs (default on Linux with 2 CPUs or "
                        "more: the node on one of its own)")
    _add_progress_arguments(p)


def _print_replay(result) -> None:
    s = result.summary
    d = s.get("driven", {})
    mode = s.get("mode", "").replace("_", " ")
    if "travel_time_s" in s:
        print(f"{mode}: travel {s['travel_time_s']:.1f} s over {s['distance_m'] / 1000:.2f} km, "
              f"max MSI {s['msi_max_pct']:.3f} %, max ISO MSI {s['msi_iso_max_pct']:.3f} %"
              + ("" if d.get("arrived", True) else " (did not reach the end)"))
    c = s.get("comparison", {})
    if "travel_time_recorded_s" in c:
        print(f"recorded drive: travel {c['travel_time_recorded_s']:.1f} s, max MSI {c['msi_max_recorded_pct']:.3f} %, "
              f"max ISO MSI {c['msi_iso_max_recorded_pct']:.3f} %")
    elif "planned_ahead_minus_driven_mean_mps" in c:
        print(f"planner's advice (its speed {c['preview_s']:g} s ahead) minus the recorded speed there: mean "
              f"{c['planned_ahead_minus_driven_mean_mps']:+.2f} m/s, RMS {c['planned_ahead_minus_driven_rms_mps']:.2f} "
              f"m/s, faster {100 * c['planned_ahead_faster_fraction']:.0f} % of the time")
    n = s.get("node", {})
    r = s.get("replay", {})
    if n:
        print(f"node: {n.get('ticks', 0)} ticks, {n.get('commands', 0)} commands, "
              f"{n.get('solver_failures', 0)} solver failures"
              + (f", median solve {n['solve_ms']['median']:.1f} ms" if n.get("solve_ms") else ""))
    m = s.get("driven_maxima")
    if m:
        print(f"driven: |a| max {m['a_total_mps2']:.3f} m/s^2 (bound {m['a_max_mps2']:.3f}), |j| max "
              f"{m['j_mps3']:.3f} m/s^3 (bound {m['j_max_mps3']:.3f})")
    e = s.get("end_of_road")
    if e:
        from ms_speed_planner.io.analysis import STOP_SPEED_MPS

        past = e["final_past_end_m"]
        where = ("at the end of the road" if abs(past) < 0.005 else
                 f"{abs(past):.2f} m {'beyond' if past > 0 else 'short of'} the end of the road")
        moving = e["final_speed_mps"] > STOP_SPEED_MPS
        print(f"end: the vehicle {'was still moving' if moving else 'stopped'} {where}"
              + (f", at {e['final_speed_mps']:.2f} m/s" if moving else ""))
    if r:
        print(f"replayed {r['sim_duration_s']:.1f} s of simulated time in {r['wall_time_s']:.1f} s "
              f"({r['speed_sim_s_per_wall_s']:.2f} x real time)")
        for line in (r.get("rejected_inputs") or [])[:5]:
            print(f"rejected by the node: {line}")
    print(f"output bag (rosbag2 MCAP): {result.out}")
    print(f"summary: {result.out / 'summary.json'}")
    if result.plot is not None:
        print(f"plot: {result.plot}")


def _run_replay(args: argparse.Namespace, *, bag: Path, out: Path, closed_loop: bool, rate: float,
                verdict: bool = False) -> int:
    from ms_speed_planner.config import parse_override
    from ms_speed_planner.ros.replay import replay

    _distinct_topics(path_topic=args.path_topic, odom_topic=args.odom_topic)
    overrides = dict(parse_override(text) for text in args.param)
    progress = Progress("replay", 0.0, unit="s of simulated time", decimals=0, mode=progress_mode(args.quiet),
                        interval_s=args.progress_interval_s)

    def report(sim_s: float, total_s: float) -> None:
        _signals.check()
        progress.update(sim_s, total_s)

    def on_term(signum, frame) -> None:
        # the replay stops on a flag that its loop checks (no exception inside a DDS callback): SIGTERM takes
        # the path of its Ctrl-C handler (the first asks the loop to stop, a second stops at once)
        signal.raise_signal(signal.SIGINT)

    previous = signal.signal(signal.SIGTERM, on_term) if threading.current_thread() is threading.main_thread() \
        else None
    try:
        with progress:
            result = replay(bag=bag, out=out, closed_loop=closed_loop, replay_speed=rate, overrides=overrides,
                            config_path=args.config, path_topic=args.path_topic, odom_topic=args.odom_topic,
                            tracking_time_constant_s=args.tracking_time_constant_s,
                            max_duration_s=args.max_duration_s, force=args.force, pin_cpus=args.pin_cpus,
                            progress=report)
    except KeyboardInterrupt as exc:   # Ctrl-C or SIGTERM
        partial = getattr(exc, "result", None)
        if partial is None:
            print(f"{PROG}: interrupted; nothing was written to {out}", file=sys.stderr)
        else:
            print(f"{PROG}: interrupted; the replay so far is in {partial.out} (closed, readable)",
                  file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    _print_replay(result)
    problem = result.summary.get("analysis_error")
    if problem:   # the output is kept whole; the input could not show anything
        print(f"{PROG}: error: {result.out}: {problem}", file=sys.stderr)
        return 2
    if verdict:
        print(demo_verdict(result.summary))
    return 0


def _add_replay(subparsers) -> None:
    p = subparsers.add_parser(
        "replay", help="replay a recorded drive through the speed_planner node; results to an MCAP bag",
        description="Start the speed_planner node on simulated time, play the bag's Path and Odometry to it "
                    "(open loop: the recorded vehicle; --closed-loop: a simulated vehicle that follows the "
                    "node's commands), and write DIR: a rosbag2 MCAP bag with the inputs and every node output, "
                    "summary.json (travel time, max MSI, max ISO MSI, recorded versus planned, message counts), "
                    "replay.png and node.log.")
    p.add_argument("--bag", required=True, type=Path, metavar="BAG",
                   help="input: rosbag2 directory (MCAP or SQLite3) or a plain .mcap file")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="output directory")
    p.add_argument("--replay-speed", "--rate", dest="replay_speed", type=_nonnegative, default=1.0, action=_Aliased,
                   deprecated=("--rate",),
                   help="simulated seconds per wall second, at most (default: 1; 0 or inf: as fast as possible); "
                        "--rate is the deprecated name")
    p.add_argument("--closed-loop", action="store_true", help="drive a simulated vehicle with the node's commands")
    _add_replay_arguments(p)
    p.set_defaults(handler=_cmd_replay)


def _cmd_replay(args: argparse.Namespace) -> int:
    from ms_speed_planner.errors import BagError

    _signals.will_write(args.out, force=args.force, error=BagError, inputs=[args.bag, args.config])
    return _run_replay(args, bag=args.bag, out=args.out, closed_loop=args.closed_loop, rate=args.replay_speed)


def _add_demo(subparsers) -> None:
    p = subparsers.add_parser(
        "demo", help="the planner against a recorded drive on a mountain road, in closed loop through the node",
        description="Replay the bundled bag (bags/furka_climb: 4.0 km of the Furka pass road, 5.5 minutes of a "
                    "human-like driver) in closed loop through the speed_planner node, as fast as possible, with "
                    "the ms cost at C_MS = 0.085 (override with --param), and print the verdict: the planner's "
                    "travel time and MSI against the recorded drive's. An existing DIR is refused unless --force "
                    "(make demo passes it).")
    p.add_argument("--out", type=Path, default=Path("results/demo"), metavar="DIR",
                   help="output directory (default: %(default)s)")
    p.add_argument("--bag", type=Path, default=None, metavar="BAG",
                   help="bag to replay (default: the bundled bags/furka_climb)")
    p.add_argument("--replay-speed", "--rate", dest="replay_speed", type=_nonnegative, default=0.0, action=_Aliased,
                   deprecated=("--rate",), help="speed cap (default: 0, as fast as possible; --rate: the "
                                                "deprecated name)")
    _add_replay_arguments(p)
    p.set_defaults(handler=_cmd_demo)


def demo_verdict(summary: dict) -> str:
    """The demo's verdict line: the planner against the recorded drive."""
    c = summary["comparison"]
    return (f"planner: {c['travel_time_planned_s']:.1f} s, max MSI {c['msi_max_planned_pct']:.2f} % "
            f"(ISO {c['msi_iso_max_planned_pct']:.2f} %) against recorded drive: {c['travel_time_recorded_s']:.1f} s, "
            f"{c['msi_max_recorded_pct']:.2f} % (ISO {c['msi_iso_max_recorded_pct']:.2f} %)")


def _cmd_demo(args: argparse.Namespace) -> int:
    import shutil

    from ms_speed_planner.errors import BagError
    from ms_speed_planner.io.road_files import load_road
    from ms_speed_planner.tools.make_bag import make_drive_bag

    _signals.will_write(args.out, force=args.force, error=BagError, inputs=[args.bag or DEMO_BAG, args.config])
    given = {text.split(":=", 1)[0] for text in args.param}
    args.param = [f"{k}:={v}" for k, v in DEMO_OVERRIDES.items() if k not in given] + list(args.param)
    tmp = None
    try:
        bag = args.bag
        if bag is None:
            bag = DEMO_BAG
            if not bag.exists():  # an installed package has no bags/: make the same bag
                tmp = Path(tempfile.mkdtemp(prefix="ms_speed_planner_demo_"))
                bag = tmp / DEMO_BAG.name
                print(f"{DEMO_BAG} not found: making it from {DEMO_ROUTE.name}", file=sys.stderr)
                make_drive_bag(load_road(DEMO_ROUTE).slice(*DEMO_SECTION_M), bag)
        print(f"demo: closed-loop replay of {bag} through the speed_planner node ({', '.join(args.param)}).\n"
              "On a trip of minutes the passengers' MSI stays at a few per cent, so the adaptive cost would plan "
              "almost like minimum time; the ms cost weights the disturbance h directly, which suits a short "
              "trip.", file=sys.stderr)
        code = _run_replay(args, bag=bag, out=args.out, closed_loop=True, rate=args.replay_speed,
                           verdict=True)
        return code
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


