"""The agent and the coordinator as the runtime drives them, in one process or behind Zenoh.

:class:`AgentHost` wraps one unit's agent with what the runtime adds around its ``tick``: which
coordinator force command is in force at tick k, the floating start, the unit's report to the
coordinator and the signal log. :class:`CoordinatorHost` wraps the coordinator with the
floating start and its row log. The in-process link (:mod:`lau_platform.runtime.lockstep`) and
the Zenoh processes (:mod:`lau_platform.transport.agent_node`, ``coordinator_node``) both run
these objects, so the order of operations, and with it the record, is the same bit for bit.

Timing on a platform (``ratio`` agent ticks per coordinator tick): the coordinator's tick c
(c a multiple of ``ratio``) uses the pose at c and every unit's report after its agent tick c;
its force commands act from agent tick c + 1 on (:func:`force_tick_for`).
"""

from __future__ import annotations

import operator
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from agents.coordinator import Coordinator, UnitReport
from lau_platform.errors import UsageError
from lau_platform.signals import ActuatorCommand, Schema, SensorFrame, coordinator_signals

#: Force commands an agent keeps for coordinator ticks it has not reached yet: the next one
#: and one spare (a fast coordinator may be one tick ahead); older or further ones are dropped.
MAX_PENDING_FORCES = 2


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


@dataclass(frozen=True, slots=True)
class Report:
    """A unit's report of coordinator tick ``tick``: the estimates the coordinator uses, and
    (tick 0 of a floating start) the force the unit delivered when the coordinator took over."""

    tick: int
    unit: UnitReport
    f_start_n: float = 0.0


def force_tick_for(k: int, ratio: int) -> int:
    """Coordinator tick whose force command acts at agent tick ``k`` (-1: the initial one)."""
    return -1 if k == 0 else ((k - 1) // ratio) * ratio


class SignalLog:
    """Per-tick rows of a schema in one flat float64 buffer, started and taken on request."""

    def __init__(self, schema: Schema) -> None:
        self.schema = schema
        self._rows: array[float] | None = None
        self.first = 0

    @property
    def active(self) -> bool:
        return self._rows is not None

    def start(self, first: int) -> None:
        """Log from row ``first`` (tick or coordinator-tick count) on."""
        self._rows = array("d")
        self.first = first

    def append(self, values: Sequence[float]) -> None:
        if self._rows is not None:
            self._rows.extend(values)

    def append_at(self, row: int, values: Sequence[float]) -> None:
        """Log ``values`` as row ``row``; rows skipped since the last one (a lost frame) repeat
        the last values, as a sample-and-hold would."""
        rows = self._rows
        if rows is None:
            return
        width = len(self.schema)
        missing = row - self.first - len(rows) // width
        if missing > 0 and rows:
            rows.extend(rows[-width:] * missing)
        rows.extend(values)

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
                 floating_start: bool = False) -> None:
        self.agent = agent
        self.unit = agent.unit
        self.ratio = ratio                  # None: no coordinator (the position loop)
        self.floating_start = floating_start
        self.log = SignalLog(logged)
        # ``logged`` is ``signals`` or a subset of it (a platform records fewer per unit)
        self._pick: Callable[[tuple[float, ...]], tuple[float, ...]] | None = None
        if logged.names != signals.names:
            self._pick = operator.itemgetter(*[signals.index(n) for n in logged.names])
        self.f_start_n = 0.0
        self.force_n = 0.0
        self.force_tick = -1                # coordinator tick of the command in force
        self._forces: dict[int, float] = {}
        self.last_tick = -1
        if ratio is not None:
            agent.set_platform_command_n(0.0)

    @property
    def coordinated(self) -> bool:
        return self.ratio is not None

    # --- force commands ----------------------------------------------------------------
    def offer_force(self, c_tick: int, f_n: float) -> None:
        """The coordinator's force command of its tick ``c_tick`` (kept until it acts)."""
        self._forces[c_tick] = f_n
        if len(self._forces) > MAX_PENDING_FORCES:
            del self._forces[min(self._forces)]

    def force_ready(self, k: int) -> bool:
        """Install the force command that acts at tick ``k`` if it is here (always True
        without a coordinator); False while it is still missing."""
        if self.ratio is None:
            return True
        need = force_tick_for(k, self.ratio)
        if need <= self.force_tick:
            return True
        f = self._forces.get(need)
        if f is None:
            return False
        self._install(need, f)
        return True

    def keep_last_force(self, k: int) -> None:
        """The command for tick ``k`` did not come in time: tick with the one in force."""
        if self.ratio is not None:
            self._install(force_tick_for(k, self.ratio), self.force_n)

    def _install(self, c_tick: int, f_n: float) -> None:
        for t in [t for t in self._forces if t <= c_tick]:
            del self._forces[t]
        self.force_tick = c_tick
        self.force_n = f_n
        self.agent.set_platform_command_n(f_n)

    # --- the tick ----------------------------------------------------------------------
    def tick(self, frame: SensorFrame) -> tuple[ActuatorCommand, Report | None]:
        """Run the agent on ``frame``; returns its command and, on a coordinator tick, the
        report the coordinator needs (module doc)."""
        agent = self.agent
        if self.floating_start and frame.tick == 0:
            self.f_start_n = self.force_n = agent.platform_force_from_frame_n(frame)
            agent.set_platform_command_n(self.force_n)
        cmd = agent.tick(frame)
        self.last_tick = frame.tick
        if self.log.active:
            values = agent.signal_values()
            self.log.append_at(frame.tick, values if self._pick is None else self._pick(values))
        if self.ratio is None or frame.tick % self.ratio:
            return cmd, None
        x, v, f_d, fault = agent.report()
        return cmd, Report(frame.tick, UnitReport(x, v, f_d, fault), self.f_start_n)


class CoordinatorHost:
    """The coordinator in the runtime (module doc): floating start and the row log."""

    def __init__(self, coordinator: Coordinator, ts_s: float, ratio: int,
                 floating_start: bool = False) -> None:
        self.coord = coordinator
        self.ts_s = ts_s                     # agent sample time: row times are c * ts_s
        self.ratio = ratio
        self.floating_start = floating_start
        self.schema = coordinator_signals(coordinator.n)
        self.log = SignalLog(self.schema)
        self.qp_solve_s: array[float] = array("d")   # of the logged ticks (wall clock)
        self.last_solve_time_s = 0.0
        self.ticks = 0

    def tick(self, c_tick: int, pose: Sequence[float], reports: Sequence[Report]) -> np.ndarray:
        """One coordinator tick: unit force commands (N) from the pose and the reports."""
        if len(reports) != self.coord.n:
            raise UsageError(f"coordinator: expected {self.coord.n} reports, got {len(reports)}")
        if self.floating_start and self.ticks == 0:
            self.coord.bumpless_start([r.f_start_n for r in reports])
        out = self.coord.tick(pose, [r.unit for r in reports])
        self.ticks += 1
        res = out.allocation
        self.last_solve_time_s = res.solve_time_s
        if self.log.active:
            self.log.append((c_tick * self.ts_s, *pose, *out.reference, *out.tau_c,
                             *res.unallocated, *out.f_cmd, *res.saturated.astype(float),
                             *(float(b) for b in out.integrating),
                             *self.coord.in_service.astype(float)))
            self.qp_solve_s.append(res.solve_time_s)
        return out.f_cmd

    def start_log(self) -> None:
        self.log.start(self.ticks)
        self.qp_solve_s = array("d")
