"""
Space-domain NMPC of the speed along a road (docs/science.md §1, §2, §5, §6).

One optimal-control problem over ``horizon_steps`` steps of arc length ds:
states v, a_t and the six UniPG states (so the MS costs see the model's h
and MSI), input jerk j, dynamics d/ds = (1/v) d/dt integrated with RK4 per
step.  Constraints: sqrt(a_t^2 + a_n^2) <= a_max, |j| <= j_max,
v_min <= v <= v_max(s).  The problem is built once (CasADi SX, multiple
shooting, variables ordered stage by stage); every solve only changes
parameter values (initial state, step, curvature and speed-limit windows,
weights, limits, susceptibility) and is warm-started from the previous
solution shifted by one step.

Two solvers (docs/performance.md, "Solver"):

- ``"sqp"`` (the default): a stage-structured SQP whose QPs HPIPM solves by
  a Riccati recursion (:mod:`ms_speed_planner.core.rti`), warm-started from
  the previous plan; usually one QP per tick.  When it does not converge, the
  same solve continues with IPOPT.
- ``"ipopt"``: IPOPT (MUMPS) alone, the reference.

The iteration and wall-time limits are per-solve values (an iteration callback
stops IPOPT; the SQP loop checks them itself): changing them never rebuilds a
solver.  ``timeout_s=None`` means no wall-time limit, so that the result does
not depend on the machine's load.

A failed or timed-out solve never leaves the caller without a command:
:meth:`SpeedOptimizer.solve` then returns the previous plan shifted to the
new start, or, when there is none that starts at the current state, a
jerk-limited deceleration (:func:`ms_speed_planner.core.vehicle.deceleration_profile`),
with ``success=False`` and the solver's status in the result.  When the SQP
was cut short by its limits, its last iterate is the next solve's start, so
that the iterations of successive ticks add up.
"""

from __future__ import annotations

import dataclasses
import time

import casadi as ca
import numpy as np

from ms_speed_planner.core import sickness as ms
from ms_speed_planner.core.cost import WEIGHT_NAMES, StageWeights, stage_cost
from ms_speed_planner.core import rti
from ms_speed_planner.core.rti import N_STAGE_PAR, SQP_MAX_ITER, SqpSolver
from ms_speed_planner.errors import SolverError
from ms_speed_planner.core.vehicle import deceleration_profile

N_X = 2 + ms.N_STATES
"""State size: v, a_t, then the UniPG states (:data:`ms_speed_planner.core.sickness.STATE_NAMES`).

Inside the NLP the first state is b = v^2 [m^2/s^2] instead of v (as in Lipp &
Boyd's minimum-time speed planning): db/ds = 2 a_t is linear, so RK4 cannot
be exploited near v -> 0, where steps of dv/ds = a_t/v are singular."""
IX_V, IX_A, IX_MSI = 0, 1, 2 + ms.MSI_INDEX
SLACK_WEIGHT = 1.0e4
"""Penalty on the acceleration-bound slack [s per m^2/s^4]: exact, far above any multiplier here."""
SHIFT_SPEED_TOLERANCE_MPS = 0.5
"""The previous plan serves as fallback when its speed at the current start is this close [m/s]."""
SOLVERS = ("sqp", "ipopt")
"""Solver names: the SQP with HPIPM (IPOPT when it neither converges nor yields a real-time iterate), and IPOPT alone (the reference)."""
IPOPT_ITER_CAP = 10**6
"""IPOPT's own max_iter; the per-solve limit is applied by the iteration callback."""
IPOPT_TOLERANCES = {"tol": 1e-5, "constr_viol_tol": 1e-6, "acceptable_tol": 1e-4}
"""IPOPT's tolerances, read when a solver is built (``bench/quality_check.py --reference-tol`` tightens them)."""


@dataclasses.dataclass(frozen=True)
class Limits:
    """
    Bounds of one solve.

    Attributes
    ----------
    a_max_mps2 : float
        Bound on sqrt(a_t^2 + a_n^2) [m/s^2].
    j_max_mps3 : float
        Bound on |j| [m/s^3].
    v_min_mps : float
        Lowest speed [m/s] (> 0).
    """

    a_max_mps2: float
    j_max_mps3: float
    v_min_mps: float


@dataclasses.dataclass(frozen=True)
class OcpSolution:
    """
    Result of one solve: the plan over the horizon and how it was obtained.

    Attributes
    ----------
    s_m : numpy.ndarray
        Node positions from the start of the horizon [m], shape (N+1,).
    t_s : numpy.ndarray
        Time at the nodes from the start of the horizon [s] (integral of ds/v).
    v_mps, a_t_mps2, a_n_mps2 : numpy.ndarray
        Speed, tangential and lateral acceleration at the nodes.
    j_mps3 : numpy.ndarray
        Jerk over each step [m/s^3], shape (N,).
    h, msi_pct : numpy.ndarray
        Predicted disturbance [1] and MSI [%] at the nodes.
    states : numpy.ndarray
        Full state at the nodes, shape (N+1, N_X).
    success : bool
        True when the solver converged and this plan is its solution.
    status : str
        Solver return status, or the reason for the fallback.
    fallback : str
        ``"none"``, ``"shifted"`` (previous plan shifted) or ``"deceleration"``.
    iterations : int
        Solver iterations.
    solve_time_s : float
        Wall time of the solve [s].
    limits_used : tuple
        (max_iter, timeout_s) this solve ran with (timeout None: no wall-time limit).
    solver_used : str
        ``"sqp"`` or ``"ipopt"`` for a solution, ``""`` for a fallback.
    """

    s_m: np.ndarray
    t_s: np.ndarray
    v_mps: np.ndarray
    a_t_mps2: np.ndarray
    a_n_mps2: np.ndarray
    j_mps3: np.ndarray
    h: np.ndarray
    msi_pct: np.ndarray
    states: np.ndarray
    success: bool
    status: str
    fallback: str
    iterations: int
    solve_time_s: float
    limits_used: tuple = (0, None)
    solver_used: str = ""


class _Limiter(ca.Callback):
    """IPOPT iteration callback that stops the solve at an iteration count or a deadline."""

    def __init__(self, n_x: int, n_g: int, n_p: int) -> None:
        ca.Callback.__init__(self)
        self._sizes = {"x": n_x, "f": 1, "g": n_g, "lam_x": n_x, "lam_g": n_g, "lam_p": n_p}
        self.max_iter, self.deadline, self.count, self.reason = 0, None, 0, ""
        self.construct("ms_limiter", {})

    def arm(self, max_iter: int, deadline: float | None) -> None:
        self.max_iter, self.deadline, self.count, self.reason = max_iter, deadline, 0, ""

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self._sizes[ca.nlpsol_out(i)], 1)

    def eval(self, arg):
        self.count += 1
        if self.count > self.max_iter:
            self.reason = "Maximum_Iterations_Exceeded"
            return [1]
        if self.deadline is not None and time.perf_counter() > self.deadline:
            self.reason = "Maximum_WallTime_Exceeded"
            return [1]
        return [0]


class SpeedOptimizer:
    """
    The spatial NMPC, built once and solved again and again.

    Parameters
    ----------
    horizon_steps : int
        Number of steps N of the horizon.
    solver : {"sqp", "ipopt"}
        ``"sqp"``: SQP with HPIPM, IPOPT when it neither converges nor yields a real-time iterate; ``"ipopt"``:
        IPOPT alone, the reference (others tried: docs/performance.md).
    sickness : SicknessParams, optional
        UniPG parameters (susceptibility is a per-solve value, see :meth:`solve`).
    compile : bool
        Compile the SQP's stage functions to C (cached per machine); False runs
        them in CasADi's virtual machine (same results, slower).
    """

    def __init__(self, *, horizon_steps: int = 40, solver: str = "sqp",
                 sickness: ms.SicknessParams = ms.SicknessParams(), compile: bool = True) -> None:
        if horizon_steps < 2:
            raise SolverError(f"horizon_steps must be >= 2, got {horizon_steps}")
        if solver not in SOLVERS:
            raise SolverError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")
        self.horizon_steps = n = int(horizon_steps)
        self.solver_name = solver
        self.sickness = sickness
        self._build(n, solver, sickness)
        self._sqp = SqpSolver(n, sickness, SLACK_WEIGHT, compile=compile) if solver == "sqp" else None
        self._warm: dict | None = None
        self._carry: dict | None = None  # an SQP iterate cut short by its limits: the next start
        self._last: OcpSolution | None = None

    # ------------------------------------------------------------------ build
    def _build(self, n: int, solver: str, params: ms.SicknessParams) -> None:
        ms_dyn = ms.casadi_space_dynamics(params)
        x, j, rho, p_s = ca.SX.sym("x", N_X), ca.SX.sym("j"), ca.SX.sym("rho"), ca.SX.sym("P")
        b, a_t = x[IX_V], x[IX_A]  # b = v^2
        v = ca.sqrt(ca.fmax(b, 1e-2))  # RK4 stages may step below the node bound b >= v_min^2
        dms, h = ms_dyn(x[2:], a_t, b * rho, v, p_s)
        f = ca.Function("f", [x, j, rho, p_s], [ca.vertcat(2.0 * a_t, j / v, dms)])
        h_fun = ca.Function("h", [x], [ms.conflict_from_state(x[2:], params)])

        ds, p_sus = ca.SX.sym("ds"), ca.SX.sym("P")  # symbols of one RK4 step
        rho_k, rho_k1 = ca.SX.sym("rho_k"), ca.SX.sym("rho_k1")
        k1 = f(x, j, rho_k, p_sus)
        rho_mid = 0.5 * (rho_k + rho_k1)
        k2 = f(x + ds / 2 * k1, j, rho_mid, p_sus)
        k3 = f(x + ds / 2 * k2, j, rho_mid, p_sus)
        k4 = f(x + ds * k3, j, rho_k1, p_sus)
        rk4 = ca.Function("rk4", [x, j, rho_k, rho_k1, ds, p_sus],
                          [x + ds / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])

        w = ca.SX.sym("w", len(WEIGHT_NAMES))
        a_n = b * rho
        node_cost = ca.Function("l", [x, rho, w], [stage_cost(w, v, 0.0, a_t, a_n, h_fun(x), x[IX_MSI])])

        # parameters: x0, ds(N), rho(N+1), |rho| bound (N+1), w (cost.WEIGHT_NAMES), a_max, P
        xs = [ca.SX.sym(f"x{k}", N_X) for k in range(n + 1)]
        us = [ca.SX.sym(f"u{k}") for k in range(n)]
        p_x0 = ca.SX.sym("x0", N_X)
        p_rho = ca.SX.sym("rho", n + 1)
        p_rho_c = ca.SX.sym("rho_c", n + 1)
        p_a = ca.SX.sym("a_max")
        p_ds = ca.SX.sym("ds", n)
        params_vec = ca.vertcat(p_x0, p_ds, p_rho, p_rho_c, w, p_a, p_sus)
        decision, g, obj = [], [], 0
        # one slack for all acceleration bounds, with an exact (L1) penalty; fixed at 0 except in the
        # retry of a failed solve (see solve()), where it keeps a horizon feasible whose grid moved
        # under a plan that rode the bound
        sigma = ca.SX.sym("sigma")

        def accel(k):  # sqrt(a_t^2 + a_n^2) <= a_max, squared; node 0 is the given state
            return xs[k][IX_A] ** 2 + (xs[k][IX_V] * p_rho_c[k]) ** 2 - p_a**2 - sigma

        # stage by stage (X0, U0, X1, ...): dynamics first, then the path constraint
        kinds = []
        for k in range(n):
            decision += [xs[k], us[k]]
            g.append(rk4(xs[k], us[k], p_rho[k], p_rho[k + 1], p_ds[k], p_sus) - xs[k + 1])
            kinds += [0.0] * N_X
            if k > 0:
                g.append(accel(k))
                kinds.append(1.0)
            # trapezoid in s for the state terms, the jerk over the step (docs/science.md §5)
            obj += p_ds[k] * (0.5 * (node_cost(xs[k], p_rho[k], w) + node_cost(xs[k + 1], p_rho[k + 1], w))
                         + w[1] * us[k] ** 2)
        decision += [xs[n], sigma]
        obj += SLACK_WEIGHT * sigma
        g.append(accel(n))
        kinds.append(1.0)
        nlp = {"x": ca.vertcat(*decision), "p": params_vec, "f": obj, "g": ca.vertcat(*g)}
        self._n_dec = int(nlp["x"].numel()) - 1  # stage variables; the slack comes last
        self._n_g = int(nlp["g"].numel())
        self._stage = N_X + 1
        self._g_kind = np.array(kinds)  # 0: dynamics (= 0), 1: acceleration (<= 0)
        # (stage, column) of each constraint: dynamics of stage k in columns 0..N_X-1, acceleration in N_X
        rows, cols = [], []
        for k in range(n):
            rows += [k] * N_X
            cols += list(range(N_X))
            if k > 0:
                rows.append(k)
                cols.append(N_X)
        rows.append(n)
        cols.append(N_X)
        self._g_row, self._g_col = np.array(rows), np.array(cols)
        self._limiter = _Limiter(int(nlp["x"].numel()), self._n_g, int(params_vec.numel()))
        opts = {"iteration_callback": self._limiter, "error_on_fail": False, "ipopt.print_level": 0, "print_time": False,
                "ipopt.sb": "yes",
                # tol 1e-5 with a tight constraint tolerance: a third of the iterations of 1e-6
                **{f"ipopt.{k}": v for k, v in IPOPT_TOLERANCES.items()}, "ipopt.acceptable_iter": 5,
                "ipopt.mu_strategy": "adaptive", "ipopt.warm_start_init_point": "yes",
                "ipopt.warm_start_bound_push": 1e-6, "ipopt.warm_start_mult_bound_push": 1e-6,
                "ipopt.mu_init": 1e-3, "ipopt.linear_solver": "mumps",
                # the per-solve limits are the callback's (no rebuild when they change)
                "ipopt.max_iter": IPOPT_ITER_CAP, "ipopt.max_wall_time": 1e20}
        self._solver = ca.nlpsol("ocp", "ipopt", nlp, opts)

    # ------------------------------------------------------------------ solve
    def reset(self) -> None:
        """Forget the warm start and the previous plan (for a new trip), and the SQP's history with them."""
        self._warm = None
        self._carry = None
        self._last = None
        if self._sqp is not None:
            self._sqp.convexified_first = False

    def solve(self, *, x0: np.ndarray, ds_m: np.ndarray, curvature_1pm: np.ndarray, v_max_mps: np.ndarray,
              weights: StageWeights, limits: Limits, susceptibility: float = 0.85,
              max_iter: int = 200, timeout_s: float | None = 1.0,
              curvature_bound_1pm: np.ndarray | None = None, warm_shift: float = 1.0) -> OcpSolution:
        """
        Solve one horizon from state ``x0``.

        Parameters
        ----------
        x0 : numpy.ndarray
            State at the start (v [m/s], a_t [m/s^2], UniPG states), shape (N_X,).
        ds_m : numpy.ndarray
            Length of each of the N steps [m] (see
            :meth:`ms_speed_planner.core.planner.HorizonPlanner.window`).
        curvature_1pm, v_max_mps : numpy.ndarray
            Curvature [1/m] and speed bound [m/s] at the N+1 nodes; beyond the
            end of the road the caller gives rho = 0 and v_max = v_min.
        curvature_bound_1pm : numpy.ndarray, optional
            |rho| [1/m] that the acceleration bound uses at each node (default
            |curvature_1pm|); the planner gives the largest |rho| around the
            node, so that a bend shorter than a step is not missed.
        warm_shift : float
            Where this horizon starts in the previous one, in steps (1 for
            ideal tracking, which starts at the previous second node; the
            node's 10 Hz ticks start a fraction of a step later).  The warm
            start and the shifted fallback read the previous solution where
            the new nodes fall on it, by arc length.
        weights : StageWeights
            Stage-cost weights (:func:`ms_speed_planner.core.cost.stage_weights`).
        limits : Limits
            Acceleration, jerk and speed bounds.
        susceptibility : float
            P [1].
        max_iter : int
            Iteration limit (0 forces a failure: the fallback is returned); the
            SQP uses at most min(max_iter, rti.SQP_MAX_ITER); then its iterate is
            the plan if its first steps keep every limit (a real-time iterate,
            :data:`rti.REAL_TIME_STAGES`), and IPOPT takes over if not.
        timeout_s : float or None
            Wall-time limit of the solve [s]; None: none, the solve is bounded by
            iterations only (its result is then the same under any load).

        Returns
        -------
        OcpSolution
            Never raises for a failed solve: see ``success`` and ``fallback``.
        """
        n = self.horizon_steps
        x0 = np.asarray(x0, dtype=float)
        rho = np.asarray(curvature_1pm, dtype=float)
        vmax = np.asarray(v_max_mps, dtype=float)
        ds_m = np.broadcast_to(np.asarray(ds_m, dtype=float), (n,))
        if x0.shape != (N_X,) or rho.shape != (n + 1,) or vmax.shape != (n + 1,):
            raise SolverError(f"solve() needs x0 of {N_X} entries and {n + 1} curvature/v_max values, got "
                              f"{x0.shape}, {rho.shape}, {vmax.shape}")
        if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(rho)) and np.all(np.isfinite(ds_m))
                and np.all(ds_m > 0)):
            raise SolverError("solve() got a non-finite state or curvature, or a step ds_m <= 0")
        x0 = x0.copy()
        x0[IX_V] = max(x0[IX_V], limits.v_min_mps)
        s_nodes = np.concatenate([[0.0], np.cumsum(ds_m)])
        # A speed bound below what braking from x0 can reach would make the problem
        # infeasible; raise it to that reachable speed (the plan then brakes hardest).
        vmax = np.maximum(np.minimum(vmax, 1e3), limits.v_min_mps)
        vmax[0] = max(vmax[0], x0[IX_V])
        if np.any(vmax[1:] < x0[IX_V]):
            v_reach, _, _ = deceleration_profile(x0[IX_V], x0[IX_A], s_nodes,
                                                 decel_mps2=0.9 * limits.a_max_mps2,
                                                 j_max_mps3=limits.j_max_mps3, v_min_mps=limits.v_min_mps)
            vmax = np.maximum(vmax, np.minimum(v_reach + 1e-3, x0[IX_V]))

        rho_c = np.abs(rho) if curvature_bound_1pm is None else np.asarray(curvature_bound_1pm, dtype=float)
        if rho_c.shape != (n + 1,) or not np.all(np.isfinite(rho_c)):
            raise SolverError(f"curvature_bound_1pm must be {n + 1} finite values, got shape {rho_c.shape}")

        guess = self._initial_guess(x0, vmax, ds_m, warm_shift, rho_c, limits.a_max_mps2)
        opts_iter = max(int(max_iter), 0)
        limits_used = (opts_iter, None if timeout_s is None else float(timeout_s))
        t0 = time.perf_counter()
        deadline = None if timeout_s is None else t0 + float(timeout_s)
        found, status, iters, used = None, "", 0, ""
        self._carry = None
        if opts_iter == 0:
            status = "max_iter=0: no iteration allowed"
        else:
            if self._sqp is not None:
                found, status, iters = self._solve_sqp(guess, x0, ds_m, rho, rho_c, vmax, weights, limits,
                                                       susceptibility, min(opts_iter, SQP_MAX_ITER), deadline)
                used = "sqp"
            if found is None:  # IPOPT: the reference, and the SQP's fallback
                sqp_status = status
                p, lbx, ubx = self._ipopt_arrays(x0, ds_m, rho, rho_c, vmax, weights, limits, susceptibility)
                found, status, it_ip = self._solve_ipopt(guess, p, lbx, ubx, opts_iter, deadline, t0, timeout_s,
                                                         relaxed_only=bool(sqp_status))
                iters += it_ip
                used = "ipopt"
                if found is None and self._carry is not None and (deadline is None
                                                                  or time.perf_counter() < deadline):
                    # the last resort before a fallback: IPOPT again from the SQP's last iterate (as the start of
                    # every IPOPT after the SQP it cost a Furka tick its plan; docs/performance.md)
                    found, status2, it_ip = self._solve_ipopt(self._carry, p, lbx, ubx, opts_iter, deadline, t0,
                                                              timeout_s, relaxed_only=True)
                    iters += it_ip
                    status = f"{status2} (IPOPT from the SQP's last iterate, after {status})"
                if sqp_status:
                    status = f"{status} (IPOPT after the SQP: {sqp_status})"
        elapsed = time.perf_counter() - t0
        if found is not None and timeout_s is not None and elapsed > timeout_s:
            found, status = None, f"{status} but took {elapsed:.3f} s > timeout {timeout_s:.3f} s"
        if found is not None:
            table, lam_g, lam_x, relaxed = found
            if relaxed > 1e-6:
                status += f" (acceleration bound relaxed: +{relaxed:.2e} m^2/s^4)"
            sol = self._unpack_table(table, rho, ds_m, True, status, "none", iters, elapsed, limits_used, used)
            self._warm = {"table": table, "lam_g": lam_g, "lam_x": lam_x, "ds": ds_m.copy()}
            self._last = sol
            return sol
        sol = self._fallback(x0, rho, ds_m, limits, status, iters, elapsed, warm_shift)
        return dataclasses.replace(sol, limits_used=limits_used)

    def _ipopt_arrays(self, x0, ds_m, rho, rho_c, vmax, weights, limits, susceptibility):
        """Return IPOPT's parameters and bounds (p, lbx, ubx) of the problem (built only when IPOPT runs)."""
        n = self.horizon_steps
        lbx = np.full((n + 1, self._stage), -np.inf)
        ubx = np.full((n + 1, self._stage), np.inf)
        lbx[:, IX_V], ubx[:, IX_V] = limits.v_min_mps**2, vmax**2
        lbx[:, N_X], ubx[:, N_X] = -limits.j_max_mps3, limits.j_max_mps3
        lbx[0, :N_X] = ubx[0, :N_X] = _internal(x0)
        lbx = np.r_[lbx.ravel()[: self._n_dec], 0.0]
        ubx = np.r_[ubx.ravel()[: self._n_dec], np.inf]
        p = np.concatenate([x0, ds_m, rho, rho_c, weights.as_array(x0[IX_MSI]), [limits.a_max_mps2, susceptibility]])
        return p, lbx, ubx

    def _solve_ipopt(self, guess: dict, p: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, max_iter: int,
                     deadline: float | None, t0: float, timeout_s: float | None, relaxed_only: bool = False):
        """
        IPOPT on the exact problem, then, if that fails and time is left, with the slack free.

        ``relaxed_only`` (after a failed SQP, whose problem has the slacks): the slack is free at once,
        and the exact problem is the second try.
        """
        n_dec = self._n_dec
        args = dict(x0=np.r_[guess["table"].ravel()[:n_dec], 0.0], p=p, lbx=lbx, ubx=np.r_[ubx[:-1], 0.0],
                    lbg=np.where(self._g_kind == 0, 0.0, -np.inf), ubg=np.zeros(self._n_g))
        if guess.get("lam_g") is not None:
            args.update(lam_x0=np.r_[guess["lam_x"].ravel()[:n_dec], 0.0], lam_g0=guess["lam_g"])
        # first with the slack fixed at 0 (the exact problem, fastest); only when that fails, and time is
        # left, again with the slack free (feasible whenever the grid moved under a plan that rode the bound).
        # After the SQP the other way round: there IPOPT with its one slack can stall where the exact
        # problem converges (a Splugen tick: 194 iterations against 61; docs/performance.md)
        exact_ubx = args["ubx"]
        if relaxed_only:
            args["ubx"] = ubx
        res, status, ok, iters = self._call(args, max_iter, deadline)
        if not ok and (timeout_s is None or time.perf_counter() - t0 < 0.5 * timeout_s):
            args["ubx"] = exact_ubx if relaxed_only else ubx
            res, status2, ok, iters2 = self._call(args, max_iter, deadline)
            retry = "the exact acceleration bound" if relaxed_only else "a relaxable acceleration bound"
            status, iters = f"{status2} (retried with {retry} after {status})", iters + iters2
        if not ok:
            return None, status, iters
        z = np.asarray(res["x"]).ravel()
        table = np.r_[z[:n_dec], 0.0].reshape(self.horizon_steps + 1, self._stage)
        lam_x = np.r_[np.asarray(res["lam_x"]).ravel()[:n_dec], 0.0].reshape(table.shape)
        return (table, np.asarray(res["lam_g"]).ravel(), lam_x, float(z[-1])), status, iters

    def _solve_sqp(self, guess, x0, ds_m, rho, rho_c, vmax, weights, limits, susceptibility, max_iter, deadline):
        """The SQP with HPIPM (core/rti.py); returns (found or None, status, iterations)."""
        n, sq = self.horizon_steps, self._sqp
        spar = np.zeros((N_STAGE_PAR, n + 1))
        spar[0] = rho
        spar[1, :n], spar[1, n] = rho[1:], rho[n]
        spar[2] = rho_c
        spar[3, :n] = ds_m
        spar[4, :n] = 0.5 * ds_m
        spar[4, 1:] += 0.5 * ds_m
        spar[5, :n] = 1.0
        shared = (weights.as_array(x0[IX_MSI]), limits.a_max_mps2, susceptibility)
        lbz, ubz = np.full(sq.nz, -np.inf), np.full(sq.nz, np.inf)
        lbz[sq.ix[:, IX_V]], ubz[sq.ix[:, IX_V]] = limits.v_min_mps**2, vmax[1:] ** 2
        lbz[sq.ij], ubz[sq.ij] = -limits.j_max_mps3, limits.j_max_mps3
        lbz[sq.isg] = 0.0
        table = guess["table"]
        lam_g = guess.get("lam_g")
        lam_z = np.zeros(sq.nz)
        if lam_g is None:
            lam_g = np.zeros(self._n_g)
        else:
            lx = guess["lam_x"]
            lam_z[sq.ix], lam_z[sq.ij] = lx[1:, :N_X], lx[:-1, N_X]
            lam_z[sq.isg] = np.minimum(lam_g[sq.ra] - SLACK_WEIGHT, 0.0)
        x0i = _internal(x0)
        try:
            r = sq.solve(x0i=x0i, spar=spar, shared=shared, lbz=lbz, ubz=ubz, z=sq.pack(table), lam_g=lam_g,
                         lam_z=lam_z, max_iter=max_iter, deadline=deadline)
        except RuntimeError as exc:  # evaluation error (e.g. NaN): the caller falls back to IPOPT
            return None, f"SQP error: {exc}", 0
        z = r["x"]
        out = sq.table(z, x0i)
        lam_x = np.zeros_like(out)
        lam_x[1:, :N_X], lam_x[:-1, N_X] = r["lam_x"][sq.ix], r["lam_x"][sq.ij]
        if not r["ok"]:
            # Out of iterations or time after accepted steps: the iterate is not a plan, but it is closer to
            # one than the previous plan. Starting the next tick from it lets the iterations add up across
            # ticks (real-time iteration) instead of every tick restarting cold after a large change.
            if r["status"].startswith("Maximum_") and r["iterations"] > 0 and np.all(np.isfinite(out)):
                self._carry = {"table": out, "lam_g": r["lam_g"], "lam_x": lam_x, "ds": ds_m.copy()}
                if rti.REAL_TIME_STAGES is not None and r["feasible_steps"] >= rti.REAL_TIME_STAGES:
                    # the steps driven before the next tick keep every limit: the tick uses the iterate (the
                    # carry still serves if the caller's time limit discards it)
                    status = f"{r['status']}: {rti.REAL_TIME_ITERATE}, its first {r['feasible_steps']} steps feasible"
                    return (out, r["lam_g"], lam_x, 0.0), status, r["iterations"]
            return None, r["status"], r["iterations"]
        return (out, r["lam_g"], lam_x, float(np.max(z[sq.isg]))), r["status"], r["iterations"]

    def _call(self, args: dict, max_iter: int, deadline: float | None) -> tuple[dict | None, str, bool, int]:
        """Run IPOPT once within the limits; return (result, status, success, iterations), never raising."""
        self._limiter.arm(max_iter, deadline)
        try:
            res = self._solver(**args)
        except RuntimeError as exc:  # solver raised (e.g. NaN in evaluation)
            return None, f"solver error: {exc}", False, 0
        stats = self._solver.stats()
        status = str(stats.get("return_status", "unknown"))
        if status == "User_Requested_Stop" and self._limiter.reason:
            status = self._limiter.reason
        return res, status, bool(stats.get("success", False)), int(stats.get("iter_count", 0))

    def _initial_guess(self, x0: np.ndarray, vmax: np.ndarray, ds_m: np.ndarray, shift: float,
                       rho_c: np.ndarray, a_max: float) -> dict:
        """
        Return the start of a solve: a stage table (n+1, 9) and, when warm, the multipliers.

        Warm: the previous solution (primal and dual) read where the new nodes
        fall on the previous horizon, by arc length (the new start is at its
        stage ``shift``; the steps differ as the grid follows the plan), the
        last node held beyond its end.  The speed of every later node is
        capped by its bound and by the acceleration bound (a held node entering
        a hairpin would otherwise start far outside it).
        """
        n, st = self.horizon_steps, self._stage
        if self._warm is not None:
            w = self._warm
            s_old = np.concatenate([[0.0], np.cumsum(w["ds"])])
            idx, s_new = _node_index(s_old, shift, ds_m)
            table = _interp_rows(w["table"], idx)
            table[0, :N_X] = _internal(x0)
            beyond = s_new > s_old[-1]  # held nodes: no acceleration, no jerk
            table[beyond, IX_A] = 0.0
            table[beyond, N_X] = 0.0
            a_t = table[:, IX_A]
            b_cap = np.minimum(vmax**2, np.sqrt(np.maximum(a_max**2 - a_t**2, 0.01 * a_max**2))
                               / np.maximum(rho_c, 1e-9))
            table[1:, IX_V] = np.minimum(table[1:, IX_V], b_cap[1:])
            lam_x = _interp_rows(w["lam_x"], idx)
            gt = np.zeros((n + 1, N_X + 1))
            gt[self._g_row, self._g_col] = w["lam_g"]
            lam_g = _interp_rows(gt, idx)[self._g_row, self._g_col]
            return {"table": table, "lam_x": lam_x, "lam_g": lam_g}
        z = np.zeros((n + 1, st))
        z[:, :N_X] = _internal(x0)
        z[:, IX_V] = np.minimum(x0[IX_V], vmax) ** 2
        z[:, IX_A] = 0.0
        return {"table": z}

    def _unpack_table(self, table: np.ndarray, rho: np.ndarray, ds_m: np.ndarray, success: bool, status: str,
                      fallback: str, iters: int, elapsed: float, limits_used: tuple, used: str) -> OcpSolution:
        return self._unpack(table.ravel()[: self._n_dec], rho, ds_m, success, status, fallback, iters, elapsed,
                            limits_used=limits_used, solver_used=used)

    def _unpack(self, z: np.ndarray, rho: np.ndarray, ds_m: np.ndarray, success: bool, status: str,
                fallback: str, iters: int, elapsed: float, *, limits_used: tuple = (0, None),
                solver_used: str = "") -> OcpSolution:
        n, st = self.horizon_steps, self._stage
        full = np.concatenate([z, np.zeros(1)]).reshape(n + 1, st)
        states = full[:, :N_X].copy()
        states[:, IX_V] = np.sqrt(np.maximum(states[:, IX_V], 0.0))
        jerk = full[:n, N_X].copy()
        v = states[:, IX_V]
        inv_v = 1.0 / v
        t = np.concatenate([[0.0], np.cumsum(0.5 * ds_m * (inv_v[1:] + inv_v[:-1]))])
        s = np.concatenate([[0.0], np.cumsum(ds_m)])
        h = np.asarray(ms.conflict_from_state(states[:, 2:].T, self.sickness))
        return OcpSolution(s_m=s, t_s=t, v_mps=v.copy(), a_t_mps2=states[:, IX_A].copy(),
                           a_n_mps2=v**2 * rho, j_mps3=jerk, h=h, msi_pct=states[:, IX_MSI].copy(),
                           states=states, success=success, status=status, fallback=fallback,
                           iterations=iters, solve_time_s=elapsed, limits_used=limits_used,
                           solver_used=solver_used)

    def _fallback(self, x0: np.ndarray, rho: np.ndarray, ds_m: np.ndarray, limits: Limits, status: str,
                  iters: int, elapsed: float, shift: float) -> OcpSolution:
        n = self.horizon_steps
        last = self._last
        shifted = None
        if last is not None:
            # previous plan read where the new nodes fall on it, its last node repeated
            table = np.concatenate([_internal(last.states), np.r_[last.j_mps3, 0.0][:, None]], axis=1)
            shifted = _interp_rows(table, _node_index(last.s_m, shift, ds_m)[0])
        if shifted is not None and abs(np.sqrt(shifted[0, IX_V]) - x0[IX_V]) <= SHIFT_SPEED_TOLERANCE_MPS:
            shifted[0, :N_X] = _internal(x0)
            sol = self._unpack(shifted.ravel()[: self._n_dec], rho, ds_m, False, status, "shifted", iters, elapsed)
        else:
            s_nodes = np.concatenate([[0.0], np.cumsum(ds_m)])
            v, a, j = deceleration_profile(x0[IX_V], x0[IX_A], s_nodes, decel_mps2=0.5 * limits.a_max_mps2,
                                           j_max_mps3=limits.j_max_mps3, v_min_mps=limits.v_min_mps)
            states = np.tile(x0, (n + 1, 1))
            states[:, IX_V], states[:, IX_A] = v, a
            z = np.concatenate([_internal(states), np.r_[j[:n], 0.0][:, None]], axis=1).ravel()[: self._n_dec]
            sol = self._unpack(z, rho, ds_m, False, status, "deceleration", iters, elapsed)
        self._last = sol
        self._warm, self._carry = self._carry, None
        return sol


def _internal(states: np.ndarray) -> np.ndarray:
    """Return states (one or many rows) with v replaced by b = v^2, the NLP's first state."""
    out = np.array(states, dtype=float)
    out[..., IX_V] = out[..., IX_V] ** 2
    return out


def _node_index(s_old: np.ndarray, shift: float, ds_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Return where the new nodes fall among the old ones (fractional indices) and their arc lengths on the old horizon.

    The new horizon starts at the old one's stage ``shift``; beyond the old end
    the index stays at the last node.
    """
    start = float(np.interp(shift, np.arange(s_old.size), s_old))
    s_new = start + np.concatenate([[0.0], np.cumsum(ds_m)])
    return np.interp(s_new, s_old, np.arange(float(s_old.size))), s_new


def _interp_rows(table: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Rows of ``table`` linearly interpolated at fractional row indices ``idx``."""
    lo = np.floor(idx).astype(int)
    hi = np.minimum(lo + 1, table.shape[0] - 1)
    frac = (idx - lo)[:, None]
    return (1.0 - frac) * table[lo] + frac * table[hi]
