"""
Closed-loop replay speed: simulated seconds per wall second, through the real node, at its default 10 Hz.

Two bags: the demo's (``bags/furka_climb`` unless ``--demo-bag``) and a
5-km motorway drive made here from the bundled A16 (``make-bag`` of
1000-6000 m).  For each, the replay (``--replay-speed 0``, as fast as
possible) and, in the same run, the same loop in one process
(:func:`ms_speed_planner.core.simulation.simulate_closed_loop`): their ratio
is what the DDS round trips and the node's publishing cost.  Results go to
``bench/results_replay.json``.

Usage::

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=77 .venv/bin/python bench/bench_replay.py
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "test"))

from ms_speed_planner.config import load_config  # noqa: E402
from ms_speed_planner.core.simulation import simulate_closed_loop  # noqa: E402
from ms_speed_planner.io.bag import read_odometry, read_paths  # noqa: E402
from ms_speed_planner.io.road_files import load_road  # noqa: E402
from ms_speed_planner.ros.path_road import road_from_points  # noqa: E402
from ms_speed_planner.ros.replay import REPLAY_OVERRIDES, replay  # noqa: E402
from ms_speed_planner.tools.make_bag import make_drive_bag  # noqa: E402


def offline(bag: Path, overrides: dict | None = None) -> tuple[float, float]:
    """Wall time and simulated duration of the in-process closed loop of ``bag`` (parameter ``overrides``)."""
    cfg = load_config(None, {**(overrides or {}), **REPLAY_OVERRIDES})
    path = read_paths(bag)[0]
    road = road_from_points(np.column_stack([path.x_m, path.y_m]), cfg, source=str(bag))
    odom = read_odometry(bag)
    first = int(np.flatnonzero(odom.t_ns >= path.t_ns)[0])
    s0, _ = road.project(float(odom.x_m[first]), float(odom.y_m[first]))
    t0 = time.perf_counter()
    res = simulate_closed_loop(road, cfg, start_s_m=s0, start_v_mps=abs(float(odom.v_mps[first])),
                               start_stamp_ns=int(odom.t_ns[first]), frame_id=path.frame_id)
    wall = time.perf_counter() - t0
    sim = (res.steps[-1].odometry.stamp_ns - res.steps[0].odometry.stamp_ns) / 1e9
    return wall, sim


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--demo-bag", type=Path, default=ROOT / "bags" / "furka_climb")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results_replay.json")
    args = parser.parse_args(argv)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        motorway = tmp / "a16_5km"
        road = load_road(ROOT / "ms_speed_planner" / "data" / "routes" / "a16_e_baiano_avellino.csv").slice(
            1000.0, 6000.0)
        make_drive_bag(road, motorway)
        for name, bag in (("demo", args.demo_bag), ("motorway_5km", motorway)):
            t0 = time.perf_counter()
            result = replay(bag=bag, out=tmp / f"out_{name}", closed_loop=True, replay_speed=0.0)
            total = time.perf_counter() - t0
            r = result.summary["replay"]
            wall_off, sim_off = offline(bag)
            n = result.summary["node"]
            results[name] = {
                "sim_duration_s": r["sim_duration_s"], "replay_loop_wall_s": r["wall_time_s"],
                "replay_total_wall_s": total,
                "speed_sim_s_per_wall_s": r["speed_sim_s_per_wall_s"],
                "offline_wall_s": wall_off, "offline_speed": sim_off / wall_off,
                "replay_over_offline_wall": r["wall_time_s"] / wall_off,
                "ticks": n["ticks"], "solve_ms": n["solve_ms"], "solver_failures": n["solver_failures"],
                "driven_maxima": result.summary["driven_maxima"],
            }
            print(f"{name}: {r['sim_duration_s']:.1f} s simulated in {r['wall_time_s']:.1f} s "
                  f"({r['speed_sim_s_per_wall_s']:.1f} x real time; {total:.1f} s with start-up and summary); "
                  f"in-process loop {wall_off:.1f} s ({sim_off / wall_off:.1f} x); median solve "
                  f"{n['solve_ms']['median']:.1f} ms")
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
