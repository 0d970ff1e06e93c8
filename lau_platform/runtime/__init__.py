"""The runtime: one lockstep loop for N >= 1 units, and the hosts of agents and coordinator.

:func:`~lau_platform.runtime.lockstep.run` is the loop; :class:`InProcessLink` runs the
controllers in this process, :mod:`lau_platform.transport.zenoh_link` behind Zenoh.
"""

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
