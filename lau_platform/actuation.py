"""When a command acts: the actuation delay and the hold command, defined once.

With ``simulation.actuation_delay_ticks = d`` (0 or 1) the command sent at tick k acts on the
plant during [k + d, k + d + 1). Before the first command takes effect (k < d) the actuators
hold what the unit had: :func:`hold_command`, the measured pressure and no coil current.

Two parts of the product need this rule and both take it from here: the runtime, which applies
the command of tick ``k - d`` (:meth:`ActuationDelay.source_tick`), and the agent, whose
actuator models (4.22)-(4.24) must be driven by what the plant applies, not by what it just
sent (:func:`delay_push`).
"""

from __future__ import annotations

import numba
import numpy as np

from lau_platform.params import DELAYS, check_delay
from lau_platform.signals import ActuatorCommand, SensorFrame

__all__ = ["DELAYS", "ActuationDelay", "check_delay", "delay_push", "hold_command"]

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


@numba.njit(cache=True)
def delay_push(slot: np.ndarray, delay_ticks: float, p_bar: float, i_ma: float, u_bar: float,
               load_n: float) -> tuple[float, float, float, float]:
    """The agent's side (compiled): this tick's command record ``(pressure bar, current mA,
    unrounded pressure bar, load N)`` in, what acts during [k, k+1) out. With delay 0 that
    is what was pushed; with delay 1 what was pushed one tick before, kept in ``slot`` (4
    values; on the first tick the hold command's)."""
    if delay_ticks == 0.0:
        return p_bar, i_ma, u_bar, load_n
    acting = (slot[0], slot[1], slot[2], slot[3])
    slot[0], slot[1], slot[2], slot[3] = p_bar, i_ma, u_bar, load_n
    return acting
