"""The LAU agent: the control structure of thesis Fig. 4.1 for one unit, one 10 kHz tick at a time.

``tick(SensorFrame) -> ActuatorCommand`` is a pipeline of the Fig. 4.1 blocks
(docs/architecture.md), each in its own module:

1. measurement selection: the interferometer, the 1 um encoder once counts were lost;
2. disturbance observer correction (4.16)-(4.18) and its O-ring contact handling
   (:mod:`lau_platform.disturbance_observer`);
3. outer loop, a strategy (:mod:`lau_platform.outer_loop`): :class:`PositionLoop` (setpoint
   profile (4.1)-(4.4), PI-lead (4.78) or LQR (4.75), reference feedforward, lift-off
   re-anchoring) or, under the platform coordinator, :class:`PlatformLoop` (its force command,
   the pneumatic fault hold after a coil fault, the reported disturbance, docs/platform.md);
4. feedback linearisation (4.64)-(4.68) (:mod:`lau_platform.feedback_linearisation`);
5. lift-off limit: resting on the O-ring, tau_c rises at most at ``liftoff_force_rate_n_s``,
   and not at all unless the mover must lift off (an idle start commands nothing); lifting
   off in position mode, past the model's force by a slowly rising excess until it lifts;
6. frequency split (3.37)-(3.39) (:mod:`lau_platform.frequency_split`; all of it pneumatic
   after a coil fault);
7. transformation (3.40)/(3.41) (:mod:`lau_platform.transformation`);
8. KF compensation (3.42)-(3.58) and 1/K_current (3.59) (:mod:`lau_platform.kf_compensation`);
9. output stage: range clipping, optional noise-shaped rounding to the DAC grid and coil
   compensation of the pressure rounding (:mod:`lau_platform.output_stage`);
10. observer prediction (4.14)-(4.15) with the actuator models (4.22)-(4.24) driven by the
    command the plant applies during [k, k+1) (:mod:`lau_platform.actuation`: with
    ``simulation.actuation_delay_ticks = 1`` the one of tick k-1, the hold command at k = 0).

K_motor (2.15) and F_mag,avg (2.7) are evaluated once per tick at the corrected estimate and
shared by the blocks that need them. On its first frame the agent takes the mover to be at
rest, held by the measured pressure (:meth:`LauAgent._start`): on the O-ring or at an operating
point, it starts in equilibrium.

The tick is one compiled call (numba), :func:`agent_tick`, over two float64 arrays: the
agent's state (first the tick's values, one slot per signal of
:data:`lau_platform.signals.AGENT_SIGNALS`, set where they are computed and read out in that
schema's order; then the agent's own state; then every block's) and its constants. It calls
the blocks' own kernels on views of those arrays, and the block objects the agent holds
(``ekf``, ``contact``, ``split``, ...) are views of the same memory, so that what happens
between ticks (a setpoint, the start, the read-outs) is plain Python on the blocks, and a
numba dispatch per block (0.2-0.9 us) is paid once per tick, not ten times.

The agent only sees :class:`SensorFrame` and returns :class:`ActuatorCommand`: it does not know
whether a simulator, a Zenoh link or hardware is on the other side. Design (gains, filters) is
derived from the config at construction (:mod:`lau_platform.design`).
"""

from __future__ import annotations

import math
from math import isfinite
from typing import Any

import numba
import numpy as np

from lau_platform import kf_compensation, outer_loop, output_stage
from lau_platform.actuation import check_delay, delay_push, hold_command
from lau_platform.design import ControlDesign, derive_design
from lau_platform.disturbance_observer import (
    F_D_HOLD,
    LIFTED_OFF,
    N_CONTACT_CONST,
    N_CONTACT_STATE,
    N_EKF_CONST,
    N_EKF_STATE,
    N_PNEUMATIC_CONST,
    N_PNEUMATIC_STATE,
    DisturbanceObserver,
    OringContact,
    PneumaticModel,
    ekf_correct,
    ekf_predict,
    oring_apply,
    pneumatic_reset,
    pneumatic_step,
)
from lau_platform.errors import UsageError
from lau_platform.feedback_linearisation import tau_c_n
from lau_platform.frequency_split import FrequencySplit, split_reset, split_sizes, split_step
from lau_platform.kernel_state import slot
from lau_platform.kf_compensation import KfCompensation, kf_step
from lau_platform.lau_model import guarded_f_mag_avg, guarded_k_motor
from lau_platform.outer_loop import (
    F_CMD,
    HOLD_ON,
    HOLD_X,
    N_PLATFORM_CONST,
    N_PLATFORM_STATE,
    N_POSITION_CONST,
    N_POSITION_STATE,
    P_DIST,
    PlatformLoop,
    PositionLoop,
    platform_step,
    position_step,
)
from lau_platform.output_stage import OutputStage, output_command
from lau_platform.params import BAR_TO_PA, BenchConfig
from lau_platform.setpoint_profile import profile_reset
from lau_platform.signals import AGENT_SIGNALS, ActuatorCommand, SensorFrame
from lau_platform.transformation import current_ma, pressure_bar

TUNINGS = ("thesis", "improved")

#: Largest platform force command accepted, N (a unit carries a few N; beyond is a fault).
MAX_PLATFORM_FORCE_N = 100.0
#: Rate of the lift-off excess (:func:`_liftoff_limit`) relative to the lift-off ramp:
#: 1 N/s at the bench's 20 N/s. The mover leaves the O-ring with about that rate times the
#: pneumatic lag a1/a0 = 13 ms of force to spare (13 mN), which accelerates it unobserved
#: across the contact band (0.05 - 0.0365 mm): sqrt(2 * 13 mN * 13.5 um / 1.32 kg) = 0.5 mm/s,
#: below the profile's 1 mm/s. A tenth (2 N/s) took the improved tuning's nominal lift-off
#: to 1.004 mm/s (measured). A 10 % force shortfall (1.2 N) costs 1.2 s more on the O-ring.
LIFTOFF_EXCESS_RATE_RATIO = 0.05
#: Resting on the O-ring, a rise this many times faster than the O-ring relaxes under the
#: lift-off ramp (ramp rate / O-ring stiffness: 20 N/s / 3.23e5 N/m = 0.062 mm/s on the
#: bench) is a lift-off (disturbance_observer.OringContact): 0.25 mm/s, which the mover
#: reaches 4 ms after a lift-off 2 % early, 0.5 um above the O-ring.
LIFTOFF_SPEED_RATIO = 4.0

#: The agent's per-tick values: slots 0.. of its state array, one per signal of
#: :data:`AGENT_SIGNALS` (read out in that schema's order, :meth:`LauAgent.signal_values`).
(Z_NM, R_NM, R0_NM, X_HAT_NM, V_HAT_NM_S, F_D_HAT_N, DF_D_HAT_N_S, INNOVATION_NM, V_M_S2,
 TAU_C_N, F_LOW_N, F_HIGH_N, U_C_PRESSURE_BAR, U_C_CURRENT_MA, U_PRESSURE_BAR, U_CURRENT_MA,
 CMD_PRESSURE_BAR, CMD_CURRENT_MA, P_MODEL_BAR, FREEZE, SATURATED) = range(21)
_SIGNAL_SLOTS = {
    "z_nm": Z_NM, "r_nm": R_NM, "r0_nm": R0_NM, "x_hat_nm": X_HAT_NM,
    "v_hat_nm_s": V_HAT_NM_S, "f_d_hat_n": F_D_HAT_N, "df_d_hat_n_s": DF_D_HAT_N_S,
    "innovation_nm": INNOVATION_NM, "v_m_s2": V_M_S2, "tau_c_n": TAU_C_N,
    "f_low_n": F_LOW_N, "f_high_n": F_HIGH_N, "u_c_pressure_bar": U_C_PRESSURE_BAR,
    "u_c_current_ma": U_C_CURRENT_MA, "u_pressure_bar": U_PRESSURE_BAR,
    "u_current_ma": U_CURRENT_MA, "cmd_pressure_bar": CMD_PRESSURE_BAR,
    "cmd_current_ma": CMD_CURRENT_MA, "p_model_bar": P_MODEL_BAR, "freeze": FREEZE,
    "saturated": SATURATED,
}
if set(_SIGNAL_SLOTS) != set(AGENT_SIGNALS.names):   # the schema is the one place of the names
    raise ImportError("agents.lau_agent: the signal slots do not match AGENT_SIGNALS: "
                      f"{sorted(set(_SIGNAL_SLOTS) ^ set(AGENT_SIGNALS.names))}")
if [_SIGNAL_SLOTS[n] for n in AGENT_SIGNALS.names] != list(range(len(_SIGNAL_SLOTS))):
    # a compiled caller copies the first N_SIGNALS slots as a row of the schema
    raise ImportError("agents.lau_agent: the signal slots are not in AGENT_SIGNALS' order")
#: Slots of the signals: the first this many of the state array, in AGENT_SIGNALS' order.
N_SIGNALS = len(_SIGNAL_SLOTS)

#: The agent's own state after the signals: started, mode (0 position, 1 platform), the
#: last tick, interferometer / coil lost, tau_c of the last tick (N), the lift-off excess
#: over the model's tau_c (N), the model's tau_c above the ramp's last tick (N).
STARTED, MODE, TICK, IFM_FAULT, COIL_FAULT, TAU_PREV, LIFT_EXCESS, RAMP_SHORT = range(21, 29)
#: The actuator inputs (4.22)-(4.24) of the last prediction: pressure (bar, a known load
#: included) and current (mA).
PRED_P_BAR, PRED_I_MA = range(29, 31)
#: The actuator models (4.22)-(4.24): the delay line's slot (pressure bar, current mA,
#: unrounded pressure bar, load N), the ZOH model of the sent pressures and, for the coil
#: compensation, of the unrounded ones.
ACT_SLOT = 31
P_SENT = ACT_SLOT + 4
P_IDEAL = P_SENT + N_PNEUMATIC_STATE
#: The blocks' states, in the order of the tick; the split last (its length is the design's).
P_EKF = P_IDEAL + N_PNEUMATIC_STATE
P_CONTACT = P_EKF + N_EKF_STATE
P_POSITION = P_CONTACT + N_CONTACT_STATE
P_PLATFORM = P_POSITION + N_POSITION_STATE
P_KF = P_PLATFORM + N_PLATFORM_STATE
P_OUTPUT = P_KF + kf_compensation.N_STATES
P_SPLIT = P_OUTPUT + output_stage.N_STATE

#: Slots of the agent's constants array: weight (N), area (m^2), N per bar, K_current,
#: 1/K_current, the lift-off ramp and excess steps per tick (N), the actuation delay
#: (ticks), the coil compensation (1 / 0); then the blocks' constants.
(WEIGHT, AREA, N_PER_BAR, K_CURRENT, INV_K_CURRENT, LIFTOFF_STEP, LIFT_EXCESS_STEP, DELAY,
 ROUNDING) = range(9)
C_PNEUMATIC = 9
C_EKF = C_PNEUMATIC + N_PNEUMATIC_CONST
C_CONTACT = C_EKF + N_EKF_CONST
C_POSITION = C_CONTACT + N_CONTACT_CONST
C_PLATFORM = C_POSITION + N_POSITION_CONST
C_KF = C_PLATFORM + N_PLATFORM_CONST
C_OUTPUT = C_KF + kf_compensation.N_CONST
C_SPLIT = C_OUTPUT + output_stage.N_CONST


def interferometer_lost(frame: SensorFrame) -> bool:
    """The interferometer lost counts (or sent no number): its reading is no position."""
    return frame.ifm_fault or not isfinite(frame.x_ifm_nm)


@numba.njit(cache=True)
def agent_tick(st: np.ndarray, co: np.ndarray, tick: float, x_ifm_nm: float,
               ifm_fault: bool, x_enc_um: float, p_sensor_bar: float,
               coil_fault: bool) -> tuple[float, float]:
    """One sample of Fig. 4.1 over the agent's state ``st`` and constants ``co`` (compiled):
    the blocks in the order of the module doc; returns the sent ``(pressure bar, current
    mA)``. The sensor frame comes as its fields, its tick as a float (a tick from the network
    may be any 64-bit count)."""
    if ifm_fault or not math.isfinite(x_ifm_nm):                  # 1. measurement
        st[IFM_FAULT] = 1.0      # counts lost: the 1 um encoder until a re-reference
        z = x_enc_um * 1e3
    else:
        z = x_ifm_nm
    st[Z_NM] = z
    st[TICK] = tick
    x = st[P_EKF:P_EKF + 4]                                       # 2. observer correction
    p = st[P_EKF + 4:P_CONTACT].reshape((4, 4))
    hot = co[C_EKF:C_CONTACT]
    st[INNOVATION_NM] = ekf_correct(x, p, z, hot)                 # (4.16)-(4.18)
    cs = st[P_CONTACT:P_POSITION]
    contact = oring_apply(cs, co[C_CONTACT:C_POSITION], x,
                          math.nan if st[IFM_FAULT] != 0.0 else z, st[RAMP_SHORT] > 0.0)
    if cs[LIFTED_OFF] != 0.0:
        _hand_over_lift(st, x, cs)
    if coil_fault and st[COIL_FAULT] == 0.0:
        # the split sends everything to the pneumatic path from now on, and the platform
        # loop holds the present height
        st[COIL_FAULT] = 1.0
        st[P_PLATFORM + HOLD_ON] = 1.0
        st[P_PLATFORM + HOLD_X] = x[0]
    x_hat = x[0]
    st[X_HAT_NM], st[V_HAT_NM_S], st[F_D_HAT_N], st[DF_D_HAT_N_S] = x[0], x[1], x[2], x[3]
    freeze = contact or st[SATURATED] != 0.0                      # anti-windup
    st[FREEZE] = 1.0 if freeze else 0.0
    p_model = st[P_MODEL_BAR] = st[P_SENT]                        # (4.23) at k
    position = st[MODE] == 0.0                                    # 3. outer loop
    if position:
        ps = st[P_POSITION:P_PLATFORM]
        m_v, f_d, f_add, r0, v = position_step(ps, co[C_POSITION:C_PLATFORM], x,
                                               cs[LIFTED_OFF] != 0.0, freeze)
        st[R_NM] = ps[outer_loop.R_NM]
        lifting = ps[outer_loop.R_NM] > co[C_POSITION + outer_loop.ORING_NM]
        load = 0.0
    else:
        m_v, f_d, f_add, r0, v = platform_step(st[P_PLATFORM:P_KF], co[C_PLATFORM:C_KF],
                                               x_hat, contact, freeze, p_sensor_bar, p_model)
        lifting = True
        load = st[P_PLATFORM + F_CMD]
    st[R0_NM], st[V_M_S2] = r0, v
    x_mm = x_hat * 1e-6
    f_mag = guarded_f_mag_avg(x_mm)                               # (2.7) at x_hat
    tau = tau_c_n(co[WEIGHT], f_mag, f_d, m_v) + f_add            # 4. (4.68)
    if contact:
        tau = _liftoff_limit(st, co, tau, x_hat, lifting, position)   # 5. lift-off limit
    st[TAU_C_N] = st[TAU_PREV] = tau
    ss, sc = st[P_SPLIT:], co[C_SPLIT:]                           # 6. (3.37)-(3.38)
    if st[COIL_FAULT] != 0.0:
        split_reset(ss, sc, tau)   # kept settled at tau_c, nothing for the coil
        f_low = tau
    else:
        f_low = split_step(ss, sc, tau)
    f_high = tau - f_low
    st[F_LOW_N], st[F_HIGH_N] = f_low, f_high
    k_m = guarded_k_motor(x_mm)                                   # (2.15) at x_hat
    u_c_p = st[U_C_PRESSURE_BAR] = pressure_bar(f_low, co[AREA])  # 7. (3.40)
    u_c_i = st[U_C_CURRENT_MA] = current_ma(f_high, k_m)          # (3.41)
    u_p = st[U_PRESSURE_BAR] = kf_step(st[P_KF:P_OUTPUT], co[C_KF:C_OUTPUT], u_c_p)  # 8.
    u_i = st[U_CURRENT_MA] = u_c_i * co[INV_K_CURRENT]            # (3.59)
    err = _rounding_error_bar(st, co) if co[ROUNDING] != 0.0 else 0.0   # 9. output stage
    os = st[P_OUTPUT:P_SPLIT]
    p_cmd, i_cmd = output_command(os, co[C_OUTPUT:C_SPLIT], u_p, u_i, k_m, err)
    st[CMD_PRESSURE_BAR], st[CMD_CURRENT_MA] = p_cmd, i_cmd
    st[SATURATED] = os[output_stage.SATURATED]
    _, i_act, load = _actuators_send(st, co, p_cmd, i_cmd, u_p, load)   # 10. prediction
    # (4.22)-(4.24): a known load enters as the pressure that would carry it; a failed
    # coil carries no current whatever was sent.
    p_in = st[PRED_P_BAR] = p_model - load / co[N_PER_BAR]
    i_in = st[PRED_I_MA] = 0.0 if st[COIL_FAULT] != 0.0 else co[K_CURRENT] * i_act
    ekf_predict(x, p, p_in, i_in, k_m, f_mag, hot)
    return p_cmd, i_cmd


@numba.njit(cache=True)
def _hand_over_lift(st: np.ndarray, x: np.ndarray, cs: np.ndarray) -> None:
    """The mover just lifted off: the force that lifted it is what (4.68) continues from.

    Its difference from the model's tau_c is a model error, which F_d_hat takes over: the
    lift-off excess of a plant weaker than its model, or the part of the model's force
    the lift-off ramp had not reached yet when a stronger plant lifted early. Without it,
    tau_c would drop (weaker) or jump (stronger) at lift-off.
    """
    error = st[RAMP_SHORT] - st[LIFT_EXCESS]
    if error != 0.0:
        x[2] += error
        cs[F_D_HOLD] = x[2]
    st[LIFT_EXCESS] = 0.0
    st[RAMP_SHORT] = 0.0


@numba.njit(cache=True)
def _liftoff_limit(st: np.ndarray, co: np.ndarray, tau_n: float, x_hat_nm: float,
                   lifting: bool, position: bool) -> float:
    """Resting on the O-ring, the mover needs no fast force, and no more force at all
    unless it must lift off: the base carries it.

    Lifting off, while tau_c is above what has been applied so far it rises at most at
    ``liftoff_force_rate_n_s``, all of it pneumatic (the split is kept settled at tau_c:
    the coil gets nothing), and the outer loop waits at the estimate (the profile rests
    there); once the ramp has caught up, the normal split (coil included) and outer loop
    take over. Not lifting off (a setpoint on the O-ring, or none yet: the unit holds where
    it is), tau_c stays at what is applied or falls: an idle start on the O-ring (chamber at
    p0, no coil current) commands p0 and no current, not the weight the base already
    carries.

    Lifting off in position mode, a *lift-off excess* is added from then on, rising at
    :data:`LIFTOFF_EXCESS_RATE_RATIO` of the ramp rate until the mover lifts off: tau_c of
    (4.68) is the model's force that holds the mover, and a plant weaker than its model
    needs more to leave the O-ring, which neither the integrators (frozen) nor F_d_hat
    (held) can supply; the proportional path alone gave the thesis tuning 0.33 N of the
    1.2 N a pneumatic gain 10 % low takes, and the mover never lifted. At lift-off the
    excess is handed to F_d_hat (:func:`_hand_over_lift`): it is a model error, and (4.68)
    continues from the force that lifted the mover. While the ramp holds tau_c back in
    position mode, its shortfall is kept likewise: a plant stronger than its model lifts
    off under the ramp (detected by its measured rise, :class:`OringContact`), and F_d_hat
    takes the shortfall. Under the coordinator, whose command has no F_d_hat to take it,
    neither applies: the platform's lift is the coordinator's.
    """
    position_lift = lifting and position
    if position_lift:
        tau_n += st[LIFT_EXCESS]
    cap = st[TAU_PREV] + (co[LIFTOFF_STEP] if lifting else 0.0)
    if tau_n > cap:
        st[RAMP_SHORT] = tau_n - cap if position_lift else 0.0
        tau_n = cap
        if position:
            # r0 waits at the estimate, so that it does not run away from a mover that
            # cannot follow yet (no catch-up sprint after lift-off)
            profile_reset(st[P_POSITION + outer_loop.P_PROFILE:P_POSITION + outer_loop.P_PI],
                          x_hat_nm)
            st[R0_NM] = x_hat_nm
        split_reset(st[P_SPLIT:], co[C_SPLIT:], tau_n)
    else:
        st[RAMP_SHORT] = 0.0
        if position_lift:
            st[LIFT_EXCESS] += co[LIFT_EXCESS_STEP]
    return tau_n


@numba.njit(cache=True)
def _rounding_error_bar(st: np.ndarray, co: np.ndarray) -> float:
    """``p_sent - p_ideal`` of the actuator models when this tick's coil command acts (the
    force of the pressure rounding the output stage's coil compensation cancels): now (no
    delay), or at k+1 (delay 1: the models advance now with the command sent at k-1, known
    already, since the coil command of tick k acts from k + 1 on)."""
    if co[DELAY] != 0.0:
        pc = co[C_PNEUMATIC:C_EKF]
        return (pneumatic_step(st[P_SENT:P_IDEAL], pc, st[ACT_SLOT])
                - pneumatic_step(st[P_IDEAL:P_EKF], pc, st[ACT_SLOT + 2]))
    return st[P_SENT] - st[P_IDEAL]


@numba.njit(cache=True)
def _actuators_send(st: np.ndarray, co: np.ndarray, p_bar: float, i_ma: float, u_bar: float,
                    load_n: float) -> tuple[float, float, float]:
    """This tick's command in, what acts during [k, k+1) out as ``(pressure bar, current mA,
    load N)`` (:mod:`lau_platform.actuation`: the command of tick k - delay); the models
    advance with it unless they did before the output stage (:func:`_rounding_error_bar`)."""
    p_act, i_act, u_act, l_act = delay_push(st[ACT_SLOT:P_SENT], co[DELAY], p_bar, i_ma,
                                            u_bar, load_n)
    if co[ROUNDING] == 0.0 or co[DELAY] == 0.0:
        pc = co[C_PNEUMATIC:C_EKF]
        pneumatic_step(st[P_SENT:P_IDEAL], pc, p_act)
        if co[ROUNDING] != 0.0:
            pneumatic_step(st[P_IDEAL:P_EKF], pc, u_act)
    return p_act, i_act, l_act


class _Signals:
    """The signal slots of the agent's state array as attributes (for the outer loops'
    Python methods, which write ``r_nm`` / ``r0_nm`` / ``v_m_s2``)."""

    __slots__ = ("st",)

    def __init__(self, st: np.ndarray) -> None:
        self.st = st

    r_nm = slot(R_NM, "Operator setpoint r, nm.", "st")
    r0_nm = slot(R0_NM, "Profile output r0, nm.", "st")
    v_m_s2 = slot(V_M_S2, "Linear controller output v, m/s^2.", "st")


@numba.njit(cache=True)
def agent_report(st: np.ndarray, report_pressure: bool) -> tuple[float, float, float, bool]:
    """:meth:`LauAgent.report` of the agent state ``st`` (compiled)."""
    f_d = st[P_PLATFORM + P_DIST] if report_pressure else st[P_EKF + 2]
    return st[P_EKF] * 1e-6, st[P_EKF + 1] * 1e-6, f_d, st[COIL_FAULT] != 0.0


@numba.njit(cache=True)
def platform_command(st: np.ndarray, f_n: float) -> bool:
    """:meth:`LauAgent.set_platform_command_n` on the agent state ``st`` (compiled); False,
    nothing changed, for a force that is not finite or beyond :data:`MAX_PLATFORM_FORCE_N`."""
    if not (math.isfinite(f_n) and abs(f_n) <= MAX_PLATFORM_FORCE_N):
        return False
    st[P_PLATFORM + F_CMD] = f_n
    st[MODE] = 1.0
    st[LIFT_EXCESS] = 0.0    # a position-mode lift-off excess ends with the mode
    return True


class LauAgent:
    """Controller of one LAU (see module doc). ``tuning`` selects ``[control.<tuning>]``.

    Its state lives in one float64 array (signals, its own state, then every block's), its
    constants in another; the blocks (``ekf``, ``contact``, ``split``, ``kf``, ``output``
    and the two outer loops) are views into them, and :func:`agent_tick` runs a tick over
    both in one compiled call.
    """

    def __init__(self, cfg: BenchConfig, *, tuning: str = "improved", unit: str = "unit0") -> None:
        if tuning not in TUNINGS:
            raise UsageError(f"tuning: expected one of {', '.join(TUNINGS)}, got {tuning!r}")
        self.cfg = cfg
        self.unit = unit
        self.tuning = tuning
        self.design: ControlDesign = derive_design(cfg, tuning)
        d = self.design
        n_split, c_split = split_sizes(d.split)
        st = self._st = np.zeros(P_SPLIT + n_split)
        co = self._co = np.zeros(C_SPLIT + c_split)
        self._n_per_bar = cfg.plant.area_m2 * BAR_TO_PA
        self._weight = cfg.plant.weight_n
        self._travel_mm = (0.0, cfg.contact.limiter_mm)
        self._report_pressure = cfg.control.platform_disturbance == "pressure"
        liftoff_step_n = cfg.control.liftoff_force_rate_n_s * cfg.simulation.ts_s
        co[WEIGHT], co[AREA], co[N_PER_BAR] = self._weight, cfg.plant.area_m2, self._n_per_bar
        co[K_CURRENT], co[INV_K_CURRENT] = cfg.current.k_current, d.inv_k_current
        co[LIFTOFF_STEP] = liftoff_step_n
        co[LIFT_EXCESS_STEP] = liftoff_step_n * LIFTOFF_EXCESS_RATE_RATIO
        co[DELAY] = check_delay(cfg.simulation.actuation_delay_ticks)
        co[ROUNDING] = 1.0 if d.tuning.output.coil_quantisation_compensation else 0.0
        co[C_EKF:C_CONTACT] = d.ekf.hot
        self._sig = _Signals(st)
        # The blocks, over views of the two arrays (state is (re)initialised on the first
        # frame).
        ts = cfg.simulation.ts_s
        self.sent = PneumaticModel(cfg.pneumatic, ts, 0.0, st[P_SENT:P_IDEAL],
                                   co[C_PNEUMATIC:C_EKF])
        self.ekf = DisturbanceObserver(d.ekf, 0.0, 0.0, st[P_EKF:P_CONTACT])
        relax_mm_s = cfg.control.liftoff_force_rate_n_s / cfg.contact.oring_stiffness_n_m * 1e3
        self.contact = OringContact(cfg.control.oring_contact_mm,
                                    LIFTOFF_SPEED_RATIO * relax_mm_s, ts,
                                    st[P_CONTACT:P_POSITION], co[C_CONTACT:C_POSITION])
        self._position = PositionLoop(cfg, d, self._sig, st[P_POSITION:P_PLATFORM],
                                      co[C_POSITION:C_PLATFORM])
        self._platform = PlatformLoop(cfg, self._sig, st[P_PLATFORM:P_KF],
                                      co[C_PLATFORM:C_KF])
        self.kf = KfCompensation(d.kf, 0.0, st[P_KF:P_OUTPUT], co[C_KF:C_OUTPUT])
        self.output = OutputStage(cfg.dac, d.tuning.output, self._n_per_bar, d.inv_k_current,
                                  st[P_OUTPUT:P_SPLIT], co[C_OUTPUT:C_SPLIT])
        self.split = FrequencySplit(d.split, 0.0, st[P_SPLIT:], co[C_SPLIT:])
        # Load (or compile) the kernel now, not in the first tick of a real-time loop: one
        # tick on copies of the arrays.
        agent_tick(st.copy(), co, 0.0, 0.0, False, 0.0, 0.0, False)

    # ---------------------------------------------------------------- commands from outside
    def set_setpoint_mm(self, r_mm: float) -> None:
        """New operator setpoint r in mm (position mode). Raises :class:`UsageError` if not a
        finite number inside the travel ``[0, limiter]`` mm."""
        try:
            r = float(r_mm)
        except (TypeError, ValueError) as exc:
            raise UsageError(f"setpoint: expected a number in mm, got {r_mm!r}") from exc
        lo, hi = self._travel_mm
        if not isfinite(r):
            raise UsageError(f"setpoint: expected a finite number in mm, got {r_mm!r}")
        if not lo <= r <= hi:
            raise UsageError(f"setpoint: expected a position inside the travel [{lo:g}, {hi:g}] "
                             f"mm, got {r:g} mm")
        if self._st[MODE] != 0.0:
            self._position.enter(self.ekf.x0)
            self._st[MODE] = 0.0
        self._position.set_setpoint_nm(r * 1e6)

    def set_platform_command_n(self, f_n: float) -> None:
        """Platform mode (coordinator's unit): ``f_n`` is the force this unit must add, at its
        attachment point, to its own weight and magnetic force (docs/platform.md).

        The agent compensates ``m g + F_mag,avg(x_hat)``, applies ``f_n``, reports its
        disturbance estimate (:meth:`report`) instead of compensating it, and feeds ``f_n`` to
        the EKF as a known load. The frequency split and KF compensation run as in
        single-unit mode. :meth:`set_setpoint_mm` returns to position mode (the profile
        restarts from the current estimate, bumplessly). Raises :class:`UsageError` for a
        non-finite or absurd force.
        """
        try:
            f = float(f_n)
        except (TypeError, ValueError) as exc:
            raise UsageError(f"platform force command: expected a number in N, got "
                             f"{f_n!r}") from exc
        if not platform_command(self._st, f):
            raise UsageError(f"platform force command: expected a finite force within "
                             f"+-{MAX_PLATFORM_FORCE_N:g} N, got {f_n!r}")

    def platform_force_from_frame_n(self, frame: SensorFrame) -> float:
        """The platform force this unit delivers according to ``frame`` (no coil current):
        ``A p_sensor - m g - F_mag,avg(x)``, for a bumpless hand-over to the coordinator."""
        x_mm = (frame.x_enc_um * 1e-3 if interferometer_lost(frame)
                else frame.x_ifm_nm * 1e-6)
        return frame.p_sensor_bar * self._n_per_bar - self._weight - guarded_f_mag_avg(x_mm)

    def report(self) -> tuple[float, float, float, bool]:
        """What the coordinator needs after the last tick: ``(x_hat mm, v_hat mm/s, F_d_hat N,
        actuator fault)`` (fields of :class:`agents.coordinator.UnitReport`).

        ``F_d_hat`` is ``control.platform_disturbance``: ``pressure`` (default) the unit's own
        pneumatic force error ``A (p_sensor - p_model)`` (d_p of (2.18) as its pressure sensor
        sees it, against the ZOH model (4.23) of what was sent), ``ekf`` the EKF's F_d. On the
        platform the mover's motion is imposed by the rigid body, so the EKF's F_d carries the
        mover's own inertia and damping and the actuator-model lag, not the unit's actuator
        errors (docs/platform.md); the pressure sensor does see them.
        """
        return agent_report(self._st, self._report_pressure)

    @property
    def reports_pressure(self) -> bool:
        """Whether :meth:`report`'s ``F_d_hat`` is the pressure's (else the EKF's)."""
        return self._report_pressure

    @property
    def started(self) -> bool:
        """Whether the agent has had its first frame (:meth:`_start`)."""
        return bool(self._st[STARTED] != 0.0)

    @property
    def state(self) -> np.ndarray:
        """The state array :func:`agent_tick` updates (module doc; for compiled callers)."""
        return self._st

    @property
    def constants(self) -> np.ndarray:
        """The constants array :func:`agent_tick` reads (do not change it)."""
        return self._co

    @property
    def mode(self) -> str:
        """``position`` or ``platform``: the strategy of the outer loop."""
        return PlatformLoop.mode if self._st[MODE] != 0.0 else PositionLoop.mode

    # ---------------------------------------------------------------------------- the tick
    def tick(self, frame: SensorFrame) -> ActuatorCommand:
        """One sample of Fig. 4.1 (:func:`agent_tick`; the first frame starts the agent)."""
        if self._st[STARTED] == 0.0:
            self._start(frame)
        p_cmd, i_cmd = agent_tick(self._st, self._co, float(frame.tick), frame.x_ifm_nm,
                                  frame.ifm_fault, frame.x_enc_um, frame.p_sensor_bar,
                                  frame.coil_fault)
        return ActuatorCommand(frame.tick, p_cmd, i_cmd)

    def _start(self, frame: SensorFrame) -> None:
        """Initial state from the first frame: the mover is taken to be at rest where it is
        measured, held by the measured pressure with no coil current.

        Resting on the O-ring, F_d_hat starts at 0 (the contact force is not a disturbance).
        Held in the air, F_d_hat starts at the force balance of (2.28) at rest,
        ``F_d = F_weight + F_mag,avg(x) - A p0`` (plus a known load): the model error (mostly
        the hysteresis offset from the average polynomial (2.7)) the EKF would otherwise have
        to learn in a start-up transient. With it, (4.68) returns ``tau_c = A p0`` on the first
        tick and the split, KF compensation and actuator models start settled at p0: a
        bumpless start at an operating point (``LauPlant(x0_mm=...)`` or a unit handed over in
        flight). Until the first command acts, the plant applies :func:`hold_command`.
        """
        st = self._st
        z_nm = frame.x_enc_um * 1e3 if interferometer_lost(frame) else frame.x_ifm_nm
        p0 = frame.p_sensor_bar if isfinite(frame.p_sensor_bar) else 0.0
        p0 = self.output.clip_pressure(p0)
        load = self._platform.f_cmd_n if st[MODE] != 0.0 else 0.0
        f_d0 = 0.0
        if z_nm >= self.contact.oring_nm and p0 > 0.0:
            f_d0 = (self._weight + guarded_f_mag_avg(z_nm * 1e-6) - p0 * self._n_per_bar)
            f_d0 += load
        self.ekf.reset(z_nm, f_d0)
        self.contact.reset(f_d0)
        self._position.start(z_nm)
        f0 = p0 * self._n_per_bar
        self.split.reset(f0)
        st[TAU_PREV] = f0
        self.kf.reset(p0)
        st[LIFT_EXCESS] = 0.0
        st[RAMP_SHORT] = 0.0
        # the actuator models settled at p0; the hold command acts until the first one does
        self.sent.reset(p0)
        pneumatic_reset(st[P_IDEAL:P_EKF], self._co[C_PNEUMATIC:C_EKF], p0)
        hold = hold_command(frame)
        # a pressure that is no number cannot drive a model: the model's own start instead
        p_hold = hold.pressure_bar if isfinite(hold.pressure_bar) else p0
        st[ACT_SLOT:ACT_SLOT + 4] = (p_hold, hold.current_ma, p_hold, load)
        st[STARTED] = 1.0

    # --------------------------------------------------------------------------- read-outs
    def signal_values(self) -> tuple[float, ...]:
        """Values of :data:`AGENT_SIGNALS` of the last tick, in that order (cheap, for
        recording)."""
        return tuple(self._st[:N_SIGNALS].tolist())

    def prediction_inputs(self) -> tuple[float, float]:
        """The actuator-model outputs (4.22)-(4.24) the EKF's last prediction was driven with:
        ``(pressure bar, a known load included; current mA)``."""
        return float(self._st[PRED_P_BAR]), float(self._st[PRED_I_MA])

    def signals(self) -> dict[str, float]:
        """Every internal signal of the last tick by name (units in :data:`AGENT_SIGNALS`)."""
        return dict(zip(AGENT_SIGNALS.names, self.signal_values(), strict=True))

    def telemetry(self) -> dict[str, Any]:
        """JSON-able status summary of the last tick."""
        s = self.signals()
        r = self._position.setpoint_nm
        st = self._st
        return {
            "unit": self.unit, "tuning": self.tuning, "mode": self.mode,
            "tick": int(st[TICK]) if st[STARTED] != 0.0 else -1,
            "controller": self.design.tuning.controller,
            "setpoint_mm": None if r is None else r * 1e-6,
            "r0_mm": s["r0_nm"] * 1e-6, "x_hat_mm": s["x_hat_nm"] * 1e-6,
            "v_hat_mm_s": s["v_hat_nm_s"] * 1e-6, "f_d_hat_n": s["f_d_hat_n"],
            "tau_c_n": s["tau_c_n"], "pressure_bar": s["cmd_pressure_bar"],
            "current_ma": s["cmd_current_ma"], "force_command_n": self._platform.f_cmd_n,
            "saturated": bool(s["saturated"]), "integrator_frozen": bool(s["freeze"]),
            "ifm_fault": bool(st[IFM_FAULT] != 0.0), "coil_fault": bool(st[COIL_FAULT] != 0.0),
        }
