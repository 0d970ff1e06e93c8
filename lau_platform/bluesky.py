"""ophyd-async devices for bluesky plans: the axes of a running stage, movable and readable.

Needs the ``bluesky`` extra (``pip install -e ".[bluesky]"``: ophyd-async, bluesky). Built on
:mod:`lau_platform.client`::

    from bluesky import RunEngine
    from bluesky.plans import scan
    from ophyd_async.plan_stubs import ensure_connected
    from lau_platform.bluesky import StageDevice
    from lau_platform.client import connect

    with connect("config/npps100_6d.toml") as stage:
        dev = StageDevice(stage, name="npps100")
        RE = RunEngine()
        RE(ensure_connected(dev))
        RE(scan([dev], dev.z, 0.30e-3, 0.32e-3, 3))

A :class:`StageDevice` has one :class:`StageAxis` per axis of the stage (``z``, ``rx``, ``ry``
on a platform; ``unit0`` on the bench), named ``<device>-<axis>``. ``set`` moves that axis
(the others keep their target) and completes once the stage is on target
(:class:`~lau_platform.client.OnTarget`); ``read`` gives the position measured after the call
(the stage's own frames, never a cached value); ``stop`` holds where the stage is.
"""

from __future__ import annotations

import asyncio

from bluesky.protocols import Location
from ophyd_async.core import (
    AsyncStatus,
    StandardReadable,
    soft_signal_r_and_setter,
    soft_signal_rw,
)
from ophyd_async.core import StandardReadableFormat as Format

from lau_platform.client import Stage

#: Wall-clock seconds a ``set`` may take (move acknowledged, then on target): a move of a few
#: mm from the O-rings takes seconds of system time, and a simulator may run slower than that.
DEFAULT_SET_TIMEOUT_S = 300.0
_ANGLES = ("rx", "ry")


class StageAxis(StandardReadable):
    """One axis of a running stage (module doc): ``readback`` in SI units (hinted, read
    uncached), ``setpoint`` the last target set here."""

    def __init__(self, stage: Stage, axis: str, *, timeout: float = DEFAULT_SET_TIMEOUT_S,
                 name: str = "") -> None:
        self._stage = stage
        self._axis = axis
        self._index = stage.axes.index(axis)
        self._timeout = timeout
        units = "rad" if axis in _ANGLES else "m"
        with self.add_children_as_readables(Format.HINTED_UNCACHED_SIGNAL):
            self.readback, _ = soft_signal_r_and_setter(float, units=units,
                                                        getter=self._measure)
        target = stage.target
        self.setpoint = soft_signal_rw(float, 0.0 if target is None else target[self._index],
                                       units=units)
        super().__init__(name=name)

    def set_name(self, name: str, *, child_name_separator: str | None = None) -> None:
        super().set_name(name, child_name_separator=child_name_separator)
        # the readback carries the axis's own name in documents, as a motor's does
        self.readback.set_name(name)

    async def _measure(self) -> float:
        position = await asyncio.to_thread(self._stage.position)
        return position[self._index]

    def _move_and_wait(self, value: float) -> None:
        self._stage.move(**{self._axis: value})
        self._stage.wait_on_target(timeout=self._timeout)

    @AsyncStatus.wrap
    async def set(self, value: float) -> None:
        """Move this axis to ``value`` (SI units) and wait on target; the status fails with
        the client's error (MoveRefused, StageTimeout, StageFault, NotConnected)."""
        await asyncio.to_thread(self._move_and_wait, float(value))
        await self.setpoint.set(float(value))

    async def locate(self) -> Location[float]:
        setpoint, readback = await asyncio.gather(self.setpoint.get_value(),
                                                  self.readback.get_value())
        return Location(setpoint=setpoint, readback=readback)

    async def stop(self, success: bool = True) -> None:
        """Hold where the stage is now (:meth:`lau_platform.client.Stage.stop`)."""
        await asyncio.to_thread(self._stage.stop)


class StageDevice(StandardReadable):
    """Every axis of a running stage as a :class:`StageAxis` child named after the axis;
    reading the device reads every axis."""

    def __init__(self, stage: Stage, *, timeout: float = DEFAULT_SET_TIMEOUT_S,
                 name: str = "") -> None:
        self.axes: dict[str, StageAxis] = {}
        with self.add_children_as_readables():
            for axis in stage.axes:
                child = StageAxis(stage, axis, timeout=timeout)
                setattr(self, axis, child)
                self.axes[axis] = child
        super().__init__(name=name)


__all__ = ["StageAxis", "StageDevice"]
