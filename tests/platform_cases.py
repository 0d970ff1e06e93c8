"""Platform runs shared by the platform tests: a floating start and one in-process run."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from types import SimpleNamespace
from typing import Any

from lau_platform.platform_params import PlatformConfig
from lau_platform.records import Record
from lau_platform.runtime import Controls, InProcessLink, RunResult, run
from lau_platform.system import system_of
from sim.platform_plant import PlatformPlant


def floating(cfg: PlatformConfig, z_mm: float = 2.5) -> PlatformConfig:
    """``cfg`` starting floating at ``z_mm`` (pre-filled chambers) instead of on the O-rings."""
    return dataclasses.replace(cfg, units=dataclasses.replace(cfg.units, x0_mm=z_mm))


def run_in_process(cfg: PlatformConfig, seconds: float,
                   schedule: Mapping[int, Callable[[Controls], Any]] | None = None,
                   target: tuple[float, float, float] = (2.5e-3, 0.0, 0.0)
                   ) -> tuple[Record, SimpleNamespace, RunResult]:
    """The platform in one process: record, its parts (agents, plant, coordinator), result."""
    system = system_of(cfg)
    link = InProcessLink(system, "improved")
    plant = PlatformPlant(cfg)
    rec = Record("test", cfg.meta.seed, {})
    result = run(system, plant, link, round(seconds / cfg.simulation.ts_s), rec,
                 setup=lambda c: c.coordinator.set_target(*target), schedule=schedule)
    assert link.coordinator is not None
    parts = SimpleNamespace(agents=[h.agent for h in link.hosts], plant=plant,
                            coordinator=link.coordinator.coord)
    return rec, parts, result
