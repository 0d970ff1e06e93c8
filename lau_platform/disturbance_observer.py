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

The 10 kHz arithmetic is compiled kernels (numba) over arrays the objects hold (views of the
agent's arrays when an agent owns them, :mod:`lau_platform.kernel_state`): :func:`ekf_correct`
and :func:`ekf_predict` over the state and covariance, unrolled over the entries (P is
symmetric: 10 distinct entries), because numpy on 4x4 matrices costs more in call overhead
than the whole filter does in float operations; :func:`oring_apply` (the contact handling) and
:func:`pneumatic_step` (the actuator model (4.23)).
tests/test_control_design.py checks them against the equations evaluated with numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from lau_platform import lau_model
from lau_platform.errors import DesignError
from lau_platform.kernel_state import array_of, flag, slot
from lau_platform.params import BAR_TO_PA, CurrentConfig, EkfConfig, PlantConfig, PneumaticConfig

#: Positions in :attr:`EkfDesign.hot`, the constants array the compiled kernels read.
TS, MASS, WEIGHT, DAMP, AREA, Q0, Q1, Q2, Q3, R = range(10)
N_EKF_CONST = 10


@dataclass(frozen=True)
class EkfDesign:
    """Constants of the EKF, derived once from config; :attr:`hot` is the same as the float64
    array the compiled kernels read (positions :data:`TS` .. :data:`R`)."""

    ts_s: float
    mass_kg: float
    weight_n: float
    c_damp: float
    area_pa_to_n: float      # A * 1e5: N per bar (2.8)
    q: tuple[float, float, float, float]
    r: float
    hot: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        hot = np.array([self.ts_s, self.mass_kg, self.weight_n, self.c_damp, self.area_pa_to_n,
                        *self.q, self.r], dtype=np.float64)
        hot.flags.writeable = False
        object.__setattr__(self, "hot", hot)


def design_ekf(e: EkfConfig, plant: PlantConfig, ts_s: float) -> EkfDesign:
    """Collect the model constants of (2.28) and the weights (4.34)-(4.35)."""
    if not ts_s > 0:
        raise DesignError(f"EKF: expected a sample time > 0 s, got {ts_s!r}")
    return EkfDesign(
        ts_s=ts_s, mass_kg=plant.mass_kg, weight_n=plant.weight_n, c_damp=plant.c_damp_n_s_m,
        area_pa_to_n=plant.area_m2 * BAR_TO_PA,
        q=(e.q_pos_nm2, e.q_vel_nm2_s2, e.q_force_n2, e.q_dforce_n2_s2), r=e.r_nm2,
    )


@numba.njit(cache=True)
def rhs_nm(x_nm: float, v_nm_s: float, f_d_n: float, p_bar: float, i_ma: float,
           k_motor_n_a: float, f_mag_n: float, hot: np.ndarray) -> float:
    """Acceleration in nm/s^2 of the nominal model (2.28) in the scaled coordinates (4.30)
    (compiled; ``hot`` is :attr:`EkfDesign.hot`).

    ``m a = A p + K_motor(x) i - F_weight - F_mag,avg(x) - C v + F_d``, with the guarded
    polynomials (2.7), (2.15) already evaluated at x.
    """
    f = (hot[AREA] * p_bar + k_motor_n_a * i_ma * 1e-3
         - hot[WEIGHT] - f_mag_n - hot[DAMP] * v_nm_s * 1e-9 + f_d_n)
    return f * 1e9 / hot[MASS]


@numba.njit(cache=True)
def a21(x_nm: float, i_ma: float, hot: np.ndarray) -> float:
    """Entry (2,1) of A_LAU (4.25): (dK_motor/dx_mm * K_current u2[mA] - 1e3 dF_mag/dx_mm) / m
    (compiled; ``hot`` is :attr:`EkfDesign.hot`).

    Here ``i_ma`` is already the actuator-model output K_current u2 (4.24). The entry is the
    same in m and in nm coordinates because both position and speed are scaled by 1e9.
    """
    x_mm = x_nm * 1e-6
    return (lau_model.guarded_dk_motor_dx_mm(x_mm) * i_ma
            - 1e3 * lau_model.guarded_df_mag_avg_dx_mm(x_mm)) / hot[MASS]


def lau_rhs_nm(x_nm: float, v_nm_s: float, f_d_n: float, p_bar: float, i_ma: float,
               d: EkfDesign, k_motor_n_a: float | None = None,
               f_mag_n: float | None = None) -> float:
    """:func:`rhs_nm` for the design ``d``; the guarded (2.15) / (2.7) are evaluated at x (mm)
    unless given, already evaluated at this x."""
    x_mm = x_nm * 1e-6
    if k_motor_n_a is None:
        k_motor_n_a = lau_model.guarded_k_motor(x_mm)
    if f_mag_n is None:
        f_mag_n = lau_model.guarded_f_mag_avg(x_mm)
    return float(rhs_nm(x_nm, v_nm_s, f_d_n, p_bar, i_ma, k_motor_n_a, f_mag_n, d.hot))


def jacobian_a21(x_nm: float, i_ma: float, d: EkfDesign) -> float:
    """:func:`a21` for the design ``d``."""
    return float(a21(x_nm, i_ma, d.hot))


@numba.njit(cache=True)
def ekf_correct(x: np.ndarray, p: np.ndarray, z_nm: float, hot: np.ndarray) -> float:
    """Correction (4.16)-(4.18) with H = [1, 0, 0, 0] of the state ``x`` (4) and covariance
    ``p`` (4x4, symmetric) in place; returns the innovation (compiled)."""
    p00, p01, p02, p03 = p[0, 0], p[0, 1], p[0, 2], p[0, 3]
    s = p00 + hot[R]
    inn = z_nm - x[0]
    k0, k1, k2, k3 = p00 / s, p01 / s, p02 / s, p03 / s
    x[0] += k0 * inn
    x[1] += k1 * inn
    x[2] += k2 * inn
    x[3] += k3 * inn
    # P = (I - K H) P: subtract K_i P_0j.
    p11 = p[1, 1] - k1 * p01
    p12 = p[1, 2] - k1 * p02
    p13 = p[1, 3] - k1 * p03
    p22 = p[2, 2] - k2 * p02
    p23 = p[2, 3] - k2 * p03
    p33 = p[3, 3] - k3 * p03
    p00, p01, p02, p03 = p00 - k0 * p00, p01 - k0 * p01, p02 - k0 * p02, p03 - k0 * p03
    _store_p(p, p00, p01, p02, p03, p11, p12, p13, p22, p23, p33)
    return inn


@numba.njit(cache=True)
def ekf_predict(x: np.ndarray, p: np.ndarray, p_act_bar: float, i_act_ma: float,
                k_motor_n_a: float, f_mag_n: float, hot: np.ndarray) -> None:
    """Prediction (4.14)-(4.15) of ``x`` and ``p`` in place (compiled): Euler step (4.33) and
    P- = A_k P A_k^T + Q, (4.32), with the actuator-model outputs ``p_act_bar``, ``i_act_ma``
    (4.22)-(4.24) and the guarded (2.15) / (2.7) at the corrected estimate."""
    ts = hot[TS]
    x0, x1, x2 = x[0], x[1], x[2]
    acc = rhs_nm(x0, x1, x2, p_act_bar, i_act_ma, k_motor_n_a, f_mag_n, hot)
    # Jacobian (4.25)-(4.29) at the corrected estimate, Euler-discretised (4.32):
    # A_k = [[1, Ts, 0, 0], [c, dd, e, 0], [0, 0, 1, Ts], [0, 0, 0, 1]].
    c = a21(x0, i_act_ma, hot) * ts
    dd = 1.0 - hot[DAMP] / hot[MASS] * ts
    e = 1e9 / hot[MASS] * ts
    x[0] = x0 + x1 * ts
    x[1] = x1 + acc * ts
    x[2] = x2 + x[3] * ts
    # x3 (dF_d/dt) is a random walk: unchanged.
    p00, p01, p02, p03 = p[0, 0], p[0, 1], p[0, 2], p[0, 3]
    p11, p12, p13 = p[1, 1], p[1, 2], p[1, 3]
    p22, p23, p33 = p[2, 2], p[2, 3], p[3, 3]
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
    # P- = M A_k^T + Q.
    _store_p(p, m00 + ts * m01 + hot[Q0], c * m00 + dd * m01 + e * m02, m02 + ts * m03, m03,
             c * m10 + dd * m11 + e * m12 + hot[Q1], m12 + ts * m13, m13,
             m22 + ts * m23 + hot[Q2], m23, p33 + hot[Q3])


@numba.njit(cache=True)
def _store_p(p: np.ndarray, p00: float, p01: float, p02: float, p03: float, p11: float,
             p12: float, p13: float, p22: float, p23: float, p33: float) -> None:
    """Write the 10 distinct entries of the symmetric P into both triangles of ``p``."""
    p[0, 0] = p00
    p[0, 1] = p[1, 0] = p01
    p[0, 2] = p[2, 0] = p02
    p[0, 3] = p[3, 0] = p03
    p[1, 1] = p11
    p[1, 2] = p[2, 1] = p12
    p[1, 3] = p[3, 1] = p13
    p[2, 2] = p22
    p[2, 3] = p[3, 2] = p23
    p[3, 3] = p33


#: Length of the observer's state array: the estimate x (4), then P (4x4, row by row).
N_EKF_STATE = 20


class DisturbanceObserver:
    """The EKF (4.14)-(4.18) on the model (4.19)-(4.33); one :meth:`correct` + :meth:`predict`
    per sample. ``x`` (4) and ``p`` (4x4) are the state and covariance arrays the compiled
    kernels update in place, views of ``state`` (:data:`N_EKF_STATE` values, an owner's view
    if given); ``x0..x3`` read and write the current estimate (after correct: a posteriori)
    as floats."""

    __slots__ = ("_hot", "innovation", "p", "state", "x")

    def __init__(self, design: EkfDesign, x_nm: float, f_d_n: float = 0.0,
                 state: np.ndarray | None = None) -> None:
        self._hot = design.hot
        self.state = array_of(N_EKF_STATE, state)
        self.x = self.state[:4]
        self.p = self.state[4:].reshape((4, 4))
        self.reset(x_nm, f_d_n)
        # Load (or compile) the kernels now, not in the first sample of a real-time loop: one
        # correction and prediction on copies of the state.
        x, p = self.x.copy(), self.p.copy()
        ekf_correct(x, p, float(x_nm), self._hot)
        ekf_predict(x, p, 0.0, 0.0, lau_model.guarded_k_motor(x[0] * 1e-6),
                    lau_model.guarded_f_mag_avg(x[0] * 1e-6), self._hot)

    def reset(self, x_nm: float, f_d_n: float = 0.0) -> None:
        """Start at rest at ``x_nm`` with disturbance ``f_d_n``; P0 = Q (one step of doubt)."""
        x = self.x
        x[0], x[1], x[2], x[3] = float(x_nm), 0.0, float(f_d_n), 0.0
        self.p[:] = np.diag(self._hot[Q0:Q3 + 1])
        self.innovation = 0.0

    x0 = slot(0, "Position estimate, nm.", "x")
    x1 = slot(1, "Speed estimate, nm/s.", "x")
    x2 = slot(2, "Disturbance force estimate F_d, N.", "x")
    x3 = slot(3, "Its derivative dF_d/dt, N/s.", "x")

    def correct(self, z_nm: float) -> None:
        """Correction (4.16)-(4.18) with H = [1, 0, 0, 0] (:func:`ekf_correct`)."""
        self.innovation = ekf_correct(self.x, self.p, z_nm, self._hot)

    def predict(self, p_act_bar: float, i_act_ma: float, k_motor_n_a: float | None = None,
                f_mag_n: float | None = None) -> None:
        """Prediction (4.14)-(4.15): Euler step (4.33) and P- = A_k P A_k^T + Q, (4.32)
        (:func:`ekf_predict`).

        ``p_act_bar`` and ``i_act_ma`` are the actuator-model outputs (4.22)-(4.24).
        ``k_motor_n_a`` / ``f_mag_n``: the guarded (2.15) / (2.7) at the current estimate, if
        the caller has them already (the agent does: it linearised at the same x_hat).
        """
        if k_motor_n_a is None or f_mag_n is None:
            x_mm = self.x0 * 1e-6
            if k_motor_n_a is None:
                k_motor_n_a = lau_model.guarded_k_motor(x_mm)
            if f_mag_n is None:
                f_mag_n = lau_model.guarded_f_mag_avg(x_mm)
        ekf_predict(self.x, self.p, p_act_bar, i_act_ma, k_motor_n_a, f_mag_n, self._hot)

    def covariance(self) -> list[list[float]]:
        """P as a nested list (for tests and telemetry)."""
        return self.p.tolist()


#: Window of the measured rise speed resting on the O-ring (OringContact), ticks: 1 ms, over
#: which the interferometer's noise (~0.3 nm) is a few um/s, against a 0.25 mm/s threshold.
RISE_WINDOW_TICKS = 10


#: Slots of the contact handling's state array: contact now, lifted off now, lifted off
#: inside the band (free), F_d_hat held on the O-ring (N), the rise window's next index and
#: valid count, then the window's positions (nm).
CONTACT, LIFTED_OFF, FREE, F_D_HOLD, RISE_I, RISE_N, RISE = range(7)
N_CONTACT_STATE = RISE + RISE_WINDOW_TICKS
#: Slots of its constants: the contact height (nm), the lift-off rise speed (nm/s) and
#: 1 / (window length in s).
ORING_NM, LIFTOFF_NM_S, RISE_SCALE = range(3)
N_CONTACT_CONST = 3


@numba.njit(cache=True)
def rise_nm_s(s: np.ndarray, c: np.ndarray, z_nm: float) -> float:
    """Measured speed over the window ending at ``z_nm`` (nm/s); -inf until the window holds
    valid readings only (compiled; :class:`OringContact`)."""
    if not math.isfinite(z_nm):
        s[RISE_N] = 0.0
        return -math.inf
    i = int(s[RISE_I])
    oldest = s[RISE + i]
    s[RISE + i] = z_nm
    s[RISE_I] = i + 1 if i + 1 < RISE_WINDOW_TICKS else 0
    if s[RISE_N] < RISE_WINDOW_TICKS:
        s[RISE_N] += 1.0
        return -math.inf
    return (z_nm - oldest) * c[RISE_SCALE]


@numba.njit(cache=True)
def oring_apply(s: np.ndarray, c: np.ndarray, x: np.ndarray, z_nm: float,
                ramping: bool) -> bool:
    """Contact handling of the corrected estimate ``x`` in place, with ``z_nm`` the
    interferometer's reading (NaN: none) and ``ramping`` whether the lift-off ramp held the
    force back last tick; returns whether the estimate rests on the O-ring (compiled)."""
    rising = rise_nm_s(s, c, z_nm) > c[LIFTOFF_NM_S]
    was = s[CONTACT] != 0.0
    if x[0] >= c[ORING_NM]:
        s[FREE] = 0.0
    elif was and ramping and rising:
        s[FREE] = 1.0
    contact = x[0] < c[ORING_NM] and s[FREE] == 0.0
    if contact:
        x[2] = s[F_D_HOLD]
        x[3] = 0.0
        if x[1] < 0.0:
            x[1] = 0.0
        s[LIFTED_OFF] = 0.0
    else:
        s[F_D_HOLD] = x[2]
        s[LIFTED_OFF] = 1.0 if was else 0.0
    s[CONTACT] = 1.0 if contact else 0.0
    return contact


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

    The band is wider than the O-ring's relaxation (0.05 vs 0.0365 mm on the bench), so a
    mover that lifts off early (a plant stronger than its model, still under the lift-off
    ramp) would cross the rest of it unobserved, accelerating: 2.7 mm/s at the band's edge
    for a pneumatic gain 2 % high, past the interferometer's speed limit. So resting under
    the ramp (``ramping``), a measured rise faster than ``liftoff_speed_mm_s`` (faster than
    the O-ring relaxes) is a lift-off too: the mover counts as free until it leaves the band
    upwards (``free``), and the loop brakes it. Past the ramp, the force rises slowly (the
    lift-off excess) and the band decides: handing over there, inside the band, the loop met
    a speed estimate still off by the model error and dropped tau_c by 0.6 N (a plant 10 %
    weaker; 1.25 instead of 1.10 mm/s). The rise is measured, the interferometer's change over
    :data:`RISE_WINDOW_TICKS`, not estimated: resting, the speed estimate follows the model's
    force, and a plant weaker than its model had it at 0.24 mm/s while the mover rose at
    0.056 mm/s. On the 1 um encoder (counts lost) the band alone decides.
    """

    __slots__ = ("c", "s")

    def __init__(self, oring_contact_mm: float, liftoff_speed_mm_s: float = math.inf,
                 ts_s: float = 1e-4, state: np.ndarray | None = None,
                 const: np.ndarray | None = None) -> None:
        self.s = array_of(N_CONTACT_STATE, state)
        c = self.c = array_of(N_CONTACT_CONST, const)
        c[ORING_NM] = oring_contact_mm * 1e6           # below it: on the O-ring
        c[LIFTOFF_NM_S] = liftoff_speed_mm_s * 1e6     # resting, rising faster: lifted off
        c[RISE_SCALE] = 1.0 / (RISE_WINDOW_TICKS * ts_s)

    contact = flag(CONTACT, "The estimate of the last apply rests on the O-ring.")
    lifted_off = flag(LIFTED_OFF, "... and the one before did (the mover just lifted off).")
    free = flag(FREE, "Lifted off inside the band, not yet above it.")
    f_d_hold_n = slot(F_D_HOLD, "F_d_hat kept while on the O-ring, N.")

    @property
    def oring_nm(self) -> float:
        """Below this estimate (nm) the mover rests on the O-ring."""
        return float(self.c[ORING_NM])

    def reset(self, f_d_n: float) -> None:
        """Start with ``f_d_n`` as the F_d_hat to hold (the observer's initial one)."""
        s = self.s
        s[F_D_HOLD] = f_d_n
        s[FREE] = 0.0
        s[RISE_N] = 0.0

    def apply(self, ekf: DisturbanceObserver, z_nm: float = math.nan,
              ramping: bool = False) -> bool:
        """Contact handling of the corrected estimate of ``ekf``, with ``z_nm`` the
        interferometer's reading (NaN: none) and ``ramping`` whether the lift-off ramp held
        the force back last tick; returns ``contact`` (:func:`oring_apply`)."""
        return bool(oring_apply(self.s, self.c, ekf.x, float(z_nm), bool(ramping)))


#: Slots of a pneumatic model's state array: ``[p bar, dp/dt bar/s]``.
S1, S2 = range(2)
N_PNEUMATIC_STATE = 2
#: Slots of its constants: the ZOH model's A and B, and its DC gain.
PA11, PA12, PA21, PA22, PB1, PB2, PDC = range(7)
N_PNEUMATIC_CONST = 7


@numba.njit(cache=True)
def pneumatic_step(s: np.ndarray, c: np.ndarray, u_bar: float) -> float:
    """Advance the model ``s`` one sample with input ``u_bar``; returns the new output
    (compiled; :class:`PneumaticModel`)."""
    s1, s2 = s[S1], s[S2]
    s[S1] = c[PA11] * s1 + c[PA12] * s2 + c[PB1] * u_bar
    s[S2] = c[PA21] * s1 + c[PA22] * s2 + c[PB2] * u_bar
    return s[S1]


@numba.njit(cache=True)
def pneumatic_reset(s: np.ndarray, c: np.ndarray, p0_bar: float) -> None:
    """Settle the model at the constant input ``p0_bar`` (0 if it is no number) (compiled)."""
    s[S1] = p0_bar * c[PDC] if math.isfinite(p0_bar) else 0.0
    s[S2] = 0.0


class PneumaticModel:
    """G_pneumatic(z) of (4.23) as the ZOH state-space model of (2.16).

    Drives the EKF input (4.22) and the coil's quantisation compensation. State
    ``[p bar, dp/dt bar/s]`` (:func:`pneumatic_step` over ``s``, a view of an owner's array
    if given); output ``p`` (one sample behind the input, as (4.23)).
    """

    __slots__ = ("c", "s")

    def __init__(self, p: PneumaticConfig, ts_s: float, p0_bar: float = 0.0,
                 state: np.ndarray | None = None, const: np.ndarray | None = None) -> None:
        ss = lau_model.pneumatic_ss_zoh(p, ts_s)
        self.s = array_of(N_PNEUMATIC_STATE, state)
        c = self.c = array_of(N_PNEUMATIC_CONST, const)
        c[PA11], c[PA12], c[PA21], c[PA22] = ss.a[0, 0], ss.a[0, 1], ss.a[1, 0], ss.a[1, 1]
        c[PB1], c[PB2] = ss.b[0, 0], ss.b[1, 0]
        c[PDC] = p.gain_k_1_s2 / p.a0_1_s2
        self.reset(p0_bar)

    s1 = slot(S1, "Pressure, bar.")
    s2 = slot(S2, "Its rate, bar/s.")

    def reset(self, p0_bar: float) -> None:
        """Settle at the constant input ``p0_bar`` (0 if it is no number)."""
        pneumatic_reset(self.s, self.c, float(p0_bar))

    @property
    def output_bar(self) -> float:
        return float(self.s[S1])

    def step(self, u_bar: float) -> float:
        """Advance one sample with input ``u_bar``; returns the new output."""
        return float(pneumatic_step(self.s, self.c, float(u_bar)))


def current_model_gain(c: CurrentConfig) -> float:
    """G_current(z) = K_current (4.24): the VCM loop is taken as a static gain."""
    return c.k_current
