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

The interferometer's state is one float64 array (layout ``IFM_*`` below: noise, lost counts,
fault flag, the index into the block of noise draws, the block itself) and its constants
another, so that the plant's compiled sample kernel advances it in place with
:func:`ifm_advance` and reads it with :func:`ifm_read`; :class:`Interferometer` owns the
arrays and the seeded stream that refills the block.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from lau_platform.params import EncoderConfig, InterferometerConfig
from sim.draws import BLOCK, SeededDraws

#: State layout: white noise of the coming reading (nm), reading minus truth from lost counts
#: (nm), sticky fault flag (1.0 / 0.0), index of the next draw, then the block of draws (nm).
IFM_NOISE, IFM_LOST, IFM_FAULT, IFM_INDEX, IFM_DRAWS = range(5)
IFM_STATE_SIZE = IFM_DRAWS + BLOCK
#: Constants layout: count (nm) and its inverse, speed limit (m/s), loss fraction, drift (nm/s).
_Q, _INV_Q, _VMAX, _LOSS, _DRIFT = range(5)
IFM_CONST_SIZE = _DRIFT + 1


@numba.njit(cache=True)
def ifm_advance(st: np.ndarray, c: np.ndarray, v_m_s: float, ts_s: float) -> bool:
    """End of a sample (compiled): count loss at speed ``v_m_s``, the next draw as the noise of
    the coming reading. True once the block of draws is used up (the owner refills it)."""
    speed = abs(v_m_s)
    vmax = c[_VMAX]
    if speed > vmax:
        lost = c[_LOSS] * (speed - vmax) * ts_s * 1e9
        counts = math.floor(lost * c[_INV_Q] + 0.5)
        if counts > 0:
            st[IFM_FAULT] = 1.0
            st[IFM_LOST] -= math.copysign(counts * c[_Q], v_m_s)
    k = int(st[IFM_INDEX])
    st[IFM_NOISE] = st[IFM_DRAWS + k]
    st[IFM_INDEX] = k + 1
    return k + 1 >= BLOCK


@numba.njit(cache=True)
def ifm_read(st: np.ndarray, c: np.ndarray, x_m: float, t_s: float) -> float:
    """Reading in nm for true position ``x_m`` at time ``t_s``: whole counts of position +
    drift + noise, plus the lost-count error (compiled)."""
    raw = x_m * 1e9 + c[_DRIFT] * t_s + st[IFM_NOISE]
    return np.rint(raw * c[_INV_Q]) * c[_Q] + st[IFM_LOST]


class Interferometer(SeededDraws):
    """Interferometer state (module doc): noise stream, lost-count offset, sticky fault flag."""

    __slots__ = ("consts",)
    INDEX, DRAWS = IFM_INDEX, IFM_DRAWS

    def __init__(self, cfg: InterferometerConfig, rng: np.random.Generator) -> None:
        super().__init__(rng, cfg.noise_std_nm, IFM_STATE_SIZE)   # the noise in nm
        c = np.zeros(IFM_CONST_SIZE)
        c[_Q], c[_INV_Q] = cfg.resolution_nm, 1.0 / cfg.resolution_nm
        c[_VMAX], c[_LOSS] = cfg.max_speed_mm_s * 1e-3, cfg.count_loss_fraction
        c[_DRIFT] = cfg.drift_nm_per_s
        c.setflags(write=False)
        self.consts = c
        self.refill()
        self.state[IFM_NOISE] = self.state[IFM_DRAWS]  # the first reading's noise
        self.state[IFM_INDEX] = 1.0

    @property
    def drift_nm_s(self) -> float:
        return float(self.consts[_DRIFT])

    @property
    def fault(self) -> bool:
        """True once counts were lost (sticky)."""
        return bool(self.state[IFM_FAULT] != 0.0)

    @property
    def lost_nm(self) -> float:
        """Reading minus truth due to lost counts (nm)."""
        return float(self.state[IFM_LOST])

    @property
    def noise_nm(self) -> float:
        """White noise of the coming reading (nm)."""
        return float(self.state[IFM_NOISE])

    def advance(self, v_m_s: float, ts_s: float) -> None:
        """End of a sample: count loss at speed ``v_m_s``, fresh noise for the next reading."""
        if ifm_advance(self.state, self.consts, v_m_s, ts_s):
            self.refill()

    def read_nm(self, x_m: float, t_s: float) -> float:
        """Reading in nm for true position ``x_m`` at time ``t_s`` (quantised)."""
        return ifm_read(self.state, self.consts, x_m, t_s)


@numba.njit(cache=True)
def encoder_read(x_m: float, resolution_um: float) -> float:
    """Linear-encoder reading in um: the nearest count of ``resolution_um`` (compiled)."""
    # + 0.0: a count of zero is +0.0, as from Python's int-valued round (rint gives -0.0)
    return (np.rint(x_m * 1e6 / resolution_um) + 0.0) * resolution_um


def encoder_read_um(x_m: float, cfg: EncoderConfig) -> float:
    """Linear-encoder reading in um: the nearest 1 um count."""
    return encoder_read(x_m, cfg.resolution_um)
