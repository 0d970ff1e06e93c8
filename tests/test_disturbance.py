"""Pressure disturbance d_p (2.18) of sim.disturbance: statistics and scaling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lau_platform.config import replace_path
from lau_platform.params import BenchConfig
from lau_platform.rng import child_rng
from sim.disturbance import PressureDisturbance


def test_ou_disturbance_has_the_configured_std_and_correlation(bench: BenchConfig) -> None:
    cfg = bench.pressure_disturbance
    ts = 1e-3
    d = PressureDisturbance(cfg, ts, child_rng(5, "dp"))
    n = np.empty(400_000)
    for k in range(n.size):
        n[k] = d.value(cfg.reference_bar)
        d.advance()
    assert np.std(n) == pytest.approx(cfg.std_bar, rel=0.08)
    lag = round(cfg.corr_time_s / ts)
    nc = n - n.mean()
    rho = float(np.dot(nc[:-lag], nc[lag:]) / np.dot(nc, nc))
    assert rho == pytest.approx(math.exp(-1.0), abs=0.08)


def test_disturbance_scales_with_the_setpoint(bench: BenchConfig) -> None:
    cfg = bench.pressure_disturbance
    d = PressureDisturbance(cfg, 1e-4, child_rng(6, "dp"))
    assert d.value(0.0) == 0.0                       # vented: quiet (section 2.2 rest data)
    assert d.value(0.9) == pytest.approx(2.0 * d.value(0.45), rel=1e-12)
    off = PressureDisturbance(replace_path(bench, "pressure_disturbance.enabled", False)
                              .pressure_disturbance, 1e-4, child_rng(6, "dp"))
    assert off.value(0.45) == 0.0


def test_disturbance_follows_its_recursion_over_block_refills(bench: BenchConfig) -> None:
    """The process against (2.18) recomputed from the same seeded stream: the stationary start
    draw, then the draws w_k in blocks of 4096 (three blocks used)."""
    cfg = bench.pressure_disturbance
    ts = 1e-4
    d = PressureDisturbance(cfg, ts, child_rng(7, "dp"))
    ref = child_rng(7, "dp")
    n = float(ref.standard_normal()) * cfg.std_bar
    w = np.concatenate([ref.standard_normal(4096) for _ in range(3)]).tolist()
    phi = math.exp(-ts / cfg.corr_time_s)
    drive = cfg.std_bar * math.sqrt(1.0 - phi * phi)
    for k in range(9000):
        assert d.value(0.3) == 0.3 * (1.0 / cfg.reference_bar) * (cfg.offset_bar + n)
        d.advance()
        n = phi * n + drive * w[k]
