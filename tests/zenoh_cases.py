"""Configs and waits shared by the tests that open real Zenoh sessions on loopback."""

from __future__ import annotations

import dataclasses
import queue
from pathlib import Path
from typing import Any

import zenoh

from lau_platform.config import replace_path
from lau_platform.params import BenchConfig, ZenohConfig
from lau_platform.platform_params import PlatformConfig
from lau_platform.system import load_config
from lau_platform.transport.node import matched
from tests.conftest import PLATFORM_TOML

#: Tuning of every agent in these tests.
TUNING = "improved"
#: Zenoh lease of the test sessions (ms): a process starved of the CPU for a few seconds on a
#: loaded machine keeps its liveliness token (the default 1 s lease has dropped one and
#: spoilt a bit-for-bit run); a killed process is still seen at once (its socket closes).
LEASE_MS = 10000


def hub_zenoh(zc: ZenohConfig, hub_dir: Path) -> ZenohConfig:
    """``zc`` with the hub on a unix socket in ``hub_dir`` and timeouts generous enough for a
    loaded 2-core machine (:data:`LEASE_MS`)."""
    return dataclasses.replace(zc, listen=(f"unixsock-stream/{hub_dir}/hub.sock",),
                               startup_timeout_s=60.0, lockstep_timeout_ms=5000.0,
                               lease_ms=LEASE_MS)


def bench_on_hub(bench: BenchConfig, hub_dir: Path, delay: int = 0) -> BenchConfig:
    """The bench on the hub in ``hub_dir`` with ``delay`` ticks of actuation delay."""
    cfg = dataclasses.replace(bench, zenoh=hub_zenoh(bench.zenoh, hub_dir))
    return replace_path(cfg, "simulation.actuation_delay_ticks", delay)


def platform_on_hub(hub_dir: Path, delay: int = 0, toml: Path = PLATFORM_TOML
                    ) -> PlatformConfig:
    """The platform of ``toml`` on the hub in ``hub_dir`` with ``delay`` ticks of delay."""
    cfg = load_config(str(toml))
    assert isinstance(cfg, PlatformConfig)
    sim = dataclasses.replace(cfg.simulation, actuation_delay_ticks=delay)
    return dataclasses.replace(cfg, zenoh=hub_zenoh(cfg.zenoh, hub_dir), simulation=sim)


def wait_matching(ent: Any) -> None:
    """Wait until a publisher or querier has a matching peer (at most 30 s per event)."""
    events: queue.SimpleQueue[Any] = queue.SimpleQueue()
    lis = ent.declare_matching_listener(zenoh.handlers.Callback(events.put))
    try:
        while not matched(ent):
            events.get(timeout=30)
    finally:
        lis.undeclare()
