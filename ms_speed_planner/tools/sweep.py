"""
The paper's comparison: the five costs over a range of weights on one road.

The grid of a sweep (:data:`DEFAULT_WEIGHTS`, :func:`sweep_runs`) and the comparison of one road
(:func:`write_comparison`).  The runs themselves are Dask tasks
(:mod:`ms_speed_planner.tools.fleet`), each a whole-road
:func:`~ms_speed_planner.core.simulation.plan_route`; for one road the runs go to
``DIR/runs/<cost>-<weight>/`` and the comparison to ``DIR/table.csv``, ``DIR/table.md``,
``DIR/pareto.png`` (max MSI against travel time, the paper's trade-off), ``DIR/pareto_iso.png``
(the ISO 2631-1 cross-check, its Figure 4), ``DIR/msi_similar_time.png`` and
``DIR/msi_similar_msi.png`` (its Figures 2 and 3).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from ms_speed_planner.config import COST_NAMES, PlannerConfig
from ms_speed_planner.core.baselines import BASELINE_NAMES, LATERAL_CAPS_MPS2
from ms_speed_planner.core.cost import weight_parameter
from ms_speed_planner.errors import ConfigError

DEFAULT_WEIGHTS: Mapping[str, tuple[float, ...]] = {
    "min_time": (0.0,),
    "jerk": (5.0, 50.0, 500.0),
    "acceleration": (0.01, 0.03, 0.1),
    "ms": (0.05, 0.1, 0.3),
    "adaptive": (10.0, 30.0, 100.0, 300.0),
}
"""Weights swept per cost (the varied weight is :func:`~ms_speed_planner.core.cost.weight_parameter`)."""

DEFAULT_BASELINES: Mapping[str, tuple[float, ...]] = {"human": (0.0,), "lateral_cap": LATERAL_CAPS_MPS2}
"""The baselines every sweep adds (:mod:`ms_speed_planner.core.baselines`); the weight of lateral_cap is its cap."""

TABLE_COLUMNS = ("cost", "weight", "msi_max_pct", "msi_iso_max_pct", "travel_time_s", "msi_final_pct",
                 "solver_failures", "ticks", "solve_ms_median", "max_constraint_violation")
"""The comparison columns of one road; ``table.csv`` has these and more
(:data:`~ms_speed_planner.tools.fleet.FLEET_COLUMNS`: route, susceptibility, run, key, error...)."""


@dataclasses.dataclass(frozen=True)
class SweepRun:
    """
    One run of the sweep.

    Attributes
    ----------
    cost : str
        Cost name, or a baseline's (:data:`~ms_speed_planner.core.baselines.BASELINE_NAMES`).
    weight : float
        Value of the cost's varied weight (ignored for min_time and human; the cap of lateral_cap).
    """

    cost: str
    weight: float

    @property
    def name(self) -> str:
        """Directory name ``<cost>-<weight>``."""
        return f"{self.cost}-{self.weight:g}"

    @property
    def baseline(self) -> bool:
        """A baseline, not a plan (:mod:`ms_speed_planner.core.baselines`)."""
        return self.cost in BASELINE_NAMES

    def config(self, base: PlannerConfig) -> PlannerConfig:
        """Return ``base`` with this run's cost and weight (a baseline: ``base`` itself)."""
        if self.baseline:
            return base
        field = weight_parameter(self.cost)
        return base.replace(cost=self.cost, **({field: self.weight} if field else {}))


def sweep_runs(weights: Mapping[str, Sequence[float]] | None = None, *, baselines: bool = False) -> list[SweepRun]:
    """
    Return the runs of a sweep, ``weights`` mapping cost name to weight values.

    A baseline's name (``human``, ``lateral_cap``) may appear in ``weights`` too; with
    ``baselines`` the :data:`DEFAULT_BASELINES` not named there are added at the end.

    Raises
    ------
    ConfigError
        Unknown cost or a negative weight (a cap <= 0).
    """
    runs = []
    grid = dict(weights or DEFAULT_WEIGHTS)
    if baselines:
        for name, caps in DEFAULT_BASELINES.items():
            grid.setdefault(name, caps)
    for cost, values in grid.items():
        if cost not in COST_NAMES and cost not in BASELINE_NAMES:
            raise ConfigError(f"unknown cost {cost!r} in the sweep; choose from {', '.join(COST_NAMES)} "
                              f"(or a baseline: {', '.join(BASELINE_NAMES)})")
        if cost in ("min_time", "human") and any(w != 0.0 for w in values):
            raise ConfigError(f"{cost} has no weight: name it without values (--weights {cost})")
        for w in dict.fromkeys(values):   # each value once, in the order given
            if not np.isfinite(w) or w < 0 or (cost == "lateral_cap" and w <= 0):
                raise ConfigError(f"sweep weight {w!r} of {cost} must be finite and "
                                  f"{'> 0 (the cap [m/s^2])' if cost == 'lateral_cap' else '>= 0'}")
            runs.append(SweepRun(cost, float(w)))
    return runs


def run_sweep(route_path: str | os.PathLike, out_dir: str | os.PathLike, *, base: PlannerConfig,
              runs: Sequence[SweepRun], jobs: int = 2,
              progress: Callable[[int, int, dict], None] | None = None) -> list[dict]:
    """
    Run ``runs`` on the road in ``route_path`` on ``jobs`` local worker processes and write the comparison.

    The one-road form of :func:`ms_speed_planner.tools.fleet.run_fleet` (embedded Dask cluster,
    flat run layout).

    Returns
    -------
    list of dict
        One table row per run (:data:`~ms_speed_planner.tools.fleet.FLEET_COLUMNS`), in the order of ``runs``.
    """
    from ms_speed_planner.tools.fleet import find_roads, plan_fleet, run_fleet, write_fleet_outputs

    fleet = plan_fleet(find_roads([route_path]), runs, base=base, flat=True)
    done = [0]

    def on_row(row):
        done[0] += 1
        if progress is not None:
            progress(done[0], len(fleet), row)

    result = run_fleet(fleet, out_dir, workers=jobs, on_row=on_row)
    write_fleet_outputs(result.rows, out_dir, flat=True)
    return result.rows


def _mmss(seconds: float) -> str:
    return f"{int(seconds // 60)}:{int(round(seconds % 60)):02d}"


def comparison_markdown(rows: Sequence[dict], *, route: str, level: int = 1) -> list[str]:
    """The lines of the Markdown comparison table of one road (a failed run shows its error)."""
    several = len({r["susceptibility"] for r in rows}) > 1
    lines = [f"{'#' * level} Cost comparison on {route}", "",
             "| cost | weight |" + (" P |" if several else "")
             + " MSI max % | ISO MSI max % | travel time (min:s) | solver failures |",
             "|---|---|" + ("---|" if several else "") + "---|---|---|---|"]
    for r in rows:
        w = "" if r["weight"] == "" else f"{float(r['weight']):g}"
        p = f" {float(r['susceptibility']):g} |" if several else ""
        if r.get("error"):
            lines.append(f"| {r['cost']} | {w} |{p} failed: {r['error'].replace('|', '/')} | | | |")
        else:
            lines.append(f"| {r['cost']} | {w} |{p} {r['msi_max_pct']:.1f} | {r['msi_iso_max_pct']:.1f} | "
                         f"{_mmss(r['travel_time_s'])} | {r['solver_failures']} |")
    return lines


def write_comparison(rows: Sequence[dict], out_dir: str | os.PathLike, *, route: str,
                     profiles: bool = True) -> list[Path]:
    """
    Write table.csv, table.md and the comparison plots of one road from the table rows.

    Every file appears all or nothing.  Failed runs are in the tables, not in the plots; the MSI
    curves (from each run's profile.csv) need ``profiles`` and a single susceptibility.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    from ms_speed_planner.io.plotting import plot_msi_curves, plot_pareto, plot_pareto_by_susceptibility
    from ms_speed_planner.io.results import read_profile
    from ms_speed_planner.tools.fleet import _atomic_file, ok_rows, write_table

    out = Path(out_dir)
    written = [write_table(rows, out / "table.csv")]
    lines = comparison_markdown(rows, route=route)
    _atomic_file(out / "table.md", lambda p: p.write_text("\n".join(lines) + "\n", encoding="utf-8"))
    written.append(out / "table.md")
    good = ok_rows(rows)
    if not good:
        return written
    one_p = len({r["susceptibility"] for r in good}) == 1
    pareto = plot_pareto if one_p else plot_pareto_by_susceptibility
    _atomic_file(out / "pareto.png", lambda p: pareto(good, p, title=f"{route}: max MSI against travel time"))
    _atomic_file(out / "pareto_iso.png", lambda p: pareto(good, p, key="msi_iso_max_pct",
                                                          label="max MSI ISO 2631-1 [%]",
                                                          title=f"{route}: ISO 2631-1 cross-check"))
    written += [out / "pareto.png", out / "pareto_iso.png"]

    def curves(select):
        out_curves = []
        for r in select:
            prof = read_profile(out / r["run"] / "profile.csv")
            w = "" if r["weight"] == "" else f" {float(r['weight']):g}"
            out_curves.append((f"{r['cost']}{w} ({_mmss(r['travel_time_s'])})", prof["t_s"], prof["msi_pct"]))
        return out_curves

    others = [r for r in good if r["cost"] != "min_time" and r["cost"] not in BASELINE_NAMES]
    if not others or not profiles or not one_p:
        return written
    reference = [r for r in good if r["cost"] == "min_time"]
    for key, target_name, fname, title in (
            ("travel_time_s", "similar travel time", "msi_similar_time.png", "runs of similar travel time"),
            ("msi_max_pct", "similar max MSI", "msi_similar_msi.png", "runs of similar max MSI")):
        target = float(np.median([r[key] for r in others]))
        chosen = list(reference)
        for cost in COST_NAMES[1:]:
            cands = [r for r in others if r["cost"] == cost]
            if cands:
                chosen.append(min(cands, key=lambda r: abs(r[key] - target)))
        data = curves(chosen)
        _atomic_file(out / fname, lambda p: plot_msi_curves(
            data, p, title=f"{route}: {title} ({target_name} ~ "
                           f"{target / 60 if key == 'travel_time_s' else target:.1f}"
                           f"{' min' if key == 'travel_time_s' else ' %'})"))
        written.append(out / fname)
    return written
