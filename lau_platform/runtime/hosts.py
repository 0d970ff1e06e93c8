"""The agent and the coordinator as the runtime drives them, in one process or behind Zenoh.

:class:`AgentHost` wraps one unit's agent with what the runtime adds around its ``tick``: which
coordinator force command is in force at tick k, the floating start, the unit's report to the
coordinator, the local hold when the coordinator is lost and the signal log.
:class:`CoordinatorHost` wraps the coordinator with the floating start, units lost and back,
and its row log. The in-process link (:mod:`lau_platform.runtime.lockstep`) and the Zenoh
processes (:mod:`lau_platform.transport.agent_node`, ``coordinator_node``) both run these
objects, so the order of operations, and with it the record, is the same bit for bit.

Timing on a platform (``ratio`` agent ticks per coordinator tick): the coordinator's tick c
(c a multiple of ``ratio``) uses the pose at c and every unit's report after its agent tick c;
its force commands act from agent tick c + 1 on (:func:`force_tick_for`).

Every frame is untrusted input (docs/protocol.md, untrusted frames), so the rules for what a
receiver accepts live here, once, for both links:

* :class:`TickWindow`: only ticks a little ahead of the last accepted one; a far-future or
  far-past tick is rejected, never adopted;
* :class:`SensorLimits`: what a unit's sensors can physically read. An implausible sensor frame
  never reaches the estimator: the agent ticks on its own prediction instead (the position
  the EKF predicted for this tick, the last plausible pressure): one tick of prediction without
  correction, and the command goes out as on any tick, so the loop does not stall; the
  disturbance it reports stays at its last value from a plausible frame (without a pressure
  reading it is not measured);
* the floating start is decided from what the units measure on their first frame (the same
  rule in one process and distributed, for a fresh or a restarted process).
"""

from __future__ import annotations

import math
import operator
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import numba
import numpy as np

from agents.coordinator import Coordinator, UnitReport
from lau_platform.errors import FrameError, UsageError
from lau_platform.params import BenchConfig
from lau_platform.signals import ActuatorCommand, Schema, SensorFrame, coordinator_signals

#: Force commands an agent keeps for coordinator ticks it has not reached yet: the next one
#: and one spare (a fast coordinator may be one tick ahead); further ones are dropped, the
#: farthest first, so a flood of future ticks cannot push out the one needed next.
MAX_PENDING_FORCES = 2
#: Steps (agent ticks for SENSOR frames, coordinator ticks for POSE / REPORT / FORCE) a tick
#: may lie ahead of the last accepted one: frames lost in a row leave a gap, a tick further
#: ahead is not one the sender can have reached.
TICK_WINDOW = 16
#: Out-of-window ticks, one step apart, after which a receiver whose stream has stalled
#: re-syncs to them (a restarted simulator, or a spoofed first tick); a lone far tick, or a
#: flood of unrelated ones, is never adopted.
RESYNC_RUN = 3
#: Coordinator ticks after its (re)start during which it keeps taking over from the units' own
#: forces while some unit in service does not apply its commands yet (100 ms at 1 kHz; a unit
#: that lags longer holds on its own under a coordinator in control).
TAKEOVER_MAX_TICKS = 100
#: Speed (mm/s) of the fastest unit below which a platform taken over counts as still: above
#: it the coordinator stops the motion along its profile (0.5 mm/s landing; the triple-beam
#: pose speed is ~0.5 um/s noisy at 1 kHz).
TAKEOVER_STILL_MM_S = 0.005
#: Margin beyond the travel [0, limiter] inside which a position reading is plausible (mm):
#: the O-ring compresses below 0, the limiter cushion above its surface, by far less.
PLAUSIBLE_MARGIN_MM = 1.0
#: An interferometer reading that moved faster than this many times its count-loss speed
#: since the last plausible one, without the count-loss flag, cannot be a real reading.
IFM_SPEED_FACTOR = 2.0
#: Jitter allowed on top of the interferometer's speed bound (nm): read noise and counts.
IFM_JITTER_NM = 50.0
#: The encoder has no speed limit of its own; a mover faster than this (mm/s) is not physical
#: (free fall over the whole 10.5 mm travel reaches 0.45 m/s).
ENCODER_MAX_SPEED_MM_S = 1000.0
#: Encoder counts of jitter allowed on top of its speed bound.
ENCODER_JITTER_COUNTS = 2.0
#: Margin around the pressure sensor range [DAC minimum, max(DAC maximum, supply)] (bar).
PRESSURE_MARGIN_BAR = 0.5
#: Largest force a unit can report (N): disturbance estimate or delivered force, as the
#: agent's own bound on a force command (the local hold stays within it too).
MAX_REPORT_FORCE_N = 100.0
#: Local hold: the damping it adds, as a multiple of the unit's own C: the loop stays damping-
#: dominated (C_tot > m w for the unit's share of the platform, about 1.2 kg) at a crossover
#: w of tens of rad/s, where a PI on the bare C would need w < C / m = 22 rad/s.
HOLD_DAMPING_RATIO = 10.0
#: Local hold: integral gain K_i = K_p w / HOLD_KI_RATIO (the PI's zero at a quarter of the
#: crossover, as the pneumatic hold after a coil fault in the platform loop).
HOLD_KI_RATIO = 4.0


class UnitAgent(Protocol):
    """What the runtime needs from a unit's controller (``agents.lau_agent.LauAgent``)."""

    unit: str

    def tick(self, frame: SensorFrame) -> ActuatorCommand: ...
    def signal_values(self) -> tuple[float, ...]: ...
    def report(self) -> tuple[float, float, float, bool]: ...
    def set_setpoint_mm(self, r_mm: float) -> None: ...
    def set_platform_command_n(self, f_n: float) -> None: ...
    def platform_force_from_frame_n(self, frame: SensorFrame) -> float: ...
    def telemetry(self) -> dict[str, Any]: ...


class Report(NamedTuple):      # a named tuple, fast to build per tick (see SensorFrame)
    """A unit's report of coordinator tick ``tick``: the estimates the coordinator uses, and the
    force the unit delivers (its force command in force, the local hold included; at its first
    tick the force it delivered when it started), for a bumpless take-over by a coordinator
    that (re)starts."""

    tick: int
    unit: UnitReport
    f_unit_n: float = 0.0


def force_tick_for(k: int, ratio: int) -> int:
    """Coordinator tick whose force command acts at agent tick ``k`` (-1: the initial one)."""
    return -1 if k == 0 else ((k - 1) // ratio) * ratio


def position_nm(frame: SensorFrame) -> float:
    """The position a frame gives: the interferometer, or the encoder once counts are lost."""
    if frame.ifm_fault or not math.isfinite(frame.x_ifm_nm):
        return frame.x_enc_um * 1e3
    return frame.x_ifm_nm


class TickWindow:
    """Which ticks of a stream a receiver accepts (module doc): new ones on the stream's grid
    (multiples of ``step``), at most :data:`TICK_WINDOW` steps after the last accepted one. The
    first tick syncs the window; a receiver whose stream has stalled (its owner says so)
    re-syncs to :data:`RESYNC_RUN` consecutive out-of-window ticks."""

    __slots__ = ("_run", "_run_last", "last", "span", "step")

    def __init__(self, step: int = 1, ahead: int = TICK_WINDOW) -> None:
        self.step = step
        self.span = ahead * step
        self.last = -1                      # last accepted tick; -1: not synced yet
        self._run_last = -1
        self._run = 0

    def admit(self, tick: int, stalled: bool = False) -> str:
        """Accept ``tick`` (returns ``""``) or say why not (it is then not adopted)."""
        if tick % self.step:
            return f"expected a tick that is a multiple of {self.step}, got {tick}"
        last = self.last
        if last < 0 or last < tick <= last + self.span:
            self.last = tick
            self._run = 0
            return ""
        if stalled and self._completes_run(tick):
            self.last = tick
            return ""
        what = "stale or duplicate" if tick <= last else "too far ahead"
        return f"expected a tick in ({last}, {last + self.span}], got {tick} ({what})"

    def pass_over(self, tick: int) -> None:
        """A tick of the stream, newer than the last, that the receiver skips without using
        it: the window moves on past it."""
        if tick > self.last:
            self.last = tick

    def _completes_run(self, tick: int) -> bool:
        self._run = self._run + 1 if self._run and tick == self._run_last + self.step else 1
        self._run_last = tick
        if self._run < RESYNC_RUN:
            return False
        self._run = 0
        return True


#: Verdicts of :func:`sensor_verdict`: plausible, or which rule the frame breaks.
PLAUSIBLE, BAD_PRESSURE, BAD_POSITION, BAD_ENCODER_STEP, BAD_IFM_STEP = range(5)
#: Slots of :attr:`SensorLimits.hot`, the array the compiled verdict reads.
LIM_X_LO, LIM_X_HI, LIM_IFM_STEP, LIM_ENC_STEP, LIM_ENC_JITTER, LIM_P_LO, LIM_P_HI = range(7)


@numba.njit(cache=True)
def sensor_verdict(lim: np.ndarray, last_tick: float, last_x_ifm_nm: float,
                   last_ifm_fault: bool, last_x_enc_um: float, tick: float, x_ifm_nm: float,
                   ifm_fault: bool, x_enc_um: float, p_sensor_bar: float) -> int:
    """Whether a unit's frame is plausible after the last plausible one (``last_tick`` < 0:
    none yet), by the rules of :class:`SensorLimits` (compiled): :data:`PLAUSIBLE` or the
    rule it breaks. Ticks come as floats: a tick from the network may be any 64-bit count,
    and a compiled int64 argument would not take it."""
    enc = x_enc_um * 1e3
    if not lim[LIM_P_LO] <= p_sensor_bar <= lim[LIM_P_HI]:
        return BAD_PRESSURE
    lo, hi = lim[LIM_X_LO], lim[LIM_X_HI]
    ifm = not (ifm_fault or not math.isfinite(x_ifm_nm))
    if not lo <= enc <= hi or (ifm and not lo <= x_ifm_nm <= hi):
        return BAD_POSITION
    dk = tick - last_tick
    if last_tick < 0 or dk <= 0:      # nothing to compare with (first or re-synced frame)
        return PLAUSIBLE
    if abs(enc - last_x_enc_um * 1e3) > dk * lim[LIM_ENC_STEP] + lim[LIM_ENC_JITTER]:
        return BAD_ENCODER_STEP
    if (ifm and not last_ifm_fault
            and abs(x_ifm_nm - last_x_ifm_nm) > dk * lim[LIM_IFM_STEP] + IFM_JITTER_NM):
        return BAD_IFM_STEP
    return PLAUSIBLE


@dataclass(frozen=True, slots=True)
class SensorLimits:
    """What one unit's sensors can physically read (module doc): positions (nm) inside the
    travel plus :data:`PLAUSIBLE_MARGIN_MM`; per tick since the last plausible frame, an
    interferometer step below :data:`IFM_SPEED_FACTOR` times its count-loss speed (unless the
    frame flags the count loss) and an encoder step below :data:`ENCODER_MAX_SPEED_MM_S`;
    pressure inside the sensor range plus :data:`PRESSURE_MARGIN_BAR`. The verdict is
    :func:`sensor_verdict` over :attr:`hot`."""

    x_lo_nm: float
    x_hi_nm: float
    ifm_nm_per_tick: float
    enc_nm_per_tick: float
    enc_jitter_nm: float
    p_lo_bar: float
    p_hi_bar: float
    hot: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        hot = np.array([self.x_lo_nm, self.x_hi_nm, self.ifm_nm_per_tick, self.enc_nm_per_tick,
                        self.enc_jitter_nm, self.p_lo_bar, self.p_hi_bar], dtype=np.float64)
        hot.flags.writeable = False
        object.__setattr__(self, "hot", hot)

    @classmethod
    def of(cls, cfg: BenchConfig) -> SensorLimits:
        ts = cfg.simulation.ts_s
        p = cfg.dac.pressure_bar
        return cls(-PLAUSIBLE_MARGIN_MM * 1e6, (cfg.contact.limiter_mm + PLAUSIBLE_MARGIN_MM) * 1e6,
                   IFM_SPEED_FACTOR * cfg.interferometer.max_speed_mm_s * 1e6 * ts,
                   ENCODER_MAX_SPEED_MM_S * 1e6 * ts,
                   ENCODER_JITTER_COUNTS * cfg.encoder.resolution_um * 1e3,
                   p.min_value - PRESSURE_MARGIN_BAR,
                   max(p.max_value, cfg.pneumatic.supply_bar) + PRESSURE_MARGIN_BAR)

    def check(self, f: SensorFrame, last: SensorFrame | None) -> str:
        """``""`` if frame ``f`` is plausible after ``last`` (the last plausible frame, None at
        the first), else why not."""
        if last is None:
            verdict = sensor_verdict(self.hot, -1.0, 0.0, False, 0.0, float(f.tick),
                                     f.x_ifm_nm, f.ifm_fault, f.x_enc_um, f.p_sensor_bar)
        else:
            verdict = sensor_verdict(self.hot, float(last.tick), last.x_ifm_nm,
                                     last.ifm_fault, last.x_enc_um, float(f.tick), f.x_ifm_nm,
                                     f.ifm_fault, f.x_enc_um, f.p_sensor_bar)
        return "" if verdict == PLAUSIBLE else self.reason(verdict, f, last)

    def reason(self, verdict: int, f: SensorFrame, last: SensorFrame | None) -> str:
        """What the rule ``verdict`` of :func:`sensor_verdict` expected and what ``f`` had."""
        if verdict == BAD_PRESSURE:
            return (f"expected a pressure in [{self.p_lo_bar:g}, {self.p_hi_bar:g}] bar, got "
                    f"{f.p_sensor_bar!r}")
        if verdict == BAD_POSITION:
            return (f"expected positions in [{self.x_lo_nm * 1e-6:g}, {self.x_hi_nm * 1e-6:g}] "
                    f"mm, got interferometer {f.x_ifm_nm!r} nm, encoder {f.x_enc_um!r} um")
        lx_enc, lx_ifm, dk = ((last.x_enc_um, last.x_ifm_nm, f.tick - last.tick)
                              if last is not None else (math.nan, math.nan, 0))
        if verdict == BAD_ENCODER_STEP:
            return (f"expected an encoder step below {ENCODER_MAX_SPEED_MM_S:g} mm/s, got "
                    f"{lx_enc!r} -> {f.x_enc_um!r} um in {dk} ticks")
        return (f"expected an interferometer step below its count-loss speed, got "
                f"{lx_ifm!r} -> {f.x_ifm_nm!r} nm in {dk} ticks without a count loss")


@dataclass(frozen=True, slots=True)
class HoldDesign:
    """The unit's local hold when its coordinator is lost (docs/platform.md): a PID on its own
    height added to the last force command, ``f = f_last + K_p e + K_d (v_ref - v) + K_i
    int e`` with ``K_d = (HOLD_DAMPING_RATIO - 1) C``, ``K_p = HOLD_DAMPING_RATIO C w``,
    ``K_i = K_p w / 4`` (``control.local_hold_omega_rad_s``); after ``hold_ticks`` the held
    height descends at ``land_nm_per_tick`` (``v_ref``, fed forward) to 0, onto the O-ring.

    The height is the measured one (:func:`position_nm` of the last plausible frame) and
    ``v`` its backward difference, not the EKF's estimates: below the contact height (above
    the O-ring's surface) the agent takes the mover as resting and clips the EKF's downward
    speed, which would kick the hold and take its damping away just before the touch-down."""

    kp_n_per_nm: float
    kd_n_per_nm_tick: float
    ki_n_per_nm_tick: float
    hold_ticks: int
    land_nm_per_tick: float
    oring_nm: float

    @classmethod
    def of(cls, cfg: BenchConfig) -> HoldDesign:
        ts = cfg.simulation.ts_s
        c = cfg.control
        w = c.local_hold_omega_rad_s
        damp = cfg.plant.c_damp_n_s_m
        kp = HOLD_DAMPING_RATIO * damp * w * 1e-9
        return cls(kp, (HOLD_DAMPING_RATIO - 1.0) * damp * 1e-9 / ts,
                   kp * w / HOLD_KI_RATIO * ts, round(c.coordinator_lost_hold_s / ts),
                   c.landing_speed_mm_s * 1e6 * ts, c.oring_contact_mm * 1e6)


class LocalHold:
    """The hold of :class:`HoldDesign` in action: bumpless (it starts at zero error at the
    height the unit has, at rest), then landing."""

    __slots__ = ("_int", "_x_prev", "design", "f_base_n", "target_nm", "ticks")

    def __init__(self, design: HoldDesign, x_nm: float, f_base_n: float) -> None:
        self.design = design
        self.target_nm = x_nm
        self.f_base_n = f_base_n
        self._int = 0.0
        self._x_prev = x_nm
        self.ticks = 0

    @property
    def landing(self) -> bool:
        return self.ticks > self.design.hold_ticks and self.target_nm > 0.0

    def force_n(self, x_nm: float) -> float:
        """The force command of the next tick, from the measured height ``x_nm``."""
        d = self.design
        self.ticks += 1
        dx_ref = 0.0
        if self.landing:
            dx_ref = -min(d.land_nm_per_tick, self.target_nm)
            self.target_nm += dx_ref
        e = self.target_nm - x_nm
        dx = x_nm - self._x_prev
        self._x_prev = x_nm
        # Landed (the target at the O-ring) or resting on it, the integrator would wind up
        # against the stop, or against the plate that the other units' O-rings hold.
        if self.target_nm > 0.0 and x_nm >= d.oring_nm:
            self._int += e
        f = (self.f_base_n + d.kp_n_per_nm * e + d.kd_n_per_nm_tick * (dx_ref - dx)
             + d.ki_n_per_nm_tick * self._int)
        return min(max(f, -MAX_REPORT_FORCE_N), MAX_REPORT_FORCE_N)


@dataclass(frozen=True, slots=True)
class UnitRules:
    """A unit's rules in the runtime: sensor plausibility, the height above which it starts
    floating (the O-ring contact, ``control.oring_contact_mm``), and its local hold."""

    limits: SensorLimits
    floating_above_nm: float
    hold: HoldDesign

    @classmethod
    def of(cls, cfg: BenchConfig) -> UnitRules:
        return cls(SensorLimits.of(cfg), cfg.control.oring_contact_mm * 1e6, HoldDesign.of(cfg))


class SignalLog:
    """Per-tick rows of a schema in one flat float64 buffer, started and taken on request;
    at most ``max_rows`` rows (a longer log stops growing and reports it)."""

    def __init__(self, schema: Schema, max_rows: int = 2**62) -> None:
        self.schema = schema
        self._rows: array[float] | None = None
        self.first = 0
        self.max_rows = max_rows
        self.overflow = False

    @property
    def active(self) -> bool:
        return self._rows is not None

    def start(self, first: int, max_rows: int | None = None) -> None:
        """Log from row ``first`` (tick or coordinator-tick count) on, at most ``max_rows``."""
        self._rows = array("d")
        self.first = first
        self.overflow = False
        if max_rows is not None:
            self.max_rows = max_rows

    def append(self, values: Sequence[float]) -> None:
        rows = self._rows
        if rows is not None:
            if len(rows) >= self.max_rows * len(self.schema):
                self.overflow = True
                return
            rows.extend(values)

    def append_at(self, row: int, values: Sequence[float]) -> None:
        """Log ``values`` as row ``row``; rows skipped since the last one (a lost frame) repeat
        the last values, as a sample-and-hold would (NaN before the first)."""
        rows = self._rows
        if rows is None:
            return
        rel = row - self.first
        if rel >= self.max_rows:
            self.overflow = True
            return
        missing = rel - len(self)
        if missing < 0:               # a row already logged
            return
        self.hold_to(rel)
        rows.extend(values)

    def hold_to(self, n_rows: int) -> int:
        """Extend the log to ``n_rows`` rows by repeating the last one (NaN rows if there is
        none); returns how many rows were added."""
        rows = self._rows
        missing = n_rows - len(self)
        if rows is None or missing <= 0:
            return 0
        width = len(self.schema)
        rows.extend((rows[-width:] if rows else array("d", [math.nan] * width)) * missing)
        return missing

    def extend_rows(self, row: int, values: np.ndarray) -> None:
        """Log the rows of ``values`` (an ``(n, len(schema))`` float64 array) as rows ``row``
        on, as :meth:`append_at` would one by one (a compiled caller's rows)."""
        rows = self._rows
        if rows is None:
            return
        rel = row - self.first
        n = min(values.shape[0], self.max_rows - rel)
        if n < values.shape[0]:
            self.overflow = True
        if n <= 0 or rel < len(self):
            return
        self.hold_to(rel)
        rows.frombytes(np.ascontiguousarray(values[:n], dtype=np.float64).tobytes())

    def __len__(self) -> int:
        return 0 if self._rows is None else len(self._rows) // len(self.schema)

    def take(self) -> array[float]:
        """The rows logged so far (the log stops)."""
        rows = self._rows if self._rows is not None else array("d")
        self._rows = None
        return rows


class AgentHost:
    """One unit's agent in the runtime (module doc)."""

    def __init__(self, agent: UnitAgent, signals: Schema, logged: Schema, ratio: int | None,
                 rules: UnitRules | None = None) -> None:
        self.agent = agent
        self.unit = agent.unit
        self.ratio = ratio                  # None: no coordinator (the position loop)
        self.rules = rules
        self.log = SignalLog(logged)
        # ``logged`` is ``signals`` or a subset of it (a platform records fewer per unit)
        self._pick: Callable[[tuple[float, ...]], tuple[float, ...]] | None = None
        #: the positions in ``signals`` of the logged ones
        self.logged_columns = [signals.index(n) for n in logged.names]
        if logged.names != signals.names:
            self._pick = operator.itemgetter(*[signals.index(n) for n in logged.names])
        self.f_start_n = 0.0
        self.force_n = 0.0
        self.force_tick = -1                # coordinator tick of the command in force
        self._forces: dict[int, float] = {}
        self.last_tick = -1
        self._good: SensorFrame | None = None   # last plausible frame
        self.implausible = 0                # frames replaced by the prediction
        self._f_d_good = 0.0                # reported disturbance of the last plausible tick
        self.last_rejection = ""            # why the last frame was replaced ("" if it was not)
        self.hold: LocalHold | None = None  # the local hold while the coordinator is lost
        if ratio is not None:
            agent.set_platform_command_n(0.0)

    @property
    def coordinated(self) -> bool:
        return self.ratio is not None

    @property
    def last_good(self) -> SensorFrame | None:
        """The last plausible frame (None before the first)."""
        return self._good

    def ran_to(self, frame: SensorFrame) -> None:
        """Ticks up to ``frame``'s ran outside :meth:`tick` (a compiled stretch of a unit with
        no coordinator), every frame plausible, ``frame`` the last: take up from there."""
        self.last_tick = frame.tick
        self._good = frame
        self.last_rejection = ""

    # --- force commands ----------------------------------------------------------------
    def offer_force(self, c_tick: int, f_n: float) -> str:
        """The coordinator's force command of its tick ``c_tick`` (kept until it acts);
        returns ``""`` or why it is refused: a tick already in force, or one further than
        the tick window ahead (a unit out of service, or restarted, lags the coordinator by
        less). The newest command of a tick counts: the coordinator's, sent after the unit's
        report of that tick, replaces one that was waiting for it."""
        ratio = self.ratio
        if ratio is None:
            return "expected no force commands (no coordinator)"
        if c_tick % ratio or c_tick <= self.force_tick:
            return (f"expected a new coordinator tick (a multiple of {ratio}, > "
                    f"{self.force_tick}), got {c_tick}")
        if self.last_tick >= 0 and c_tick > self.last_tick + TICK_WINDOW * ratio:
            return (f"expected a coordinator tick <= {self.last_tick + TICK_WINDOW * ratio}, "
                    f"got {c_tick} (too far ahead)")
        forces = self._forces
        forces[c_tick] = f_n
        if len(forces) > MAX_PENDING_FORCES:
            del forces[max(forces)]
        return ""

    def force_ready(self, k: int) -> bool:
        """Install the force command that acts at tick ``k`` if it is here (always True
        without a coordinator, or before the first tick: the start force acts then); False
        while it is still missing."""
        if self.ratio is None or self.last_tick < 0:
            return True
        need = force_tick_for(k, self.ratio)
        if need <= self.force_tick:
            return True
        f = self._forces.get(need)
        if f is None:
            return False
        self.hold = None
        self._install(need, f)
        return True

    def installed(self, c_tick: int, f_n: float, f_d: float) -> None:
        """The coordinator's command ``f_n`` of its tick ``c_tick`` was installed outside
        :meth:`force_ready` (a compiled stretch), after a report of disturbance ``f_d`` from
        a plausible frame: take up from there."""
        self.hold = None
        for t in [t for t in self._forces if t <= c_tick]:
            del self._forces[t]
        self.force_tick = c_tick
        self.force_n = f_n
        self._f_d_good = f_d

    def keep_last_force(self, k: int) -> None:
        """The command for tick ``k`` did not come in time: tick with the one in force."""
        if self.ratio is not None:
            self._install(force_tick_for(k, self.ratio), self.force_n)

    def hold_locally(self, k: int) -> None:
        """The coordinator is lost: from tick ``k`` on, hold the unit's own height on top of
        the last force command, then land (:class:`LocalHold`); a command that arrives ends
        it (:meth:`force_ready`)."""
        rules = self.rules
        if self.ratio is None or rules is None or self.last_tick < 0:
            return
        if self.hold is None and self._good is not None:
            self.hold = LocalHold(rules.hold, position_nm(self._good), self.force_n)
        self._install(force_tick_for(k, self.ratio), self.force_n)

    def _install(self, c_tick: int, f_n: float) -> None:
        for t in [t for t in self._forces if t <= c_tick]:
            del self._forces[t]
        self.force_tick = c_tick
        self.force_n = f_n
        self.agent.set_platform_command_n(f_n)

    # --- the tick ----------------------------------------------------------------------
    def tick(self, frame: SensorFrame) -> tuple[ActuatorCommand, Report | None]:
        """Run the agent on ``frame`` (or on its prediction if the frame is implausible,
        module doc); returns its command and, on a coordinator tick, the report the
        coordinator needs. FrameError for an implausible first frame (nothing to predict)."""
        agent = self.agent
        frame = self._checked(frame)
        if self.last_tick < 0 and self.ratio is not None:
            self._start(frame)
        cmd = agent.tick(frame)
        self.last_tick = frame.tick
        if self.log.active:
            values = agent.signal_values()
            self.log.append_at(frame.tick, values if self._pick is None else self._pick(values))
        hold = self.hold
        if hold is not None:
            self.force_n = hold.force_n(position_nm(frame))
            agent.set_platform_command_n(self.force_n)
        if self.ratio is None or frame.tick % self.ratio:
            return cmd, None
        return cmd, self.report(frame.tick)

    def report(self, tick: int) -> Report:
        """The unit's report of coordinator tick ``tick``, after its agent ticked: its
        estimates, the disturbance of the last plausible tick, the force in force."""
        x, v, f_d, fault = self.agent.report()
        if self.last_rejection:
            f_d = self._f_d_good
        else:
            self._f_d_good = f_d
        return Report(tick, UnitReport(x, v, f_d, fault), self.force_n)

    def _checked(self, frame: SensorFrame) -> SensorFrame:
        """``frame`` if plausible, else the agent's prediction for its tick (module doc)."""
        rules = self.rules
        reason = "" if rules is None else rules.limits.check(frame, self._good)
        self.last_rejection = reason
        if not reason:
            self._good = frame
            return frame
        good = self._good
        if good is None or self.last_tick < 0:
            raise FrameError(f"sensor frame {frame.tick}: {reason} (first frame: nothing to "
                             "predict from)")
        self.implausible += 1
        x_nm = self.agent.report()[0] * 1e6
        return good._replace(tick=frame.tick, x_ifm_nm=x_nm, x_enc_um=x_nm * 1e-3)

    def _start(self, frame: SensorFrame) -> None:
        """The first frame: floating (above the O-ring contact) the unit starts from the force
        it delivers now, for a bumpless hand-over; resting it starts from zero."""
        rules = self.rules
        if rules is not None and position_nm(frame) >= rules.floating_above_nm:
            self.f_start_n = self.force_n = self.agent.platform_force_from_frame_n(frame)
            self.agent.set_platform_command_n(self.force_n)
        self.force_tick = force_tick_for(frame.tick, self.ratio or 1)


#: Verdicts of :func:`pose_verdict`.
POSE_OK, POSE_OUTSIDE, POSE_TOO_FAST = range(3)


@numba.njit(cache=True)
def pose_verdict(b_all: np.ndarray, z: float, rx: float, ry: float, heights: np.ndarray,
                 good_tick: int, good_heights: np.ndarray, c_tick: int, x_hi_mm: float,
                 ts_s: float) -> int:
    """The coordinator host's verdict on the pose of coordinator tick ``c_tick`` (compiled):
    every unit's height (mm, B^T q) into ``heights``; :data:`POSE_OUTSIDE` the travel plus
    :data:`PLAUSIBLE_MARGIN_MM`, :data:`POSE_TOO_FAST` a step faster than
    :data:`ENCODER_MAX_SPEED_MM_S` from ``good_heights`` of the last plausible pose (of tick
    ``good_tick``, -1: none), else :data:`POSE_OK`."""
    outside = False
    step = 0.0
    for i in range(heights.size):
        h = (b_all[0, i] * z + b_all[1, i] * rx + b_all[2, i] * ry) * 1e3
        heights[i] = h
        outside = outside or not -PLAUSIBLE_MARGIN_MM <= h <= x_hi_mm
        if good_tick >= 0:
            step = max(step, abs(h - good_heights[i]))
    if outside:
        return POSE_OUTSIDE
    if 0 <= good_tick < c_tick and step > ENCODER_MAX_SPEED_MM_S * (c_tick - good_tick) * ts_s:
        return POSE_TOO_FAST
    return POSE_OK


@numba.njit(cache=True)
def report_plausible(x_mm: float, v_mm_s: float, f_dist_n: float, f_unit_n: float,
                     x_hi_mm: float) -> bool:
    """Whether a unit's report is plausible (compiled; :class:`CoordinatorHost`)."""
    return (-PLAUSIBLE_MARGIN_MM <= x_mm <= x_hi_mm and abs(v_mm_s) <= ENCODER_MAX_SPEED_MM_S
            and abs(f_dist_n) <= MAX_REPORT_FORCE_N and abs(f_unit_n) <= MAX_REPORT_FORCE_N)


class CoordinatorHost:
    """The coordinator in the runtime (module doc): plausible poses and reports, floating
    start, units lost and back, and the row log.

    A pose whose unit heights lie outside the travel plus :data:`PLAUSIBLE_MARGIN_MM`, or moved
    faster than :data:`ENCODER_MAX_SPEED_MM_S` since the last plausible one, is replaced by the
    last plausible pose; a report outside the travel, faster than that, or with a force beyond
    :data:`MAX_REPORT_FORCE_N`, by the unit's last plausible report (``last_rejection`` says
    why, ``implausible`` counts them)."""

    def __init__(self, coordinator: Coordinator, ts_s: float, ratio: int) -> None:
        self.coord = coordinator
        self.ts_s = ts_s                     # agent sample time: row times are c * ts_s
        self.ratio = ratio
        self.schema = coordinator_signals(coordinator.n)
        self.log = SignalLog(self.schema)
        self.qp_solve_s: array[float] = array("d")   # of the logged ticks (wall clock)
        self.last_solve_time_s = 0.0
        self.ticks = 0
        self._next_row = 0    # log row of the next coordinator tick: c_tick // ratio
        self._x_hi_mm = coordinator.cfg.contact.limiter_mm + PLAUSIBLE_MARGIN_MM
        self._good_pose: tuple[int, np.ndarray] | None = None
        self._good_heights = np.zeros(coordinator.n)   # unit heights (mm), last plausible pose
        self._good: list[Report | None] = [None] * coordinator.n
        self.implausible = 0
        self.last_rejection = ""
        self.in_control = False   # the take-over is over (:meth:`tick`)
        self._last_pose: tuple[int, np.ndarray] | None = None   # of the take-over's last tick

    def tick(self, c_tick: int, pose: Sequence[float], reports: Sequence[Report]) -> np.ndarray:
        """One coordinator tick: unit force commands (N) from the pose and the reports. On a
        platform that floats (every unit above the O-ring contact) the first tick, and every
        tick until each unit in service applies the coordinator's commands (a restarted
        coordinator whose first commands come too late for units that hold on their own, or
        reach some of them a tick later than others), takes over from the pose and the
        forces the units deliver (bumpless transfer), for at most
        :data:`TAKEOVER_MAX_TICKS`; a platform that still moves then (units that were landing)
        is stopped along the profile, not pulled back.
        FrameError for an implausible first pose (nothing to replace it with)."""
        if len(reports) != self.coord.n:
            raise UsageError(f"coordinator: expected {self.coord.n} reports, got {len(reports)}")
        self.last_rejection = ""
        pose = self._checked_pose(c_tick, pose)
        reports = [self._checked_report(i, r) for i, r in enumerate(reports)]
        units = [r.unit for r in reports]
        if not self.in_control:     # the take-over's ticks follow one another from the first
            prev, self._last_pose = self._last_pose, (c_tick, np.asarray(pose, dtype=float))
            self._take_over(c_tick, pose, reports, prev)
        out = self.coord.tick(pose, units)
        self.ticks += 1
        res = out.allocation
        self.last_solve_time_s = res.solve_time_s
        row = c_tick // self.ratio
        self._next_row = row + 1
        if self.log.active:
            # by coordinator tick: a tick that never ran (its pose lost) repeats the row before,
            # as the units hold its commands
            # tolist(): Python floats at once, not one numpy scalar per value
            self.log.append_at(row, (c_tick * self.ts_s, *pose, *out.reference.tolist(),
                                     *out.tau_c.tolist(), *res.unallocated.tolist(),
                                     *out.f_cmd.tolist(), *res.saturated.tolist(),
                                     *out.integrating, *self.coord.in_service.tolist()))
            self.qp_solve_s.append(res.solve_time_s)
        return out.f_cmd

    def _take_over(self, c_tick: int, pose: Sequence[float], reports: Sequence[Report],
                   prev: tuple[int, np.ndarray] | None) -> None:
        """One tick of the take-over (:meth:`tick`): from the units' forces while they do not
        all follow; then in control, a motion left over (units that were landing) taken
        along the profile to a stop (:meth:`Coordinator.track`)."""
        coord = self.coord
        if not coord.floating([r.unit for r in reports]) or self.ticks >= TAKEOVER_MAX_TICKS:
            self.in_control = True
        elif not self._followed(reports):
            coord.take_over(pose, [r.f_unit_n for r in reports])
        else:
            self.in_control = True
            if prev is not None:
                c0, q0 = prev
                qd = (np.asarray(pose, dtype=float) - q0) / (max(c_tick - c0, 1) * self.ts_s)
                fastest = float(np.max(np.abs(coord.unit_heights_mm(qd))))     # mm/s
                if fastest > TAKEOVER_STILL_MM_S:
                    coord.track(pose, qd)

    def _followed(self, reports: Sequence[Report]) -> bool:
        """Whether every unit in service delivers the coordinator's last command: a unit
        reports the force in force at its tick, the command of the coordinator tick before (a
        unit holding on its own reports its hold's force)."""
        coord = self.coord
        return self.ticks > 0 and all(
            r.f_unit_n == f for r, f, s in zip(reports, coord.f_prev, coord.in_service,
                                               strict=True) if s)

    def _checked_pose(self, c_tick: int, pose: Sequence[float]) -> Sequence[float]:
        heights = np.empty(self.coord.n)
        good = self._good_pose
        verdict = pose_verdict(self.coord.b_all, float(pose[0]), float(pose[1]),
                               float(pose[2]), heights, -1 if good is None else good[0],
                               self._good_heights, c_tick, self._x_hi_mm, self.ts_s)
        if verdict == POSE_OK:
            self._good_pose = (c_tick, np.asarray(pose, dtype=float))
            self._good_heights = heights
            return pose
        if verdict == POSE_OUTSIDE:
            reason = (f"expected unit heights in [{-PLAUSIBLE_MARGIN_MM:g}, {self._x_hi_mm:g}] "
                      f"mm, got {[round(h, 6) for h in heights.tolist()]}")
        else:
            c0 = good[0] if good is not None else c_tick
            step = float(np.max(np.abs(heights - self._good_heights)))
            reason = (f"expected unit heights moving below {ENCODER_MAX_SPEED_MM_S:g} mm/s, "
                      f"got a step of {step:.6g} mm in {c_tick - c0} ticks")
        if good is None:
            raise FrameError(f"pose of tick {c_tick}: {reason} (first pose: nothing to hold)")
        self._reject(f"pose of tick {c_tick}: {reason}; the last plausible pose is used")
        return tuple(float(v) for v in good[1])

    def _checked_report(self, i: int, rep: Report) -> Report:
        u = rep.unit
        if report_plausible(u.x_mm, u.v_mm_s, u.f_dist_n, rep.f_unit_n, self._x_hi_mm):
            self._good[i] = rep
            return rep
        good = self._good[i]
        self._reject(f"report of unit {i}, tick {rep.tick}: expected x in "
                     f"[{-PLAUSIBLE_MARGIN_MM:g}, {self._x_hi_mm:g}] mm, |v| <= "
                     f"{ENCODER_MAX_SPEED_MM_S:g} mm/s, forces within {MAX_REPORT_FORCE_N:g} N, "
                     f"got {u}, f_unit {rep.f_unit_n!r}; "
                     + ("the last plausible one is used" if good else "the unit is taken as lost"))
        return good if good is not None else self.lost_report(i, rep.tick, None)

    def _reject(self, reason: str) -> None:
        self.implausible += 1
        self.last_rejection = reason

    @property
    def x_hi_mm(self) -> float:
        """The highest plausible unit height (mm): the travel plus :data:`PLAUSIBLE_MARGIN_MM`."""
        return self._x_hi_mm

    @property
    def good_pose(self) -> tuple[int, np.ndarray, np.ndarray] | None:
        """The last plausible pose: its coordinator tick, the pose and the unit heights (mm)."""
        g = self._good_pose
        return None if g is None else (g[0], g[1], self._good_heights)

    def ran_compiled(self, reports: Sequence[Report], pose: np.ndarray, heights: np.ndarray,
                     ticks: int, solve_time_s: float, rows: np.ndarray, first_row: int,
                     solve_s: np.ndarray) -> None:
        """``ticks`` ticks ran outside :meth:`tick` (a compiled stretch), every pose and
        report plausible, the last on ``pose`` (its unit ``heights``) with ``reports``: take
        up from there; ``rows`` are the log's rows from ``first_row`` on, ``solve_s`` their
        solve times."""
        c_tick = reports[0].tick
        self._good_pose = (c_tick, pose)
        self._good_heights = heights
        self._good = list(reports)
        self.ticks += ticks
        self._next_row = c_tick // self.ratio + 1
        self.last_solve_time_s = solve_time_s
        self.last_rejection = ""
        if self.log.active and rows.shape[0]:
            self.log.extend_rows(first_row, rows)
            self.qp_solve_s.extend(solve_s.tolist())

    def lost_report(self, i: int, c_tick: int, pose: Sequence[float] | None) -> Report:
        """What stands in for unit ``i``'s report while its agent is lost: its height from the
        pose (the last plausible one without ``pose``), at rest, no disturbance estimate, and
        the force frozen for it."""
        q = pose if pose is not None else (
            self._good_pose[1] if self._good_pose is not None else (0.0, 0.0, 0.0))
        x_mm = float(self.coord.unit_heights_mm(q)[i])
        return Report(c_tick, UnitReport(x_mm, 0.0, 0.0, False), float(self.coord.f_prev[i]))

    def set_unit_lost(self, i: int, lost: bool) -> None:
        """Unit ``i``'s agent is lost (out of service, its last command a known load) or back."""
        self.coord.set_unit_out(i, lost, reason="lost")

    def start_log(self, max_rows: int | None = None) -> None:
        self.log.start(self._next_row, max_rows)
        self.qp_solve_s = array("d")
