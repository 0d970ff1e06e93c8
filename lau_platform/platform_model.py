"""Nominal model of the LAU platform: geometry of the units and the rigid body they lift.

Shared by the platform coordinator (its nominal mass model and static load share) and the
simulator (the true body, with the units' spread masses); the allocation's effectiveness model
(:mod:`lau_platform.allocation.effectiveness`) builds on the same geometry.

Sign convention (right-handed platform frame, origin at the platform reference point, z up):
unit ``i`` pushes upward with force ``f_i`` at its attachment point ``(x_i, y_i)``. The wrench
``tau = [Fz, Mx, My]`` about the reference point is ``r x F`` summed over the units, with
``r = (x_i, y_i, 0)`` and ``F = (0, 0, f_i)``::

    Fz = sum f_i,   Mx = sum y_i f_i,   My = -sum x_i f_i          tau = B f   (thesis 3.9)

so ``B`` has the columns ``[1, y_i, -x_i]``. By virtual work the unit heights follow from the
pose ``q = [z, rx, ry]`` (small angles) through the same matrix: ``z_units = B^T q``, i.e.
``z_i = z + y_i rx - x_i ry`` (a positive ``rx`` lifts the units with ``y_i > 0``).

Rigid body: plate, payload and the N unit movers (rigidly attached at ``(x_i, y_i)``) about the
reference point, ``M_q = sum_k m_k a_k a_k^T + diag(0, Ixx, Iyy)`` over the bodies
(``a_k = [1, y_k, -x_k]`` at their centroids, own inertias added) and the generalised gravity
``-m_tot g a_c`` (``a_c`` at the total centroid); the equations of motion are in
:mod:`sim.platform_dynamics`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from lau_platform.errors import ModelError
from lau_platform.platform_params import N_DOF, RANK_TOL, PlatformConfig


def effectiveness_matrix(x_m: Sequence[float] | np.ndarray, y_m: Sequence[float] | np.ndarray
                         ) -> np.ndarray:
    """B (3 x N) mapping vertical unit forces to ``[Fz, Mx, My]`` (module doc, thesis 3.9)."""
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    if x.ndim != 1 or x.shape != y.shape or x.size == 0:
        raise ModelError(
            f"attachment points: expected two equal-length 1-D lists of x and y, got shapes "
            f"{x.shape} and {y.shape}"
        )
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ModelError("attachment points: expected finite coordinates, got NaN or inf")
    return np.vstack([np.ones_like(x), y, -x])


@numba.njit(cache=True)
def matvec(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``a @ v`` in compiled code, bit for bit as numpy's matmul gives it (a new array).

    Both end in the same BLAS gemv (numba's ``np.dot`` calls it too), so the kernels keep the
    rounding (FMA, order of the sums) of the numpy expressions they stand for; numpy takes a
    dot product for a single row, and an empty sum is zero.
    """
    m, n = a.shape
    if m == 0 or n == 0:
        return np.zeros(m)
    if m == 1:
        return np.array([np.dot(np.ascontiguousarray(a[0]), v)])
    return np.dot(a, v)


def numerical_rank(b: np.ndarray) -> int:
    """Rank of ``b`` with the relative tolerance :data:`~lau_platform.platform_params.RANK_TOL`."""
    if b.size == 0:
        return 0
    s = np.linalg.svd(b, compute_uv=False)
    return int(np.sum(s > RANK_TOL * max(1.0, float(s[0]))))


def weighted_pinv(b: np.ndarray, w_inv: np.ndarray | None = None) -> np.ndarray:
    """Weighted pseudo-inverse B^I = W^-1 B^T (B W^-1 B^T)^-1, thesis (3.12).

    ``w_inv`` is the diagonal of W^-1 (unit weights of (3.10)); None means W = I. ``b`` must
    have full row rank.
    """
    wi = np.ones(b.shape[1]) if w_inv is None else np.asarray(w_inv, dtype=float)
    bw = b * wi  # B W^-1 (columns scaled)
    return bw.T @ np.linalg.inv(bw @ b.T)


def static_share(b: np.ndarray, wrench: Sequence[float] | np.ndarray,
                 w_inv: np.ndarray | None = None) -> np.ndarray:
    """Static share of ``wrench`` over the columns (units) of ``b``: ``B f = wrench``.

    The weighted minimum-norm solution (3.11)-(3.12) with c = 0; for three units the unique
    solution. With a rank-deficient ``b`` the least-squares solution (minimum
    ``||B f - wrench||``, then minimum weighted norm).
    """
    tau = np.asarray(wrench, dtype=float)
    if numerical_rank(b) == N_DOF:
        return weighted_pinv(b, w_inv) @ tau
    s = np.ones(b.shape[1]) if w_inv is None else np.sqrt(w_inv)
    return s * np.linalg.lstsq(b * s, tau, rcond=None)[0]


@dataclass(frozen=True)
class RigidBody:
    """Mass properties of the platform about the reference point (module doc)."""

    mass_kg: float
    com_x_m: float
    com_y_m: float
    m_q: np.ndarray      # 3 x 3 generalised mass matrix (kg, kg m, kg m^2)
    m_q_inv: np.ndarray
    g_m_s2: float

    @property
    def gravity_wrench(self) -> np.ndarray:
        """Generalised gravity force ``-m g a_c`` = [-m g, -m g y_c, m g x_c] (N, N m)."""
        w = self.mass_kg * self.g_m_s2
        return np.array([-w, -w * self.com_y_m, w * self.com_x_m])


def rigid_body(bodies: Sequence[tuple[float, float, float, float, float]], g_m_s2: float
               ) -> RigidBody:
    """Combine ``(mass, x, y, Ixx_c, Iyy_c)`` point bodies into one :class:`RigidBody`."""
    m_q = np.zeros((N_DOF, N_DOF))
    mass = sx = sy = 0.0
    for m, x, y, ixx, iyy in bodies:
        a = np.array([1.0, y, -x])
        m_q += m * np.outer(a, a)
        m_q[1, 1] += ixx
        m_q[2, 2] += iyy
        mass += m
        sx += m * x
        sy += m * y
    if mass <= 0 or np.linalg.matrix_rank(m_q) < N_DOF:
        raise ModelError(f"platform: expected positive mass and full-rank inertia, got mass "
                         f"{mass} kg and M_q rank {np.linalg.matrix_rank(m_q)}")
    return RigidBody(mass, sx / mass, sy / mass, m_q, np.linalg.inv(m_q), g_m_s2)


def platform_body(cfg: PlatformConfig, mover_masses_kg: Sequence[float] | None = None
                  ) -> RigidBody:
    """The rigid body of ``cfg``: plate, payload and the unit movers (nominal or given)."""
    p, pl, u = cfg.platform, cfg.payload, cfg.units
    movers = [cfg.plant.mass_kg] * u.n if mover_masses_kg is None else list(mover_masses_kg)
    bodies = [(p.mass_kg, p.com_x_m, p.com_y_m, p.ixx_kg_m2, p.iyy_kg_m2)]
    if pl.mass_kg > 0:
        bodies.append((pl.mass_kg, pl.x_m, pl.y_m, pl.ixx_kg_m2, pl.iyy_kg_m2))
    bodies += [(m, x, y, 0.0, 0.0) for m, x, y in zip(movers, u.x_m, u.y_m, strict=True)]
    return rigid_body(bodies, cfg.plant.g_m_s2)
