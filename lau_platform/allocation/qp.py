"""Constrained-QP allocation, the primary method (thesis (3.6)-(3.7) with a box).

    min_f  ||W (B f - tau_c)||^2 + ||f - f_ref||^2_R
    s.t.   max(f_min, f_prev - df) <= f <= min(f_max, f_prev + df)

i.e. the mixed optimisation problem (3.7) with J = ||f - f_ref||^2_R (the preferred static
share) and a 2-norm error term (3.6) weighted by W, which makes the axis priority (z before
tilt) explicit. With diagonal W and R the QP is  min 1/2 f^T H f + g^T f  with
``H = 2 (B^T W^2 B + R)``, ``g = -2 (B^T W^2 tau_c + R f_ref)``, and only box constraints.

Backends, all behind the same :meth:`QpAllocator.allocate` and the one interface of
:mod:`.qp_backend` (set up once per in-service mask, solved every tick), by config name:

``daqp``  (default, real-time) :mod:`.qp_daqp`, a persistent, warm-started DAQP model on H.
``osqp``  :mod:`.qp_osqp`, a persistent, warm-started OSQP object on the lifted
          least-squares form.
``qpsolvers:<name>``  :mod:`.qp_qpsolvers`, :func:`qpsolvers.solve_qp` called cold each tick
          (fine for cross-checks, too slow for 1 kHz).

The choice was made by measurement (``benchmarks/bench_allocation.py``, docs/performance.md).
If a backend fails the redistributed pseudo-inverse answers (status ``fallback: ...``).

Compiled callers (the coordinator's tick, ``agents.coordinator.coordinator_qp_tick``) run
:func:`qp_allocate`: the same data (:func:`qp_prepare`) and result (``finish_into``) compiled,
and the solve, :meth:`QpAllocator.solve_box`, called back in Python through
:func:`solve_registered` (numba's object mode, ~3 us), so that DAQP is called through its own
interface.

Active-set refinement: ``H`` squares the condition of the least-squares problem (w/r ~ 1e5
becomes 1e10), so a QP solver returns the wrench exactly but the split inside the null space
of B (N > 3 units) only to ~1e-3 N. Once the solver has found the active set, the free forces
are therefore recomputed from the un-squared least-squares form
``[W B_F; r I] f_F = [W (tau_c - B_A f_A); r f_ref_F]`` with a cached pseudo-inverse per free
set (exact for a strictly convex QP with that active set); if the result would leave the box
(the active set was not exact) the solver's answer is kept.
"""

from __future__ import annotations

import itertools
import time
import weakref
from collections.abc import Callable
from typing import Any

import numba
import numpy as np

from lau_platform.allocation import (
    AllocationResult,
    AllocationWeights,
    all_finite,
    check_inputs,
    finish,
    finish_into,
    inputs_finite,
    inputs_shaped,
)
from lau_platform.allocation.effectiveness import (
    EffectivenessModel,
    raise_bad_limits,
    window_into,
)
from lau_platform.allocation.pseudo_inverse import redistributed_pinv
from lau_platform.allocation.qp_backend import QpBackend, QpProblem, qp_gradient
from lau_platform.allocation.qp_daqp import DaqpBackend
from lau_platform.allocation.qp_osqp import OSQP_EPS, OsqpBackend
from lau_platform.allocation.qp_qpsolvers import QpsolversBackend
from lau_platform.errors import AllocationError
from lau_platform.platform_params import N_DOF

#: The persistent backends by config name (module doc).
PERSISTENT_BACKENDS: dict[str, Callable[[], QpBackend]] = {
    "daqp": DaqpBackend,
    "osqp": OsqpBackend,
}
BACKENDS = tuple(PERSISTENT_BACKENDS)
#: Config names ``qpsolvers:<solver>`` select the cold qpsolvers backend with that solver.
QPSOLVERS_PREFIX = "qpsolvers:"
#: A force within this relative distance of a bound counts as at it when the solver reports
#: no multipliers.
AT_BOUND_REL = 1e-9

#: Codes of :func:`qp_prepare`: inputs in order, a non-finite input, an empty force limit.
INPUTS_OK, BAD_INPUT, BAD_LIMITS = range(3)

#: The allocators compiled callers reach by slot (:func:`solve_registered`): a compiled
#: function holds no Python object, so it names the allocator by number.
_REGISTERED: weakref.WeakValueDictionary[int, QpAllocator] = weakref.WeakValueDictionary()
_SLOTS = itertools.count()
#: The slot of no allocator: :func:`solve_registered` returns zero forces (loading kernels).
WARM_UP_SLOT = -1

__all__ = ["BACKENDS", "OSQP_EPS", "PERSISTENT_BACKENDS", "WARM_UP_SLOT", "QpAllocator",
           "make_backend", "qp_allocate", "solve_qp_cold", "solve_registered"]


def make_backend(name: str) -> QpBackend:
    """The backend of config name ``name`` (module doc); one-line error if there is none."""
    persistent = PERSISTENT_BACKENDS.get(name)
    if persistent is not None:
        return persistent()
    if name.startswith(QPSOLVERS_PREFIX):
        return QpsolversBackend(name.removeprefix(QPSOLVERS_PREFIX))
    raise AllocationError(
        f"QP backend: expected one of {', '.join(BACKENDS)} or 'qpsolvers:<solver>', "
        f"got {name!r}"
    )


class QpAllocator:
    """Primary allocation method (module doc). Holds the persistent backend between ticks."""

    def __init__(self, model: EffectivenessModel, weights: AllocationWeights,
                 df_n: np.ndarray, backend: str = "daqp") -> None:
        weights.validate()
        self._backend = make_backend(backend)
        self.backend = backend
        self.method = f"qp/{backend}"
        self.weights = weights
        self.df_n = np.asarray(df_n, dtype=float)
        self.status = ""   # the last solve's word on its outcome (:meth:`solve_box`)
        self._slot = next(_SLOTS)
        _REGISTERED[self._slot] = self
        self.set_model(model)

    # -- set-up (once per mask) -------------------------------------------------------------
    def set_model(self, model: EffectivenessModel,
                  weights: AllocationWeights | None = None) -> None:
        """Use another in-service mask or geometry (and weights); sets the backend up now.

        Called when a unit goes out of service, so the next :meth:`allocate` (the same
        coordinator tick) already redistributes over the remaining units.
        """
        if weights is not None:
            weights.validate()
            self.weights = weights
        if self.df_n.shape != (model.n_units,):
            raise AllocationError(
                f"rate limits: expected {model.n_units} values (one per unit), got "
                f"{self.df_n.shape}"
            )
        self.model = model
        self._problem = QpProblem.build(model.b, np.asarray(self.weights.w, dtype=float),
                                        self.weights.r)
        self._refine_cache: dict[bytes, np.ndarray] = {}
        p = self._problem
        self._kernel_args = (self._slot, self.df_n, model.active, p.bt_w2, p.r2, p.b)
        if self._problem.n > 0:
            self._backend.setup(self._problem)

    # -- one tick ---------------------------------------------------------------------------
    def allocate(self, tau_c: np.ndarray, f_prev: np.ndarray, f_min: np.ndarray,
                 f_max: np.ndarray, f_ref: np.ndarray) -> AllocationResult:
        """Allocate ``tau_c`` = [Fz N, Mx N m, My N m]; arrays over all units (module doc)."""
        tau_c, f_prev = np.asarray(tau_c, dtype=float), np.asarray(f_prev, dtype=float)
        f_min, f_max = np.asarray(f_min, dtype=float), np.asarray(f_max, dtype=float)
        f_ref = np.asarray(f_ref, dtype=float)
        model, problem = self.model, self._problem
        if not inputs_shaped(model.n_units, tau_c, f_prev, f_min, f_max, f_ref):
            check_inputs(model, tau_c, f_prev, f_min, f_max, f_ref)
        box = np.empty((4, problem.n))   # lo, hi, f_ref and g of the units in service
        code = qp_prepare(tau_c, f_prev, f_min, f_max, f_ref, self.df_n, model.active,
                          problem.bt_w2, problem.r2, box)
        if code != INPUTS_OK:
            self.raise_for(code, tau_c, f_prev, f_min, f_max, f_ref)
        lo, hi = box[0], box[1]
        if problem.n == 0:
            return finish(model, tau_c, np.zeros(0), lo, hi, f_min, f_max,
                          "no units in service", 0, 0.0, self.method)
        x, iters, dt = self.solve_box(tau_c, box)
        return finish(model, tau_c, x, lo, hi, f_min, f_max, self.status, iters, dt,
                      self.method)

    def solve_box(self, tau_c: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, int, float]:
        """The forces of the units in service for the data ``box`` = [lo, hi, f_ref, g] of
        :func:`qp_prepare`: the backend's solve, refined (module doc), or the redistributed
        pseudo-inverse if the backend fails; returns ``(x, iterations, solve time s)`` and
        keeps the outcome's word in :attr:`status`."""
        lo, hi, f_ref_a, g = box
        problem = self._problem
        t0 = time.perf_counter()
        try:
            x, status, iters, active = self._backend.solve(g, lo, hi, tau_c, f_ref_a)
        except Exception as exc:  # a solver crash must not stop the coordinator
            x, status, iters, active = None, f"{type(exc).__name__}: {exc}", 0, None
        if x is not None and all_finite(x):
            x = self._refine(x, lo, hi, tau_c, f_ref_a, active)
        dt = time.perf_counter() - t0
        if x is None or not all_finite(x):
            x, _ = redistributed_pinv(problem.b, tau_c, f_ref_a, lo, hi, problem.w)
            status = f"fallback: {status}"
        self.status = status
        return x, iters, dt

    def kernel_args(self) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, float, np.ndarray]:
        """What :func:`qp_tick` needs of this allocator and its current mask: its slot for
        :func:`solve_registered`, the rate limits, the units in service, B^T W^2, r^2 and B."""
        return self._kernel_args

    def raise_for(self, code: int, tau_c: np.ndarray, f_prev: np.ndarray, f_min: np.ndarray,
                  f_max: np.ndarray, f_ref: np.ndarray) -> None:
        """The one-line error of :func:`qp_prepare`'s ``code`` for these inputs."""
        model = self.model
        if code == BAD_INPUT:
            check_inputs(model, tau_c, f_prev, f_min, f_max, f_ref)
        raise_bad_limits(f_min[model.active], f_max[model.active])

    def _refine(self, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, tau: np.ndarray,
                f_ref: np.ndarray, active: np.ndarray | None) -> np.ndarray:
        """Recompute the free forces from the un-squared least squares (module doc).

        ``active`` (from the solver's multipliers) marks the bounds in force; None: judge by
        the distance of ``x`` from the bounds.
        """
        exact = self._backend.exact_active_set
        if exact and x.size <= N_DOF:
            return x  # no null space at all (the case below for every active set)
        if active is None:
            tol = AT_BOUND_REL * (1.0 + np.abs(x))
            active = (x <= lo + tol) | (x >= hi - tol)
        free = ~active
        if exact and np.count_nonzero(free) <= N_DOF:
            # no null space among the free forces (no more of them than wrench components):
            # H_F has the modest condition of (W B_F)^2 and the active-set solver's answer is
            # already exact to round-off
            return x
        x = x.copy()
        x[active] = np.where(np.abs(x - lo) <= np.abs(x - hi), lo, hi)[active]
        if not np.any(free):
            return x
        problem = self._problem
        key = free.tobytes()
        pinv = self._refine_cache.get(key)
        if pinv is None:
            nf = int(np.count_nonzero(free))
            stacked = np.vstack([problem.wb[:, free], problem.r * np.eye(nf)])
            pinv = np.linalg.pinv(stacked)
            self._refine_cache[key] = pinv
        fixed = ~free
        y = np.concatenate([problem.w * (tau - problem.b[:, fixed] @ x[fixed]),
                            problem.r * f_ref[free]])
        xf = pinv @ y
        if np.any(xf < lo[free]) or np.any(xf > hi[free]):
            return x  # active set not exact: keep the solver's own answer
        x[free] = xf
        return x


@numba.njit(cache=True)
def qp_prepare(tau_c: np.ndarray, f_prev: np.ndarray, f_min: np.ndarray, f_max: np.ndarray,
               f_ref: np.ndarray, df: np.ndarray, active: np.ndarray, bt_w2: np.ndarray,
               r2: float, box: np.ndarray) -> int:
    """The QP's data of one tick over the units in service (compiled): ``box`` = [lo, hi]
    (:func:`~lau_platform.allocation.effectiveness.rate_window`), f_ref and the gradient g
    (module doc); returns :data:`INPUTS_OK` or what is wrong."""
    if not inputs_finite(tau_c, f_prev, f_min, f_max, f_ref):
        return BAD_INPUT
    if not window_into(f_prev[active], df[active], f_min[active], f_max[active], box[0],
                       box[1]):
        return BAD_LIMITS
    box[2] = f_ref[active]
    qp_gradient(bt_w2, r2, tau_c, box[2], box[3])
    return INPUTS_OK


def _solve_slot(slot: int, tau_c: np.ndarray, box: np.ndarray, x: np.ndarray
                ) -> tuple[int, float]:
    """:meth:`QpAllocator.solve_box` of the allocator in ``slot``, its forces into ``x``."""
    if slot == WARM_UP_SLOT:
        x[:] = 0.0
        return 0, 0.0
    f, iters, dt = _REGISTERED[slot].solve_box(tau_c, box)
    x[:] = f
    return iters, dt


@numba.njit(cache=True)
def solve_registered(slot: int, tau_c: np.ndarray, box: np.ndarray, x: np.ndarray
                     ) -> tuple[int, float]:
    """The QP solve of a compiled caller: back in Python for the solver (DAQP's own
    interface), about 3 us more than a call from Python; ``(iterations, solve time s)``."""
    with numba.objmode(iters="int64", dt="float64"):
        iters, dt = _solve_slot(slot, tau_c, box, x)
    return iters, dt


@numba.njit(cache=True)
def qp_allocate(alloc: tuple[int, np.ndarray, np.ndarray, np.ndarray, float, np.ndarray],
                tau_c: np.ndarray, f_prev: np.ndarray, f_min: np.ndarray, f_max: np.ndarray,
                f_ref: np.ndarray, out: np.ndarray, flags: np.ndarray
                ) -> tuple[int, int, float]:
    """:meth:`QpAllocator.allocate` compiled, for the arrays ``alloc`` of
    :meth:`QpAllocator.kernel_args`: the result's arrays into ``out`` and ``flags``
    (:func:`~lau_platform.allocation.finish_into`); returns ``(code of qp_prepare,
    iterations, solve time s)``, nothing solved unless the code is :data:`INPUTS_OK`."""
    slot, df, active, bt_w2, r2, b = alloc
    box = np.empty((4, active.size))
    code = qp_prepare(tau_c, f_prev, f_min, f_max, f_ref, df, active, bt_w2, r2, box)
    if code != INPUTS_OK:
        return code, 0, 0.0
    x = np.zeros(active.size)
    iters, dt = (0, 0.0) if active.size == 0 else solve_registered(slot, tau_c, box, x)
    finish_into(b, active, tau_c, x, box[0], box[1], f_min, f_max, out, flags)
    return code, iters, dt


def solve_qp_cold(model: EffectivenessModel, weights: AllocationWeights, tau_c: np.ndarray,
                  lo: np.ndarray, hi: np.ndarray, f_ref: np.ndarray, solver: str
                  ) -> np.ndarray:
    """The same QP over the units in service through :func:`qpsolvers.solve_qp` (benchmarks).

    OSQP runs with :data:`OSQP_EPS` and polishing. Raises :class:`AllocationError` (from the
    solver's error) if it fails.
    """
    problem = QpProblem.build(model.b, np.asarray(weights.w, dtype=float), weights.r)
    options: dict[str, Any] = (
        {"eps_abs": OSQP_EPS, "eps_rel": OSQP_EPS, "polish": True} if solver == "osqp" else {}
    )
    backend = QpsolversBackend(solver, options)
    backend.setup(problem)
    try:
        x, status, _, _ = backend.solve(problem.gradient(tau_c, f_ref), lo, hi, tau_c, f_ref)
    except Exception as exc:
        raise AllocationError(f"qpsolvers/{solver} failed: {exc}") from exc
    if x is None:
        raise AllocationError(f"qpsolvers/{solver}: expected a solution, got none ({status})")
    return x
