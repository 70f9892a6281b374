"""
Plots of plans, sweeps and replays (matplotlib, Agg backend: no screen needed).
"""

from __future__ import annotations

import os
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

COST_COLOURS = {"min_time": "black", "jerk": "tab:orange", "acceleration": "tab:green", "ms": "tab:blue",
                "adaptive": "tab:red"}


def plot_plan(result, path: str | os.PathLike, *, title: str = "") -> None:
    """
    Plot speed, accelerations and MSI along the road of a :class:`~ms_speed_planner.planner.PlanResult`.
    """
    s_km = result.s_m / 1000.0
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    axes[0].plot(s_km, result.v_mps * 3.6, lw=0.8)
    axes[0].set_ylabel("speed [km/h]")
    axes[1].plot(s_km, result.a_t_mps2, lw=0.6, label="a_t")
    axes[1].plot(s_km, result.a_n_mps2, lw=0.6, label="a_n")
    axes[1].set_ylabel("acceleration [m/s²]")
    axes[1].legend(loc="upper right")
    axes[2].plot(s_km, result.evaluation.msi_pct, label="MSI (UniPG)")
    axes[2].plot(s_km, result.evaluation.msi_iso_pct, ls="--", label="MSI ISO 2631-1")
    axes[2].set_ylabel("MSI [%]")
    axes[2].set_xlabel("distance [km]")
    axes[2].legend(loc="upper left")
    fig.suptitle(f"{title}   travel {result.travel_time_s / 60:.1f} min, max MSI "
                 f"{result.evaluation.msi_max_pct:.1f} %")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_pareto(rows: Sequence[dict], path: str | os.PathLike, *, key: str = "msi_max_pct",
                label: str = "max MSI (UniPG) [%]", title: str = "") -> None:
    """
    Plot max MSI against travel time, one series per cost (the paper's trade-off).

    ``rows`` are table rows with at least cost, weight, travel_time_s and ``key``.
    """
    fig, ax = plt.subplots(figsize=(8, 6))
    for cost, colour in COST_COLOURS.items():
        sel = sorted((r for r in rows if r["cost"] == cost), key=lambda r: r["travel_time_s"])
        if not sel:
            continue
        t = [r["travel_time_s"] / 60.0 for r in sel]
        m = [r[key] for r in sel]
        ax.plot(t, m, "o-" if len(sel) > 1 else "s", color=colour, label=cost)
        for r, x, y in zip(sel, t, m):
            if r["weight"] != "":
                ax.annotate(f"{float(r['weight']):g}", (x, y), textcoords="offset points", xytext=(4, 4),
                            fontsize=7, color=colour)
    ax.set_xlabel("travel time [min]")
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_msi_curves(curves: Sequence[tuple[str, np.ndarray, np.ndarray]], path: str | os.PathLike, *,
                    title: str = "", ylabel: str = "MSI [%]") -> None:
    """
    Plot MSI against time for a few runs; ``curves`` holds (label, t_s, msi_pct).
    """
    fig, ax = plt.subplots(figsize=(9, 5))
    for label, t, msi in curves:
        cost = label.split(" ")[0]
        ax.plot(np.asarray(t) / 60.0, msi, label=label, color=COST_COLOURS.get(cost))
    ax.set_xlabel("time [min]")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
