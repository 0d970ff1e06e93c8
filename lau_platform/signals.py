"""The signals that cross the boundary between a controller and the LAU, and their one schema.

An agent consumes :class:`SensorFrame` and produces :class:`ActuatorCommand`; it never knows
whether a simulator, a Zenoh link or a hardware bridge is on the other side. Units follow the
thesis: pressure in bar, current in mA, interferometer position in nm, encoder in um.

Every per-tick signal the product logs, sends or records is declared once here, as a
:class:`Signal` (name, unit, source, meaning) in a :class:`Schema`: the agent's signal log and
its ESTIMATE and LOG frames (:data:`AGENT_SIGNALS`), the simulator's part of a record
(:data:`SENSOR_SIGNALS`, :data:`BENCH_TRUTH`, :data:`POSE_TRUTH`, :data:`UNIT_TRUTH`), the applied
commands (:data:`APPLIED`) and the coordinator's rows (:func:`coordinator_signals`). Widths,
column positions and record names all come from these declarations: adding a signal is one
line in its schema (and the line that computes its value).
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple


class SensorFrame(NamedTuple):
    """Sensor readings of one LAU at sample ``tick`` (time = tick * Ts).

    The per-tick messages are named tuples, immutable like a frozen dataclass but built in
    about a third of its time (0.27 vs 0.73 us: a frozen dataclass sets each field through
    ``object.__setattr__``), and several are built per unit and tick.
    """

    tick: int
    x_ifm_nm: float          # laser-interferometer reading, nm (quantised, noisy)
    ifm_fault: bool          # True once the interferometer lost counts (over-speed)
    x_enc_um: float          # linear-encoder reading, um (1 um counts)
    p_sensor_bar: float      # pressure-controller sensor reading, bar
    coil_fault: bool = False # current controller reports a coil fault (open circuit)


class ActuatorCommand(NamedTuple):   # a named tuple, as SensorFrame
    """Setpoints for one LAU for sample ``tick``: pressure in bar, coil current in mA.

    These are the values the agent asks for; the DACs quantise and clip them.
    """

    tick: int
    pressure_bar: float
    current_ma: float


# --------------------------------------------------------------------------------- schema
@dataclass(frozen=True, slots=True)
class Signal:
    """One per-tick signal: record name, unit, the part that produces it, and its meaning.

    ``attr`` names the attribute it is read from on its producer's object (for the signals
    read by attribute, e.g. :class:`SensorFrame` fields); ``scale`` converts the raw value
    (SI as produced) into the recorded unit (``x_m`` times 1e9 is ``x_true_nm``).
    ``platform`` marks the agent signals also recorded per unit on a platform.
    """

    name: str
    unit: str
    source: str
    doc: str
    attr: str = ""
    scale: float = 1.0
    platform: bool = False


class Schema:
    """An ordered, immutable list of :class:`Signal` with unique names."""

    __slots__ = ("_index", "signals")

    def __init__(self, signals: Sequence[Signal]) -> None:
        self.signals: tuple[Signal, ...] = tuple(signals)
        self._index = {s.name: j for j, s in enumerate(self.signals)}
        if len(self._index) != len(self.signals):
            dup = sorted({s.name for s in self.signals if
                          sum(t.name == s.name for t in self.signals) > 1})
            raise ValueError(f"schema: expected unique signal names, got duplicates {dup}")

    def __len__(self) -> int:
        return len(self.signals)

    def __iter__(self) -> Iterator[Signal]:
        return iter(self.signals)

    def __add__(self, other: Schema) -> Schema:
        return Schema(self.signals + other.signals)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.signals)

    def index(self, name: str) -> int:
        """Column of signal ``name``."""
        return self._index[name]

    def unit(self, name: str) -> str:
        return self.signals[self._index[name]].unit

    def prefixed(self, prefix: str) -> Schema:
        """The same signals named ``<prefix><name>`` (per-unit columns: ``u0_x_true_nm``)."""
        return Schema([replace(s, name=prefix + s.name) for s in self.signals])

    def where(self, keep: Callable[[Signal], bool]) -> Schema:
        """The signals for which ``keep`` is true, in order."""
        return Schema([s for s in self.signals if keep(s)])

    def getter(self) -> Callable[[Any], tuple[Any, ...]]:
        """A fast function object -> tuple of the signals' ``attr`` values, in order."""
        attrs = [s.attr or s.name for s in self.signals]
        get = operator.attrgetter(*attrs)
        if len(attrs) == 1:
            return lambda obj: (get(obj),)
        return get


def _agent(name: str, unit: str, doc: str, platform: bool = False) -> Signal:
    return Signal(name, unit, "agent", doc, platform=platform)


#: Internal signals of one agent tick (thesis Fig. 4.1), in log / ESTIMATE / LOG order.
AGENT_SIGNALS = Schema([
    _agent("z_nm", "nm", "position measurement used by the EKF (interferometer or encoder)"),
    _agent("r_nm", "nm", "operator setpoint r"),
    _agent("r0_nm", "nm", "setpoint profile output r0 (4.4)"),
    _agent("x_hat_nm", "nm", "EKF position, a posteriori (4.18)", platform=True),
    _agent("v_hat_nm_s", "nm/s", "EKF speed", platform=True),
    _agent("f_d_hat_n", "N", "EKF disturbance force F_d (4.19)", platform=True),
    _agent("df_d_hat_n_s", "N/s", "EKF disturbance derivative"),
    _agent("innovation_nm", "nm", "z - x_hat a priori (4.16)"),
    _agent("v_m_s2", "m/s^2", "linear controller output v, feedforward included"),
    _agent("tau_c_n", "N", "commanded total force tau_c (4.68)", platform=True),
    _agent("f_low_n", "N", "pneumatic share f_c,l (3.37)", platform=True),
    _agent("f_high_n", "N", "coil share f_c,h (3.38)", platform=True),
    _agent("u_c_pressure_bar", "bar", "transformation to pressure (3.40)"),
    _agent("u_c_current_ma", "mA", "transformation to current (3.41)"),
    _agent("u_pressure_bar", "bar", "KF-compensated pressure (3.58), before the output stage"),
    _agent("u_current_ma", "mA", "1/K_current (3.59), before the output stage"),
    _agent("cmd_pressure_bar", "bar", "pressure command sent", platform=True),
    _agent("cmd_current_ma", "mA", "current command sent", platform=True),
    _agent("p_model_bar", "bar", "actuator-model pressure fed to the EKF (4.23)"),
    _agent("freeze", "bool", "integrator frozen (anti-windup)"),
    _agent("saturated", "bool", "an actuator command was clipped", platform=True),
])

#: A unit's sensor frame as the single-unit record keeps it (attributes of SensorFrame).
SENSOR_SIGNALS = Schema([
    Signal("x_ifm_nm", "nm", "sensor", "laser-interferometer reading"),
    Signal("ifm_fault", "bool", "sensor", "interferometer lost counts (over-speed)"),
    Signal("x_enc_um", "um", "sensor", "linear-encoder reading"),
    Signal("p_sensor_bar", "bar", "sensor", "pressure-controller sensor reading"),
])

#: The single-unit simulator's truth (attributes of sim.plant.PlantTruth), for analysis only.
BENCH_TRUTH = Schema([
    Signal("x_true_nm", "nm", "plant", "true mover position", attr="x_m", scale=1e9),
    Signal("v_true_mm_s", "mm/s", "plant", "true mover speed", attr="v_m_s", scale=1e3),
    Signal("p_true_bar", "bar", "plant", "true chamber pressure, d_p included", attr="p_bar"),
    Signal("i_true_ma", "mA", "plant", "true coil current", attr="i_a", scale=1e3),
    Signal("f_mag_n", "N", "plant", "true magnetic force (downward)"),
    Signal("f_coil_n", "N", "plant", "true coil force K_motor(x) I"),
])

#: The platform simulator's true pose (z m, rx rad, ry rad), for analysis only.
POSE_TRUTH = Schema([
    Signal("z_true_nm", "nm", "plant", "true platform height", scale=1e9),
    Signal("rx_true_nrad", "nrad", "plant", "true tip", scale=1e9),
    Signal("ry_true_nrad", "nrad", "plant", "true tilt", scale=1e9),
])

#: One unit of the platform in the simulator: its interferometer reading and its true state
#: (position m, speed m/s, pneumatic force N, coil current A), recorded per unit.
UNIT_TRUTH = Schema([
    Signal("x_ifm_nm", "nm", "sensor", "unit interferometer reading"),
    Signal("x_true_nm", "nm", "plant", "true mover height", scale=1e9),
    Signal("v_true_mm_s", "mm/s", "plant", "true mover speed", scale=1e3),
    Signal("f_pneu_n", "N", "plant", "true pneumatic force p A"),
    Signal("i_true_ma", "mA", "plant", "true coil current", scale=1e3),
])

#: The command a unit's actuators apply during [k, k+1) (attributes of ActuatorCommand).
APPLIED = Schema([
    Signal("applied_pressure_bar", "bar", "runtime", "pressure setpoint applied",
           attr="pressure_bar"),
    Signal("applied_current_ma", "mA", "runtime", "coil current setpoint applied",
           attr="current_ma"),
])

_COORD_FIXED = (
    ("pose_z_nm", "nm", 1e9, "triple-beam z"), ("pose_rx_nrad", "nrad", 1e9, "triple-beam rx"),
    ("pose_ry_nrad", "nrad", 1e9, "triple-beam ry"), ("ref_z_nm", "nm", 1e9, "profile z"),
    ("ref_rx_nrad", "nrad", 1e9, "profile rx"), ("ref_ry_nrad", "nrad", 1e9, "profile ry"),
    ("tau_fz_n", "N", 1.0, "commanded Fz"), ("tau_mx_nm", "N*m", 1.0, "commanded Mx"),
    ("tau_my_nm", "N*m", 1.0, "commanded My"), ("unalloc_fz_n", "N", 1.0, "unallocated Fz"),
    ("unalloc_mx_nm", "N*m", 1.0, "unallocated Mx"),
    ("unalloc_my_nm", "N*m", 1.0, "unallocated My"),
)
_COORD_PER_UNIT = (("f_cmd_n", "N", "force command"), ("saturated", "bool", "at a limit"))


def coordinator_signals(n_units: int) -> Schema:
    """One coordinator tick's row for ``n_units`` units, recorded as ``coord_<name>``."""
    def sig(name: str, unit: str, doc: str, scale: float = 1.0) -> Signal:
        return Signal(name, unit, "coordinator", doc, scale=scale)

    out = [sig("t_s", "s", "time of the coordinator tick")]
    out += [sig(n, u, d, s) for n, u, s, d in _COORD_FIXED]
    out += [sig(f"u{i}_{n}", u, f"unit {i} {d}") for n, u, d in _COORD_PER_UNIT
            for i in range(n_units)]
    out += [sig(f"integrating_{dof}", "bool", f"{dof} integrator running")
            for dof in ("z", "rx", "ry")]
    out += [sig(f"u{i}_in_service", "bool", f"unit {i} in service") for i in range(n_units)]
    return Schema(out).prefixed("coord_")
