"""PI controller with lead compensation of Fig. 4.1, eqs. (4.77)-(4.87).

``C(s) = (K_p + K_i / s) (a T s + 1) / (T s + 1)`` (4.78) on the linearised plant
``G(s) = 1 / (s (s + C/m))`` (4.77), input the position error in m, output v in m/s^2. The PI
zero cancels the damping pole, ``K_i = (C/m) K_p`` (4.81), and ``K_p = w_s^2`` puts the
double-integrator crossover at w_s (4.82). T = 1/w_p, a: (4.86)-(4.87). The thesis reports a
phase margin of 56.8 deg at 20.9 rad/s for w_s = 10, w_p = 55, a = 12.

Discretisation (scipy, Tustin): the PI integrator and the lead are separate first-order
sections so that the integrator can be frozen (anti-windup) without touching the lead state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import overload

import numba
import numpy as np

from lau_platform.design_cache import cached
from lau_platform.errors import DesignError
from lau_platform.kernel_state import array_of, slot
from lau_platform.params import PiLeadConfig, PlantConfig

#: Search grid of the crossover (rad/s): 10^-3 .. 10^6, far around any usable bandwidth.
_GRID_DECADES = (-3, 6)
_GRID_POINTS = 400
#: Tolerance of the crossover frequency (rad/s) of the bracketed root search.
_CROSSOVER_XTOL_RAD_S = 1e-12


@dataclass(frozen=True)
class PiLeadDesign:
    """Derived parameters of (4.81)-(4.87) and the loop's crossover and phase margin."""

    kp: float                      # 1/s^2 (v per m of error)
    ki: float                      # 1/s^3
    t_s: float                     # T of the lead
    a: float
    lead_b: tuple[float, float]    # Tustin lead: y = b0 e + b1 e(k-1) - a1 y(k-1)
    lead_a1: float
    crossover_rad_s: float
    phase_margin_deg: float


@overload
def loop_gain(w: float, d_kp: float, d_ki: float, t: float, a: float, c_m: float) -> complex: ...
@overload
def loop_gain(w: np.ndarray, d_kp: float, d_ki: float, t: float, a: float,
              c_m: float) -> np.ndarray: ...
def loop_gain(w: np.ndarray | float, d_kp: float, d_ki: float, t: float, a: float,
              c_m: float) -> np.ndarray | complex:
    """L(jw) = C(jw) G(jw), (4.79), without assuming the pole-zero cancellation."""
    s = 1j * np.asarray(w, dtype=float)
    c = (d_kp + d_ki / s) * (a * t * s + 1.0) / (t * s + 1.0)
    return c / (s * (s + c_m))


@cached
def design_pi_lead(p: PiLeadConfig, plant: PlantConfig, ts_s: float) -> PiLeadDesign:
    """Derive K_p, K_i (4.81)-(4.82), discretise the lead, compute crossover and phase margin."""
    from scipy import optimize, signal  # (here: a cached design never imports scipy)

    c_m = plant.c_damp_n_s_m / plant.mass_kg
    kp = p.omega_s_rad_s**2                                  # (4.82)
    ki = c_m * kp                                            # (4.81)
    t = 1.0 / p.omega_p_rad_s                                # (4.86)
    a = p.lead_ratio_a                                       # (4.87)
    num, den, _ = signal.cont2discrete(([a * t, 1.0], [t, 1.0]), ts_s, method="bilinear")
    num = np.atleast_1d(np.squeeze(num)) / den[0]
    den = np.asarray(den, dtype=float) / den[0]

    def mag_minus_one(w: float) -> float:
        return float(abs(loop_gain(w, kp, ki, t, a, c_m))) - 1.0

    # |L| falls monotonically from +inf; bracket the 0 dB crossing on a log grid.
    grid = np.logspace(*_GRID_DECADES, _GRID_POINTS)
    mags = np.abs(loop_gain(grid, kp, ki, t, a, c_m))
    idx = np.nonzero(mags < 1.0)[0]
    if idx.size == 0 or idx[0] == 0:
        raise DesignError(f"PI-lead: no 0 dB crossover found for w_s={p.omega_s_rad_s} rad/s")
    try:
        wc = optimize.brentq(mag_minus_one, grid[idx[0] - 1], grid[idx[0]],
                             xtol=_CROSSOVER_XTOL_RAD_S)
    except ValueError as exc:
        raise DesignError(f"PI-lead: crossover search failed: {exc}") from exc
    # phase margin = 180 deg + arg L(j w_c)
    pm = 180.0 + math.degrees(float(np.angle(loop_gain(wc, kp, ki, t, a, c_m))))
    return PiLeadDesign(kp=kp, ki=ki, t_s=t, a=a, lead_b=(float(num[0]), float(num[1])),
                        lead_a1=float(den[1]), crossover_rad_s=float(wc),
                        phase_margin_deg=float(pm))


#: Slots of the controller's state array: K_i int(e) (m/s^2), e(k-1) (m), the PI output
#: and the lead output of the previous sample (m/s^2).
INTEGRAL, E_PREV, U_PREV, Y_PREV = range(4)
N_STATE = 4
#: Slots of its constants array: K_p, Ts K_i / 2 (Tustin), the lead's b0, b1, a1.
KP, HALF_TS_KI, B0, B1, A1 = range(5)
N_CONST = 5


def pi_lead_const(design: PiLeadDesign, ts_s: float, into: np.ndarray | None = None
                  ) -> np.ndarray:
    """The constants array of :func:`pi_lead_step` for ``design``."""
    c = array_of(N_CONST, into)
    c[KP], c[HALF_TS_KI] = design.kp, 0.5 * ts_s * design.ki
    c[B0], c[B1] = design.lead_b
    c[A1] = design.lead_a1
    return c


@numba.njit(cache=True)
def pi_lead_step(s: np.ndarray, c: np.ndarray, error_m: float, freeze: bool) -> float:
    """One sample of C(z) over the state ``s`` (compiled): error r0 - x_hat in m -> v in
    m/s^2; the integrator holds while ``freeze``."""
    if not freeze:
        s[INTEGRAL] += c[HALF_TS_KI] * (error_m + s[E_PREV])
    s[E_PREV] = error_m
    u = c[KP] * error_m + s[INTEGRAL]
    y = c[B0] * u + c[B1] * s[U_PREV] - c[A1] * s[Y_PREV]
    s[U_PREV] = u
    s[Y_PREV] = y
    return y


class PiLeadController:
    """Discrete C(z): Tustin PI (frozen-able integrator) in series with the Tustin lead
    (:func:`pi_lead_step` over the state array ``s``, a view of an owner's array if given)."""

    __slots__ = ("c", "s")

    def __init__(self, design: PiLeadDesign, ts_s: float, state: np.ndarray | None = None,
                 const: np.ndarray | None = None) -> None:
        self.s = array_of(N_STATE, state)
        self.c = pi_lead_const(design, ts_s, const)

    def reset(self) -> None:
        self.s[:] = 0.0

    integral = slot(INTEGRAL, "K_i * int(e): m/s^2.")
    e_prev = slot(E_PREV, "Error of the previous sample, m.")
    u_prev = slot(U_PREV, "PI output of the previous sample, m/s^2.")
    y_prev = slot(Y_PREV, "Lead output of the previous sample, m/s^2.")

    def step(self, error_m: float, freeze: bool) -> float:
        """One sample: error r0 - x_hat in m -> v in m/s^2."""
        return pi_lead_step(self.s, self.c, float(error_m), bool(freeze))
