"""Platform scenarios (lau_platform.scenarios.platform) on short runs.

The long targets (60 s hold) are in docs/platform.md.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from lau_platform.platform_params import PlatformConfig
from lau_platform.scenarios import RunContext, get
from tests.conftest import PLATFORM_TOML
from tests.platform_cases import run_in_process


def _scenario(name: str, cfg: PlatformConfig, seconds: float):
    ctx = RunContext(config=cfg, config_path=str(PLATFORM_TOML), seed=cfg.meta.seed,
                     duration_s=seconds)
    return get(name).run(ctx)


def test_lift_from_rest_keeps_every_unit_under_1_mm_s(cfg3: PlatformConfig) -> None:
    # a short lift (0.4 mm) through the same lift-off as platform-lift
    rec, _, _ = run_in_process(cfg3, 2.2, target=(0.4e-3, 0.0, 0.0))
    speed = max(np.max(np.abs(rec[f"u{i}_v_true_mm_s"])) for i in range(3))
    assert speed <= 1.0
    assert abs(rec["z_true_nm"][-1] - 0.4e6) < 1000.0  # within 1 um at the end
    i_peak = max(np.max(np.abs(rec[f"u{i}_i_true_ma"])) for i in range(3))
    assert i_peak < 0.5 * 1330.0  # the coil stays well inside its range at lift-off


def test_platform_hold_short_run_meets_the_targets(cfg3: PlatformConfig) -> None:
    res = _scenario("platform-hold", cfg3, 1.5)
    m = res.metrics
    assert m["z_ss_p2p_nm"] <= 10.0                       # target (NPS6D100: < 10 nm)
    assert m["rx_ss_p2p_nrad"] <= 100.0 and m["ry_ss_p2p_nrad"] <= 100.0
    assert m["alloc_residual_max_n"] <= 1e-6 and m["alloc_saturated_fraction"] == 0.0
    assert m["qp_solve_p50_us"] <= 50.0 * 4  # wall clock on a shared machine: loose bound
    assert len(m["unit_coil_current_mean_ua"]) == 3 and len(m["unit_pressure_bar"]) == 3
    assert all(0.3 < p < 0.6 for p in m["unit_pressure_bar"])
    assert "qp_solve_s" not in res.record.signals  # wall-clock data stays out of the record
    # the pose speed from the triple beam beats the units' EKF speeds (docs/platform.md)
    units = dataclasses.replace(cfg3, coordinator=dataclasses.replace(
        cfg3.coordinator, speed_source="units"))
    m_units = _scenario("platform-hold", units, 1.5).metrics
    assert m_units["z_ss_p2p_nm"] <= 10.0
    assert m["z_ss_std_nm"] < 0.5 * m_units["z_ss_std_nm"]
    assert m["rx_ss_std_nrad"] < 0.5 * m_units["rx_ss_std_nrad"]


def test_unit_out_removes_the_column_in_one_tick_and_holds_z(cfg3: PlatformConfig) -> None:
    res = _scenario("platform-unit-out", cfg3, 1.5)  # fault at 0.9 s
    m = res.metrics
    assert m["column_removed_after_s"] <= 1.0 / cfg3.coordinator.rate_hz
    assert m["held_dofs_after_fault"] == ["z", "ry"]
    assert not m["stop_contact"] and m["min_gap_to_stop_mm"] > 1.0
    assert m["z_after_fault_max_dev_nm"] <= 1000.0         # target: +-1 um
    rec = res.record
    k = round(0.9 / cfg3.simulation.ts_s)
    assert np.all(rec["u0_i_true_ma"][k + 1:] == 0.0)     # the coil is really gone


def test_tilt_steps_reach_50_urad(cfg3: PlatformConfig) -> None:
    res = _scenario("platform-tilt", cfg3, 1.5)
    rec = res.record
    np.testing.assert_allclose([rec["rx_true_nrad"][-1], rec["ry_true_nrad"][-1]],
                               [50e3, 50e3], atol=200.0)
    assert res.metrics["max_unit_speed_mm_s"] <= 1.0
