"""The platform simulator (sim.platform_plant): rest, open-loop balance, stops, integration."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lau_platform.errors import UsageError
from lau_platform.params import BAR_TO_PA
from lau_platform.platform_params import PlatformConfig
from lau_platform.signals import ActuatorCommand
from sim.platform_plant import PlatformPlant


def test_platform_rests_on_the_orings_in_static_balance(cfg3: PlatformConfig) -> None:
    plant = PlatformPlant(cfg3)
    q0 = np.array(plant.pose)
    zero = [ActuatorCommand(0, 0.0, 0.0)] * 3
    for _ in range(2000):
        plant.step(zero)
    assert np.max(np.abs(np.array(plant.pose) - q0)) < 1e-10
    tr = plant.truth()
    # independent balance (Table 2.1 masses, no actuator force): contact carries the whole
    # body and the magnetic forces, sum F_contact = m_tot g + sum F_mag
    m_tot = cfg3.platform.mass_kg + cfg3.payload.mass_kg + sum(
        cfg3.plant.mass_kg * s["mass"] for s in plant.spread)
    assert sum(tr.f_contact_n) == pytest.approx(m_tot * 9.81 + sum(tr.f_mag_n), rel=1e-6)
    assert all(0.0 < x < cfg3.contact.oring_free_mm * 1e-3 for x in tr.x_m)


def test_platform_open_loop_lift_balances_the_body(cfg3: PlatformConfig) -> None:
    plant = PlatformPlant(cfg3)
    cmds = [ActuatorCommand(0, 0.45, 0.0)] * 3
    for _ in range(20000):  # 2 s: the pressure step settles, the body floats
        plant.step(cmds)
    tr = plant.truth()
    assert all(c == 0.0 for c in tr.f_contact_n) and max(abs(v) for v in tr.v_m_s) < 1e-6
    # Newton at rest: sum of unit forces (p A - F_mag) balances the whole body's weight
    m_tot = plant.body.mass_kg
    f_units = [p - m for p, m in zip(tr.f_pneu_n, tr.f_mag_n, strict=True)]
    assert sum(f_units) == pytest.approx(m_tot * 9.81, rel=1e-4)
    # and the moments about the reference point vanish (B f + G = 0)
    b = np.vstack([np.ones(3), cfg3.units.y_m, -np.array(cfg3.units.x_m)])
    np.testing.assert_allclose(b @ f_units + plant.body.gravity_wrench, 0.0, atol=2e-3)


def test_hard_stops_per_unit_and_independent_unit_disturbances(cfg3: PlatformConfig) -> None:
    plant = PlatformPlant(cfg3)
    full = [ActuatorCommand(0, 1.2, 0.0)] * 3  # far more than the body needs
    dps = []
    for _ in range(12000):
        plant.step(full)
        dps.append([u.truth().dp_bar for u in plant.units[:2]])
    tr = plant.truth()
    lim = cfg3.contact.limiter_mm * 1e-3
    # every mover rests on its limiter cushion, pushed in by its contact force / stiffness
    k_lim = cfg3.contact.limiter_stiffness_n_m
    assert all(f < -1.0 for f in tr.f_contact_n) and max(abs(v) for v in tr.v_m_s) < 1e-5
    for x, f in zip(tr.x_m, tr.f_contact_n, strict=True):
        assert x - lim == pytest.approx(-f / k_lim, rel=1e-3)
    d = np.array(dps)
    assert np.std(d[:, 0]) > 0 and not np.allclose(d[:, 0], d[:, 1])  # own seeded d_p each


def test_compiled_body_acceleration_matches_the_reference(cfg3: PlatformConfig) -> None:
    plant = PlatformPlant(cfg3)
    stages = [u.begin_sample(ActuatorCommand(0, p, i)) for u, p, i in
              zip(plant.units, (0.45, 0.5, 0.1), (100.0, -50.0, 20.0), strict=True)]
    # free; O-ring and limiter pushing; O-ring and limiter receding fast (contact clipped to 0)
    for state in ((2.5e-3, 3e-5, -2e-5, 1e-3, 1e-3, -2e-3), (1e-5, 0.0, 0.0, -1e-4, 0.0, 0.0),
                  (10.6e-3, -1e-4, 2e-4, 0.0, 1e-2, 0.0), (1e-5, 0.0, 0.0, 5.0, 0.0, 0.0),
                  (10.6e-3, 0.0, 0.0, -5.0, 0.0, 0.0)):
        for j in range(3):
            fast = plant._accel(*state, j, stages)
            ref = plant.accel_reference(*state, j, stages)
            np.testing.assert_allclose(fast, ref, rtol=1e-12, atol=1e-12)


def test_one_rk4_step_per_sample_is_enough(cfg3: PlatformConfig) -> None:
    poses = []
    for ns in (1, 2):
        cfg = dataclasses.replace(cfg3, simulation=dataclasses.replace(cfg3.simulation,
                                                                       substeps=ns))
        plant = PlatformPlant(cfg)
        cmds = [ActuatorCommand(0, 0.45, 0.0), ActuatorCommand(0, 0.46, 0.0),
                ActuatorCommand(0, 0.44, 0.0)]
        for _ in range(5000):
            plant.step(cmds)
        poses.append(np.array(plant.pose))
    assert abs(poses[0][0]) > 1e-4  # it moved (~2.9 mm, tilting by ~2 mrad)
    # the magnetic memory is committed once per sample instead of twice: ~1.5 nm after a
    # 3 mm open-loop rise through the hysteresis, i.e. < 1e-6 of the travel
    assert np.max(np.abs(poses[0] - poses[1])) < 5e-9



def test_units_magnets_keep_their_memory_in_the_kernels_stacked_array(
        cfg3: PlatformConfig) -> None:
    plant = PlatformPlant(cfg3)
    before = plant.mems.copy()
    cmds = [ActuatorCommand(0, p, 0.0) for p in (0.45, 0.5, 0.4)]
    for _ in range(300):
        plant.step(cmds)
    for i, u in enumerate(plant.units):
        mag = u._mag
        assert np.shares_memory(mag.mem, plant.mems[i])
        h = plant.unit_heights_speeds()[i][0]
        assert mag.r == pytest.approx(h * 1e3, abs=1e-9)  # the kernel committed the heights
        assert u.mag_raw(h * 1e3) == mag.force(h * 1e3)
    assert not np.array_equal(plant.mems, before)


def test_stacked_unit_rows_give_the_units_own_frames_and_truth(cfg3: PlatformConfig) -> None:
    """The batched sensors and truth row against each unit's own measure() and truth() (its
    PlantTruth: p A from p_bar), over a lift with coil currents and a coil fault."""
    plant = PlatformPlant(cfg3)
    for i, u in enumerate(plant.units):
        assert np.shares_memory(u.sample_state, plant.states[i])
    for k in range(6000):
        if k == 3000:
            plant.set_coil_fault(1)
        frames = plant.measure()
        assert frames == [u.measure() for u in plant.units]
        row = plant.truth_row(frames)
        want = list(plant.pose)
        for u, fr in zip(plant.units, frames, strict=True):
            t = u.truth()
            want += [fr.x_ifm_nm, t.x_m, t.v_m_s, t.p_bar * BAR_TO_PA * u.mech.area_m2, t.i_a]
        assert row == want
        plant.step([ActuatorCommand(k, 0.5 + 0.02 * i, 30.0 * (i - 1)) for i in range(3)])
    assert frames[1].coil_fault and plant.units[1].coil_current_a == 0.0
    assert all(u.tick == plant.tick == 6000 for u in plant.units)


def test_non_finite_unit_command_is_a_usage_error_and_does_not_advance(
        cfg3: PlatformConfig) -> None:
    plant = PlatformPlant(cfg3)
    ok = [ActuatorCommand(0, 0.4, 0.0)] * 3
    plant.step(ok)
    pose = plant.pose
    with pytest.raises(UsageError, match="current_ma: expected a finite number, got inf"):
        plant.step([ok[0], ActuatorCommand(1, 0.4, float("inf")), ok[2]])
    assert plant.tick == 1 and plant.pose == pose
