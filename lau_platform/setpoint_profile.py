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

import numba
import numpy as np

from lau_platform.errors import DesignError
from lau_platform.kernel_state import array_of, slot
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


#: Slots of a profile's state array: rate-limited q, output m = r0, its speed and acceleration.
Q, M, SPEED, ACC = range(4)
N_STATE = 4
#: Slots of its constants array: the rate-limit step, the pole and gain of (4.4).
STEP, POLE, GAIN = range(3)
N_CONST = 3


def profile_const(design: ProfileDesign, into: np.ndarray | None = None) -> np.ndarray:
    """The constants array of :func:`profile_step` for ``design``."""
    c = array_of(N_CONST, into)
    c[STEP], c[POLE], c[GAIN] = design.step, design.pole, design.gain
    return c


@numba.njit(cache=True)
def profile_step(s: np.ndarray, c: np.ndarray, r: float, ts_s: float) -> float:
    """Advance the state ``s`` one sample towards the operator setpoint ``r``; returns r0
    (compiled; ``m(k) = p m(k-1) + g q(k-1)``, :class:`SetpointProfile`)."""
    q_prev = s[Q]
    m = c[POLE] * s[M] + c[GAIN] * q_prev                    # (4.4)
    # (4.1)-(4.3): saturate the change of q to +- r_dot_max Ts.
    q = r
    hi = q_prev + c[STEP]
    lo = q_prev - c[STEP]
    if q > hi:
        q = hi
    elif q < lo:
        q = lo
    s[Q] = q
    # Continuous-time view of the first-order filter: dm/dt = w_c (q - m), d2m/dt2 =
    # w_c (dq/dt - dm/dt) with dq/dt the rate-limited slope.
    w_c = c[GAIN] / ts_s
    speed = w_c * (q - m)
    s[ACC] = w_c * ((q - q_prev) / ts_s - speed)
    s[SPEED] = speed
    s[M] = m
    return m


@numba.njit(cache=True)
def profile_reset(s: np.ndarray, start: float) -> None:
    """Rest at ``start``: rate limiter and filter both settled there (compiled)."""
    s[Q] = start
    s[M] = start
    s[SPEED] = 0.0
    s[ACC] = 0.0


class SetpointProfile:
    """Stateful profile generator; :meth:`step` is called once per sample
    (:func:`profile_step` over the state array ``s``, a view of an owner's array if given).

    ``m(k) = p m(k-1) + g q(k-1)``: (4.4) read as a difference equation, so the output lags
    the rate-limited signal by one sample, as ``g / (z - p)`` does. Also gives the output's
    speed and acceleration (:attr:`speed`, :attr:`accel`: the setpoint's unit per second and
    per second squared) for a reference feedforward.
    """

    __slots__ = ("c", "s")

    def __init__(self, design: ProfileDesign, start: float, state: np.ndarray | None = None,
                 const: np.ndarray | None = None) -> None:
        self.s = array_of(N_STATE, state)
        self.c = profile_const(design, const)
        self.reset(start)

    def reset(self, start: float) -> None:
        """Rest at ``start``: rate limiter and filter both settled there."""
        profile_reset(self.s, float(start))

    def reset_moving(self, start: float, speed: float, ts_s: float) -> float:
        """The filter output at ``start`` moving at ``speed`` (per second), the rate-limited
        signal ``speed Ts / g`` ahead, where the output comes to rest (returned) with the
        filter's time constant if the setpoint is there: the profile of a platform taken over
        while it still moves."""
        s, gain = self.s, float(self.c[GAIN])
        s[M] = float(start)
        s[Q] = s[M] + speed * ts_s / gain
        s[SPEED] = float(speed)
        s[ACC] = -gain / ts_s * speed
        return float(s[Q])

    def shift(self, delta: float) -> None:
        """Move the whole profile state by ``delta``, keeping its speed (bumpless re-anchor)."""
        self.s[Q] += delta
        self.s[M] += delta

    output = slot(M, "r0: the internal setpoint of the last :meth:`step` (the setpoint's unit).")
    speed = slot(SPEED, "dr0/dt of the filter output, exact for (4.4): (g/Ts)(q - m), per "
                        "second.")
    accel = slot(ACC, "d^2 r0/dt^2 estimated from the filter state, used by the reference "
                      "feedforward.")

    def step(self, r: float, ts_s: float) -> float:
        """Advance one sample towards the operator setpoint ``r``; returns r0."""
        return profile_step(self.s, self.c, float(r), ts_s)
