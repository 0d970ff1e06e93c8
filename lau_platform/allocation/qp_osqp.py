"""QP backend ``osqp``: a persistent, warm-started :class:`osqp.OSQP` on the lifted form.

OSQP (ADMM) is run with tight tolerances on the *lifted* least-squares form of the QP of
:mod:`~lau_platform.allocation.qp_backend`, over z = (f, s):

    min ||s||^2 + r^2 ||f - f_ref||^2   s.t.   W B f - s = W tau_c,   lo <= f <= hi,

(one slack and one equality row per wrench component), whose Hessian has a condition
~(w/r)^2 smaller than H's (ADMM on H itself at eps 1e-3 misses by up to 3e-2 N).
Dropping the constant, the objective is 1/2 z^T P z + q^T z with P = diag(2 r^2 I, 2 I)
and q = (-2 r^2 f_ref, 0).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from lau_platform.allocation.qp_backend import QpProblem, QpSolution
from lau_platform.errors import AllocationError
from lau_platform.platform_params import N_DOF

#: OSQP tolerances (absolute and relative); the active-set refinement makes the answer exact.
OSQP_EPS = 1e-9
#: Relative size of an OSQP bound multiplier above which that bound counts as active.
OSQP_ACTIVE_DUAL = 1e-6
#: Box used at set-up (N), wide enough never to bind: the real box comes with every solve.
SETUP_BOUND_N = 1e9
#: ADMM iteration cap: at eps 1e-9 OSQP takes hundreds of iterations, thousands when a bound
#: changes (docs/performance.md).
MAX_ITER = 50000


class _OsqpInfo(Protocol):
    status: str
    iter: int


class _OsqpResult(Protocol):
    x: np.ndarray
    y: np.ndarray
    info: _OsqpInfo


class _OsqpSolver(Protocol):
    """The part of :class:`osqp.OSQP` used here (the package ships no type information)."""

    def setup(self, P: Any, q: np.ndarray, A: Any, l: np.ndarray,  # noqa: E741 (OSQP's name)
              u: np.ndarray, **settings: Any) -> Any: ...

    def update(self, *, q: np.ndarray, l: np.ndarray, u: np.ndarray) -> Any: ...  # noqa: E741

    def solve(self, raise_error: bool) -> _OsqpResult: ...


class OsqpBackend:
    """Persistent OSQP on the lifted least-squares form (module doc)."""

    exact_active_set = False

    def __init__(self) -> None:
        self._solver: _OsqpSolver | None = None
        self._problem: QpProblem | None = None

    def setup(self, problem: QpProblem) -> None:
        """A new :class:`osqp.OSQP` on P and the constraint rows [W B, -I; I, 0] (module doc)."""
        import osqp
        import scipy.sparse as sp

        n = problem.n
        solver: _OsqpSolver = osqp.OSQP()
        big = np.full(n, SETUP_BOUND_N)
        p = sp.block_diag([2.0 * problem.r2 * sp.eye(n), 2.0 * sp.eye(N_DOF)], format="csc")
        a = sp.bmat([[sp.csc_matrix(problem.wb), -sp.eye(N_DOF)],
                     [sp.eye(n), None]], format="csc")
        solver.setup(P=sp.triu(p, format="csc"), q=np.zeros(n + N_DOF), A=a,
                     l=np.concatenate([np.zeros(N_DOF), -big]),
                     u=np.concatenate([np.zeros(N_DOF), big]),
                     verbose=False, eps_abs=OSQP_EPS, eps_rel=OSQP_EPS, polishing=False,
                     warm_starting=True, max_iter=MAX_ITER)
        self._solver, self._problem = solver, problem

    def solve(self, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, tau_c: np.ndarray,
              f_ref: np.ndarray) -> QpSolution:
        """Warm-started solve of the lifted form for ``tau_c``, ``f_ref`` on ``[lo, hi]``
        (``g`` is not needed); bounds with a multiplier above :data:`OSQP_ACTIVE_DUAL` times
        the largest are the active ones."""
        solver, problem = self._solver, self._problem
        if solver is None or problem is None:
            raise AllocationError("OSQP backend: expected setup(problem) before solve")
        q = np.concatenate([-2.0 * problem.r2 * f_ref, np.zeros(N_DOF)])
        wt = problem.w * tau_c
        solver.update(q=q, l=np.concatenate([wt, lo]), u=np.concatenate([wt, hi]))
        res = solver.solve(raise_error=False)
        if res.info.status not in ("solved", "solved inaccurate"):
            return None, f"osqp {res.info.status}", int(res.info.iter), None
        status = "optimal" if res.info.status == "solved" else "inaccurate"
        y = np.asarray(res.y)[N_DOF:]
        active = np.abs(y) > OSQP_ACTIVE_DUAL * max(1.0, float(np.max(np.abs(y))))
        return np.asarray(res.x)[:problem.n], status, int(res.info.iter), active
