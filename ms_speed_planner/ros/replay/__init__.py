"""
Bag replay: a recorded drive through the ``speed_planner`` node, the results into an MCAP bag.

:func:`replay` starts the node (its console script, as ``ros2 run`` would,
with the parameter file, the overrides, ``use_sim_time`` and a solver
bounded by iterations only), plays the bag's inputs to it in lock-step on
simulated time (:mod:`~ms_speed_planner.ros.replay.harness`), records
everything the node publishes (:mod:`~ms_speed_planner.ros.replay.link`),
and writes into the output directory a rosbag2 MCAP bag (``metadata.yaml``
with each topic's offered QoS), ``summary.json``, ``replay.png`` and
``node.log``.

Open loop
    The recorded odometry is the vehicle: the output shows the planner's
    advice next to the recorded speed, and the MSI the recorded drive gave.
Closed loop
    After the first recorded pose a simulated vehicle follows the node's
    commands; its odometry (20 Hz) is what the node sees.  The recorded
    odometry is kept under ``/recorded/<odom topic>``.  The result equals
    :func:`~ms_speed_planner.core.simulation.simulate_closed_loop` of the same
    road and configuration.

Nothing lost, nothing half-written: every tick's outputs are awaited one by
one, and the middleware's message-lost events are watched.  The output appears only when complete; on Ctrl-C or
when the node dies the bag so far is closed, marked incomplete (``complete:
false`` in summary.json and in the bag's custom data) and moved into place.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any, Callable, Mapping

from ms_speed_planner import interface as iface
from ms_speed_planner.config import PlannerConfig, default_config_path, load_config
from ms_speed_planner.core.planner import sickness_params
from ms_speed_planner.errors import BagError, MsSpeedPlannerError, ReplayError
from ms_speed_planner.io import analysis
from ms_speed_planner.io.atomic import StagedOutput, check_output
from ms_speed_planner.io.bag import BagWriter
from ms_speed_planner.io.messages import NS
from ms_speed_planner.ros.replay.harness import Harness
from ms_speed_planner.ros.replay.inputs import load_inputs
from ms_speed_planner.ros.replay.link import STOP_REQUESTED, Link
from ms_speed_planner.ros.replay.process import NodeProcess, node_command, split_cpus
from ms_speed_planner.ros.replay.recorded_qos import input_qos

__all__ = ["REPLAY_OVERRIDES", "ReplayResult", "replay"]

SUMMARY_FILE = "summary.json"
PLOT_FILE = "replay.png"
LOG_FILE = "node.log"
REPLAY_OVERRIDES = {"solve_timeout_s": 0.0, "odom_reliability": "reliable", "odom_queue_depth": 10}
"""What a replay always sets on the node: a solver bounded by iterations (the same result under any load),
and reliable odometry with room for the messages the harness sends ahead of the next tick without waiting."""


@dataclasses.dataclass(frozen=True)
class ReplayResult:
    """
    What :func:`replay` produced.

    Attributes
    ----------
    out : pathlib.Path
        The output directory (a rosbag2 MCAP bag plus summary.json, replay.png and node.log).
    summary : dict
        The content of summary.json.
    plot : pathlib.Path or None
        The PNG, if it could be drawn.
    interrupted : bool
        The replay was stopped by Ctrl-C; the output holds what was done until then.
    """

    out: Path
    summary: dict
    plot: Path | None
    interrupted: bool = False


class Interrupted(KeyboardInterrupt):
    """KeyboardInterrupt carrying the partial :class:`ReplayResult`."""

    def __init__(self, result: ReplayResult) -> None:
        super().__init__("replay interrupted")
        self.result = result


def replay(*, bag: str | os.PathLike, out: str | os.PathLike, closed_loop: bool = False, replay_speed: float = 1.0,
           overrides: Mapping[str, Any] | None = None, config_path: str | os.PathLike | None = None,
           path_topic: str = iface.DEFAULT_PATH_TOPIC, odom_topic: str = iface.DEFAULT_ODOM_TOPIC,
           speed_limit_topic: str | None = None, road_limits_topic: str | None = None,
           tracking_time_constant_s: float = 0.0, odom_rate_hz: float = 20.0, end_hold_s: float = 2.0,
           max_duration_s: float | None = None, startup_timeout_s: float = 120.0, answer_timeout_s: float = 60.0,
           node_executable: str | None = None, force: bool = False, pin_cpus: bool = True,
           progress: Callable[[float, float], None] | None = None) -> ReplayResult:
    """
    Replay a recorded drive through the speed_planner node and record the results.

    Parameters
    ----------
    bag : path-like
        Input: rosbag2 directory (MCAP or SQLite3) or a plain ``.mcap`` file
        with nav_msgs/Path on ``path_topic`` and nav_msgs/Odometry on ``odom_topic``.
    out : path-like
        Output directory; must not exist unless ``force``.
    closed_loop : bool
        Drive a simulated vehicle with the node's commands instead of playing the recorded odometry.
    replay_speed : float
        Cap on simulated seconds per wall second; 0 or inf: as fast as possible.
    overrides : mapping, optional
        Parameter values for the node, over ``config_path``.
    config_path : path-like, optional
        Parameter YAML of the node (default: the package's ``ms_speed_planner.yaml``).
    path_topic, odom_topic : str
        Input topics; the node's ``path`` and ``odom`` are remapped to them.
    speed_limit_topic, road_limits_topic : str, optional
        Topics of the bag with ms_speed_msgs_py SpeedLimit / RoadSpeedLimits to inject.
    tracking_time_constant_s : float
        Closed loop: 0 for ideal tracking, else the vehicle's lag [s].
    odom_rate_hz : float
        Closed loop: rate of the simulated odometry [Hz].
    end_hold_s : float
        Closed loop: simulated time kept after the vehicle has stopped [s].
    max_duration_s : float, optional
        Closed loop: give up after this much simulated time (default max(3 x, + 300 s) the recorded drive).
    startup_timeout_s, answer_timeout_s : float
        Wall-time limits for the node to come up and to answer one input [s].
    node_executable : str, optional
        Node executable (default: ``speed_planner_node`` next to this Python).
    force : bool
        Replace an existing output.
    pin_cpus : bool
        On Linux with two CPUs or more, run the node on a CPU of its own and the replay's loop on the
        others while it lasts (:func:`~ms_speed_planner.ros.replay.process.split_cpus`).
    progress : callable, optional
        Called as ``progress(simulated_s, expected_total_s)`` about once a second.

    Raises
    ------
    BagError
        Unreadable or truncated input, missing topic, wrong message type, existing output.
    ConfigError
        A bad override.
    ReplayError
        The node did not start, answer or survive (the partial output is kept, marked incomplete),
        or an output message was lost.
    KeyboardInterrupt
        After the partial output has been closed and moved into place (summary ``interrupted: true``).
    """
    bag_path, out_path = Path(bag), Path(out)
    for name, value, ok in (("replay speed", replay_speed, replay_speed >= 0.0),
                            ("tracking time constant", tracking_time_constant_s,
                             tracking_time_constant_s >= 0.0 and math.isfinite(tracking_time_constant_s)),
                            ("odometry rate", odom_rate_hz, odom_rate_hz > 0.0 and math.isfinite(odom_rate_hz)
                             and odom_rate_hz <= 1000.0)):
        if not ok:
            raise ReplayError(f"{name} {value!r} is out of range")
    user_overrides = dict(overrides or {})
    cfg_path = Path(config_path) if config_path is not None else default_config_path()
    node_overrides = {**user_overrides, **REPLAY_OVERRIDES}
    config = load_config(cfg_path, node_overrides)
    check_output(out_path, overwrite=force, error=BagError, inputs=[bag_path, cfg_path])
    inputs = load_inputs(bag_path, path_topic=path_topic, odom_topic=odom_topic,
                         speed_limit_topic=speed_limit_topic, road_limits_topic=road_limits_topic)
    first_s = inputs.messages[0].t_ns / NS
    need_s = config.diagnostics_period_s + 1.0 / config.rate_hz
    if first_s < need_s:   # the node's timers start at time 0: it could not report before the first input
        raise BagError(f"{bag_path}: its first message is at bag time {first_s:.3f} s; a replay needs it at "
                       f"least {need_s:g} s after time 0 (a bag recorded on simulated time from 0: record "
                       "with wall-clock receive times)")
    remaps = {iface.PATH_INPUT.name: path_topic, iface.ODOM_INPUT.name: odom_topic}
    if speed_limit_topic:
        remaps[iface.SPEED_LIMIT_INPUT.name] = speed_limit_topic
    if road_limits_topic:
        remaps[iface.ROAD_SPEED_LIMITS_INPUT.name] = road_limits_topic
    cmd = node_command(config_path=cfg_path, overrides={**node_overrides, "use_sim_time": True}, remaps=remaps,
                       executable=node_executable)

    staged = StagedOutput(out_path, overwrite=force, error=BagError)
    writer = node = link = harness = None
    interrupted = False
    failure: MsSpeedPlannerError | None = None
    STOP_REQUESTED.clear()
    previous_handler = None
    if threading.current_thread() is threading.main_thread():
        previous_handler = signal.signal(signal.SIGINT, _on_sigint)
    cpus = split_cpus() if pin_cpus else None
    previous_cpus = os.sched_getaffinity(0) if cpus is not None else None
    try:
        if cpus is not None:
            os.sched_setaffinity(0, cpus[0])    # this thread (the loop) and the DDS threads it starts
        bag_dir = staged.path
        writer = BagWriter(bag_dir, compress=True)
        for kind, topic in inputs.topics.items():
            writer.add_topic(topic, inputs.info.topics[topic].msgtype, qos=input_qos(kind))
        if closed_loop:
            writer.add_topic(iface.RECORDED_PREFIX + odom_topic, iface.ODOMETRY, qos=input_qos("odometry"))
        writer.set_custom_data("ms_speed_planner.replay.input", str(bag_path))
        writer.set_custom_data("ms_speed_planner.replay.mode", "closed_loop" if closed_loop else "open_loop")
        node = NodeProcess(cmd, bag_dir / LOG_FILE, cpus=cpus[1] if cpus is not None else None)
        link = Link(writer=writer, node=node, input_topics={k: t for k, t in inputs.topics.items()},
                    answer_timeout_s=answer_timeout_s)
        harness = Harness(link=link, writer=writer, inputs=inputs, config=config, closed_loop=closed_loop,
                          replay_speed=replay_speed, tracking_time_constant_s=tracking_time_constant_s,
                          odom_rate_hz=odom_rate_hz, end_hold_s=end_hold_s, max_duration_s=max_duration_s,
                          progress=progress)
        try:
            link.connect(startup_timeout_s)
            harness.preroll(startup_timeout_s)
            harness.run()
            link.settle()
        except KeyboardInterrupt:
            interrupted = True
        except ReplayError as exc:
            if node.alive():
                raise
            failure = exc      # the node died: keep what was recorded, marked incomplete
        if harness.wall_end == 0.0:
            harness.sim_end_ns, harness.wall_end = link.clock_ns, time.monotonic()
        node.stop()
        figures = harness.figures()
        figures["received"] = dict(link.counts)
        figures["lost_events"] = {k: v for k, v in link.lost.items() if v}
        complete = not interrupted and failure is None
        writer.set_custom_data("ms_speed_planner.replay.complete", "true" if complete else "false")
        link.close()
        writer.close()
        gaps = message_gaps(figures) if complete else []
        if gaps:
            raise ReplayError("messages were lost in the replay:\n  " + "\n  ".join(gaps))
        summary, plot = summarise(bag_dir, bag_path=bag_path, config=config, overrides=user_overrides,
                                  closed_loop=closed_loop, odom_topic=odom_topic,
                                  tracking_time_constant_s=tracking_time_constant_s, figures=figures,
                                  complete=complete, interrupted=interrupted,
                                  error=str(failure) if failure else None, input_info=inputs.info,
                                  final_dir=out_path)
        final = staged.commit()
    except BaseException:
        if link is not None:
            link.close()
        if node is not None:
            node.stop()
        if writer is not None:
            writer.abort()
        staged.discard()
        raise
    finally:
        if previous_handler is not None:
            signal.signal(signal.SIGINT, previous_handler)
        if previous_cpus is not None:
            os.sched_setaffinity(0, previous_cpus)
    result = ReplayResult(out=final, summary=summary, plot=final / PLOT_FILE if plot else None,
                          interrupted=interrupted)
    if failure is not None:
        raise ReplayError(f"{failure}\nthe output so far is in {final} (marked incomplete)")
    if interrupted:
        raise Interrupted(result)
    return result


def _on_sigint(signum, frame) -> None:
    """First Ctrl-C: ask the loop to stop (it closes the bag); a second one: stop at once."""
    if STOP_REQUESTED.is_set():
        raise KeyboardInterrupt
    STOP_REQUESTED.set()


def message_gaps(figures: Mapping[str, Any]) -> list[str]:
    """
    Return the reasons, if any, to think that an output message was lost.

    Every tick's outputs were awaited one by one; this checks what remains:
    the middleware's message-lost events, and one of each per-tick output
    per command and one profile, path and marker array per plan in all.
    """
    problems = []
    received = figures["received"]
    for topic, n in figures["lost_events"].items():
        problems.append(f"{topic}: the middleware reported {n} lost message(s)")
    commands = received.get(iface.COMMAND.resolved, 0)
    for topic in iface.PER_TICK_OUTPUTS:
        if received.get(topic.resolved, 0) != commands:
            problems.append(f"{topic.resolved} has {received.get(topic.resolved, 0)} messages for {commands} commands")
    plans = received.get(iface.PLANNED_PROFILE_OUTPUT.resolved, 0)
    for topic in iface.PER_PLAN_OUTPUTS:
        if received.get(topic.resolved, 0) != plans:
            problems.append(f"{topic.resolved} has {received.get(topic.resolved, 0)} messages for {plans} plans")
    return problems


def summarise(bag_dir: Path, *, bag_path: Path, config: PlannerConfig, overrides: Mapping[str, Any],
              closed_loop: bool, odom_topic: str, tracking_time_constant_s: float, figures: dict, complete: bool,
              interrupted: bool, error: str | None, input_info: Any, final_dir: Path) -> tuple[dict, bool]:
    """Evaluate the output bag, write summary.json and the plot; return (summary, plot written)."""
    summary: dict[str, Any] = {"input_bag": str(bag_path), "output_bag": str(bag_dir.name),
                               "mode": "closed_loop" if closed_loop else "open_loop", "complete": complete,
                               "interrupted": interrupted}
    if error:
        summary["error"] = error
    plot = False
    try:
        result = analysis.analyse_replay(bag_dir, closed_loop=closed_loop, odom_topic=odom_topic,
                                         sickness=sickness_params(config), iso_filter=config.iso_filter)
    except MsSpeedPlannerError as exc:
        # the replay is kept whole; what it could not show is said (staged names are the output's)
        text = str(exc).replace(str(bag_dir), str(final_dir))
        summary["analysis_error"] = (f"too little was replayed to evaluate: {text}" if not complete else
                                     f"the replay ran but cannot be evaluated: {text}")
        result = None
    if result is not None:
        summary.update(result.summary(tick_period_s=1.0 / config.rate_hz))
    for key in ("driven_maxima", "end_of_road"):
        if key in figures:
            summary[key] = figures[key]
    summary["topics"] = {"odom": odom_topic}
    if closed_loop:
        summary["topics"]["recorded_odom"] = iface.RECORDED_PREFIX + odom_topic
        summary["tracking"] = ({"model": "ideal"} if tracking_time_constant_s == 0.0 else
                               {"model": "first_order_lag", "time_constant_s": tracking_time_constant_s})
    summary["parameters"] = {"overrides": dict(overrides), "replay_overrides": dict(REPLAY_OVERRIDES),
                             "cost": config.cost, "c_ms": config.c_ms, "rate_hz": config.rate_hz}
    summary["input_message_counts"] = {name: t.count for name, t in sorted(input_info.topics.items())}
    summary["replay"] = figures
    _write_summary(bag_dir, summary)
    if result is not None:
        try:
            from ms_speed_planner.io.plotting import plot_replay_analysis

            title = (f"{bag_path.name}: {summary['mode'].replace('_', ' ')}, cost {config.cost}, "
                     f"C_MS {config.c_ms:g}")
            plot_replay_analysis(result, bag_dir / PLOT_FILE, title=title, a_max_mps2=config.a_max_mps2)
            plot = True
        except Exception as exc:  # noqa: BLE001 - a plot must not lose the replay
            summary["plot_error"] = repr(exc)
            _write_summary(bag_dir, summary)
    return summary, plot


def _write_summary(bag_dir: Path, summary: dict) -> None:
    (bag_dir / SUMMARY_FILE).write_text(json.dumps(analysis.json_ready(summary), indent=2) + "\n")
