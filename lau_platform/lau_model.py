"""The thesis' nominal LAU model: polynomials (2.5)-(2.7), (2.15), actuator models (2.16), (2.19).

These are the *controller's* model. The simulator (``sim/``) uses the same polynomials inside
their valid band but its own hysteretic, extended force curves outside it; the difference is
the model uncertainty that the disturbance observer exists for.

The coefficients are printed truncated to 4 decimals in (2.5)-(2.7), (2.15): above about 5 mm the
x^5, x^6 terms dominate their rounding error and K_motor turns negative. The ``guarded_*``
functions therefore clamp the position to the band where the polynomials are consistent with
the reported operating points and floor K_motor, which is what a controller must use.

The polynomial evaluations are compiled (numba, scalar in, scalar out): the agent calls them
every tick, and the EKF's compiled prediction (:mod:`lau_platform.disturbance_observer`) calls
the guarded derivatives from inside its kernel. tests/test_control_design.py checks them
against numpy's ``poly1d`` of the same coefficients.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from lau_platform.design_cache import cached
from lau_platform.errors import ModelError
from lau_platform.params import CurrentConfig, PneumaticConfig

# Coefficients, highest power first, x in mm, force in N (K_motor in N/A).
F_UP_COEFFS = (-0.0002, 0.0061, -0.0715, 0.3441, -0.6299, 1.6490, -1.5349)  # (2.5)
F_DOWN_COEFFS = (-0.0001, 0.0045, -0.0510, 0.2130, -0.1912, 0.9059, -1.7757)  # (2.6)
F_AVG_COEFFS = (-0.0002, 0.0053, -0.0614, 0.2793, -0.4125, 1.2795, -1.6558)  # (2.7)
K_MOTOR_COEFFS = (-0.0002, 0.0052, -0.0617, 0.3445, -0.9160, 1.1171, 2.7123)  # (2.15)

#: Band (mm) in which the printed polynomials agree with the reported operating points.
POLY_VALID_LO_MM = 0.4
POLY_VALID_HI_MM = 4.5
#: Smallest K_motor (N/A) a controller divides by; (3.41) requires K_motor > 0.
K_MOTOR_FLOOR_N_A = 0.5
#: A discretised numerator coefficient below this, relative to the largest, is a rounding
#: residue of an exact zero (a few ulps of double precision above it).
_ZERO_COEFF_REL = 1e-14


@numba.njit(cache=True)
def horner(coeffs: tuple[float, ...], x: float) -> float:
    """Evaluate a polynomial (highest power first) at scalar ``x`` (compiled)."""
    acc = 0.0
    for c in coeffs:
        acc = acc * x + c
    return acc


def derivative_coeffs(coeffs: tuple[float, ...]) -> tuple[float, ...]:
    """Coefficients of the derivative polynomial."""
    n = len(coeffs) - 1
    return tuple(c * (n - i) for i, c in enumerate(coeffs[:-1]))


DF_AVG_COEFFS = derivative_coeffs(F_AVG_COEFFS)
DK_MOTOR_COEFFS = derivative_coeffs(K_MOTOR_COEFFS)


@numba.njit(cache=True)
def f_mag_up(x_mm: float) -> float:
    """Up-branch magnetic force F_magnetic,up(x) in N, eq. (2.5) as printed."""
    return horner(F_UP_COEFFS, x_mm)


@numba.njit(cache=True)
def f_mag_down(x_mm: float) -> float:
    """Down-branch magnetic force F_magnetic,down(x) in N, eq. (2.6) as printed."""
    return horner(F_DOWN_COEFFS, x_mm)


@numba.njit(cache=True)
def f_mag_avg(x_mm: float) -> float:
    """Average magnetic force F_magnetic,avg(x) in N, eq. (2.7) as printed."""
    return horner(F_AVG_COEFFS, x_mm)


@numba.njit(cache=True)
def k_motor(x_mm: float) -> float:
    """Motor factor K_motor(x) in N/A, eq. (2.15) as printed."""
    return horner(K_MOTOR_COEFFS, x_mm)


@numba.njit(cache=True)
def _clamp(x_mm: float) -> float:
    if x_mm != x_mm:  # NaN
        raise ModelError("guarded model: position must be a number, got NaN")
    return min(max(x_mm, POLY_VALID_LO_MM), POLY_VALID_HI_MM)


@numba.njit(cache=True)
def guarded_f_mag_avg(x_mm: float) -> float:
    """(2.7) with the position clamped to the valid band [0.4, 4.5] mm (controller model)."""
    return horner(F_AVG_COEFFS, _clamp(x_mm))


@numba.njit(cache=True)
def guarded_df_mag_avg_dx_mm(x_mm: float) -> float:
    """dF_avg/dx in N/mm, zero outside the band (consistent with the clamped force)."""
    if x_mm < POLY_VALID_LO_MM or x_mm > POLY_VALID_HI_MM:
        return 0.0
    return horner(DF_AVG_COEFFS, x_mm)


@numba.njit(cache=True)
def guarded_k_motor(x_mm: float) -> float:
    """(2.15) with the position clamped to the band and the result floored at 0.5 N/A."""
    return max(horner(K_MOTOR_COEFFS, _clamp(x_mm)), K_MOTOR_FLOOR_N_A)


@numba.njit(cache=True)
def guarded_dk_motor_dx_mm(x_mm: float) -> float:
    """dK_motor/dx in N/(A mm), zero outside the band."""
    if x_mm < POLY_VALID_LO_MM or x_mm > POLY_VALID_HI_MM:
        return 0.0
    return horner(DK_MOTOR_COEFFS, x_mm)


@dataclass(frozen=True)
class DiscreteSS:
    """A discrete state-space model x+ = A x + B u, y = C x + D u."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    dt: float


def pneumatic_tf(p: PneumaticConfig) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator of G_pneumatic(s), eq. (2.16)."""
    return np.array([p.gain_k_1_s2]), np.array([1.0, p.a1_1_s, p.a0_1_s2])


@cached
def pneumatic_ss_zoh(p: PneumaticConfig, ts_s: float) -> DiscreteSS:
    """ZOH discretisation of (2.16) in the thesis' state coordinates (3.52)-(3.54).

    States: [pressure, d pressure / dt]; continuous A = [[0, 1], [-a0, -a1]], B = [0, k]^T,
    C = [1, 0] (the companion form of (2.36)). With Ts = 1e-4 s this gives
    A~ = [[0.99996, 9.9418e-5], [-0.89490, 0.98836]], B~ = [4.4832e-5, 0.89490]^T.
    """
    from scipy import signal  # (here: a cached design never imports it, design_cache)

    a = np.array([[0.0, 1.0], [-p.a0_1_s2, -p.a1_1_s]])
    b = np.array([[0.0], [p.gain_k_1_s2]])
    c = np.array([[1.0, 0.0]])
    d = np.zeros((1, 1))
    ad, bd, cd, dd, _ = signal.cont2discrete((a, b, c, d), ts_s, method="zoh")
    return DiscreteSS(ad, bd, cd, dd, ts_s)


@cached
def pneumatic_tf_zoh(p: PneumaticConfig, ts_s: float) -> tuple[np.ndarray, np.ndarray]:
    """G_pneumatic(z), eq. (4.23): ZOH of (2.16); numerator and denominator in powers of z."""
    from scipy import signal

    num, den = pneumatic_tf(p)
    numd, dend, _ = signal.cont2discrete((num, den), ts_s, method="zoh")
    numd = np.atleast_1d(np.squeeze(numd))
    # cont2discrete returns a leading ~0 coefficient for strictly proper systems; drop it.
    while (numd.size > 1
           and abs(numd[0]) < _ZERO_COEFF_REL * max(1.0, float(np.max(np.abs(numd))))):
        numd = numd[1:]
    return numd, np.asarray(dend, dtype=float)


def current_ss_zoh(c: CurrentConfig, ts_s: float) -> tuple[float, float]:
    """Exact ZOH of (2.19) as scalars (phi, gamma): i+ = phi i + gamma u."""
    phi = float(np.exp(-c.pole_a_1_s * ts_s))
    gamma = c.k_current * (1.0 - phi)
    return phi, gamma
