"""Effectiveness model of the LAU platform: what the units can do, kept apart from the method.

This module says *what* the actuators can produce; :mod:`~lau_platform.allocation.qp` and
:mod:`~lau_platform.allocation.pseudo_inverse` say *how* a commanded wrench is shared among
them (the split PX4's control allocator makes between effectiveness and allocation method).
The geometry, ``tau = B f`` with the columns ``[1, y_i, -x_i]`` (thesis 3.9), its sign
convention and the static share are :mod:`lau_platform.platform_model`'s; here they get the
in-service mask, the rank check with its reason, the holdable DoFs and the force limits.

Unit force bookkeeping (docs/platform.md): ``f_i`` is the force the unit applies to the rigid
body *beyond its own magnetic force*, which its agent compensates (4.64-4.68); gravity of the
whole rigid body (platform, payload and movers) is the coordinator's business.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numba
import numpy as np

from lau_platform.errors import AllocationError
from lau_platform.lau_model import guarded_f_mag_avg, guarded_k_motor
from lau_platform.params import BAR_TO_PA
from lau_platform.platform_model import (
    effectiveness_matrix,
    numerical_rank,
    static_share,
    weighted_pinv,
)
from lau_platform.platform_params import N_DOF

__all__ = [
    "DOF_NAMES",
    "ActuatorRange",
    "EffectivenessModel",
    "check_rank",
    "effectiveness_matrix",
    "force_limits",
    "holdable_dofs",
    "limit_const",
    "numerical_rank",
    "rate_window",
    "unit_force_limits",
    "weighted_pinv",
    "window_into",
]

#: Names of the three vertical degrees of freedom, in wrench / pose order.
DOF_NAMES = ("z", "rx", "ry")


def holdable_dofs(b: np.ndarray, priority: Sequence[int] = (0, 1, 2)) -> tuple[int, ...]:
    """The DoFs that can be commanded independently, chosen greedily in ``priority`` order.

    A set S of wrench components can be produced independently iff the rows S of ``b`` have
    full row rank |S|. With two units left of three (say at ``(+-a, -c)``) the rows Fz and Mx
    are proportional, so z and ry can be held but rx then follows z.
    """
    held: list[int] = []
    for k in priority:
        trial = [*held, k]
        if numerical_rank(b[trial, :]) == len(trial):
            held.append(k)
    return tuple(sorted(held))


def check_rank(b: np.ndarray, x_m: Sequence[float], y_m: Sequence[float]) -> None:
    """Refuse a geometry that cannot produce every wrench ``[Fz, Mx, My]``.

    Raises :class:`AllocationError` saying why: too few units, or points on one line (which
    cannot make a moment about that line).
    """
    n = b.shape[1]
    r = numerical_rank(b)
    if r == N_DOF:
        return
    if n < N_DOF:
        raise AllocationError(
            f"geometry: expected at least {N_DOF} units in service to produce [Fz, Mx, My], got {n}"
        )
    pts = ", ".join(f"({x:.4g}, {y:.4g})" for x, y in zip(x_m, y_m, strict=True))
    held = ", ".join(DOF_NAMES[k] for k in holdable_dofs(b))
    raise AllocationError(
        f"geometry: expected attachment points not all on one line (rank {N_DOF}), got rank {r} "
        f"for points {pts} m; only {held or 'nothing'} could be held"
    )


@dataclass(frozen=True)
class ActuatorRange:
    """What one unit's actuators can deliver (DAC ranges, section 2.1), nominal per unit."""

    area_m2: float           # chamber cross-section A (2.8)
    p_min_bar: float         # lowest pressure setpoint (DAC / regulator)
    p_max_bar: float         # highest pressure setpoint (DAC, never above supply)
    i_max_a: float           # largest coil current magnitude reached (DAC max * K_current, 2.19)
    weight_n: float = 0.0    # the unit's own mover weight, compensated by its agent (platform)

    def validate(self) -> None:
        if not (self.area_m2 > 0 and self.p_max_bar > self.p_min_bar and self.i_max_a >= 0):
            raise AllocationError(
                f"actuator range: expected area > 0, p_max > p_min, i_max >= 0, got {self}"
            )


#: Columns of :func:`limit_const`: the pressure force at p_min and p_max (N), the largest
#: coil current (A), the mover weight (N).
P_MIN_N, P_MAX_N, I_MAX_A, WEIGHT_N = range(4)


def limit_const(ranges: Sequence[ActuatorRange]) -> np.ndarray:
    """The per-unit constants (one row per unit, columns :data:`P_MIN_N` ...) of
    :func:`unit_force_limits`."""
    lim = np.empty((len(ranges), 4))
    for i, r in enumerate(ranges):
        lim[i] = (r.p_min_bar * BAR_TO_PA * r.area_m2, r.p_max_bar * BAR_TO_PA * r.area_m2,
                  r.i_max_a, r.weight_n)
    return lim


@numba.njit(cache=True)
def unit_force_limits(x_mm: np.ndarray, lim: np.ndarray, coil_ok: np.ndarray,
                      lo: np.ndarray, hi: np.ndarray) -> None:
    """``lo``, ``hi`` = the bounds of :func:`force_limits` for the constants ``lim`` of
    :func:`limit_const` (compiled)."""
    for i in range(lim.shape[0]):
        x = x_mm[i]
        fmag = guarded_f_mag_avg(x)                               # (2.7)
        coil = guarded_k_motor(x) * lim[i, I_MAX_A] if coil_ok[i] else 0.0   # (2.15)
        lo[i] = lim[i, P_MIN_N] - coil - fmag - lim[i, WEIGHT_N]   # (2.8)
        hi[i] = lim[i, P_MAX_N] + coil - fmag - lim[i, WEIGHT_N]


def force_limits(x_mm: Sequence[float] | np.ndarray, ranges: Sequence[ActuatorRange],
                 coil_ok: Sequence[bool] | np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per-unit bounds (f_min, f_max) in N of the force ``f_i`` at the current positions.

    ``u_i = p A + K_motor(x) i`` (2.8), (2.15); the agent compensates F_magnetic,avg(x) (2.7),
    and, in platform mode, its own mover weight ``m_i g`` (``ActuatorRange.weight_n``), so the
    force left for the platform is ``f_i = u_i - F_mag,avg(x_i) - m_i g``. The guarded
    polynomials of :mod:`lau_platform.lau_model` are used (the printed ones are unsafe above
    4.5 mm). ``coil_ok[i] = False`` (coil fault) removes the coil's share.
    """
    n = len(ranges)
    if len(x_mm) != n:
        raise AllocationError(f"force limits: expected {n} unit positions, got {len(x_mm)}")
    ok = np.ones(n, dtype=bool) if coil_ok is None else np.asarray(coil_ok, dtype=bool)
    lo = np.empty(n)
    hi = np.empty(n)
    unit_force_limits(np.asarray(x_mm, dtype=float), limit_const(ranges), ok, lo, hi)
    return lo, hi


@dataclass(frozen=True)
class EffectivenessModel:
    """B from the geometry, with the in-service mask applied (columns of units out removed).

    ``b_full`` has every unit; ``b`` only the units in service (``active`` are their indices).
    Construction runs the rank check on the units in service unless ``allow_deficient``: a
    platform that lost a unit keeps running on the DoFs it can still hold
    (:attr:`held_dofs`), which is a decision the caller makes explicitly.
    """

    x_m: tuple[float, ...]
    y_m: tuple[float, ...]
    in_service: tuple[bool, ...]
    allow_deficient: bool = False
    b_full: np.ndarray = field(init=False, repr=False, compare=False)
    b: np.ndarray = field(init=False, repr=False, compare=False)
    active: np.ndarray = field(init=False, repr=False, compare=False)
    rank: int = field(init=False, compare=False)
    held_dofs: tuple[int, ...] = field(init=False, compare=False)

    def __post_init__(self) -> None:
        b_full = effectiveness_matrix(self.x_m, self.y_m)
        n = b_full.shape[1]
        if len(self.in_service) != n:
            raise AllocationError(
                f"in-service mask: expected {n} flags (one per unit), got {len(self.in_service)}"
            )
        active = np.flatnonzero(np.asarray(self.in_service, dtype=bool))
        b = b_full[:, active]
        if not self.allow_deficient:
            check_rank(b, [self.x_m[i] for i in active], [self.y_m[i] for i in active])
        for name, val in (("b_full", b_full), ("b", b), ("active", active),
                          ("rank", numerical_rank(b)), ("held_dofs", holdable_dofs(b))):
            object.__setattr__(self, name, val)
        b_full.setflags(write=False)
        b.setflags(write=False)
        active.setflags(write=False)

    @property
    def n_units(self) -> int:
        return len(self.x_m)

    def with_mask(self, in_service: Sequence[bool] | np.ndarray, allow_deficient: bool | None = None
                  ) -> EffectivenessModel:
        """The same geometry with another in-service mask."""
        allow = self.allow_deficient if allow_deficient is None else allow_deficient
        return EffectivenessModel(self.x_m, self.y_m, tuple(bool(v) for v in in_service), allow)

    def unit_heights(self, pose: Sequence[float]) -> np.ndarray:
        """Small-angle unit heights z_i = z + y_i rx - x_i ry = (B^T q)_i for every unit."""
        return self.b_full.T @ np.asarray(pose, dtype=float)

    def held_dof_names(self) -> tuple[str, ...]:
        return tuple(DOF_NAMES[k] for k in self.held_dofs)

    def static_load_share(self, wrench: Sequence[float] | np.ndarray,
                          w_inv: Sequence[float] | np.ndarray | None = None) -> np.ndarray:
        """Preferred static share (trim) f_ref of ``wrench`` over all units (zeros if out).

        The weighted minimum-norm solution of ``B f = wrench`` (3.11)-(3.12) with c = 0. For
        three units it is the unique solution; with a rank-deficient set the least-squares
        solution (minimum ||B f - wrench||, then minimum norm).
        """
        f = np.zeros(self.n_units)
        wi = None if w_inv is None else np.asarray(w_inv, dtype=float)[self.active]
        f[self.active] = static_share(self.b, wrench, wi)
        return f


@numba.njit(cache=True)
def window_into(f_prev: np.ndarray, df: np.ndarray, f_min: np.ndarray, f_max: np.ndarray,
                lo: np.ndarray, hi: np.ndarray) -> bool:
    """``lo``, ``hi`` = the box of :func:`rate_window` (compiled); False if a force limit is
    empty or not finite (the box is then not made)."""
    for i in range(f_min.size):
        width = f_max[i] - f_min[i]  # finite and >= 0 iff both limits are finite and ordered
        if not (np.isfinite(width) and width >= 0.0):
            return False
    for i in range(f_min.size):
        # np.minimum / np.maximum of finite values, one unit at a time
        lo[i] = min(max(f_prev[i] - df[i], f_min[i]), f_max[i])
        hi[i] = max(min(f_prev[i] + df[i], f_max[i]), f_min[i])
    return True


def rate_window(f_prev: np.ndarray, df: np.ndarray, f_min: np.ndarray, f_max: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """Effective box ``[lo, hi]`` = force limits intersected with ``|f - f_prev| <= df``.

    When the rate window lies wholly outside the force limits (the position moved the limits
    past the previous force) the force limits win: the window is clipped into them, so the
    box is never empty. Raises if a force limit is itself empty or not finite.
    """
    n = len(f_min)
    lo = np.empty(n)
    hi = np.empty(n)
    if not window_into(np.asarray(f_prev, dtype=float), np.asarray(df, dtype=float),
                       np.asarray(f_min, dtype=float), np.asarray(f_max, dtype=float), lo, hi):
        raise_bad_limits(f_min, f_max)
    return lo, hi


def raise_bad_limits(f_min: np.ndarray, f_max: np.ndarray) -> None:
    """The error of a force limit that is empty or not finite (:func:`rate_window`)."""
    bad = [i for i in range(len(f_min)) if not f_min[i] <= f_max[i]]
    raise AllocationError(
        "force limits: expected finite f_min <= f_max per unit, got "
        + ", ".join(f"unit {i}: [{f_min[i]:g}, {f_max[i]:g}] N" for i in bad)
    )
