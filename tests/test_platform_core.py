"""Platform config, rigid-body dynamics and coordinator (with ideal force actuators).

The closed loops here replace the LAU plants by ideal force sources (unit force = command,
damping C_damp per unit): they test the coordinator's logic, not the plant.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from agents.coordinator import Coordinator, UnitReport
from lau_platform.config import read_toml
from lau_platform.errors import ConfigError, UsageError
from lau_platform.lqr import design_lqr
from lau_platform.platform_model import platform_body
from lau_platform.platform_params import DofLqrConfig, PlatformConfig, unit_spread
from lau_platform.system import load_config
from sim.platform_dynamics import (
    TripleBeamInterferometer,
    accel,
    point_heights,
    pose_from_heights,
    rk4_step,
)

ROOT = Path(__file__).resolve().parent.parent
CFG3 = ROOT / "config" / "npps100_6d.toml"
CFG4 = ROOT / "config" / "npps100_4unit.toml"


@pytest.fixture(scope="module")
def cfg3() -> PlatformConfig:
    return load_config(str(CFG3))


def test_configs_load_and_n_is_not_hard_coded(cfg3: PlatformConfig) -> None:
    cfg4 = load_config(str(CFG4))
    assert isinstance(cfg3, PlatformConfig) and isinstance(cfg4, PlatformConfig)
    assert cfg3.n_units == 3 and cfg4.n_units == 4
    # 120 deg spacing on 0.12 m
    ang = np.degrees(np.arctan2(cfg3.units.y_m, cfg3.units.x_m)) % 360
    np.testing.assert_allclose(np.sort(ang), [90, 210, 330], atol=1e-5)
    np.testing.assert_allclose(np.hypot(cfg3.units.x_m, cfg3.units.y_m), 0.12, rtol=1e-7)
    unit = cfg3.unit_bench_config(0)
    assert unit.plant.mass_kg == 0.401 and unit.pneumatic == cfg3.pneumatic


def test_unit_spread_is_seeded_and_differs_between_units(cfg3: PlatformConfig) -> None:
    s0, s1 = unit_spread(cfg3, 0), unit_spread(cfg3, 1)
    assert s0 == unit_spread(cfg3, 0)
    assert s0 != s1
    other = dataclasses.replace(cfg3, meta=dataclasses.replace(cfg3.meta, seed=1))
    assert unit_spread(other, 0) != s0
    assert all(abs(s0[k] - 1) <= 3 * 0.05 for k in ("mass", "area", "c_damp", "k_motor"))


def test_config_rejects_collinear_units_and_mismatched_lists(tmp_path: Path) -> None:
    text = CFG3.read_text()
    (tmp_path / "thesis_bench.toml").write_text((ROOT / "config" / "thesis_bench.toml").read_text())
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("y_m = [0.12, -0.06, -0.06]", "y_m = [0.0, 0.0, 0.0]"))
    with pytest.raises(ConfigError, match=r"units\.x_m: expected attachment points not all"):
        load_config(str(bad))
    # beams on the line y = 0.03 m: no tilt about it can be measured
    bad.write_text(text.replace("beam_y_m = [0.03, 0.03, -0.06]", "beam_y_m = [0.03, 0.03, 0.03]"))
    with pytest.raises(ConfigError, match=r"beam_x_m: expected beams not on one line"):
        load_config(str(bad))
    bad.write_text(text.replace("in_service = [true, true, true]", "in_service = [true, true]"))
    with pytest.raises(ConfigError, match=r"units\.in_service: expected a list of 3"):
        load_config(str(bad))
    bad.write_text(text.replace("speed_share_z = 0.5", "speed_share_z = 0.9"))
    with pytest.raises(ConfigError, match="speed shares"):
        load_config(str(bad))
    assert "platform" in read_toml(CFG3)


def test_platform_refers_to_the_bench_and_validates_overrides(tmp_path: Path) -> None:
    bench = ROOT / "config" / "thesis_bench.toml"
    cfg3 = load_config(str(CFG3))
    bench_cfg = load_config(str(bench))
    # every per-unit table except the overridden mass is the bench's own
    assert cfg3.magnetic == bench_cfg.magnetic and cfg3.control == bench_cfg.control
    assert cfg3.pressure_disturbance == bench_cfg.pressure_disturbance
    assert cfg3.plant.mass_kg == 0.401 and bench_cfg.plant.mass_kg == 1.3174
    assert cfg3.plant.area_m2 == bench_cfg.plant.area_m2
    (tmp_path / "thesis_bench.toml").write_text(bench.read_text())
    text = CFG3.read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("mass_kg = 0.401 ", "mass_kg = -1.0 "))
    with pytest.raises(ConfigError, match=r"units\.overrides\.plant\.mass_kg: expected a number"):
        load_config(str(bad))
    bad.write_text(text.replace("mass_kg = 0.401 ", "mas_kg = 0.401 "))
    with pytest.raises(ConfigError, match=r"units\.overrides\.plant\.mas_kg: expected no such"):
        load_config(str(bad))
    bad.write_text(text + "\n[contact]\nlimiter_mm = 9.0\n")
    with pytest.raises(ConfigError, match=r"contact: expected no such table in a platform"):
        load_config(str(bad))
    bad.write_text(text.replace('bench_config = "thesis_bench.toml"', 'bench_config = "nope.toml"'))
    with pytest.raises(ConfigError, match="an existing TOML file"):
        load_config(str(bad))


def test_mass_matrix_and_gravity(cfg3: PlatformConfig) -> None:
    body = platform_body(cfg3)
    m = 2.0 + 0.5 + 3 * 0.401
    # Independent: symmetric ring -> diagonal M_q; Ixx = plate + sum m y^2 = 0.0113 + 0.401 *
    # 0.12^2 * (1 + 1/4 + 1/4)
    np.testing.assert_allclose(body.m_q, np.diag([m, 0.0113 + 0.401 * 0.0216,
                                                  0.0113 + 0.401 * 0.0216]), atol=1e-12)
    # free fall: no unit forces -> z'' = -g, no rotation
    np.testing.assert_allclose(accel(np.zeros(3), np.zeros(3), body, np.array(cfg3.units.x_m),
                                     np.array(cfg3.units.y_m), True), [-9.81, 0, 0], atol=1e-12)
    # offset payload: gravity moment -m g y_c about x, +m g x_c about y
    off = dataclasses.replace(cfg3, payload=dataclasses.replace(cfg3.payload, x_m=0.03,
                                                                  y_m=-0.02))
    b2 = platform_body(off)
    np.testing.assert_allclose(b2.gravity_wrench, [-m * 9.81, 0.5 * 0.02 * 9.81,
                                                   0.5 * 0.03 * 9.81], rtol=1e-12)


def test_exact_kinematics_and_beam_inversion() -> None:
    x = np.array([0.05, -0.05, 0.0])
    y = np.array([0.03, 0.03, -0.06])
    q = np.array([2.5e-3, 50e-6, -40e-6])
    # independent: rotate the points with explicit matrices R = Rx(rx) Ry(ry)
    rx, ry = q[1], q[2]
    rot_x = np.array([[1, 0, 0], [0, np.cos(rx), -np.sin(rx)], [0, np.sin(rx), np.cos(rx)]])
    rot_y = np.array([[np.cos(ry), 0, np.sin(ry)], [0, 1, 0], [-np.sin(ry), 0, np.cos(ry)]])
    pts = (rot_x @ rot_y @ np.vstack([x, y, np.zeros(3)]))[2] + q[0]
    np.testing.assert_allclose(point_heights(q, x, y, True), pts, atol=1e-16)
    small = point_heights(q, x, y, False)
    assert np.max(np.abs(small - pts)) < 1e-12  # ~0.15 pm at 50 urad
    np.testing.assert_allclose(pose_from_heights(pts, x, y, True), q, atol=1e-15)


def test_triple_beam_noise_and_quantisation(cfg3: PlatformConfig) -> None:
    ifm = TripleBeamInterferometer(cfg3)
    q = np.array([2.5e-3, 10e-6, -5e-6])
    reads = np.array([ifm.measure(q)[1] for _ in range(4000)])
    counts = reads / (cfg3.platform_interferometer.resolution_nm * 1e-9)
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    std_nm = reads.std(axis=0) * 1e9
    # white 0.30 nm plus quantisation (0.3955^2/12) -> ~0.32 nm
    expect = np.hypot(0.30, 0.3955 / np.sqrt(12))
    np.testing.assert_allclose(std_nm, expect, rtol=0.1)


def test_lqr_design_with_platform_weights_reproduces_thesis_4_73_and_4_74() -> None:
    d = design_lqr(DofLqrConfig(0.5, 5.0, 500.0, 1e15), 27.365 / 1.3174, 1e-4)
    np.testing.assert_allclose(d.k, [3.3158e-7, 5.7100e-8, -7.0511e-7], rtol=0.01)  # (4.73)
    eig = sorted(d.eig_s, key=lambda e: e.real)
    assert eig[0].real == pytest.approx(-73.6985, rel=0.01)  # (4.74)
    assert eig[1].real == pytest.approx(-2.1904, rel=0.01)
    assert abs(eig[1].imag) == pytest.approx(2.1902, rel=0.01)


class IdealLoop:
    """Rigid body + ideal force units (f = command - C z_i'), exact reports, no noise."""

    def __init__(self, cfg: PlatformConfig, z0: float = 0.5e-3,
                 unknown_force_n: np.ndarray | None = None) -> None:
        self.cfg = cfg
        self.coord = Coordinator(cfg)
        self.coord.set_initial_forces()  # starts floating, not on the O-rings
        self.body = platform_body(cfg)
        self.x = np.asarray(cfg.units.x_m)
        self.y = np.asarray(cfg.units.y_m)
        self.q = np.array([z0, 0.0, 0.0])
        self.qd = np.zeros(3)
        self.c = cfg.plant.c_damp_n_s_m
        self.extra = np.zeros(cfg.n_units) if unknown_force_n is None else unknown_force_n
        self.fault = np.zeros(cfg.n_units, dtype=bool)
        self.log: list[tuple[np.ndarray, np.ndarray, object]] = []

    def run(self, n_ticks: int) -> None:
        ts = self.coord.ts
        for _ in range(n_ticks):
            zi = point_heights(self.q, self.x, self.y, False)
            vi = np.column_stack([np.ones(3 if self.x.size == 3 else self.x.size), self.y,
                                  -self.x]) @ self.qd
            reps = [UnitReport(zi[i] * 1e3, vi[i] * 1e3, 0.0, bool(self.fault[i]))
                    for i in range(self.x.size)]
            out = self.coord.tick(self.q, reps)
            f = out.f_cmd + self.extra

            # the agents compensate their own mover's weight (docs/platform.md)
            w_mov = self.cfg.plant.mass_kg * self.cfg.plant.g_m_s2

            def force(t, z, zd, f=f, w_mov=w_mov):
                return f + w_mov - self.c * zd

            for _ in range(2):
                self.q, self.qd = rk4_step(0.0, self.q, self.qd, ts / 2, force, self.body,
                                           self.x, self.y, False)
            self.log.append((self.q.copy(), vi, out))


def test_coordinator_lifts_with_unit_speeds_under_limit(cfg3: PlatformConfig) -> None:
    loop = IdealLoop(cfg3, z0=0.5e-3)
    loop.coord.set_target(z_m=2.5e-3, rx_rad=20e-6, ry_rad=-20e-6)
    loop.run(4500)  # 4.5 s: 2 mm at 0.5 mm/s + settling
    v_units = np.array([v for _, v, _ in loop.log])
    assert np.max(np.abs(v_units)) * 1e3 <= 1.0  # mm/s, the platform target (docs/platform.md)
    q = loop.log[-1][0]
    np.testing.assert_allclose(q, [2.5e-3, 20e-6, -20e-6], atol=1e-9)
    res = max(np.max(np.abs(o.allocation.unallocated)) for _, _, o in loop.log[-500:])
    assert res <= 1e-6


def test_integrator_removes_an_unreported_constant_disturbance(cfg3: PlatformConfig) -> None:
    loop = IdealLoop(cfg3, z0=2.5e-3, unknown_force_n=np.array([0.2, -0.1, 0.05]))
    loop.coord.set_target(z_m=2.5e-3, rx_rad=0.0, ry_rad=0.0)
    loop.run(3000)
    q = loop.log[-1][0]
    np.testing.assert_allclose(q, [2.5e-3, 0.0, 0.0], atol=2e-10)
    # the units together cancel the disturbance: sum of commands = weight - sum(extra)
    f = loop.log[-1][2].f_cmd
    m_p = loop.body.mass_kg - 3 * cfg3.plant.mass_kg  # movers are carried by their agents
    assert f.sum() == pytest.approx(m_p * 9.81 - 0.15, abs=1e-6)


def test_anti_windup_freezes_integrators_when_saturated(cfg3: PlatformConfig) -> None:
    alloc = dataclasses.replace(cfg3.coordinator.allocation, p_max_bar=0.3)  # cannot lift
    cfg = dataclasses.replace(cfg3, coordinator=dataclasses.replace(cfg3.coordinator,
                                                                    allocation=alloc))
    loop = IdealLoop(cfg, z0=2.5e-3)
    loop.coord.set_target(z_m=2.5e-3)
    loop.run(50)
    out = loop.log[-1][2]
    assert out.allocation.any_saturated and np.all(out.allocation.sat_high)
    assert out.integrating[0] is False
    assert abs(loop.coord.xi[0]) < 1e-3 * 0.05  # frozen after the first tick, not wound up


def test_unit_fault_removes_column_and_holds_z_and_ry(cfg3: PlatformConfig) -> None:
    loop = IdealLoop(cfg3, z0=2.5e-3)
    loop.coord.set_target(z_m=2.5e-3, rx_rad=0.0, ry_rad=0.0)
    loop.run(1000)
    f_before = loop.log[-1][2].f_cmd.copy()
    loop.fault[0] = True
    loop.run(1)
    out = loop.log[-1][2]
    assert loop.coord.held_dof_names() == ("z", "ry")
    assert not loop.coord.in_service[0]
    assert out.f_cmd[0] == pytest.approx(f_before[0])  # frozen at its last command
    # z and ry wrench allocated in the same tick
    assert abs(out.allocation.unallocated[0]) < 1e-6
    assert abs(out.allocation.unallocated[2]) < 1e-6
    loop.run(2000)
    q = loop.log[-1][0]
    assert abs(q[0] - 2.5e-3) < 1e-9 and abs(q[2]) < 1e-9


def test_set_target_rejects_bad_values(cfg3: PlatformConfig) -> None:
    c = Coordinator(cfg3)
    with pytest.raises(UsageError, match="z: expected a height inside the travel"):
        c.set_target(z_m=12e-3)
    with pytest.raises(UsageError, match=r"rx: expected \|rx\| <= 1000 urad"):
        c.set_target(rx_rad=2e-3)
    with pytest.raises(UsageError, match="finite"):
        c.set_target(ry_rad=float("nan"))
    with pytest.raises(UsageError, match="reports: expected 3"):
        c.tick([1e-3, 0, 0], [])


def test_four_unit_platform_allocates_exactly() -> None:
    cfg4 = load_config(str(CFG4))
    loop = IdealLoop(cfg4, z0=2.5e-3)
    loop.coord.set_target(z_m=2.5e-3, rx_rad=10e-6)
    loop.run(2500)
    np.testing.assert_allclose(loop.log[-1][0], [2.5e-3, 10e-6, 0.0], atol=1e-9)
    assert np.max(np.abs(loop.log[-1][2].allocation.unallocated)) < 1e-6


def test_bumpless_start_hands_the_null_space_split_over_slowly() -> None:
    cfg4 = load_config(str(CFG4))
    c = Coordinator(cfg4)
    b = c.b_all
    null = np.eye(4) - np.linalg.pinv(b) @ b
    f_ref = c.model.static_load_share(-c.g_comp)
    f0 = f_ref + 0.05 * null @ np.array([1.0, -1.0, 1.0, -1.0])
    assert np.max(np.abs(null @ (f0 - f_ref))) > 0.04
    c.set_target(z_m=2.5e-3, rx_rad=0.0, ry_rad=0.0)
    c.bumpless_start(f0)
    reps = [UnitReport(2.5, 0.0, 0.0)] * 4
    first = c.tick([2.5e-3, 0.0, 0.0], reps).f_cmd
    # no step in the null space on the first tick (the wrench part is B f0 already)
    assert np.max(np.abs(null @ (first - f0))) < 1e-3 * 0.05 + 1e-9
    for _ in range(5000):  # 5 s = 5 time constants
        last = c.tick([2.5e-3, 0.0, 0.0], reps).f_cmd
    assert np.max(np.abs(null @ (last - f_ref))) < 0.01 * 0.05
