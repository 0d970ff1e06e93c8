"""Feedback linearisation of Fig. 4.1, eqs. (4.64)-(4.68) (and (4.76)).

With ``beta(x) = m`` (4.64) and ``a(x) = F_weight + F_magnetic(x1)`` (4.65), the commanded total
force

    tau_c = F_weight + F_mag,avg(x1_hat) - F_d_hat + m v                        (4.68)

turns the motion (4.37) into ``z1' = z2, z2' = -(C/m) z2 + v`` (4.66)-(4.67): the damping is
deliberately left in the linear part. F_mag,avg comes from the guarded model (2.7) at the EKF
estimate (:func:`lau_platform.lau_model.guarded_f_mag_avg`, clamped to the band where the
printed polynomial is valid); the caller evaluates it once per tick, for this stage and for
the EKF's prediction.

The linear part enters as the force ``beta v = m v``: a unit under the platform coordinator is
commanded by a force, not by an acceleration (docs/platform.md), and it compensates its own
nonlinearity only, ``F_d_hat = 0`` here (the coordinator compensates the reported estimate).
"""

from __future__ import annotations

import numba


@numba.njit(cache=True)
def tau_c_n(weight_n: float, f_mag_avg_n: float, f_d_hat_n: float, m_v_n: float) -> float:
    """(4.68): ``(F_weight + F_mag,avg(x1_hat) - F_d_hat) + m v``, all in N."""
    return (weight_n + f_mag_avg_n - f_d_hat_n) + m_v_n
