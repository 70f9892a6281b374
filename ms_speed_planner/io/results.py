"""
Output files of a plan: ``profile.csv``, ``summary.json`` and ``profile.png``.

Written all or nothing (:func:`ms_speed_planner.io.atomic.atomic_directory`): into a
staging directory beside the target, then moved into place, so a failed or
interrupted run never leaves a half-written output directory.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from ms_speed_planner.config import PlannerConfig
from ms_speed_planner.core.simulation import PlanResult
from ms_speed_planner.io.atomic import atomic_directory
from ms_speed_planner.errors import ProfileError

PROFILE_COLUMNS = ("t_s", "s_m", "x_m", "y_m", "v_mps", "a_t_mps2", "a_n_mps2", "j_mps3", "curvature_1pm",
                   "h", "msi_pct", "msi_iso_pct")
"""Columns of ``profile.csv``, one row per tick (then the final stop)."""


def profile_table(result: PlanResult) -> np.ndarray:
    """Return the profile as an array with the :data:`PROFILE_COLUMNS` as columns."""
    ev = result.evaluation
    return np.column_stack([result.t_s, result.s_m, result.x_m, result.y_m, result.v_mps, result.a_t_mps2,
                            result.a_n_mps2, result.j_mps3, result.curvature_1pm, ev.h, ev.msi_pct,
                            ev.msi_iso_pct])


def plan_summary(result: PlanResult, *, config: PlannerConfig, route: str,
                 section_m: tuple[float, float] | None = None) -> dict:
    """Return the content of ``summary.json``: the plan's summary, the route (and section) and the settings."""
    where = {"section_m": [float(section_m[0]), float(section_m[1])]} if section_m is not None else {}
    return {**result.summary(), "route": route, **where, "cost": config.cost, "config": dataclasses.asdict(config)}


def write_plan(result: PlanResult, out_dir: str | os.PathLike, *, config: PlannerConfig, route: str,
               plot: bool = True, overwrite: bool = False, section_m: tuple[float, float] | None = None) -> Path:
    """
    Write ``profile.csv``, ``summary.json`` and (with ``plot``) ``profile.png`` into ``out_dir``.

    Parameters
    ----------
    overwrite : bool
        Replace an existing ``out_dir`` (once the new one is complete); else it is an error.
    section_m : (float, float), optional
        The part of the road planned (``--start-m/--end-m``), recorded in summary.json.

    Returns
    -------
    pathlib.Path
        The output directory.

    Raises
    ------
    OutputError
        ``out_dir`` exists (without ``overwrite``) or cannot be written: "disk full writing ..."
        on ENOSPC; nothing is left behind.
    """
    with atomic_directory(out_dir, overwrite=overwrite) as tmp:
        table = profile_table(result)
        with open(tmp / "profile.csv", "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh, lineterminator="\n")
            writer.writerow(PROFILE_COLUMNS)
            writer.writerows([f"{v:.9g}" for v in row] for row in table)
        summary = plan_summary(result, config=config, route=route, section_m=section_m)
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        if plot:
            from ms_speed_planner.io.plotting import plot_plan

            plot_plan(result, tmp / "profile.png", title=f"{route}: {config.cost}")
    return Path(out_dir)


def read_profile(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """
    Read a ``profile.csv`` back into ``{column: 1-D array}``.

    Raises
    ------
    ProfileError
        No such file, or not a CSV with a header and at least one row of numbers.
    """
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")   # an empty file warns before it fails
            data = np.genfromtxt(path, delimiter=",", names=True, ndmin=1)
    except OSError as exc:
        raise ProfileError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except (ValueError, IndexError) as exc:
        raise ProfileError(f"{path}: not a profile CSV ({exc})") from None
    if data.dtype.names is None or data.size == 0:
        raise ProfileError(f"{path}: not a profile CSV (a header and at least one row are needed)")
    return {name: np.atleast_1d(np.asarray(data[name], dtype=float)) for name in data.dtype.names}
