"""QP backend ``daqp`` (the default, real-time): a persistent, warm-started :class:`daqp.Model`.

Set up once per in-service mask on H (:mod:`~lau_platform.allocation.qp_backend`); each tick
only ``g`` and the box change, and the solver restarts from the previous working set. DAQP is
a dual active-set method: exact to round-off once the active set is right.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from lau_platform.allocation.qp_backend import QpProblem, QpSolution
from lau_platform.errors import AllocationError

#: Box used at set-up (N), wide enough never to bind: the real box comes with every solve.
SETUP_BOUND_N = 1e9
#: DAQP primal feasibility tolerance (N): tighter than its default for nN work; the forces
#: are projected onto the box afterwards.
PRIMAL_TOL = 1e-10


class _DaqpModel(Protocol):
    """The part of :class:`daqp.Model` used here (the module ships no type information)."""

    settings: dict[str, float]

    def setup(self, H: np.ndarray, f: np.ndarray, A: np.ndarray, bupper: np.ndarray,
              blower: np.ndarray) -> tuple[int, Any]: ...

    def update(self, *, f: np.ndarray, bupper: np.ndarray, blower: np.ndarray) -> Any: ...

    def solve(self) -> tuple[np.ndarray, float, int, dict[str, Any]]: ...


class DaqpBackend:
    """Persistent DAQP on H (module doc)."""

    exact_active_set = True

    def __init__(self) -> None:
        self._model: _DaqpModel | None = None

    def setup(self, problem: QpProblem) -> None:
        """A new :class:`daqp.Model` on ``problem.h`` with a box that does not bind."""
        import daqp

        model: _DaqpModel = daqp.Model()
        n = problem.n
        big = np.full(n, SETUP_BOUND_N)
        flag, _ = model.setup(problem.h, np.zeros(n), np.zeros((0, n)), big, -big)
        if flag < 0:
            raise AllocationError(f"DAQP set-up failed with exit flag {flag} (H not positive "
                                  f"definite? weights r={problem.r})")
        model.settings = {"primal_tol": PRIMAL_TOL}
        self._model = model

    def solve(self, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, tau_c: np.ndarray,
              f_ref: np.ndarray) -> QpSolution:
        """Warm-started solve for ``g`` on ``[lo, hi]``; bounds with a nonzero multiplier
        are the active ones."""
        model = self._model
        if model is None:
            raise AllocationError("DAQP backend: expected setup(problem) before solve")
        model.update(f=g, bupper=hi, blower=lo)
        x, _, flag, info = model.solve()
        if flag < 0:
            return None, f"daqp exit flag {flag}", int(info["iterations"]), None
        return x, "optimal", int(info["iterations"]), np.asarray(info["lam"]) != 0.0
