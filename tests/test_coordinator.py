"""The platform coordinator (agents.coordinator).

The closed loops with ``IdealLoop`` replace the LAU plants by ideal force sources (unit force =
command, damping C_damp per unit): they test the coordinator's logic, not the plant. The last
test runs it against the full platform simulator.

Units out of service and back: reasons, fault flags a unit's agent does not repeat, DoFs held
again.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agents.coordinator import FAULT_CLEAR_TICKS, Coordinator, UnitReport
from lau_platform import lau_model
from lau_platform.errors import UsageError
from lau_platform.platform_model import platform_body
from lau_platform.platform_params import PlatformConfig
from lau_platform.system import load_config
from sim.platform_dynamics import point_heights, rk4_step
from tests.conftest import PLATFORM4_TOML
from tests.platform_cases import floating, run_in_process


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
    cfg4 = load_config(str(PLATFORM4_TOML))
    loop = IdealLoop(cfg4, z0=2.5e-3)
    loop.coord.set_target(z_m=2.5e-3, rx_rad=10e-6)
    loop.run(2500)
    np.testing.assert_allclose(loop.log[-1][0], [2.5e-3, 10e-6, 0.0], atol=1e-9)
    assert np.max(np.abs(loop.log[-1][2].allocation.unallocated)) < 1e-6


def test_bumpless_start_hands_the_null_space_split_over_slowly() -> None:
    cfg4 = load_config(str(PLATFORM4_TOML))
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


def test_coordinator_carries_plate_and_payload_only(cfg3: PlatformConfig) -> None:
    rec, system, _ = run_in_process(floating(cfg3), 0.5)
    f_sum = sum(rec[f"coord_u{i}_f_cmd_n"][-1] for i in range(3))
    # plate + payload = 2.5 kg (the agents carry their nominal 0.401 kg movers); the
    # integrators take up what the agents' models miss: the movers' seeded mass spread and
    # the true (hysteretic) magnetic force against the agents' F_mag,avg
    tr = system.plant.truth()
    miss = sum((0.401 * s["mass"] - 0.401) * 9.81 + fm - lau_model.guarded_f_mag_avg(x * 1e3)
               for s, fm, x in zip(system.plant.spread, tr.f_mag_n, tr.x_m, strict=True))
    assert abs(miss) > 0.1  # the check below is not trivial
    assert f_sum == pytest.approx(2.5 * 9.81 + miss, abs=0.02)


POSE = (2.5e-3, 0.0, 0.0)


def _reports(faults: tuple[bool, ...] = (False, False, False)) -> list[UnitReport]:
    return [UnitReport(2.5, 0.0, 0.0, f) for f in faults]


def test_a_fault_flag_its_agent_does_not_repeat_is_undone(cfg3: PlatformConfig) -> None:
    """One report with the fault flag takes the unit out at once (a real coil fault must be
    answered within a tick); FAULT_CLEAR_TICKS fault-free reports bring it back."""
    c = Coordinator(cfg3)
    c.tick(POSE, _reports())
    c.tick(POSE, _reports((False, True, False)))
    assert list(c.in_service) == [True, False, True] and not c.coil_ok[1]
    assert c.telemetry()["out_of_service"] == {"1": ["fault"]}
    for k in range(FAULT_CLEAR_TICKS):
        assert not c.in_service[1], k
        c.tick(POSE, _reports())
    assert list(c.in_service) == [True, True, True] and c.coil_ok[1]
    assert c.telemetry()["out_of_service"] == {}


def test_a_fault_its_agent_keeps_reporting_keeps_the_unit_out(cfg3: PlatformConfig) -> None:
    c = Coordinator(cfg3)
    for _ in range(5 * FAULT_CLEAR_TICKS):
        c.tick(POSE, _reports((True, False, False)))
    assert list(c.in_service) == [False, True, True]
    assert c.held_dof_names() == ("z", "ry")


def test_a_unit_is_back_only_when_no_reason_is_left(cfg3: PlatformConfig) -> None:
    c = Coordinator(cfg3)
    c.tick(POSE, _reports())
    f_before = c.f_prev.copy()
    c.set_unit_out(2, True, "lost")
    assert c.f_held[2] == f_before[2]            # its last command: a known load
    c.set_unit_out(2, True, "operator")
    c.set_unit_out(2, False, "lost")
    assert not c.in_service[2]
    c.set_unit_out(2, False, "operator")
    assert c.in_service[2] and c.f_held[2] == 0.0
    with pytest.raises(UsageError, match="reason"):
        c.set_unit_out(0, True, "bored")


def test_a_dof_held_again_restarts_its_reference_at_the_pose(cfg3: PlatformConfig) -> None:
    """While a unit is out, the DoF it alone drove drifts; held again, its reference starts at
    the pose (no step back to the old target), then runs to the target at the profile rate."""
    c = Coordinator(cfg3)
    c.tick(POSE, _reports())
    c.set_unit_out(0, True, "lost")              # unit 0 on +y: rx is not held
    assert "rx" not in c.held_dof_names()
    drifted = (2.5e-3, 40e-6, 0.0)
    c.tick(drifted, _reports())
    c.set_unit_out(0, False, "lost")
    out = c.tick(drifted, _reports())
    rate = cfg3.coordinator.speed_share_rx * cfg3.coordinator.max_unit_speed_mm_s * 1e-3 / \
        float(np.max(np.abs(cfg3.units.y_m)))
    assert out.reference[1] == pytest.approx(40e-6, abs=rate * c.ts)


def test_pose_profile_rate_limits_then_filters(cfg3: PlatformConfig) -> None:
    """(4.1)-(4.4) per DoF: q moves at most ``step`` per tick towards the target, the output
    m(k) = p m(k-1) + g q(k-1) (recomputed here in plain Python)."""
    c = Coordinator(cfg3)
    prof = c.profile
    prof.reset(np.zeros(3))
    prof.target[:] = [1e-4, -2e-5, 3e-5]
    cc = cfg3.coordinator
    v = cc.max_unit_speed_mm_s * 1e-3    # the shared unit speed budget (module doc, 2.)
    steps = [cc.speed_share_z * v * c.ts,
             cc.speed_share_rx * v / float(np.max(np.abs(cfg3.units.y_m))) * c.ts,
             cc.speed_share_ry * v / float(np.max(np.abs(cfg3.units.x_m))) * c.ts]
    pole = math.exp(-cc.profile_omega_c_rad_s * c.ts)
    q, m = [0.0] * 3, [0.0] * 3
    for _ in range(300):
        r, rd, _ = prof.step()
        for k in range(3):
            m[k] = pole * m[k] + (1.0 - pole) * q[k]
            t = float(prof.target[k])
            q[k] = min(q[k] + steps[k], t) if t > q[k] else max(q[k] - steps[k], t)
        np.testing.assert_allclose(r, m, rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(rd, (1.0 - pole) / c.ts * (np.array(q) - m), rtol=1e-9,
                                   atol=1e-15)
