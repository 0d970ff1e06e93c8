"""The outer loop of Fig. 4.1: what one unit's agent asks the mover to do, as two strategies.

Each tick, after the disturbance observer's correction, the agent asks its outer loop for the
three inputs of the feedback linearisation (4.68) (:mod:`lau_platform.feedback_linearisation`):

* the force ``m v`` of the linear part (N),
* the disturbance estimate that (4.68) compensates (N),
* a force added to tau_c outside (4.68) (N; the pneumatic fault hold, else 0).

:class:`PositionLoop` (a unit on its own, the thesis' structure): operator setpoint r, setpoint
profile (4.1)-(4.4) -> r0, LQR (4.75) or PI-lead (4.78) -> v, optional reference feedforward,
anti-windup, and the re-anchoring of the profile at lift-off from the O-ring. It compensates
the EKF's F_d_hat in (4.68).

:class:`PlatformLoop` (a unit under the coordinator, docs/platform.md): the coordinator's
force command replaces ``m v``; F_d_hat is not compensated but reported (the coordinator maps
it through the geometry), here as the unit's own pressure disturbance ``A (p_sensor -
p_model)``; the command is a known load for the EKF; after a coil fault a pneumatic PI holds
the unit's own height.

Both write the signals they produce (``r_nm``, ``r0_nm``, ``v_m_s2`` of
:data:`lau_platform.signals.AGENT_SIGNALS`) into the agent's signal slots given at construction.
"""

from __future__ import annotations

import math
from typing import ClassVar, Protocol

import numba
import numpy as np

from lau_platform import lqr, pi_lead, setpoint_profile
from lau_platform.design import ControlDesign
from lau_platform.disturbance_observer import DisturbanceObserver, OringContact
from lau_platform.kernel_state import array_of, slot
from lau_platform.lqr import LqrController, lqr_step
from lau_platform.params import BAR_TO_PA, BenchConfig
from lau_platform.pi_lead import PiLeadController, pi_lead_step
from lau_platform.setpoint_profile import SetpointProfile, profile_step
from lau_platform.signals import SensorFrame

#: The three inputs of (4.68) an outer loop returns: (m v, F_d compensated, added force), N.
LoopForces = tuple[float, float, float]

#: Fault hold: integral gain K_i = K_p w / HOLD_KI_RATIO: the PI's zero at a quarter of the
#: crossover w, so the integrator costs atan(1/4) = 14 deg of phase there.
HOLD_KI_RATIO = 4.0


class LoopSignals(Protocol):
    """The agent signals an outer loop writes (names of AGENT_SIGNALS)."""

    r_nm: float
    r0_nm: float
    v_m_s2: float


class OuterLoop(Protocol):
    """A strategy of the outer loop (module doc)."""

    mode: ClassVar[str]

    def step(self, ekf: DisturbanceObserver, contact: OringContact, freeze: bool,
             frame: SensorFrame, p_model_bar: float) -> LoopForces:
        """One tick after the correction: the three inputs of (4.68) (module doc).

        ``freeze`` stops the integrators (anti-windup); ``p_model_bar`` is the pressure model
        (4.23) at k, ``frame`` the tick's sensor frame.
        """
        ...

    @property
    def lifting(self) -> bool:
        """Resting on the O-ring, must the mover lift off (the lift-off limit applies)?"""
        ...

    @property
    def load_n(self) -> float:
        """Force the unit applies to something other than its mover (the EKF's known load)."""
        ...

    def wait_at(self, x_hat_nm: float) -> None:
        """The lift-off limit held tau_c back this tick: wait at the estimate."""
        ...


#: Slots of the position loop's state array: the operator setpoint r (nm; NaN until set or
#: taken from the first frame), the filtered profile acceleration of the feedforward
#: (nm/s^2), then the profile's, the PI-lead's and the LQR's states.
R_NM, FF_ACC = range(2)
P_PROFILE = 2
P_PI = P_PROFILE + setpoint_profile.N_STATE
P_LQR = P_PI + pi_lead.N_STATE
N_POSITION_STATE = P_LQR + lqr.N_STATE
#: Slots of its constants: Ts, m, C/m, the O-ring contact height (nm), LQR (1) or PI-lead
#: (0), the reference feedforward (1 / 0) and its filter (4.4), then the profile's, the
#: PI-lead's and the LQR's constants.
TS, MASS, C_OVER_M, ORING_NM, USE_LQR, FEEDFORWARD, FF_POLE, FF_GAIN = range(8)
C_PROFILE = 8
C_PI = C_PROFILE + setpoint_profile.N_CONST
C_LQR = C_PI + pi_lead.N_CONST
N_POSITION_CONST = C_LQR + lqr.N_CONST


@numba.njit(cache=True)
def position_step(s: np.ndarray, c: np.ndarray, x: np.ndarray, lifted_off: bool,
                  freeze: bool) -> tuple[float, float, float, float, float]:
    """:meth:`PositionLoop.step` over the state ``s`` and constants ``c`` with the corrected
    EKF estimate ``x`` (compiled): r -> r0 (4.1)-(4.4) -> v (4.75) or (4.78); returns
    ``(m v, F_d_hat, 0, r0, v)``."""
    x_hat = x[0]
    prof = s[P_PROFILE:P_PI]
    prof_c = c[C_PROFILE:C_PI]
    pi_s, pi_c = s[P_PI:P_LQR], c[C_PI:C_LQR]
    lqr_s, lqr_c = s[P_LQR:N_POSITION_STATE], c[C_LQR:N_POSITION_CONST]
    if lifted_off:
        # From now on F_d_hat carries the model error that the position error carried while
        # the estimate was held on the O-ring. Re-anchor the profile at the estimate
        # (keeping its speed) so that the two do not add up to a kick.
        delta = x_hat - prof[setpoint_profile.M]
        prof[setpoint_profile.Q] += delta
        prof[setpoint_profile.M] += delta
        pi_s[:] = 0.0
        lqr_s[:] = 0.0
    ts = c[TS]
    r0 = profile_step(prof, prof_c, s[R_NM], ts)                   # (4.1)-(4.4)
    if c[FEEDFORWARD] != 0.0:
        sp = prof[setpoint_profile.SPEED]
        # r0'' of (4.4) jumps by w_c r_dot at every corner of the rate-limited ramp: a
        # 100 nm step is a one-tick 0.18 m/s^2 pulse (80 mA of coil). Feed forward the
        # acceleration passed once more through the profile filter (4.4) instead: the
        # same velocity change, spread over 1/w_c, no pulse (docs/validation.md).
        s[FF_ACC] = c[FF_POLE] * s[FF_ACC] + c[FF_GAIN] * prof[setpoint_profile.ACC]
        ff = (s[FF_ACC] + c[C_OVER_M] * sp) * 1e-9
    else:
        sp = 0.0
        ff = 0.0
    if c[USE_LQR] != 0.0:
        v = lqr_step(lqr_s, lqr_c, x_hat - r0, x[1] - sp, freeze)   # (4.75)
    else:
        v = pi_lead_step(pi_s, pi_c, (r0 - x_hat) * 1e-9, freeze)   # (4.78)
    v += ff
    return c[MASS] * v, x[2], 0.0, r0, v


class PositionLoop:
    """Setpoint profile, linear controller and reference feedforward of one unit (module doc).

    ``v`` is the PI-lead (4.78) on ``r0 - x_hat`` or the LQR (4.75) on ``(x_hat - r0, v_hat -
    r0')``, plus with ``reference_feedforward`` the profile's acceleration (filtered once more
    through (4.4)) and damping term ``(C/m) r0'``: with (4.66)-(4.67) that is the force the
    linearised mover needs to follow r0 exactly. :func:`position_step` over the arrays ``s``,
    ``c`` (views of an owner's arrays if given), which hold the profile's and controllers'
    arrays too.
    """

    mode: ClassVar[str] = "position"
    #: Force the unit applies to something other than its mover: none.
    load_n: ClassVar[float] = 0.0

    __slots__ = ("_sig", "c", "lqr", "pi", "profile", "s")

    def __init__(self, cfg: BenchConfig, design: ControlDesign, sig: LoopSignals,
                 state: np.ndarray | None = None, const: np.ndarray | None = None) -> None:
        ts = cfg.simulation.ts_s
        out = design.tuning.output
        self._sig = sig
        s = self.s = array_of(N_POSITION_STATE, state)
        c = self.c = array_of(N_POSITION_CONST, const)
        c[TS], c[MASS] = ts, cfg.plant.mass_kg
        c[C_OVER_M] = cfg.plant.c_damp_n_s_m / cfg.plant.mass_kg
        c[ORING_NM] = cfg.control.oring_contact_mm * 1e6
        c[USE_LQR] = 1.0 if design.tuning.controller == "lqr" else 0.0
        c[FEEDFORWARD] = 1.0 if out.reference_feedforward else 0.0
        c[FF_POLE], c[FF_GAIN] = design.profile.pole, design.profile.gain
        s[R_NM] = math.nan
        self.profile = SetpointProfile(design.profile, 0.0, s[P_PROFILE:P_PI],
                                       c[C_PROFILE:C_PI])
        self.pi = PiLeadController(design.pi_lead, ts, s[P_PI:P_LQR], c[C_PI:C_LQR])
        self.lqr = LqrController(design.lqr, ts, s[P_LQR:], c[C_LQR:])

    @property
    def setpoint_nm(self) -> float | None:
        """The operator setpoint r in nm, None before one is set or the loop has started."""
        r = float(self.s[R_NM])
        return None if math.isnan(r) else r

    def set_setpoint_nm(self, r_nm: float) -> None:
        """New operator setpoint r (nm, checked by the caller); the profile ramps to it."""
        self.s[R_NM] = r_nm

    def start(self, z_nm: float) -> None:
        """First frame: the profile rests at the measurement, which is also the setpoint unless
        one was given (the unit holds where it is)."""
        self.profile.reset(z_nm)
        if math.isnan(self.s[R_NM]):
            self.s[R_NM] = z_nm
        self._sig.r_nm = float(self.s[R_NM])

    def enter(self, x_hat_nm: float) -> None:
        """Take over from another strategy: the profile restarts at the estimate and the
        controllers from zero, so that r0 - x_hat starts at 0 (bumpless)."""
        self.profile.reset(x_hat_nm)
        self.pi.reset()
        self.lqr.reset()

    def step(self, ekf: DisturbanceObserver, contact: OringContact, freeze: bool,
             frame: SensorFrame, p_model_bar: float) -> LoopForces:
        """r -> r0 (4.1)-(4.4) -> v (4.75) or (4.78); returns ``(m v, F_d_hat, 0)``."""
        m_v, f_d, f_add, r0, v = position_step(self.s, self.c, ekf.x, contact.lifted_off,
                                               bool(freeze))
        sig = self._sig
        sig.r_nm = float(self.s[R_NM])
        sig.r0_nm = r0
        sig.v_m_s2 = v
        return m_v, f_d, f_add

    @property
    def lifting(self) -> bool:
        """Resting on the O-ring, is the setpoint above it (the mover must lift off)?"""
        return bool(self.s[R_NM] > self.c[ORING_NM])

    def wait_at(self, x_hat_nm: float) -> None:
        """The lift-off ramp holds tau_c back: r0 waits at the estimate, so that it does not
        run away from a mover that cannot follow yet (no catch-up sprint after lift-off)."""
        self.profile.reset(x_hat_nm)
        self._sig.r0_nm = x_hat_nm


#: Slots of the platform loop's state array: the coordinator's force command (N), the
#: reported disturbance A (p_sensor - p_model) of the last free tick (N), whether the fault
#: hold is on, the height it holds (nm) and its integral (m s).
F_CMD, P_DIST, HOLD_ON, HOLD_X, HOLD_INT = range(5)
N_PLATFORM_STATE = 5
#: Slots of its constants: Ts, m, N per bar, the fault hold's K_p (N/m) and K_i (N/(m s)).
PTS, PMASS, N_PER_BAR, HOLD_KP, HOLD_KI = range(5)
N_PLATFORM_CONST = 5


@numba.njit(cache=True)
def platform_step(s: np.ndarray, c: np.ndarray, x_hat_nm: float, contact: bool,
                  freeze: bool, p_sensor_bar: float,
                  p_model_bar: float) -> tuple[float, float, float, float, float]:
    """:meth:`PlatformLoop.step` over the state ``s`` and constants ``c`` (compiled); returns
    ``(f_cmd, 0, fault hold force, r0, v)`` and updates the reported disturbance."""
    f = s[F_CMD]
    if not contact and math.isfinite(p_sensor_bar):
        # d_p of (2.18) as the unit's pressure sensor sees it, against the ZOH model (4.23)
        # of what was applied. Resting on the O-ring, the base takes the unit's force
        # error, not the platform: the last free value is kept.
        s[P_DIST] = (p_sensor_bar - p_model_bar) * c[N_PER_BAR]
    hold = 0.0
    if s[HOLD_ON] != 0.0:
        e_m = (s[HOLD_X] - x_hat_nm) * 1e-9
        if not freeze:
            s[HOLD_INT] += e_m * c[PTS]
        hold = c[HOLD_KP] * e_m + c[HOLD_KI] * s[HOLD_INT]
    return f, 0.0, hold, x_hat_nm, f / c[PMASS]


class PlatformLoop:
    """The coordinator's unit (module doc): ``m v`` is the coordinator's force command.

    After a coil fault the coordinator freezes this unit's force; the unit then holds its own
    height with the pneumatic path, a PI on the damping-dominated point ``C s``: crossover
    ``w = K_p / C``, ``K_i = K_p w / 4`` (``control.fault_hold_omega_rad_s``), so that the DoF
    it alone drove does not drift onto a stop. :func:`platform_step` over the arrays ``s``,
    ``c`` (views of an owner's arrays if given).
    """

    mode: ClassVar[str] = "platform"

    __slots__ = ("_sig", "c", "s")

    def __init__(self, cfg: BenchConfig, sig: LoopSignals, state: np.ndarray | None = None,
                 const: np.ndarray | None = None) -> None:
        self._sig = sig
        self.s = array_of(N_PLATFORM_STATE, state)
        c = self.c = array_of(N_PLATFORM_CONST, const)
        c[PTS], c[PMASS] = cfg.simulation.ts_s, cfg.plant.mass_kg
        c[N_PER_BAR] = cfg.plant.area_m2 * BAR_TO_PA
        w_h = cfg.control.fault_hold_omega_rad_s
        c[HOLD_KP] = cfg.plant.c_damp_n_s_m * w_h           # N/m
        c[HOLD_KI] = c[HOLD_KP] * w_h / HOLD_KI_RATIO        # N/(m s)

    f_cmd_n = slot(F_CMD, "The coordinator's force command, N.")
    p_dist_n = slot(P_DIST, "A (p_sensor - p_model) of the last free tick, N.")

    def on_coil_fault(self, x_hat_nm: float) -> None:
        """The coil is gone: from now on hold the height the unit has now."""
        self.s[HOLD_ON] = 1.0
        self.s[HOLD_X] = x_hat_nm

    def step(self, ekf: DisturbanceObserver, contact: OringContact, freeze: bool,
             frame: SensorFrame, p_model_bar: float) -> LoopForces:
        """Returns ``(f_cmd, 0, fault hold force)``; updates the reported disturbance."""
        f, f_d, hold, r0, v = platform_step(self.s, self.c, ekf.x0, contact.contact,
                                            bool(freeze), float(frame.p_sensor_bar),
                                            float(p_model_bar))
        self._sig.r0_nm = r0
        self._sig.v_m_s2 = v
        return f, f_d, hold

    @property
    def lifting(self) -> bool:
        """Resting on the O-ring, the unit always lifts off: the coordinator wants it up."""
        return True

    @property
    def load_n(self) -> float:
        """The force command goes into the platform: a known load on the mover (EKF input)."""
        return float(self.s[F_CMD])

    def wait_at(self, x_hat_nm: float) -> None:
        """Nothing waits: r0 is the estimate already."""
