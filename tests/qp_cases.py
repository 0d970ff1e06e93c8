"""Small allocation QPs with independently computed solutions, shared by the QP backend tests.

The QP is  min ||W (B f - tau)||^2 + r^2 ||f - f_ref||^2  on a box. H and g come from the
stacked least-squares matrix A = [W B; r I] (H = 2 A^T A, g = -2 A^T [W tau; r f_ref]), and the
reference solution from enumerating, for every force, free / at its lower / at its upper bound
and keeping the assignment that meets the KKT conditions: numpy only, nothing from
lau_platform.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

#: Axis weights and unit weight of the cases: H well conditioned, so solvers agree to ~1e-12.
W = np.array([1.0, 10.0, 10.0])
R = 0.5
#: Wrench-to-force matrix of 4 units at (+-0.1, 0), (0, +-0.1) m: rows Fz, Mx = y F,
#: My = -x F (one null-space direction).
B4 = np.array([[1.0, 1.0, 1.0, 1.0],
               [0.0, 0.0, 0.1, -0.1],
               [-0.1, 0.1, 0.0, 0.0]])
TAU = np.array([40.0, 0.3, -0.5])
F_REF = np.array([9.0, 11.0, 10.0, 10.0])
#: A box so wide that it never binds (N).
WIDE_N = 1e3
#: KKT tolerance of the enumeration (relative to the size of the data).
KKT_TOL = 1e-9


@dataclass(frozen=True)
class Case:
    """One box QP: data, H and g, and the reference optimum with its active bounds."""

    b: np.ndarray
    tau: np.ndarray
    f_ref: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    h: np.ndarray
    g: np.ndarray
    x: np.ndarray
    active: np.ndarray


def qp_of(b: np.ndarray, tau: np.ndarray, f_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """H and g from the stacked least-squares form (module doc)."""
    a = np.vstack([W[:, None] * b, R * np.eye(b.shape[1])])
    y = np.concatenate([W * tau, R * f_ref])
    return 2.0 * a.T @ a, -2.0 * a.T @ y


def box_qp_by_enumeration(h: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
    """The KKT point of min 1/2 x^T H x + g^T x on [lo, hi] (H > 0) and its active bounds."""
    n = g.size
    tol = KKT_TOL * (1.0 + float(np.max(np.abs(g))))
    for assign in itertools.product((0, -1, 1), repeat=n):
        s = np.array(assign)
        free = s == 0
        x = np.where(s < 0, lo, np.where(s > 0, hi, 0.0))
        if np.any(free):
            rhs = -(g[free] + h[np.ix_(free, ~free)] @ x[~free])
            x[free] = np.linalg.solve(h[np.ix_(free, free)], rhs)
        grad = h @ x + g  # the bound multipliers: >= 0 at a lower bound, <= 0 at an upper
        inside = np.all(x >= lo - tol) and np.all(x <= hi + tol)
        if inside and np.all(grad[s < 0] >= -tol) and np.all(grad[s > 0] <= tol):
            return x, ~free
    raise AssertionError("no KKT point: H not positive definite?")


def case(kind: str, b: np.ndarray = B4) -> Case:
    """``unconstrained`` (wide box), ``upper`` (force 0 held at its upper bound) or ``both``
    (force 0 at its upper and force 1 at its lower bound)."""
    n = b.shape[1]
    tau, f_ref = TAU, F_REF[:n]
    h, g = qp_of(b, tau, f_ref)
    lo, hi = np.full(n, -WIDE_N), np.full(n, WIDE_N)
    x_free = np.linalg.solve(h, -g)
    if kind in ("upper", "both"):
        hi[0] = x_free[0] - 2.0
    if kind == "both":
        lo[1] = x_free[1] + 1.0
    x, active = box_qp_by_enumeration(h, g, lo, hi)
    return Case(b, tau, f_ref, lo, hi, h, g, x, active)


CASES = ("unconstrained", "upper", "both")
