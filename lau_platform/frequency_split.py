"""Frequency allocation of the dynamic control allocation (Fig. 3.3), eqs. (3.37)-(3.39).

``f_c,l = L(z) tau_c`` goes to the pneumatic actuator and the complement
``f_c,h = (1 - L(z)) tau_c = tau_c - f_c,l`` to the voice coil, so the total force is unchanged
by this stage. L(z) is a Butterworth low-pass designed by scipy; with order 3, 3 Hz and
Ts = 1e-4 s, ``scipy.signal.butter(3, 3, fs=1e4)`` gives exactly (3.39).

The filter runs as second-order sections (same design, better conditioned than the direct form
whose poles all sit within 2e-3 of z = 1) in a compiled kernel (numba), :func:`split_step`, over
the coefficient and state arrays that :class:`FrequencySplit` holds; tests/test_control_design.py
and tests/test_control2.py check it against ``scipy.signal.lfilter``.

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

import numba
import numpy as np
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


@numba.njit(cache=True)
def split_step(sos: np.ndarray, z: np.ndarray, g: float, tau_n: float) -> float:
    """f_c,l of (3.37) for one sample of tau_c in N (compiled): the sections ``sos`` (rows
    ``(b0, b1, b2, a1, a2)``) with their states ``z[2j], z[2j+1]`` in place, then with ``g``
    (the desaturation gain g Ts, 0: none) the integrator w = ``z[-1]`` (module doc)."""
    x = tau_n
    for j in range(sos.shape[0]):
        # Transposed direct form II, as scipy.signal.sosfilt.
        y = sos[j, 0] * x + z[2 * j]
        z[2 * j] = sos[j, 1] * x - sos[j, 3] * y + z[2 * j + 1]
        z[2 * j + 1] = sos[j, 2] * x - sos[j, 4] * y
        x = y
    if g != 0.0:
        x += z[-1]
        z[-1] += g * (tau_n - x)
    return x


class FrequencySplit:
    """Stateful L(z) and its complement; :meth:`step` returns ``(f_c,l, f_c,h)``.

    ``_z`` holds the sections' states and, last, the desaturation integrator w (:attr:`desat_n`).
    """

    __slots__ = ("_g", "_sos", "_z", "_zi")

    def __init__(self, design: SplitDesign, initial_n: float = 0.0) -> None:
        self._sos = np.array(design.sos, dtype=np.float64)
        self._zi = np.array([*(z for zi in design.zi_unit for z in zi), 0.0], dtype=np.float64)
        self._g = design.desat_gain
        self._z = np.zeros_like(self._zi)
        self.reset(initial_n)
        # Load (or compile) the kernel now, not in the first sample: one step on a copy.
        split_step(self._sos, self._z.copy(), self._g, float(initial_n))

    @property
    def desat_n(self) -> float:
        """w: coil force moved to the pneumatic share, N."""
        return float(self._z[-1])

    def reset(self, initial_n: float) -> None:
        """Settle the filter at a constant input ``initial_n`` (output = input, coil share 0)."""
        np.multiply(self._zi, initial_n, out=self._z)
        self._z[-1] = 0.0     # w

    def step(self, tau_n: float) -> tuple[float, float]:
        """(3.37)-(3.38) for one sample of tau_c in N (:func:`split_step`)."""
        x = split_step(self._sos, self._z, self._g, tau_n)
        return x, tau_n - x
