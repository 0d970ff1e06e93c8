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

from lau_platform.design import ControlDesign
from lau_platform.disturbance_observer import DisturbanceObserver, OringContact
from lau_platform.lqr import LqrController
from lau_platform.params import BAR_TO_PA, BenchConfig
from lau_platform.pi_lead import PiLeadController
from lau_platform.setpoint_profile import SetpointProfile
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


class PositionLoop:
    """Setpoint profile, linear controller and reference feedforward of one unit (module doc).

    ``v`` is the PI-lead (4.78) on ``r0 - x_hat`` or the LQR (4.75) on ``(x_hat - r0, v_hat -
    r0')``, plus with ``reference_feedforward`` the profile's acceleration (filtered once more
    through (4.4)) and damping term ``(C/m) r0'``: with (4.66)-(4.67) that is the force the
    linearised mover needs to follow r0 exactly.
    """

    mode: ClassVar[str] = "position"
    #: Force the unit applies to something other than its mover: none.
    load_n: ClassVar[float] = 0.0

    __slots__ = ("_c_over_m", "_feedforward", "_ff_acc", "_ff_gain", "_ff_pole", "_mass",
                 "_oring_nm", "_r_nm", "_sig", "_ts", "_use_lqr", "lqr", "pi", "profile")

    def __init__(self, cfg: BenchConfig, design: ControlDesign, sig: LoopSignals) -> None:
        ts = cfg.simulation.ts_s
        out = design.tuning.output
        self._ts = ts
        self._sig = sig
        self._mass = cfg.plant.mass_kg
        self._c_over_m = cfg.plant.c_damp_n_s_m / cfg.plant.mass_kg
        self._oring_nm = cfg.control.oring_contact_mm * 1e6
        self._use_lqr = design.tuning.controller == "lqr"
        self._feedforward = out.reference_feedforward
        self._ff_pole, self._ff_gain = design.profile.pole, design.profile.gain
        self._ff_acc = 0.0     # filtered profile acceleration (feedforward), nm/s^2
        self._r_nm = math.nan  # operator setpoint; NaN until set or taken from the first frame
        self.profile = SetpointProfile(design.profile, 0.0)
        self.pi = PiLeadController(design.pi_lead, ts)
        self.lqr = LqrController(design.lqr, ts)

    @property
    def setpoint_nm(self) -> float | None:
        """The operator setpoint r in nm, None before one is set or the loop has started."""
        return None if math.isnan(self._r_nm) else self._r_nm

    def set_setpoint_nm(self, r_nm: float) -> None:
        """New operator setpoint r (nm, checked by the caller); the profile ramps to it."""
        self._r_nm = r_nm

    def start(self, z_nm: float) -> None:
        """First frame: the profile rests at the measurement, which is also the setpoint unless
        one was given (the unit holds where it is)."""
        self.profile.reset(z_nm)
        if math.isnan(self._r_nm):
            self._r_nm = z_nm
        self._sig.r_nm = self._r_nm

    def enter(self, x_hat_nm: float) -> None:
        """Take over from another strategy: the profile restarts at the estimate and the
        controllers from zero, so that r0 - x_hat starts at 0 (bumpless)."""
        self.profile.reset(x_hat_nm)
        self.pi.reset()
        self.lqr.reset()

    def step(self, ekf: DisturbanceObserver, contact: OringContact, freeze: bool,
             frame: SensorFrame, p_model_bar: float) -> LoopForces:
        """r -> r0 (4.1)-(4.4) -> v (4.75) or (4.78); returns ``(m v, F_d_hat, 0)``."""
        x_hat = ekf.x0
        profile = self.profile
        if contact.lifted_off:
            # From now on F_d_hat carries the model error that the position error carried while
            # the estimate was held on the O-ring. Re-anchor the profile at the estimate
            # (keeping its speed) so that the two do not add up to a kick.
            profile.shift(x_hat - profile.output)
            self.pi.reset()
            self.lqr.reset()
        sig = self._sig
        r = self._r_nm
        sig.r_nm = r
        r0 = profile.step(r, self._ts)                                # (4.1)-(4.4)
        sig.r0_nm = r0
        if self._feedforward:
            sp = profile.speed
            # r0'' of (4.4) jumps by w_c r_dot at every corner of the rate-limited ramp: a
            # 100 nm step is a one-tick 0.18 m/s^2 pulse (80 mA of coil). Feed forward the
            # acceleration passed once more through the profile filter (4.4) instead: the
            # same velocity change, spread over 1/w_c, no pulse (docs/validation.md).
            self._ff_acc = self._ff_pole * self._ff_acc + self._ff_gain * profile.accel
            ff = (self._ff_acc + self._c_over_m * sp) * 1e-9
        else:
            sp = 0.0
            ff = 0.0
        if self._use_lqr:
            v = self.lqr.step(x_hat - r0, ekf.x1 - sp, freeze)        # (4.75)
        else:
            v = self.pi.step((r0 - x_hat) * 1e-9, freeze)             # (4.78)
        v += ff
        sig.v_m_s2 = v
        return self._mass * v, ekf.x2, 0.0

    @property
    def lifting(self) -> bool:
        """Resting on the O-ring, is the setpoint above it (the mover must lift off)?"""
        return self._r_nm > self._oring_nm

    def wait_at(self, x_hat_nm: float) -> None:
        """The lift-off ramp holds tau_c back: r0 waits at the estimate, so that it does not
        run away from a mover that cannot follow yet (no catch-up sprint after lift-off)."""
        self.profile.reset(x_hat_nm)
        self._sig.r0_nm = x_hat_nm


class PlatformLoop:
    """The coordinator's unit (module doc): ``m v`` is the coordinator's force command.

    After a coil fault the coordinator freezes this unit's force; the unit then holds its own
    height with the pneumatic path, a PI on the damping-dominated point ``C s``: crossover
    ``w = K_p / C``, ``K_i = K_p w / 4`` (``control.fault_hold_omega_rad_s``), so that the DoF
    it alone drove does not drift onto a stop.
    """

    mode: ClassVar[str] = "platform"

    __slots__ = ("_hold_int", "_hold_ki", "_hold_kp", "_hold_x_nm", "_mass", "_n_per_bar",
                 "_sig", "_ts", "f_cmd_n", "p_dist_n")

    def __init__(self, cfg: BenchConfig, sig: LoopSignals) -> None:
        self._ts = cfg.simulation.ts_s
        self._sig = sig
        self._mass = cfg.plant.mass_kg
        self._n_per_bar = cfg.plant.area_m2 * BAR_TO_PA
        w_h = cfg.control.fault_hold_omega_rad_s
        self._hold_kp = cfg.plant.c_damp_n_s_m * w_h           # N/m
        self._hold_ki = self._hold_kp * w_h / HOLD_KI_RATIO    # N/(m s)
        self._hold_x_nm: float | None = None                   # height held after a coil fault
        self._hold_int = 0.0                                   # m s
        self.f_cmd_n = 0.0     # the coordinator's force command, N
        self.p_dist_n = 0.0    # A (p_sensor - p_model) of the last free tick, N

    def on_coil_fault(self, x_hat_nm: float) -> None:
        """The coil is gone: from now on hold the height the unit has now."""
        self._hold_x_nm = x_hat_nm

    def step(self, ekf: DisturbanceObserver, contact: OringContact, freeze: bool,
             frame: SensorFrame, p_model_bar: float) -> LoopForces:
        """Returns ``(f_cmd, 0, fault hold force)``; updates the reported disturbance."""
        x_hat = ekf.x0
        sig = self._sig
        sig.r0_nm = x_hat
        f = self.f_cmd_n
        sig.v_m_s2 = f / self._mass
        p_sensor = frame.p_sensor_bar
        if not contact.contact and math.isfinite(p_sensor):
            # d_p of (2.18) as the unit's pressure sensor sees it, against the ZOH model (4.23)
            # of what was applied. Resting on the O-ring, the base takes the unit's force
            # error, not the platform: the last free value is kept.
            self.p_dist_n = (p_sensor - p_model_bar) * self._n_per_bar
        hold = 0.0
        if self._hold_x_nm is not None:
            e_m = (self._hold_x_nm - x_hat) * 1e-9
            if not freeze:
                self._hold_int += e_m * self._ts
            hold = self._hold_kp * e_m + self._hold_ki * self._hold_int
        return f, 0.0, hold

    @property
    def lifting(self) -> bool:
        """Resting on the O-ring, the unit always lifts off: the coordinator wants it up."""
        return True

    @property
    def load_n(self) -> float:
        """The force command goes into the platform: a known load on the mover (EKF input)."""
        return self.f_cmd_n

    def wait_at(self, x_hat_nm: float) -> None:
        """Nothing waits: r0 is the estimate already."""
