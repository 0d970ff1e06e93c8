"""Setpoint profile of Fig. 4.1, eqs. (4.1)-(4.4): speed saturation, then a first-order low-pass.

The rate limiter (4.1)-(4.3) turns a step of the operator setpoint r into a ramp of slope
r_dot_max; the filter (4.4) ``G(z) = g / (z - p)`` smooths the corners. The thesis prints the
rounded ``0.0198 / (z - 0.9801)`` whose DC gain is 0.99497 (a 12.8 um offset at 2.555 mm), so the
pole is derived from the cut-off, ``p = exp(-w_c Ts)``, and the gain is ``g = 1 - p`` (unit DC
gain). Positions are in nm (the controller's scaled units, (4.30)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from lau_platform.errors import DesignError
from lau_platform.params import ProfileConfig


@dataclass(frozen=True)
class ProfileDesign:
    """Derived coefficients of (4.1)-(4.4)."""

    step_nm: float      # r_dot_max * Ts in nm: largest change of q per sample (4.1)-(4.2)
    pole: float         # p = exp(-w_c Ts) of (4.4)
    gain: float         # g = 1 - p: unit DC gain


def design_profile(p: ProfileConfig, ts_s: float) -> ProfileDesign:
    """Derive the rate-limit step and the filter of (4.4) from r_dot_max, w_c and Ts."""
    if not ts_s > 0:
        raise DesignError(f"setpoint profile: expected a sample time > 0 s, got {ts_s!r}")
    pole = math.exp(-p.omega_c_rad_s * ts_s)
    return ProfileDesign(step_nm=p.rate_max_mm_s * 1e6 * ts_s, pole=pole, gain=1.0 - pole)


class SetpointProfile:
    """Stateful profile generator; :meth:`step` is called once per sample.

    ``m(k) = p m(k-1) + g q(k-1)``: (4.4) read as a difference equation, so the output lags
    the rate-limited signal by one sample, as ``g / (z - p)`` does. Also tracks the output's
    first and second differences (speed, acceleration) for an optional feedforward.
    """

    __slots__ = ("_acc", "_gain", "_m", "_pole", "_q", "_speed", "_step")

    def __init__(self, design: ProfileDesign, start_nm: float) -> None:
        self._step = design.step_nm
        self._pole = design.pole
        self._gain = design.gain
        self.reset(start_nm)

    def reset(self, start_nm: float) -> None:
        """Rest at ``start_nm``: rate limiter and filter both settled there."""
        self._q = float(start_nm)
        self._m = float(start_nm)
        self._speed = 0.0
        self._acc = 0.0

    def shift(self, delta_nm: float) -> None:
        """Move the whole profile state by ``delta_nm``, keeping its speed (bumpless re-anchor)."""
        self._q += delta_nm
        self._m += delta_nm

    @property
    def output(self) -> float:
        """r0: the internal setpoint of the last :meth:`step` (the setpoint's unit)."""
        return self._m

    @property
    def speed(self) -> float:
        """dr0/dt of the filter output, exact for (4.4): (g/Ts)(q - m), per second."""
        return self._speed

    @property
    def accel(self) -> float:
        """d^2 r0/dt^2 estimated from the filter state, used by the reference feedforward."""
        return self._acc

    def step(self, r_nm: float, ts_s: float) -> float:
        """Advance one sample towards the operator setpoint ``r_nm``; returns r0 (nm)."""
        q_prev = self._q
        m = self._pole * self._m + self._gain * q_prev          # (4.4)
        # (4.1)-(4.3): saturate the change of q to +- r_dot_max Ts.
        q = r_nm
        hi = q_prev + self._step
        lo = q_prev - self._step
        if q > hi:
            q = hi
        elif q < lo:
            q = lo
        self._q = q
        # Continuous-time view of the first-order filter: dm/dt = w_c (q - m), d2m/dt2 =
        # w_c (dq/dt - dm/dt) with dq/dt the rate-limited slope.
        w_c = self._gain / ts_s
        speed = w_c * (q - m)
        self._acc = w_c * ((q - q_prev) / ts_s - speed)
        self._speed = speed
        self._m = m
        return m
