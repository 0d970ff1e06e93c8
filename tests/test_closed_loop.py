"""Closed-loop targets on short runs against sim.plant.LauPlant."""

from __future__ import annotations

import pytest

from lau_platform.scenarios import RunContext
from lau_platform.scenarios import closed_loop as cl


def _run(fn, bench, tuning: str, dur: float):
    return fn(RunContext(bench, "config/thesis_bench.toml", bench.meta.seed, dur,
                         options={"tuning": tuning}))


def test_dca_open_loop_kf_beats_direct(bench) -> None:
    m = _run(cl.run_dca_open_loop, bench, "thesis", 2.0).metrics
    assert m["kf_error_rms_bar"] < 0.5 * m["direct_error_rms_bar"]      # Fig. 3.6


def test_hold_improved_p2p_and_versus_thesis(bench) -> None:
    # 4 s from the operating point, window [1, 4] s (closed_loop.SETTLE_S).
    imp = _run(cl.run_hold, bench, "improved", 4.0).metrics
    th = _run(cl.run_hold, bench, "thesis", 4.0).metrics
    assert imp["ss_error_p2p_nm"] <= 5.0
    assert imp["ss_error_p2p_nm"] <= th["ss_error_p2p_nm"] / 3.0
    assert abs(imp["coil_current_mean_ua"]) <= 5.0
    # Chapter 5: 2.555 mm held by 0.4719 bar = 14.85 N (thesis tuning on the bench).
    assert th["pressure_bar"] == pytest.approx(0.4719, rel=0.01)
    assert th["pneumatic_force_n"] == pytest.approx(14.85, rel=0.01)
    # Held by the pressure: no lift-off in this scenario, the coil only trims.
    assert imp["coil_current_peak_ma"] < 5.0


def test_mm_step_improved_speed_and_overshoot(bench) -> None:
    r = _run(cl.run_mm_step, bench, "improved", 5.0)
    assert r.metrics["max_speed_mm_s"] <= 1.0
    assert r.metrics["overshoot_um"] <= 1.0
    assert abs(r.metrics["ss_error_mean_nm"]) < 5.0
