"""End stops: the O-ring and the limiter cushion (sim.contact), alone and in the plant."""

from __future__ import annotations

import numpy as np
import pytest

from lau_platform.config import replace_path
from lau_platform.params import BenchConfig
from lau_platform.signals import ActuatorCommand
from sim.contact import ContactParams, contact_force_n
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
