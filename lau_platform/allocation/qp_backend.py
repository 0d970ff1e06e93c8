"""The interface between :class:`~lau_platform.allocation.qp.QpAllocator` and its QP solvers.

A backend solves the allocation QP of :mod:`~lau_platform.allocation.qp` over the n units in
service (thesis (3.6)-(3.7) with a box):

    min_f  1/2 f^T H f + g^T f   s.t.   lo <= f <= hi,
    H = 2 (B^T W^2 B + r^2 I),   g = -2 (B^T W^2 tau_c + r^2 f_ref),

which is the least-squares problem  min ||W (B f - tau_c)||^2 + r^2 ||f - f_ref||^2.
:meth:`QpBackend.setup` runs once per in-service mask with the :class:`QpProblem` (what does
not change from tick to tick); :meth:`QpBackend.solve` runs every tick with what does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numba
import numpy as np

from lau_platform.platform_model import matvec


@dataclass(frozen=True)
class QpProblem:
    """The per-mask data of the QP (module doc) over the units in service.

    ``b`` is B (3 x n), ``w`` the diagonal of W (3), ``r`` the weight R^(1/2) (1/N);
    ``bt_w2`` = B^T W^2 and ``h`` = H serve the QP form, ``wb`` = W B the lifted
    least-squares form; ``n`` is the number of forces (units in service).
    """

    b: np.ndarray
    w: np.ndarray
    r: float
    r2: float
    bt_w2: np.ndarray
    h: np.ndarray
    wb: np.ndarray
    n: int

    @classmethod
    def build(cls, b: np.ndarray, w: np.ndarray, r: float) -> QpProblem:
        """The problem of B (3 x n), axis weights ``w`` (3) and unit weight ``r``."""
        w = np.asarray(w, dtype=float)
        r2 = float(r) ** 2
        bt_w2 = b.T * w ** 2
        h = 2.0 * (bt_w2 @ b + r2 * np.eye(b.shape[1]))
        return cls(b=b, w=w, r=r, r2=r2, bt_w2=bt_w2, h=h, wb=w[:, None] * b, n=b.shape[1])

    def gradient(self, tau_c: np.ndarray, f_ref: np.ndarray) -> np.ndarray:
        """g of the QP (module doc) for the wrench ``tau_c`` and the preferred forces."""
        g = np.empty(self.n)
        qp_gradient(self.bt_w2, self.r2, np.asarray(tau_c, dtype=float),
                    np.asarray(f_ref, dtype=float), g)
        return g


@numba.njit(cache=True)
def qp_gradient(bt_w2: np.ndarray, r2: float, tau_c: np.ndarray, f_ref: np.ndarray,
                g: np.ndarray) -> None:
    """``g = -2 (B^T W^2 tau_c + r^2 f_ref)`` of the QP (module doc; compiled)."""
    bt_tau = matvec(bt_w2, tau_c)
    for i in range(g.size):
        g[i] = -2.0 * (bt_tau[i] + r2 * f_ref[i])


#: One solve: forces ``x`` (None if the solver failed), the solver's word on the outcome
#: (``"optimal"`` when solved), iterations (0 if the solver does not report them), and the
#: bounds in force by the solver's multipliers (None if it reports none). A plain tuple: it is
#: made every tick, and a named tuple costs ~0.2 us more.
QpSolution = tuple[np.ndarray | None, str, int, np.ndarray | None]


class QpBackend(Protocol):
    """One QP solver behind :class:`~lau_platform.allocation.qp.QpAllocator`."""

    @property
    def exact_active_set(self) -> bool:
        """True if the answer is exact to round-off once the solver's active set is right
        (an active-set method on H), so that with no null space among the free forces the
        active-set refinement of :mod:`~lau_platform.allocation.qp` has nothing to add."""
        ...

    def setup(self, problem: QpProblem) -> None:
        """Prepare for ``problem`` (a new in-service mask or weights); n >= 1."""
        ...

    def solve(self, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, tau_c: np.ndarray,
              f_ref: np.ndarray) -> QpSolution:
        """Solve the QP of the last :meth:`setup` for this tick's gradient ``g`` (module doc)
        and box ``[lo, hi]``; ``tau_c`` and ``f_ref`` are the data ``g`` was made from."""
        ...
