"""QP backend ``qpsolvers:<solver>``: :func:`qpsolvers.solve_qp` called cold every tick.

The uniform interface to many solvers: a new solver is built on every call (no warm start),
fine for cross-checks and benchmarks, too slow for 1 kHz (docs/performance.md).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lau_platform.allocation.qp_backend import QpProblem, QpSolution
from lau_platform.errors import AllocationError


class QpsolversBackend:
    """:func:`qpsolvers.solve_qp` on H with ``solver`` and its ``options`` (module doc)."""

    exact_active_set = False

    def __init__(self, solver: str, options: dict[str, Any] | None = None) -> None:
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            raise AllocationError(
                f"QP backend: expected an installed qpsolvers solver "
                f"({', '.join(qpsolvers.available_solvers)}), got {solver!r}"
            )
        self.solver = solver
        self._options: dict[str, Any] = {} if options is None else dict(options)
        self._solve_qp = qpsolvers.solve_qp
        self._h: np.ndarray | None = None

    def setup(self, problem: QpProblem) -> None:
        """Keep H for the calls to come."""
        self._h = problem.h

    def solve(self, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, tau_c: np.ndarray,
              f_ref: np.ndarray) -> QpSolution:
        """One cold :func:`qpsolvers.solve_qp` for ``g`` on ``[lo, hi]``; no multipliers or
        iteration counts are reported."""
        if self._h is None:
            raise AllocationError("qpsolvers backend: expected setup(problem) before solve")
        x = self._solve_qp(self._h, g, lb=lo, ub=hi, solver=self.solver, **self._options)
        if x is None:
            return None, f"{self.solver} found no solution", 0, None
        return np.asarray(x), "optimal", 0, None
