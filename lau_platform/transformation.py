"""Transformation stage of the dynamic control allocation (Fig. 3.2), eqs. (3.40)-(3.41).

Forces assigned by the frequency split become the actuators' manipulated variables:
pressure in bar, ``u_c,pressure = f_c,l / (A 1e5)`` (3.40), and coil current in mA,
``u_c,current = 1e3 f_c,h / K_motor(x1)`` (3.41). (3.41) needs ``K_motor > 0``; the printed
polynomial (2.15) turns negative above ~6.8 mm, so the caller passes the guarded K_motor
(clamped band, floored at 0.5 N/A) of :func:`lau_platform.lau_model.guarded_k_motor` at the
position estimate: the agent evaluates it once per tick for this stage, the EKF's input (4.22)
and the output stage.
"""

from __future__ import annotations

import numba

from lau_platform.params import BAR_TO_PA


@numba.njit(cache=True)
def pressure_bar(f_low_n: float, area_m2: float) -> float:
    """(3.40): pneumatic force share in N -> pressure command in bar."""
    return f_low_n / (area_m2 * BAR_TO_PA)


@numba.njit(cache=True)
def current_ma(f_high_n: float, k_motor_n_a: float) -> float:
    """(3.41): coil force share in N -> current command in mA, for the motor factor
    ``k_motor_n_a`` (N/A, > 0: the guarded K_motor at the estimate)."""
    return 1e3 * f_high_n / k_motor_n_a
