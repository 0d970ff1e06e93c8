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
"""

from __future__ import annotations

import math

import numpy as np

from lau_platform.params import PressureDisturbanceConfig

_BLOCK = 4096


class PressureDisturbance:
    """The d_p generator; ``next(u_set_bar)`` returns d_p for the coming sample."""

    __slots__ = ("_buf", "_drive", "_gain", "_i", "_n", "_offset", "_phi", "_rng", "enabled")

    def __init__(self, cfg: PressureDisturbanceConfig, ts_s: float,
                 rng: np.random.Generator) -> None:
        self.enabled = cfg.enabled and (cfg.std_bar > 0.0 or cfg.offset_bar != 0.0)
        self._rng = rng
        self._phi = math.exp(-ts_s / cfg.corr_time_s)
        self._drive = cfg.std_bar * math.sqrt(max(0.0, 1.0 - self._phi * self._phi))
        self._offset = cfg.offset_bar
        self._gain = 1.0 / cfg.reference_bar
        self._buf: list[float] = []
        self._i = 0
        # start in the stationary distribution, so that a run has no warm-up transient
        self._n = float(rng.standard_normal()) * cfg.std_bar if self.enabled else 0.0

    def _w(self) -> float:
        if self._i >= len(self._buf):
            self._buf = self._rng.standard_normal(_BLOCK).tolist()
            self._i = 0
        w = self._buf[self._i]
        self._i += 1
        return w

    def value(self, u_set_bar: float) -> float:
        """d_p in bar for setpoint ``u_set_bar`` with the current state (no advance)."""
        if not self.enabled:
            return 0.0
        return u_set_bar * self._gain * (self._offset + self._n)

    def advance(self) -> None:
        """Move the coloured process on by one sample."""
        if self.enabled:
            self._n = self._phi * self._n + self._drive * self._w()
