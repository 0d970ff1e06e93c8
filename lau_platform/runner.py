"""The in-process lockstep loop shared by every single-unit closed-loop scenario.

Each tick k (time k Ts), in this order:

1. ``frame = plant.measure()``             - sensors at k;
2. ``truth = plant.truth()``               - the simulator's state at k (recorded only);
3. scheduled operator actions for tick k   - e.g. ``agent.set_setpoint_mm(...)``;
4. ``cmd = agent.tick(frame)``             - controller output for k;
5. applied command: with ``cfg.simulation.actuation_delay_ticks == 0`` it is ``cmd`` (acting
   during [k, k+1)); with 1 it is the command of tick k-1 (``cmd`` acts from k+1), and at
   k = 0 the hold command ``(pressure = frame.p_sensor_bar, current = 0)``;
6. ``plant.step(applied)``                 - integrate [k, k+1);
7. record, per tick: ``t_s``; the frame (``x_ifm_nm, ifm_fault, x_enc_um, p_sensor_bar``);
   the truth (``x_true_nm, v_true_mm_s, p_true_bar, i_true_ma`` and, when the plant provides
   them, ``f_mag_n, f_coil_n``); every agent signal (:data:`agents.lau_agent.SIGNALS`); and the
   applied command (``applied_pressure_bar, applied_current_ma``).

A distributed (Zenoh) runner must reproduce this order exactly to give the same record bit for
bit; nothing here depends on wall-clock time.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from agents.lau_agent import SIGNALS, LauAgent
from lau_platform.errors import UsageError
from lau_platform.records import Record
from lau_platform.signals import ActuatorCommand, SensorFrame


class PlantLike(Protocol):
    """What the runner needs from a plant (``sim.plant.LauPlant``)."""

    ts_s: float

    def measure(self) -> SensorFrame: ...
    def step(self, cmd: ActuatorCommand) -> None: ...
    def truth(self) -> Any: ...


Action = Callable[[LauAgent], None]

TRUTH_FIELDS: tuple[tuple[str, str, float, str], ...] = (
    # (record name, PlantTruth attribute, scale, unit)
    ("x_true_nm", "x_m", 1e9, "nm"),
    ("v_true_mm_s", "v_m_s", 1e3, "mm/s"),
    ("p_true_bar", "p_bar", 1.0, "bar"),
    ("i_true_ma", "i_a", 1e3, "mA"),
    ("f_mag_n", "f_mag_n", 1.0, "N"),
    ("f_coil_n", "f_coil_n", 1.0, "N"),
)


def truth_fields_of(plant: PlantLike) -> list[tuple[str, str, float, str]]:
    """The :data:`TRUTH_FIELDS` this plant's truth provides (recorded in that order)."""
    probe = plant.truth()
    return [f for f in TRUTH_FIELDS if hasattr(probe, f[1])]


def add_lockstep_signals(record: Record, ts_s: float,
                         truth_fields: Sequence[tuple[str, str, float, str]],
                         frames: Sequence[tuple[float, bool, float, float]],
                         truths: Sequence[tuple[float, ...]], sigs: Sequence[tuple[float, ...]],
                         applied: Sequence[tuple[float, float]]) -> Record:
    """Add the per-tick logs of a lockstep run to ``record`` (item 7 of the module doc).

    Shared by the in-process and the distributed runner, so both write the same signals with
    the same names, units, dtypes and order; ``len(frames)`` is the number of ticks.
    """
    n = len(frames)
    record.add("t_s", np.arange(n) * ts_s, "s")
    fr = np.array(frames, dtype=float).reshape(n, 4)
    for j, (name, unit) in enumerate((("x_ifm_nm", "nm"), ("ifm_fault", "bool"),
                                      ("x_enc_um", "um"), ("p_sensor_bar", "bar"))):
        record.add(name, fr[:, j], unit)
    tr_a = np.array(truths, dtype=float).reshape(n, len(truth_fields))
    for j, (name, _, scale, unit) in enumerate(truth_fields):
        record.add(name, tr_a[:, j] * scale, unit)
    sg = np.array(sigs, dtype=float).reshape(n, len(SIGNALS))
    for j, (name, unit) in enumerate(SIGNALS):
        record.add(name, sg[:, j], unit)
    ap = np.array(applied, dtype=float).reshape(n, 2)
    record.add("applied_pressure_bar", ap[:, 0], "bar")
    record.add("applied_current_ma", ap[:, 1], "mA")
    return record


def run_lockstep(plant: PlantLike, agent: LauAgent, n_ticks: int, record: Record, *,
                 delay_ticks: int = 0, schedule: Mapping[int, Action] | None = None,
                 progress: Callable[[int], None] | None = None) -> Record:
    """Run ``n_ticks`` ticks (see module doc) and add every signal to ``record``.

    Raises :class:`UsageError` for a ``delay_ticks`` other than 0 or 1, or one that differs from
    the agent's ``simulation.actuation_delay_ticks`` (its observer would run a tick off).
    """
    if delay_ticks not in (0, 1):
        raise UsageError(f"actuation delay: expected 0 or 1 ticks, got {delay_ticks!r}")
    agent_delay = agent.cfg.simulation.actuation_delay_ticks
    if delay_ticks != agent_delay:
        raise UsageError(f"actuation delay: expected the agent's {agent_delay} ticks "
                         f"(simulation.actuation_delay_ticks), got {delay_ticks!r}")
    schedule = schedule or {}
    truth_fields = truth_fields_of(plant)
    frames: list[tuple[float, bool, float, float]] = []
    truths: list[tuple[float, ...]] = []
    sigs: list[tuple[float, ...]] = []
    applied_log: list[tuple[float, float]] = []
    prev: ActuatorCommand | None = None
    attrs = [f[1] for f in truth_fields]
    for k in range(n_ticks):
        frame = plant.measure()
        tr = plant.truth()
        act = schedule.get(k)
        if act is not None:
            act(agent)
        cmd = agent.tick(frame)
        if delay_ticks == 0:
            applied = cmd
        else:
            applied = prev if prev is not None else ActuatorCommand(
                frame.tick, frame.p_sensor_bar, 0.0)
            prev = cmd
        plant.step(applied)
        frames.append((frame.x_ifm_nm, frame.ifm_fault, frame.x_enc_um, frame.p_sensor_bar))
        truths.append(tuple(getattr(tr, a) for a in attrs))
        sigs.append(agent.signal_values())
        applied_log.append((applied.pressure_bar, applied.current_ma))
        if progress is not None and k % 10000 == 0:
            progress(k)
    return add_lockstep_signals(record, plant.ts_s, truth_fields, frames, truths, sigs,
                                applied_log)
