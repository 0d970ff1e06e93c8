"""Kinds of actuator unit the runtime can host, and how a system's hosts are built.

A kind names the controller a unit runs and the signals that controller produces; the runtime
and the transport treat every unit through :class:`~lau_platform.runtime.hosts.AgentHost` and
never look at the kind otherwise. The LAU is the one kind today.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from agents.coordinator import Coordinator
from agents.lau_agent import TUNINGS, LauAgent
from lau_platform.errors import UsageError
from lau_platform.platform_params import PlatformConfig
from lau_platform.runtime.hosts import AgentHost, CoordinatorHost, UnitAgent, UnitRules
from lau_platform.signals import AGENT_SIGNALS, Schema
from lau_platform.system import System, UnitSpec


@dataclass(frozen=True)
class UnitKind:
    """One kind of unit: its controller and the per-tick signals that controller logs."""

    name: str
    signals: Schema
    make_agent: Callable[[UnitSpec, str], UnitAgent]

    def recorded(self, coordinated: bool) -> Schema:
        """The signals a record keeps per unit: all of them for a lone unit, the ones marked
        ``platform`` on a platform (its records hold N units at 10 kHz)."""
        return self.signals.where(lambda s: s.platform) if coordinated else self.signals


def _lau_agent(spec: UnitSpec, tuning: str) -> UnitAgent:
    return LauAgent(spec.config, tuning=tuning, unit=spec.ident)


KINDS: dict[str, UnitKind] = {"lau": UnitKind("lau", AGENT_SIGNALS, _lau_agent)}


def check_tuning(tuning: str) -> str:
    if tuning not in TUNINGS:
        raise UsageError(f"--tuning: expected one of {', '.join(TUNINGS)}, got {tuning!r}")
    return tuning


def agent_host(system: System, i: int, tuning: str) -> AgentHost:
    """The host of unit ``i``'s agent (tuning ``thesis`` or ``improved``)."""
    spec = system.units[i]
    kind = KINDS[spec.kind]
    agent = kind.make_agent(spec, check_tuning(tuning))
    return AgentHost(agent, kind.signals, kind.recorded(system.coordinated),
                     system.ratio if system.coordinated else None, UnitRules.of(spec.config))


def coordinator_host(system: System) -> CoordinatorHost:
    """The host of the system's coordinator; UsageError for a system without one."""
    cfg = system.config
    if not system.coordinated or not isinstance(cfg, PlatformConfig):
        raise UsageError("coordinator: expected a platform config (with [units] and "
                         "[coordinator]), got a single-unit config")
    return CoordinatorHost(Coordinator(cfg), system.ts_s, system.ratio)
