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


class OutputStage:
    """Clipping, optional error-feedback rounding and coil compensation (module doc).

    :meth:`command` takes the pressure (bar) and current (mA) commands of one tick and returns
    what is sent; :attr:`saturated` says whether a channel clipped.
    """

    __slots__ = ("_coil_comp", "_comp_ma", "_e_i", "_e_p", "_i_hi", "_i_lo", "_i_lsb",
                 "_inv_k_current", "_p_hi", "_p_lo", "_p_lsb", "_shaping", "saturated")

    def __init__(self, dac: DacConfig, output: OutputConfig, n_per_bar: float,
                 inv_k_current: float) -> None:
        self._p_lo, self._p_lsb, self._p_hi = dac_range(dac.pressure_bar)
        self._i_lo, self._i_lsb, self._i_hi = dac_range(dac.current_a, MA_PER_A)
        self._shaping = output.dac_shaping == "error_feedback"
        self._coil_comp = output.coil_quantisation_compensation
        # mA * N/A of coil per bar of pressure error, before 1/K_motor: (3.41) of A dp.
        self._comp_ma = MA_PER_A * n_per_bar
        self._inv_k_current = inv_k_current
        self._e_p = 0.0        # error-feedback memory, bar
        self._e_i = 0.0        # error-feedback memory, mA
        self.saturated = False

    def clip_pressure(self, p_bar: float) -> float:
        """``p_bar`` limited to the pressure DAC's range."""
        return min(max(p_bar, self._p_lo), self._p_hi)

    def command(self, u_p_bar: float, u_i_ma: float, k_motor_n_a: float,
                models: PressureModels) -> tuple[float, float]:
        """Sent ``(pressure bar, current mA)`` for the commands ``u_p_bar``, ``u_i_ma``.

        ``k_motor_n_a`` is the guarded K_motor (2.15) at the estimate; ``models`` are asked for
        the pressure rounding error only with the coil compensation.
        """
        sat = False
        if self._shaping:
            want = u_p_bar + self._e_p
            p_lo = self._p_lo
            p = p_lo + round((want - p_lo) / self._p_lsb) * self._p_lsb
            if p < p_lo or p > self._p_hi:
                p = p_lo if p < p_lo else self._p_hi
                sat = True
                self._e_p = 0.0
            else:
                self._e_p = want - p
        else:
            p = u_p_bar
            if p < self._p_lo or p > self._p_hi:
                p = self._p_lo if p < self._p_lo else self._p_hi
                sat = True
        i = u_i_ma
        if self._coil_comp:
            i -= (self._comp_ma * models.rounding_error_bar() / k_motor_n_a
                  * self._inv_k_current)
        if self._shaping:
            want = i + self._e_i
            i_lo = self._i_lo
            i = i_lo + round((want - i_lo) / self._i_lsb) * self._i_lsb
            if i < i_lo or i > self._i_hi:
                i = i_lo if i < i_lo else self._i_hi
                sat = True
                self._e_i = 0.0
            else:
                self._e_i = want - i
        elif i < self._i_lo or i > self._i_hi:
            i = self._i_lo if i < self._i_lo else self._i_hi
            sat = True
        self.saturated = sat
        return p, i
