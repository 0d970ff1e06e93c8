"""Current controller block: G_current(s) = b / (s + a), eq. (2.19), integrated exactly.

The 26 kHz pole (a = 26465 1/s, tau = 37.8 us) is far too fast for explicit integration at
Ts = 100 us; its exact ZOH i(tau) = e^(-a tau) i0 + K_current (1 - e^(-a tau)) u is used at
every RK4 stage time (from :func:`lau_platform.lau_model.current_ss_zoh`).
"""

from __future__ import annotations

from dataclasses import dataclass

from lau_platform.lau_model import current_ss_zoh
from lau_platform.params import CurrentConfig


@dataclass(frozen=True)
class CurrentZoh:
    """``phi``/``gamma`` for the full sample and ``stage[j] = (phi, gamma)`` at tau_j."""

    phi: float
    gamma: float
    stage: tuple[tuple[float, float], ...]


def current_zoh(c: CurrentConfig, ts_s: float, substeps: int) -> CurrentZoh:
    """Precompute the exact discretisation of (2.19) for ``ts_s`` and the RK4 stage times."""
    phi, gamma = current_ss_zoh(c, ts_s)
    stage = [(1.0, 0.0)]
    for j in range(1, 2 * substeps + 1):
        stage.append(current_ss_zoh(c, ts_s * j / (2 * substeps)))
    return CurrentZoh(phi, gamma, tuple(stage))
