"""Interferometer (0.3955 nm counts, rest variance, drift, count loss) and linear encoder."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lau_platform.config import replace_path
from lau_platform.params import BenchConfig
from lau_platform.rng import child_rng
from lau_platform.signals import ActuatorCommand
from sim.plant import LauPlant
from sim.sensors import Interferometer, encoder_read_um

Q_NM = 0.3955          # section 2.1
REST_VAR_NM2 = 0.1027  # section 2.2, mean variance per 10 s window at rest


def test_rest_variance_per_10s_window(bench: BenchConfig) -> None:
    """10 s windows (100k samples) at fixed true positions with different sub-count offsets."""
    variances = []
    for j, frac in enumerate((0.0, 0.13, 0.31, 0.5, 0.77)):
        ifm = Interferometer(bench.interferometer, child_rng(1, "ifm", j))
        x_m = (12345.0 + frac) * Q_NM * 1e-9
        r = np.empty(100_000)
        for k in range(r.size):
            r[k] = ifm.read_nm(x_m, 0.0)
            ifm.advance(0.0, 1e-4)
        assert np.allclose(r / Q_NM, np.round(r / Q_NM), atol=1e-6)  # whole counts
        variances.append(float(np.var(r)))
    assert np.mean(variances) == pytest.approx(REST_VAR_NM2, rel=0.03)
    assert max(variances) < 1.1 * REST_VAR_NM2 and min(variances) > 0.9 * REST_VAR_NM2


def test_plant_at_rest_shows_only_sensor_noise(bench: BenchConfig) -> None:
    plant = LauPlant(bench)
    cmd = ActuatorCommand(0, 0.0, 0.0)
    r = []
    for _ in range(10_000):
        r.append(plant.measure().x_ifm_nm)
        plant.step(cmd)
    assert np.var(r) == pytest.approx(REST_VAR_NM2, rel=0.1)
    assert not plant.measure().ifm_fault


def test_drift_is_a_slope_of_the_reading(bench: BenchConfig) -> None:
    cfg = replace_path(bench, "interferometer.drift_nm_per_s", 2.0)
    ifm = Interferometer(cfg.interferometer, child_rng(2, "ifm"))
    t = np.arange(20_000) * 1e-4
    r = []
    for tk in t:
        r.append(ifm.read_nm(1e-3, float(tk)))
        ifm.advance(0.0, 1e-4)
    slope = np.polyfit(t, np.asarray(r), 1)[0]
    assert slope == pytest.approx(2.0, rel=0.05)


def test_count_loss_above_1977_um_per_s_raises_a_sticky_flag(bench: BenchConfig) -> None:
    cfg = replace_path(bench, "interferometer.noise_std_nm", 0.0)
    ifm = Interferometer(cfg.interferometer, child_rng(3, "ifm"))
    ts = 1e-4
    for _ in range(100):
        ifm.advance(1.9e-3, ts)              # below 1.977 mm/s: no loss
    assert not ifm.fault and ifm.lost_nm == 0.0
    ifm.advance(3.0e-3, ts)                  # 1.023 mm/s too fast for one sample
    expected = round(0.5 * (3.0e-3 - 1.977e-3) * ts * 1e9 / Q_NM) * Q_NM
    assert ifm.fault
    assert ifm.lost_nm == pytest.approx(-expected, abs=1e-9)   # the reading lags upward motion
    ifm.advance(0.0, ts)
    assert ifm.fault                         # sticky
    assert ifm.read_nm(1e-3, 0.0) == pytest.approx(round(1e6 / Q_NM) * Q_NM - expected, abs=1e-6)


def test_fast_open_loop_jump_loses_counts_in_the_plant(bench: BenchConfig) -> None:
    plant = LauPlant(bench)
    cmd = ActuatorCommand(0, 0.5, 0.0)      # a 0.5 bar step from rest: fast lift-off
    vmax = 0.0
    for _ in range(5000):
        plant.step(cmd)
        vmax = max(vmax, abs(plant.truth().v_m_s))
    fr, tr = plant.measure(), plant.truth()
    assert vmax > 1.977e-3
    assert fr.ifm_fault
    assert abs(fr.x_ifm_nm - tr.x_m * 1e9) > 100.0        # a count error, not noise
    assert fr.x_enc_um == pytest.approx(tr.x_m * 1e6, abs=0.5)  # encoder unaffected


def test_encoder_has_1um_counts(bench: BenchConfig) -> None:
    assert encoder_read_um(1.23456e-3, bench.encoder) == 1235.0
    assert encoder_read_um(0.4e-6, bench.encoder) == 0.0
    assert encoder_read_um(-1.6e-6, bench.encoder) == -2.0


def test_interferometer_noise_is_its_seeded_stream_over_block_refills(
        bench: BenchConfig) -> None:
    """Readings against whole counts of position + noise recomputed from the same seeded
    stream (blocks of 4096 draws times sigma, three blocks used)."""
    cfg = bench.interferometer
    ifm = Interferometer(cfg, child_rng(4, "ifm"))
    ref = child_rng(4, "ifm")
    noise = np.concatenate([ref.standard_normal(4096) * cfg.noise_std_nm
                            for _ in range(3)]).tolist()
    x_m = 2.5e-3
    for k in range(9000):
        assert ifm.read_nm(x_m, 0.0) == round((x_m * 1e9 + noise[k]) * (1.0 / Q_NM)) * Q_NM
        ifm.advance(0.0, 1e-4)


def test_encoder_zero_count_is_positive_zero(bench: BenchConfig) -> None:
    """A reading of 0 um is +0.0 (a record compares bytes), also just below zero."""
    for x_m in (0.0, -0.3e-6, 0.3e-6):
        r = encoder_read_um(x_m, bench.encoder)
        assert r == 0.0 and math.copysign(1.0, r) == 1.0
