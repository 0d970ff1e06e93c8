"""Position sensors of the bench (section 2.1-2.2): laser interferometer and linear encoder.

Interferometer (SIOS SP-2000): reading = position + drift * t + white noise, quantised to
0.3955 nm counts. The white noise std is chosen so that, with the quantisation (variance
q^2/12 for a dithered quantiser), the rest variance per 10 s window is 0.1027 nm^2 (section
2.2): sigma^2 = 0.1027 - 0.3955^2/12 = 0.0897 nm^2, sigma = 0.300 nm. Above 1.977 mm/s the
interpolator (6.25 kHz input limit) loses counts: per sample while too fast, the counter
misses ``count_loss_fraction`` of the travel beyond the limit (whole counts, in the direction
of motion), so the reading lags the truth by a growing count error; the loss raises a sticky
fault flag (the bench would need a new reference run).

Linear encoder (Numerik Jena LIK4): 1 um counts (nearest count), no noise.
"""

from __future__ import annotations

import math

import numpy as np

from lau_platform.params import EncoderConfig, InterferometerConfig

_BLOCK = 4096


class Interferometer:
    """Interferometer state: noise stream, lost-count offset and the sticky fault flag."""

    __slots__ = ("_buf", "_i", "_inv_q", "_loss", "_q", "_rng", "_sigma", "_vmax", "drift_nm_s",
                 "fault", "lost_nm", "noise_nm")

    def __init__(self, cfg: InterferometerConfig, rng: np.random.Generator) -> None:
        self._q = cfg.resolution_nm
        self._inv_q = 1.0 / cfg.resolution_nm
        self._sigma = cfg.noise_std_nm
        self._vmax = cfg.max_speed_mm_s * 1e-3
        self._loss = cfg.count_loss_fraction
        self.drift_nm_s = cfg.drift_nm_per_s
        self._rng = rng
        self._buf: list[float] = []
        self._i = 0
        self.fault = False
        self.lost_nm = 0.0  # reading minus truth due to lost counts (nm)
        self.noise_nm = self._draw()

    def _draw(self) -> float:
        if self._i >= len(self._buf):
            self._buf = (self._rng.standard_normal(_BLOCK) * self._sigma).tolist()
            self._i = 0
        w = self._buf[self._i]
        self._i += 1
        return w

    def advance(self, v_m_s: float, ts_s: float) -> None:
        """End of a sample: count loss at speed ``v_m_s``, fresh noise for the next reading."""
        speed = abs(v_m_s)
        if speed > self._vmax:
            lost = self._loss * (speed - self._vmax) * ts_s * 1e9
            counts = math.floor(lost * self._inv_q + 0.5)
            if counts > 0:
                self.fault = True
                self.lost_nm -= math.copysign(counts * self._q, v_m_s)
        self.noise_nm = self._draw()

    def read_nm(self, x_m: float, t_s: float) -> float:
        """Reading in nm for true position ``x_m`` at time ``t_s`` (quantised)."""
        raw = x_m * 1e9 + self.drift_nm_s * t_s + self.noise_nm
        return round(raw * self._inv_q) * self._q + self.lost_nm


def encoder_read_um(x_m: float, cfg: EncoderConfig) -> float:
    """Linear-encoder reading in um: the nearest 1 um count."""
    res = cfg.resolution_um
    return round(x_m * 1e6 / res) * res
