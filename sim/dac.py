"""Setpoint D/A converters (dSPACE DS1104, section 2.1): clipping and 16-bit quantisation.

Pressure: 0-2 bar, 30.52 ubar per LSB; current: +-1.33 A, 40.59 uA per LSB (the thesis prints
both truncated: 30.51 ubar, 40.58 uA). Codes run over 0 .. 2^bits - 1 from ``min_value`` with
LSB = range / 2^bits (:attr:`lau_platform.params.DacChannel.lsb`), like a two's-complement
converter: 0 A is an exact code, and the output saturates one LSB below ``max_value``.
"""

from __future__ import annotations

import math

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


class Dac:
    """A DAC channel with its constants unpacked (fast path for the plant's step)."""

    __slots__ = ("_inv", "_lo", "_lsb", "_name", "_top")

    def __init__(self, ch: DacChannel, name: str) -> None:
        self._lo = ch.min_value
        self._lsb = ch.lsb
        self._inv = 1.0 / ch.lsb
        self._top = 2**ch.bits - 1
        self._name = name

    def __call__(self, value: float) -> float:
        if value != value or value in (math.inf, -math.inf):
            raise UsageError(f"{self._name}: expected a finite number, got {value!r}")
        code = round((value - self._lo) * self._inv)
        top = self._top
        code = 0 if code < 0 else (top if code > top else code)
        return self._lo + code * self._lsb
