"""Setpoint profile of Fig. 4.1, eqs. (4.1)-(4.4): speed saturation, then a first-order low-pass.

The rate limiter (4.1)-(4.3) turns a step of the operator setpoint r into a ramp of slope
r_dot_max; the filter (4.4) ``G(z) = g / (z - p)`` smooths the corners. The thesis prints the
rounded ``0.0198 / (z - 0.9801)`` whose DC gain is 0.99497 (a 12.8 um offset at 2.555 mm), so the
pole is derived from the cut-off, ``p = exp(-w_c Ts)``, and the gain is ``g = 1 - p`` (unit DC
gain). The profile is unit-neutral: the rate limit, the state and every read-out are in the
setpoint's unit (per second for the speed, per second squared for the acceleration): nm for a
unit's agent (the controller's scaled units, (4.30)), m or rad for the platform coordinator's
z, rx and ry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from lau_platform.errors import DesignError
from lau_platform.params import ProfileConfig


@dataclass(frozen=True)
class ProfileDesign:
    """Derived coefficients of (4.1)-(4.4)."""

    step: float         # r_dot_max * Ts: largest change of q per sample (4.1)-(4.2)
    pole: float         # p = exp(-w_c Ts) of (4.4)
    gain: float         # g = 1 - p: unit DC gain


def design_profile(p: ProfileConfig, ts_s: float) -> ProfileDesign:
    """The profile of one unit's agent, in nm, from ``[control.<tuning>.profile]``."""
    return profile_from_rate(p.rate_max_mm_s * 1e6, p.omega_c_rad_s, ts_s)


def profile_from_rate(rate_max_per_s: float, omega_c_rad_s: float, ts_s: float
                      ) -> ProfileDesign:
    """Derive the rate-limit step and the filter of (4.4) from r_dot_max, w_c and Ts.

    ``rate_max_per_s`` is in the setpoint's unit per second (module doc).
    """
    if not ts_s > 0:
        raise DesignError(f"setpoint profile: expected a sample time > 0 s, got {ts_s!r}")
    pole = math.exp(-omega_c_rad_s * ts_s)
    return ProfileDesign(step=rate_max_per_s * ts_s, pole=pole, gain=1.0 - pole)


class SetpointProfile:
    """Stateful profile generator; :meth:`step` is called once per sample.

    ``m(k) = p m(k-1) + g q(k-1)``: (4.4) read as a difference equation, so the output lags
    the rate-limited signal by one sample, as ``g / (z - p)`` does. Also gives the output's
    speed and acceleration (:attr:`speed`, :attr:`accel`: the setpoint's unit per second and
    per second squared) for a reference feedforward.
    """

    __slots__ = ("_acc", "_gain", "_m", "_pole", "_q", "_speed", "_step")

    def __init__(self, design: ProfileDesign, start: float) -> None:
        self._step = design.step
        self._pole = design.pole
        self._gain = design.gain
        self.reset(start)

    def reset(self, start: float) -> None:
        """Rest at ``start``: rate limiter and filter both settled there."""
        self._q = float(start)
        self._m = float(start)
        self._speed = 0.0
        self._acc = 0.0

    def reset_moving(self, start: float, speed: float, ts_s: float) -> float:
        """The filter output at ``start`` moving at ``speed`` (per second), the rate-limited
        signal ``speed Ts / g`` ahead, where the output comes to rest (returned) with the
        filter's time constant if the setpoint is there: the profile of a platform taken over
        while it still moves."""
        self._m = float(start)
        self._q = self._m + speed * ts_s / self._gain
        self._speed = float(speed)
        self._acc = -self._gain / ts_s * speed
        return self._q

    def shift(self, delta: float) -> None:
        """Move the whole profile state by ``delta``, keeping its speed (bumpless re-anchor)."""
        self._q += delta
        self._m += delta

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

    def step(self, r: float, ts_s: float) -> float:
        """Advance one sample towards the operator setpoint ``r``; returns r0."""
        q_prev = self._q
        m = self._pole * self._m + self._gain * q_prev          # (4.4)
        # (4.1)-(4.3): saturate the change of q to +- r_dot_max Ts.
        q = r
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
