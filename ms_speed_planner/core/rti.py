"""
SQP with a structure-exploiting QP (HPIPM) for the spatial NMPC (docs/performance.md, "Solver").

The same optimal-control problem as :mod:`ms_speed_planner.core.ocp` (same
dynamics, common stage cost (core/cost.py), bounds and acceleration-bound slack), written
stage by stage for HPIPM's Riccati recursion:

- stage 0: the jerk j_0 (the initial state is a parameter, not a variable);
- stage k = 1..N-1: the state x_k, the jerk j_k and the slack sigma_k of the
  acceleration bound at node k;
- stage N: x_N and sigma_N (an empty stage N+1 carries HPIPM's last gap).

Each node has its own L1-penalised slack (weight :data:`ocp.SLACK_WEIGHT`, far
above any multiplier), so the QP is feasible whenever the grid has moved under
a plan that rode the acceleration bound; with the exact problem feasible the
slacks are 0 and the solution is the exact one.

Each iteration linearises the problem at the current point (exact Hessian of
the Lagrangian), solves one QP with HPIPM and takes a step on the L1 merit
function.  The QP with the exact Hessian goes to HPIPM's classical Riccati
recursion through its C API (:mod:`ms_speed_planner.core.hpipm`,
:data:`EXACT_RIC_ALG`), the convexified one through CasADi's
``conic("hpipm")``.
When HPIPM fails on that QP or returns a saddle point, the QP is
convexified stage by stage (:meth:`SqpSolver._convexify`) and solved again;
after :data:`KEEP_FALLBACK_HESSIAN_AFTER` such iterations in a row, the
solve stays at the Hessian that worked.  While the last convexification
raised no eigenvalue (where the convexified QP is the exact one rewritten),
the convexified QP goes first.
At a feasible iterate whose last QP was not solved well below the
stationarity tolerance, the QP gets more HPIPM iterations (the accurate QP).
A point is accepted when it satisfies the first-order conditions (primal
infeasibility and stationarity within :data:`TOL_PRIMAL` and
:data:`TOL_STATIONARITY`).  Warm-started from the previous plan, one QP per
tick usually suffices (a real-time iteration whose step was checked).  When
it does not converge within its iterations (:data:`SQP_MAX_ITER`) or its QP
calls (:data:`SQP_MAX_QP`), :class:`SqpSolver` reports failure and how many
leading steps of its iterate keep the limits; the caller uses the iterate when
the steps driven before the next tick do (a real-time iterate,
:data:`REAL_TIME_STAGES`) and falls back to IPOPT otherwise.

The per-stage functions (value, Jacobian and Lagrangian Hessian of one stage)
are compiled to C once per machine and cached (:func:`compiled_stage_functions`);
without a C compiler the same functions run in CasADi's virtual machine.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import casadi as ca
import numpy as np
import scipy.sparse

from ms_speed_planner.core import blasfeo
from ms_speed_planner.core.hpipm import RiccatiQp
from ms_speed_planner.core import sickness as ms
from ms_speed_planner.core.cost import WEIGHT_NAMES, stage_cost

N_XS = 2 + ms.N_STATES  # v (as b = v^2), a_t, UniPG states
IX_B, IX_A, IX_MSI = 0, 1, 2 + ms.MSI_INDEX
N_W = len(WEIGHT_NAMES)
"""Shared weights of the stage cost (:data:`ms_speed_planner.core.cost.WEIGHT_NAMES`)."""
N_STAGE_PAR = 6
"""Per-stage parameters: rho_k, rho_{k+1}, |rho| bound at k, ds_k, trapezoid node weight, gap present (1/0)."""
TOL_PRIMAL = 1e-6
"""Largest accepted dynamics residual and acceleration-bound excess (as IPOPT's constr_viol_tol)."""
TOL_STATIONARITY = 1e-5
"""Largest accepted gradient of the Lagrangian (infinity norm; IPOPT's tol is 1e-5 too)."""
QP_TOL = 1e-4
"""Largest accepted KKT residual of a QP solution (HPIPM's own status is not visible inside the step)."""
SQP_MAX_ITER = 6
"""Iterations of one SQP solve before it gives up (the caller then uses its iterate or runs IPOPT)."""
SQP_MAX_QP = 8
"""QP calls of one SQP solve, regularisation retries included, before it gives up (docs/performance.md)."""
REAL_TIME_STAGES: int | None = 2
"""
A solve cut short by its budget whose first this-many steps keep the exact constraints is a real-time iterate.

Such an iterate is used as the tick's plan instead of handing the tick to
IPOPT (Diehl's real-time iteration: the next tick goes on from it).  Its
first steps, which the vehicle drives until the next tick and one more, keep
the dynamics and the exact acceleration bound within :data:`TOL_REAL_TIME`
(no slack); further out it is not yet a plan.  None: off, every solve cut short
goes to IPOPT (docs/performance.md, "Real-time iterates").
"""
TOL_REAL_TIME = 1e-4
"""
Largest dynamics gap and exact acceleration-bound excess of a real-time iterate's leading steps.

A hundred times :data:`TOL_PRIMAL`: a speed error below 5e-5 m/s at v_min,
1e-4 m/s^2 in acceleration, 1e-4 pt of MSI; IPOPT's own acceptable
constraint violation is 1e-2 (docs/performance.md, "A real-time tolerance").
"""
REAL_TIME_ITERATE = "a real-time iterate"
"""Marks the status of a solve whose plan is a real-time iterate (:data:`REAL_TIME_STAGES`)."""
KEEP_FALLBACK_HESSIAN_AFTER = 2
"""After this many iterations in a row whose exact-Hessian QP failed, a solve stays at the Hessian that
worked (docs/performance.md, "The sticky Hessian"); until then each iteration tries the exact one
first."""
CONVEXIFIED = None
"""Marks the convexified Hessian (:meth:`SqpSolver._convexify`) in :data:`QP_HESSIANS`."""
QP_HESSIANS = (0.0, CONVEXIFIED, 1e-2, 1.0)
"""
Hessians of the QP, tried in turn while HPIPM fails or returns a saddle point.

A number is a multiple of the identity added to the exact Hessian (0.0: the
exact one); :data:`CONVEXIFIED` is the convexified one.  The next iteration
starts one entry lower.
"""
IDENTITY_ONLY = (0.0, 1e-6, 1e-4, 1e-2, 1.0)
"""The sequence before the convexification (2026-12-20), for A/B runs (``bench_solvers.py --hessians identity``)."""
CONVEX_FLOOR = 1e-4
"""Smallest curvature of a stage block whose jerk the convexification finds not positive (its eigenvalues are raised to it)."""
CONVEX_DELTA = 1e-6
"""Curvature each stage keeps on its states in the convexification (delta I; 1e-4 sent twice as many ticks to IPOPT)."""
REG_WEIGHT = np.ones(N_XS + 2)
"""Weight of the regularisation per stage variable (x, j, sigma); tried: controls only, b scaled down (docs/performance.md)."""
HPIPM_OPTIONS = {"mode": "speed", "iter_max": 50, "mu0": 1e2, "res_m_max": 1e-6}
"""HPIPM's options: its initial barrier and complementarity tolerance cut its iterations by about a third on passes (docs/performance.md)."""
HPIPM_EXACT_ITER_MAX = 25
"""
HPIPM's iteration limit in the QP with the Lagrangian's own Hessian, exact or regularised, on the square-root recursion.

Its other options are :data:`HPIPM_OPTIONS`.  There an indefinite QP runs to
this limit before the convexified QP takes over, and 25 halved that cost
(docs/performance.md, "A real-time tolerance").  The classical recursion
(:data:`EXACT_RIC_ALG` 0) keeps :data:`HPIPM_OPTIONS`' 50: few of its QPs
fail, and with 25 the A1's SQP stalled at feasible points ("HPIPM's classical
Riccati recursion").
"""
EXACT_RIC_ALG: int | None = 0
"""
HPIPM's Riccati recursion for the QP with the Lagrangian's own Hessian: 0 classical, 1 square root, None CasADi's interface.

The SQP's exact Hessian is indefinite in every stage block; the square-root
recursion (the only one CasADi's ``conic("hpipm")`` reaches) needs each
stage block with its cost-to-go positive definite, the classical one only
the reduced Hessian (:mod:`ms_speed_planner.core.hpipm`).  0 and 1 go through
HPIPM's C API.  The classical recursion solves most exact QPs that the
square-root one fails and halved the ticks at the QP budget on the Splügen
(docs/performance.md, "HPIPM's classical Riccati recursion").  The
convexified QP's blocks are positive definite, and it stays with CasADi's
interface.
"""
HPIPM_ACCURATE_ITER_MAX = 200
"""
HPIPM's iteration limit in the accurate QP (its other options are :data:`HPIPM_OPTIONS`).

At a feasible iterate the SQP's stationarity can fall no lower than the QP's
own KKT residual; 50 HPIPM iterations leave some QPs at 1e-5 to 1e-4, and
the SQP stalls there (docs/performance.md, "The accurate QP").
"""
ACCURATE_SHARE = 0.5
"""The accurate QP is used at a feasible iterate whose last QP left a residual above this share of :data:`TOL_STATIONARITY`."""
COMPILE_TIMEOUT_S = 120.0

_compile_lock = threading.Lock()
_DEBUG = bool(os.environ.get("MS_SQP_DEBUG"))


def stage_functions(params: ms.SicknessParams, slack_weight: float) -> tuple[ca.Function, ca.Function]:
    """
    Return the per-stage CasADi SX functions ``(stage_all, stage_fg)``.

    Inputs of both: x[8] (b, a_t, UniPG), j, sigma, stage parameters[6], shared
    parameters (w[N_W], a_max, P); ``stage_all`` also takes the gap multipliers
    lam[8] and the acceleration multiplier mu.  Outputs of ``stage_fg``: stage
    cost, RK4 end state F(x, j), acceleration-bound value (<= 0 is feasible).
    ``stage_all`` adds the gradient of the cost, the Jacobian of F and of the
    acceleration bound with respect to (x, j, sigma), and the Hessian of
    cost + lam'F + mu*acc (10 x 10, dense).
    """
    ms_dyn = ms.casadi_space_dynamics(params)
    x, j, sig = ca.SX.sym("x", N_XS), ca.SX.sym("j"), ca.SX.sym("sigma")
    sp = ca.SX.sym("sp", N_STAGE_PAR)
    w, a_max, p_sus = ca.SX.sym("w", N_W), ca.SX.sym("a_max"), ca.SX.sym("P")
    rho_k, rho_k1, rho_c, ds, c_node = sp[0], sp[1], sp[2], sp[3], sp[4]
    xx, jj, rr = ca.SX.sym("xx", N_XS), ca.SX.sym("jj"), ca.SX.sym("rr")

    def deriv(state, jerk, rho):
        b, a_t = state[IX_B], state[IX_A]
        v = ca.sqrt(ca.fmax(b, 1e-2))  # RK4 stages may step below the node bound b >= v_min^2
        dms, _ = ms_dyn(state[2:], a_t, b * rho, v, p_sus)
        return ca.vertcat(2.0 * a_t, jerk / v, dms)

    f = ca.Function("f", [xx, jj, rr, p_sus], [deriv(xx, jj, rr)])
    rho_mid = 0.5 * (rho_k + rho_k1)
    k1 = f(x, j, rho_k, p_sus)
    k2 = f(x + ds / 2 * k1, j, rho_mid, p_sus)
    k3 = f(x + ds / 2 * k2, j, rho_mid, p_sus)
    k4 = f(x + ds * k3, j, rho_k1, p_sus)
    x_next = x + ds / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    b, a_t = x[IX_B], x[IX_A]
    v = ca.sqrt(ca.fmax(b, 1e-2))
    h = ms.conflict_from_state(x[2:], params)
    # trapezoid in s for the state terms (node weight c_node), the jerk over the step
    cost = (c_node * stage_cost(w, v, 0.0, a_t, b * rho_k, h, x[IX_MSI]) + ds * w[1] * j**2
            + slack_weight * sig)
    acc = a_t**2 + (b * rho_c) ** 2 - a_max**2 - sig
    y = ca.vertcat(x, j, sig)
    lam, mu = ca.SX.sym("lam", N_XS), ca.SX.sym("mu")
    lag = cost + ca.dot(lam, x_next) + mu * acc
    hess = ca.densify(ca.hessian(lag, y)[0])
    inputs = [x, j, sig, sp, w, a_max, p_sus]
    fg = ca.Function("ms_stage_fg", inputs, [cost, x_next, acc])
    full = ca.Function("ms_stage_all", inputs + [lam, mu],
                       [cost, x_next, acc, ca.densify(ca.gradient(cost, y)), ca.densify(ca.jacobian(x_next, y)),
                        ca.densify(ca.gradient(acc, y)), hess])
    return full, fg


def sweep_function(n: int, delta: float) -> ca.Function:
    """
    The convexification's backward sweep (:meth:`SqpSolver._convexify`) without its projection, folded over ``n`` stages.

    One step maps (moved, W_k, BA_k, gap_k) to (moved', w_k, kept_k, dgrad_k, pivot_k): the stage block
    w_k = W_k + BA_k' moved BA_k over (x_k, j_k), its gradient change gap_k' moved BA_k, the jerk's
    curvature w_k[j, j] (the pivot; a projection is needed where it falls below the floor), the state
    curvature the stage keeps, S R^-1 S' + delta I, and what moves on, w_k[x, x] - kept_k.  Stages run
    from n-1 down to 0 as the columns of the stacked inputs.
    """
    moved = ca.SX.sym("moved", N_XS, N_XS)
    w_in = ca.SX.sym("w", N_XS + 1, N_XS + 1)
    ba = ca.SX.sym("ba", N_XS, N_XS + 1)
    gap = ca.SX.sym("gap", N_XS)
    mba = moved @ ba
    w = w_in + ba.T @ mba
    pivot = w[N_XS, N_XS]
    s_ = w[N_XS, :N_XS]
    kept = s_.T @ (s_ / pivot) + delta * ca.SX.eye(N_XS)
    step = ca.Function("ms_sweep_step", [moved, w_in, ba, gap],
                       [w[:N_XS, :N_XS] - kept, w, kept, gap.T @ mba, pivot])
    return step.mapaccum("ms_sweep", n)


def _cache_dir() -> Path:
    base = os.environ.get("MS_SPEED_PLANNER_CACHE") or os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "ms_speed_planner"


def compiled_stage_functions(funcs: list[ca.Function]) -> tuple[list[ca.Function], str]:
    """
    Return ``funcs`` compiled to C (cached in ~/.cache/ms_speed_planner by the hash of the code), and how.

    The second item is ``"compiled"``, ``"cached"`` or, when no C compiler is
    available or compiling fails, ``"virtual machine: <reason>"`` with the
    functions returned as given.  Set ``MS_SPEED_PLANNER_NO_COMPILE=1`` to skip.
    """
    if os.environ.get("MS_SPEED_PLANNER_NO_COMPILE"):
        return funcs, "virtual machine: MS_SPEED_PLANNER_NO_COMPILE is set"
    cc = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if cc is None:
        return funcs, "virtual machine: no C compiler"
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator("ms_stage.c", {"with_header": False})
        for fn in funcs:
            gen.add(fn)
        gen.generate(tmp + os.sep)
        source = Path(tmp, "ms_stage.c").read_text()
    digest = hashlib.sha256((source + ca.__version__).encode()).hexdigest()[:16]
    cache = _cache_dir()
    lib = cache / f"ms_stage_{digest}.so"
    how = "cached"
    with _compile_lock:
        if not lib.is_file():
            how = "compiled"
            try:
                cache.mkdir(parents=True, exist_ok=True)
                with tempfile.TemporaryDirectory(dir=cache) as tmp:
                    src = Path(tmp, "ms_stage.c")
                    src.write_text(source)
                    out = Path(tmp, lib.name)
                    subprocess.run([cc, "-O2", "-fPIC", "-shared", str(src), "-o", str(out), "-lm"], check=True,
                                   capture_output=True, timeout=COMPILE_TIMEOUT_S)
                    os.replace(out, lib)  # atomic: a concurrent build of the same code writes the same file
            except (OSError, subprocess.SubprocessError) as exc:
                return funcs, f"virtual machine: compiling failed ({type(exc).__name__})"
    try:
        return [ca.external(fn.name(), str(lib)) for fn in funcs], how
    except RuntimeError as exc:
        return funcs, f"virtual machine: loading {lib.name} failed ({exc})"


class SqpSolver:
    """
    The stage-structured SQP (see the module docstring); one instance per horizon length.

    One SQP iteration is two CasADi functions: the linearisation (the mapped
    stage functions and the first-order conditions at the current point) and
    the step (the assembly of the QP, the HPIPM solve and the check of its
    solution).  They and the line search's merit
    function run on preallocated numpy buffers (:meth:`casadi.Function.buffer`),
    so no argument is converted between Python and CasADi.

    Parameters
    ----------
    n : int
        Horizon steps N.
    params : SicknessParams
        UniPG parameters.
    slack_weight : float
        L1 weight of each node's acceleration-bound slack.
    compile : bool
        Compile the stage functions to C (cached); False runs them in CasADi's VM.
    hpipm_options : dict, optional
        HPIPM's options (default :data:`HPIPM_OPTIONS`); the QP with the exact
        or regularised Hessian takes them with ``iter_max``
        :data:`HPIPM_EXACT_ITER_MAX`, the accurate QP with
        :data:`HPIPM_ACCURATE_ITER_MAX`.

    Attributes
    ----------
    max_qp : int
        QP calls a solve may make (default :data:`SQP_MAX_QP`).
    hessians : tuple
        The QP's Hessians tried in turn (default :data:`QP_HESSIANS`).
    accurate_share : float
        At a feasible iterate whose last QP left a KKT residual above this
        share of :data:`TOL_STATIONARITY`, the next QP is solved by the
        accurate HPIPM (default :data:`ACCURATE_SHARE`; ``inf``: never).
    """

    def __init__(self, n: int, params: ms.SicknessParams, slack_weight: float, *, compile: bool = True,
                 hpipm_options: dict | None = None) -> None:
        self.n = n
        self.max_qp = SQP_MAX_QP
        self.hessians = QP_HESSIANS
        full, fg = stage_functions(params, slack_weight)
        sweep = sweep_function(n, CONVEX_DELTA)
        self.backend = "virtual machine"
        if compile:
            (full, fg, sweep), self.backend = compiled_stage_functions([full, fg, sweep])
        ns = N_XS + 2  # stage columns: x, j, sigma
        # variable layout: stage 0 = [j0]; stage k = [x_k, j_k, sigma_k]; stage N = [x_N, sigma_N]
        nx = [0] + [N_XS] * n
        nu = [1] + [2] * (n - 1) + [1]
        ng = [0] + [1] * n
        self.nz = sum(nx) + sum(nu)
        off = 0
        self.col = np.full((n + 1, ns), -1)  # column of (x, j, sigma) of each stage in z, -1: not a variable
        for k in range(n + 1):
            if k > 0:
                self.col[k, :N_XS] = np.arange(off, off + N_XS)
                off += N_XS
            if k < n:
                self.col[k, N_XS] = off
                off += 1
            if k > 0:
                self.col[k, N_XS + 1] = off
                off += 1
        self.ix = self.col[1:, :N_XS]  # (n, 8)
        self.ij = self.col[:n, N_XS]
        self.isg = self.col[1:, N_XS + 1]
        # constraint rows [gap0, gap1, acc1, ..., gap_{n-1}, acc_{n-1}, acc_n] (the order of ocp.py's NLP)
        rows_gap, rows_acc, r = [], [], 0
        for k in range(n + 1):
            if k < n:
                rows_gap.append(np.arange(r, r + N_XS))
                r += N_XS
            if k > 0:
                rows_acc.append(r)
                r += 1
        self.ng = r
        self.rg = np.array(rows_gap)  # (n, 8)
        self.ra = np.array(rows_acc)  # (n,)
        self.eq = np.zeros(r, bool)
        self.eq[self.rg.ravel()] = True
        # QP sparsity: Hessian block-diagonal per stage; Jacobian of the gaps (with -I on x_{k+1}) and bounds.
        # Sources index the column-major vec() of the mapped stage outputs: gc (10, n+1), jx (8, 10(n+1)),
        # ga (10, n+1), hs (10, 10(n+1)).
        hr, hc, hsrc, hkab = [], [], [], []
        for k in range(n + 1):
            for a in range(ns):
                for b_ in range(ns):
                    if self.col[k, a] >= 0 and self.col[k, b_] >= 0:
                        hr.append(self.col[k, a])
                        hc.append(self.col[k, b_])
                        hsrc.append((k * ns + b_) * ns + a)
                        hkab.append((k, a, b_))
        self.Hsp = ca.Sparsity.triplet(self.nz, self.nz, hr, hc)
        order = self._ccs_order(hr, hc, self.Hsp)
        hsrc = np.array(hsrc)[order]
        # position in the Hessian's nonzeros of entry (a, b) of stage k's block (-1: not a variable)
        self._hpos = np.full((n + 1, ns, ns), -1)
        hk, ha, hb = np.array(hkab)[order].T
        self._hpos[hk, ha, hb] = np.arange(len(order))
        n_jx = N_XS * ns * (n + 1)
        jr, jc, jsrc, jkia = [], [], [], []  # jsrc == -1: the -I of x_{k+1}
        for k in range(n):
            for i in range(N_XS):
                for a in range(ns):
                    if self.col[k, a] >= 0:
                        jr.append(self.rg[k, i])
                        jc.append(self.col[k, a])
                        jsrc.append((k * ns + a) * N_XS + i)
                        jkia.append((k, i, a))
                jr.append(self.rg[k, i])
                jc.append(self.col[k + 1, i])
                jsrc.append(-1)
                jkia.append((-1, 0, 0))
        for k in range(1, n + 1):  # acc_k depends on b_k, a_k, sigma_k
            for a in (IX_B, IX_A, N_XS + 1):
                jr.append(self.ra[k - 1])
                jc.append(self.col[k, a])
                jsrc.append(n_jx + k * ns + a)
        self.Jsp = ca.Sparsity.triplet(self.ng, self.nz, jr, jc)
        order = self._ccs_order(jr, jc, self.Jsp)
        jsrc = np.array(jsrc)[order]
        # position in the Jacobian's nonzeros of d gap_k[i] / d (stage k variable a)
        self._jpos = np.full((n, N_XS, ns), -1)
        jk, ji, ja = np.array(jkia + [(-1, 0, 0)] * (len(jr) - len(jkia)))[order].T
        dyn = jk >= 0
        self._jpos[jk[dyn], ji[dyn], ja[dyn]] = np.nonzero(dyn)[0]
        valid = self.col >= 0
        gsrc = np.empty(self.nz, int)
        gsrc[self.col[valid]] = (np.arange(n + 1)[:, None] * ns + np.arange(ns)[None, :])[valid]
        # the regularisation added to the Hessian's nonzeros per unit of reg: REG_WEIGHT on the diagonal
        hrow = np.array(self.Hsp.row())
        self.reg_diag = ((np.array(self.Hsp.get_col()) == hrow) * REG_WEIGHT[self._kind_of(hrow)]).astype(float)
        hpipm = hpipm_options or HPIPM_OPTIONS
        opts = {"N": n + 1, "nx": nx + [0], "nu": nu + [0], "ng": ng + [0], "error_on_fail": False, "hpipm": hpipm}
        blasfeo.select()  # before HPIPM is loaded: it binds to the first BLASFEO in the process
        self.qp = ca.conic("ms_qp", "hpipm", {"h": self.Hsp, "a": self.Jsp}, opts)
        self.qp_accurate = ca.conic("ms_qp_accurate", "hpipm", {"h": self.Hsp, "a": self.Jsp},
                                    {**opts, "hpipm": {**hpipm, "iter_max": HPIPM_ACCURATE_ITER_MAX}})
        self.accurate_share = ACCURATE_SHARE
        self.lbg = np.where(self.eq, 0.0, -np.inf)
        self.ubg = np.zeros(self.ng)

        # --- the linearisation (evaluation and first-order conditions), then the QP of a step (_step_function)
        X, jv, sv = ca.MX.sym("X", N_XS, n + 1), ca.MX.sym("j", 1, n + 1), ca.MX.sym("s", 1, n + 1)
        spar = ca.MX.sym("spar", N_STAGE_PAR, n + 1)
        w, amax, psus = ca.MX.sym("w", N_W), ca.MX.sym("a_max"), ca.MX.sym("P")
        lam_g, lam_z = ca.MX.sym("lam_g", self.ng), ca.MX.sym("lam_z", self.nz)
        lam_st = ca.horzcat(ca.reshape(lam_g[self.rg.T.ravel(order="F").tolist()], N_XS, n), ca.MX.zeros(N_XS, 1))
        mu_st = ca.horzcat(ca.MX.zeros(1, 1), lam_g[self.ra.tolist()].T)
        shared = [w, amax, psus]
        cost, xn, acc, gc, jx, ga, hs = full.map(n + 1, "serial")(X, jv, sv, spar, *shared, lam_st, mu_st)
        f = ca.sum2(cost)
        g = self._constraints(X, xn, acc)
        grad = ca.vec(gc)[gsrc.tolist()]
        jall = ca.vertcat(ca.vec(jx), ca.vec(ga), -1.0)
        jnz = jall[np.where(jsrc < 0, n_jx + ns * (n + 1), jsrc).tolist()]
        J = ca.MX(self.Jsp, jnz)
        stat = ca.norm_inf(grad + ca.mtimes(J.T, lam_g) + lam_z)
        eqm = ca.DM(self.eq.astype(float))
        primal = ca.fmax(ca.norm_inf(eqm * g), ca.mmax(ca.fmax((1 - eqm) * g, 0)))
        viol = ca.sum1(ca.fabs(eqm * g)) + ca.sum1(ca.fmax((1 - eqm) * g, 0))
        self._lin = ca.Function("ms_sqp_lin", [X, jv, sv, spar, w, amax, psus, lam_g, lam_z],
                                [f, g, stat, primal, viol, grad, jnz, ca.vec(hs)[hsrc.tolist()]])
        accurate_fn = self._step_function(self.qp_accurate, eqm)
        step_fns = {(True, False): self._step_function(self.qp, eqm), (True, True): accurate_fn}
        if EXACT_RIC_ALG is None:  # the exact QP on CasADi's interface too (else: _RiccatiStep, below)
            self.qp_exact = ca.conic("ms_qp_exact", "hpipm", {"h": self.Hsp, "a": self.Jsp},
                                     {**opts, "hpipm": {**hpipm, "iter_max": HPIPM_EXACT_ITER_MAX}})
            step_fns[False, False], step_fns[False, True] = self._step_function(self.qp_exact, eqm), accurate_fn
        cost_t, xn_t, acc_t = fg.map(n + 1, "serial")(X, jv, sv, spar, *shared)
        g_t = self._constraints(X, xn_t, acc_t)
        self._merit = ca.Function("ms_sqp_merit", [X, jv, sv, spar, w, amax, psus],
                                  [ca.sum2(cost_t), ca.sum1(ca.fabs(eqm * g_t)) + ca.sum1(ca.fmax((1 - eqm) * g_t, 0))])
        # preallocated buffers (column-major nonzeros)
        self.b_X = np.zeros(N_XS * (n + 1))
        self.b_j, self.b_s = np.zeros(n + 1), np.zeros(n + 1)
        self.b_spar = np.zeros(N_STAGE_PAR * (n + 1))
        self.b_w, self.b_amax, self.b_p = np.zeros(N_W), np.zeros(1), np.zeros(1)
        self.b_lam_g, self.b_lam_z = np.zeros(self.ng), np.zeros(self.nz)
        self.b_dlb, self.b_dub, self.b_reg = np.zeros(self.nz), np.zeros(self.nz), np.zeros(1)
        self.o_f, self.o_g = np.zeros(1), np.zeros(self.ng)
        self.o_stat, self.o_primal, self.o_viol = np.zeros(1), np.zeros(1), np.zeros(1)
        self.o_grad, self.o_jnz, self.o_hnz = np.zeros(self.nz), np.zeros(self.Jsp.nnz()), np.zeros(self.Hsp.nnz())
        self.o_gd, self.o_qpres, self.o_curv = np.zeros(1), np.zeros(1), np.zeros(1)
        self.o_d, self.o_lam_a, self.o_lam_x = np.zeros(self.nz), np.zeros(self.ng), np.zeros(self.nz)
        self._lin_buf, self._lin_eval = self._bind(self._lin, [
            self.b_X, self.b_j, self.b_s, self.b_spar, self.b_w, self.b_amax, self.b_p, self.b_lam_g, self.b_lam_z],
            [self.o_f, self.o_g, self.o_stat, self.o_primal, self.o_viol, self.o_grad, self.o_jnz, self.o_hnz])
        # the QP with the Hessian in o_hnz (+ reg; HPIPM_EXACT_ITER_MAX), and the convexified QP (:meth:`_convexify`)
        # with its own Hessian and gradient (HPIPM's usual options); each also with the accurate ones
        self.c_hnz, self.c_grad, self.c_reg = np.zeros(self.Hsp.nnz()), np.zeros(self.nz), np.zeros(1)
        step_out = [self.o_gd, self.o_qpres, self.o_d, self.o_lam_a, self.o_lam_x, self.o_curv]
        exact_in = [self.o_g, self.o_grad, self.o_jnz, self.o_hnz, self.b_dlb, self.b_dub, self.b_reg]
        convex_in = [self.o_g, self.c_grad, self.o_jnz, self.c_hnz, self.b_dlb, self.b_dub, self.c_reg]
        self._steps = {(convex, accurate): self._bind(fn, convex_in if convex else exact_in, step_out)
                       for (convex, accurate), fn in step_fns.items()}
        if EXACT_RIC_ALG is not None:
            for accurate, iter_max in ((False, hpipm["iter_max"] if EXACT_RIC_ALG == 0 else HPIPM_EXACT_ITER_MAX),
                                       (True, HPIPM_ACCURATE_ITER_MAX)):
                step = _RiccatiStep(self, {**hpipm, "iter_max": iter_max}, EXACT_RIC_ALG)
                self._steps[False, accurate] = (step, step.run)
        self._moved = np.zeros((n + 1, N_XS, N_XS))  # curvature moved from stage k's states to stage k-1
        wv = np.arange(N_XS + 1)  # stage variables x, j (the slack has no curvature)
        self._hpos_w = self._hpos[:, wv[:, None], wv[None, :]]  # (n+1, 9, 9), -1: no variable
        self._jpos_w = self._jpos[:, :, wv]  # (n, 8, 9)
        self._col_w = np.where(self.col[:, wv] >= 0, self.col[:, wv], self.nz)  # (n+1, 9); nz: no variable
        # the compiled sweep's arguments and results, stage by stage from n-1 down to 0 (transposed blocks:
        # CasADi's column-major stacks)
        self.s_moved0, self.s_w, self.s_ba, self.s_gap = (np.zeros((N_XS, N_XS)), np.zeros((n, N_XS + 1, N_XS + 1)),
                                                          np.zeros((n, N_XS + 1, N_XS)), np.zeros((n, N_XS)))
        self.s_moved, self.s_wout, self.s_kept, self.s_dgrad, self.s_pivot = (
            np.zeros((n, N_XS, N_XS)), np.zeros((n, N_XS + 1, N_XS + 1)), np.zeros((n, N_XS, N_XS)),
            np.zeros((n, N_XS + 1)), np.zeros(n))
        self._sweep_buf, self._sweep_eval = self._bind(
            sweep, [self.s_moved0, self.s_w, self.s_ba, self.s_gap],
            [self.s_moved, self.s_wout, self.s_kept, self.s_dgrad, self.s_pivot])
        self.convexified_first = False  # the last convexification raised no eigenvalue (see solve)
        self.m_X, self.m_j, self.m_s = np.zeros(N_XS * (n + 1)), np.zeros(n + 1), np.zeros(n + 1)
        self.m_f, self.m_v = np.zeros(1), np.zeros(1)
        self._merit_buf, self._merit_eval = self._bind(self._merit, [
            self.m_X, self.m_j, self.m_s, self.b_spar, self.b_w, self.b_amax, self.b_p], [self.m_f, self.m_v])

    @staticmethod
    def _bind(fn: ca.Function, args: list, res: list):
        """Return (buffer, evaluate) of ``fn`` bound to the numpy arrays (kept alive by the caller)."""
        buf, evaluate = fn.buffer()
        for i, b in enumerate(args):
            buf.set_arg(i, memoryview(b))
        for i, b in enumerate(res):
            buf.set_res(i, memoryview(b))
        return buf, evaluate

    def _step_function(self, conic: ca.Function, eqm: ca.DM) -> ca.Function:
        """The QP of one step from the linearisation's nonzeros, solved by ``conic``, with the check of its solution."""
        g_in, grad_in = ca.MX.sym("g", self.ng), ca.MX.sym("grad", self.nz)
        jnz_in, hnz_in = ca.MX.sym("jnz", self.Jsp.nnz()), ca.MX.sym("hnz", self.Hsp.nnz())
        dlb, dub, reg = ca.MX.sym("dlb", self.nz), ca.MX.sym("dub", self.nz), ca.MX.sym("reg")
        J = ca.MX(self.Jsp, jnz_in)
        H = ca.MX(self.Hsp, hnz_in + reg * ca.DM(self.reg_diag))
        qp = conic(h=H, g=grad_in, a=J, lba=ca.DM(self.lbg) - g_in, uba=-g_in, lbx=dlb, ubx=dub)
        d, lam_a, lam_x = qp["x"], qp["lam_a"], qp["lam_x"]
        # check of the QP solution (HPIPM's status is not visible here): KKT residual and linearised feasibility
        lin = g_in + ca.mtimes(J, d)
        qp_res = ca.fmax(ca.norm_inf(ca.mtimes(H, d) + grad_in + ca.mtimes(J.T, lam_a) + lam_x),
                         ca.fmax(ca.norm_inf(eqm * lin), ca.mmax(ca.fmax((1 - eqm) * lin, 0))))
        curv = ca.bilin(H, d, d)  # < 0: HPIPM returned a saddle point of a non-convex QP
        return ca.Function("ms_sqp_qp", [g_in, grad_in, jnz_in, hnz_in, dlb, dub, reg],
                           [ca.dot(grad_in, d), qp_res, d, lam_a, lam_x, curv])

    def _convexify(self, floor: float, delta: float, *, compiled: bool = True) -> int:
        """
        Write a convexified QP (Hessian and gradient) into ``c_hnz`` and ``c_grad``; return the blocks projected.

        Verschueren, Zanon, Quirynen and Diehl, "A sparsity preserving
        convexification procedure for indefinite quadratic programs arising in
        direct optimal control", SIAM J. Optim. 27 (2017), Algorithm 6 (as in
        acados' CONVEXIFY): a backward sweep moves each stage's state curvature
        beyond what its jerk needs (S R^-1 S' + delta I) onto the previous
        stage through the linearised dynamics.  That rewrites the QP without
        changing it on the dynamics, so its solution is the same, and leaves
        every stage block positive definite whenever the reduced Hessian is;
        where the jerk's curvature R falls below ``floor``, the stage block's
        eigenvalues are raised to ``floor`` (the only change to the problem).
        The slacks have no curvature and are left out.  :meth:`_unconvexify_duals`
        gives the gap multipliers of the original QP back.  Where no eigenvalue
        is raised, the sweep runs as one compiled function (:func:`sweep_function`;
        ``compiled=False`` always runs the loop here).
        """
        n = self.n
        hnz = np.append(self.o_hnz, 0.0)  # position -1 (no variable) reads 0
        w_all = hnz[self._hpos_w]  # (n+1, 9, 9): stage blocks over (x, j)
        ba_all = np.append(self.o_jnz, 0.0)[self._jpos_w]  # (n, 8, 9): d gap_k / d (x_k, j_k)
        gap = self.o_g[self.rg]  # (n, 8)
        dgrad = np.zeros((n + 1, N_XS + 1))
        eye = delta * np.eye(N_XS)
        moved = w_all[n, :N_XS, :N_XS] - eye
        w_all[n, :N_XS, :N_XS] = eye
        self._moved[n] = moved
        projected = 0
        if compiled and delta == CONVEX_DELTA:  # the compiled sweep (built with it), valid if nothing is projected
            self.s_moved0[:] = moved.T
            self.s_w[:] = np.swapaxes(w_all[n - 1::-1], 1, 2)
            self.s_ba[:] = np.swapaxes(ba_all[::-1], 1, 2)
            self.s_gap[:] = gap[::-1]
            self._sweep_eval()
            if self._sweep_buf.ret() == 0 and np.all(self.s_pivot >= floor):
                w_all[:n] = np.swapaxes(self.s_wout[::-1], 1, 2)
                w_all[1:n, :N_XS, :N_XS] = np.swapaxes(self.s_kept[-2::-1], 1, 2)
                self._moved[1:n] = np.swapaxes(self.s_moved[-2::-1], 1, 2)
                dgrad[:n] = self.s_dgrad[::-1]
                self._write_convexified(w_all, dgrad)
                return 0
        for k in range(n - 1, -1, -1):
            ba = ba_all[k]
            mba = moved @ ba
            w = w_all[k]
            w += ba.T @ mba
            dgrad[k] = gap[k] @ mba
            if w[N_XS, N_XS] < floor:
                v = np.flatnonzero(self._col_w[k] < self.nz)  # the stage's variables among (x, j)
                lam, vec = np.linalg.eigh(w[np.ix_(v, v)])
                w[np.ix_(v, v)] = (vec * np.maximum(lam, floor)) @ vec.T
                projected += 1
            if k > 0:
                s_ = w[N_XS, :N_XS]
                kept = np.outer(s_, s_ / w[N_XS, N_XS]) + eye
                moved = w[:N_XS, :N_XS] - kept
                w[:N_XS, :N_XS] = kept
                self._moved[k] = moved
        self._write_convexified(w_all, dgrad)
        return projected

    def _write_convexified(self, w_all: np.ndarray, dgrad: np.ndarray) -> None:
        """Write the convexified stage blocks and gradient changes into ``c_hnz`` and ``c_grad``."""
        out = np.zeros(self.Hsp.nnz() + 1)
        out[self._hpos_w] = w_all
        self.c_hnz[:] = out[:-1]
        grad = np.append(self.o_grad, 0.0)
        np.add.at(grad, self._col_w, dgrad)
        self.c_grad[:] = grad[:-1]

    def _unconvexify_duals(self) -> None:
        """Turn the convexified QP's gap multipliers (in ``o_lam_a``) into those of the original QP."""
        d = self.o_d
        dx = d[self.ix]  # (n, 8): x_{k+1}
        self.o_lam_a[self.rg] += np.einsum("kij,kj->ki", self._moved[1:], dx)

    def _kind_of(self, cols: np.ndarray) -> np.ndarray:
        """Index (0..N_XS+1: state, jerk, slack) of each z column within its stage."""
        kind = np.empty(self.nz, int)
        valid = self.col >= 0
        kind[self.col[valid]] = np.nonzero(valid)[1]
        return kind[cols]

    def _constraints(self, X, xn, acc):
        """Constraint vector [gap0, gap1, acc1, ...] from the stage outputs (MX)."""
        n = self.n
        gap = xn[:, :n] - X[:, 1:]  # (8, n): vec() is gap_0, gap_1, ...
        parts = ca.vertcat(ca.vec(gap), acc[0, 1:].T)
        order = np.empty(self.ng, int)
        order[self.rg.ravel()] = np.arange(N_XS * n)
        order[self.ra] = N_XS * n + np.arange(n)
        return parts[order.tolist()]

    @staticmethod
    def _ccs_order(rows, cols, sp: ca.Sparsity) -> np.ndarray:
        """Permutation that puts triplets (rows, cols) in the nonzero order of ``sp``."""
        key = np.asarray(cols) * sp.size1() + np.asarray(rows)
        order = np.argsort(key)
        assert sp.nnz() == len(key) and np.array_equal(
            np.array(sp.get_col()) * sp.size1() + np.array(sp.row()), key[order])
        return order

    # ------------------------------------------------------------------ layout
    def _write_stages(self, z: np.ndarray, X: np.ndarray, jv: np.ndarray, sv: np.ndarray) -> None:
        """Write z's states, jerks and slacks into the column-major buffers (X's first column is x0)."""
        Xm = X.reshape(self.n + 1, N_XS)  # row k = stage k (column-major of (8, n+1))
        Xm[1:] = z[self.ix]
        jv[: self.n] = z[self.ij]
        sv[1:] = z[self.isg]

    def pack(self, table: np.ndarray) -> np.ndarray:
        """Return z from a stage table (n+1, 9): internal state and jerk per node (row 0 is x0), slacks 0."""
        z = np.zeros(self.nz)
        z[self.ix] = table[1:, :N_XS]
        z[self.ij] = table[:-1, N_XS]
        return z

    def table(self, z: np.ndarray, x0i: np.ndarray) -> np.ndarray:
        """Return the stage table (n+1, 9) of z (row 0 is x0, jerk 0 at the last node)."""
        out = np.zeros((self.n + 1, N_XS + 1))
        out[0, :N_XS] = x0i
        out[1:, :N_XS] = z[self.ix]
        out[:-1, N_XS] = z[self.ij]
        return out

    # ------------------------------------------------------------------ solve
    def solve(self, *, x0i: np.ndarray, spar: np.ndarray, shared: tuple, lbz: np.ndarray, ubz: np.ndarray,
              z: np.ndarray, lam_g: np.ndarray, lam_z: np.ndarray, max_iter: int, deadline: float | None) -> dict:
        """
        Run the SQP from (z, lam_g, lam_z); return a dict with x, lam_g, lam_x, ok, status, iterations, feasible_steps.

        ``spar`` is (N_STAGE_PAR, n+1), ``shared`` = (w, a_max, P); ``lbz``/``ubz`` bound z.
        ``feasible_steps`` counts the leading steps of x that keep the dynamics and
        the exact acceleration bound (no slack) within :data:`TOL_REAL_TIME`.
        """
        z = np.clip(z, lbz, ubz)
        self.b_spar[:] = spar.ravel(order="F")
        self.b_w[:], self.b_amax[0], self.b_p[0] = shared
        self.b_X[:N_XS] = x0i
        self.m_X[:N_XS] = x0i
        self.b_lam_g[:] = lam_g
        self.b_lam_z[:] = lam_z
        self.b_reg[0] = 0.0
        nu_pen = 1.0
        level = 0
        status, ok, it = "max_iter", False, 0
        n_qp = 0
        fallbacks = 0  # iterations in a row whose exact-Hessian QP failed
        qp_res = 0.0  # KKT residual of the last QP solution taken
        while True:
            self._write_stages(z, self.b_X, self.b_j, self.b_s)
            self._lin_eval()
            if self._lin_buf.ret() != 0:
                status = f"evaluation failed (SQP iteration {it})"
                break
            if _DEBUG:
                print(f"  it {it} f {self.o_f[0]:.8f} primal {self.o_primal[0]:.2e} stat {self.o_stat[0]:.2e} "
                      f"worst row {int(np.argmax(np.where(self.eq, np.abs(self.o_g), self.o_g)))}")
            if it > 0 and self.o_primal[0] <= TOL_PRIMAL and self.o_stat[0] <= TOL_STATIONARITY:
                ok, status = True, "Solve_Succeeded"
                break
            if it >= max_iter:
                status = f"Maximum_Iterations_Exceeded (SQP, {it} iterations)"
                break
            if deadline is not None and time.perf_counter() > deadline:
                status = f"Maximum_WallTime_Exceeded (SQP, {it} iterations)"
                break
            it += 1
            self.b_dlb[:] = lbz - z
            self.b_dub[:] = ubz - z
            # at a feasible point the stationarity falls no lower than the last QP's residual: if that was
            # not well below the target, this QP is solved by the accurate HPIPM
            accurate = bool(self.o_primal[0] <= TOL_PRIMAL
                            and qp_res > self.accurate_share * TOL_STATIONARITY)
            # exact Hessian first; while HPIPM fails or returns a saddle point, a convexified or regularised one.
            # But while the last convexification raised no eigenvalue, the convexified QP first: where it raises
            # none it is the exact QP rewritten, whose positive definite stage blocks HPIPM solves in fewer
            # iterations (docs/performance.md, "The convexified QP first where it is exact")
            convexified = False
            start, exact_convexified = level, False
            if level == 0 and self.convexified_first and CONVEXIFIED in self.hessians:
                if self._convexify(CONVEX_FLOOR, CONVEX_DELTA) == 0:
                    start, exact_convexified = self.hessians.index(CONVEXIFIED), True
                else:
                    self.convexified_first = False
            for i_h, reg in enumerate(self.hessians[start:], start=start):
                n_qp += 1
                if n_qp > self.max_qp:
                    break
                if reg is CONVEXIFIED:
                    if not exact_convexified:
                        self.convexified_first = self._convexify(CONVEX_FLOOR, CONVEX_DELTA) == 0
                else:
                    self.b_reg[0] = reg
                buf, evaluate = self._steps[reg is CONVEXIFIED, accurate]
                evaluate()
                ret = buf.ret()
                if (ret == 0 and np.isfinite(self.o_qpres[0]) and self.o_qpres[0] <= QP_TOL
                        and self.o_curv[0] >= 0.0):
                    fallbacks = fallbacks + 1 if i_h > 0 and not exact_convexified else 0
                    # the next iteration starts one level lower, unless the exact Hessian keeps failing
                    level = i_h if fallbacks >= KEEP_FALLBACK_HESSIAN_AFTER else max(i_h - 1, 0)
                    convexified = reg is CONVEXIFIED
                    qp_res = float(self.o_qpres[0])
                    break
            else:
                status = f"QP failed (residual {self.o_qpres[0]:.1e}, SQP iteration {it})"
                break
            if n_qp > self.max_qp:   # this iteration did not finish: it - 1 steps were taken
                it -= 1
                status = f"Maximum_Iterations_Exceeded (SQP, {self.max_qp} QP calls)"
                break
            d = self.o_d
            # L1 merit line search (penalty above the QP's multipliers), with two exceptions near a solution
            # where the merit alone stalls (Maratos effect; docs/performance.md, "The line search near a
            # solution"): at a feasible point a step that is no descent for the merit (it corrects the
            # multipliers and moves along the constraints) is taken whole, and while both points are
            # feasible, sufficient decrease of f is enough (as IPOPT's filter line search does there:
            # Waechter & Biegler, Math. Program. 106, 2006).
            if convexified:
                self._unconvexify_duals()
                self.o_gd[0] = self.o_grad @ d
            f0, viol = float(self.o_f[0]), float(self.o_viol[0])
            nu_pen = max(nu_pen, 1.1 * float(np.max(np.abs(self.o_lam_a), initial=0.0)))
            phi0 = f0 + nu_pen * viol
            gd = float(self.o_gd[0])
            dphi = gd - nu_pen * viol
            alpha = 1.0
            accepted = dphi >= 0.0 and self.o_primal[0] <= TOL_PRIMAL
            zt = np.clip(z + d, lbz, ubz)
            for _ in range(0 if accepted else 12):
                if alpha < 1.0:
                    zt = np.clip(z + alpha * d, lbz, ubz)
                self._write_stages(zt, self.m_X, self.m_j, self.m_s)
                self._merit_eval()
                f, v = float(self.m_f[0]), float(self.m_v[0])
                if self._merit_buf.ret() == 0 and (
                        f + nu_pen * v <= phi0 + 1e-4 * alpha * min(dphi, 0.0) + 1e-12 * abs(phi0)
                        or (viol <= TOL_PRIMAL and v <= TOL_PRIMAL
                            and f <= f0 + 1e-4 * alpha * min(gd, 0.0) + 1e-12 * abs(f0))):
                    accepted = True
                    break
                alpha *= 0.5
            if not accepted:
                status = f"line search failed (SQP iteration {it})"
                break
            if _DEBUG:
                hessian = ("convexified" if convexified else f"reg {self.b_reg[0]}") + (" accurate" if accurate else "")
                print(f"     alpha {alpha} nu {nu_pen:.2e} {hessian} |d| {np.max(np.abs(d)):.2e} "
                      f"curv {self.o_curv[0]:.2e} at {int(np.argmax(np.abs(d)))}")
            z = zt
            # the QP's multipliers whole, whatever the primal step: cut by alpha, they converged by a few
            # per cent an iteration once the primal had (stationarity 1e-3 after 6 iterations)
            self.b_lam_g[:] = self.o_lam_a
            self.b_lam_z[:] = self.o_lam_x
        # the constraint values are those of z at every exit but a failed evaluation
        feasible = 0 if status.startswith("evaluation failed") else self._feasible_steps(z)
        return {"x": z, "lam_g": self.b_lam_g.copy(), "lam_x": self.b_lam_z.copy(), "ok": ok, "status": status,
                "iterations": it, "feasible_steps": feasible}

    def _feasible_steps(self, z: np.ndarray) -> int:
        """Return how many leading steps keep their dynamics gap and exact acceleration bound (:data:`TOL_REAL_TIME`)."""
        bad = ((np.abs(self.o_g[self.rg]).max(axis=1) > TOL_REAL_TIME)
               | (self.o_g[self.ra] + z[self.isg] > TOL_REAL_TIME))  # acc - sigma <= 0 is the relaxed bound
        return int(np.argmax(bad)) if bad.any() else self.n


_SNAP = 1e-9
"""A step within this of a bound whose multiplier is active is put on the bound (:class:`_RiccatiStep`)."""


class _RiccatiStep:
    """
    The SQP's step with the exact (or regularised) Hessian through :class:`~ms_speed_planner.core.hpipm.RiccatiQp`.

    Reads the linearisation's buffers of an :class:`SqpSolver` and writes the
    same outputs as its CasADi step function (``o_gd``, ``o_qpres``, ``o_d``,
    ``o_lam_a``, ``o_lam_x``, ``o_curv``): the QP in HPIPM's stage form
    (stage k: states x_k, controls (j_k, sigma_k); dynamics rows as
    x_{k+1} = A x_k + B u_k + gap_k; the acceleration bound as a general row),
    its solution and multipliers in CasADi's conventions, and the same check
    of the solution.  ``ret()`` is 0 when HPIPM reports success.
    """

    def __init__(self, sq: SqpSolver, options: dict, ric_alg: int) -> None:
        n, col = sq.n, sq.col
        self.sq = sq
        u_of = [[N_XS]] + [[N_XS, N_XS + 1]] * (n - 1) + [[N_XS + 1]]  # stage 0: j_0; stage n: sigma_n
        xc = [col[k, :N_XS] if k > 0 else np.zeros(0, int) for k in range(n + 1)]
        uc = [col[k, u_of[k]] for k in range(n + 1)]
        nx, nu = [len(x) for x in xc], [len(u) for u in uc]
        self.qp = RiccatiQp(nx, nu, [0] + [1] * n, [[]] + [[IX_B]] * n, [list(range(m)) for m in nu],
                            options=options, ric_alg=ric_alg)
        h_at = {(r, c): e for e, (r, c) in enumerate(zip(sq.Hsp.row(), sq.Hsp.get_col()))}
        j_at = {(r, c): e for e, (r, c) in enumerate(zip(sq.Jsp.row(), sq.Jsp.get_col()))}
        h_none, j_none = sq.Hsp.nnz(), sq.Jsp.nnz()  # the zero appended to the nonzeros

        def hmap(rows_of, cols_of):  # column-major stage blocks of H
            return np.array([h_at.get((r, c), h_none) for k in range(n + 1)
                             for c in cols_of[k] for r in rows_of[k]], dtype=int)

        def jmap(rows_of, cols_of, stages):
            return np.array([j_at.get((r, c), j_none) for k in stages for c in cols_of[k] for r in rows_of[k]],
                            dtype=int)

        gap_rows = {k: sq.rg[k] for k in range(n)}
        acc_rows = {k: [sq.ra[k - 1]] for k in range(1, n + 1)}
        self.m_q, self.m_s, self.m_r = hmap(xc, xc), hmap(uc, xc), hmap(uc, uc)
        self.m_a = jmap(gap_rows, xc, range(n))
        self.m_b = jmap(gap_rows, uc, range(n))
        self.m_c, self.m_d = jmap(acc_rows, xc, range(1, n + 1)), jmap(acc_rows, uc, range(1, n + 1))
        self.c_x, self.c_u = np.concatenate(xc), np.concatenate(uc)
        self.r_gap, self.r_acc = sq.rg.ravel(), sq.ra
        self.c_bx = col[1:, IX_B]
        # the box multipliers come stage by stage, controls first: where each goes in lam_x
        self.c_lam = np.concatenate([np.r_[uc[k], xc[k][:1]] for k in range(n + 1)])
        self.hs, self.js = np.zeros(h_none + 1), np.zeros(j_none + 1)
        # the QP's matrices for the check of its solution, their values updated in place (CasADi's column-major
        # nonzeros are scipy's CSC data)
        self.H = scipy.sparse.csc_matrix((self.hs[:-1], np.array(sq.Hsp.row()), np.array(sq.Hsp.colind())),
                                         shape=(sq.nz, sq.nz))
        self.J = scipy.sparse.csc_matrix((self.js[:-1], np.array(sq.Jsp.row()), np.array(sq.Jsp.colind())),
                                         shape=(sq.ng, sq.nz))
        self.f = {name: self.qp.field(name) for name in ("Q", "S", "R", "q", "r", "A", "B", "b", "C", "D", "lg",
                                                          "ug", "lbx", "ubx", "lbu", "ubu", "x", "u", "lam_lb",
                                                          "lam_ub", "pi", "lam_ug", "lam_lg")}
        self.status, self.iterations = 0, 0

    def ret(self) -> int:
        """HPIPM's status of the last solve (0: solved)."""
        return self.status

    def run(self) -> None:
        """Solve the step's QP at the SqpSolver's current linearisation."""
        sq, f = self.sq, self.f
        hs, js = self.hs, self.js
        hs[:-1] = sq.o_hnz + sq.b_reg[0] * sq.reg_diag
        js[:-1] = sq.o_jnz
        g, grad = sq.o_g, sq.o_grad
        f["Q"][:], f["S"][:], f["R"][:] = hs[self.m_q], hs[self.m_s], hs[self.m_r]
        f["q"][:], f["r"][:] = grad[self.c_x], grad[self.c_u]
        f["A"][:], f["B"][:], f["b"][:] = js[self.m_a], js[self.m_b], g[self.r_gap]
        f["C"][:], f["D"][:] = js[self.m_c], js[self.m_d]
        f["lg"][:], f["ug"][:] = -np.inf, -g[self.r_acc]
        f["lbx"][:], f["ubx"][:] = sq.b_dlb[self.c_bx], sq.b_dub[self.c_bx]
        f["lbu"][:], f["ubu"][:] = sq.b_dlb[self.c_u], sq.b_dub[self.c_u]
        self.status, self.iterations = self.qp.solve()
        d, lam_a, lam_x = sq.o_d, sq.o_lam_a, sq.o_lam_x
        d[self.c_x], d[self.c_u] = f["x"], f["u"]
        lam_x[:] = 0.0
        lam_x[self.c_lam] = f["lam_ub"] - f["lam_lb"]
        # an interior point leaves an active bound a little inside (its complementarity tolerance over the
        # multiplier: 1e-11 for a slack held at 0 by the 1e4 of its weight); snapped onto it, so that the
        # slacks' cost does not rise by that much at every node and break the merit's descent near a solution
        lo = (lam_x < 0.0) & (d - sq.b_dlb < _SNAP)
        hi = (lam_x > 0.0) & (sq.b_dub - d < _SNAP)
        d[lo], d[hi] = sq.b_dlb[lo], sq.b_dub[hi]
        lam_a[self.r_gap] = f["pi"]
        lam_a[self.r_acc] = f["lam_ug"] - f["lam_lg"]
        H, J = self.H, self.J
        H.data[:], J.data[:] = hs[:-1], js[:-1]
        hd = H @ d
        lin = g + J @ d
        sq.o_gd[0] = grad @ d
        sq.o_qpres[0] = max(np.abs(hd + grad + J.T @ lam_a + lam_x).max(),
                            np.abs(lin[sq.eq]).max(), max(lin[~sq.eq].max(), 0.0))
        sq.o_curv[0] = d @ hd
