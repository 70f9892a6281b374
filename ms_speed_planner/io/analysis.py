"""
What a drive or a replay shows: the driven motion's MSI and the node's outputs, from a bag.

Pure module (numpy and the bag readers).
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ms_speed_planner.core.evaluation import evaluate_profile
from ms_speed_planner.errors import BagError, InputError
from ms_speed_planner.interface import (DEFAULT_ODOM_TOPIC, MSI, PLANNED_PROFILE, PLANNED_PROFILE_OUTPUT,
                                        PLANNER_STATUS, RECORDED_PREFIX, STATUS, TARGET_SPEED)
from ms_speed_planner.io.bag import bag_info, BagReader, read_float64, read_messages, read_odometry
from ms_speed_planner.io.messages import NS, OdometrySeries, deserialize

STOP_SPEED_MPS = 0.05
"""A vehicle slower than this is standing still (departure and arrival of a drive) [m/s]."""


@dataclasses.dataclass(frozen=True, eq=False)
class DrivenMotion:
    """
    The motion of an odometry series with its motion-sickness evaluation.

    Attributes
    ----------
    t_s : numpy.ndarray
        Time from the first sample [s].
    s_m : numpy.ndarray
        Distance driven (cumulative chord of the positions) [m].
    v_mps, a_t_mps2, a_n_mps2 : numpy.ndarray
        Speed, tangential acceleration (dv/dt) and lateral acceleration (v * yaw rate).
    evaluation : ProfileEvaluation
        UniPG and ISO MSI of (t, a_t, a_n) from departure to arrival, by
        :func:`~ms_speed_planner.core.evaluation.evaluate_profile` (its ``t_s`` are
        those of the trip; MS states at 0 at departure).  The standstills
        before and after are left out: they add no motion, and the MSI
        integrator, a second-order system, would keep rising for a while
        after the stop (plan_route's profile also ends at the stop).
    departure_s, arrival_s : float
        Last sample at rest before the first motion, and first sample at rest
        after the last (the last sample if the series ends moving) [s].
    arrived : bool
        The motion ends at rest.
    """

    t_s: np.ndarray
    s_m: np.ndarray
    v_mps: np.ndarray
    a_t_mps2: np.ndarray
    a_n_mps2: np.ndarray
    evaluation: Any
    departure_s: float
    arrival_s: float
    arrived: bool

    @property
    def travel_time_s(self) -> float:
        """Time from departure to arrival [s]."""
        return self.arrival_s - self.departure_s

    def figures(self) -> dict:
        """Return the summary figures (SI units in the keys)."""
        ev = self.evaluation
        return {"travel_time_s": self.travel_time_s, "distance_m": float(self.s_m[-1]),
                "msi_max_pct": ev.msi_max_pct, "msi_iso_max_pct": ev.msi_iso_max_pct,
                "msi_final_pct": ev.msi_final_pct, "v_max_mps": float(self.v_mps.max()),
                "a_t_max_mps2": float(np.abs(self.a_t_mps2).max()),
                "a_n_max_mps2": float(np.abs(self.a_n_mps2).max()),
                "departure_s": self.departure_s, "arrival_s": self.arrival_s, "arrived": self.arrived}


def driven_motion(odometry: OdometrySeries, *, sickness=None, iso_filter: str = "exact",
                  source: str = "odometry") -> DrivenMotion:
    """
    Evaluate the motion sickness of a drive given as odometry.

    a_t is the time derivative of the forward speed (second-order central
    differences), a_n = v * yaw rate; both go through
    :func:`~ms_speed_planner.core.evaluation.evaluate_profile` from the first sample.

    Raises
    ------
    InputError
        Fewer than two samples, or time not increasing.
    """
    if len(odometry) < 2:
        raise InputError(f"{source}: a drive needs at least 2 odometry messages, got {len(odometry)}")
    t = odometry.t_s
    finite = (np.isfinite(odometry.v_mps) & np.isfinite(odometry.x_m) & np.isfinite(odometry.y_m)
              & np.isfinite(odometry.yaw_rate_radps))
    # drop non-finite samples (a planner rejects them too) and repeated timestamps
    keep = finite & np.concatenate([[True], np.diff(t) > 0.0])
    if keep.sum() < 2:
        raise InputError(f"{source}: fewer than 2 usable odometry messages ({int((~finite).sum())} with NaN/Inf)")
    t = t[keep]
    v = odometry.v_mps[keep]
    a_t = np.gradient(v, t) if t.size > 2 else np.diff(v, prepend=v[0]) / max(t[-1] - t[0], 1e-9)
    a_n = v * odometry.yaw_rate_radps[keep]
    x, y = odometry.x_m[keep], odometry.y_m[keep]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    moving = np.flatnonzero(np.abs(v) > STOP_SPEED_MPS)
    if moving.size:
        k0, k1 = max(int(moving[0]) - 1, 0), min(int(moving[-1]) + 1, t.size - 1)
        arrived = int(moving[-1]) + 1 < t.size
    else:
        k0, k1, arrived = 0, t.size - 1, True
    if k1 - k0 < 1:
        k0, k1 = 0, t.size - 1
    # the trip only: standstills before and after add nothing (and the MSI integrator would keep rising)
    w = slice(k0, k1 + 1)
    ev = evaluate_profile(t[w], a_t[w], a_n[w], sickness=sickness, iso_filter=iso_filter, source=source)
    return DrivenMotion(t_s=t, s_m=s, v_mps=v, a_t_mps2=a_t, a_n_mps2=a_n, evaluation=ev,
                        departure_s=float(t[k0]), arrival_s=float(t[k1]), arrived=arrived)


def read_statuses(path: str | os.PathLike, *, topic: str = STATUS.resolved) -> list[dict]:
    """
    Return the node's PlannerStatus messages of a bag as dicts (field: value), in bag order.

    An absent topic gives an empty list.
    """
    with BagReader(path) as bag:
        have = bag.info().topics.get(topic)
        if have is None:
            return []
        if have.msgtype != PLANNER_STATUS:
            raise BagError(f"{path}: topic {topic} has type {have.msgtype}, expected {PLANNER_STATUS}")
        out = []
        for _, _, t, data in bag.messages([topic]):
            try:
                msg = deserialize(data, PLANNER_STATUS, source=f"{path}: {topic}")
            except BagError as exc:
                raise BagError(f"{exc}; a replay recorded by another version of ms_speed_planner, whose "
                               "PlannerStatus had other fields, cannot be read: replay its input bag again") from None
            out.append({"t_ns": int(t), "input": msg.input, "accepted": bool(msg.accepted),
                        "ticked": bool(msg.ticked), "mode": msg.mode, "level": int(msg.level),
                        "message": msg.message, "solver_status": msg.solver_status,
                        "solver_success": bool(msg.solver_success), "fallback": msg.fallback,
                        "solve_time_ms": float(msg.solve_time_ms), "msi_pct": float(msg.msi_pct)})
        return out


def _finite_or_none(x: Any) -> Any:
    """Return ``x`` with non-finite floats (also nested in dicts and lists) replaced by None (valid JSON)."""
    if isinstance(x, dict):
        return {k: _finite_or_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite_or_none(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def json_ready(summary: Mapping[str, Any]) -> dict:
    """Return a summary with NaN/Inf as null and numpy scalars as Python numbers (strict JSON)."""
    return _finite_or_none(dict(summary))


@dataclasses.dataclass(frozen=True, eq=False)
class ReplayAnalysis:
    """
    What a replay's output bag shows: the driven motion, the recorded one and the node's outputs.

    Attributes
    ----------
    closed_loop : bool
    driven : DrivenMotion
        The motion the node saw on the odometry topic (recorded in open loop, simulated in closed loop).
    recorded : DrivenMotion
        The recorded drive of the input bag.
    t0_ns : int
        Bag time of the first driven odometry; every ``*_t_s`` array counts from it.
    target_t_s, target_v_mps : numpy.ndarray
        The node's commanded speeds and when they were published.
    node_msi_t_s, node_msi_pct : numpy.ndarray
        The node's own MSI estimate.
    statuses : list of dict
        :func:`read_statuses`: what the node did with each input.
    message_counts : dict
        Messages per topic in the output bag.
    recorded_t_offset_s : float
        Time of the recorded drive's first odometry on the same time axis [s].
    preview_s : float
        How far ahead the planner's advice is read from each planned profile [s].
    preview_t_s, preview_s_m, preview_v_mps : numpy.ndarray
        For each planned profile: the time ``preview_s`` after its tick, and
        where (arc length along the path) and how fast the plan meant to be then.
    """

    closed_loop: bool
    driven: DrivenMotion
    recorded: DrivenMotion
    recorded_t_offset_s: float
    t0_ns: int
    target_t_s: np.ndarray
    target_v_mps: np.ndarray
    node_msi_t_s: np.ndarray
    node_msi_pct: np.ndarray
    statuses: list
    message_counts: dict
    preview_s: float = 5.0
    preview_t_s: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    preview_s_m: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    preview_v_mps: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))

    def summary(self, *, tick_period_s: float) -> dict:
        """
        Return the summary.json figures (SI units in the keys).

        Top level: travel_time_s, msi_max_pct, msi_iso_max_pct (the driven
        motion, through evaluate_profile), then ``driven``, ``recorded``,
        ``comparison`` (recorded versus planned), ``node`` and
        ``message_counts``.
        """
        d = self.driven.figures()
        r = self.recorded.figures()
        out: dict[str, Any] = {
            "mode": "closed_loop" if self.closed_loop else "open_loop",
            "travel_time_s": d["travel_time_s"], "distance_m": d["distance_m"],
            "msi_max_pct": d["msi_max_pct"], "msi_iso_max_pct": d["msi_iso_max_pct"],
            "msi_final_pct": d["msi_final_pct"], "arrived": d["arrived"],
            "driven": dict(d, source="simulated vehicle tracking the node's commands" if self.closed_loop
                           else "recorded odometry"),
            "recorded": r,
        }
        comp: dict[str, Any] = {}
        if self.closed_loop:
            comp.update({
                "travel_time_recorded_s": r["travel_time_s"], "travel_time_planned_s": d["travel_time_s"],
                "travel_time_ratio": d["travel_time_s"] / r["travel_time_s"] if r["travel_time_s"] > 0 else math.nan,
                "msi_max_recorded_pct": r["msi_max_pct"], "msi_max_planned_pct": d["msi_max_pct"],
                "msi_iso_max_recorded_pct": r["msi_iso_max_pct"], "msi_iso_max_planned_pct": d["msi_iso_max_pct"],
                "msi_max_delta_pct": d["msi_max_pct"] - r["msi_max_pct"],
                "msi_iso_max_delta_pct": d["msi_iso_max_pct"] - r["msi_iso_max_pct"],
            })
        if self.target_t_s.size:
            # a command at t is the speed planned for t + one tick: compare with the speed driven then
            v_then = np.interp(self.target_t_s + tick_period_s, self.driven.t_s, self.driven.v_mps)
            diff = self.target_v_mps - v_then
            comp.update({"target_minus_driven_mean_mps": float(diff.mean()),
                         "target_minus_driven_rms_mps": float(np.sqrt(np.mean(diff ** 2))),
                         "target_minus_driven_max_abs_mps": float(np.abs(diff).max())})
        if self.preview_t_s.size:
            # what the plan meant to do preview_s ahead against what was driven then, at the same place
            ok = self.preview_t_s <= self.driven.t_s[-1]
            v_there = np.interp(self.preview_s_m[ok], self.driven.s_m, self.driven.v_mps)
            diff = self.preview_v_mps[ok] - v_there
            if diff.size:
                comp.update({"preview_s": self.preview_s,
                             "planned_ahead_minus_driven_mean_mps": float(diff.mean()),
                             "planned_ahead_minus_driven_rms_mps": float(np.sqrt(np.mean(diff ** 2))),
                             "planned_ahead_faster_fraction": float(np.mean(diff > 0.0))})
        out["comparison"] = comp
        odometry = [v for v in self.statuses if v["input"] == "odometry"]
        modes: dict[str, int] = {}
        for v in odometry:
            if v["ticked"]:
                modes[v["mode"]] = modes.get(v["mode"], 0) + 1
        plans = [v for v in odometry if v["ticked"] and v["solver_status"]]
        solves = np.array([v["solve_time_ms"] for v in plans if math.isfinite(v["solve_time_ms"])])
        out["node"] = {
            "odometry_taken": sum(1 for v in odometry if v["accepted"]),
            "odometry_rejected": sum(1 for v in odometry if not v["accepted"]),
            "ticks": sum(1 for v in odometry if v["ticked"]), "ticks_by_mode": modes,
            "commands": int(self.target_t_s.size),
            "solver_failures": sum(1 for v in plans if not v["solver_success"]),
            "fallbacks": {f: sum(1 for v in plans if v["fallback"] == f) for f in ("shifted", "deceleration")},
            "solve_ms": ({"median": float(np.median(solves)), "p95": float(np.percentile(solves, 95)),
                          "p99": float(np.percentile(solves, 99)), "max": float(np.max(solves))}
                         if solves.size else None),
            "msi_max_pct": float(self.node_msi_pct.max()) if self.node_msi_pct.size else math.nan,
            # the node's own estimate of the driven motion at arrival (compare with msi_final_pct)
            "msi_at_arrival_pct": (float(np.interp(self.driven.arrival_s, self.node_msi_t_s, self.node_msi_pct))
                                   if self.node_msi_pct.size else math.nan),
            "errors": sorted({v["message"] for v in self.statuses if v["level"] >= 2 and v["message"]})[:20],
        }
        out["message_counts"] = dict(self.message_counts)
        return out


def analyse_replay(out_bag: str | os.PathLike, *, closed_loop: bool, odom_topic: str = DEFAULT_ODOM_TOPIC,
                   recorded_bag: str | os.PathLike | None = None, recorded_topic: str | None = None,
                   sickness=None, iso_filter: str = "exact") -> ReplayAnalysis:
    """
    Read a replay's output bag and evaluate what it shows.

    Parameters
    ----------
    out_bag : path-like
        The output bag of a replay.
    closed_loop : bool
        Whether the odometry in it is the simulated vehicle.
    odom_topic : str
        The odometry topic the node saw.
    recorded_bag, recorded_topic
        Where the recorded drive is (default: ``out_bag`` and, in closed
        loop, ``RECORDED_PREFIX + odom_topic``, else ``odom_topic``).
    sickness, iso_filter
        UniPG parameters and ISO filter of :func:`driven_motion`.

    Returns
    -------
    ReplayAnalysis
        :meth:`ReplayAnalysis.summary` gives the figures of summary.json.

    Raises
    ------
    BagError
        The bag is unreadable or lacks the odometry.
    InputError
        Too little odometry to evaluate.
    """
    source = Path(out_bag)
    driven_odom = read_odometry(source, topic=odom_topic)
    rec_bag = Path(recorded_bag) if recorded_bag is not None else source
    rec_topic = recorded_topic or (RECORDED_PREFIX + odom_topic if closed_loop else odom_topic)
    recorded_odom = driven_odom if (rec_bag == source and rec_topic == odom_topic) else read_odometry(
        rec_bag, topic=rec_topic)
    driven = driven_motion(driven_odom, sickness=sickness, iso_filter=iso_filter,
                           source=f"{source}: {odom_topic}")
    recorded = driven if recorded_odom is driven_odom else driven_motion(
        recorded_odom, sickness=sickness, iso_filter=iso_filter, source=f"{rec_bag}: {rec_topic}")
    t0 = int(driven_odom.t_ns[0])
    info = bag_info(source)
    counts = {name: t.count for name, t in sorted(info.topics.items())}

    def series(topic):
        if topic not in info.topics:
            return np.zeros(0), np.zeros(0)
        t, v = read_float64(source, topic=topic)
        return (t - t0).astype(float) / NS, v

    tt, tv = series(TARGET_SPEED.resolved)
    preview = 5.0
    rows = []
    if PLANNED_PROFILE_OUTPUT.resolved in info.topics:
        for t, msg in read_messages(source, topic=PLANNED_PROFILE_OUTPUT.resolved, msgtype=PLANNED_PROFILE):
            pt = np.asarray(msg.t_s, dtype=float)
            if pt.size >= 2 and pt[-1] >= preview:
                rows.append(((t - t0) / NS + preview, float(np.interp(preview, pt, msg.s_m)),
                             float(np.interp(preview, pt, msg.v_mps))))
    prev = np.array(rows, dtype=float).reshape(-1, 3)
    mt, mv = series(MSI.resolved)
    return ReplayAnalysis(closed_loop=closed_loop, driven=driven, recorded=recorded,
                          recorded_t_offset_s=float(int(recorded_odom.t_ns[0]) - t0) / NS, t0_ns=t0,
                          target_t_s=tt, target_v_mps=tv, node_msi_t_s=mt, node_msi_pct=mv,
                          statuses=read_statuses(source), message_counts=counts, preview_s=preview,
                          preview_t_s=prev[:, 0], preview_s_m=prev[:, 1], preview_v_mps=prev[:, 2])

