"""The LAU agent: the control structure of thesis Fig. 4.1 for one unit, one 10 kHz tick at a time.

``tick(SensorFrame) -> ActuatorCommand`` runs, in this order:

1. EKF correction with the interferometer reading (4.16)-(4.18) (encoder if counts were lost);
2. setpoint profile (4.1)-(4.4) -> r0;
3. high-level controller: PI-lead (4.78) or LQR (4.75) -> v, anti-windup while the estimate is
   on the O-ring or an actuator saturated on the previous tick; optional reference
   feedforward; in *force mode* an external force command replaces ``m v``; while resting on
   the O-ring below a higher setpoint, a lift-off ramp of the (pneumatic) force instead;
4. feedback linearisation (4.68) -> tau_c; in *platform mode* (the coordinator's unit, docs/
   platform.md) only the unit's own nonlinearity is compensated, ``tau_c = m g +
   F_mag,avg(x_hat) + f_cmd``: the disturbance estimate is reported, not applied (the
   coordinator maps it through the geometry), and the EKF takes ``f_cmd`` as a known load;
5. dynamic control allocation: frequency split (3.37)-(3.39) (optionally with the coil
   desaturation of :mod:`lau_platform.frequency_split`), transformation (3.40)-(3.41), KF
   compensation (3.42)-(3.58), 1/K_current (3.59);
6. output stage: range clipping, optional noise-shaped rounding to the DAC grid and coil
   compensation of the pressure rounding (improved tuning, docs/validation.md);
7. EKF prediction with the actuator models (4.22)-(4.24) driven by the command the plant
   applies during [k, k+1): the one computed now, or with ``simulation.actuation_delay_ticks =
   1`` the one of tick k-1 (a one-slot FIFO; the runner's hold command
   ``(p_sensor_bar, 0 mA)`` of the first frame at k = 0).

On its first frame the agent takes the mover to be at rest, held by the measured pressure
(:meth:`LauAgent._start`): on the O-ring or at an operating point, it starts in equilibrium.

The agent only sees :class:`SensorFrame` and returns :class:`ActuatorCommand`: it does not know
whether a simulator, a Zenoh link or hardware is on the other side. Design (gains, filters) is
derived from the config at construction (:mod:`lau_platform.design`).
"""

from __future__ import annotations

import math
from typing import Any

from lau_platform import lau_model
from lau_platform.design import ControlDesign, derive_design
from lau_platform.disturbance_observer import DisturbanceObserver, PneumaticModel
from lau_platform.errors import ConfigError, UsageError
from lau_platform.frequency_split import FrequencySplit
from lau_platform.kf_compensation import KfCompensation
from lau_platform.lqr import LqrController
from lau_platform.params import BAR_TO_PA, BenchConfig
from lau_platform.pi_lead import PiLeadController
from lau_platform.setpoint_profile import SetpointProfile
from lau_platform.signals import ActuatorCommand, SensorFrame

TUNINGS = ("thesis", "improved")
MODES = ("position", "force", "platform")

#: Internal signals of one tick, in the order of :meth:`LauAgent.signal_values`, with units.
SIGNALS: tuple[tuple[str, str], ...] = (
    ("z_nm", "nm"),                 # position measurement used by the EKF
    ("r_nm", "nm"),                 # operator setpoint
    ("r0_nm", "nm"),                # profile output (4.4)
    ("x_hat_nm", "nm"),             # EKF position (a posteriori)
    ("v_hat_nm_s", "nm/s"),         # EKF speed
    ("f_d_hat_n", "N"),             # EKF disturbance force
    ("df_d_hat_n_s", "N/s"),        # EKF disturbance derivative
    ("innovation_nm", "nm"),        # z - x_hat prior
    ("v_m_s2", "m/s^2"),            # linear controller output (incl. feedforward)
    ("tau_c_n", "N"),               # commanded total force (4.68)
    ("f_low_n", "N"),               # pneumatic share (3.37)
    ("f_high_n", "N"),              # coil share (3.38)
    ("u_c_pressure_bar", "bar"),    # (3.40)
    ("u_c_current_ma", "mA"),       # (3.41)
    ("u_pressure_bar", "bar"),      # KF-compensated pressure (3.58), before the output stage
    ("u_current_ma", "mA"),         # (3.59), before the output stage
    ("cmd_pressure_bar", "bar"),    # sent
    ("cmd_current_ma", "mA"),       # sent
    ("p_model_bar", "bar"),         # actuator-model pressure fed to the EKF (4.23)
    ("freeze", "bool"),             # integrator frozen (anti-windup)
    ("saturated", "bool"),          # an actuator command was clipped
)


def _grid_round(u: float, lo: float, lsb: float) -> float:
    return lo + round((u - lo) / lsb) * lsb


class LauAgent:
    """Controller of one LAU (see module doc). ``tuning`` selects ``[control.<tuning>]``."""

    def __init__(self, cfg: BenchConfig, *, tuning: str = "improved", unit: str = "unit0") -> None:
        if tuning not in TUNINGS:
            raise UsageError(f"tuning: expected one of {', '.join(TUNINGS)}, got {tuning!r}")
        self.cfg = cfg
        self.unit = unit
        self.tuning = tuning
        self.design: ControlDesign = derive_design(cfg, tuning)
        d = self.design
        tc = d.tuning
        self._ts = cfg.simulation.ts_s
        self._mass = cfg.plant.mass_kg
        self._weight = cfg.plant.weight_n
        self._c_over_m = cfg.plant.c_damp_n_s_m / cfg.plant.mass_kg
        self._n_per_bar = cfg.plant.area_m2 * BAR_TO_PA
        self._k_current = cfg.current.k_current
        self._inv_k_current = d.inv_k_current
        self._oring_nm = cfg.control.oring_contact_mm * 1e6
        self._travel_mm = (0.0, cfg.contact.limiter_mm)
        pd, cd = cfg.dac.pressure_bar, cfg.dac.current_a
        # Highest DAC code: min + (2^bits - 1) LSB, one LSB below max_value (sim/dac.py).
        self._p_lo, self._p_lsb = pd.min_value, pd.lsb
        self._p_hi = pd.min_value + (2**pd.bits - 1) * pd.lsb
        self._i_lo, self._i_lsb = cd.min_value * 1e3, cd.lsb * 1e3
        self._i_hi = (cd.min_value + (2**cd.bits - 1) * cd.lsb) * 1e3
        self._shaping = tc.output.dac_shaping == "error_feedback"
        self._coil_comp = tc.output.coil_quantisation_compensation
        self._feedforward = tc.output.reference_feedforward
        self._use_lqr = tc.controller == "lqr"
        self._ff_pole, self._ff_gain = d.profile.pole, d.profile.gain
        self._ff_acc = 0.0     # filtered profile acceleration (feedforward), nm/s^2
        # Blocks (state is (re)initialised on the first frame).
        self.profile = SetpointProfile(d.profile, 0.0)
        self.ekf = DisturbanceObserver(d.ekf, 0.0)
        self.pi = PiLeadController(d.pi_lead, self._ts)
        self.lqr = LqrController(d.lqr, self._ts)
        self.split = FrequencySplit(d.split, 0.0)
        self.kf = KfCompensation(d.kf, 0.0)
        self.pneu_sent = PneumaticModel(cfg.pneumatic, self._ts)     # EKF input (4.22)-(4.23)
        self.pneu_ideal = PneumaticModel(cfg.pneumatic, self._ts)    # response to unrounded u
        self._mode = "position"
        self._r_nm: float | None = None
        self._f_cmd_n = 0.0
        self._started = False
        self._saturated = False
        self._f_d_hold = 0.0   # F_d_hat kept while on the O-ring, N
        self._tau_prev = 0.0   # tau_c of the previous tick, N
        self._contact_prev = False
        self._liftoff_step_n = cfg.control.liftoff_force_rate_n_s * self._ts
        self._e_p = 0.0        # error-feedback memory, bar
        self._e_i = 0.0        # error-feedback memory, mA
        self._tick = -1
        self._ifm_fault = False
        self._coil_fault = False
        # pneumatic-only hold of the unit's own height after a coil fault (platform mode):
        # PI on a damping-dominated point, crossover w = Kp / C, Ki = Kp w / 4.
        w_h = cfg.control.fault_hold_omega_rad_s
        self._hold_kp = cfg.plant.c_damp_n_s_m * w_h          # N/m
        self._hold_ki = self._hold_kp * w_h / 4.0             # N/(m s)
        self._hold_x_nm: float | None = None
        self._report_pressure = cfg.control.platform_disturbance == "pressure"
        self._p_dist_n = 0.0   # A (p_sensor - p_model) of the last tick, N
        self._hold_int = 0.0                                  # m s
        self._last: tuple[float, ...] = (0.0,) * len(SIGNALS)
        delay = cfg.simulation.actuation_delay_ticks
        if delay not in (0, 1):
            raise ConfigError("simulation.actuation_delay_ticks", "0 or 1 ticks", delay)
        self._delayed = delay == 1
        # One-slot FIFO (delay 1): what the plant applies during [k, k+1) - the pressure and
        # current sent at k-1, the unrounded pressure u_p behind it (for pneu_ideal) and the
        # platform force it was computed for (the EKF's known load). Filled by _start.
        self._q_p_bar = 0.0
        self._q_i_ma = 0.0
        self._q_u_bar = 0.0
        self._q_f_n = 0.0

    # ---------------------------------------------------------------- commands from outside
    def set_setpoint_mm(self, r_mm: float) -> None:
        """New operator setpoint r in mm (position mode). Raises :class:`UsageError` if not a
        finite number inside the travel ``[0, limiter]`` mm."""
        try:
            r = float(r_mm)
        except (TypeError, ValueError) as exc:
            raise UsageError(f"setpoint: expected a number in mm, got {r_mm!r}") from exc
        lo, hi = self._travel_mm
        if not math.isfinite(r):
            raise UsageError(f"setpoint: expected a finite number in mm, got {r_mm!r}")
        if not lo <= r <= hi:
            raise UsageError(f"setpoint: expected a position inside the travel [{lo:g}, {hi:g}] "
                             f"mm, got {r:g} mm")
        if self._mode != "position":
            self._enter_position_mode()
        self._r_nm = r * 1e6

    def set_force_command_n(self, f_n: float) -> None:
        """Platform mode: bypass profile and linear controller; ``f_n`` replaces ``m v`` in (4.68).

        The EKF, the compensation of the unit's own weight, magnetic force and estimated
        disturbance, and the allocation keep running. :meth:`set_setpoint_mm` returns to
        position mode (the profile restarts from the current estimate, bumplessly).
        """
        try:
            f = float(f_n)
        except (TypeError, ValueError) as exc:
            raise UsageError(f"force command: expected a number in N, got {f_n!r}") from exc
        if not math.isfinite(f) or abs(f) > 100.0:
            raise UsageError(f"force command: expected a finite force within +-100 N, got {f_n!r}")
        self._mode = "force"
        self._f_cmd_n = f

    def set_platform_command_n(self, f_n: float) -> None:
        """Platform mode (coordinator's unit): ``f_n`` is the force this unit must add, at its
        attachment point, to its own weight and magnetic force (docs/platform.md).

        The agent compensates ``m g + F_mag,avg(x_hat)``, applies ``f_n``, reports its EKF
        disturbance estimate (:meth:`report`) instead of compensating it, and feeds ``f_n`` to
        the EKF as a known load. The frequency split and KF compensation run as in
        single-unit mode. Raises :class:`UsageError` for a non-finite or absurd force.
        """
        try:
            f = float(f_n)
        except (TypeError, ValueError) as exc:
            raise UsageError(f"platform force command: expected a number in N, got "
                             f"{f_n!r}") from exc
        if not math.isfinite(f) or abs(f) > 100.0:
            raise UsageError(f"platform force command: expected a finite force within +-100 N,"
                             f" got {f_n!r}")
        self._mode = "platform"
        self._f_cmd_n = f

    def platform_force_from_frame_n(self, frame: SensorFrame) -> float:
        """The platform force this unit delivers according to ``frame`` (no coil current):
        ``A p_sensor - m g - F_mag,avg(x)``, for a bumpless hand-over to the coordinator."""
        x_mm = (frame.x_enc_um * 1e-3 if frame.ifm_fault or not math.isfinite(frame.x_ifm_nm)
                else frame.x_ifm_nm * 1e-6)
        return (frame.p_sensor_bar * self._n_per_bar - self._weight
                - lau_model.guarded_f_mag_avg(x_mm))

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
        e = self.ekf
        f_d = self._p_dist_n if self._report_pressure else e.x2
        return e.x0 * 1e-6, e.x1 * 1e-6, f_d, self._coil_fault

    @property
    def mode(self) -> str:
        return self._mode

    def _enter_position_mode(self) -> None:
        self._mode = "position"
        self.profile.reset(self.ekf.x0)
        self.pi.reset()
        self.lqr.reset()

    # ---------------------------------------------------------------------------- the tick
    def _start(self, frame: SensorFrame, z_nm: float) -> None:
        """Initial state from the first frame: the mover is taken to be at rest at ``z_nm``,
        held by the measured pressure with no coil current.

        Resting on the O-ring, F_d_hat starts at 0 (the contact force is not a disturbance).
        Held in the air, F_d_hat starts at the force balance of (2.28) at rest,
        ``F_d = F_weight + F_mag,avg(x) - A p0``: the model error (mostly the hysteresis
        offset from the average polynomial (2.7)) the EKF would otherwise have to learn in a
        start-up transient. With it, (4.68) returns ``tau_c = A p0`` on the first tick and the
        split, KF compensation and actuator models start settled at p0: a bumpless start at
        an operating point (``LauPlant(x0_mm=...)`` or a unit handed over in flight).
        """
        p0 = frame.p_sensor_bar if math.isfinite(frame.p_sensor_bar) else 0.0
        p0 = min(max(p0, self._p_lo), self._p_hi)
        f_d0 = 0.0
        if z_nm >= self._oring_nm and p0 > 0.0:
            f_d0 = (self._weight + lau_model.guarded_f_mag_avg(z_nm * 1e-6)
                    - p0 * self._n_per_bar)
            if self._mode == "platform":
                f_d0 += self._f_cmd_n  # the EKF's known load: the force into the platform
        self.ekf.reset(z_nm, f_d0)
        self._f_d_hold = f_d0
        self.profile.reset(z_nm)
        if self._r_nm is None:
            self._r_nm = z_nm
        f0 = p0 * self._n_per_bar
        self.split.reset(f0)
        self._tau_prev = f0
        self.kf.reset(p0)
        self.pneu_sent = PneumaticModel(self.cfg.pneumatic, self._ts, p0)
        self.pneu_ideal = PneumaticModel(self.cfg.pneumatic, self._ts, p0)
        # Delay 1: during [0, 1) the plant applies the runner's hold command
        # (frame pressure, no current), not anything computed here.
        p_hold = frame.p_sensor_bar if math.isfinite(frame.p_sensor_bar) else p0
        self._q_p_bar = self._q_u_bar = p_hold
        self._q_i_ma = 0.0
        self._q_f_n = self._f_cmd_n
        self._started = True

    def tick(self, frame: SensorFrame) -> ActuatorCommand:
        """One sample of Fig. 4.1: measurement in, pressure (bar) and current (mA) out."""
        z = frame.x_ifm_nm
        if frame.ifm_fault or not math.isfinite(z):
            # Counts lost: the interferometer is no longer a valid position; the 1 um encoder
            # keeps the loop stable (at um precision) until a re-reference.
            self._ifm_fault = True
            z = frame.x_enc_um * 1e3
        if not self._started:
            self._start(frame, z)
        self._tick = frame.tick
        ekf = self.ekf
        ekf.correct(z)                                           # (4.16)-(4.18)
        contact = ekf.x0 < self._oring_nm
        if frame.coil_fault and not self._coil_fault:
            self._coil_fault = True
            self._hold_x_nm = ekf.x0
        if contact:
            # Resting on the O-ring: its reaction force is not a disturbance of the free mover,
            # and learning it would leave F_d_hat wrong by that force at lift-off (a kick).
            # Hold the estimate at its value from before the contact (0 from rest).
            ekf.x2 = self._f_d_hold
            ekf.x3 = 0.0
            # Nor does the EKF model (2.28) know the O-ring: predicting the weight against a
            # pressure still too low to lift, it drove the speed estimate to -11 mm/s at rest.
            # Resting on the O-ring the mover cannot move down; it may rise (relaxation by
            # 36 um, lift-off), so only the negative part is removed.
            if ekf.x1 < 0.0:
                ekf.x1 = 0.0
        else:
            self._f_d_hold = ekf.x2
            if self._contact_prev and self._mode == "position":
                # Just lifted off: from now on F_d_hat carries the model error that the
                # position error carried while the estimate was held. Re-anchor the profile at
                # the estimate (keeping its speed) so that the two do not add up to a kick.
                self.profile.shift(ekf.x0 - self.profile.output)
                self.pi.reset()
                self.lqr.reset()
        self._contact_prev = contact
        x_hat, v_hat, f_d = ekf.x0, ekf.x1, ekf.x2
        x_mm = x_hat * 1e-6
        r = self._r_nm
        freeze = contact or self._saturated
        if self._mode == "position":
            r0 = self.profile.step(r, self._ts)                  # (4.1)-(4.4)
            if self._feedforward:
                sp = self.profile.speed
                # r0'' of (4.4) jumps by w_c r_dot at every corner of the rate-limited ramp: a
                # 100 nm step is a one-tick 0.18 m/s^2 pulse (80 mA of coil). Feed forward the
                # acceleration passed once more through the profile filter (4.4) instead: the
                # same velocity change, spread over 1/w_c, no pulse (docs/validation.md).
                self._ff_acc = self._ff_pole * self._ff_acc + self._ff_gain * \
                    self.profile.accel
                ff = (self._ff_acc + self._c_over_m * sp) * 1e-9
            else:
                sp = 0.0
                ff = 0.0
            if self._use_lqr:
                v = self.lqr.step(x_hat - r0, v_hat - sp, freeze)   # (4.75)
            else:
                v = self.pi.step((r0 - x_hat) * 1e-9, freeze)       # (4.78)
            v += ff
            f_lin = self._mass * v
        else:
            r0 = x_hat
            v = self._f_cmd_n / self._mass
            f_lin = self._f_cmd_n
        platform = self._mode == "platform"
        f_mag = lau_model.guarded_f_mag_avg(x_mm)                # (2.7) at x_hat
        if platform:
            # Own nonlinearity only (4.68 without F_d): F_d_hat goes to the coordinator.
            tau = self._weight + f_mag + f_lin
            if self._coil_fault and self._hold_x_nm is not None:
                # Coil gone: the coordinator froze this unit's force; hold the unit's own
                # height with the pneumatic path (PI), so the DoF it alone drove does not
                # drift onto a stop.
                e_m = (self._hold_x_nm - x_hat) * 1e-9
                if not freeze:
                    self._hold_int += e_m * self._ts
                tau += self._hold_kp * e_m + self._hold_ki * self._hold_int
        else:
            tau = (self._weight + f_mag - f_d) + f_lin           # (4.68)
        if contact and ((self._mode == "position" and r > self._oring_nm) or platform):
            # Lift-off from the O-ring. Resting, the mover needs no fast force: while tau_c is
            # above what has been applied so far, it rises at most at liftoff_force_rate_n_s,
            # all of it pneumatic (the split is kept settled at tau_c: the coil gets nothing),
            # and the profile waits at the estimate so that r0 does not run away from a mover
            # that cannot follow yet (no catch-up sprint after lift-off). Once the ramp has
            # caught up, the normal split (coil included) and profile take over.
            cap = self._tau_prev + self._liftoff_step_n
            if tau > cap:
                tau = cap
                if not platform:
                    self.profile.reset(x_hat)
                    r0 = x_hat
                self.split.reset(tau)
        self._tau_prev = tau
        if self._coil_fault:
            self.split.reset(tau)                                # all of it pneumatic
            f_low, f_high = tau, 0.0
        else:
            f_low, f_high = self.split.step(tau)                 # (3.37)-(3.38)
        u_c_p = f_low / self._n_per_bar                          # (3.40)
        k_m = lau_model.guarded_k_motor(x_mm)
        u_c_i = 1e3 * f_high / k_m                               # (3.41)
        u_p = self.kf.step(u_c_p)                                # (3.58)
        u_i = u_c_i * self._inv_k_current                        # (3.59)
        # Output stage.
        sat = False
        p_model = self.pneu_sent.s1                              # pressure at k, (4.23)
        if self._delayed:
            # The models advance now with the command applied during [k, k+1) (sent at k-1);
            # the coil command of this tick acts during [k+1, k+2), so it compensates the
            # rounding as the models have it at k+1.
            i_applied, f_load = self._q_i_ma, self._q_f_n
            p_model_c = self.pneu_sent.step(self._q_p_bar)
            p_ideal = self.pneu_ideal.step(self._q_u_bar)
        else:
            p_model_c = p_model
            p_ideal = self.pneu_ideal.s1
        if platform and not contact and math.isfinite(frame.p_sensor_bar):
            self._p_dist_n = (frame.p_sensor_bar - p_model) * self._n_per_bar
        if self._shaping:
            want = u_p + self._e_p
            p_cmd = _grid_round(want, self._p_lo, self._p_lsb)
            if p_cmd < self._p_lo or p_cmd > self._p_hi:
                p_cmd = self._p_lo if p_cmd < self._p_lo else self._p_hi
                sat = True
                self._e_p = 0.0
            else:
                self._e_p = want - p_cmd
        else:
            p_cmd = u_p
            if p_cmd < self._p_lo or p_cmd > self._p_hi:
                p_cmd = self._p_lo if p_cmd < self._p_lo else self._p_hi
                sat = True
        i_cmd = u_i
        if self._coil_comp:
            # Cancel with the coil the force the pneumatic model says the rounding/clipping
            # of the pressure command causes now: A (p_sent_model - p_ideal_model).
            i_cmd -= 1e3 * self._n_per_bar * (p_model_c - p_ideal) / k_m * self._inv_k_current
        if self._shaping:
            want = i_cmd + self._e_i
            i_q = _grid_round(want, self._i_lo, self._i_lsb)
            if i_q < self._i_lo or i_q > self._i_hi:
                i_q = self._i_lo if i_q < self._i_lo else self._i_hi
                sat = True
                self._e_i = 0.0
            else:
                self._e_i = want - i_q
            i_cmd = i_q
        elif i_cmd < self._i_lo or i_cmd > self._i_hi:
            i_cmd = self._i_lo if i_cmd < self._i_lo else self._i_hi
            sat = True
        self._saturated = sat
        # EKF prediction with the actuator models (4.22)-(4.24) of what the plant applies
        # during [k, k+1).
        if self._delayed:
            self._q_p_bar, self._q_i_ma, self._q_u_bar = p_cmd, i_cmd, u_p
            self._q_f_n = self._f_cmd_n
        else:
            self.pneu_sent.step(p_cmd)
            self.pneu_ideal.step(u_p)
            i_applied, f_load = i_cmd, self._f_cmd_n
        # (x_hat is still the EKF's position: K_motor and F_mag,avg are reused)
        if platform:
            # The coordinator's force goes into the platform: a known load on the mover.
            ekf.predict(p_model - f_load / self._n_per_bar,
                        0.0 if self._coil_fault else self._k_current * i_applied, k_m, f_mag)
        else:
            ekf.predict(p_model, self._k_current * i_applied, k_m, f_mag)  # (4.14)-(4.15), (4.33)
        self._last = (z, r, r0, x_hat, v_hat, f_d, ekf.x3, ekf.innovation, v, tau, f_low,
                      f_high, u_c_p, u_c_i, u_p, u_i, p_cmd, i_cmd, p_model, freeze, sat)
        return ActuatorCommand(frame.tick, p_cmd, i_cmd)

    # --------------------------------------------------------------------------- read-outs
    def signal_values(self) -> tuple[float, ...]:
        """Values of :data:`SIGNALS` of the last tick, in that order (cheap, for recording)."""
        return self._last

    def signals(self) -> dict[str, float]:
        """Every internal signal of the last tick by name (units in :data:`SIGNALS`)."""
        return {name: val for (name, _), val in zip(SIGNALS, self._last, strict=True)}

    def telemetry(self) -> dict[str, Any]:
        """JSON-able status summary of the last tick."""
        s = self.signals()
        return {
            "unit": self.unit, "tuning": self.tuning, "mode": self._mode, "tick": self._tick,
            "controller": self.design.tuning.controller,
            "setpoint_mm": None if self._r_nm is None else self._r_nm * 1e-6,
            "r0_mm": s["r0_nm"] * 1e-6, "x_hat_mm": s["x_hat_nm"] * 1e-6,
            "v_hat_mm_s": s["v_hat_nm_s"] * 1e-6, "f_d_hat_n": s["f_d_hat_n"],
            "tau_c_n": s["tau_c_n"], "pressure_bar": s["cmd_pressure_bar"],
            "current_ma": s["cmd_current_ma"], "force_command_n": self._f_cmd_n,
            "saturated": bool(s["saturated"]), "integrator_frozen": bool(s["freeze"]),
            "ifm_fault": self._ifm_fault, "coil_fault": self._coil_fault,
        }
