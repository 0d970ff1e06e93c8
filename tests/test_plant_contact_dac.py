"""End stops (O-ring, limiter cushion) and the 16-bit setpoint DACs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lau_platform.config import replace_path
from lau_platform.errors import UsageError
from lau_platform.params import BenchConfig
from lau_platform.signals import ActuatorCommand
from sim.contact import ContactParams, contact_force_n
from sim.dac import Dac, dac_output
from sim.plant import LauPlant

W_N = 1.3174 * 9.81  # Table 2.1
A_M2 = 3.1466e-4


def _quasi_static(bench: BenchConfig) -> BenchConfig:
    cfg = replace_path(bench, "pressure_disturbance.enabled", False)
    return replace_path(replace_path(cfg, "simulation.ts_s", 1e-3), "simulation.substeps", 2)


def _hold(plant: LauPlant, p_bar: float, seconds: float) -> None:
    cmd = ActuatorCommand(plant.tick, p_bar, 0.0)
    for _ in range(round(seconds / plant.ts_s)):
        plant.step(cmd)


def test_contact_force_is_one_sided(bench: BenchConfig) -> None:
    c = ContactParams.from_config(bench.contact)
    assert contact_force_n(0.005, 0.0, c) == 0.0
    assert contact_force_n(0.0, 0.0, c) == pytest.approx(c.oring_k * c.oring_free_m)
    assert contact_force_n(0.0, 1.0, c) == 0.0          # receding fast: never pulls
    assert contact_force_n(c.limiter_m + 1e-5, 0.0, c) == pytest.approx(-c.limiter_k * 1e-5)
    assert contact_force_n(c.limiter_m + 1e-5, -1.0, c) == 0.0


def test_mover_rests_on_the_oring_at_zero_pressure(bench: BenchConfig) -> None:
    plant = LauPlant(bench)
    tr = plant.truth()
    assert abs(tr.x_m) < 1e-9
    # the O-ring carries weight + magnetic force (F_mag acts downward in (2.28))
    assert tr.f_contact_n == pytest.approx(W_N + tr.f_mag_n, rel=1e-9)
    # compressed by the 36.48 um the mover rises before lift-off (section 2.3.1)
    c = bench.contact
    assert (c.oring_free_mm * 1e-3 - tr.x_m) == pytest.approx(36.48e-6, rel=1e-3)
    _hold(plant, 0.0, 0.2)
    assert abs(plant.truth().x_m) < 1e-9


def test_oring_relaxes_then_lift_off_between_0_374_and_0_375_bar(bench: BenchConfig) -> None:
    plant = LauPlant(_quasi_static(bench))
    for p in np.arange(375) * 0.001:  # the 0.001 bar staircase of section 2.3.1
        _hold(plant, float(p), 0.01)
    _hold(plant, 0.374, 1.0)
    x_374 = plant.truth().x_m
    assert 30e-6 < x_374 < 36.5e-6            # still on the O-ring, nearly relaxed
    _hold(plant, 0.375, 1.5)
    x_375 = plant.truth().x_m
    assert x_375 == pytest.approx(0.374e-3, abs=0.02e-3)   # jump to 0.374 mm


def test_limiter_cushion_stops_the_mover(bench: BenchConfig) -> None:
    plant = LauPlant(_quasi_static(bench), x0_mm=6.0)
    _hold(plant, 0.7, 3.0)
    tr = plant.truth()
    lim = bench.contact.limiter_mm * 1e-3
    # static balance (2.1) with the cushion: p A = m g + F_mag + |F_contact|
    excess = 0.7e5 * A_M2 * (tr.pressure_set_bar / 0.7) - W_N - tr.f_mag_n
    assert tr.x_m == pytest.approx(lim + excess / bench.contact.limiter_stiffness_n_m,
                                   abs=0.2e-6)
    assert abs(tr.v_m_s) < 1e-6


def test_dac_quantisation_and_clipping(bench: BenchConfig) -> None:
    pch, ich = bench.dac.pressure_bar, bench.dac.current_a
    assert pch.lsb == pytest.approx(30.51e-6, rel=1e-3)   # section 2.1 (printed truncated)
    assert ich.lsb == pytest.approx(40.58e-6, rel=1e-3)
    assert dac_output(0.0, ich) == 0.0                     # zero current is a code
    for v in (0.123456, 0.45, 1.0):
        q = dac_output(v, pch)
        assert abs(q - v) <= pch.lsb / 2 + 1e-15
        assert (q / pch.lsb) == pytest.approx(round(q / pch.lsb), abs=1e-9)
    assert dac_output(3.0, pch) == pytest.approx(2.0 - pch.lsb)   # clipped, top code
    assert dac_output(-1.0, pch) == 0.0
    assert dac_output(5.0, ich) == pytest.approx(1.33 - ich.lsb)
    assert dac_output(-5.0, ich) == pytest.approx(-1.33)
    d = Dac(pch, "p")
    for v in np.random.default_rng(0).uniform(-0.5, 2.5, 200):
        assert d(float(v)) == dac_output(float(v), pch)


def test_plant_applies_the_dac_and_rejects_non_finite_commands(bench: BenchConfig) -> None:
    plant = LauPlant(bench)
    plant.step(ActuatorCommand(0, 0.1000001, 0.0123))     # 12.3 uA: rounds to 0 A
    tr = plant.truth()
    assert tr.pressure_set_bar == dac_output(0.1000001, bench.dac.pressure_bar)
    assert tr.current_set_a == dac_output(12.3e-6, bench.dac.current_a) == 0.0
    tick = plant.tick
    with pytest.raises(UsageError, match="pressure_bar: expected a finite number"):
        plant.step(ActuatorCommand(tick, float("nan"), 0.0))
    with pytest.raises(UsageError, match="current_ma"):
        plant.step(ActuatorCommand(tick, 0.1, float("inf")))
    assert plant.tick == tick                             # nothing happened
    plant.step(ActuatorCommand(tick, 0.1, 0.0))
    assert plant.tick == tick + 1


def test_bad_initial_position_is_a_usage_error(bench: BenchConfig) -> None:
    with pytest.raises(UsageError, match="x0_mm"):
        LauPlant(bench, x0_mm=float("nan"))
    with pytest.raises(UsageError, match="x0_mm"):
        LauPlant(bench, x0_mm=50.0)


def test_configs_are_hashable_for_the_curve_cache(bench: BenchConfig) -> None:
    m = dataclasses.replace(bench.magnetic)
    assert hash(m) == hash(bench.magnetic)
