"""Control allocation of the LAU platform: commanded wrench -> per-unit force commands.

The effectiveness model (:mod:`.effectiveness`: B from the geometry, limits, trim, mask) is
kept apart from the methods (:mod:`.qp`, the primary constrained QP, whose solvers sit
behind the interface of :mod:`.qp_backend`, and :mod:`.pseudo_inverse`, the redistributed
pseudo-inverse of thesis (3.10)-(3.12) used as the fallback and cross-check). Every method
has the one interface ``allocate(tau_c, f_prev, f_min, f_max, f_ref) -> AllocationResult``.

The per-tick arithmetic on the small arrays (force limits, rate window, the QP's gradient, the
result's wrench and flags) is compiled (numba); the functions here and in :mod:`.effectiveness`
are the Python entry points to the same kernels.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numba
import numpy as np

from lau_platform.allocation.effectiveness import EffectivenessModel
from lau_platform.errors import AllocationError
from lau_platform.platform_model import matvec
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


@numba.njit(cache=True)
def finish_into(b: np.ndarray, active: np.ndarray, tau_c: np.ndarray, f_act: np.ndarray,
                lo: np.ndarray, hi: np.ndarray, f_min: np.ndarray, f_max: np.ndarray,
                out: np.ndarray, flags: np.ndarray) -> None:
    """The arrays of :func:`finish` (compiled): ``out`` = [f (all units), achieved,
    unallocated], ``flags`` = [sat_low, sat_high, rate_limited] (each over all units).

    ``f_act`` is projected onto ``[lo, hi]`` in place; units out of service get zeros.
    """
    n = f_min.size
    for j in range(f_act.size):
        f_act[j] = min(max(f_act[j], lo[j]), hi[j])
    achieved = matvec(b, f_act)                                   # tau = B f (3.9)
    out[:n] = 0.0
    flags[:] = False
    for j in range(f_act.size):
        i = active[j]
        at_lo = f_act[j] <= lo[j] + BOUND_TOL_N
        at_hi = f_act[j] >= hi[j] - BOUND_TOL_N
        out[i] = f_act[j]
        flags[i] = at_lo
        flags[n + i] = at_hi
        # at an edge of the box that is not the force limit: the rate limit binds
        flags[2 * n + i] = ((at_lo and lo[j] > f_min[i] + BOUND_TOL_N)
                            or (at_hi and hi[j] < f_max[i] - BOUND_TOL_N))
    for k in range(N_DOF):
        out[n + k] = achieved[k]
        out[n + N_DOF + k] = tau_c[k] - achieved[k]


def finish(model: EffectivenessModel, tau_c: np.ndarray, f_act: np.ndarray, lo: np.ndarray,
           hi: np.ndarray, f_min: np.ndarray, f_max: np.ndarray, status: str, iterations: int,
           solve_time_s: float, method: str) -> AllocationResult:
    """Assemble an :class:`AllocationResult` from the forces of the units in service.

    ``lo``/``hi`` are the effective boxes of the units in service; the forces are projected
    onto them (solvers meet bounds only to their tolerance) before the wrench is computed.
    """
    n = model.n_units
    out = np.empty(n + 2 * N_DOF)
    flags = np.empty(3 * n, dtype=bool)
    finish_into(model.b, model.active, tau_c, np.array(f_act, dtype=float), lo, hi, f_min,
                f_max, out, flags)
    return result_of(out, flags, status, iterations, solve_time_s, method)


def result_of(out: np.ndarray, flags: np.ndarray, status: str, iterations: int,
              solve_time_s: float, method: str) -> AllocationResult:
    """The :class:`AllocationResult` of :func:`finish_into`'s arrays (views of them)."""
    n = flags.size // 3
    return AllocationResult(
        f=out[:n], achieved=out[n:n + N_DOF], unallocated=out[n + N_DOF:],
        sat_low=flags[:n], sat_high=flags[n:2 * n], rate_limited=flags[2 * n:], status=status,
        iterations=iterations, solve_time_s=solve_time_s, method=method,
    )


@numba.njit(cache=True)
def inputs_finite(tau_c: np.ndarray, f_prev: np.ndarray, f_min: np.ndarray, f_max: np.ndarray,
                  f_ref: np.ndarray) -> bool:
    """Whether every allocation input is finite (compiled; shapes checked by the caller)."""
    return (all_finite(tau_c) and all_finite(f_prev) and all_finite(f_min)
            and all_finite(f_max) and all_finite(f_ref))


@numba.njit(cache=True)
def all_finite(v: np.ndarray) -> bool:
    """Whether every value of ``v`` is finite (compiled: cheaper than numpy on a few)."""
    return bool(np.isfinite(v).all())


def inputs_shaped(n: int, tau_c: np.ndarray, f_prev: np.ndarray, f_min: np.ndarray,
                  f_max: np.ndarray, f_ref: np.ndarray) -> bool:
    """Whether the allocation inputs (arrays) have the shapes of ``n`` units."""
    return (tau_c.shape == (N_DOF,) and f_prev.shape == f_min.shape == f_max.shape
            == f_ref.shape == (n,))


def check_inputs(model: EffectivenessModel, tau_c: np.ndarray, f_prev: np.ndarray,
                 f_min: np.ndarray, f_max: np.ndarray, f_ref: np.ndarray) -> None:
    """One-line errors for wrongly shaped or non-finite allocation inputs."""
    n = model.n_units
    shapes_ok = (np.shape(tau_c) == (N_DOF,) and np.shape(f_prev) == np.shape(f_min)
                 == np.shape(f_max) == np.shape(f_ref) == (n,))
    if shapes_ok and inputs_finite(*(np.asarray(v, dtype=float)
                                     for v in (tau_c, f_prev, f_min, f_max, f_ref))):
        return  # the common case
    if np.shape(tau_c) != (N_DOF,) or not np.all(np.isfinite(tau_c)):
        raise AllocationError(f"tau_c: expected {N_DOF} finite values [Fz, Mx, My], got {tau_c!r}")
    for name, v in (("f_prev", f_prev), ("f_min", f_min), ("f_max", f_max), ("f_ref", f_ref)):
        if np.shape(v) != (n,) or not np.all(np.isfinite(v)):
            raise AllocationError(f"{name}: expected {n} finite forces (N), got {v!r}")
