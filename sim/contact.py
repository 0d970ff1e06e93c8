"""End-stop contact forces: the base O-ring at 0 mm and the limiter cushion at 10.5 mm.

Both are one-sided spring-dampers (Kelvin-Voigt) that can only push. The O-ring surface sits
``oring_free_mm`` (36.48 um, section 2.3.1) above the rest position 0 mm: at 0 bar the weight
and magnetic force compress it by exactly that much (its stiffness is chosen so, see the TOML),
and it relaxes as the pressure rises until the mover lifts off near 0.375 bar.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba

from lau_platform.params import ContactConfig


@dataclass(frozen=True)
class ContactParams:
    """Contact parameters in SI (m, N/m, N s/m)."""

    oring_free_m: float
    oring_k: float
    oring_c: float
    limiter_m: float
    limiter_k: float
    limiter_c: float

    @classmethod
    def from_config(cls, c: ContactConfig) -> ContactParams:
        return cls(c.oring_free_mm * 1e-3, c.oring_stiffness_n_m, c.oring_damping_n_s_m,
                   c.limiter_mm * 1e-3, c.limiter_stiffness_n_m, c.limiter_damping_n_s_m)


@numba.njit(cache=True)
def contact_force(x_m: float, v_m_s: float, oring_free_m: float, oring_k: float,
                  oring_c: float, limiter_m: float, limiter_k: float, limiter_c: float) -> float:
    """Upward contact force in N (>= 0 from the O-ring, <= 0 from the limiter).

    The single definition, compiled: the plant's RK4 kernel (``sim.lau_dynamics.rk4_substep``)
    and the platform's stage function (``sim.platform_plant.body_accel``) call it directly,
    :func:`contact_force_n` from Python.
    """
    if x_m < oring_free_m:
        f = oring_k * (oring_free_m - x_m) - oring_c * v_m_s
        return f if f > 0.0 else 0.0
    if x_m > limiter_m:
        f = -limiter_k * (x_m - limiter_m) - limiter_c * v_m_s
        return f if f < 0.0 else 0.0
    return 0.0


def contact_force_n(x_m: float, v_m_s: float, c: ContactParams) -> float:
    """:func:`contact_force` with the parameters of ``c``."""
    return contact_force(x_m, v_m_s, c.oring_free_m, c.oring_k,
                         c.oring_c, c.limiter_m, c.limiter_k, c.limiter_c)
