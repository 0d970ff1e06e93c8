"""LQR with integrator of Fig. 4.1 (one of the two linear controllers), eqs. (4.69)-(4.75).

Model (4.69): ``z = [position, speed, integral of (r0 - position)]`` of the linearised system
(4.67), ``z' = [[0, 1, 0], [0, -a, 0], [-1, 0, 0]] z + [0, 1, 0]^T v`` with the damping
``a = C/m`` of the degree of freedom, scaled by ``T = scale I`` (4.70) (``A_bar = T A T^-1,
B_bar = T B``; ``scale = 1e9``: m -> nm for a unit, rad -> nrad for a platform tilt),
ZOH-discretised at Ts and solved with scipy's discrete Riccati equation for Q (4.71), R (4.72).
The control law (4.75) is ``v = -K z`` on the scaled states; here z1 is taken relative to r0
(the integrator alone would otherwise have to carry K1 r0 at every operating point; both forms
share K and the steady state). The same design serves the unit's agent (one DoF, ``a = C/m``
of the mover) and the platform coordinator (z, rx, ry, ``a`` from the platform's damping).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numba
import numpy as np

from lau_platform.design_cache import cached
from lau_platform.errors import DesignError
from lau_platform.kernel_state import array_of, slot

#: State scaling of (4.70): T = LQR_SCALE I, m -> nm (rad -> nrad).
LQR_SCALE = 1e9
#: States of one DoF's loop (4.69): position, speed, integral of the error.
N_STATES = 3


class LqrWeights(Protocol):
    """The weights of (4.71)-(4.72) on the scaled states: Q = diag(q_pos, q_vel, q_int), R = r."""

    @property
    def q_pos(self) -> float: ...

    @property
    def q_vel(self) -> float: ...

    @property
    def q_int(self) -> float: ...

    @property
    def r(self) -> float: ...


@dataclass(frozen=True)
class LqrDesign:
    """Derived gains and closed-loop eigenvalues of (4.73)-(4.74)."""

    k: tuple[float, float, float]          # K_LQR (4.73), v per scaled position, speed, integral
    eig_z: tuple[complex, ...]             # closed-loop eigenvalues, z-plane
    eig_s: tuple[complex, ...]             # ... mapped to the s-plane, ln(z)/Ts (4.74)
    ad: np.ndarray
    bd: np.ndarray


@cached
def design_lqr(w: LqrWeights, a_damp: float, ts_s: float, scale: float = LQR_SCALE
               ) -> LqrDesign:
    """Solve the DARE of (4.69)-(4.72) for damping ``a_damp`` (1/s) and state scaling ``scale``.

    Raises :class:`DesignError` if the Riccati equation has no stabilising solution.
    """
    import scipy.linalg  # (here: a cached design never imports scipy, design_cache)
    from scipy import signal

    a = np.array([[0.0, 1.0, 0.0], [0.0, -a_damp, 0.0], [-1.0, 0.0, 0.0]])
    b = np.array([[0.0], [1.0], [0.0]])
    t = scale * np.eye(N_STATES)                            # (4.70)
    a_bar = t @ a @ np.linalg.inv(t)
    b_bar = t @ b
    ad, bd, *_ = signal.cont2discrete((a_bar, b_bar, np.eye(N_STATES), np.zeros((N_STATES, 1))),
                                      ts_s, method="zoh")
    qm = np.diag([w.q_pos, w.q_vel, w.q_int])
    rm = np.array([[w.r]])
    try:
        p = scipy.linalg.solve_discrete_are(ad, bd, qm, rm)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"LQR: the discrete Riccati equation has no stabilising solution for "
                          f"a={a_damp} 1/s, Ts={ts_s} s, Q=diag({w.q_pos}, {w.q_vel}, "
                          f"{w.q_int}), R={w.r}: {exc}") from exc
    k = np.linalg.solve(rm + bd.T @ p @ bd, bd.T @ p @ ad)
    eig_z = np.linalg.eigvals(ad - bd @ k)
    if not np.all(np.abs(eig_z) < 1.0):
        raise DesignError(f"LQR: closed loop not stable, |eig| = {np.abs(eig_z).tolist()}")
    eig_s = np.log(eig_z.astype(complex)) / ts_s
    order = np.argsort(-eig_s.real)
    return LqrDesign(
        k=(float(k[0, 0]), float(k[0, 1]), float(k[0, 2])),
        eig_z=tuple(complex(v) for v in eig_z[order]),
        eig_s=tuple(complex(v) for v in eig_s[order]), ad=ad, bd=bd,
    )


#: Slot of the controller's state array: z3 = int(r0 - x) (nm s).
INTEGRAL = 0
N_STATE = 1
#: Slots of its constants array: K_LQR (4.73) and Ts.
K1, K2, K3, TS = range(4)
N_CONST = 4


def lqr_const(design: LqrDesign, ts_s: float, into: np.ndarray | None = None) -> np.ndarray:
    """The constants array of :func:`lqr_step` for ``design``."""
    c = array_of(N_CONST, into)
    c[K1], c[K2], c[K3] = design.k
    c[TS] = ts_s
    return c


@numba.njit(cache=True)
def lqr_step(s: np.ndarray, c: np.ndarray, error_nm: float, speed_err_nm_s: float,
             freeze: bool) -> float:
    """v = -K z (4.75) over the state ``s`` (compiled): ``error_nm = x_hat - r0``,
    ``speed_err_nm_s = v_hat (- r0')``; returns v in m/s^2. The integral state z3 =
    int(r0 - x) advances by forward Euler unless ``freeze``."""
    v = -(c[K1] * error_nm + c[K2] * speed_err_nm_s + c[K3] * s[INTEGRAL])
    if not freeze:
        s[INTEGRAL] -= error_nm * c[TS]
    return v


class LqrController:
    """v = -K z (4.75) with a frozen-able integrator (anti-windup) (:func:`lqr_step` over the
    state array ``s``, a view of an owner's array if given)."""

    __slots__ = ("c", "s")

    def __init__(self, design: LqrDesign, ts_s: float, state: np.ndarray | None = None,
                 const: np.ndarray | None = None) -> None:
        self.s = array_of(N_STATE, state)
        self.c = lqr_const(design, ts_s, const)

    def reset(self) -> None:
        self.s[INTEGRAL] = 0.0

    integral_nm_s = slot(INTEGRAL, "z3 = int(r0 - x), nm s.")

    def step(self, error_nm: float, speed_err_nm_s: float, freeze: bool) -> float:
        """``error_nm = x_hat - r0``, ``speed_err_nm_s = v_hat (- r0')``; returns v in m/s^2.

        The integral state z3 = int(r0 - x) advances by forward Euler unless ``freeze``.
        """
        return lqr_step(self.s, self.c, float(error_nm), float(speed_err_nm_s), bool(freeze))
