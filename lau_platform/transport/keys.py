"""The one place that builds Zenoh key expressions (layout: docs/protocol.md).

Layout, designed so that an access-control policy can grant each process exactly the keys it
may write (a later issue enforces it)::

    lau/<platform>/sensor                  simulator/bridge -> agents  binary SENSOR frames
                                                                       (every unit, one per tick)
    lau/<platform>/unit/<unit>/actuator    agent -> simulator/bridge   binary ACTUATOR frames
    lau/<platform>/unit/<unit>/estimate    agent -> anyone             binary ESTIMATE frames
    lau/<platform>/unit/<unit>/setpoint    anyone -> agent (query)     JSON request / reply
    lau/<platform>/unit/<unit>/force       coordinator -> agent        binary FORCE frames
    lau/<platform>/unit/<unit>/report      agent -> coordinator        binary REPORT frames
    lau/<platform>/pose                    simulator/bridge -> coord.  binary POSE frames
    lau/<platform>/move                    anyone -> coordinator (query) JSON pose request
    lau/<platform>/proc/<role>/<id>/telemetry   queryable, JSON reply
    lau/<platform>/proc/<role>/<id>/alive       liveliness token
    lau/<platform>/proc/<role>/<id>/log         queryable: the process's per-tick signal log

Writers per key: the simulator writes ``sensor`` and ``pose`` (every agent reads ``sensor`` and
takes its own unit's entry); the agent of unit U writes only ``unit/U/actuator``,
``unit/U/estimate`` and ``unit/U/report``; only the coordinator writes ``unit/*/force`` (and
answers ``move``); each process replies only under its own ``proc/<role>/<id>/``.
"""

from __future__ import annotations

from dataclasses import dataclass

from lau_platform.errors import UsageError
from lau_platform.params import KEY_CHUNK_RE

ROOT = "lau"
#: Process id of the (one) coordinator of a platform.
COORDINATOR_ID = "coord"
#: Roles of processes; part of the telemetry/liveliness keys.
ROLES = ("sim", "agent", "coordinator")


#: Liveliness selector of every process of every platform on an endpoint (how a client finds
#: the platform running there).
ALL_PLATFORMS_ALIVE = f"{ROOT}/*/proc/**/alive"


def platform_of(key: str) -> str | None:
    """The platform of a key ``lau/<platform>/...``, None for any other key."""
    parts = key.split("/")
    return parts[1] if len(parts) > 2 and parts[0] == ROOT else None


def check_chunk(what: str, value: str) -> str:
    """Validate one key chunk (platform, unit or process id): no '/', '*', '$', '?', '#'."""
    if not isinstance(value, str) or not KEY_CHUNK_RE.match(value):
        raise UsageError(
            f"{what}: expected 1-32 characters of A-Z a-z 0-9 _ -, got {value!r}"
        )
    return value


@dataclass(frozen=True)
class Keys:
    """Key expressions of one platform (``lau/<platform>/...``)."""

    platform: str

    def __post_init__(self) -> None:
        check_chunk("platform", self.platform)

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.platform}"

    # --- per unit ---------------------------------------------------------------------------
    def unit(self, unit: str) -> str:
        return f"{self.prefix}/unit/{check_chunk('unit', unit)}"

    def actuator(self, unit: str) -> str:
        """ACTUATOR frames, agent -> simulator (or hardware bridge)."""
        return f"{self.unit(unit)}/actuator"

    def estimate(self, unit: str) -> str:
        """ESTIMATE frames, agent -> anyone (recorder, coordinator, monitors)."""
        return f"{self.unit(unit)}/estimate"

    def setpoint(self, unit: str) -> str:
        """Setpoint queryable of the agent (JSON request, JSON reply)."""
        return f"{self.unit(unit)}/setpoint"

    def force(self, unit: str) -> str:
        """FORCE frames coordinator -> agent (platform mode)."""
        return f"{self.unit(unit)}/force"

    def report(self, unit: str) -> str:
        """REPORT frames agent -> coordinator (x_hat, v_hat, F_d_hat, fault) per coord. tick."""
        return f"{self.unit(unit)}/report"

    # --- platform ---------------------------------------------------------------------------
    @property
    def sensor(self) -> str:
        """SENSOR frames (every unit's readings of a tick), simulator (or hardware bridge) ->
        every agent."""
        return f"{self.prefix}/sensor"

    @property
    def pose(self) -> str:
        """POSE frames (triple-beam interferometer) simulator/bridge -> coordinator."""
        return f"{self.prefix}/pose"

    @property
    def move(self) -> str:
        """Pose-setpoint queryable of the coordinator (JSON request, JSON reply)."""
        return f"{self.prefix}/move"

    # --- per process ------------------------------------------------------------------------
    def proc(self, role: str, ident: str) -> str:
        if role not in ROLES:
            raise UsageError(f"role: expected one of {', '.join(ROLES)}, got {role!r}")
        return f"{self.prefix}/proc/{role}/{check_chunk('process id', ident)}"

    def telemetry(self, role: str, ident: str) -> str:
        """Telemetry queryable of one process."""
        return f"{self.proc(role, ident)}/telemetry"

    def signal_log(self, role: str, ident: str) -> str:
        """Signal-log queryable of one process (start / fetch; binary LOG replies)."""
        return f"{self.proc(role, ident)}/log"

    def alive(self, role: str, ident: str) -> str:
        """Liveliness token of one process."""
        return f"{self.proc(role, ident)}/alive"

    # --- selectors --------------------------------------------------------------------------
    @property
    def all_telemetry(self) -> str:
        """Selector answered by every process of the platform."""
        return f"{self.prefix}/**/telemetry"

    @property
    def all_alive(self) -> str:
        """Liveliness selector of every process of the platform."""
        return f"{self.prefix}/proc/**/alive"

    def parse_alive(self, key: str) -> tuple[str, str] | None:
        """``(role, id)`` of a liveliness key of this platform, or None if it is not one."""
        parts = key.split("/")
        # lau/<platform>/proc/<role>/<id>/alive
        if (len(parts) == 6 and parts[0] == ROOT and parts[1] == self.platform
                and parts[2] == "proc" and parts[5] == "alive"):
            return parts[3], parts[4]
        return None
