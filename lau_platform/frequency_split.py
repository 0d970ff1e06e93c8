"""Frequency allocation of the dynamic control allocation (Fig. 3.3), eqs. (3.37)-(3.39).

``f_c,l = L(z) tau_c`` goes to the pneumatic actuator and the complement
``f_c,h = (1 - L(z)) tau_c = tau_c - f_c,l`` to the voice coil, so the total force is unchanged
by this stage. L(z) is a Butterworth low-pass designed by scipy; with order 3, 3 Hz and
Ts = 1e-4 s, ``scipy.signal.butter(3, 3, fs=1e4)`` gives exactly (3.39).

The filter runs as second-order sections (same design, better conditioned than the direct form
whose poles all sit within 2e-3 of z = 1) in a compiled kernel (numba), :func:`split_step`, over
the constants and state arrays that :class:`FrequencySplit` holds; tests/test_control_design.py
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

from lau_platform.design_cache import cached
from lau_platform.errors import DesignError
from lau_platform.kernel_state import array_of


@dataclass(frozen=True)
class SplitDesign:
    """L(z) of (3.39) as transfer function (for the design report) and as sections."""

    b: tuple[float, ...]
    a: tuple[float, ...]
    sos: tuple[tuple[float, float, float, float, float], ...]   # (b0, b1, b2, a1, a2)
    zi_unit: tuple[tuple[float, float], ...]                    # sosfilt_zi: steady state at 1
    desat_gain: float = 0.0     # g Ts of the coil desaturation integrator (0: thesis split)


@cached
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
    from scipy import signal  # (here: a cached design never imports it, design_cache)

    b, a = signal.butter(order, cutoff_hz, fs=fs)
    sos = signal.butter(order, cutoff_hz, fs=fs, output="sos")
    zi = signal.sosfilt_zi(sos)
    return SplitDesign(
        b=tuple(float(v) for v in b), a=tuple(float(v) for v in a),
        sos=tuple((float(s[0]), float(s[1]), float(s[2]), float(s[4]), float(s[5])) for s in sos),
        zi_unit=tuple((float(z[0]), float(z[1])) for z in zi),
        desat_gain=float(desaturation_rad_s) * ts_s,
    )


#: Slots of the constants array: the desaturation gain g Ts, then the sections' rows ``(b0,
#: b1, b2, a1, a2)``, then their steady state at a unit input (``sosfilt_zi``), two per section.
DESAT = 0
SOS = 1


def split_sizes(design: SplitDesign) -> tuple[int, int]:
    """Lengths of the state (two per section, then w) and constants arrays of ``design``."""
    n = len(design.sos)
    return 2 * n + 1, 1 + 7 * n


def split_const(design: SplitDesign, into: np.ndarray | None = None) -> np.ndarray:
    """The constants array of :func:`split_step` for ``design``."""
    n_const = split_sizes(design)[1]
    c = array_of(n_const, into)
    c[DESAT] = design.desat_gain
    n = len(design.sos)
    c[SOS:SOS + 5 * n] = np.array(design.sos, dtype=np.float64).ravel()
    c[SOS + 5 * n:] = np.array(design.zi_unit, dtype=np.float64).ravel()
    return c


@numba.njit(cache=True)
def split_step(s: np.ndarray, c: np.ndarray, tau_n: float) -> float:
    """f_c,l of (3.37) for one sample of tau_c in N (compiled): the sections of ``c`` with
    their states ``s[2j], s[2j+1]`` in place, then with the desaturation gain g Ts (0: none)
    the integrator w = ``s[-1]`` (module doc)."""
    x = tau_n
    for j in range((c.shape[0] - SOS) // 7):
        b = SOS + 5 * j
        # Transposed direct form II, as scipy.signal.sosfilt.
        y = c[b] * x + s[2 * j]
        s[2 * j] = c[b + 1] * x - c[b + 3] * y + s[2 * j + 1]
        s[2 * j + 1] = c[b + 2] * x - c[b + 4] * y
        x = y
    g = c[DESAT]
    if g != 0.0:
        x += s[-1]
        s[-1] += g * (tau_n - x)
    return x


@numba.njit(cache=True)
def split_reset(s: np.ndarray, c: np.ndarray, initial_n: float) -> None:
    """Settle the filter at a constant input ``initial_n`` (output = input, coil share 0)
    (compiled)."""
    n2 = s.shape[0] - 1
    zi = c.shape[0] - n2
    for i in range(n2):
        s[i] = c[zi + i] * initial_n
    s[-1] = 0.0     # w


class FrequencySplit:
    """Stateful L(z) and its complement; :meth:`step` returns ``(f_c,l, f_c,h)``.

    ``s`` holds the sections' states and, last, the desaturation integrator w
    (:attr:`desat_n`); ``c`` the constants (:func:`split_const`). Both are views of an owner's
    arrays if given (:func:`split_sizes` long).
    """

    __slots__ = ("c", "s")

    def __init__(self, design: SplitDesign, initial_n: float = 0.0,
                 state: np.ndarray | None = None, const: np.ndarray | None = None) -> None:
        self.s = array_of(split_sizes(design)[0], state)
        self.c = split_const(design, const)
        self.reset(initial_n)

    @property
    def desat_n(self) -> float:
        """w: coil force moved to the pneumatic share, N."""
        return float(self.s[-1])

    def reset(self, initial_n: float) -> None:
        """Settle the filter at a constant input ``initial_n`` (output = input, coil share 0)."""
        split_reset(self.s, self.c, float(initial_n))

    def step(self, tau_n: float) -> tuple[float, float]:
        """(3.37)-(3.38) for one sample of tau_c in N (:func:`split_step`)."""
        x = split_step(self.s, self.c, float(tau_n))
        return x, tau_n - x
