"""Setpoint D/A converters (dSPACE DS1104, section 2.1): clipping and 16-bit quantisation.

Pressure: 0-2 bar, 30.52 ubar per LSB; current: +-1.33 A, 40.59 uA per LSB (the thesis prints
both truncated: 30.51 ubar, 40.58 uA). Codes run over 0 .. 2^bits - 1 from ``min_value`` with
LSB = range / 2^bits (:attr:`lau_platform.params.DacChannel.lsb`), like a two's-complement
converter: 0 A is an exact code, and the output saturates one LSB below ``max_value``.

:func:`dac_quantise` is the channel as the plant's compiled sample kernel calls it, with the
constants of :attr:`Dac.consts`; :class:`Dac` calls it from Python.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from lau_platform.errors import UsageError
from lau_platform.params import DacChannel


def dac_output(value: float, ch: DacChannel, name: str = "setpoint") -> float:
    """The analogue value the DAC produces for ``value`` (same unit as the channel)."""
    if not math.isfinite(value):
        raise UsageError(f"{name}: expected a finite number, got {value!r}")
    lsb = ch.lsb
    code = round((value - ch.min_value) / lsb)
    top = 2**ch.bits - 1
    code = 0 if code < 0 else (top if code > top else code)
    return ch.min_value + code * lsb


@numba.njit(cache=True)
def dac_quantise(value: float, lo: float, lsb: float, inv_lsb: float, top: float) -> float:
    """The output for ``value``: code round((value - lo) / LSB) (half to even, as Python's
    round) clipped to [0, top], times LSB, from ``lo``; NaN for a non-finite ``value`` (the
    caller reports it). Compiled."""
    if not math.isfinite(value):
        return math.nan
    code = np.rint((value - lo) * inv_lsb)
    code = 0.0 if code < 0.0 else (top if code > top else code)
    return lo + code * lsb


class Dac:
    """A DAC channel with its constants unpacked (fast path for the plant's step)."""

    __slots__ = ("_name", "consts")

    def __init__(self, ch: DacChannel, name: str) -> None:
        #: (lo, LSB, 1 / LSB, top code): the arguments of :func:`dac_quantise` after the value
        self.consts = (float(ch.min_value), ch.lsb, 1.0 / ch.lsb, float(2**ch.bits - 1))
        self._name = name

    def __call__(self, value: float) -> float:
        out = dac_quantise(value, *self.consts)
        if out != out:
            raise self.error(value)
        return out

    def error(self, value: float) -> UsageError:
        """The error for the non-finite input ``value`` (a compiled caller reports it so)."""
        return UsageError(f"{self._name}: expected a finite number, got {value!r}")
