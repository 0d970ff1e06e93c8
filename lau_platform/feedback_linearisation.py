"""Feedback linearisation of Fig. 4.1, eqs. (4.64)-(4.68) (and (4.76)).

With ``beta(x) = m`` (4.64) and ``a(x) = F_weight + F_magnetic(x1)`` (4.65), the commanded total
force

    tau_c = F_weight + F_mag,avg(x1_hat) - F_d_hat + m v                        (4.68)

turns the motion (4.37) into ``z1' = z2, z2' = -(C/m) z2 + v`` (4.66)-(4.67): the damping is
deliberately left in the linear part. F_mag,avg and the position come from the guarded model
(2.7) (clamped to the band where the printed polynomial is valid) and the EKF estimate.
"""

from __future__ import annotations

from lau_platform.lau_model import guarded_f_mag_avg


def compensation_force_n(x_hat_mm: float, f_d_hat_n: float, weight_n: float) -> float:
    """The model part of (4.68): F_weight + F_mag,avg(x1_hat) - F_d_hat, in N."""
    return weight_n + guarded_f_mag_avg(x_hat_mm) - f_d_hat_n


def linearising_force_n(x_hat_mm: float, f_d_hat_n: float, v_m_s2: float, mass_kg: float,
                        weight_n: float) -> float:
    """tau_c of (4.68) for the linear controller's output ``v`` (m/s^2)."""
    return compensation_force_n(x_hat_mm, f_d_hat_n, weight_n) + mass_kg * v_m_s2
