from __future__ import annotations

from pathlib import Path

import pytest

from lau_platform.config import load
from lau_platform.params import BenchConfig

ROOT = Path(__file__).resolve().parent.parent
BENCH_TOML = ROOT / "config" / "thesis_bench.toml"


@pytest.fixture(scope="session")
def bench() -> BenchConfig:
    return load(BenchConfig, BENCH_TOML)
