"""Control allocation of the LAU platform: commanded wrench -> per-unit force commands.

The effectiveness model (:mod:`.effectiveness`: B from the geometry, limits, trim, mask) is
kept apart from the methods (:mod:`.qp`, the primary constrained QP, whose solvers sit
behind the interface of :mod:`.qp_backend`, and :mod:`.pseudo_inverse`, the redistributed
pseudo-inverse of thesis (3.10)-(3.12) used as the fallback and cross-check). Every method
has the one interface ``allocate(tau_c, f_prev, f_min, f_max, f_ref) -> AllocationResult``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from lau_platform.allocation.effectiveness import EffectivenessModel
from lau_platform.errors import AllocationError
from lau_platform.platform_params import N_DOF

#: A unit counts as at a bound when within this of it (N); the QPs solve to ~1e-9 N.
BOUND_TOL_N = 1e-7


@dataclass(frozen=True)
class AllocationWeights:
    """Weights of  min ||W (B f - tau_c)||^2 + ||f - f_ref||^2_R  (diagonal W and R).

    ``w`` (3: 1/N, 1/(N m), 1/(N m)) sets the axis priority: z before tilt means w[0] times a
    typical lever arm exceeds w[1], w[2]. ``r`` (per unit, 1/N) pulls towards the static share;
    the residual it leaves when the wrench is attainable is about (r/w)^2 |f - f_ref|.
    """

    w: tuple[float, float, float]
    r: float

    def validate(self) -> None:
        """w >= 0 (a zero weight drops a DoF that cannot be held); r > 0 keeps the QP strictly
        convex whatever the geometry (r = 0 only with every w > 0)."""
        ok = len(self.w) == N_DOF and all(v >= 0 for v in self.w) and self.r >= 0
        if not ok or (self.r == 0 and not all(v > 0 for v in self.w)):
            raise AllocationError(
                f"allocation weights: expected {N_DOF} weights w >= 0 and r > 0 (or r = 0 with all "
                f"w > 0), got w={self.w}, r={self.r}"
            )


@dataclass(frozen=True)
class AllocationResult:
    """Outcome of one allocation. Arrays over *all* units (zero force for units out).

    ``unallocated = tau_c - achieved``; ``sat_low``/``sat_high`` flag units at the lower /
    upper edge of their effective box (force limit or rate limit), ``rate_limited`` those whose
    binding edge is the rate limit. ``status`` is "optimal", "fallback" (the primary solver
    failed and the pseudo-inverse answered) or the solver's own word; ``solve_time_s`` is the
    wall time of the solver call alone (not part of records: it is not deterministic).
    """

    f: np.ndarray
    achieved: np.ndarray
    unallocated: np.ndarray
    sat_low: np.ndarray
    sat_high: np.ndarray
    rate_limited: np.ndarray
    status: str
    iterations: int
    solve_time_s: float
    method: str

    @property
    def saturated(self) -> np.ndarray:
        """Per-unit flag: at either edge of its box."""
        return self.sat_low | self.sat_high

    @property
    def any_saturated(self) -> bool:
        return bool(np.any(self.sat_low) or np.any(self.sat_high))


class Allocator(Protocol):
    """The one interface every allocation method implements."""

    model: EffectivenessModel

    def allocate(self, tau_c: np.ndarray, f_prev: np.ndarray, f_min: np.ndarray,
                 f_max: np.ndarray, f_ref: np.ndarray) -> AllocationResult: ...

    def set_model(self, model: EffectivenessModel,
                  weights: AllocationWeights | None = None) -> None: ...


def finish(model: EffectivenessModel, tau_c: np.ndarray, f_act: np.ndarray, lo: np.ndarray,
           hi: np.ndarray, f_min: np.ndarray, f_max: np.ndarray, status: str, iterations: int,
           solve_time_s: float, method: str) -> AllocationResult:
    """Assemble an :class:`AllocationResult` from the forces of the units in service.

    ``lo``/``hi`` are the effective boxes of the units in service; the forces are projected
    onto them (solvers meet bounds only to their tolerance) before the wrench is computed.
    """
    f_act = np.minimum(np.maximum(f_act, lo), hi)
    n = model.n_units
    a = model.active
    achieved = model.b @ f_act
    at_lo = f_act <= lo + BOUND_TOL_N
    at_hi = f_act >= hi - BOUND_TOL_N
    everyone = a.size == n  # all units in service (the usual case): no scatter needed
    fmin_a = f_min if everyone else f_min[a]
    fmax_a = f_max if everyone else f_max[a]
    rate_a = (at_lo & (lo > fmin_a + BOUND_TOL_N)) | (at_hi & (hi < fmax_a - BOUND_TOL_N))
    if everyone:
        f, sat_low, sat_high, rate = f_act, at_lo, at_hi, rate_a
    else:
        f = np.zeros(n)
        f[a] = f_act
        sat_low = np.zeros(n, dtype=bool)
        sat_high = np.zeros(n, dtype=bool)
        rate = np.zeros(n, dtype=bool)
        sat_low[a] = at_lo
        sat_high[a] = at_hi
        rate[a] = rate_a
    return AllocationResult(
        f=f, achieved=achieved, unallocated=np.asarray(tau_c, dtype=float) - achieved,
        sat_low=sat_low, sat_high=sat_high, rate_limited=rate, status=status,
        iterations=iterations, solve_time_s=solve_time_s, method=method,
    )


def check_inputs(model: EffectivenessModel, tau_c: np.ndarray, f_prev: np.ndarray,
                 f_min: np.ndarray, f_max: np.ndarray, f_ref: np.ndarray) -> None:
    """One-line errors for wrongly shaped or non-finite allocation inputs."""
    n = model.n_units
    shapes_ok = (np.shape(tau_c) == (N_DOF,) and np.shape(f_prev) == np.shape(f_min)
                 == np.shape(f_max) == np.shape(f_ref) == (n,))
    if shapes_ok and np.isfinite(np.concatenate((tau_c, f_prev, f_min, f_max, f_ref))).all():
        return  # the common case, one vectorised check (this runs every coordinator tick)
    if np.shape(tau_c) != (N_DOF,) or not np.all(np.isfinite(tau_c)):
        raise AllocationError(f"tau_c: expected {N_DOF} finite values [Fz, Mx, My], got {tau_c!r}")
    for name, v in (("f_prev", f_prev), ("f_min", f_min), ("f_max", f_max), ("f_ref", f_ref)):
        if np.shape(v) != (n,) or not np.all(np.isfinite(v)):
            raise AllocationError(f"{name}: expected {n} finite forces (N), got {v!r}")
