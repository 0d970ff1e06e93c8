"""Mechanics of one LAU (sim.lau_dynamics): the inlined RK4 and the unit force (2.28)."""

from __future__ import annotations

import pytest

from lau_platform.params import BenchConfig
from lau_platform.platform_params import PlatformConfig
from sim.lau_dynamics import MechParams, accel, rk4_substep, rk4_substep_reference, unit_force_n
from sim.magnetic import PreisachMagnet, build_curves
from sim.plant import LauPlant


def test_compiled_rk4_equals_the_reference_built_from_accel(bench: BenchConfig) -> None:
    mp = MechParams.from_config(bench)
    mag = PreisachMagnet(build_curves(bench.magnetic), bench.magnetic, 3.0)
    hot = mp.hot_array()
    # free flight; O-ring pushing and (receding fast) clipped to 0; limiter likewise
    for x, v in ((3.0e-3, 1e-3), (1e-5, -2e-3), (1e-5, 5.0), (10.51e-3, 5e-3),
                 (10.51e-3, -5.0)):
        a = rk4_substep(x, v, 5e-5, 0.5, 0.51, 0.52, 0.01, 0.02, 0.03, hot, mag.table, mag.mem)
        b = rk4_substep_reference(x, v, 5e-5, 0.5, 0.51, 0.52, 0.01, 0.02, 0.03, mag.force, mp)
        assert a == b


def test_compiled_rk4_applies_the_unit_spread_like_the_reference(cfg3: PlatformConfig) -> None:
    ucfg = cfg3.unit_bench_config(0)
    mp = MechParams.from_config(ucfg)
    plant = LauPlant(ucfg, x0_mm=2.5, k_motor_scale=1.07, f_mag_offset_n=-0.03)
    mag = PreisachMagnet(build_curves(ucfg.magnetic), ucfg.magnetic, 2.5)
    hot = mp.hot_array(1.07, -0.03)
    for x, v in ((2.5e-3, 1e-4), (1e-5, -2e-3), (10.6e-3, 3e-4)):
        a = rk4_substep(x, v, 5e-5, 0.45, 0.46, 0.47, 0.1, 0.12, 0.13, hot, mag.table, mag.mem)
        b = rk4_substep_reference(x, v, 5e-5, 0.45, 0.46, 0.47, 0.1, 0.12, 0.13,
                                  plant.mag_force, mp)
        assert a == pytest.approx(b, rel=1e-15, abs=1e-18)


def test_unit_force_is_2_28_without_the_weight(cfg3: PlatformConfig) -> None:
    ucfg = cfg3.unit_bench_config(0)
    mp = MechParams.from_config(ucfg)
    plant = LauPlant(ucfg, x0_mm=2.5)
    for x, v, p, i in ((2.5e-3, 1e-4, 0.45, 0.05), (1e-5, -2e-4, 0.1, 0.0),
                       (10.6e-3, 3e-4, 1.0, -0.2)):
        # (2.28): m a = f_unit - m g  ->  f_unit = m a + m g
        ref = mp.mass_kg * accel(x, v, p, i, plant.mag_force, mp) + mp.weight_n
        assert unit_force_n(x, v, p, i, plant.mag_force, mp) == pytest.approx(ref, rel=1e-12)
    # the spread arguments: K_motor scaled, F_mag offset
    _fm, k = plant.mag_force(2.5)
    base = unit_force_n(2.5e-3, 0.0, 0.45, 0.1, plant.mag_force, mp)
    spread = unit_force_n(2.5e-3, 0.0, 0.45, 0.1, plant.mag_force, mp, 1.1, 0.02)
    assert spread - base == pytest.approx(0.1 * k * 0.1 - 0.02, abs=1e-12)
