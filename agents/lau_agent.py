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

Every value of a tick is set by name, where it is computed, in slots named after
:data:`lau_platform.signals.AGENT_SIGNALS`, and read out in that schema's order.

The agent only sees :class:`SensorFrame` and returns :class:`ActuatorCommand`: it does not know
whether a simulator, a Zenoh link or hardware is on the other side. Design (gains, filters) is
derived from the config at construction (:mod:`lau_platform.design`).
"""

from __future__ import annotations

import math
from math import isfinite
from typing import TYPE_CHECKING, Any

from lau_platform.actuation import DelayLine, hold_command
from lau_platform.design import ControlDesign, derive_design
from lau_platform.disturbance_observer import DisturbanceObserver, OringContact, PneumaticModel
from lau_platform.errors import UsageError
from lau_platform.feedback_linearisation import tau_c_n
from lau_platform.frequency_split import FrequencySplit
from lau_platform.kf_compensation import KfCompensation
from lau_platform.lau_model import guarded_f_mag_avg, guarded_k_motor
from lau_platform.outer_loop import OuterLoop, PlatformLoop, PositionLoop
from lau_platform.output_stage import OutputStage
from lau_platform.params import BAR_TO_PA, BenchConfig
from lau_platform.signals import AGENT_SIGNALS, ActuatorCommand, SensorFrame
from lau_platform.transformation import current_ma, pressure_bar

TUNINGS = ("thesis", "improved")

#: Largest platform force command accepted, N (a unit carries a few N; beyond is a fault).
MAX_PLATFORM_FORCE_N = 100.0
#: Rate of the lift-off excess (LauAgent._liftoff_limit) relative to the lift-off ramp:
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

_signal_values = AGENT_SIGNALS.getter()


class _TickSignals:
    """One tick's values of :data:`AGENT_SIGNALS`, one slot per signal, 0 before the first."""

    __slots__ = AGENT_SIGNALS.names

    if TYPE_CHECKING:
        def __getattr__(self, name: str) -> float: ...

        def __setattr__(self, name: str, value: float) -> None: ...

    def __init__(self) -> None:
        for name in AGENT_SIGNALS.names:
            setattr(self, name, 0.0)


def interferometer_lost(frame: SensorFrame) -> bool:
    """The interferometer lost counts (or sent no number): its reading is no position."""
    return frame.ifm_fault or not isfinite(frame.x_ifm_nm)


class _ActuatorModels:
    """The actuator models (4.22)-(4.24) as the plant drives them: with what acts in [k, k+1).

    ``sent`` is the ZOH model (4.23) of the applied pressures, the EKF's pressure input (4.22).
    What acts comes out of a :class:`DelayLine` as ``(pressure bar, current mA, unrounded
    pressure bar, load N)``.
    """

    __slots__ = ("_cfg", "_line", "sent")

    def __init__(self, cfg: BenchConfig) -> None:
        self._cfg = cfg
        self._line = DelayLine(cfg.simulation.actuation_delay_ticks, (0.0, 0.0, 0.0, 0.0))
        self.sent = PneumaticModel(cfg.pneumatic, cfg.simulation.ts_s)

    def start(self, p0_bar: float, hold: ActuatorCommand, load_n: float) -> None:
        """Models settled at ``p0_bar``; ``hold`` acts until the first command does."""
        self.sent = PneumaticModel(self._cfg.pneumatic, self._cfg.simulation.ts_s, p0_bar)
        # a pressure that is no number cannot drive a model: the model's own start instead
        p_hold = hold.pressure_bar if isfinite(hold.pressure_bar) else p0_bar
        self._line.reset((p_hold, hold.current_ma, p_hold, load_n))

    def rounding_error_bar(self) -> float:
        """``p_sent - p_ideal`` when this tick's coil command acts: not modelled here, 0."""
        return 0.0

    def send(self, p_bar: float, i_ma: float, u_bar: float,
             load_n: float) -> tuple[float, float, float, float]:
        """This tick's command in, what acts during [k, k+1) out; the models advance with it."""
        acting = self._line.push((p_bar, i_ma, u_bar, load_n))
        self.sent.step(acting[0])
        return acting


class _RoundingModels(_ActuatorModels):
    """The actuator models plus ``ideal``, the same model (4.23) of the unrounded commands
    behind the applied ones: their difference is the force of the pressure rounding that the
    output stage's coil compensation cancels."""

    __slots__ = ("_early", "ideal")

    def __init__(self, cfg: BenchConfig) -> None:
        super().__init__(cfg)
        # The coil command of tick k acts from k + delay on, so the compensation needs the
        # models at k + 1 with a delay: they advance before the output stage, with what acts
        # during [k, k+1) (sent at k-1, known already).
        self._early = self._line.ticks > 0
        self.ideal = PneumaticModel(cfg.pneumatic, cfg.simulation.ts_s)

    def start(self, p0_bar: float, hold: ActuatorCommand, load_n: float) -> None:
        super().start(p0_bar, hold, load_n)
        self.ideal = PneumaticModel(self._cfg.pneumatic, self._cfg.simulation.ts_s, p0_bar)

    def rounding_error_bar(self) -> float:
        """``p_sent - p_ideal`` of the models when this tick's coil command acts: now (no
        delay), or at k+1 (delay 1: the models advance now with the command sent at k-1)."""
        if self._early:
            p, _, u, _ = self._line.acting
            return self.sent.step(p) - self.ideal.step(u)
        return self.sent.s1 - self.ideal.s1

    def send(self, p_bar: float, i_ma: float, u_bar: float,
             load_n: float) -> tuple[float, float, float, float]:
        """This tick's command in, what acts during [k, k+1) out; the models advance with it
        now unless they did before the output stage."""
        acting = self._line.push((p_bar, i_ma, u_bar, load_n))
        if not self._early:
            self.sent.step(acting[0])
            self.ideal.step(acting[2])
        return acting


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
        self._weight = cfg.plant.weight_n
        self._area = cfg.plant.area_m2
        self._n_per_bar = cfg.plant.area_m2 * BAR_TO_PA
        self._k_current = cfg.current.k_current
        self._inv_k_current = d.inv_k_current
        self._travel_mm = (0.0, cfg.contact.limiter_mm)
        self._liftoff_step_n = cfg.control.liftoff_force_rate_n_s * cfg.simulation.ts_s
        self._lift_excess_step_n = self._liftoff_step_n * LIFTOFF_EXCESS_RATE_RATIO
        self._report_pressure = cfg.control.platform_disturbance == "pressure"
        self._sig = _TickSignals()
        # Blocks (state is (re)initialised on the first frame).
        self.ekf = DisturbanceObserver(d.ekf, 0.0)
        relax_mm_s = cfg.control.liftoff_force_rate_n_s / cfg.contact.oring_stiffness_n_m * 1e3
        self.contact = OringContact(cfg.control.oring_contact_mm,
                                    LIFTOFF_SPEED_RATIO * relax_mm_s, cfg.simulation.ts_s)
        self._position = PositionLoop(cfg, d, self._sig)
        self._platform = PlatformLoop(cfg, self._sig)
        self._loop: OuterLoop = self._position
        self.split = FrequencySplit(d.split, 0.0)
        self._split_step = self.split.step
        self.kf = KfCompensation(d.kf, 0.0)
        self.output = OutputStage(cfg.dac, d.tuning.output, self._n_per_bar, d.inv_k_current)
        self.actuators = (_RoundingModels(cfg) if d.tuning.output.coil_quantisation_compensation
                          else _ActuatorModels(cfg))
        self._started = False
        self._saturated = False
        self._tau_prev = 0.0   # tau_c of the previous tick, N
        self._lift_excess_n = 0.0   # lift-off excess over the model's tau_c (_liftoff_limit), N
        self._ramp_short_n = 0.0    # the model's tau_c above the lift-off ramp's last tick, N
        self._tick = -1
        self._ifm_fault = False
        self._coil_fault = False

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
        if self._loop is not self._position:
            self._position.enter(self.ekf.x0)
            self._loop = self._position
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
        if not isfinite(f) or abs(f) > MAX_PLATFORM_FORCE_N:
            raise UsageError(f"platform force command: expected a finite force within "
                             f"+-{MAX_PLATFORM_FORCE_N:g} N, got {f_n!r}")
        self._platform.f_cmd_n = f
        self._loop = self._platform
        self._lift_excess_n = 0.0      # a position-mode lift-off excess ends with the mode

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
        e = self.ekf
        f_d = self._platform.p_dist_n if self._report_pressure else e.x2
        return e.x0 * 1e-6, e.x1 * 1e-6, f_d, self._coil_fault

    @property
    def mode(self) -> str:
        """``position`` or ``platform``: the strategy of the outer loop."""
        return self._loop.mode

    # ---------------------------------------------------------------------------- the tick
    def tick(self, frame: SensorFrame) -> ActuatorCommand:
        """One sample of Fig. 4.1, the blocks in the order of the module doc."""
        sig = self._sig
        z = sig.z_nm = (self._count_loss(frame) if interferometer_lost(frame)   # 1. measurement
                        else frame.x_ifm_nm)
        if not self._started:
            self._start(frame, z)
        self._tick = frame.tick
        ekf = self.ekf                                                # 2. observer correction
        ekf.correct(z)                                                # (4.16)-(4.18)
        oring = self.contact
        contact = oring.apply(ekf, math.nan if self._ifm_fault else z, self._ramp_short_n > 0.0)
        if oring.lifted_off:
            self._hand_over_lift(ekf, oring)
        if frame.coil_fault and not self._coil_fault:
            self._on_coil_fault(ekf.x0)
        x_hat = sig.x_hat_nm = ekf.x0
        sig.v_hat_nm_s = ekf.x1
        sig.f_d_hat_n = ekf.x2
        sig.df_d_hat_n_s = ekf.x3
        sig.innovation_nm = ekf.innovation
        freeze = sig.freeze = contact or self._saturated             # anti-windup
        act = self.actuators
        p_model = sig.p_model_bar = act.sent.s1                       # (4.23) at k
        loop = self._loop                                             # 3. outer loop
        m_v, f_d, f_add = loop.step(ekf, oring, freeze, frame, p_model)
        x_mm = x_hat * 1e-6
        f_mag = guarded_f_mag_avg(x_mm)                               # (2.7) at x_hat
        tau = tau_c_n(self._weight, f_mag, f_d, m_v) + f_add          # 4. (4.68)
        if contact:
            tau = self._liftoff_limit(tau, x_hat, loop.lifting)       # 5. lift-off limit
        sig.tau_c_n = self._tau_prev = tau
        f_low, f_high = self._split_step(tau)                         # 6. (3.37)-(3.38)
        sig.f_low_n = f_low
        sig.f_high_n = f_high
        k_m = guarded_k_motor(x_mm)                                   # (2.15) at x_hat
        u_c_p = sig.u_c_pressure_bar = pressure_bar(f_low, self._area)    # 7. (3.40)
        u_c_i = sig.u_c_current_ma = current_ma(f_high, k_m)              # (3.41)
        u_p = sig.u_pressure_bar = self.kf.step(u_c_p)                    # 8. (3.58)
        u_i = sig.u_current_ma = u_c_i * self._inv_k_current              # (3.59)
        out = self.output                                             # 9. output stage
        p_cmd, i_cmd = out.command(u_p, u_i, k_m, act)
        sig.cmd_pressure_bar = p_cmd
        sig.cmd_current_ma = i_cmd
        sig.saturated = self._saturated = out.saturated
        _, i_act, _, load = act.send(p_cmd, i_cmd, u_p, loop.load_n)  # 10. observer prediction
        # (4.22)-(4.24): a known load enters as the pressure that would carry it; a failed
        # coil carries no current whatever was sent.
        ekf.predict(p_model - load / self._n_per_bar,
                    0.0 if self._coil_fault else self._k_current * i_act, k_m, f_mag)
        return ActuatorCommand(frame.tick, p_cmd, i_cmd)

    def _start(self, frame: SensorFrame, z_nm: float) -> None:
        """Initial state from the first frame: the mover is taken to be at rest at ``z_nm``,
        held by the measured pressure with no coil current.

        Resting on the O-ring, F_d_hat starts at 0 (the contact force is not a disturbance).
        Held in the air, F_d_hat starts at the force balance of (2.28) at rest,
        ``F_d = F_weight + F_mag,avg(x) - A p0`` (plus a known load): the model error (mostly
        the hysteresis offset from the average polynomial (2.7)) the EKF would otherwise have
        to learn in a start-up transient. With it, (4.68) returns ``tau_c = A p0`` on the first
        tick and the split, KF compensation and actuator models start settled at p0: a
        bumpless start at an operating point (``LauPlant(x0_mm=...)`` or a unit handed over in
        flight). Until the first command acts, the plant applies :func:`hold_command`.
        """
        p0 = frame.p_sensor_bar if isfinite(frame.p_sensor_bar) else 0.0
        p0 = self.output.clip_pressure(p0)
        load = self._loop.load_n
        f_d0 = 0.0
        if z_nm >= self.contact.oring_nm and p0 > 0.0:
            f_d0 = (self._weight + guarded_f_mag_avg(z_nm * 1e-6) - p0 * self._n_per_bar)
            f_d0 += load
        self.ekf.reset(z_nm, f_d0)
        self.contact.reset(f_d0)
        self._position.start(z_nm)
        f0 = p0 * self._n_per_bar
        self.split.reset(f0)
        self._tau_prev = f0
        self.kf.reset(p0)
        self._lift_excess_n = 0.0
        self._ramp_short_n = 0.0
        self.actuators.start(p0, hold_command(frame), load)
        self._started = True

    def _count_loss(self, frame: SensorFrame) -> float:
        """Counts lost: the interferometer is no longer a valid position; the 1 um encoder
        keeps the loop stable (at um precision) until a re-reference."""
        self._ifm_fault = True
        return frame.x_enc_um * 1e3

    def _on_coil_fault(self, x_hat_nm: float) -> None:
        """The current controller reports the coil gone: the split sends everything to the
        pneumatic path from now on, and the platform loop holds the present height."""
        self._coil_fault = True
        self._platform.on_coil_fault(x_hat_nm)
        self._split_step = self._pneumatic_only

    def _pneumatic_only(self, tau_n: float) -> tuple[float, float]:
        """The split after a coil fault: kept settled at tau_c, nothing for the coil."""
        self.split.reset(tau_n)
        return tau_n, 0.0

    def _hand_over_lift(self, ekf: DisturbanceObserver, oring: OringContact) -> None:
        """The mover just lifted off: the force that lifted it is what (4.68) continues from.

        Its difference from the model's tau_c is a model error, which F_d_hat takes over: the
        lift-off excess of a plant weaker than its model, or the part of the model's force
        the lift-off ramp had not reached yet when a stronger plant lifted early. Without it,
        tau_c would drop (weaker) or jump (stronger) at lift-off.
        """
        error = self._ramp_short_n - self._lift_excess_n
        if error:
            ekf.x2 += error
            oring.f_d_hold_n = ekf.x2
        self._lift_excess_n = 0.0
        self._ramp_short_n = 0.0

    def _liftoff_limit(self, tau_n: float, x_hat_nm: float, lifting: bool) -> float:
        """Resting on the O-ring, the mover needs no fast force, and no more force at all
        unless it must lift off: the base carries it.

        Lifting off, while tau_c is above what has been applied so far it rises at most at
        ``liftoff_force_rate_n_s``, all of it pneumatic (the split is kept settled at tau_c:
        the coil gets nothing), and the outer loop waits at the estimate; once the ramp has
        caught up, the normal split (coil included) and outer loop take over. Not lifting off
        (a setpoint on the O-ring, or none yet: the unit holds where it is), tau_c stays at
        what is applied or falls: an idle start on the O-ring (chamber at p0, no coil current)
        commands p0 and no current, not the weight the base already carries.

        Lifting off in position mode, a *lift-off excess* is added from then on, rising at
        :data:`LIFTOFF_EXCESS_RATE_RATIO` of the ramp rate until the mover lifts off: tau_c of
        (4.68) is the model's force that holds the mover, and a plant weaker than its model
        needs more to leave the O-ring, which neither the integrators (frozen) nor F_d_hat
        (held) can supply; the proportional path alone gave the thesis tuning 0.33 N of the
        1.2 N a pneumatic gain 10 % low takes, and the mover never lifted. At lift-off the
        excess is handed to F_d_hat (:meth:`_hand_over_lift`): it is a model error, and (4.68)
        continues from the force that lifted the mover. While the ramp holds tau_c back in
        position mode, its shortfall is kept likewise: a plant stronger than its model lifts
        off under the ramp (detected by its measured rise, :class:`OringContact`), and F_d_hat
        takes the shortfall. Under the coordinator, whose command has no F_d_hat to take it,
        neither applies: the platform's lift is the coordinator's.
        """
        position_lift = lifting and self._loop is self._position
        if position_lift:
            tau_n += self._lift_excess_n
        cap = self._tau_prev + (self._liftoff_step_n if lifting else 0.0)
        if tau_n > cap:
            self._ramp_short_n = tau_n - cap if position_lift else 0.0
            tau_n = cap
            self._loop.wait_at(x_hat_nm)
            self.split.reset(tau_n)
        else:
            self._ramp_short_n = 0.0
            if position_lift:
                self._lift_excess_n += self._lift_excess_step_n
        return tau_n

    # --------------------------------------------------------------------------- read-outs
    def signal_values(self) -> tuple[float, ...]:
        """Values of :data:`AGENT_SIGNALS` of the last tick, in that order (cheap, for
        recording)."""
        return _signal_values(self._sig)

    def signals(self) -> dict[str, float]:
        """Every internal signal of the last tick by name (units in :data:`AGENT_SIGNALS`)."""
        return dict(zip(AGENT_SIGNALS.names, _signal_values(self._sig), strict=True))

    def telemetry(self) -> dict[str, Any]:
        """JSON-able status summary of the last tick."""
        s = self.signals()
        r = self._position.setpoint_nm
        return {
            "unit": self.unit, "tuning": self.tuning, "mode": self.mode, "tick": self._tick,
            "controller": self.design.tuning.controller,
            "setpoint_mm": None if r is None else r * 1e-6,
            "r0_mm": s["r0_nm"] * 1e-6, "x_hat_mm": s["x_hat_nm"] * 1e-6,
            "v_hat_mm_s": s["v_hat_nm_s"] * 1e-6, "f_d_hat_n": s["f_d_hat_n"],
            "tau_c_n": s["tau_c_n"], "pressure_bar": s["cmd_pressure_bar"],
            "current_ma": s["cmd_current_ma"], "force_command_n": self._platform.f_cmd_n,
            "saturated": bool(s["saturated"]), "integrator_frozen": bool(s["freeze"]),
            "ifm_fault": self._ifm_fault, "coil_fault": self._coil_fault,
        }
