"""The signals that cross the boundary between a controller and whatever drives the LAU.

An agent consumes :class:`SensorFrame` and produces :class:`ActuatorCommand`; it never knows
whether a simulator, a Zenoh link or a hardware bridge is on the other side. Units follow the
thesis: pressure in bar, current in mA, interferometer position in nm, encoder in um.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class SensorFrame:
    """Sensor readings of one LAU at sample ``tick`` (time = tick * Ts)."""

    tick: int
    x_ifm_nm: float          # laser-interferometer reading, nm (quantised, noisy)
    ifm_fault: bool          # True once the interferometer lost counts (over-speed)
    x_enc_um: float          # linear-encoder reading, um (1 um counts)
    p_sensor_bar: float      # pressure-controller sensor reading, bar
    coil_fault: bool = False # current controller reports a coil fault (open circuit)


@dataclass(frozen=True, slots=True)
class ActuatorCommand:
    """Setpoints for one LAU for sample ``tick``: pressure in bar, coil current in mA.

    These are the values the agent asks for; the DACs quantise and clip them.
    """

    tick: int
    pressure_bar: float
    current_ma: float
