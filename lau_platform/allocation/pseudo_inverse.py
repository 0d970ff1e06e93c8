"""Redistributed weighted pseudo-inverse allocation, thesis (3.10)-(3.12): fallback, cross-check.

Problem (3.10) with the offset written as a preferred share: minimise
``(f - f_ref)^T Wu (f - f_ref)`` subject to ``B f = tau_c``. Its explicit solution (3.11),
(3.12) is ``f = f_ref + B^I (tau_c - B f_ref)``, ``B^I = Wu^-1 B^T (B Wu^-1 B^T)^-1``. When a
unit leaves its box it is fixed at the violated bound (the thesis' offset vector c carries the
fixed value), its contribution is removed from ``tau_c`` and the rest is solved again, until no
free unit violates a bound ("redistribution", section 3.2). If the free units can no longer
span the wrench space, the axis-weighted least-squares solution takes over (minimum
``||W (B f - tau_c)||``, then minimum ``||f - f_ref||``), so z keeps its priority.

It is not optimal in general when bounds are active (it never releases a fixed unit), which
is why the QP is the primary method.
"""

from __future__ import annotations

import time

import numpy as np

from lau_platform.allocation import (
    AllocationResult,
    AllocationWeights,
    check_inputs,
    finish,
)
from lau_platform.allocation.effectiveness import (
    EffectivenessModel,
    numerical_rank,
    rate_window,
    weighted_pinv,
)
from lau_platform.platform_params import N_DOF


def redistributed_pinv(b: np.ndarray, tau: np.ndarray, f_ref: np.ndarray, lo: np.ndarray,
                       hi: np.ndarray, w_axis: np.ndarray,
                       w_unit_inv: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """Forces of the units of ``b`` (3 x n) and the number of redistribution passes."""
    n = b.shape[1]
    wi = np.ones(n) if w_unit_inv is None else w_unit_inv
    f = np.asarray(f_ref, dtype=float).copy()
    free = np.ones(n, dtype=bool)
    passes = 0
    while np.any(free):
        passes += 1
        idx = np.flatnonzero(free)
        bf = b[:, idx]
        rest = tau - b[:, ~free] @ f[~free]  # remove fixed units (offset c of 3.11)
        err = rest - bf @ f_ref[idx]
        if numerical_rank(bf) == N_DOF:
            f[idx] = f_ref[idx] + weighted_pinv(bf, wi[idx]) @ err  # (3.11), (3.12)
        else:
            s = np.sqrt(wi[idx])
            wb = (w_axis[:, None] * bf) * s
            f[idx] = f_ref[idx] + s * (np.linalg.pinv(wb) @ (w_axis * err))
        below = free & (f < lo)
        above = free & (f > hi)
        if not (np.any(below) or np.any(above)):
            break
        f[below] = lo[below]
        f[above] = hi[above]
        free &= ~(below | above)
    return f, passes


class PseudoInverseAllocator:
    """Allocation method: redistributed pseudo-inverse (module doc), same interface as the QP."""

    method = "pseudo-inverse"

    def __init__(self, model: EffectivenessModel, weights: AllocationWeights,
                 df_n: np.ndarray) -> None:
        weights.validate()
        self.weights = weights
        self.df_n = np.asarray(df_n, dtype=float)
        self.model = model
        self._w_axis = np.asarray(weights.w, dtype=float)

    def set_model(self, model: EffectivenessModel,
                  weights: AllocationWeights | None = None) -> None:
        """Change the in-service mask or geometry and weights (for the next call)."""
        self.model = model
        if weights is not None:
            weights.validate()
            self.weights = weights
            self._w_axis = np.asarray(weights.w, dtype=float)

    def allocate(self, tau_c: np.ndarray, f_prev: np.ndarray, f_min: np.ndarray,
                 f_max: np.ndarray, f_ref: np.ndarray) -> AllocationResult:
        """Allocate ``tau_c`` (N, N m, N m) within limits and rates; see module doc."""
        tau_c = np.asarray(tau_c, dtype=float)
        check_inputs(self.model, tau_c, f_prev, f_min, f_max, f_ref)
        a = self.model.active
        lo, hi = rate_window(f_prev[a], self.df_n[a], f_min[a], f_max[a])
        t0 = time.perf_counter()
        f, passes = redistributed_pinv(self.model.b, tau_c, f_ref[a], lo, hi,
                                       self._w_axis)
        dt = time.perf_counter() - t0
        return finish(self.model, tau_c, f, lo, hi, f_min, f_max, "optimal", passes, dt,
                      self.method)
