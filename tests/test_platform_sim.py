"""Platform simulator, agents in platform mode, the in-process runtime, scenarios and demo.

Short simulated durations throughout; the long targets (60 s hold) are in docs/platform.md.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from agents.lau_agent import LauAgent
from lau_platform import lau_model
from lau_platform.cli import main
from lau_platform.errors import ConfigError, UsageError
from lau_platform.platform_params import PlatformConfig
from lau_platform.records import Record
from lau_platform.runtime import InProcessLink, run
from lau_platform.scenarios import RunContext, get
from lau_platform.signals import ActuatorCommand, SensorFrame
from lau_platform.system import load_config, system_of
from lau_platform.transport.codec import decode_sensor, encode_sensor
from sim.lau_dynamics import MechParams, accel, unit_force_n
from sim.plant import LauPlant
from sim.platform_plant import PlatformPlant

ROOT = Path(__file__).resolve().parent.parent
CFG3 = ROOT / "config" / "npps100_6d.toml"


@pytest.fixture(scope="module")
def cfg3() -> PlatformConfig:
    return load_config(str(CFG3))


def _floating(cfg: PlatformConfig, z_mm: float = 2.5) -> PlatformConfig:
    return dataclasses.replace(cfg, units=dataclasses.replace(cfg.units, x0_mm=z_mm))


def _run(cfg: PlatformConfig, seconds: float, schedule=None, target=(2.5e-3, 0.0, 0.0)):
    """The platform in one process: record, its parts (agents, plant, coordinator), result."""
    system = system_of(cfg)
    link = InProcessLink(system, "improved")
    plant = PlatformPlant(cfg)
    rec = Record("test", cfg.meta.seed, {})
    result = run(system, plant, link, round(seconds / cfg.simulation.ts_s), rec,
                 setup=lambda c: c.coordinator.set_target(*target), schedule=schedule)
    assert link.coordinator is not None
    parts = SimpleNamespace(agents=[h.agent for h in link.hosts], plant=plant,
                            coordinator=link.coordinator.coord)
    return rec, parts, result


# ------------------------------------------------------------------------------ unit pieces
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


def test_coil_fault_zeroes_the_current_and_raises_the_flag(cfg3: PlatformConfig) -> None:
    plant = LauPlant(cfg3.unit_bench_config(0), x0_mm=2.5)
    for _ in range(50):
        plant.step(ActuatorCommand(0, plant.initial_pressure_bar, 200.0))
    assert plant.coil_current_a > 0.1 and not plant.measure().coil_fault
    plant.set_coil_fault()
    plant.step(ActuatorCommand(0, plant.initial_pressure_bar, 200.0))
    assert plant.coil_current_a == 0.0 and plant.measure().coil_fault
    # and the flag crosses the Zenoh codec
    fr = SensorFrame(7, 1.0, False, 2.0, 0.4, True)
    assert decode_sensor(encode_sensor("unit0", fr))[1] == fr


# -------------------------------------------------------------------------------- platform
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


def test_inlined_body_acceleration_matches_the_reference(cfg3: PlatformConfig) -> None:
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


# ------------------------------------------------------------------------ agents, runtime
def test_agent_platform_mode_bookkeeping(cfg3: PlatformConfig) -> None:
    rec, system, _ = _run(_floating(cfg3), 0.3)
    a = system.agents[1]
    assert a.mode == "platform"
    s = a.signals()
    x_mm = s["x_hat_nm"] * 1e-6
    # tau_c = m g + F_mag,avg(x_hat) + f_cmd: no F_d_hat in it (docs/platform.md)
    f_cmd = rec["coord_u1_f_cmd_n"][-1]
    expect = 0.401 * 9.81 + lau_model.guarded_f_mag_avg(x_mm) + f_cmd
    assert s["tau_c_n"] == pytest.approx(expect, abs=1e-9)
    x, _v, f_d, fault = a.report()
    assert x == pytest.approx(x_mm) and not fault
    # reported F_d: the unit's pressure disturbance, A (p_sensor - p_model), small (mN)
    assert abs(f_d) < 0.01
    with pytest.raises(UsageError, match="platform force command: expected a finite"):
        a.set_platform_command_n(float("inf"))
    # the EKF's own F_d stays selectable (control.platform_disturbance = "ekf")
    cfg_ekf = dataclasses.replace(cfg3, control=dataclasses.replace(
        cfg3.control, platform_disturbance="ekf"))
    _, system_ekf, _ = _run(_floating(cfg_ekf), 0.05)
    b = system_ekf.agents[0]
    assert b.report()[2] == b.ekf.x2 and b.report()[2] != system.agents[0].report()[2]


def test_coordinator_carries_plate_and_payload_only(cfg3: PlatformConfig) -> None:
    rec, system, _ = _run(_floating(cfg3), 0.5)
    f_sum = sum(rec[f"coord_u{i}_f_cmd_n"][-1] for i in range(3))
    # plate + payload = 2.5 kg (the agents carry their nominal 0.401 kg movers); the
    # integrators take up what the agents' models miss: the movers' seeded mass spread and
    # the true (hysteretic) magnetic force against the agents' F_mag,avg
    tr = system.plant.truth()
    miss = sum((0.401 * s["mass"] - 0.401) * 9.81 + fm - lau_model.guarded_f_mag_avg(x * 1e3)
               for s, fm, x in zip(system.plant.spread, tr.f_mag_n, tr.x_m, strict=True))
    assert abs(miss) > 0.1  # the check below is not trivial
    assert f_sum == pytest.approx(2.5 * 9.81 + miss, abs=0.02)


def test_same_seed_same_record_bit_for_bit(cfg3: PlatformConfig) -> None:
    cfg = _floating(cfg3)
    r1, _, _ = _run(cfg, 0.12)
    r2, _, _ = _run(cfg, 0.12)
    assert r1.signals.keys() == r2.signals.keys()
    for k in r1.signals:
        assert np.array_equal(r1[k], r2[k]), k
    other = dataclasses.replace(cfg, meta=dataclasses.replace(cfg.meta, seed=cfg.meta.seed + 1))
    r3, _, _ = _run(other, 0.12)
    assert not np.array_equal(r1["u0_x_ifm_nm"], r3["u0_x_ifm_nm"])


def test_coordinator_rate_must_divide_the_sample_time(cfg3: PlatformConfig) -> None:
    assert system_of(cfg3).ratio == 10
    bad = dataclasses.replace(cfg3, coordinator=dataclasses.replace(cfg3.coordinator,
                                                                    rate_hz=3000.0))
    with pytest.raises(ConfigError, match=r"coordinator\.rate_hz: expected a rate whose period"):
        system_of(bad)


def test_lift_from_rest_keeps_every_unit_under_1_mm_s(cfg3: PlatformConfig) -> None:
    # a short lift (0.4 mm) through the same lift-off as platform-lift
    rec, _, _ = _run(cfg3, 2.2, target=(0.4e-3, 0.0, 0.0))
    speed = max(np.max(np.abs(rec[f"u{i}_v_true_mm_s"])) for i in range(3))
    assert speed <= 1.0
    assert abs(rec["z_true_nm"][-1] - 0.4e6) < 1000.0  # within 1 um at the end
    i_peak = max(np.max(np.abs(rec[f"u{i}_i_true_ma"])) for i in range(3))
    assert i_peak < 0.5 * 1330.0  # the coil stays well inside its range at lift-off


# ----------------------------------------------------------------------------- scenarios
def _scenario(name: str, cfg: PlatformConfig, seconds: float):
    ctx = RunContext(config=cfg, config_path=str(CFG3), seed=cfg.meta.seed, duration_s=seconds)
    return get(name).run(ctx)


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


def test_demo_writes_records_plots_and_summary(tmp_path: Path, capsys) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--scale", "0.08", "--out", str(out)]) == 0
    for name in ("platform-lift", "platform-tilt"):
        assert (out / f"{name}.npz").exists() and (out / f"{name}.mat").exists()
        for fig in ("pose", "force_split", "allocation_residual"):
            assert (out / f"{name}_{fig}.png").stat().st_size > 1000
    summary = json.loads((out / "demo_summary.json").read_text())
    assert "max_unit_speed_mm_s" in summary["platform-lift"]["metrics"]
    assert "platform-tilt" in capsys.readouterr().out
    assert main(["demo", "--scale", "-1", "--out", str(out)]) == 2


def test_agent_rejects_force_commands_only_in_words() -> None:
    cfg = load_config(str(ROOT / "config" / "thesis_bench.toml"))
    a = LauAgent(cfg)
    with pytest.raises(UsageError, match="expected a number in N"):
        a.set_platform_command_n("abc")  # type: ignore[arg-type]
    assert a.mode == "position"
