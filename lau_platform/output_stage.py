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

import numba
import numpy as np

from lau_platform.kernel_state import array_of, flag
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


#: Slots of a channel's constants: its range, its grid and whether it rounds noise-shaped.
LO, LSB, HI, SHAPING = range(4)
N_CHANNEL = 4
#: Slots of the output stage's state array: the two error-feedback memories (in the
#: channel's unit), then whether a channel clipped on the last command.
E_PRESSURE, E_CURRENT, SATURATED = range(3)
N_STATE = 3
#: Slots of its constants array: the pressure channel, the current channel (N_CHANNEL each),
#: then the coil compensation (on / off), mA N/A per bar (3.41) and 1/K_current (3.59).
PRESSURE, CURRENT = 0, N_CHANNEL
COIL_COMP, COMP_MA, INV_K_CURRENT = range(2 * N_CHANNEL, 2 * N_CHANNEL + 3)
N_CONST = 2 * N_CHANNEL + 3


@numba.njit(cache=True)
def dac_send(s: np.ndarray, e: int, c: np.ndarray, ch: int, u: float) -> tuple[float, bool]:
    """``(value sent, clipped)`` of the channel whose constants start at ``c[ch]`` (and error
    memory is ``s[e]``) for the command ``u`` (compiled; module doc)."""
    lo, hi = c[ch + LO], c[ch + HI]
    if c[ch + SHAPING] == 0.0:
        if u < lo or u > hi:
            return (lo if u < lo else hi), True
        return u, False
    want = u + s[e]
    lsb = c[ch + LSB]
    # rint rounds half to even, as Python's round()
    q = lo + np.rint((want - lo) / lsb) * lsb
    if q < lo or q > hi:
        s[e] = 0.0
        return (lo if q < lo else hi), True
    s[e] = want - q
    return q, False


@numba.njit(cache=True)
def output_command(s: np.ndarray, c: np.ndarray, u_p_bar: float, u_i_ma: float,
                   k_motor_n_a: float, rounding_error_bar: float) -> tuple[float, float]:
    """Sent ``(pressure bar, current mA)`` for the commands ``u_p_bar``, ``u_i_ma`` (compiled;
    :meth:`OutputStage.command`); ``rounding_error_bar`` is the models' ``p_sent - p_ideal``
    (used with the coil compensation only)."""
    p, sat_p = dac_send(s, E_PRESSURE, c, PRESSURE, u_p_bar)
    i = u_i_ma
    if c[COIL_COMP] != 0.0:
        i -= c[COMP_MA] * rounding_error_bar / k_motor_n_a * c[INV_K_CURRENT]
    i, sat_i = dac_send(s, E_CURRENT, c, CURRENT, i)
    s[SATURATED] = 1.0 if sat_p or sat_i else 0.0
    return p, i


class OutputStage:
    """Clipping, optional error-feedback rounding and coil compensation (module doc).

    :meth:`command` takes the pressure (bar) and current (mA) commands of one tick and returns
    what is sent (:func:`output_command` over the arrays ``s``, ``c``, views of an owner's
    arrays if given); :attr:`saturated` says whether a channel clipped.
    """

    __slots__ = ("c", "s")

    def __init__(self, dac: DacConfig, output: OutputConfig, n_per_bar: float,
                 inv_k_current: float, state: np.ndarray | None = None,
                 const: np.ndarray | None = None) -> None:
        self.s = array_of(N_STATE, state)
        c = self.c = array_of(N_CONST, const)
        shaping = 1.0 if output.dac_shaping == "error_feedback" else 0.0
        c[PRESSURE:PRESSURE + 3] = dac_range(dac.pressure_bar)
        c[CURRENT:CURRENT + 3] = dac_range(dac.current_a, MA_PER_A)
        c[PRESSURE + SHAPING] = c[CURRENT + SHAPING] = shaping
        c[COIL_COMP] = 1.0 if output.coil_quantisation_compensation else 0.0
        # mA * N/A of coil per bar of pressure error, before 1/K_motor: (3.41) of A dp.
        c[COMP_MA] = MA_PER_A * n_per_bar
        c[INV_K_CURRENT] = inv_k_current

    saturated = flag(SATURATED, "A channel clipped on the last command.")

    @property
    def coil_compensation(self) -> bool:
        """Does the coil cancel the pressure rounding (``coil_quantisation_compensation``)?"""
        return bool(self.c[COIL_COMP] != 0.0)

    def clip_pressure(self, p_bar: float) -> float:
        """``p_bar`` limited to the pressure DAC's range."""
        c = self.c
        return min(max(p_bar, float(c[PRESSURE + LO])), float(c[PRESSURE + HI]))

    def command(self, u_p_bar: float, u_i_ma: float, k_motor_n_a: float,
                models: PressureModels) -> tuple[float, float]:
        """Sent ``(pressure bar, current mA)`` for the commands ``u_p_bar``, ``u_i_ma``.

        ``k_motor_n_a`` is the guarded K_motor (2.15) at the estimate; ``models`` are asked for
        the pressure rounding error only with the coil compensation.
        """
        err = models.rounding_error_bar() if self.coil_compensation else 0.0
        p, i = output_command(self.s, self.c, float(u_p_bar), float(u_i_ma),
                              float(k_motor_n_a), err)
        return float(p), float(i)
