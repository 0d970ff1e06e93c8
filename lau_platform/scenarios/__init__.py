"""Scenario registry: named experiments that produce a record and a dict of metrics.

Each scenario module registers itself with :func:`scenario`; ``lau-platform scenarios`` lists
them and ``lau-platform run NAME`` runs one. Metrics are documented in ``docs/metrics.md``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from lau_platform.errors import UsageError
from lau_platform.records import Record

#: Modules that define scenarios; imported on first use of the registry.
SCENARIO_MODULES = ("lau_platform.scenarios.open_loop", "lau_platform.scenarios.closed_loop",
                    "lau_platform.scenarios.platform")


@dataclass(frozen=True)
class RunContext:
    """What a scenario needs to run: validated config, seed, duration and options."""

    config: Any
    config_path: str
    seed: int
    duration_s: float
    progress: bool = False
    options: dict[str, Any] = field(default_factory=dict)


@dataclass
class ScenarioResult:
    """Outcome of a scenario: its record and its metrics (name -> number, unit in docs)."""

    record: Record
    metrics: dict[str, Any]
    notes: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ScenarioSpec:
    name: str
    summary: str
    default_duration_s: float
    run: Callable[[RunContext], ScenarioResult]
    default_config: str = "config/thesis_bench.toml"


_REGISTRY: dict[str, ScenarioSpec] = {}
_loaded = False


def scenario(
    name: str, summary: str, default_duration_s: float,
    default_config: str = "config/thesis_bench.toml",
) -> Callable[[Callable[[RunContext], ScenarioResult]], Callable[[RunContext], ScenarioResult]]:
    """Decorator registering a scenario function under ``name``."""

    def deco(fn: Callable[[RunContext], ScenarioResult]) -> Callable[[RunContext], ScenarioResult]:
        _REGISTRY[name] = ScenarioSpec(name, summary, default_duration_s, fn, default_config)
        return fn

    return deco


def progress_bar(ctx: RunContext, total: int, desc: str) -> Any:
    """A tqdm bar over ``total`` ticks, shown only when ``ctx.progress`` (a terminal)."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="tick", disable=not ctx.progress, leave=False,
                mininterval=0.5)


def require_bench(ctx: RunContext, what: str) -> Any:
    """The context's config if it is a single-LAU bench config, else a one-line UsageError."""
    from lau_platform.params import BenchConfig

    if not isinstance(ctx.config, BenchConfig):
        raise UsageError(f"{what} need a single-LAU bench config (e.g. config/thesis_bench.toml),"
                         f" got a {type(ctx.config).__name__} from {ctx.config_path}")
    return ctx.config


def _load() -> None:
    global _loaded
    if not _loaded:
        for mod in SCENARIO_MODULES:
            importlib.import_module(mod)
        _loaded = True


def all_scenarios() -> list[ScenarioSpec]:
    _load()
    return [_REGISTRY[k] for k in sorted(_REGISTRY)]


def get(name: str) -> ScenarioSpec:
    _load()
    try:
        return _REGISTRY[name]
    except KeyError as exc:
        raise UsageError(
            f"unknown scenario {name!r}; expected one of: " + ", ".join(sorted(_REGISTRY))
        ) from exc
