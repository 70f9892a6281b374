"""
HPIPM's OCP QP interior point through its C API, with the Riccati recursion of one's choice.

CasADi's ``conic("hpipm")`` reaches HPIPM only in the square-root form of its
Riccati recursion (``ric_alg = 1`` in every mode it can select), which takes a
Cholesky factor of each whole stage block and so needs every stage block,
with its cost-to-go, to be positive definite.  The classical recursion
(``ric_alg = 0``) factors only the controls' part and carries the cost-to-go
on as it is, so it needs only the reduced Hessian to be positive definite.
The SQP's exact Hessian is indefinite in every stage block while its reduced
Hessian is mostly positive definite (docs/performance.md, "HPIPM's classical
Riccati recursion").  This module calls the ``libhpipm.so`` that CasADi ships
(on the BLASFEO of :mod:`ms_speed_planner.core.blasfeo`) with ctypes, on
buffers allocated once per QP shape.
"""

from __future__ import annotations

import ctypes as C
from pathlib import Path

import casadi
import numpy as np

from ms_speed_planner.core import blasfeo
from ms_speed_planner.errors import SolverError

__all__ = ["RiccatiQp", "MODES"]

MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}
"""HPIPM's ``hpipm_mode`` values by the names CasADi uses."""
_INF = 1e8
"""Stands for an infinite bound (as CasADi's interface does)."""

_lib: C.CDLL | None = None


def _load() -> C.CDLL:
    global _lib
    if _lib is None:
        blasfeo.select()  # before HPIPM is loaded: it binds to the first BLASFEO in the process
        lib = C.CDLL(str(Path(casadi.__file__).parent / "libhpipm.so"))
        vp, sz, ip, dp = C.c_void_p, C.c_size_t, C.POINTER(C.c_int), C.POINTER(C.c_double)
        for name in ("d_ocp_qp_dim_strsize", "d_ocp_qp_strsize", "d_ocp_qp_sol_strsize", "d_ocp_qp_ipm_arg_strsize",
                     "d_ocp_qp_ipm_ws_strsize"):
            getattr(lib, name).restype = sz
        lib.d_ocp_qp_dim_memsize.restype, lib.d_ocp_qp_dim_memsize.argtypes = sz, [C.c_int]
        for name in ("d_ocp_qp_memsize", "d_ocp_qp_sol_memsize", "d_ocp_qp_ipm_arg_memsize"):
            getattr(lib, name).restype, getattr(lib, name).argtypes = sz, [vp]
        lib.d_ocp_qp_ipm_ws_memsize.restype, lib.d_ocp_qp_ipm_ws_memsize.argtypes = sz, [vp, vp]
        lib.d_ocp_qp_dim_create.argtypes = [C.c_int, vp, vp]
        lib.d_ocp_qp_dim_set.argtypes = [C.c_char_p, C.c_int, C.c_int, vp]
        for name in ("d_ocp_qp_create", "d_ocp_qp_sol_create", "d_ocp_qp_ipm_arg_create"):
            getattr(lib, name).argtypes = [vp, vp, vp]
        lib.d_ocp_qp_ipm_ws_create.argtypes = [vp, vp, vp, vp]
        lib.d_ocp_qp_ipm_arg_set_default.argtypes = [C.c_int, vp]
        for name in ("iter_max", "ric_alg", "warm_start", "pred_corr", "cond_pred_corr"):
            getattr(lib, f"d_ocp_qp_ipm_arg_set_{name}").argtypes = [ip, vp]
        for name in ("mu0", "tol_stat", "tol_eq", "tol_ineq", "tol_comp", "alpha_min", "reg_prim"):
            getattr(lib, f"d_ocp_qp_ipm_arg_set_{name}").argtypes = [dp, vp]
        # casadi 3.8.2's HPIPM takes its QP as set_all's 27th argument: after the 18 fields of this QP come 8 of
        # soft constraints and equality rows (empty here; the ABI was read with objdump, and
        # test_ocp.py checks the binding against CasADi's own HPIPM interface)
        lib.d_ocp_qp_set_all.argtypes = [vp] * 27
        lib.d_ocp_qp_sol_get_all.argtypes = [vp] * 12
        lib.d_ocp_qp_ipm_solve.argtypes = [vp] * 4
        lib.d_ocp_qp_ipm_get_status.argtypes = [vp, ip]
        lib.d_ocp_qp_ipm_get_iter.argtypes = [vp, ip]
        lib.d_ocp_qp_set_idxbx.argtypes = lib.d_ocp_qp_set_idxbu.argtypes = [C.c_int, vp, vp]
        _lib = lib
    return _lib


# HPIPM's option names as CasADi's ``hpipm`` dict spells them -> (setter, C type)
_OPTION_SETTERS = {"iter_max": ("iter_max", C.c_int), "mu0": ("mu0", C.c_double),
                   "res_g_max": ("tol_stat", C.c_double), "res_b_max": ("tol_eq", C.c_double),
                   "res_d_max": ("tol_ineq", C.c_double), "res_m_max": ("tol_comp", C.c_double),
                   "alpha_min": ("alpha_min", C.c_double), "reg_prim": ("reg_prim", C.c_double),
                   "warm_start": ("warm_start", C.c_int), "pred_corr": ("pred_corr", C.c_int),
                   "cond_pred_corr": ("cond_pred_corr", C.c_int)}


class _Stacked:
    """One field of a QP stored stage after stage in one flat array (one spare entry at its end)."""

    def __init__(self, sizes: list[int], dtype=np.float64) -> None:
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.flat = np.zeros(int(self.offsets[-1]) + 1, dtype=dtype)

    def stage(self, k: int) -> np.ndarray:
        """The buffer of stage k (a view)."""
        return self.flat[self.offsets[k]:self.offsets[k + 1]]


class RiccatiQp:
    """
    An OCP-structured QP of fixed shape for HPIPM, solved with the Riccati recursion of one's choice.

    Stage k (0..N) has ``nx[k]`` states and ``nu[k]`` controls, boxes on the
    states ``idxbx[k]`` and controls ``idxbu[k]``, and ``ng[k]`` general rows
    C x + D u.  The dynamics are x_{k+1} = A_k x_k + B_k u_k + b_k.  Fill the
    stacked fields (``field(name)``, column-major per stage: A, B, b, Q, S
    (nu x nx), R, q, r, lbx, ubx, lbu, ubu, C, D, lg, ug; bounds beyond 1e8
    count as none), call :meth:`solve`, then read ``u``, ``x``, ``pi``,
    ``lam_lb``, ``lam_ub``, ``lam_lg``, ``lam_ug`` (box multipliers ordered
    controls first, as HPIPM orders them).

    Parameters
    ----------
    nx, nu, ng : list of int
        Sizes per stage (N+1 entries).
    idxbx, idxbu : list of sequences of int
        Bounded states and controls per stage.
    options : dict
        HPIPM options by CasADi's names: ``mode`` and any of ``iter_max``,
        ``mu0``, ``res_g_max``, ``res_b_max``, ``res_d_max``, ``res_m_max``,
        ``alpha_min``, ``reg_prim``, ``warm_start``, ``pred_corr``, ``cond_pred_corr``.
    ric_alg : int
        0: the classical Riccati recursion; 1: the square-root one (CasADi's).
    """

    def __init__(self, nx: list[int], nu: list[int], ng: list[int], idxbx: list, idxbu: list, *,
                 options: dict, ric_alg: int = 0) -> None:
        lib = _load()
        n = len(nx) - 1
        nbx, nbu = [len(i) for i in idxbx], [len(i) for i in idxbu]
        self._mem = []

        def alloc(size: int):
            buf = C.create_string_buffer(int(size) + 64)
            self._mem.append(buf)
            return buf

        self._dim = alloc(lib.d_ocp_qp_dim_strsize())
        lib.d_ocp_qp_dim_create(n, self._dim, alloc(lib.d_ocp_qp_dim_memsize(n)))
        for k in range(n + 1):
            for name, value in (("nx", nx[k]), ("nu", nu[k]), ("nbx", nbx[k]), ("nbu", nbu[k]), ("ng", ng[k])):
                lib.d_ocp_qp_dim_set(name.encode(), k, int(value), self._dim)
        self._qp = alloc(lib.d_ocp_qp_strsize())
        lib.d_ocp_qp_create(self._dim, self._qp, alloc(lib.d_ocp_qp_memsize(self._dim)))
        self._sol = alloc(lib.d_ocp_qp_sol_strsize())
        lib.d_ocp_qp_sol_create(self._dim, self._sol, alloc(lib.d_ocp_qp_sol_memsize(self._dim)))
        self._arg = alloc(lib.d_ocp_qp_ipm_arg_strsize())
        lib.d_ocp_qp_ipm_arg_create(self._dim, self._arg, alloc(lib.d_ocp_qp_ipm_arg_memsize(self._dim)))
        lib.d_ocp_qp_ipm_arg_set_default(MODES[options.get("mode", "speed")], self._arg)
        for key, value in options.items():
            if key == "mode":
                continue
            if key not in _OPTION_SETTERS:
                raise SolverError(f"HPIPM option {key!r} is not one RiccatiQp sets (it sets mode, "
                                  f"{', '.join(_OPTION_SETTERS)})")
            setter, ctype = _OPTION_SETTERS[key]
            getattr(lib, f"d_ocp_qp_ipm_arg_set_{setter}")(C.byref(ctype(value)), self._arg)
        lib.d_ocp_qp_ipm_arg_set_ric_alg(C.byref(C.c_int(ric_alg)), self._arg)
        self._ws = alloc(lib.d_ocp_qp_ipm_ws_strsize())
        lib.d_ocp_qp_ipm_ws_create(self._dim, self._arg, self._ws,
                                   alloc(lib.d_ocp_qp_ipm_ws_memsize(self._dim, self._arg)))

        x1 = nx[1:] + [0]
        sizes = {"A": [x1[k] * nx[k] for k in range(n)], "B": [x1[k] * nu[k] for k in range(n)],
                 "b": [x1[k] for k in range(n)], "Q": [x * x for x in nx], "S": [u * x for u, x in zip(nu, nx)],
                 "R": [u * u for u in nu], "q": nx, "r": nu, "lbx": nbx, "ubx": nbx, "lbu": nbu, "ubu": nbu,
                 "C": [g * x for g, x in zip(ng, nx)], "D": [g * u for g, u in zip(ng, nu)], "lg": ng, "ug": ng,
                 "u": nu, "x": nx, "pi": [x1[k] for k in range(n)], "lam_lb": [a + b for a, b in zip(nbu, nbx)],
                 "lam_ub": [a + b for a, b in zip(nbu, nbx)], "lam_lg": ng, "lam_ug": ng}
        self._f = {name: _Stacked(s) for name, s in sizes.items()}
        self._idxbx = _Stacked(nbx, np.int32)
        self._idxbu = _Stacked(nbu, np.int32)
        for k in range(n + 1):
            self._idxbx.stage(k)[:] = idxbx[k]
            self._idxbu.stage(k)[:] = idxbu[k]
        for k in range(n + 1):
            if nbx[k]:
                lib.d_ocp_qp_set_idxbx(k, self._address(self._idxbx, k), self._qp)
            if nbu[k]:
                lib.d_ocp_qp_set_idxbu(k, self._address(self._idxbu, k), self._qp)
        # the unused soft-constraint arguments point at -1s (no slack), enough for any of them
        self._unused = [np.full(2 * (max(nbx) + max(nbu) + max(ng)) + 2, -1, dtype=np.int32) for _ in range(n + 1)]
        unused = (C.c_void_p * (n + 1))(*[a.ctypes.data for a in self._unused])
        f = self._f

        def ptrs(name, count=n + 1, field=None):
            field = field or f[name]
            return (C.c_void_p * count)(*[self._address(field, k) for k in range(count)])

        self._set_args = [ptrs("A", n), ptrs("B", n), ptrs("b", n), ptrs("Q"), ptrs("S"), ptrs("R"), ptrs("q"),
                          ptrs("r"), ptrs("", field=self._idxbx), ptrs("lbx"), ptrs("ubx"), ptrs("", field=self._idxbu),
                          ptrs("lbu"), ptrs("ubu"), ptrs("C"), ptrs("D"), ptrs("lg"), ptrs("ug"), *[unused] * 8,
                          self._qp]
        self._get_args = [self._sol, ptrs("u"), ptrs("x"), unused, unused, ptrs("pi", n), ptrs("lam_lb"),
                          ptrs("lam_ub"), ptrs("lam_lg"), ptrs("lam_ug"), unused, unused]
        self._status, self._iter = C.c_int(), C.c_int()

    @staticmethod
    def _address(field: _Stacked, k: int) -> int:
        return field.flat.ctypes.data + int(field.offsets[k]) * field.flat.itemsize

    def field(self, name: str) -> np.ndarray:
        """The flat buffer of one field, all stages in order (write the QP's data into it)."""
        return self._f[name].flat[:-1]

    def solve(self) -> tuple[int, int]:
        """Solve the QP in the buffers; return HPIPM's status (0: solved) and its iterations."""
        lib = _lib
        for name in ("lbx", "lbu", "lg"):
            np.maximum(self._f[name].flat, -_INF, out=self._f[name].flat)
        for name in ("ubx", "ubu", "ug"):
            np.minimum(self._f[name].flat, _INF, out=self._f[name].flat)
        lib.d_ocp_qp_set_all(*self._set_args)
        lib.d_ocp_qp_ipm_solve(self._qp, self._sol, self._arg, self._ws)
        lib.d_ocp_qp_sol_get_all(*self._get_args)
        lib.d_ocp_qp_ipm_get_status(self._ws, C.byref(self._status))
        lib.d_ocp_qp_ipm_get_iter(self._ws, C.byref(self._iter))
        return self._status.value, self._iter.value
