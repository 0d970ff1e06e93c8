"""When a command acts: the actuation delay and the hold command, defined once.

With ``simulation.actuation_delay_ticks = d`` (0 or 1) the command sent at tick k acts on the
plant during [k + d, k + d + 1). Before the first command takes effect (k < d) the actuators
hold what the unit had: :func:`hold_command`, the measured pressure and no coil current.

Two parts of the product need this rule and both take it from here: the runtime, which applies
the command of tick ``k - d`` (:meth:`ActuationDelay.source_tick`), and the agent, whose
actuator models (4.22)-(4.24) must be driven by what the plant applies, not by what it just
sent (:class:`DelayLine`).
"""

from __future__ import annotations

from typing import Generic, TypeVar

from lau_platform.errors import ConfigError
from lau_platform.signals import ActuatorCommand, SensorFrame

#: Delays the runtime and the agent implement (ticks).
DELAYS = (0, 1)

T = TypeVar("T")


def check_delay(delay_ticks: int) -> int:
    """``delay_ticks`` if it is one of :data:`DELAYS`, else a ConfigError naming the key."""
    if delay_ticks not in DELAYS:
        raise ConfigError("simulation.actuation_delay_ticks", "0 or 1 ticks", delay_ticks)
    return delay_ticks


def hold_command(frame: SensorFrame) -> ActuatorCommand:
    """The command in force before a unit's first one acts: measured pressure, no current."""
    return ActuatorCommand(frame.tick, frame.p_sensor_bar, 0.0)


class ActuationDelay:
    """The runtime's side: which tick's command acts during [k, k+1)."""

    __slots__ = ("ticks",)

    def __init__(self, delay_ticks: int) -> None:
        self.ticks = check_delay(delay_ticks)

    def source_tick(self, k: int) -> int | None:
        """The tick whose command acts during [k, k+1), or None: the hold command acts."""
        src = k - self.ticks
        return src if src >= 0 else None


class DelayLine(Generic[T]):
    """The agent's side: a FIFO of ``delay`` slots; :meth:`push` returns what acts now.

    With delay 0 it returns what was pushed; with delay 1 what was pushed one tick before
    (``initial`` on the first tick: the values of the hold command).
    """

    __slots__ = ("_slot", "ticks")

    def __init__(self, delay_ticks: int, initial: T) -> None:
        self.ticks = check_delay(delay_ticks)
        self._slot = initial

    def reset(self, initial: T) -> None:
        self._slot = initial

    def push(self, sent: T) -> T:
        if self.ticks == 0:
            return sent
        acting, self._slot = self._slot, sent
        return acting

    @property
    def acting(self) -> T:
        """With delay 1: what acts during this tick, before :meth:`push` (the slot)."""
        return self._slot
