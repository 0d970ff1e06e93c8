from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from lau_platform.config import load
from lau_platform.params import BenchConfig
from lau_platform.platform_params import PlatformConfig
from lau_platform.system import load_config

ROOT = Path(__file__).resolve().parent.parent
BENCH_TOML = ROOT / "config" / "thesis_bench.toml"
#: The 3-unit and the 4-unit platform.
PLATFORM_TOML = ROOT / "config" / "npps100_6d.toml"
PLATFORM4_TOML = ROOT / "config" / "npps100_4unit.toml"


@pytest.fixture(scope="session")
def bench() -> BenchConfig:
    return load(BenchConfig, BENCH_TOML)


@pytest.fixture(scope="session")
def cfg3() -> PlatformConfig:
    cfg = load_config(str(PLATFORM_TOML))
    assert isinstance(cfg, PlatformConfig)
    return cfg


@pytest.fixture
def hub_dir() -> Iterator[Path]:
    """A fresh private directory for the unix socket of a Zenoh hub (parallel runs cannot
    collide)."""
    with tempfile.TemporaryDirectory(prefix="lz", dir="/tmp") as d:
        yield Path(d)
