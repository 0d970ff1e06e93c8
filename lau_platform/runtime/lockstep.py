"""The one lockstep loop: N >= 1 units, a coordinator or none, in one process or over Zenoh.

Each agent tick k (time k Ts), in this order:

1. ``frames = plant.measure()`` - every unit's sensors at k;
2. the schedule's action for tick k (an operator request, an injected fault), then the
   frames again if the action changed the plant;
3. ``link.send(k, frames, pose)`` - every unit's agent ticks on its frame (with the force
   command in force at k, :mod:`lau_platform.runtime.hosts`); on a coordinator tick
   (``k % ratio == 0``) the triple-beam ``pose`` goes with it and the coordinator computes the
   force commands that act from k + 1;
4. the applied commands: those of tick ``k - d`` (``simulation.actuation_delay_ticks = d``,
   :mod:`lau_platform.actuation`), the hold command before the first one acts;
5. record the simulator's row (truth and sensors at k) and the applied commands;
6. ``plant.step(applied)`` - integrate [k, k+1).

The *link* is what lies between the plant and the controllers: :class:`InProcessLink` calls
them directly, :class:`lau_platform.transport.zenoh_link.ZenohLink` sends SENSOR / POSE frames
and waits for ACTUATOR frames. The loop is the same, so the same scenario, config and seed give
the same record bit for bit either way. The agents' and the coordinator's signals come from
their signal logs after the last tick (in-process: their hosts' buffers; over Zenoh: a query).
In one process the steps run compiled between two scheduled actions
(:mod:`lau_platform.runtime.compiled`), with the same kernels in the same order.
Nothing in the record depends on the wall clock (solve times and real-time factors are
returned in :class:`RunResult`).
"""

from __future__ import annotations

import bisect
import threading
import time
from array import array
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from agents.lau_agent import LauAgent
from lau_platform.actuation import ActuationDelay, hold_command
from lau_platform.errors import UsageError
from lau_platform.records import Record
from lau_platform.runtime.compiled import CompiledBench, CompiledPlatform
from lau_platform.runtime.hosts import AgentHost, CoordinatorHost, Report
from lau_platform.runtime.units import KINDS, agent_host, coordinator_host
from lau_platform.signals import (
    APPLIED,
    ActuatorCommand,
    Schema,
    SensorFrame,
    coordinator_signals,
)
from lau_platform.system import System
from sim.plant import BenchPlant, LauPlant
from sim.platform_plant import PlatformPlant

#: Progress callbacks are called every this many ticks (1 s at 10 kHz).
PROGRESS_EVERY = 10000
#: Statistics that depend on the wall clock: reported, never stored in a record.
WALL_CLOCK = ("wall_s", "real_time_factor", "overruns")
#: ``realtime``: the last part of a wait before a tick is spun, not slept (s): a sleep may
#: overshoot by about a scheduler quantum.
SPIN_S = 2e-4


class SimPlant(Protocol):
    """What the loop needs from a simulator (``sim.plant.BenchPlant``,
    ``sim.platform_plant.PlatformPlant``) or a hardware bridge."""

    ts_s: float
    truth_signals: Schema        # the simulator's own part of a tick's row (e.g. the pose)
    unit_truth_signals: Schema   # each unit's part, recorded with the unit's prefix

    def measure(self) -> list[SensorFrame]: ...
    def measure_pose(self) -> tuple[float, float, float]: ...
    def step(self, cmds: Sequence[ActuatorCommand]) -> None: ...
    def truth_row(self, frames: Sequence[SensorFrame]) -> Sequence[float]: ...


@dataclass
class Controls:
    """What a scenario's schedule acts on: the plant (fault injection), each unit's agent
    (``set_setpoint_mm``) and the coordinator (``set_target``), local or remote."""

    plant: Any
    units: Sequence[Any]
    coordinator: Any = None


Action = Callable[[Controls], None]


class Link(Protocol):
    """Between the plant and the controllers (module doc)."""

    def controls(self, plant: Any) -> Controls: ...
    def compiled(self, plant: Any) -> CompiledBench | CompiledPlatform | None:
        """The compiled stretches of ticks for this plant, or None (the Python loop only)."""
    def start(self, recording: bool, realtime: bool) -> None: ...
    def send(self, k: int, frames: Sequence[SensorFrame],
             pose: tuple[float, float, float] | None) -> None: ...
    def receive(self, k: int, fallback: list[ActuatorCommand],
                deadline: float | None) -> list[ActuatorCommand]: ...
    def finish(self, n_ticks: int, fallback: list[ActuatorCommand]) -> None: ...
    def agent_logs(self, n_ticks: int) -> list[np.ndarray]: ...
    def coordinator_log(self, n_rows: int) -> np.ndarray: ...
    def stats(self) -> dict[str, Any]: ...
    def qp_solve_times(self) -> list[float]: ...
    def held_dofs(self) -> tuple[str, ...]: ...


@dataclass
class RunResult:
    """What a run returns besides its record: statistics (the wall-clock ones are never put
    into the record), the QP solve times and the DoFs the coordinator holds at the end."""

    stats: dict[str, Any]
    qp_solve_s: list[float] = field(default_factory=list)
    held_dofs: tuple[str, ...] = ()


class Pacer:
    """``realtime``: tick k starts at ``t0 + k Ts`` on the wall clock; a tick whose slot has
    already passed is an overrun."""

    def __init__(self, ts_s: float) -> None:
        self.ts = ts_s
        self.t0 = time.perf_counter()
        self.overruns = 0

    def deadline(self, k: int) -> float:
        """Wait for tick ``k``'s slot; returns the deadline of its commands."""
        t_k = self.t0 + k * self.ts
        now = time.perf_counter()
        if now < t_k:
            while (left := t_k - time.perf_counter()) > 0:
                if left > SPIN_S:
                    time.sleep(left - SPIN_S)
        elif now > t_k + self.ts:
            self.overruns += 1
        return max(t_k + self.ts, time.perf_counter())


@dataclass
class Rows:
    """The simulator's per-tick rows of a recorded run (flat float64 buffers)."""

    sim: array[float] = field(default_factory=lambda: array("d"))
    applied: array[float] = field(default_factory=lambda: array("d"))


def run(system: System, plant: SimPlant, link: Link, n_ticks: int,
        record: Record | None = None, *, setup: Action | None = None,
        schedule: Mapping[int, Action] | None = None, realtime: bool = False,
        stop: threading.Event | None = None,
        progress: Callable[[int], None] | None = None) -> RunResult:
    """Run ``n_ticks`` agent ticks (module doc); with a ``record``, add every signal to it.

    ``setup`` acts on the controls before tick 0 (e.g. the first setpoint), ``schedule`` maps
    ticks to actions; ``stop`` ends the run early; ``realtime`` paces the ticks to the wall
    clock (:class:`Pacer`). Where the link offers it (:meth:`Link.compiled`: the in-process
    bench and platform, not paced), the ticks between two actions run in compiled calls
    (:mod:`lau_platform.runtime.compiled`), the same ticks in the same order.
    """
    schedule = schedule or {}
    controls = link.controls(plant)
    if setup is not None:
        setup(controls)
    delay = ActuationDelay(system.delay_ticks)
    coordinated, ratio = system.coordinated, system.ratio
    rows = Rows() if record is not None else None
    fast = None if realtime else link.compiled(plant)
    events = sorted(schedule)
    link.start(record is not None, realtime)
    prev_hold: list[ActuatorCommand] = []
    # the wall clock of the stats and the pacer's slots start together (after link.start)
    pacer = Pacer(system.ts_s) if realtime else None
    t0 = time.perf_counter() if pacer is None else pacer.t0

    def python_tick(k: int) -> None:
        """Steps 1-6 of the module doc for tick ``k``."""
        nonlocal prev_hold
        frames = plant.measure()
        act = schedule.get(k)
        if act is not None:
            act(controls)
            frames = plant.measure()
        pose = plant.measure_pose() if coordinated and k % ratio == 0 else None
        deadline = pacer.deadline(k) if pacer is not None else None
        link.send(k, frames, pose)
        hold = [hold_command(f) for f in frames]
        src = delay.source_tick(k)
        applied = hold if src is None else link.receive(src, hold if src == k else prev_hold,
                                                        deadline)
        prev_hold = hold
        if rows is not None:
            rows.sim.extend(plant.truth_row(frames))
            for c in applied:
                rows.applied.extend((c.pressure_bar, c.current_ma))
        plant.step(applied)

    k = 0
    while k < n_ticks:
        if stop is not None and stop.is_set():
            break
        if fast is not None and k not in schedule and fast.ready(k):
            end = min(n_ticks, fast.stretch_end(k),
                      events[bisect.bisect_right(events, k)] if events and events[-1] > k
                      else n_ticks)
            k_end = fast.run(k, end, rows)
            if progress is not None:
                for m in range(-(-k // PROGRESS_EVERY) * PROGRESS_EVERY, k_end, PROGRESS_EVERY):
                    progress(m)
            if k_end > k:
                prev_hold = [hold_command(f) for f in fast.last_frames]
            k = k_end
            if k == end:
                continue
        python_tick(k)
        if progress is not None and k % PROGRESS_EVERY == 0:
            progress(k)
        k += 1
    n_done = k
    link.finish(n_done, prev_hold)
    wall = time.perf_counter() - t0
    stats: dict[str, Any] = {"ticks": n_done, "wall_s": wall, "delay_ticks": system.delay_ticks,
             "units": system.n, "real_time_factor": n_done * system.ts_s / wall if wall > 0
             else None, "realtime": realtime,
             "overruns": pacer.overruns if pacer is not None else 0, **link.stats()}
    if record is not None and rows is not None:
        _assemble(record, system, plant, link, rows, n_done)
        if stats["kind"] != "inprocess":
            record.meta["transport"] = {k: v for k, v in stats.items() if k not in WALL_CLOCK}
            record.timing.update({k: stats[k] for k in WALL_CLOCK})
    if record is None:
        # a free run has no metrics: its peers may already be stopping, ask them nothing more
        return RunResult(stats)
    return RunResult(stats, link.qp_solve_times(), link.held_dofs())


def record_schema(system: System, plant: SimPlant) -> Schema:
    """The per-tick columns of a run's record after ``t_s``: the simulator's own truth, every
    unit's truth and sensors, every unit's recorded agent signals, every unit's applied
    command (the order of ``plant.truth_row``, then of the agents' logs)."""
    out = plant.truth_signals
    for i in range(system.n):
        out = out + plant.unit_truth_signals.prefixed(system.record_prefix(i))
    for i, spec in enumerate(system.units):
        out = out + KINDS[spec.kind].recorded(system.coordinated).prefixed(
            system.record_prefix(i))
    for i in range(system.n):
        out = out + APPLIED.prefixed(system.record_prefix(i))
    return out


def _assemble(record: Record, system: System, plant: SimPlant, link: Link, rows: Rows,
              n: int) -> None:
    """Name the columns of a run (:func:`record_schema`, then the coordinator's rows)."""
    sim = np.frombuffer(rows.sim, dtype=float).reshape(n, -1)
    applied = np.frombuffer(rows.applied, dtype=float).reshape(n, -1)
    table = np.hstack([sim, *link.agent_logs(n), applied])
    record.add("t_s", np.arange(n) * system.ts_s, "s")
    record.add_columns(record_schema(system, plant), table)
    if not system.coordinated:
        return
    n_coord = (n + system.ratio - 1) // system.ratio
    record.add_columns(coordinator_signals(system.n), link.coordinator_log(n_coord))
    record.meta["time_bases"] = {"t_s": "agent ticks", "coord_t_s": "coordinator ticks "
                                 "(signals prefixed coord_)"}


def rows_array(rows: array[float], n_rows: int, schema: Schema) -> np.ndarray:
    """A log's rows as an ``(n_rows, len(schema))`` array, NaN where rows are missing."""
    width = len(schema)
    got = np.frombuffer(rows, dtype=float).reshape(-1, width)[:n_rows]
    if got.shape[0] == n_rows:
        return got
    out = np.full((n_rows, width), np.nan)
    out[:got.shape[0]] = got
    return out


class InProcessLink:
    """The controllers in this process: agents and coordinator called directly."""

    def __init__(self, system: System, tuning: str, *, compiled: bool = True) -> None:
        self.system = system
        self._compiled = compiled
        self._fast: CompiledBench | CompiledPlatform | None = None
        self.hosts: list[AgentHost] = [agent_host(system, i, tuning) for i in range(system.n)]
        self.coordinator: CoordinatorHost | None = (
            coordinator_host(system) if system.coordinated else None)
        self._cmds: dict[int, list[ActuatorCommand]] = {}

    def controls(self, plant: Any) -> Controls:
        coord = self.coordinator.coord if self.coordinator is not None else None
        return Controls(plant, [h.agent for h in self.hosts], coord)

    def compiled(self, plant: Any) -> CompiledBench | CompiledPlatform | None:
        """The bench (one LAU, no coordinator, a :class:`sim.plant.BenchPlant`) or a platform
        of LAUs (a :class:`sim.platform_plant.PlatformPlant`) runs its ticks compiled
        (:mod:`lau_platform.runtime.compiled`) unless the link was made with
        ``compiled=False``; subclasses of these plants and agents run the Python loop."""
        # exactly these classes: a subclass may add to a step that the kernels would skip
        if not self._compiled or not all(type(h.agent) is LauAgent for h in self.hosts):
            return None
        if (not self.system.coordinated and len(self.hosts) == 1
                and type(plant) is BenchPlant and type(plant.unit) is LauPlant):
            self._fast = CompiledBench(self, plant)
        elif self.system.coordinated and type(plant) is PlatformPlant:
            self._fast = CompiledPlatform(self, plant)
        return self._fast

    def take_sent(self, k: int) -> list[ActuatorCommand] | None:
        """The commands the agents sent at tick ``k`` (for the compiled stretch that applies
        them next), taken out of the link."""
        return self._cmds.pop(k, None)

    def keep_sent(self, k: int, cmds: list[ActuatorCommand]) -> None:
        """The commands a compiled stretch's last tick ``k`` sent, for the tick after it."""
        self._cmds[k] = cmds

    def start(self, recording: bool, realtime: bool) -> None:
        if recording:
            for h in self.hosts:
                h.log.start(0)
            if self.coordinator is not None:
                self.coordinator.start_log()

    def send(self, k: int, frames: Sequence[SensorFrame],
             pose: tuple[float, float, float] | None) -> None:
        cmds: list[ActuatorCommand] = []
        reports: list[Report] = []
        for h, frame in zip(self.hosts, frames, strict=True):
            h.force_ready(k)   # in one process the coordinator's command is always there
            cmd, rep = h.tick(frame)
            cmds.append(cmd)
            if rep is not None:
                reports.append(rep)
        if pose is not None and self.coordinator is not None:
            self.coordinate(k, pose, reports)
        self._cmds[k] = cmds

    def coordinate(self, k: int, pose: Sequence[float], reports: Sequence[Report]) -> None:
        """Coordinator tick ``k`` on ``pose`` and the units' reports; its force commands are
        offered to the hosts (they act from ``k + 1``)."""
        if self.coordinator is None:
            raise UsageError("coordinator tick of a system without a coordinator")
        forces = self.coordinator.tick(k, pose, reports)
        for h, f in zip(self.hosts, forces.tolist(), strict=True):
            h.offer_force(k, f)

    def receive(self, k: int, fallback: list[ActuatorCommand],
                deadline: float | None) -> list[ActuatorCommand]:
        return self._cmds.pop(k)

    def finish(self, n_ticks: int, fallback: list[ActuatorCommand]) -> None:
        self._cmds.clear()

    def agent_logs(self, n_ticks: int) -> list[np.ndarray]:
        return [rows_array(h.log.take(), n_ticks, h.log.schema) for h in self.hosts]

    def coordinator_log(self, n_rows: int) -> np.ndarray:
        c = self.coordinator
        if c is None:
            raise ValueError("coordinator log of a system without a coordinator")
        return rows_array(c.log.take(), n_rows, c.schema)

    def stats(self) -> dict[str, Any]:
        """``kind``, the ticks that ran compiled (``compiled_ticks``), the coordinator's
        (``coordinator_ticks``) and how many of them ran compiled
        (``compiled_coordinator_ticks``)."""
        c, fast = self.coordinator, self._fast
        return {"kind": "inprocess",
                "compiled_ticks": fast.ticks if fast is not None else 0,
                "coordinator_ticks": c.ticks if c is not None else 0,
                "compiled_coordinator_ticks": fast.coordinator_ticks if fast is not None else 0}

    def qp_solve_times(self) -> list[float]:
        return list(self.coordinator.qp_solve_s) if self.coordinator is not None else []

    def held_dofs(self) -> tuple[str, ...]:
        c = self.coordinator
        return c.coord.held_dof_names() if c is not None else ()
