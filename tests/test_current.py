"""Exact ZOH of the current controller (sim.current) against (2.19)."""

from __future__ import annotations

import math

import pytest

from lau_platform.params import BenchConfig
from sim.current import current_zoh


def test_current_zoh_is_exact_first_order(bench: BenchConfig) -> None:
    c = current_zoh(bench.current, bench.simulation.ts_s, 2)
    a, b = 26465.29, 24159.045  # (2.19)
    ts = bench.simulation.ts_s
    assert c.phi == pytest.approx(math.exp(-a * ts), rel=1e-12)
    assert c.gamma == pytest.approx(b / a * (1 - math.exp(-a * ts)), rel=1e-12)
    assert c.stage[1][0] == pytest.approx(math.exp(-a * ts / 4), rel=1e-12)
