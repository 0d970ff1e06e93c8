"""The runtime: one lockstep loop for N >= 1 units, and the hosts of agents and coordinator.

:func:`~lau_platform.runtime.lockstep.run` is the loop; :class:`InProcessLink` runs the
controllers in this process, :mod:`lau_platform.transport.zenoh_link` behind Zenoh.

The loop's names are loaded on first use (PEP 562): an agent or coordinator process imports
:mod:`lau_platform.runtime.hosts` only, and so does not import the simulator and the compiled
loop that :mod:`~lau_platform.runtime.lockstep` needs (about 0.25 s of every process start).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from lau_platform.runtime.lockstep import (
        Controls,
        InProcessLink,
        Link,
        RunResult,
        SimPlant,
        record_schema,
        run,
    )

__all__ = ["Controls", "InProcessLink", "Link", "RunResult", "SimPlant", "record_schema", "run"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from lau_platform.runtime import lockstep
        return getattr(lockstep, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
