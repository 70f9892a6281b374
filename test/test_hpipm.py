"""HPIPM through its C API (core/hpipm.py) against CasADi's own HPIPM interface, and the classical Riccati recursion."""

from __future__ import annotations

import numpy as np
import pytest

from ms_speed_planner.config import PlannerConfig
from ms_speed_planner.core import rti
from ms_speed_planner.core.hpipm import RiccatiQp
from ms_speed_planner.core.ocp import SpeedOptimizer
from ms_speed_planner.errors import SolverError

from test_ocp import _linearised, _problems, _solve


@pytest.fixture(scope="module")
def furka(routes):
    """2 km of the Furka's hairpins (as test_ocp's)."""
    return routes.road("alps_furka_pass_west").slice(1500.0, 3500.0)


def _run(sq: rti.SqpSolver, key) -> dict:
    """Solve the QP of the solver's current linearisation with one of its steps; return its outputs."""
    buf, evaluate = sq._steps[key]
    evaluate()
    return {"ret": buf.ret(), "qpres": float(sq.o_qpres[0]), "curv": float(sq.o_curv[0]), "gd": float(sq.o_gd[0]),
            "d": sq.o_d.copy(), "lam_a": sq.o_lam_a.copy(), "lam_x": sq.o_lam_x.copy()}


def _casadi_exact(sq: rti.SqpSolver):
    """CasADi's step with the exact Hessian (conic "hpipm", the square-root recursion)."""
    return sq._bind(sq._step_function(sq.qp, __import__("casadi").DM(sq.eq.astype(float))),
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
