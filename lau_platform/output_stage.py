"""Output stage: between the agent's actuator commands (3.58)/(3.59) and the 16-bit DACs.

Three parts, the last two off in the thesis tuning (``[control.<tuning>.output]``,
docs/validation.md):

* range clipping to the DAC codes: ``[min, min + (2^bits - 1) LSB]`` of each channel (the top
  code is one LSB below ``max_value``, as in ``sim/dac.py``); a clipped command marks the tick
  *saturated* (anti-windup of the outer loop on the next tick);
* noise-shaped rounding to the DAC grid (``dac_shaping = "error_feedback"``): first-order error
  feedback, ``q(k) = round(u(k) + e(k-1))``, ``e(k) = u(k) + e(k-1) - q(k)``, so the rounding
  error is differenced, ``(1 - z^-1) e``: pushed to high frequencies, where the pneumatic line and
  the mover filter it out, and with no DC part (while the channel does not clip, the sum of
  the sent values follows the sum of the commands to within half an LSB); the memory is
  cleared when the channel clips;
* coil compensation of the pressure rounding (``coil_quantisation_compensation``): the coil
  cancels the force ``A (p_sent - p_ideal)`` that the nominal pneumatic model (4.23) predicts
  for the rounded and clipped pressure against the unrounded command, through (3.41) and (3.59).
"""

from __future__ import annotations

from typing import Protocol

from lau_platform.params import DacChannel, DacConfig, OutputConfig

#: mA per A: the current channel is configured in A, the agent commands mA.
MA_PER_A = 1e3


def dac_range(ch: DacChannel, scale: float = 1.0) -> tuple[float, float, float]:
    """``(lowest, LSB, highest)`` output of a DAC channel, in its unit times ``scale``."""
    hi = ch.min_value + (2**ch.bits - 1) * ch.lsb
    return ch.min_value * scale, ch.lsb * scale, hi * scale


class PressureModels(Protocol):
    """The pneumatic models (4.23) the coil compensation consults."""

    def rounding_error_bar(self) -> float:
        """``p_sent - p_ideal``, the models' pressure of the sent commands less that of the
        unrounded ones, when this tick's coil command acts (bar)."""
        ...


class DacOutput:
    """One channel of the output stage: clipping to its DAC range and, with ``shaping``, the
    first-order error-feedback rounding to its grid (module doc)."""

    __slots__ = ("_e", "hi", "lo", "lsb", "shaping")

    def __init__(self, lo: float, lsb: float, hi: float, shaping: bool) -> None:
        self.lo, self.lsb, self.hi = lo, lsb, hi
        self.shaping = shaping
        self._e = 0.0          # error-feedback memory, in the channel's unit

    def send(self, u: float) -> tuple[float, bool]:
        """``(value sent, clipped)`` for the command ``u``."""
        lo, hi = self.lo, self.hi
        if not self.shaping:
            if u < lo or u > hi:
                return (lo if u < lo else hi), True
            return u, False
        want = u + self._e
        q = lo + round((want - lo) / self.lsb) * self.lsb
        if q < lo or q > hi:
            self._e = 0.0
            return (lo if q < lo else hi), True
        self._e = want - q
        return q, False


class OutputStage:
    """Clipping, optional error-feedback rounding and coil compensation (module doc).

    :meth:`command` takes the pressure (bar) and current (mA) commands of one tick and returns
    what is sent; :attr:`saturated` says whether a channel clipped.
    """

    __slots__ = ("_coil_comp", "_comp_ma", "_inv_k_current", "current", "pressure",
                 "saturated")

    def __init__(self, dac: DacConfig, output: OutputConfig, n_per_bar: float,
                 inv_k_current: float) -> None:
        shaping = output.dac_shaping == "error_feedback"
        self.pressure = DacOutput(*dac_range(dac.pressure_bar), shaping)
        self.current = DacOutput(*dac_range(dac.current_a, MA_PER_A), shaping)
        self._coil_comp = output.coil_quantisation_compensation
        # mA * N/A of coil per bar of pressure error, before 1/K_motor: (3.41) of A dp.
        self._comp_ma = MA_PER_A * n_per_bar
        self._inv_k_current = inv_k_current
        self.saturated = False

    def clip_pressure(self, p_bar: float) -> float:
        """``p_bar`` limited to the pressure DAC's range."""
        return min(max(p_bar, self.pressure.lo), self.pressure.hi)

    def command(self, u_p_bar: float, u_i_ma: float, k_motor_n_a: float,
                models: PressureModels) -> tuple[float, float]:
        """Sent ``(pressure bar, current mA)`` for the commands ``u_p_bar``, ``u_i_ma``.

        ``k_motor_n_a`` is the guarded K_motor (2.15) at the estimate; ``models`` are asked for
        the pressure rounding error only with the coil compensation.
        """
        p, sat_p = self.pressure.send(u_p_bar)
        i = u_i_ma
        if self._coil_comp:
            i -= (self._comp_ma * models.rounding_error_bar() / k_motor_n_a
                  * self._inv_k_current)
        i, sat_i = self.current.send(i)
        self.saturated = sat_p or sat_i
        return p, i
