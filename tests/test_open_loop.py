"""Open-loop scenarios (lau_platform.scenarios.open_loop): Fig. 2.4 landmarks, the Fig. 2.16
calibration, and each scenario end to end through the CLI.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lau_platform.config import replace_path
from lau_platform.params import BenchConfig
from lau_platform.scenarios import RunContext, all_scenarios
from lau_platform.scenarios.open_loop import characteristic_curve, constant_pressure
from tests.conftest import ROOT

UP = [-0.0002, 0.0061, -0.0715, 0.3441, -0.6299, 1.6490, -1.5349]     # (2.5)


DOWN = [-0.0001, 0.0045, -0.0510, 0.2130, -0.1912, 0.9059, -1.7757]   # (2.6)


A_M2 = 3.1466e-4


def _cli(tmp_path: Path, name: str, duration: float) -> dict:
    summ = tmp_path / f"{name}.json"
    proc = subprocess.run(
        [sys.executable, "-m", "lau_platform.cli", "run", name, "--duration", str(duration),
         "--out", str(tmp_path), "--summary-json", str(summ), "--plot", "--mat", "--quiet"],
        capture_output=True, text=True, timeout=300, cwd=ROOT, env={"PYTHONPATH": str(ROOT),
                                                                     "MPLBACKEND": "Agg"},
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(summ.read_text())
    assert set(data) >= {"scenario", "config", "seed", "duration_s", "metrics"}
    assert data["scenario"] == name and data["duration_s"] == duration
    assert (tmp_path / f"{name}.npz").exists() and (tmp_path / f"{name}.mat").exists()
    return data["metrics"]


#: Fig. 2.16: open loop at 0.45 bar, position variance 14e3 nm^2 over 100 s.
THESIS_VAR_100S_NM2 = 14e3


CP_SHORT_S = 5.0


def _ou_window_variance_factor(t_s: float, tau_s: float) -> float:
    """E[sample variance over a window t_s] / stationary variance, for an Ornstein-Uhlenbeck
    process with correlation time tau_s (autocorrelation e^(-|t|/tau)):
    1 - (2 tau / T) (1 - (tau / T)(1 - e^(-T / tau)))."""
    r = t_s / tau_s
    return 1.0 - 2.0 / r * (1.0 - (1.0 - math.exp(-r)) / r)


def _quasi(bench: BenchConfig) -> BenchConfig:
    # the slow (< 10 Hz) position response allows Ts = 1 ms here; d_p is discretised exactly
    return replace_path(replace_path(bench, "simulation.ts_s", 1e-3), "simulation.substeps", 2)


def test_characteristic_curve_lands_on_the_fig_2_4_landmarks(bench: BenchConfig) -> None:
    spec = {s.name: s for s in all_scenarios()}["characteristic-curve"]
    res = characteristic_curve(RunContext(bench, "test", bench.meta.seed,
                                          spec.default_duration_s))
    m = res.metrics
    assert m["unsettled_levels"] == 0
    assert m["liftoff_pressure_bar"] == pytest.approx(0.375, abs=1e-9)      # section 2.3.1
    assert m["up_jump_pressure_bar"] == pytest.approx(0.612, abs=1e-9)
    assert m["up_jump_position_mm"] == pytest.approx(6.345, abs=0.1)
    assert m["up_jump_to_mm"] > 10.5                                        # on the cushion
    assert m["down_drop_pressure_bar"] == pytest.approx(0.568, abs=1e-9)
    assert m["down_drop_from_mm"] == pytest.approx(10.11, abs=0.1)
    assert m["down_drop_to_mm"] == pytest.approx(4.979, abs=0.1)
    # the branch gap at 3 mm from (2.5)/(2.6) via (2.1), independent of the simulator
    gap = (np.polyval(UP, 3.0) - np.polyval(DOWN, 3.0)) / A_M2 / 1e5
    assert m["pressure_gap_bar_at_3mm"] == pytest.approx(gap, abs=0.003)
    # lift-off lands at 0.374 mm (section 2.3.1)
    lv, xs = res.record["level_bar"], res.record["settled_mm"]
    i = int(np.argmin(np.abs(lv[: len(lv) // 2 + 1] - 0.375)))
    assert xs[i] == pytest.approx(0.374, abs=0.01)
    assert xs[i - 1] == pytest.approx(0.0365, abs=0.002)                     # O-ring relaxed


def test_pressure_step_fig_2_17(tmp_path: Path) -> None:
    m = _cli(tmp_path, "pressure-step", 0.6)
    assert (tmp_path / "fig2_17_pressure_step.png").exists()
    assert m["initial_position_mm"] == pytest.approx(2.4, abs=0.15)
    # overshoot of (2.16): zeta = 116.64 / (2 sqrt(9001.4)); exp(-pi zeta / sqrt(1 - zeta^2))
    zeta = 116.64 / (2 * np.sqrt(9001.4))
    assert m["pressure_overshoot_pct"] == pytest.approx(
        100 * np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2)), abs=0.5)
    assert 0.005 < m["position_delay_s"] < 0.04          # thesis: about 14 ms
    assert m["position_change_mm"] > 0.3


def test_current_step_fig_2_20(tmp_path: Path) -> None:
    m = _cli(tmp_path, "current-step", 0.4)
    assert (tmp_path / "fig2_20_current_step.png").exists()
    assert m["current_time_constant_s"] == pytest.approx(1 / 26465.29, rel=0.01)   # (2.19)
    assert m["current_final_ma"] == pytest.approx(100 * 24159.045 / 26465.29, abs=0.05)
    assert 0.02 < m["position_rise_time_s"] < 0.08       # thesis: around 0.04 s
    assert m["position_change_um"] > 10.0


def test_input_history_fig_2_8_and_2_9(tmp_path: Path) -> None:
    m = _cli(tmp_path, "input-history", 27.0)
    for f in ("fig2_8_input_history.png", "fig2_9_persistent_loop.png"):
        assert (tmp_path / f).exists()
    # section 2.3.2: reaching the end pressure in one step ends higher than a staircase
    assert m["history_difference_um"] > 10.0
    assert abs(m["return_offset_one_step_um"]) > 10.0   # not back at the start position
    assert m["loop_last_cycle_change_nm"] < 0.01 * m["loop_width_um"] * 1e3
    assert m["loop_width_um"] > 100.0


def test_random_square_fig_2_11_and_2_12(tmp_path: Path) -> None:
    m = _cli(tmp_path, "random-square", 24.0)
    for f in ("fig2_11_random_square.png", "fig2_12_stationary_points.png"):
        assert (tmp_path / f).exists()
    assert m["n_stationary_points"] == 8
    assert m["n_valid_points"] > 0                   # else the fraction below is NaN, untested
    assert m["fraction_inside_loop"] >= 0.8          # section 2.3.3: most points inside


def test_constant_pressure_and_characteristic_curve_cli_short(tmp_path: Path,
                                                              bench: BenchConfig) -> None:
    m = _cli(tmp_path, "constant-pressure", CP_SHORT_S)
    assert (tmp_path / "fig2_16_constant_pressure.png").exists()
    # The d_p disturbance is OU (tau = corr_time_s) and the position follows it quasi-statically
    # (mechanical and pneumatic poles >= 55 rad/s vs 1/tau = 2 rad/s), so the variance seen in a
    # short window is the thesis 100 s value scaled by the OU window factor. Band: the 0.1 %
    # and 99.9 % quantiles of the window variance of an OU process with T = 10 tau (Monte Carlo,
    # 20 000 windows: 0.235 / 2.55 of the stationary variance, mean 0.82). A calibration off
    # by 2x in std_bar (4x in variance) lands outside.
    tau = bench.pressure_disturbance.corr_time_s
    assert CP_SHORT_S / tau == pytest.approx(10.0)           # the quantiles are for T = 10 tau
    stationary = THESIS_VAR_100S_NM2 / _ou_window_variance_factor(100.0, tau)
    var = m["position_variance_nm2"]
    assert 0.235 * stationary < var < 2.55 * stationary, var
    m = _cli(tmp_path, "characteristic-curve", 140.1)
    assert (tmp_path / "fig2_4_characteristic_curve.png").exists()
    assert m["liftoff_pressure_bar"] == pytest.approx(0.375, abs=0.002)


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
