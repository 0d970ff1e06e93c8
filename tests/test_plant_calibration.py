"""Pressure disturbance d_p (2.18): statistics and the Fig. 2.16 calibration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lau_platform.config import replace_path
from lau_platform.params import BenchConfig
from lau_platform.rng import child_rng
from lau_platform.scenarios import RunContext
from lau_platform.scenarios.open_loop import constant_pressure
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


def _quasi(bench: BenchConfig) -> BenchConfig:
    # the slow (< 10 Hz) position response allows Ts = 1 ms here; d_p is discretised exactly
    return replace_path(replace_path(bench, "simulation.ts_s", 1e-3), "simulation.substeps", 2)


def test_constant_pressure_variance_is_calibrated_to_fig_2_16(bench: BenchConfig) -> None:
    """Open loop at 0.45 bar for 100 s: position variance about 14e3 nm^2 (Fig. 2.16)."""
    cfg = _quasi(bench)
    res = constant_pressure(RunContext(cfg, "test", 11, 100.0))
    var = res.metrics["position_variance_nm2"]
    assert 9e3 < var < 21e3
    assert 1.8 < res.metrics["mean_position_mm"] < 2.6
    quiet = replace_path(cfg, "pressure_disturbance.enabled", False)
    res0 = constant_pressure(RunContext(quiet, "test", 11, 20.0))
    assert res0.metrics["position_variance_nm2"] < 1.0   # only the interferometer noise left
