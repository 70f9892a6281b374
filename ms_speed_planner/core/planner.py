"""
One horizon of the receding-horizon planner (docs/science.md §6).

:class:`HorizonPlanner` turns a road position and a vehicle state into one
NMPC solve: the road window at the nodes of the horizon (ds_k = step_time_s *
v0, less where the braking envelope or the previous plan is slower), the
speed bounds, the end-of-road stop and a braking envelope for the horizon's
last node.  The planning session (:mod:`ms_speed_planner.core.session`)
drives it, online and offline.
"""

from __future__ import annotations

import bisect
import functools

from typing import TYPE_CHECKING

import numpy as np

from ms_speed_planner.config import PlannerConfig
from ms_speed_planner.core import sickness as ms
from ms_speed_planner.core.cost import weights_from_config
from ms_speed_planner.core.ocp import IX_V, Limits, OcpSolution, SpeedOptimizer
from ms_speed_planner.core.vehicle import (braking_envelope, curve_speed_limit, final_stop_distance_m,
                                           stop_approach_speed)
from ms_speed_planner.errors import SolverError

if TYPE_CHECKING:
    from ms_speed_planner.core.road import Road

ENVELOPE_STEP_M = 5.0
"""Grid of the braking envelope [m]."""
KEEP_NODES_SHARE = float("inf")
"""A tick that starts within the previous plan's first step keeps its nodes ahead while at least this share of
the paper's first step (v0 * step_time_s) is left to the next one [1]; ``inf`` (the default): every tick builds a
new grid.  0.1 makes a replay's loop faster but the live node's latency tail longer: docs/science.md §2 and
docs/performance.md ("The grid between nodes")."""
STOP_DECEL_SHARE = 0.5
"""Share of a_max used by the braking envelope and the end-of-road stop [1]."""


def sickness_params(config: PlannerConfig) -> ms.SicknessParams:
    """Return the UniPG parameters of a configuration (defaults for the rest)."""
    return _sickness_params(config.ms_time_constant_s, config.ms_gain, config.susceptibility)


@functools.lru_cache(maxsize=64)
def _sickness_params(mu_s: float, gain: float, susceptibility: float) -> ms.SicknessParams:
    # built (and validated) once per value: the session asks for it at every odometry message
    return ms.SicknessParams(mu_s=mu_s, gain=gain, susceptibility=susceptibility)


_STEP_SHARES = np.linspace(0.0, 1.0, 17)  # where curvature_window samples each step
BETWEEN_NODES_MARGIN = 0.002
"""Share of a_max the NMPC keeps in reserve [1]: its bound holds at the nodes, with the largest |rho| around
each, but between two nodes a_t and v^2 rho combine a little differently; measured on the bundled roads in
closed loop the driven sqrt(a_t^2 + a_n^2) exceeded a bound at the nodes by up to 0.03 %."""


def limits_from_config(config: PlannerConfig) -> Limits:
    """Return the solve limits of a configuration (the acceleration bound with :data:`BETWEEN_NODES_MARGIN`)."""
    return Limits(a_max_mps2=config.a_max_mps2 * (1.0 - BETWEEN_NODES_MARGIN), j_max_mps3=config.j_max_mps3,
                  v_min_mps=config.v_min_mps)


def _interp_scalar(x: float, xp: list, fp: list) -> float:
    """np.interp(x, xp, fp) for one x on an increasing grid, in plain floats (the same formula)."""
    if x <= xp[0]:
        return fp[0]
    if x >= xp[-1]:
        return fp[-1]
    j = bisect.bisect_right(xp, x) - 1
    return (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]) * (x - xp[j]) + fp[j]


class HorizonPlanner:
    """
    One road, one optimiser: builds each horizon's window and solves it.

    Parameters
    ----------
    road : Road
        The road ahead; replace with :meth:`set_road`.
    config : PlannerConfig
        Structural values (horizon, solver) are read here once; tunable
        values are read again at every :meth:`solve` from the config passed.
    """

    def __init__(self, road: Road, config: PlannerConfig) -> None:
        self.optimizer = SpeedOptimizer(horizon_steps=config.horizon_steps, solver=config.solver,
                                        sickness=sickness_params(config))
        self.step_time_s = config.step_time_s
        self._envelope_key = None
        self.set_road(road, config)

    def set_road(self, road: Road, config: PlannerConfig) -> None:
        """Use a new road from now on (the warm start is dropped, MS state is the caller's)."""
        self.road = road
        self.optimizer.reset()
        self._previous = None  # (s_m, v_mps) of the last plan: the grid of the next one
        self._envelope_key = None
        self._update_envelope(config)

    def _update_envelope(self, config: PlannerConfig) -> None:
        key = (config.v_max_mps, config.v_min_mps, config.a_max_mps2)
        if key == self._envelope_key:
            return
        length = self.road.length_m
        s = np.linspace(0.0, length, max(2, int(np.ceil(length / ENVELOPE_STEP_M)) + 1))
        v_lim = np.minimum(self.speed_bound(s, config), curve_speed_limit(
            self.road.curvature(s), a_max_mps2=0.95 * config.a_max_mps2, v_max_mps=config.v_max_mps))
        v_lim[-1] = config.v_min_mps
        # a share of the acceleration bound: leaves room for the jerk ramps and the lateral share
        self._env_s = s
        self._env_v = braking_envelope(s, v_lim, decel_mps2=STOP_DECEL_SHARE * config.a_max_mps2)
        self._env_s_list, self._env_v_list = s.tolist(), self._env_v.tolist()
        self._envelope_key = key

    def speed_bound(self, s_m: np.ndarray, config: PlannerConfig) -> np.ndarray:
        """Return min(road speed limit, v_max) at ``s_m`` [m/s]."""
        return np.minimum(self.road.speed_limit(np.clip(s_m, 0.0, self.road.length_m)), config.v_max_mps)

    def stop_envelope(self, s_m: np.ndarray, config: PlannerConfig) -> np.ndarray:
        """
        Return the speed bound of the comfortable stop at the end of the road [m/s].

        The jerk-limited approach of :func:`stop_approach_speed` to v_min at
        L - d_stop, braking at d = a_max / 2, and v_min over the last
        final-stop distance d_stop.  The stop brakes at half the acceleration
        bound: a plan riding the full bound would be feasible on one grid and
        infeasible on the next (the grid moves with the plan).  The release of
        the braking before v_min matters: without it (v^2 = v_min^2 + 2 d x),
        a plan riding the envelope had no jerk-limited way to v_min, and the
        last ticks before the final stop had no solution (docs/performance.md).
        """
        d_stop = final_stop_distance_m(config.v_min_mps, a_max_mps2=config.a_max_mps2,
                                       j_max_mps3=config.j_max_mps3)
        to_go = self.road.length_m - d_stop - np.asarray(s_m, dtype=float)
        return stop_approach_speed(to_go, v_min_mps=config.v_min_mps, decel_mps2=STOP_DECEL_SHARE * config.a_max_mps2,
                                   j_max_mps3=config.j_max_mps3)

    def window(self, s0_m: float, v0_mps: float, config: PlannerConfig, *, v_limit_mps: float | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        Return (ds per step, curvature, |curvature| bound, v_max) of the horizon starting at ``s0_m``.

        **Decision** (docs/science.md §2): each step is ds_k = step_time_s *
        min(v0, v_env(s_k), v_prev(s_k), v_limit), with v_env the braking
        envelope of the road's curves, speed limits and end, v_prev the
        previous plan's speed (its last speed beyond its end) and v_limit the
        external limit; the first step is the paper's ds = v0 * step_time_s.
        Where the plan brakes, the steps shrink with it: with one ds for the
        whole horizon, a horizon that brakes hard (the stop at the end of the
        road, a hairpin) has steps of many seconds at low speed, which RK4
        cannot integrate for the UniPG band-pass (poles at -0.83 +/- 0.84j
        rad/s), and long steps into a hairpin widen its curvature window
        (:meth:`curvature_window`).  But no step is longer than v0's: when a
        plan faster than v0 lengthened the next grid, a horizon whose end moved
        back and forth across a bend alternated tick by tick between two plans,
        and on the passes IPOPT took over twice as many solves
        (docs/performance.md, "A grid no faster than v0").

        With a finite :data:`KEEP_NODES_SHARE` (off by default), a tick that
        starts within the previous plan's first step (the node's 10 Hz ticks,
        four in five) keeps the previous nodes ahead, and only its first step
        is shorter, down to that share of v0 * step_time_s.  Ideal tracking
        (``plan``, 2 Hz) starts at the previous second node and builds a new
        grid every tick either way.  Beyond the end of the road the curvature
        is 0; :meth:`stop_envelope` bounds the speed, so the plan slows to
        v_min there.
        """
        self._update_envelope(config)
        n = self.optimizer.horizon_steps
        v_floor = config.v_min_mps
        s = np.empty(n + 1)
        s[0] = s0_m
        prev = self._previous
        if (prev is not None and prev[0][0] <= s0_m
                < prev[0][1] - KEEP_NODES_SHARE * self.step_time_s * max(v0_mps, v_floor)):
            s[1:] = prev[0][1:]
        else:
            env_s, env_v = self._env_s_list, self._env_v_list
            ps, pv = (prev[0].tolist(), prev[1].tolist()) if prev is not None else (None, None)
            v_cap = v0_mps if v_limit_mps is None else min(v0_mps, max(float(v_limit_mps), v_floor))
            s_k = float(s0_m)
            for k in range(n):
                v = v0_mps
                if k > 0:
                    v = min(v_cap, _interp_scalar(s_k, env_s, env_v))
                    if ps is not None:  # beyond the previous plan's end: its last speed
                        v = min(v, _interp_scalar(s_k, ps, pv))
                s_k += self.step_time_s * max(v, v_floor)
                s[k + 1] = s_k
        ds = np.diff(s)
        rho, rho_bound = self.curvature_window(s)
        vmax = np.minimum(self.speed_bound(s, config), self.stop_envelope(s, config))
        vmax[-1] = min(vmax[-1], float(np.interp(s[-1], self._env_s, self._env_v)))
        return ds, rho, rho_bound, vmax

    def curvature_window(self, s_nodes_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Return the curvature at the nodes and the largest |curvature| around each node [1/m].

        Around node k means over both steps next to it, from node k-1 to node
        k+1: the acceleration bound uses that maximum.  Along a step a_t is
        linear in time and v^2 nearly linear in s, so a_t^2 + (v^2 rho_max)^2
        is convex along it and largest at one of its two nodes; bounding it at
        both nodes with the step's largest |rho| bounds the motion between the
        nodes too (with half a step on each side, the driven motion exceeded
        a_max by up to 0.8 % where the vehicle braked into a curve).  A bend
        shorter than a step cannot fall between two nodes either.  Zero beyond
        the end of the road.
        """
        length = self.road.length_m
        lo = np.concatenate([[s_nodes_m[0]], s_nodes_m[:-1]])
        hi = np.concatenate([s_nodes_m[1:], [s_nodes_m[-1]]])
        pts = lo[:, None] + (hi - lo)[:, None] * _STEP_SHARES[None, :]
        inside = pts <= length
        samples = np.where(inside, self.road.curvature(np.minimum(pts, length)), 0.0)
        rho = np.where(s_nodes_m <= length, self.road.curvature(np.minimum(s_nodes_m, length)), 0.0)
        # the node itself too: it is not always among the samples
        return rho, np.maximum(np.abs(samples).max(axis=1), np.abs(rho))

    def solve(self, s0_m: float, x0: np.ndarray, config: PlannerConfig, *, v_limit_mps: float | None = None
              ) -> tuple[np.ndarray, np.ndarray, OcpSolution]:
        """
        Solve the horizon from road position ``s0_m`` and state ``x0``; return (ds, rho, solution).

        ``v_limit_mps`` is an extra speed limit [m/s] (an external limit from
        the AV stack, like nav2's speed_limit), applied over the whole horizon
        on top of the road limit and v_max; None: none.  When the current
        speed is above it, the plan brakes to it as hard as the limits allow
        (the bound is raised to what braking can reach, see
        :meth:`SpeedOptimizer.solve`).  ``config.solve_timeout_s == 0`` means
        no wall-time limit (the solve is bounded by iterations only).
        """
        if v_limit_mps is not None and (not np.isfinite(v_limit_mps) or v_limit_mps <= 0.0):
            raise SolverError(f"v_limit_mps must be finite and > 0, got {v_limit_mps!r}")
        ds, rho, rho_bound, vmax = self.window(s0_m, float(x0[IX_V]), config, v_limit_mps=v_limit_mps)
        if v_limit_mps is not None:
            vmax = np.minimum(vmax, max(float(v_limit_mps), config.v_min_mps))
        shift = 1.0
        if self._previous is not None:  # where s0 falls in the previous plan's nodes, in steps
            shift = float(np.interp(s0_m, self._previous[0], np.arange(self._previous[0].size)))
        sol = self.optimizer.solve(x0=x0, ds_m=ds, curvature_1pm=rho, v_max_mps=vmax,
                                   curvature_bound_1pm=rho_bound, warm_shift=shift,
                                   weights=weights_from_config(config), limits=limits_from_config(config),
                                   susceptibility=config.susceptibility, max_iter=config.max_iter,
                                   timeout_s=config.solve_timeout_s if config.solve_timeout_s > 0.0 else None)
        self._previous = (s0_m + sol.s_m, sol.v_mps)
        return ds, rho, sol
