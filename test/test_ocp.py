"""The solvers of the spatial NMPC: SQP (HPIPM) against IPOPT, limits, determinism, external speed limit."""

from __future__ import annotations

import numpy as np
import pytest

from ms_speed_planner.config import G_MPS2, PlannerConfig
from ms_speed_planner.core.cost import stage_weights, weights_from_config
from ms_speed_planner.core.ocp import IX_A, IX_V, N_X, Limits, SpeedOptimizer
from ms_speed_planner.core import planner
from ms_speed_planner.core.planner import HorizonPlanner, limits_from_config
from ms_speed_planner.core import rti
from ms_speed_planner.core.rti import SqpSolver, TOL_PRIMAL, TOL_STATIONARITY
from ms_speed_planner.core import sickness as ms
from ms_speed_planner.core.hpipm import RiccatiQp
from ms_speed_planner.errors import SolverError

pytestmark = pytest.mark.unit

A_MAX = 0.3 * G_MPS2
N = 20


def _rss_kib() -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS")


@pytest.fixture(scope="module")
def furka(routes):
    """2 km of the Furka's hairpins."""
    return routes.road("alps_furka_pass_west").slice(1500.0, 3500.0)


def _problems(road, cfg: PlannerConfig, ticks: int):
    """(s0, x0, window) of an IPOPT ideal-tracking run along ``road``: the problems both solvers get."""
    hp = HorizonPlanner(road, cfg.replace(solver="ipopt"))
    x = np.zeros(N_X)
    x[IX_V] = 12.0
    s, out = 0.0, []
    for _ in range(ticks):
        window = hp.window(s, float(x[IX_V]), cfg)
        out.append((s, x.copy(), window))
        ds, rho, sol = hp.solve(s, x, cfg)
        x = sol.states[1].copy()
        s += float(ds[0])
    return out


def _solve(opt: SpeedOptimizer, x0, window, cfg: PlannerConfig, **kw):
    ds, rho, rho_b, vmax = window
    return opt.solve(x0=x0, ds_m=ds, curvature_1pm=rho, v_max_mps=vmax, curvature_bound_1pm=rho_b,
                     weights=weights_from_config(cfg), limits=limits_from_config(cfg),
                     susceptibility=cfg.susceptibility, max_iter=kw.pop("max_iter", 200),
                     timeout_s=kw.pop("timeout_s", None), **kw)


def _hairpin_problem(furka):
    """The SQP configuration, a 12 m/s start and the first window of the Furka hairpins."""
    cfg = PlannerConfig(horizon_steps=N, solve_timeout_s=0.0, solver="sqp")
    x0 = np.zeros(N_X)
    x0[IX_V] = 12.0
    return cfg, x0, HorizonPlanner(furka, cfg).window(0.0, 12.0, cfg)


def _objective(sol, window, cfg: PlannerConfig) -> float:
    """Trapezoid of the node costs plus the jerk term: the NLP's objective, recomputed from the plan."""
    from ms_speed_planner.core.cost import stage_cost

    ds = window[0]
    node = stage_cost(weights_from_config(cfg).as_array(), sol.v_mps, 0.0, sol.a_t_mps2, sol.a_n_mps2, sol.h,
                      sol.msi_pct)
    return float(np.sum(ds * (0.5 * (node[1:] + node[:-1]) + cfg.c_u * sol.j_mps3**2)))


@pytest.mark.parametrize("cost", ["adaptive", "acceleration"])
def test_sqp_matches_ipopt_on_the_same_hairpin_problems(furka, cost):
    cfg = PlannerConfig(cost=cost, c_ms=30.0, horizon_steps=N, solve_timeout_s=0.0)
    problems = _problems(furka, cfg, 30)
    sqp = SpeedOptimizer(horizon_steps=N, solver="sqp")
    ipopt = SpeedOptimizer(horizon_steps=N, solver="ipopt")
    by_sqp = 0
    for _, x0, window in problems:
        a, b = _solve(sqp, x0, window, cfg), _solve(ipopt, x0, window, cfg)
        assert a.success and b.success, (a.status, b.status)
        by_sqp += a.solver_used == "sqp"
        np.testing.assert_allclose(a.v_mps, b.v_mps, atol=2e-3)
        assert _objective(a, window, cfg) == pytest.approx(_objective(b, window, cfg), rel=1e-4)
        # the plan keeps the bounds and the acceleration limit of the window
        assert np.all(np.hypot(a.a_t_mps2, a.v_mps**2 * window[2])[1:] <= A_MAX + 1e-4)
        assert np.all(np.abs(a.j_mps3) <= cfg.j_max_mps3 + 1e-6)
    assert by_sqp >= 0.8 * len(problems)  # IPOPT takes over only when the SQP does not converge


def test_sqp_result_is_a_consistent_trajectory(furka):
    """The accepted SQP point satisfies the RK4 dynamics: re-simulating its jerks gives its states."""
    cfg = PlannerConfig(horizon_steps=N, solve_timeout_s=0.0)
    (_, x0, window), = _problems(furka, cfg, 1)
    sqp = SpeedOptimizer(horizon_steps=N, solver="sqp")
    sol = _solve(sqp, x0, window, cfg)
    ipopt = SpeedOptimizer(horizon_steps=N, solver="ipopt")
    # IPOPT started from the SQP's plan with zero iterations left would fail; with the dynamics as its only
    # equality constraints, its constraint function at the SQP's point measures the SQP's residual
    ds, rho, rho_b, vmax = window
    table = np.concatenate([sol.states, np.r_[sol.j_mps3, 0.0][:, None]], axis=1)
    table[:, IX_V] = table[:, IX_V] ** 2
    z = np.r_[table.ravel()[: ipopt._n_dec], 0.0]
    p = np.concatenate([x0, ds, rho, rho_b, weights_from_config(cfg).as_array(), [cfg.a_max_mps2,
                                                                                  cfg.susceptibility]])
    g = np.asarray(ipopt._solver.get_function("nlp_g")(z, p)).ravel()
    assert np.max(np.abs(g[ipopt._g_kind == 0])) <= 10 * TOL_PRIMAL
    assert np.max(g[ipopt._g_kind == 1]) <= 10 * TOL_PRIMAL


def test_compiled_and_virtual_machine_stage_functions_agree():
    compiled = SqpSolver(5, ms.SicknessParams(), 1e4, compile=True)
    vm = SqpSolver(5, ms.SicknessParams(), 1e4, compile=False)
    rng = np.random.default_rng(1)
    for solver in (compiled, vm):
        solver.b_X[:] = np.tile([200.0, 0.3, 0.1, 0.05, -0.1, 0.2, 5.0, 1e-4], 6)
        solver.b_j[:] = rng.uniform(-1, 1, 6) if solver is compiled else compiled.b_j
        solver.b_s[:] = 0.0
        solver.b_spar[:] = np.tile([0.01, 0.012, 0.013, 7.0, 7.0, 1.0], 6)
        solver.b_w[:], solver.b_amax[0], solver.b_p[0] = [1.0, 0.01, 0.03, 0.1, 30.0, 2.0, 50.0], A_MAX, 0.85
        solver._lin_eval()
    assert compiled.backend in ("compiled", "cached") or compiled.backend.startswith("virtual machine")
    for name in ("o_f", "o_g", "o_grad", "o_jnz", "o_hnz"):
        np.testing.assert_allclose(getattr(compiled, name), getattr(vm, name), rtol=1e-12, atol=1e-14)


def test_changing_the_limits_never_rebuilds_and_memory_stays_bounded():
    opt = SpeedOptimizer(horizon_steps=N, solver="ipopt")
    x0 = np.zeros(N_X)
    x0[IX_V] = 20.0
    kwargs = dict(ds_m=np.full(N, 10.0), curvature_1pm=np.zeros(N + 1), v_max_mps=np.full(N + 1, 25.0),
                  weights=stage_weights("adaptive", c_t=1.0, c_u=0.01, c_ms=30.0),
                  limits=Limits(a_max_mps2=A_MAX, j_max_mps3=3.0, v_min_mps=1.0))
    solver = opt._solver
    opt.solve(x0=x0, **kwargs)
    rss0 = _rss_kib()
    for i in range(100):
        sol = opt.solve(x0=x0, max_iter=50 + i, timeout_s=5.0 + 0.01 * i, **kwargs)
        assert sol.success and sol.limits_used == (50 + i, pytest.approx(5.0 + 0.01 * i)), sol.status
    assert opt._solver is solver
    grown = _rss_kib() - rss0
    assert grown < 8 * 1024, f"RSS grew by {grown} KiB"  # the rebuilds of the old code took +47 MB here


def test_iteration_limit_is_applied_without_rebuild_and_reported():
    opt = SpeedOptimizer(horizon_steps=N, solver="ipopt")
    x0 = np.zeros(N_X)
    x0[IX_V] = 5.0
    kwargs = dict(ds_m=np.full(N, 2.5), curvature_1pm=np.zeros(N + 1), v_max_mps=np.full(N + 1, 30.0),
                  weights=stage_weights("min_time", c_t=1.0, c_u=0.01),
                  limits=Limits(a_max_mps2=A_MAX, j_max_mps3=3.0, v_min_mps=1.0), timeout_s=None)
    short = opt.solve(x0=x0, max_iter=2, **kwargs)  # from a cold start IPOPT needs more than 2 iterations
    assert not short.success and short.iterations <= 2 * 2 and "Maximum_Iterations_Exceeded" in short.status
    assert short.limits_used == (2, None)
    full = opt.solve(x0=x0, max_iter=200, **kwargs)
    assert full.success and full.solver_used == "ipopt" and full.iterations > 2


def test_sqp_gives_up_after_its_qp_calls_and_ipopt_takes_over(furka):
    cfg, x0, window = _hairpin_problem(furka)
    calls = []
    for budget in (None, 1):
        opt = SpeedOptimizer(horizon_steps=N, solver="sqp")
        sq = opt._sqp
        buf, step = sq._steps[False, False]
        sq._steps[False, False] = (buf, lambda step=step, budget=budget: (calls.append(budget), step())[1])
        if budget is not None:
            sq.max_qp = budget
        sol = _solve(opt, x0, window, cfg)
        assert sol.success, sol.status
        if budget is None:  # a cold start: the SQP needs several QPs, and solves the problem itself
            assert sol.solver_used == "sqp" and calls.count(None) >= 2
            v_sqp = sol.v_mps
        else:
            assert calls.count(1) == 1
            assert sol.solver_used == "ipopt" and "SQP, 1 QP calls" in sol.status
            np.testing.assert_allclose(sol.v_mps, v_sqp, atol=1e-3)


@pytest.mark.parametrize("keep_after", [rti.KEEP_FALLBACK_HESSIAN_AFTER, 10**9])
def test_a_solve_stays_at_the_fallback_hessian_once_the_exact_one_keeps_failing(furka, monkeypatch, keep_after):
    """With an exact Hessian that always fails (shifted to be indefinite), the exact QP is tried again
    in every iteration only until it has failed KEEP_FALLBACK_HESSIAN_AFTER times in a row."""
    monkeypatch.setattr(rti, "KEEP_FALLBACK_HESSIAN_AFTER", keep_after)
    cfg, x0, window = _hairpin_problem(furka)
    opt = SpeedOptimizer(horizon_steps=N, solver="sqp")
    sq = opt._sqp
    sq.hessians = (-1e3,) + tuple(sq.hessians[1:])
    sq.max_qp = 12
    # as if every convexification raised an eigenvalue, so that no iteration starts convexified for that
    convexify = sq._convexify
    monkeypatch.setattr(sq, "_convexify", lambda *a, **k: max(convexify(*a, **k), 1))
    tried = []
    for convexified in (False, True):
        buf, step = sq._steps[convexified, False]
        sq._steps[convexified, False] = (buf, lambda step=step, c=convexified: (
            tried.append("convexified" if c else float(sq.b_reg[0])), step())[1])
    _solve(opt, x0, window, cfg)
    exact = [i for i, t in enumerate(tried) if t == -1e3]
    assert tried[:4] == [-1e3, "convexified", -1e3, "convexified"]  # the exact QP fails every time
    if keep_after == 2:
        assert len(exact) == 2 and len(tried) > 4
    else:  # the old rule: every iteration starts from the exact Hessian
        assert tried[::2] == [-1e3] * len(tried[::2])


@pytest.mark.parametrize("case", ["convexified first", "a projection", "exact first"])
def test_while_the_convexification_raises_no_eigenvalue_the_convexified_qp_goes_first(furka, monkeypatch, case):
    """With the state set (a convexification raised no eigenvalue), every iteration starts from the convexified
    QP, the exact QP rewritten, and ends where the exact-first rule does; a sweep that projects clears it."""
    cfg, x0, window = _hairpin_problem(furka)
    if case == "a projection":
        monkeypatch.setattr(rti, "CONVEX_FLOOR", 1e6)
    opt = SpeedOptimizer(horizon_steps=N, solver="sqp")
    sq = opt._sqp
    sq.convexified_first = case != "exact first"
    tried = []
    for convexified in (False, True):
        buf, step = sq._steps[convexified, False]
        sq._steps[convexified, False] = (buf, lambda step=step, c=convexified: (tried.append(c), step())[1])
    sol = _solve(opt, x0, window, cfg)
    assert sol.success and sol.solver_used == "sqp", sol.status
    if case == "convexified first":
        assert tried and all(tried) and sq.convexified_first
        exact = SpeedOptimizer(horizon_steps=N, solver="sqp")
        np.testing.assert_allclose(sol.v_mps, _solve(exact, x0, window, cfg).v_mps, atol=1e-6)
    else:
        assert tried[0] is False and not sq.convexified_first


def test_reset_forgets_the_convexified_first_state():
    """The state is history like the warm start: a reset (the node's warm-up, a new road) clears both, so that
    a node and an offline loop of the same session start alike (test_replay.py compares them to 1e-9)."""
    opt = SpeedOptimizer(horizon_steps=N, solver="sqp")
    opt._sqp.convexified_first = True
    opt.reset()
    assert opt._sqp.convexified_first is False


def test_compiled_sweep_equals_the_loop_and_gives_way_to_it_for_a_projection(furka):
    sq = _linearised(furka)
    out = {}
    for floor in (rti.CONVEX_FLOOR, 1e6):  # 1e6: jerk curvatures below the floor, blocks projected
        for compiled in (True, False):
            sq.c_hnz[:], sq.c_grad[:], sq._moved[:] = 0.0, 0.0, 0.0
            n = sq._convexify(floor, rti.CONVEX_DELTA, compiled=compiled)
            out[floor, compiled] = (n, sq.c_hnz.copy(), sq.c_grad.copy(), sq._moved.copy())
        (n1, h1, g1, m1), (n2, h2, g2, m2) = out[floor, True], out[floor, False]
        assert n1 == n2 and (n1 == 0) == (floor == rti.CONVEX_FLOOR)
        np.testing.assert_allclose(h1, h2, rtol=1e-10, atol=1e-10 * np.max(np.abs(h2)))
        np.testing.assert_allclose(g1, g2, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(m1, m2, rtol=1e-10, atol=1e-10 * np.max(np.abs(m2)))
    assert not np.allclose(out[1e6, True][1], out[rti.CONVEX_FLOOR, True][1])


def test_after_the_sqp_ipopt_tries_the_exact_problem_when_the_relaxed_one_fails(furka, monkeypatch):
    """IPOPT after a failed SQP starts with the slack free; when that fails, the exact problem is tried."""
    cfg, x0, window = _hairpin_problem(furka)
    opt = SpeedOptimizer(horizon_steps=N, solver="sqp")
    opt._sqp.max_qp = 1  # the SQP gives up after one QP
    call, slack_ub = opt._call, []

    def relaxed_fails(args, max_iter, deadline):
        slack_ub.append(float(args["ubx"][-1]))
        if len(slack_ub) == 1:
            return None, "Maximum_Iterations_Exceeded", False, max_iter
        return call(args, max_iter, deadline)

    monkeypatch.setattr(opt, "_call", relaxed_fails)
    sol = _solve(opt, x0, window, cfg)
    assert slack_ub == [np.inf, 0.0]
    assert sol.success and sol.solver_used == "ipopt", sol.status
    assert "retried with the exact acceleration bound" in sol.status


def test_no_wall_time_limit_gives_the_same_result_twice(furka):
    cfg = PlannerConfig(horizon_steps=N, solve_timeout_s=0.0, solver="sqp")
    runs = []
    for _ in range(2):
        hp = HorizonPlanner(furka, cfg)
        x = np.zeros(N_X)
        x[IX_V] = 10.0
        s, vs = 0.0, []
        for _ in range(15):
            ds, rho, sol = hp.solve(s, x, cfg)
            assert sol.limits_used == (cfg.max_iter, None)
            vs.append(sol.v_mps)
            x = sol.states[1].copy()
            s += float(ds[0])
        runs.append(np.array(vs))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_forced_failure_with_max_iter_zero_for_both_solvers():
    for solver in ("sqp", "ipopt"):
        opt = SpeedOptimizer(horizon_steps=N, solver=solver)
        x0 = np.zeros(N_X)
        x0[IX_V] = 25.0
        sol = opt.solve(x0=x0, ds_m=np.full(N, 12.5), curvature_1pm=np.zeros(N + 1), v_max_mps=np.full(N + 1, 30.0),
                        weights=stage_weights("adaptive", c_t=1.0, c_u=0.01, c_ms=1.0),
                        limits=Limits(a_max_mps2=A_MAX, j_max_mps3=3.0, v_min_mps=1.0), max_iter=0)
        assert not sol.success and sol.fallback == "deceleration" and "max_iter=0" in sol.status


def test_infeasible_exact_problem_is_solved_with_the_relaxed_bound():
    """At the acceleration bound with a sharper bend at node 1: no plan keeps it exactly, both relax it."""
    n = 10
    x0 = np.zeros(N_X)
    x0[IX_V], x0[IX_A] = 15.0, 0.0
    rho_b = np.full(n + 1, A_MAX / 15.0**2)  # x0 rides the lateral limit
    rho_b[1:4] *= 1.3  # the next nodes bend harder than the jerk lets the speed drop
    kwargs = dict(ds_m=np.full(n, 7.5), curvature_1pm=rho_b.copy(), v_max_mps=np.full(n + 1, 30.0),
                  curvature_bound_1pm=rho_b, weights=stage_weights("min_time", c_t=1.0, c_u=0.01),
                  limits=Limits(a_max_mps2=A_MAX, j_max_mps3=3.0, v_min_mps=1.0), timeout_s=None)
    sqp = SpeedOptimizer(horizon_steps=n, solver="sqp").solve(x0=x0, **kwargs)
    ipopt = SpeedOptimizer(horizon_steps=n, solver="ipopt").solve(x0=x0, **kwargs)
    for sol in (sqp, ipopt):
        assert sol.success and "relaxed" in sol.status, sol.status
        assert np.all(np.abs(sol.j_mps3) <= 3.0 + 1e-6)
        assert np.all(np.diff(sol.v_mps[:3]) < 0)  # it brakes into the bend as hard as the jerk allows
    np.testing.assert_allclose(sqp.v_mps[:4], ipopt.v_mps[:4], atol=0.05)


def test_external_speed_limit_bounds_the_whole_plan(routes):
    road = routes.road("a1_s_firenze_arezzo_chiusi").slice(0.0, 3000.0)
    cfg = PlannerConfig(horizon_steps=N, solve_timeout_s=0.0)
    hp = HorizonPlanner(road, cfg)
    x = np.zeros(N_X)
    x[IX_V] = 20.0
    _, _, free = hp.solve(0.0, x, cfg)
    assert free.v_mps.max() > 22.0  # without the limit the plan accelerates past it
    hp.set_road(road, cfg)
    _, _, limited = hp.solve(0.0, x, cfg, v_limit_mps=22.0)
    assert limited.success and limited.v_mps.max() <= 22.0 + 1e-6
    # above the limit: the plan brakes as the limits allow and never exceeds what braking reaches
    hp.set_road(road, cfg)
    x[IX_V] = 30.0
    _, _, braking = hp.solve(0.0, x, cfg, v_limit_mps=22.0)
    assert braking.success
    v = braking.v_mps
    reached = int(np.argmax(v <= 22.0 + 1e-6))
    assert v[reached] <= 22.0 + 1e-6 and np.all(np.diff(v[: reached + 1]) < 0)
    assert np.all(v[reached:] <= 22.0 + 1e-6)
    assert np.abs(braking.j_mps3).max() <= cfg.j_max_mps3 + 1e-6
    with pytest.raises(Exception, match="v_limit_mps"):
        hp.solve(0.0, x, cfg, v_limit_mps=-1.0)


def test_iterations_cut_short_add_up_across_ticks(furka):
    """
    After a 1000x jump in C_MS each tick's few iterations start where the last stopped (the published plan
    is a real-time iterate or the fallback meanwhile) until the plan converges to the one a full solve gives.
    """
    low = PlannerConfig(cost="ms", c_ms=0.05, horizon_steps=N, solve_timeout_s=0.0, solver="sqp")
    high = low.replace(c_ms=50.0)
    x0 = np.zeros(N_X)
    x0[IX_V] = 12.0
    window = HorizonPlanner(furka, low).window(0.0, 12.0, low)
    reference = _solve(SpeedOptimizer(horizon_steps=N, solver="sqp"), x0, window, high)
    assert reference.success
    opt = SpeedOptimizer(horizon_steps=N, solver="sqp")
    assert _solve(opt, x0, window, low).success
    for tick in range(15):
        sol = _solve(opt, x0, window, high, max_iter=2, warm_shift=0.0)
        if sol.success and rti.REAL_TIME_ITERATE not in sol.status:
            break
        assert "Maximum_Iterations_Exceeded" in sol.status
        assert sol.fallback == "shifted" or rti.REAL_TIME_ITERATE in sol.status, sol.status
    assert sol.success and "Solve_Succeeded" in sol.status, "2 iterations per tick never reached the plan"
    assert tick > 0  # the limit was binding: the first tick could not converge
    np.testing.assert_allclose(sol.v_mps, reference.v_mps, atol=1e-6)



def test_a_solve_cut_short_is_the_plan_when_the_steps_driven_first_keep_every_limit(furka, monkeypatch):
    """
    Two iterations a tick along the Furka's hairpins: a tick that does not converge uses its iterate (a real-time
    iterate) when its first steps keep the dynamics and the exact acceleration bound, and IPOPT's fallback when not.
    """
    cfg = PlannerConfig(horizon_steps=N, solve_timeout_s=0.0, solver="sqp")
    problems = _problems(furka, cfg, 30)
    _, fg = rti.stage_functions(planner.sickness_params(cfg), 1.0)
    a_max, k_rt = limits_from_config(cfg).a_max_mps2, rti.REAL_TIME_STAGES
    opt = SpeedOptimizer(horizon_steps=N, solver="sqp")
    real_time = []
    for s0, x0, window in problems:
        sol = _solve(opt, x0, window, cfg, max_iter=2)
        if rti.REAL_TIME_ITERATE in sol.status:
            real_time.append((x0, window))
            assert sol.success and sol.solver_used == "sqp" and sol.fallback == "none", sol.status
            ds, rho, rho_b, _ = window
            for k in range(k_rt):  # the first steps: the model's own RK4 step, and a_t^2 + a_n^2 <= a_max^2
                b = np.r_[sol.states[k, IX_V] ** 2, sol.states[k, 1:]]
                nxt = fg(b, sol.j_mps3[k], 0.0, [rho[k], rho[k + 1], rho_b[k], ds[k], 0.0, 1.0],
                         np.zeros(rti.N_W), a_max, cfg.susceptibility)[1]
                np.testing.assert_allclose(np.asarray(nxt).ravel(), np.r_[sol.states[k + 1, IX_V] ** 2,
                                                                          sol.states[k + 1, 1:]], atol=rti.TOL_REAL_TIME)
                v, a_t = sol.states[k + 1, IX_V], sol.states[k + 1, IX_A]
                assert a_t**2 + (v**2 * rho_b[k + 1]) ** 2 <= a_max**2 + rti.TOL_REAL_TIME
                assert abs(sol.j_mps3[k]) <= cfg.j_max_mps3 + 1e-9
    assert len(real_time) >= 5, f"only {len(real_time)} real-time iterates in {len(problems)} ticks"
    # switched off, the same solves cut short go to IPOPT, which cannot finish in 2 iterations either
    monkeypatch.setattr(rti, "REAL_TIME_STAGES", None)
    opt = SpeedOptimizer(horizon_steps=N, solver="sqp")
    off = [_solve(opt, x0, window, cfg, max_iter=2) for _, x0, window in problems]
    assert not any(rti.REAL_TIME_ITERATE in sol.status for sol in off)
    assert all("Solve_Succeeded" in sol.status for sol in off if sol.solver_used == "sqp")


def test_ticks_within_a_step_keep_the_previous_nodes(furka, monkeypatch):
    """With the rule on, a 10 Hz tick a fraction of a step on keeps the nodes ahead, so the warm start lies on them."""
    monkeypatch.setattr(planner, "KEEP_NODES_SHARE", 0.1)
    cfg = PlannerConfig(horizon_steps=N, solve_timeout_s=0.0, solver="sqp")
    hp = HorizonPlanner(furka, cfg)
    x0 = np.zeros(N_X)
    x0[IX_V] = 12.0
    _, _, sol = hp.solve(0.0, x0, cfg)
    old, first = sol.s_m, 0.5 * 12.0

    def nodes(s0):
        ds, _, _, _ = hp.window(s0, 12.0, cfg)
        return s0 + np.concatenate([[0.0], np.cumsum(ds)])

    for s0 in (0.1 * first, 0.6 * first, old[1] - 0.11 * first):
        np.testing.assert_array_equal(nodes(s0)[1:], old[1:])
    # too close to the next node, at it (ideal tracking), or behind the last start: a new grid from s0
    for s0 in (old[1] - 0.09 * first, old[1], -5.0):
        got = nodes(s0)
        assert got[1] - got[0] == pytest.approx(first)
    # ideal tracking builds the same grids as with the rule switched off
    runs = []
    for share in (0.1, np.inf):
        monkeypatch.setattr(planner, "KEEP_NODES_SHARE", share)
        hp, x, s, v = HorizonPlanner(furka, cfg), x0.copy(), 0.0, []
        for _ in range(20):
            ds, _, sol = hp.solve(s, x, cfg)
            x, s = sol.states[1].copy(), s + float(ds[0])
            v.append(sol.v_mps)
        runs.append(np.array(v))
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("ric_alg", [None, 0], ids=["casadi", "classical"])
def test_sqp_converges_itself_when_cruising_at_the_speed_bound(routes, monkeypatch, ric_alg):
    """
    At v_max on a motorway the merit function alone stalled the SQP near the solution (IPOPT took over).

    With the classical recursion an interior point's slacks 1e-11 off their bound did the same until active
    bounds were snapped (``rti._SNAP``).
    """
    monkeypatch.setattr(rti, "EXACT_RIC_ALG", ric_alg)
    monkeypatch.setattr(planner, "KEEP_NODES_SHARE", 0.1)  # the kept nodes, where the stalls were found
    road = routes.road("a16_e_baiano_avellino").slice(0.0, 3000.0)
    cfg = PlannerConfig(solve_timeout_s=0.0, solver="sqp")
    hp = HorizonPlanner(road, cfg)
    x = np.zeros(N_X)
    x[IX_V] = cfg.v_min_mps
    s, used = 0.0, []
    for _ in range(400):   # 10 Hz, each tick 0.1 s on along the plan, as the node
        ds, _, sol = hp.solve(s, x, cfg)
        assert sol.success, sol.status
        used.append(sol.solver_used)
        frac = min(0.1 / float(sol.t_s[1]), 1.0)
        x = sol.states[0] + frac * (sol.states[1] - sol.states[0])
        s += frac * float(ds[0])
    assert x[IX_V] > 0.99 * cfg.v_max_mps   # the last ticks cruise at the bound
    late = [k for k, u in enumerate(used) if u != "sqp" and k >= 10]   # the start from v_min may need IPOPT
    assert late == [], f"IPOPT took over at ticks {late}"


@pytest.mark.slow
@pytest.mark.parametrize("accurate_share, ric_alg", [(rti.ACCURATE_SHARE, None), (rti.ACCURATE_SHARE, 0), (np.inf, None)],
                         ids=["accurate-qp", "accurate-qp-classical", "never-accurate"])
def test_sqp_does_not_stall_at_a_feasible_point(routes, monkeypatch, accurate_share, ric_alg):
    """
    At a feasible iterate the stationarity falls no lower than the QP's own residual.

    At 2 Hz on the first 7 km of the A1, QPs solved within HPIPM's 50 iterations (the square-root recursion,
    CasADi's interface) left the SQP feasible to 1e-13 with a stationarity stuck at 1.2e-5 to 5e-5 (the
    tolerance is 1e-5), and IPOPT took over.  The accurate QP removed those stalls; without it, and on
    CasADi's interface, they are back, which shows the test can fail.  The classical recursion
    (``rti.EXACT_RIC_ALG`` 0) has none either; with 25 HPIPM iterations for its exact QP it had.
    """
    monkeypatch.setattr(rti, "EXACT_RIC_ALG", ric_alg)
    road = routes.road("a1_s_firenze_arezzo_chiusi").slice(0.0, 8000.0)
    cfg = PlannerConfig(solve_timeout_s=0.0, solver="sqp")
    hp = HorizonPlanner(road, cfg)
    sq = hp.optimizer._sqp
    sq.accurate_share = accurate_share
    stalled = []
    solve = sq.solve

    def watched(**kwargs):
        r = solve(**kwargs)
        if not r["ok"] and sq.o_primal[0] <= TOL_PRIMAL and sq.o_stat[0] <= 10 * TOL_STATIONARITY:
            stalled.append(float(sq.o_stat[0]))
        return r

    monkeypatch.setattr(sq, "solve", watched)
    x = np.zeros(N_X)
    x[IX_V] = cfg.v_min_mps
    s = 0.0
    while s < 7200.0:   # ideal tracking at 2 Hz, as `plan`; the stalls were at 6772 m and 7140 m
        ds, _, sol = hp.solve(s, x, cfg)
        assert sol.success, sol.status
        x, s = sol.states[1].copy(), s + float(ds[0])
    if accurate_share == rti.ACCURATE_SHARE:
        assert stalled == []
    else:
        assert len(stalled) >= 1


def _linearised(furka):
    """
    An SQP solver linearised at the warm start of a Furka hairpin problem, with multipliers.

    The problem is solved once, then again with a budget of 0 QPs, which stops the SQP at its first
    linearisation.
    """
    cfg, x0, window = _hairpin_problem(furka)
    opt = SpeedOptimizer(horizon_steps=N, solver="sqp")
    assert _solve(opt, x0, window, cfg).success
    opt._sqp.max_qp = 0
    _solve(opt, x0, window, cfg, max_iter=1)
    return opt._sqp


def _dense(sp, nz) -> np.ndarray:
    import casadi as ca

    return np.array(ca.DM(sp, nz))


def _on_the_dynamics(sq, rng) -> np.ndarray:
    """A random step d that satisfies the linearised dynamics (jerks and slacks free, states rolled forward)."""
    J = _dense(sq.Jsp, sq.o_jnz)
    d = np.zeros(sq.nz)
    d[sq.ij] = rng.normal(size=sq.ij.size)
    d[sq.isg] = rng.uniform(size=sq.isg.size)
    for k in range(sq.n):  # gap_k = g + J d = 0 with the -I of x_{k+1} not yet counted (d[x_{k+1}] is 0)
        d[sq.ix[k]] = sq.o_g[sq.rg[k]] + J[sq.rg[k]] @ d
    return d


def test_convexified_qp_is_the_exact_one_on_the_dynamics(furka):
    # Without projection (floor -inf) the convexification only moves curvature between stages through the
    # linearised dynamics: on every step that satisfies them, the QP's objective changes by one constant.
    sq = _linearised(furka)
    assert sq._convexify(-np.inf, 1e-6) == 0
    H, Hc = _dense(sq.Hsp, sq.o_hnz), _dense(sq.Hsp, sq.c_hnz)
    assert not np.allclose(H, Hc)
    rng = np.random.default_rng(3)
    shifts = []
    for _ in range(4):
        d = _on_the_dynamics(sq, rng)
        gap = sq.o_g[sq.rg] + (_dense(sq.Jsp, sq.o_jnz) @ d)[sq.rg]
        assert np.max(np.abs(gap)) < 1e-9
        q = 0.5 * d @ H @ d + sq.o_grad @ d
        qc = 0.5 * d @ Hc @ d + sq.c_grad @ d
        shifts.append(qc - q)
    assert np.ptp(shifts) < 1e-7 * max(1.0, np.max(np.abs(shifts)))


def test_convexified_stage_blocks_are_positive_definite(furka):
    sq = _linearised(furka)
    H = _dense(sq.Hsp, sq.o_hnz)
    from ms_speed_planner.core.rti import CONVEX_DELTA, CONVEX_FLOOR, N_XS, QP_TOL

    projected = sq._convexify(CONVEX_FLOOR, CONVEX_DELTA)
    Hc = _dense(sq.Hsp, sq.c_hnz)
    exact_min, convex_min = [], []
    for k in range(sq.n + 1):
        cols = sq.col[k, : N_XS + 1]
        cols = cols[cols >= 0]  # states and jerk (the slack has no curvature)
        exact_min.append(np.linalg.eigvalsh(H[np.ix_(cols, cols)]).min())
        convex_min.append(np.linalg.eigvalsh(Hc[np.ix_(cols, cols)]).min())
    # a hairpin with its multipliers: every stage block but the first is indefinite, the reduced Hessian is not
    assert max(exact_min[1:]) < 0.0 and projected == 0
    assert min(convex_min) > 0.0
    buf, evaluate = sq._steps[True, False]
    evaluate()
    assert buf.ret() == 0 and sq.o_qpres[0] <= QP_TOL and sq.o_curv[0] > 0.0


def test_convexified_qp_gives_the_exact_step_and_multipliers_of_a_convex_qp(furka):
    # Made convex by a large multiple of the identity, the QP is solved once as it is and once convexified
    # without projection: the same step, and the convexified gap multipliers turned back into the exact ones.
    from ms_speed_planner.core.rti import QP_TOL

    sq = _linearised(furka)
    sq.o_hnz[sq.reg_diag > 0] += 10.0
    sq.b_reg[0] = 0.0
    exact_buf, exact_step = sq._steps[False, False]
    exact_step()
    assert exact_buf.ret() == 0 and sq.o_qpres[0] <= QP_TOL
    d, lam, lam_x = sq.o_d.copy(), sq.o_lam_a.copy(), sq.o_lam_x.copy()
    assert sq._convexify(-np.inf, 1e-6) == 0
    buf, evaluate = sq._steps[True, False]
    evaluate()
    assert buf.ret() == 0 and sq.o_qpres[0] <= QP_TOL
    assert np.max(np.abs(sq.o_lam_a[sq.rg] - lam[sq.rg])) > 1e-3  # the convexified QP's own multipliers differ
    sq._unconvexify_duals()
    np.testing.assert_allclose(sq.o_d, d, atol=1e-6)
    np.testing.assert_allclose(sq.o_lam_a, lam, atol=1e-5 * max(1.0, np.max(np.abs(lam))))
    np.testing.assert_allclose(sq.o_lam_x, lam_x, atol=1e-5 * max(1.0, np.max(np.abs(lam_x))))


# --- HPIPM through its C API (core/hpipm.py) against CasADi's own interface, and the classical Riccati recursion

def _run(sq: rti.SqpSolver, key) -> dict:
    """Solve the QP of the solver's current linearisation with one of its steps; return its outputs."""
    buf, evaluate = sq._steps[key]
    evaluate()
    return {"ret": buf.ret(), "qpres": float(sq.o_qpres[0]), "curv": float(sq.o_curv[0]), "gd": float(sq.o_gd[0]),
            "d": sq.o_d.copy(), "lam_a": sq.o_lam_a.copy(), "lam_x": sq.o_lam_x.copy()}


def _casadi_exact(sq: rti.SqpSolver):
    """CasADi's step with the exact Hessian (conic "hpipm", the square-root recursion)."""
    import casadi as ca

    return sq._bind(sq._step_function(sq.qp, ca.DM(sq.eq.astype(float))),
                    [sq.o_g, sq.o_grad, sq.o_jnz, sq.o_hnz, sq.b_dlb, sq.b_dub, sq.b_reg],
                    [sq.o_gd, sq.o_qpres, sq.o_d, sq.o_lam_a, sq.o_lam_x, sq.o_curv])


def test_the_c_binding_gives_casadis_solution_and_multipliers(furka):
    """
    On a positive definite QP (a hairpin linearisation, convexified) the binding agrees with CasADi's interface.

    The binding reads set_all's arguments by the ABI of casadi 3.8.2's HPIPM; a changed ABI fails here.
    """
    sq = _linearised(furka)
    assert sq._convexify(rti.CONVEX_FLOOR, rti.CONVEX_DELTA) >= 0
    ref = _run(sq, (True, False))  # CasADi's conic on the convexified QP
    assert ref["ret"] == 0 and ref["qpres"] <= rti.QP_TOL
    sq.o_hnz[:], sq.o_grad[:], sq.b_reg[0] = sq.c_hnz, sq.c_grad, 0.0
    for ric_alg in (1, 0):
        step = rti._RiccatiStep(sq, dict(rti.HPIPM_OPTIONS), ric_alg)
        step.run()
        assert step.ret() == 0
        assert sq.o_qpres[0] <= 1e-6  # the binding's solution keeps the QP's first-order conditions
        np.testing.assert_allclose(sq.o_d, ref["d"], atol=1e-5)
        np.testing.assert_allclose(sq.o_lam_a, ref["lam_a"], atol=1e-4 * max(1.0, np.abs(ref["lam_a"]).max()))
        np.testing.assert_allclose(sq.o_lam_x, ref["lam_x"], atol=1e-4 * max(1.0, np.abs(ref["lam_x"]).max()))


@pytest.mark.slow
def test_the_classical_recursion_solves_exact_qps_that_the_square_root_one_fails(furka):
    """
    Along the Furka's hairpins the exact-Hessian QP at each tick's warm start: the classical Riccati recursion solves
    (by the SQP's own check of the solution) every QP the square-root one does, and some it does not.
    """
    cfg = PlannerConfig(solve_timeout_s=0.0, solver="sqp")  # the default horizon of 40 steps
    opt = SpeedOptimizer(horizon_steps=cfg.horizon_steps, solver="sqp")
    sq = opt._sqp
    casadi_step = _casadi_exact(sq)
    classical = rti._RiccatiStep(sq, dict(rti.HPIPM_OPTIONS), 0)

    def passed(step):
        buf, evaluate = step
        evaluate()
        return (buf.ret() == 0 and np.isfinite(sq.o_qpres[0]) and sq.o_qpres[0] <= rti.QP_TOL
                and sq.o_curv[0] >= 0.0)

    square_root_ok, classical_ok = [], []
    for _, x0, window in _problems(furka, cfg, 60):
        sq.max_qp = 0  # linearise at the warm start, take no step
        _solve(opt, x0, window, cfg, max_iter=1)
        sq.b_reg[0] = 0.0
        square_root_ok.append(passed(casadi_step))
        classical_ok.append(passed((classical, classical.run)))
        sq.max_qp = rti.SQP_MAX_QP
        assert _solve(opt, x0, window, cfg).success
    square_root_ok, classical_ok = np.array(square_root_ok), np.array(classical_ok)
    assert np.all(classical_ok[square_root_ok])
    assert classical_ok.sum() > square_root_ok.sum(), (classical_ok.sum(), square_root_ok.sum())


def test_a_bound_beyond_1e8_counts_as_none():
    """A one-stage QP min (u - 3)^2 with u <= inf solves to u = 3; with u <= 1 to the bound, multiplier 4."""
    for ub, u_star, lam in ((np.inf, 3.0, 0.0), (1.0, 1.0, 4.0)):
        qp = RiccatiQp([0, 0], [1, 0], [0, 0], [[], []], [[0], []], options=dict(rti.HPIPM_OPTIONS))
        qp.field("R")[:] = 2.0
        qp.field("r")[:] = -6.0
        qp.field("lbu")[:], qp.field("ubu")[:] = -np.inf, ub
        status, _ = qp.solve()
        assert status == 0
        assert qp.field("u")[0] == pytest.approx(u_star, abs=1e-6)
        assert qp.field("lam_ub")[0] == pytest.approx(lam, abs=1e-5)


def test_an_unknown_hpipm_option_is_named():
    with pytest.raises(SolverError, match="'ric_alg'"):
        RiccatiQp([0, 0], [1, 0], [0, 0], [[], []], [[0], []], options={"mode": "speed", "ric_alg": 0})
