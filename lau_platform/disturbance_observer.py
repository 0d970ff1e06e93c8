"""EKF disturbance observer of Fig. 4.1, eqs. (4.19)-(4.35), plus its actuator models (4.22)-(4.24).

State ``x = [position nm, speed nm/s, F_d N, dF_d/dt N/s]``: the LAU motion (2.28) extended by a
second-order disturbance process (4.26)-(4.27), scaled to nm by ``T = diag(1e9, 1e9, 1, 1)``
(4.30)-(4.31). Each cycle the Jacobian (4.25) is evaluated at the corrected estimate and the
applied actuator forces, discretised by Euler, ``A_k = I + A Ts`` (4.32), and the state is
predicted with the forward-Euler step of the nonlinear model (4.33). Measurement: the
interferometer position, ``H = [1, 0, 0, 0]``. Q and R are (4.34)-(4.35), from config.

The nonlinear model uses the controller's *guarded* polynomials (:mod:`lau_platform.lau_model`).
The actuator input is not the command but the output of the actuator models (4.22)-(4.24): the
ZOH model of G_pneumatic (4.23) driven by the pressure command, and the static K_current (4.24).
:class:`OringContact` corrects the estimate for what (2.28) leaves out at the base: the O-ring.

The 10 kHz arithmetic is unrolled over Python floats (P is symmetric: 10 entries), because numpy
on 4x4 matrices costs more in call overhead than the whole filter does in float operations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from lau_platform import lau_model
from lau_platform.errors import DesignError
from lau_platform.params import BAR_TO_PA, CurrentConfig, EkfConfig, PlantConfig, PneumaticConfig


@dataclass(frozen=True)
class EkfDesign:
    """Constants of the EKF, derived once from config."""

    ts_s: float
    mass_kg: float
    weight_n: float
    c_damp: float
    area_pa_to_n: float      # A * 1e5: N per bar (2.8)
    q: tuple[float, float, float, float]
    r: float


def design_ekf(e: EkfConfig, plant: PlantConfig, ts_s: float) -> EkfDesign:
    """Collect the model constants of (2.28) and the weights (4.34)-(4.35)."""
    if not ts_s > 0:
        raise DesignError(f"EKF: expected a sample time > 0 s, got {ts_s!r}")
    return EkfDesign(
        ts_s=ts_s, mass_kg=plant.mass_kg, weight_n=plant.weight_n, c_damp=plant.c_damp_n_s_m,
        area_pa_to_n=plant.area_m2 * BAR_TO_PA,
        q=(e.q_pos_nm2, e.q_vel_nm2_s2, e.q_force_n2, e.q_dforce_n2_s2), r=e.r_nm2,
    )


def lau_rhs_nm(x_nm: float, v_nm_s: float, f_d_n: float, p_bar: float, i_ma: float,
               d: EkfDesign, k_motor_n_a: float | None = None,
               f_mag_n: float | None = None) -> float:
    """Acceleration in nm/s^2 of the nominal model (2.28) in the scaled coordinates (4.30).

    ``m a = A p + K_motor(x) i - F_weight - F_mag,avg(x) - C v + F_d``, with the guarded
    polynomials (2.7), (2.15) evaluated at x in mm (or given, already evaluated at this x).
    """
    x_mm = x_nm * 1e-6
    if k_motor_n_a is None:
        k_motor_n_a = lau_model.guarded_k_motor(x_mm)
    if f_mag_n is None:
        f_mag_n = lau_model.guarded_f_mag_avg(x_mm)
    f = (d.area_pa_to_n * p_bar + k_motor_n_a * i_ma * 1e-3
         - d.weight_n - f_mag_n - d.c_damp * v_nm_s * 1e-9 + f_d_n)
    return f * 1e9 / d.mass_kg


def jacobian_a21(x_nm: float, i_ma: float, d: EkfDesign) -> float:
    """Entry (2,1) of A_LAU (4.25): (dK_motor/dx_mm * K_current u2[mA] - 1e3 dF_mag/dx_mm) / m.

    Here ``i_ma`` is already the actuator-model output K_current u2 (4.24). The entry is the
    same in m and in nm coordinates because both position and speed are scaled by 1e9.
    """
    x_mm = x_nm * 1e-6
    return (lau_model.guarded_dk_motor_dx_mm(x_mm) * i_ma
            - 1e3 * lau_model.guarded_df_mag_avg_dx_mm(x_mm)) / d.mass_kg


class DisturbanceObserver:
    """The EKF (4.14)-(4.18) on the model (4.19)-(4.33); one :meth:`correct` + :meth:`predict`
    per sample. Attributes ``x0..x3`` are the current estimate (after correct: a posteriori)."""

    __slots__ = ("_d", "innovation", "p00", "p01", "p02", "p03", "p11", "p12", "p13", "p22",
                 "p23", "p33", "x0", "x1", "x2", "x3")

    def __init__(self, design: EkfDesign, x_nm: float, f_d_n: float = 0.0) -> None:
        self._d = design
        self.reset(x_nm, f_d_n)

    def reset(self, x_nm: float, f_d_n: float = 0.0) -> None:
        """Start at rest at ``x_nm`` with disturbance ``f_d_n``; P0 = Q (one step of doubt)."""
        self.x0, self.x1, self.x2, self.x3 = float(x_nm), 0.0, float(f_d_n), 0.0
        q = self._d.q
        self.p00, self.p11, self.p22, self.p33 = q
        self.p01 = self.p02 = self.p03 = self.p12 = self.p13 = self.p23 = 0.0
        self.innovation = 0.0

    def correct(self, z_nm: float) -> None:
        """Correction (4.16)-(4.18) with H = [1, 0, 0, 0]."""
        p00, p01, p02, p03 = self.p00, self.p01, self.p02, self.p03
        s = p00 + self._d.r
        inn = z_nm - self.x0
        self.innovation = inn
        k0, k1, k2, k3 = p00 / s, p01 / s, p02 / s, p03 / s
        self.x0 += k0 * inn
        self.x1 += k1 * inn
        self.x2 += k2 * inn
        self.x3 += k3 * inn
        # P = (I - K H) P: subtract K_i P_0j.
        self.p11 -= k1 * p01
        self.p12 -= k1 * p02
        self.p13 -= k1 * p03
        self.p22 -= k2 * p02
        self.p23 -= k2 * p03
        self.p33 -= k3 * p03
        self.p00 = p00 - k0 * p00
        self.p01 = p01 - k0 * p01
        self.p02 = p02 - k0 * p02
        self.p03 = p03 - k0 * p03

    def predict(self, p_act_bar: float, i_act_ma: float, k_motor_n_a: float | None = None,
                f_mag_n: float | None = None) -> None:
        """Prediction (4.14)-(4.15): Euler step (4.33) and P- = A_k P A_k^T + Q, (4.32).

        ``p_act_bar`` and ``i_act_ma`` are the actuator-model outputs (4.22)-(4.24).
        ``k_motor_n_a`` / ``f_mag_n``: the guarded (2.15) / (2.7) at the current estimate, if
        the caller has them already (the agent does: it linearised at the same x_hat).
        """
        d = self._d
        ts = d.ts_s
        x0, x1, x2, x3 = self.x0, self.x1, self.x2, self.x3
        acc = lau_rhs_nm(x0, x1, x2, p_act_bar, i_act_ma, d, k_motor_n_a, f_mag_n)
        # Jacobian (4.25)-(4.29) at the corrected estimate, Euler-discretised (4.32):
        # A_k = [[1, Ts, 0, 0], [c, dd, e, 0], [0, 0, 1, Ts], [0, 0, 0, 1]].
        c = jacobian_a21(x0, i_act_ma, d) * ts
        dd = 1.0 - d.c_damp / d.mass_kg * ts
        e = 1e9 / d.mass_kg * ts
        self.x0 = x0 + x1 * ts
        self.x1 = x1 + acc * ts
        self.x2 = x2 + x3 * ts
        # x3 (dF_d/dt) is a random walk: unchanged.
        p00, p01, p02, p03 = self.p00, self.p01, self.p02, self.p03
        p11, p12, p13 = self.p11, self.p12, self.p13
        p22, p23, p33 = self.p22, self.p23, self.p33
        # M = A_k P (rows 0..3; only the entries the symmetric product needs).
        m00 = p00 + ts * p01
        m01 = p01 + ts * p11
        m02 = p02 + ts * p12
        m03 = p03 + ts * p13
        m10 = c * p00 + dd * p01 + e * p02
        m11 = c * p01 + dd * p11 + e * p12
        m12 = c * p02 + dd * p12 + e * p22
        m13 = c * p03 + dd * p13 + e * p23
        m22 = p22 + ts * p23
        m23 = p23 + ts * p33
        q = d.q
        # P- = M A_k^T + Q.
        self.p00 = m00 + ts * m01 + q[0]
        self.p01 = c * m00 + dd * m01 + e * m02
        self.p02 = m02 + ts * m03
        self.p03 = m03
        self.p11 = c * m10 + dd * m11 + e * m12 + q[1]
        self.p12 = m12 + ts * m13
        self.p13 = m13
        self.p22 = m22 + ts * m23 + q[2]
        self.p23 = m23
        self.p33 = p33 + q[3]

    def covariance(self) -> list[list[float]]:
        """P as a nested list (for tests and telemetry)."""
        return [[self.p00, self.p01, self.p02, self.p03],
                [self.p01, self.p11, self.p12, self.p13],
                [self.p02, self.p12, self.p22, self.p23],
                [self.p03, self.p13, self.p23, self.p33]]


class OringContact:
    """What the EKF's model (2.28) does not know: the O-ring the mover rests on at the base.

    Below ``oring_contact_mm`` the corrected estimate is taken to rest on the O-ring
    (:meth:`apply`, after each correction): its reaction force is not a disturbance of the
    free mover, and learning it would leave F_d_hat wrong by that force at lift-off (a kick),
    so F_d_hat is held at its value from before the contact and its derivative at 0. Nor does
    (2.28) know that the mover cannot sink into the base: predicting the weight against a
    pressure still too low to lift, it drove the speed estimate to -11 mm/s at rest. Resting,
    the mover may rise (relaxation by 36 um, lift-off) but not fall: the negative part of the
    speed estimate is removed.
    """

    __slots__ = ("contact", "f_d_hold_n", "lifted_off", "oring_nm")

    def __init__(self, oring_contact_mm: float) -> None:
        self.oring_nm = oring_contact_mm * 1e6  # below it: on the O-ring
        self.contact = False       # the estimate of the last apply rests on the O-ring
        self.lifted_off = False    # ... and the one before did (the mover just lifted off)
        self.f_d_hold_n = 0.0      # F_d_hat kept while on the O-ring, N

    def reset(self, f_d_n: float) -> None:
        """Start with ``f_d_n`` as the F_d_hat to hold (the observer's initial one)."""
        self.f_d_hold_n = f_d_n

    def apply(self, ekf: DisturbanceObserver) -> bool:
        """Contact handling of the corrected estimate of ``ekf``; returns ``contact``."""
        contact = ekf.x0 < self.oring_nm
        if contact:
            ekf.x2 = self.f_d_hold_n
            ekf.x3 = 0.0
            if ekf.x1 < 0.0:
                ekf.x1 = 0.0
            self.lifted_off = False
        else:
            self.f_d_hold_n = ekf.x2
            self.lifted_off = self.contact
        self.contact = contact
        return contact


class PneumaticModel:
    """G_pneumatic(z) of (4.23) as the ZOH state-space model of (2.16), scalar arithmetic.

    Drives the EKF input (4.22) and the coil's quantisation compensation. State
    ``[p bar, dp/dt bar/s]``; output ``p`` (one sample behind the input, as (4.23)).
    """

    __slots__ = ("_a11", "_a12", "_a21", "_a22", "_b1", "_b2", "s1", "s2")

    def __init__(self, p: PneumaticConfig, ts_s: float, p0_bar: float = 0.0) -> None:
        ss = lau_model.pneumatic_ss_zoh(p, ts_s)
        self._a11, self._a12 = float(ss.a[0, 0]), float(ss.a[0, 1])
        self._a21, self._a22 = float(ss.a[1, 0]), float(ss.a[1, 1])
        self._b1, self._b2 = float(ss.b[0, 0]), float(ss.b[1, 0])
        dc = p.gain_k_1_s2 / p.a0_1_s2
        self.s1 = p0_bar * dc if math.isfinite(p0_bar) else 0.0
        self.s2 = 0.0

    @property
    def output_bar(self) -> float:
        return self.s1

    def step(self, u_bar: float) -> float:
        """Advance one sample with input ``u_bar``; returns the new output."""
        s1, s2 = self.s1, self.s2
        self.s1 = self._a11 * s1 + self._a12 * s2 + self._b1 * u_bar
        self.s2 = self._a21 * s1 + self._a22 * s2 + self._b2 * u_bar
        return self.s1


def current_model_gain(c: CurrentConfig) -> float:
    """G_current(z) = K_current (4.24): the VCM loop is taken as a static gain."""
    return c.k_current
