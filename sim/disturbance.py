"""Coloured output pressure disturbance d_p of eq. (2.18), seeded.

Model (see ``docs/plant.md``): a first-order Gauss-Markov (Ornstein-Uhlenbeck) process n(t)
with stationary standard deviation ``std_bar`` and correlation time ``corr_time_s``, plus a
constant ``offset_bar``, scaled by the pressure setpoint relative to ``reference_bar``:

    d_p = (u_set / p_ref) * (offset + n),   n_{k+1} = phi n_k + std * sqrt(1 - phi^2) w_k,
    phi = exp(-Ts / corr_time),  w_k ~ N(0, 1) i.i.d.

n is discretised exactly at the sample time (so its statistics do not depend on Ts). The
scaling models the regulator's valve activity: with a 0 bar setpoint the regulator vents and
the chamber is quiet, which is how the rest measurement of section 2.2 (0.1027 nm^2) was taken;
at the calibration point (0.45 bar, Fig. 2.16) the std is ``std_bar``.

The state (n, the index into the block of draws w, the block) is one float64 array and the
constants another (layouts ``DIST_*`` below), so that the plant's compiled sample kernel uses
:func:`disturbance_value` and :func:`disturbance_advance` in place;
:class:`PressureDisturbance` owns the arrays and the seeded stream that refills the block.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from lau_platform.params import PressureDisturbanceConfig
from sim.draws import BLOCK, SeededDraws

#: State layout: n (bar), index of the next draw, then the block of draws w.
DIST_N, DIST_INDEX, DIST_DRAWS = range(3)
DIST_STATE_SIZE = DIST_DRAWS + BLOCK
#: Constants layout: enabled (1.0 / 0.0), phi, drive std * sqrt(1 - phi^2), offset, 1 / p_ref.
_ENABLED, _PHI, _DRIVE, _OFFSET, _GAIN = range(5)
DIST_CONST_SIZE = _GAIN + 1


@numba.njit(cache=True)
def disturbance_value(st: np.ndarray, c: np.ndarray, u_set_bar: float) -> float:
    """d_p in bar of (2.18) for setpoint ``u_set_bar`` with the current state (compiled)."""
    if c[_ENABLED] == 0.0:
        return 0.0
    return u_set_bar * c[_GAIN] * (c[_OFFSET] + st[DIST_N])


@numba.njit(cache=True)
def disturbance_advance(st: np.ndarray, c: np.ndarray) -> bool:
    """n_{k+1} = phi n_k + drive w_k (compiled). True once the block of draws is used up (the
    owner refills it)."""
    if c[_ENABLED] == 0.0:
        return False
    k = int(st[DIST_INDEX])
    st[DIST_N] = c[_PHI] * st[DIST_N] + c[_DRIVE] * st[DIST_DRAWS + k]
    st[DIST_INDEX] = k + 1
    return k + 1 >= BLOCK


class PressureDisturbance(SeededDraws):
    """The d_p generator: :meth:`value` for the coming sample, :meth:`advance` after it."""

    __slots__ = ("consts", "enabled")
    INDEX, DRAWS = DIST_INDEX, DIST_DRAWS

    def __init__(self, cfg: PressureDisturbanceConfig, ts_s: float,
                 rng: np.random.Generator) -> None:
        self.enabled = cfg.enabled and (cfg.std_bar > 0.0 or cfg.offset_bar != 0.0)
        super().__init__(rng, 1.0, DIST_STATE_SIZE)     # the draws are w ~ N(0, 1)
        phi = math.exp(-ts_s / cfg.corr_time_s)
        c = np.zeros(DIST_CONST_SIZE)
        c[_ENABLED] = 1.0 if self.enabled else 0.0
        c[_PHI], c[_DRIVE] = phi, cfg.std_bar * math.sqrt(max(0.0, 1.0 - phi * phi))
        c[_OFFSET], c[_GAIN] = cfg.offset_bar, 1.0 / cfg.reference_bar
        c.setflags(write=False)
        self.consts = c
        if self.enabled:
            # start in the stationary distribution, so that a run has no warm-up transient
            self.state[DIST_N] = float(rng.standard_normal()) * cfg.std_bar
            self.refill()

    def value(self, u_set_bar: float) -> float:
        """d_p in bar for setpoint ``u_set_bar`` with the current state (no advance)."""
        return disturbance_value(self.state, self.consts, u_set_bar)

    def advance(self) -> None:
        """Move the coloured process on by one sample."""
        if disturbance_advance(self.state, self.consts):
            self.refill()
