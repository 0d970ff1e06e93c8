"""Mechanics of one LAU: eq. (2.28) with end-stop contact, as pure functions.

    dx/dt = v
    dv/dt = (F_pneumatic + F_coil - F_weight - F_magnetic - C_damp v + F_contact) / m

with F_pneumatic = p A (2.8, 2.21; p in Pa), F_coil = K_motor(x) I (2.23), F_weight = m g
(Table 2.1). The magnetic force is history dependent (``sim.magnetic``). In the readable
functions it enters as a callable ``mag(x_mm) -> (F_magnetic [N], K_motor [N/A])`` that does
not change its memory; the compiled RK4 step :func:`rk4_substep` calls the compiled magnet
kernel :func:`sim.magnetic.preisach_force` with the magnet's table and memory arrays instead
(a callable cannot be passed into compiled code). The caller commits the accepted position
after each sub-step.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numba
import numpy as np

from lau_platform.params import BAR_TO_PA, BenchConfig
from sim.contact import ContactParams, contact_force, contact_force_n
from sim.magnetic import preisach_force

MagFn = Callable[[float], tuple[float, float]]


@dataclass(frozen=True)
class MechParams:
    """Rigid-body parameters of (2.28) in SI, plus the contact parameters."""

    mass_kg: float
    weight_n: float
    c_damp_n_s_m: float
    area_m2: float
    contact: ContactParams
    #: Flat constants for the hot loop: (O-ring free, k, c, limiter, k, c, A*1e5, m g, C, 1/m).
    hot: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        c = self.contact
        object.__setattr__(self, "hot", (
            c.oring_free_m, c.oring_k, c.oring_c, c.limiter_m, c.limiter_k, c.limiter_c,
            BAR_TO_PA * self.area_m2, self.weight_n, self.c_damp_n_s_m, 1.0 / self.mass_kg))

    def hot_array(self, k_scale: float = 1.0, f_mag_offset_n: float = 0.0) -> np.ndarray:
        """:attr:`hot` and a unit's spread (K_motor factor, F_mag offset) as the float64 array
        that :func:`rk4_substep` reads."""
        return np.array([*self.hot, k_scale, f_mag_offset_n], dtype=np.float64)

    @classmethod
    def from_config(cls, cfg: BenchConfig) -> MechParams:
        p = cfg.plant
        return cls(p.mass_kg, p.weight_n, p.c_damp_n_s_m, p.area_m2,
                   ContactParams.from_config(cfg.contact))


def unit_force_n(x_m: float, v_m_s: float, p_bar: float, i_a: float, mag: MagFn,
                 mp: MechParams, k_scale: float = 1.0, f_mag_offset_n: float = 0.0) -> float:
    """Upward force (N) the LAU applies to whatever carries its mover, weight excluded:
    ``p A + K_motor(x) I - F_magnetic - C_damp v + F_contact`` of (2.28), with K_motor scaled
    by ``k_scale`` and F_magnetic offset by ``f_mag_offset_n`` (a unit's seeded spread).

    On the bench the mover is the whole load and (2.28) adds ``- m g``; on the platform the
    mover is part of the rigid body (``sim.platform_plant``), whose gravity includes it.
    """
    fm, k = mag(x_m * 1e3)
    fm += f_mag_offset_n
    k *= k_scale
    return (p_bar * BAR_TO_PA * mp.area_m2 + k * i_a - fm - mp.c_damp_n_s_m * v_m_s
            + contact_force_n(x_m, v_m_s, mp.contact))


def accel(x_m: float, v_m_s: float, p_bar: float, i_a: float, mag: MagFn,
          mp: MechParams) -> float:
    """dv/dt of (2.28) in m/s^2 for chamber pressure ``p_bar`` and coil current ``i_a``."""
    f_mag, k_motor = mag(x_m * 1e3)
    f = (p_bar * BAR_TO_PA * mp.area_m2 + k_motor * i_a - mp.weight_n - f_mag
         - mp.c_damp_n_s_m * v_m_s + contact_force_n(x_m, v_m_s, mp.contact))
    return f / mp.mass_kg


def f(x: tuple[float, float], u: tuple[float, float], mag: MagFn,
      mp: MechParams) -> tuple[float, float]:
    """Right-hand side of (2.28): state x = (position m, speed m/s), u = (p bar, I A)."""
    return x[1], accel(x[0], x[1], u[0], u[1], mag, mp)


@numba.njit(cache=True)
def _stage_accel(x: float, v: float, p: float, i: float, hot: np.ndarray, table: np.ndarray,
                 mem: np.ndarray) -> float:
    """dv/dt of (2.28) at one RK4 stage, from the constants ``hot`` (:meth:`MechParams.hot_array`)
    and the magnet's arrays; K_motor and F_magnetic carry the unit's spread."""
    fm, k = preisach_force(table, mem, x * 1e3)
    fm += hot[11]
    k *= hot[10]
    fc = contact_force(x, v, hot[0], hot[1], hot[2], hot[3], hot[4], hot[5])
    return (p * hot[6] + k * i - hot[7] - fm - hot[8] * v + fc) * hot[9]


@numba.njit(cache=True)
def rk4_substep(x_m: float, v_m_s: float, h_s: float,
                p0: float, pm: float, p1: float, i0: float, im: float, i1: float,
                hot: np.ndarray, table: np.ndarray, mem: np.ndarray) -> tuple[float, float]:
    """One classical RK4 step of (2.28) over ``h_s`` (compiled).

    ``p0, pm, p1`` / ``i0, im, i1`` are the chamber pressure (bar) and coil current (A) at the
    start, middle and end of the step (exact actuator outputs at the stage times). ``hot`` is
    :meth:`MechParams.hot_array` (with the unit's spread), ``table`` / ``mem`` the magnet's
    (:class:`sim.magnetic.PreisachMagnet`), whose memory is not changed.
    ``tests/test_lau_dynamics.py`` checks the step bit for bit against
    :func:`rk4_substep_reference`, built from :func:`accel` and ``contact_force_n``, in free
    flight and in every contact branch.
    """
    hh = 0.5 * h_s
    a1 = _stage_accel(x_m, v_m_s, p0, i0, hot, table, mem)
    x2 = x_m + hh * v_m_s
    v2 = v_m_s + hh * a1
    a2 = _stage_accel(x2, v2, pm, im, hot, table, mem)
    x3 = x_m + hh * v2
    v3 = v_m_s + hh * a2
    a3 = _stage_accel(x3, v3, pm, im, hot, table, mem)
    x4 = x_m + h_s * v3
    v4 = v_m_s + h_s * a3
    a4 = _stage_accel(x4, v4, p1, i1, hot, table, mem)
    h6 = h_s / 6.0  # RK4 weights h/6 (1, 2, 2, 1)
    return (x_m + h6 * (v_m_s + 2.0 * (v2 + v3) + v4),
            v_m_s + h6 * (a1 + 2.0 * (a2 + a3) + a4))


def rk4_substep_reference(x_m: float, v_m_s: float, h_s: float,
                          p0: float, pm: float, p1: float, i0: float, im: float, i1: float,
                          mag: MagFn, mp: MechParams) -> tuple[float, float]:
    """The same RK4 step built from :func:`accel` (readable reference for the tests)."""
    a1 = accel(x_m, v_m_s, p0, i0, mag, mp)
    hh = 0.5 * h_s
    x2, v2 = x_m + hh * v_m_s, v_m_s + hh * a1
    a2 = accel(x2, v2, pm, im, mag, mp)
    x3, v3 = x_m + hh * v2, v_m_s + hh * a2
    a3 = accel(x3, v3, pm, im, mag, mp)
    x4, v4 = x_m + h_s * v3, v_m_s + h_s * a3
    a4 = accel(x4, v4, p1, i1, mag, mp)
    h6 = h_s / 6.0  # RK4 weights h/6 (1, 2, 2, 1)
    return (x_m + h6 * (v_m_s + 2.0 * (v2 + v3) + v4),
            v_m_s + h6 * (a1 + 2.0 * (a2 + a3) + a4))

