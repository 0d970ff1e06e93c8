"""Kalman-filter compensation of the pneumatic dynamics (Fig. 3.2), eqs. (3.42)-(3.59).

Process model (3.43): the ZOH model of G_pneumatic (2.16) extended by a virtual input x_u that is
a random walk (3.42),

    [x_u; x_act](k+1) = [[1, 0], [B~, A~]] [x_u; x_act](k) + w,   y_act = [0, C~] [x_u; x_act]

with A~, B~, C~ from :func:`lau_model.pneumatic_ss_zoh` (3.52)-(3.54; (3.53) is garbled in the
text, ZOH gives B~ = [4.4832e-5, 0.89490]^T). The "measurement" is the desired pressure command
u_c (3.44); the filter (3.45)-(3.49) then finds the input x_u whose model response follows u_c,
i.e. it over-drives the slow pneumatics. The pressure setpoint is ``u = x_u_hat`` (3.51),
(3.58). Q = diag(Q_u, Q_act) (3.50), (3.55)-(3.57), are design parameters from config.

The model is time-invariant, so the Kalman gain converges; the filter runs with its
steady-state gain, obtained from scipy's discrete Riccati solver at start-up (the recursive
P(k) of (3.46)-(3.49) converges to it within a few hundred samples from any start).
The voice-coil branch is the static inverse gain 1/K_current (3.59).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from lau_platform.design_cache import cached
from lau_platform.errors import DesignError
from lau_platform.kernel_state import array_of, slot
from lau_platform.lau_model import pneumatic_ss_zoh
from lau_platform.params import AllocationConfig, CurrentConfig, PneumaticConfig

#: States of the process model (3.43): virtual input x_u, then the two pneumatic states.
N_STATES = 3


@dataclass(frozen=True)
class KfDesign:
    """Matrices of (3.43), (3.50) and the steady-state gain."""

    a_tilde: np.ndarray        # (3.52)
    b_tilde: np.ndarray        # (3.53)
    c_tilde: np.ndarray        # (3.54)
    f: np.ndarray              # 3x3 transition of (3.43)
    h: np.ndarray              # 1x3 output of (3.43)
    q: np.ndarray              # (3.50)
    r: float                   # (3.57)
    p_prior: np.ndarray        # steady-state a-priori covariance
    gain: tuple[float, float, float]


@cached
def design_kf(al: AllocationConfig, pn: PneumaticConfig, ts_s: float) -> KfDesign:
    """Build (3.43) from the ZOH pneumatic model and solve for the steady-state gain."""
    import scipy.linalg  # (here: a cached design never imports it, design_cache)

    ss = pneumatic_ss_zoh(pn, ts_s)
    f = np.zeros((N_STATES, N_STATES))
    f[0, 0] = 1.0
    f[1:, 0] = ss.b[:, 0]
    f[1:, 1:] = ss.a
    h = np.zeros((1, N_STATES))
    h[0, 1:] = ss.c[0]
    q = np.diag([al.kf_q_u, al.kf_q_act_p, al.kf_q_act_dp])
    r = np.array([[al.kf_r]])
    try:
        p_prior = scipy.linalg.solve_discrete_are(f.T, h.T, q, r)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"KF compensation: no steady-state Kalman gain for Q={np.diag(q)}, "
                          f"R={al.kf_r}: {exc}") from exc
    k = p_prior @ h.T / float((h @ p_prior @ h.T + r)[0, 0])
    return KfDesign(a_tilde=ss.a, b_tilde=ss.b, c_tilde=ss.c, f=f, h=h, q=q, r=al.kf_r,
                    p_prior=p_prior, gain=(float(k[0, 0]), float(k[1, 0]), float(k[2, 0])))


#: Slots of the filter's state array: the estimate [x_u, x_act] of (3.43).
XU, XA1, XA2 = range(3)
#: Slots of its constants array: A~ (3.52), B~ (3.53) and the steady-state gain.
A11, A12, A21, A22, B1, B2, K0, K1, K2 = range(9)
N_CONST = 9


def kf_const(design: KfDesign, into: np.ndarray | None = None) -> np.ndarray:
    """The constants array of :func:`kf_step` for ``design``."""
    c = array_of(N_CONST, into)
    a, b = design.a_tilde, design.b_tilde
    c[A11], c[A12], c[A21], c[A22] = a[0, 0], a[0, 1], a[1, 0], a[1, 1]
    c[B1], c[B2] = b[0, 0], b[1, 0]
    c[K0], c[K1], c[K2] = design.gain
    return c


@numba.njit(cache=True)
def kf_step(s: np.ndarray, c: np.ndarray, u_c_bar: float) -> float:
    """Predict (3.45) with the last estimate ``s``, correct (3.48) with z = u_c in place;
    returns x_u_hat, the pressure setpoint (3.51), (3.58) (compiled)."""
    xu, xa1, xa2 = s[XU], s[XA1], s[XA2]
    p1 = c[B1] * xu + c[A11] * xa1 + c[A12] * xa2
    p2 = c[B2] * xu + c[A21] * xa1 + c[A22] * xa2
    inn = u_c_bar - p1
    s[XU] = xu + c[K0] * inn
    s[XA1] = p1 + c[K1] * inn
    s[XA2] = p2 + c[K2] * inn
    return s[XU]


@numba.njit(cache=True)
def kf_reset(s: np.ndarray, u0_bar: float) -> None:
    """Settle at a constant command (G_pneumatic has unit DC gain) (compiled)."""
    s[XU] = u0_bar
    s[XA1] = u0_bar
    s[XA2] = 0.0


class KfCompensation:
    """The filter (3.45)-(3.49) with its steady-state gain; :meth:`step` returns u_pressure
    (:func:`kf_step` over the state array ``s``, a view of an owner's array if given)."""

    __slots__ = ("c", "s")

    def __init__(self, design: KfDesign, u0_bar: float = 0.0, state: np.ndarray | None = None,
                 const: np.ndarray | None = None) -> None:
        self.s = array_of(N_STATES, state)
        self.c = kf_const(design, const)
        self.reset(u0_bar)

    xu = slot(XU, "Virtual input estimate x_u, bar: the pressure setpoint.")
    xa1 = slot(XA1, "Pneumatic model state 1, bar.")
    xa2 = slot(XA2, "Pneumatic model state 2, bar/s.")

    def reset(self, u0_bar: float) -> None:
        """Settle at a constant command (G_pneumatic has unit DC gain)."""
        kf_reset(self.s, float(u0_bar))

    def step(self, u_c_bar: float) -> float:
        """Predict (3.45) with the last estimate, correct (3.48) with z = u_c; returns x_u_hat."""
        return kf_step(self.s, self.c, float(u_c_bar))


def inverse_current_gain(c: CurrentConfig) -> float:
    """1/K_current of (3.59): 1.0955 on the bench."""
    return 1.0 / c.k_current
