"""Frequency allocation of the dynamic control allocation (Fig. 3.3), eqs. (3.37)-(3.39).

``f_c,l = L(z) tau_c`` goes to the pneumatic actuator and the complement
``f_c,h = (1 - L(z)) tau_c = tau_c - f_c,l`` to the voice coil, so the total force is unchanged
by this stage. L(z) is a Butterworth low-pass designed by scipy; with order 3, 3 Hz and
Ts = 1e-4 s, ``scipy.signal.butter(3, 3, fs=1e4)`` gives exactly (3.39).

The filter runs as second-order sections (same design, better conditioned than the direct form
whose poles all sit within 2e-3 of z = 1) over Python floats.

Coil desaturation (ours, off in the thesis tuning): the complement ``1 - L(s)`` of a low-pass
has only a first-order zero at s = 0, ``1 - L(s) ~ (2/w_c) s`` for the 3rd-order Butterworth,
so the coil carries ``(2/w_c) d tau/dt`` of every slow force drift (2/w_c = 0.106 s at 3 Hz):
its mean over a window of length T is ``0.106 s * (tau(T) - tau(0)) / T``, never exactly zero
while the disturbance wanders. With ``desaturation_rad_s = g > 0`` an integrator moves the coil
share into the pneumatic path,

    w(k+1) = w(k) + g Ts f_c,h(k),   f_c,l = L tau + w,   f_c,h = tau - f_c,l,

so the coil share becomes ``(1 - L(s)) s / (s + g)``: a second-order zero at DC, zero coil
force-time integral for every step of tau, and a coil that carries nothing below ~g. The sum
f_c,l + f_c,h = tau is unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from scipy import signal

from lau_platform.errors import DesignError


@dataclass(frozen=True)
class SplitDesign:
    """L(z) of (3.39) as transfer function (for the design report) and as sections."""

    b: tuple[float, ...]
    a: tuple[float, ...]
    sos: tuple[tuple[float, float, float, float, float], ...]   # (b0, b1, b2, a1, a2)
    zi_unit: tuple[tuple[float, float], ...]                    # sosfilt_zi: steady state at 1
    desat_gain: float = 0.0     # g Ts of the coil desaturation integrator (0: thesis split)


def design_split(order: int, cutoff_hz: float, ts_s: float,
                 desaturation_rad_s: float = 0.0) -> SplitDesign:
    """Design L(z) with ``scipy.signal.butter(order, cutoff_hz, fs=1/ts_s)`` (3.39), plus the
    optional coil desaturation integrator (module doc)."""
    fs = 1.0 / ts_s
    if not 0 < cutoff_hz < fs / 2:
        raise DesignError(f"frequency split: expected a cut-off in (0, {fs / 2:g}) Hz, "
                          f"got {cutoff_hz!r} Hz")
    if not 0.0 <= desaturation_rad_s < 2.0 * math.pi * cutoff_hz:
        raise DesignError(f"frequency split: expected a coil desaturation rate in [0, "
                          f"{2 * math.pi * cutoff_hz:.4g}) rad/s (below the split cut-off), "
                          f"got {desaturation_rad_s!r} rad/s")
    b, a = signal.butter(order, cutoff_hz, fs=fs)
    sos = signal.butter(order, cutoff_hz, fs=fs, output="sos")
    zi = signal.sosfilt_zi(sos)
    return SplitDesign(
        b=tuple(float(v) for v in b), a=tuple(float(v) for v in a),
        sos=tuple((float(s[0]), float(s[1]), float(s[2]), float(s[4]), float(s[5])) for s in sos),
        zi_unit=tuple((float(z[0]), float(z[1])) for z in zi),
        desat_gain=float(desaturation_rad_s) * ts_s,
    )


class FrequencySplit:
    """Stateful L(z) and its complement; :meth:`step` returns ``(f_c,l, f_c,h)``."""

    __slots__ = ("_g", "_sos", "_state", "_zi", "desat_n")

    def __init__(self, design: SplitDesign, initial_n: float = 0.0) -> None:
        self._sos = design.sos
        self._zi = design.zi_unit
        self._g = design.desat_gain
        self.reset(initial_n)

    def reset(self, initial_n: float) -> None:
        """Settle the filter at a constant input ``initial_n`` (output = input, coil share 0)."""
        self._state = [[z0 * initial_n, z1 * initial_n] for z0, z1 in self._zi]
        self.desat_n = 0.0     # w: coil force moved to the pneumatic share, N

    def step(self, tau_n: float) -> tuple[float, float]:
        """(3.37)-(3.38) for one sample of tau_c in N."""
        x = tau_n
        for (b0, b1, b2, a1, a2), st in zip(self._sos, self._state, strict=True):
            # Transposed direct form II, as scipy.signal.sosfilt.
            y = b0 * x + st[0]
            st[0] = b1 * x - a1 * y + st[1]
            st[1] = b2 * x - a2 * y
            x = y
        if self._g:
            x += self.desat_n
            self.desat_n += self._g * (tau_n - x)
        return x, tau_n - x

