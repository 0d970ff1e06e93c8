"""Pneumatic actuator block: pressure controller + air line, G_pneumatic(s) (2.16), and d_p (2.18).

The plant integrates (2.16) exactly: with the DAC output held constant over a sample
(zero-order hold, as the dSPACE DAC does), the state [p, dp/dt] (bar, bar/s) at any time
``tau`` inside the sample is Phi(tau) z + Gamma(tau) u. ``Phi``/``Gamma`` are computed once
with :func:`lau_platform.lau_model.pneumatic_ss_zoh` (which reproduces (3.52)-(3.54)) for the
full sample and for every RK4 stage time, so the mechanics see the exact actuator output at
its stage times. The chamber pressure is u_1 + d_p, eq. (2.18)/(2.21).
"""

from __future__ import annotations

from dataclasses import dataclass

from lau_platform.lau_model import pneumatic_ss_zoh
from lau_platform.params import PneumaticConfig


@dataclass(frozen=True)
class PneumaticZoh:
    """Exact ZOH of (2.16): full-sample matrices and output rows at stage fractions.

    ``stage[j] = (phi11, phi12, gamma1)`` gives p(tau_j) = phi11 z1 + phi12 z2 + gamma1 u for
    ``tau_j = j * ts / (2 * substeps)``, j = 0 .. 2*substeps.
    """

    a11: float
    a12: float
    a21: float
    a22: float
    b1: float
    b2: float
    stage: tuple[tuple[float, float, float], ...]


def pneumatic_zoh(p: PneumaticConfig, ts_s: float, substeps: int) -> PneumaticZoh:
    """Precompute the exact discretisation of (2.16) for sample ``ts_s`` and RK4 stages."""
    full = pneumatic_ss_zoh(p, ts_s)
    stage = [(1.0, 0.0, 0.0)]
    for j in range(1, 2 * substeps + 1):
        tau = ts_s * j / (2 * substeps)
        d = pneumatic_ss_zoh(p, tau)
        stage.append((float(d.a[0, 0]), float(d.a[0, 1]), float(d.b[0, 0])))
    return PneumaticZoh(
        float(full.a[0, 0]), float(full.a[0, 1]), float(full.a[1, 0]), float(full.a[1, 1]),
        float(full.b[0, 0]), float(full.b[1, 0]), tuple(stage),
    )
