"""Constrained-QP allocation, the primary method (issue 5; thesis (3.6)-(3.7) with a box).

    min_f  ||W (B f - tau_c)||^2 + ||f - f_ref||^2_R
    s.t.   max(f_min, f_prev - df) <= f <= min(f_max, f_prev + df)

i.e. the mixed optimisation problem (3.7) with J = ||f - f_ref||^2_R (the preferred static
share) and a 2-norm error term (3.6) weighted by W, which makes the axis priority (z before
tilt) explicit. With diagonal W and R the QP is  min 1/2 f^T H f + g^T f  with
``H = 2 (B^T W^2 B + R)``, ``g = -2 (B^T W^2 tau_c + R f_ref)``, and only box constraints.

Backends, all behind the same :meth:`QpAllocator.allocate`:

``daqp``  (default, real-time) a persistent :class:`daqp.Model`, set up once per in-service
          mask; each tick only ``g`` and the box change and the solver restarts from the
          previous working set (warm start). Dual active-set: exact to round-off once the
          active set is right.
``osqp``  a persistent :class:`osqp.OSQP` object, warm-started, with tight tolerances, on
          the *lifted* least-squares form  min ||s||^2 + r^2 ||f - f_ref||^2,
          s = W (B f - tau_c)  (equality rows), f in the box, whose Hessian has condition
          ~(w/r)^2 smaller than H's (ADMM on H itself at eps 1e-3 misses by up to 3e-2 N).
``qpsolvers:<name>``  :func:`qpsolvers.solve_qp` called cold each tick, the uniform interface
          (a new solver every call; fine for cross-checks, too slow for 1 kHz).

The choice was made by measurement (``benchmarks/bench_allocation.py``, docs/performance.md).
If a backend fails the redistributed pseudo-inverse answers (status ``fallback: ...``).

Active-set refinement: ``H`` squares the condition of the least-squares problem (w/r ~ 1e5
becomes 1e10), so a QP solver returns the wrench exactly but the split inside the null space
of B (N > 3 units) only to ~1e-3 N. Once the solver has found the active set, the free forces
are therefore recomputed from the un-squared least-squares form
``[W B_F; r I] f_F = [W (tau_c - B_A f_A); r f_ref_F]`` with a cached pseudo-inverse per free
set (exact for a strictly convex QP with that active set); if the result would leave the box
(the active set was not exact) the solver's answer is kept.
"""

from __future__ import annotations

import time

import numpy as np

from lau_platform.allocation import AllocationResult, AllocationWeights, check_inputs, finish
from lau_platform.allocation.effectiveness import EffectivenessModel, rate_window
from lau_platform.allocation.pseudo_inverse import redistributed_pinv
from lau_platform.errors import AllocationError

BACKENDS = ("daqp", "osqp")
#: OSQP tolerances (absolute and relative); the active-set refinement makes the answer exact.
OSQP_EPS = 1e-9
#: Relative size of an OSQP bound multiplier above which that bound counts as active.
OSQP_ACTIVE_DUAL = 1e-6


class QpAllocator:
    """Primary allocation method (module doc). Holds the persistent solver between ticks."""

    def __init__(self, model: EffectivenessModel, weights: AllocationWeights,
                 df_n: np.ndarray, backend: str = "daqp") -> None:
        weights.validate()
        if backend not in BACKENDS and not backend.startswith("qpsolvers:"):
            raise AllocationError(
                f"QP backend: expected one of {', '.join(BACKENDS)} or 'qpsolvers:<solver>', "
                f"got {backend!r}"
            )
        if backend.startswith("qpsolvers:"):
            import qpsolvers

            name = backend.split(":", 1)[1]
            if name not in qpsolvers.available_solvers:
                raise AllocationError(
                    f"QP backend: expected an installed qpsolvers solver "
                    f"({', '.join(qpsolvers.available_solvers)}), got {name!r}"
                )
        self.backend = backend
        self.method = f"qp/{backend}"
        self.weights = weights
        self.df_n = np.asarray(df_n, dtype=float)
        self._wv = np.asarray(weights.w, dtype=float)
        self._w2 = self._wv ** 2
        self._r2 = float(weights.r) ** 2
        self._solver: object | None = None
        self.set_model(model)

    # -- set-up (once per mask) -------------------------------------------------------------
    def set_model(self, model: EffectivenessModel,
                  weights: AllocationWeights | None = None) -> None:
        """Use another in-service mask or geometry (and weights); rebuilds the solver now.

        Called when a unit goes out of service, so the next :meth:`allocate` (the same
        coordinator tick) already redistributes over the remaining units.
        """
        if weights is not None:
            weights.validate()
            self.weights = weights
            self._wv = np.asarray(weights.w, dtype=float)
            self._w2 = self._wv ** 2
            self._r2 = float(weights.r) ** 2
        if self.df_n.shape != (model.n_units,):
            raise AllocationError(
                f"rate limits: expected {model.n_units} values (one per unit), got "
                f"{self.df_n.shape}"
            )
        self.model = model
        b = model.b
        n = b.shape[1]
        self._bt_w2 = b.T * self._w2  # B^T W^2
        self._h = 2.0 * (self._bt_w2 @ b + self._r2 * np.eye(n))
        self._n = n
        self._solver = None
        self._refine_cache: dict[bytes, np.ndarray] = {}
        if n == 0:
            return
        if self.backend == "daqp":
            self._setup_daqp()
        elif self.backend == "osqp":
            self._setup_osqp()

    def _setup_daqp(self) -> None:
        import daqp

        m = daqp.Model()
        n = self._n
        big = np.full(n, 1e9)
        flag, _ = m.setup(self._h, np.zeros(n), np.zeros((0, n)), big, -big)
        if flag < 0:
            raise AllocationError(f"DAQP set-up failed with exit flag {flag} (H not positive "
                                  f"definite? weights r={self.weights.r})")
        # Bounds are projected afterwards; tighten the primal tolerance for nN work.
        m.settings = {"primal_tol": 1e-10}
        self._solver = m

    def _setup_osqp(self) -> None:
        import osqp
        import scipy.sparse as sp

        n = self._n
        m = osqp.OSQP()
        big = np.full(n, 1e9)
        p = sp.block_diag([2.0 * self._r2 * sp.eye(n), 2.0 * sp.eye(3)], format="csc")
        a = sp.bmat([[sp.csc_matrix(self._wv[:, None] * self.model.b), -sp.eye(3)],
                     [sp.eye(n), None]], format="csc")
        m.setup(P=sp.triu(p, format="csc"), q=np.zeros(n + 3), A=a,
                l=np.concatenate([np.zeros(3), -big]), u=np.concatenate([np.zeros(3), big]),
                verbose=False, eps_abs=OSQP_EPS, eps_rel=OSQP_EPS, polishing=False,
                warm_starting=True, max_iter=50000)
        self._solver = m

    # -- one tick ---------------------------------------------------------------------------
    def allocate(self, tau_c: np.ndarray, f_prev: np.ndarray, f_min: np.ndarray,
                 f_max: np.ndarray, f_ref: np.ndarray) -> AllocationResult:
        """Allocate ``tau_c`` = [Fz N, Mx N m, My N m]; arrays over all units (module doc)."""
        tau_c = np.asarray(tau_c, dtype=float)
        check_inputs(self.model, tau_c, f_prev, f_min, f_max, f_ref)
        a = self.model.active
        if a.size == self.model.n_units:  # all in service: no fancy-index copies
            lo, hi = rate_window(f_prev, self.df_n, f_min, f_max)
            f_ref_a = f_ref
        else:
            lo, hi = rate_window(f_prev[a], self.df_n[a], f_min[a], f_max[a])
            f_ref_a = f_ref[a]
        if self._n == 0:
            return finish(self.model, tau_c, np.zeros(0), lo, hi, f_min, f_max,
                          "no units in service", 0, 0.0, self.method)
        g = -2.0 * (self._bt_w2 @ tau_c + self._r2 * f_ref_a)
        self._tau, self._f_ref = tau_c, f_ref_a  # the lifted OSQP form needs them as such
        t0 = time.perf_counter()
        try:
            x, status, iters, active = self._solve(g, lo, hi)
        except Exception as exc:  # a solver crash must not stop the coordinator
            x, status, iters, active = None, f"{type(exc).__name__}: {exc}", 0, None
        if x is not None and np.all(np.isfinite(x)):
            x = self._refine(x, lo, hi, tau_c, f_ref_a, active)
        dt = time.perf_counter() - t0
        if x is None or not np.all(np.isfinite(x)):
            x, _ = redistributed_pinv(self.model.b, tau_c, f_ref_a, lo, hi,
                                      np.asarray(self.weights.w))
            status = f"fallback: {status}"
        return finish(self.model, tau_c, x, lo, hi, f_min, f_max, status, iters, dt,
                      self.method)

    def _refine(self, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, tau: np.ndarray,
                f_ref: np.ndarray, active: np.ndarray | None) -> np.ndarray:
        """Recompute the free forces from the un-squared least squares (module doc).

        ``active`` (from the solver's multipliers) marks the bounds in force; None: judge by
        the distance of ``x`` from the bounds.
        """
        if active is None:
            tol = 1e-9 * (1.0 + np.abs(x))
            active = (x <= lo + tol) | (x >= hi - tol)
        free = ~active
        if self.backend == "daqp" and np.count_nonzero(free) <= 3:
            # no null space among the free forces: H_F has the modest condition of (W B_F)^2
            # and the active-set solver's answer is already exact to round-off
            return x
        x = x.copy()
        x[active] = np.where(np.abs(x - lo) <= np.abs(x - hi), lo, hi)[active]
        if not np.any(free):
            return x
        key = free.tobytes()
        pinv = self._refine_cache.get(key)
        bf = self.model.b[:, free]
        if pinv is None:
            nf = bf.shape[1]
            stacked = np.vstack([self._wv[:, None] * bf, self.weights.r * np.eye(nf)])
            pinv = np.linalg.pinv(stacked)
            self._refine_cache[key] = pinv
        fixed = ~free
        y = np.concatenate([self._wv * (tau - self.model.b[:, fixed] @ x[fixed]),
                            self.weights.r * f_ref[free]])
        xf = pinv @ y
        if np.any(xf < lo[free]) or np.any(xf > hi[free]):
            return x  # active set not exact: keep the solver's own answer
        x[free] = xf
        return x

    def _solve(self, g: np.ndarray, lo: np.ndarray, hi: np.ndarray
               ) -> tuple[np.ndarray | None, str, int, np.ndarray | None]:
        if self.backend == "daqp":
            m = self._solver
            m.update(f=g, bupper=hi, blower=lo)  # type: ignore[attr-defined]
            x, _, flag, info = m.solve()  # type: ignore[attr-defined]
            if flag < 0:
                return None, f"daqp exit flag {flag}", int(info["iterations"]), None
            return x, "optimal", int(info["iterations"]), np.asarray(info["lam"]) != 0.0
        if self.backend == "osqp":
            m = self._solver
            n = self._n
            q = np.concatenate([-2.0 * self._r2 * self._f_ref, np.zeros(3)])
            wt = self._wv * self._tau
            m.update(q=q, l=np.concatenate([wt, lo]), u=np.concatenate([wt, hi]))  # type: ignore[attr-defined]
            res = m.solve(raise_error=False)  # type: ignore[attr-defined]
            if res.info.status not in ("solved", "solved inaccurate"):
                return None, f"osqp {res.info.status}", int(res.info.iter), None
            status = "optimal" if res.info.status == "solved" else "inaccurate"
            y = np.asarray(res.y)[3:]
            active = np.abs(y) > OSQP_ACTIVE_DUAL * max(1.0, float(np.max(np.abs(y))))
            return np.asarray(res.x)[:n], status, int(res.info.iter), active
        import qpsolvers

        name = self.backend.split(":", 1)[1]
        x = qpsolvers.solve_qp(self._h, g, lb=lo, ub=hi, solver=name)
        if x is None:
            return None, f"{name} found no solution", 0, None
        return np.asarray(x), "optimal", 0, None


def solve_qp_cold(model: EffectivenessModel, weights: AllocationWeights, tau_c: np.ndarray,
                  lo: np.ndarray, hi: np.ndarray, f_ref: np.ndarray, solver: str
                  ) -> np.ndarray:
    """The same QP over the units in service through :func:`qpsolvers.solve_qp` (benchmarks).

    Raises :class:`AllocationError` (from the solver's error) if it fails.
    """
    import qpsolvers

    b = model.b
    w2 = np.asarray(weights.w, dtype=float) ** 2
    r2 = float(weights.r) ** 2
    h = 2.0 * ((b.T * w2) @ b + r2 * np.eye(b.shape[1]))
    g = -2.0 * ((b.T * w2) @ tau_c + r2 * f_ref)
    try:
        kw = {"eps_abs": OSQP_EPS, "eps_rel": OSQP_EPS, "polish": True} if solver == "osqp" else {}
        x = qpsolvers.solve_qp(h, g, lb=lo, ub=hi, solver=solver, **kw)
    except Exception as exc:
        raise AllocationError(f"qpsolvers/{solver} failed: {exc}") from exc
    if x is None:
        raise AllocationError(f"qpsolvers/{solver}: expected a solution, got none")
    return np.asarray(x)
