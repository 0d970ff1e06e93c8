"""Allocation problems shared by the allocation tests: unit rings and an independent reference.

The reference solver is scipy.optimize.lsq_linear (bounded-variable least squares, BVLS) on the
stacked least-squares form of the same problem, which shares no code with lau_platform.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import lsq_linear

from lau_platform.allocation import AllocationWeights
from lau_platform.allocation.effectiveness import EffectivenessModel

#: Axis weights W and unit weight R^(1/2) of the platform config (config/npps100_6d.toml).
W_PLATFORM = AllocationWeights((1e3, 1e3, 1e3), 1e-2)


def ring(n: int, radius: float = 0.1, phase_deg: float = 90.0) -> EffectivenessModel:
    """``n`` units evenly on a circle of ``radius`` (m), the first at ``phase_deg``."""
    ang = np.deg2rad(phase_deg + 360.0 * np.arange(n) / n)
    return EffectivenessModel(tuple(radius * np.cos(ang)), tuple(radius * np.sin(ang)),
                              (True,) * n)


def reference(b: np.ndarray, tau: np.ndarray, f_ref: np.ndarray, lo: np.ndarray,
              hi: np.ndarray, w: AllocationWeights) -> np.ndarray:
    """min ||W(Bf - tau)||^2 + r^2 ||f - f_ref||^2 on [lo, hi], solved by BVLS."""
    wv = np.asarray(w.w)
    a = np.vstack([wv[:, None] * b, w.r * np.eye(b.shape[1])])
    y = np.concatenate([wv * tau, w.r * f_ref])
    free = hi > lo
    x = lo.copy()
    if np.any(free):
        y2 = y - a[:, ~free] @ lo[~free]
        sol = lsq_linear(a[:, free], y2, bounds=(lo[free], hi[free]), method="bvls",
                         tol=1e-14, max_iter=10_000)
        assert sol.status > 0, sol.message  # converged (the default max_iter = n may not)
        x[free] = sol.x
    return x


def cost(b: np.ndarray, tau: np.ndarray, f: np.ndarray, f_ref: np.ndarray,
         w: AllocationWeights) -> float:
    """The QP's objective ||W(Bf - tau)||^2 + r^2 ||f - f_ref||^2."""
    wv = np.asarray(w.w)
    return float(np.sum((wv * (b @ f - tau)) ** 2) + w.r ** 2 * np.sum((f - f_ref) ** 2))
