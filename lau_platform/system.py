"""What a configuration describes: N >= 1 actuator units, with or without a coordinator.

This is the one place that decides what kind of system a config is. A bench file
(``config/thesis_bench.toml``, :class:`~lau_platform.params.BenchConfig`) is one LAU with its
own position loop and no coordinator; a platform file (``config/npps100_6d.toml``,
:class:`~lau_platform.platform_params.PlatformConfig`) is N LAUs under one rigid body and a
coordinator that runs every :attr:`System.ratio` agent ticks. Everything downstream (runtime,
transport, programs, scenarios) asks a :class:`System`, never the config's type.

Config files are loaded here too (:func:`load_config`): TOML with its schema chosen by its
tables, or the JSON a parent process wrote for its children, seed override validated.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lau_platform import config as cfglib
from lau_platform.errors import ConfigError, UsageError
from lau_platform.params import BenchConfig, MetaConfig, check_delay
from lau_platform.platform_params import PlatformConfig, resolve_platform_data

#: The repository's config folder: default config paths fall back to it when they are not
#: found relative to the working directory (commands work from any directory).
REPO_CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"


@dataclass(frozen=True)
class UnitSpec:
    """One actuator unit: its id (``unit<i>``, the Zenoh key chunk), kind and parameters."""

    ident: str
    kind: str
    config: BenchConfig


@dataclass(frozen=True)
class System:
    """N >= 1 units and, for a platform, a coordinator (module doc)."""

    config: BenchConfig | PlatformConfig
    units: tuple[UnitSpec, ...]
    coordinated: bool
    ratio: int               # agent ticks per coordinator tick (1 without a coordinator)

    @property
    def n(self) -> int:
        return len(self.units)

    @property
    def unit_ids(self) -> tuple[str, ...]:
        return tuple(u.ident for u in self.units)

    @property
    def platform(self) -> str:
        """The platform name: the Zenoh key prefix ``lau/<platform>/``."""
        return self.config.meta.platform

    @property
    def ts_s(self) -> float:
        return self.config.simulation.ts_s

    @property
    def delay_ticks(self) -> int:
        return self.config.simulation.actuation_delay_ticks

    def record_prefix(self, i: int) -> str:
        """Record-name prefix of unit ``i``: none for a lone unit, ``u<i>_`` on a platform."""
        return f"u{i}_" if self.coordinated else ""

    def unit_index(self, ident: str) -> int:
        """Index of unit ``ident``; UsageError naming the valid ids otherwise."""
        ids = self.unit_ids
        if ident not in ids:
            raise UsageError(f"--unit: expected one of {', '.join(ids)}, got {ident!r}")
        return ids.index(ident)


def coordinator_ratio(cfg: PlatformConfig) -> int:
    """Agent ticks per coordinator tick; the coordinator period must be a multiple of Ts."""
    ratio_f = 1.0 / (cfg.coordinator.rate_hz * cfg.simulation.ts_s)
    ratio = round(ratio_f)
    if ratio < 1 or abs(ratio - ratio_f) > 1e-9 * ratio_f:
        raise ConfigError("coordinator.rate_hz", "a rate whose period is a whole number of "
                          f"samples of {cfg.simulation.ts_s:g} s", cfg.coordinator.rate_hz)
    return ratio


def system_of(cfg: BenchConfig | PlatformConfig) -> System:
    """The :class:`System` a validated config describes (module doc)."""
    check_delay(cfg.simulation.actuation_delay_ticks)
    if isinstance(cfg, PlatformConfig):
        units = tuple(UnitSpec(f"unit{i}", "lau", cfg.unit_bench_config(i))
                      for i in range(cfg.n_units))
        return System(cfg, units, coordinated=True, ratio=coordinator_ratio(cfg))
    return System(cfg, (UnitSpec("unit0", "lau", cfg),), coordinated=False, ratio=1)


# ----------------------------------------------------------------------------- loading
def resolve_config_path(path: str) -> str:
    """``path`` if it exists; else, for a relative ``config/...`` path, the repository's copy."""
    p = Path(path)
    if p.exists() or p.is_absolute():
        return path
    candidate = REPO_CONFIG_DIR / (p.relative_to("config") if p.parts[:1] == ("config",) else p)
    return str(candidate) if candidate.exists() else path


def is_platform_data(data: Mapping[str, Any]) -> bool:
    """Raw config data (TOML or JSON) of a platform: it has a ``[units]`` or ``[platform]``
    table. The one rule for choosing the schema of a config file."""
    return "units" in data or "platform" in data


def override_seed(conf: Any, seed: int | None) -> Any:
    """``conf`` with ``meta.seed`` replaced, validated against the field's own range."""
    if seed is None:
        return conf
    meta = {f.name: f.metadata for f in dataclasses.fields(MetaConfig)}["seed"]
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise UsageError(f"--seed: expected an integer, got {seed!r}")
    try:
        cfglib.check_range("--seed", float(seed), meta, None)
    except ConfigError as exc:
        raise UsageError(f"--seed: expected an integer in [{meta['lo']:.0f}, "
                         f"{int(meta['hi'])}], got {seed}") from exc
    return cfglib.replace_path(conf, "meta.seed", seed)


def load_config(path: str, seed: int | None = None) -> BenchConfig | PlatformConfig:
    """Load and validate a config file: TOML (schema by its tables, platform files with their
    bench file resolved) or the exact JSON a parent process wrote (:func:`write_config_json`).
    """
    path = resolve_config_path(path)
    if path.endswith(".json"):
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError("<file>", "a readable JSON config file",
                              f"{path} ({exc.strerror})") from exc
        except ValueError as exc:
            raise ConfigError("<file>", "a JSON config", f"{path} ({exc})") from exc
        if not isinstance(data, dict):
            raise ConfigError("<file>", "a JSON object", type(data).__name__, path)
    else:
        data = cfglib.read_toml(path)
        if is_platform_data(data):
            data = resolve_platform_data(data, path)
    schema: type[BenchConfig] | type[PlatformConfig] = (
        PlatformConfig if is_platform_data(data) else BenchConfig)
    return override_seed(cfglib.build(schema, data, source=path), seed)


def write_config_json(cfg: BenchConfig | PlatformConfig, directory: str | Path) -> Path:
    """The exact config (after every override) as JSON, for child processes."""
    path = Path(directory) / "config.json"
    path.write_text(json.dumps(cfglib.to_dict(cfg)))
    return path
