"""Mechanics of one LAU: eq. (2.28) with end-stop contact, as pure functions.

    dx/dt = v
    dv/dt = (F_pneumatic + F_coil - F_weight - F_magnetic - C_damp v + F_contact) / m

with F_pneumatic = p A (2.8, 2.21; p in Pa), F_coil = K_motor(x) I (2.23), F_weight = m g
(Table 2.1). The magnetic force is history dependent (``sim.magnetic``), so it enters as a
callable ``mag(x_mm) -> (F_magnetic [N], K_motor [N/A])`` that does not change its memory;
the caller commits the accepted position after each sub-step.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from lau_platform.params import BAR_TO_PA, BenchConfig
from sim.contact import ContactParams, contact_force_n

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


def rk4_substep(x_m: float, v_m_s: float, h_s: float,
                p0: float, pm: float, p1: float, i0: float, im: float, i1: float,
                mag: MagFn, mp: MechParams) -> tuple[float, float]:
    """One classical RK4 step of (2.28) over ``h_s``.

    ``p0, pm, p1`` / ``i0, im, i1`` are the chamber pressure (bar) and coil current (A) at the
    start, middle and end of the step (exact actuator outputs at the stage times). The four
    stage accelerations are :func:`accel` written out in line (this is the plant's hot loop):
    each ``fc`` block is an inlined copy of :func:`sim.contact.contact_force_n`, the single
    definition of the contact force. ``tests/test_lau_dynamics.py``
    (``test_inlined_rk4_equals_the_reference_built_from_accel``) checks the step bit for bit
    against :func:`rk4_substep_reference`, built from :func:`accel` and ``contact_force_n``, in
    free flight and in every contact branch.
    """
    ofree, ok, oc, lim, lk, lc, fa, w, cd, inv_m = mp.hot
    hh = 0.5 * h_s

    x, v, p, i = x_m, v_m_s, p0, i0
    fm, k = mag(x * 1e3)
    fc = 0.0  # inlined sim.contact.contact_force_n (here and in the three stages below)
    if x < ofree:
        fc = ok * (ofree - x) - oc * v
        fc = fc if fc > 0.0 else 0.0
    elif x > lim:
        fc = -lk * (x - lim) - lc * v
        fc = fc if fc < 0.0 else 0.0
    a1 = (p * fa + k * i - w - fm - cd * v + fc) * inv_m

    x2 = x_m + hh * v_m_s
    v2 = v_m_s + hh * a1
    x, v, p, i = x2, v2, pm, im
    fm, k = mag(x * 1e3)
    fc = 0.0
    if x < ofree:
        fc = ok * (ofree - x) - oc * v
        fc = fc if fc > 0.0 else 0.0
    elif x > lim:
        fc = -lk * (x - lim) - lc * v
        fc = fc if fc < 0.0 else 0.0
    a2 = (p * fa + k * i - w - fm - cd * v + fc) * inv_m

    x3 = x_m + hh * v2
    v3 = v_m_s + hh * a2
    x, v = x3, v3
    fm, k = mag(x * 1e3)
    fc = 0.0
    if x < ofree:
        fc = ok * (ofree - x) - oc * v
        fc = fc if fc > 0.0 else 0.0
    elif x > lim:
        fc = -lk * (x - lim) - lc * v
        fc = fc if fc < 0.0 else 0.0
    a3 = (p * fa + k * i - w - fm - cd * v + fc) * inv_m

    x4 = x_m + h_s * v3
    v4 = v_m_s + h_s * a3
    x, v, p, i = x4, v4, p1, i1
    fm, k = mag(x * 1e3)
    fc = 0.0
    if x < ofree:
        fc = ok * (ofree - x) - oc * v
        fc = fc if fc > 0.0 else 0.0
    elif x > lim:
        fc = -lk * (x - lim) - lc * v
        fc = fc if fc < 0.0 else 0.0
    a4 = (p * fa + k * i - w - fm - cd * v + fc) * inv_m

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

