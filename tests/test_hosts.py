"""The runtime's rules for untrusted frames and lost peers (lau_platform.runtime.hosts).

Tick windows, sensor / pose / report plausibility, the floating start from the first
measurement, the bounded buffers, and the local hold and landing when the coordinator is
lost: each on the hosts directly, in one process (the same objects the Zenoh processes run).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest

from agents.coordinator import UnitReport
from agents.lau_agent import LauAgent
from lau_platform.errors import FrameError
from lau_platform.params import BenchConfig
from lau_platform.platform_params import PlatformConfig
from lau_platform.runtime.hosts import (
    MAX_PENDING_FORCES,
    RESYNC_RUN,
    TICK_WINDOW,
    Report,
    SensorLimits,
    SignalLog,
    TickWindow,
)
from lau_platform.runtime.units import agent_host, coordinator_host
from lau_platform.signals import AGENT_SIGNALS, SensorFrame
from lau_platform.system import system_of
from sim.platform_plant import PlatformPlant
from tests.platform_cases import floating


def _floating(cfg: PlatformConfig, x0_mm: float, **control: float) -> PlatformConfig:
    return dataclasses.replace(floating(cfg, x0_mm),
                               control=dataclasses.replace(cfg.control, **control))


# --- tick windows ----------------------------------------------------------------------------

def test_tick_window_accepts_the_next_ticks_and_never_adopts_a_far_one() -> None:
    w = TickWindow(step=10)
    assert w.admit(500) == ""                       # the first tick syncs the window
    assert "multiple of 10" in w.admit(505)
    assert w.admit(510) == "" and w.admit(530) == ""  # a gap: frames lost
    for far in (10**18, 10**15, 530 + 10 * TICK_WINDOW + 10):
        assert "too far ahead" in w.admit(far)
    for past in (530, 0, 520):
        assert "stale or duplicate" in w.admit(past)
    assert w.last == 530
    assert w.admit(530 + 10 * TICK_WINDOW) == ""    # the edge of the window is inside


def test_tick_window_resyncs_only_to_a_run_of_ticks_after_a_stall() -> None:
    w = TickWindow()
    w.admit(10**15)                                  # a spoofed first tick was adopted
    # a restarted stream far behind: refused while the receiver is not stalled ...
    assert all(w.admit(k) for k in range(100, 100 + 2 * RESYNC_RUN))
    # ... and, stalled, neither lone far ticks nor unrelated ones are adopted ...
    assert w.admit(7, stalled=True) and w.admit(9000, stalled=True) and w.admit(3, stalled=True)
    # ... only RESYNC_RUN consecutive ones
    got = [w.admit(k, stalled=True) for k in range(200, 200 + RESYNC_RUN)]
    assert all(got[:-1]) and got[-1] == "" and w.last == 200 + RESYNC_RUN - 1
    assert w.admit(200 + RESYNC_RUN) == ""


# --- sensor plausibility ---------------------------------------------------------------------

def test_sensor_limits_follow_the_travel_the_count_loss_speed_and_the_pressure_range(
        bench: BenchConfig) -> None:
    lim = SensorLimits.of(bench)
    ts = bench.simulation.ts_s
    good = SensorFrame(100, 2.5e6, False, 2500.0, 0.45)
    assert lim.check(good, None) == ""
    # one tick later: a step of 1.9 mm/s passes, one of twice the count-loss limit does not
    v_ok = 1.9e6 * ts
    v_bad = 2.0 * bench.interferometer.max_speed_mm_s * 1e6 * ts + 100.0
    assert lim.check(good._replace(tick=101, x_ifm_nm=2.5e6 + v_ok), good) == ""
    assert "count-loss" in lim.check(good._replace(tick=101,
                                                         x_ifm_nm=2.5e6 + v_bad), good)
    # with the count-loss flag the interferometer reading is not used: no speed check on it
    assert lim.check(good._replace(tick=101, x_ifm_nm=9e6, ifm_fault=True),
                     good) == ""
    for bad, why in ((good._replace(x_ifm_nm=1e300), "positions"),
                     (good._replace(x_enc_um=-2000.0), "positions"),
                     (good._replace(x_ifm_nm=(bench.contact.limiter_mm + 1.5) * 1e6),
                      "positions"),
                     (good._replace(p_sensor_bar=50.0), "pressure"),
                     (good._replace(p_sensor_bar=-3.0), "pressure")):
        assert why in lim.check(bad, None)
    # the encoder: 1 m/s is not physical for the mover
    far = good._replace(tick=101, x_enc_um=2500.0 + 200.0, x_ifm_nm=2.7e6,
                              ifm_fault=True)
    assert "encoder step" in lim.check(far, good)


def test_an_implausible_frame_never_reaches_the_estimator(bench: BenchConfig) -> None:
    """x = 1e300 for 0.1 s: the host ticks the agent on its own prediction each time; the
    estimate stays at the unit's height and the commands stay inside their ranges."""
    host = agent_host(system_of(bench), 0, "improved")
    ref = LauAgent(bench, tuning="improved", unit="unit0")
    frame = SensorFrame(0, 2.5e6, False, 2500.0, 0.45)
    for k in range(50):
        f = frame._replace(tick=k)
        assert host.tick(f)[0] == ref.tick(f)
    n_bad = 1000
    for k in range(50, 50 + n_bad):
        bad = frame._replace(tick=k, x_ifm_nm=1e300, x_enc_um=1e300)
        cmd, _ = host.tick(bad)
        # the reference: the same agent fed a frame at its own predicted position
        x_prior_nm = ref.report()[0] * 1e6
        want = ref.tick(frame._replace(tick=k, x_ifm_nm=x_prior_nm,
                                            x_enc_um=x_prior_nm * 1e-3))
        assert cmd == want and host.last_rejection
    assert host.implausible == n_bad
    x_hat_mm = host.agent.report()[0]
    assert math.isfinite(x_hat_mm) and abs(x_hat_mm - 2.5) < 0.1
    p = bench.dac.pressure_bar
    assert p.min_value <= cmd.pressure_bar <= p.max_value
    # and the first frame of an agent cannot be replaced: refused
    fresh = agent_host(system_of(bench), 0, "improved")
    with pytest.raises(FrameError, match="first frame"):
        fresh.tick(frame._replace(x_ifm_nm=1e300))


# --- floating start and force bookkeeping ----------------------------------------------------

def test_floating_start_is_decided_from_the_first_measurement(cfg3: PlatformConfig) -> None:
    """Above the O-ring contact height a unit starts from the force it delivers (also when its
    first frame is not tick 0: a restarted agent); resting, from zero."""
    system = system_of(cfg3)
    contact_nm = cfg3.control.oring_contact_mm * 1e6
    for tick, x_nm, afloat in ((0, 2.5e6, True), (123450, 2.5e6, True),
                               (123457, contact_nm * 0.5, False)):
        host = agent_host(system, 1, "improved")
        frame = SensorFrame(tick, x_nm, False, x_nm * 1e-3, 0.38)
        ref = LauAgent(cfg3.unit_bench_config(1), tuning="improved", unit="unit1")
        want = ref.platform_force_from_frame_n(frame) if afloat else 0.0
        assert host.force_ready(tick)         # the first frame never waits for a force
        _, rep = host.tick(frame)
        assert host.f_start_n == want and host.force_n == want
        if tick % system.ratio == 0:
            assert rep is not None and rep.f_unit_n == want


def test_force_commands_are_bounded_and_the_next_one_is_never_pushed_out(
        cfg3: PlatformConfig) -> None:
    system = system_of(cfg3)
    ratio = system.ratio
    host = agent_host(system, 0, "improved")
    host.tick(SensorFrame(0, 30.0, False, 0.0, 0.0))
    assert host.offer_force(0, 40.0) == ""                       # waiting for the real one
    assert host.offer_force(0, 1.5) == ""                        # the newest of a tick counts
    assert "too far ahead" in host.offer_force(10**15, 5.0)
    assert "multiple" in host.offer_force(ratio + 3, 5.0)
    for c in range(ratio, ratio * (TICK_WINDOW + 1), ratio):     # a flood inside the window
        host.offer_force(c, 99.0)
    assert len(host._forces) <= MAX_PENDING_FORCES
    assert host.force_ready(1) and host.force_n == 1.5           # the one needed next survived
    assert "new coordinator tick" in host.offer_force(0, 7.0)    # in force: not replaced


def test_signal_log_is_bounded_and_says_so(cfg3: PlatformConfig) -> None:
    log = SignalLog(AGENT_SIGNALS)
    log.start(10, max_rows=5)
    row = tuple(float(i) for i in range(len(AGENT_SIGNALS)))
    for k in range(10, 20):
        log.append_at(k, row)
    log.append_at(12, row)                   # a row already logged is not logged again
    assert len(log) == 5 and log.overflow


# --- the coordinator's side ------------------------------------------------------------------

def _reports(x_mm: float, n: int, tick: int = 0) -> list[Report]:
    return [Report(tick, UnitReport(x_mm, 0.0, 0.0, False), 7.9) for _ in range(n)]


def test_implausible_poses_and_reports_are_replaced_by_the_last_plausible_ones(
        cfg3: PlatformConfig) -> None:
    """A replaced pose or report gives exactly the commands of the last plausible one."""
    system = system_of(cfg3)
    ratio = system.ratio
    pose = (2.5e-3, 1e-6, -1e-6)
    bad_inputs = [((5.0, 0.0, 0.0), None, 1),                        # z = 5 m
                  ((2.5e-3 + 5e-3, 0.0, 0.0), None, 1),               # 5 mm in one tick
                  (pose, [Report(0, UnitReport(1e300, 0.0, 0.0, False), 7.9)] * 3, 3),
                  (pose, [Report(0, UnitReport(2.5, 0.0, 1e5, False), 7.9)] * 3, 3)]
    for bad_pose, bad_reps, n_bad in bad_inputs:
        host, ref = coordinator_host(system), coordinator_host(system)
        for h in (host, ref):
            h.tick(0, pose, _reports(2.5, 3))
        got = host.tick(ratio, bad_pose, bad_reps or _reports(2.5, 3, ratio))
        want = ref.tick(ratio, pose, _reports(2.5, 3, ratio))
        assert np.array_equal(got, want) and host.implausible == n_bad and host.last_rejection
    with pytest.raises(FrameError, match="first pose"):
        coordinator_host(system).tick(0, (5.0, 0.0, 0.0), _reports(2.5, 3))


def test_a_lost_unit_stands_in_with_its_height_from_the_pose(cfg3: PlatformConfig) -> None:
    system = system_of(cfg3)
    host = coordinator_host(system)
    pose = (2.5e-3, 20e-6, -10e-6)
    host.tick(0, pose, _reports(2.5, 3))
    rep = host.lost_report(1, system.ratio, pose)
    x, y = cfg3.units.x_m[1], cfg3.units.y_m[1]
    assert rep.unit.x_mm == pytest.approx((2.5e-3 + y * 20e-6 + x * 10e-6) * 1e3, abs=1e-12)
    assert rep.unit.v_mm_s == 0.0 and rep.unit.f_dist_n == 0.0
    assert rep.f_unit_n == host.coord.f_prev[1]
    host.set_unit_lost(1, True)
    assert list(host.coord.in_service) == [True, False, True]
    host.set_unit_lost(1, False)
    assert list(host.coord.in_service) == [True, True, True]


# --- coordinator lost: hold, land, take-over -------------------------------------------------

def _run(cfg: PlatformConfig, n: int, k_lost: int, k_back: int,
         late: Callable[[int, int], bool] = lambda _k, _i: False) -> np.ndarray:
    """The platform in one process; from ``k_lost`` to ``k_back`` no coordinator (every host
    holds locally, as its agent process does), then a fresh coordinator whose commands of
    coordinator tick k reach unit i too late to be used where ``late(k, i)``. Returns rows
    (tick, z m, rx rad, ry rad)."""
    system = system_of(cfg)
    hosts = [agent_host(system, i, "improved") for i in range(system.n)]
    coord = coordinator_host(system)
    coord.coord.set_target(z_m=cfg.units.x0_mm * 1e-3, rx_rad=0.0, ry_rad=0.0)
    plant = PlatformPlant(cfg)
    rows = []
    for k in range(n):
        if k == k_back:
            coord = coordinator_host(system)
        frames = plant.measure()
        cmds, reports = [], []
        for h, frame in zip(hosts, frames, strict=True):
            if not h.force_ready(k):
                h.hold_locally(k)
            cmd, rep = h.tick(frame)
            cmds.append(cmd)
            if rep is not None:
                reports.append(rep)
        if k % system.ratio == 0 and not k_lost <= k < k_back:
            forces = coord.tick(k, plant.measure_pose(), reports)
            for i, (h, f) in enumerate(zip(hosts, forces, strict=True)):
                if not late(k, i):
                    h.offer_force(k, float(f))
        plant.step(cmds)
        rows.append((k, *plant.pose))
    return np.array(rows)


def test_coordinator_lost_units_hold_then_land_and_a_new_coordinator_takes_over(
        cfg3: PlatformConfig) -> None:
    """Floating at 0.3 mm; coordinator lost at tick 200: the units hold their heights (z
    within +-20 nm of where it was for the 10 ms hold), then land at the configured 0.5 mm/s
    (never faster than 1 mm/s), and a coordinator that comes back mid-descent takes over
    where the platform is: it stops within a few um, no bump."""
    ts = cfg3.simulation.ts_s
    hold_s, speed = 0.01, 0.5
    cfg = _floating(cfg3, 0.3, coordinator_lost_hold_s=hold_s, landing_speed_mm_s=speed)
    k_lost, k_land = 200, 200 + round(hold_s / ts)
    k_back = k_land + 1500
    rows = _run(cfg, k_back + 600, k_lost, k_back)
    z_um = rows[:, 1] * 1e6
    v = np.diff(rows[:, 1]) / ts * 1e3                         # mm/s
    hold = z_um[k_lost:k_land] - z_um[k_lost - 1]
    assert np.max(np.abs(hold)) < 0.02
    assert -np.min(v[k_lost:k_back]) < 1.0
    steady = v[k_land + 1000:k_back]                            # after the speed step
    assert np.mean(steady) == pytest.approx(-speed, rel=0.15)
    after = z_um[k_back:] - z_um[k_back]
    assert np.min(after) > -5.0 and np.max(after) < 5.0        # stops where it is
    assert np.max(np.abs(v[k_back:])) <= np.max(np.abs(v[k_back - 10:k_back])) + 0.05
    assert np.max(np.abs(rows[:, 2:])) < 5e-6                   # tip and tilt stay level


def test_a_new_coordinator_whose_first_commands_come_late_takes_over_where_the_units_follow(
        cfg3: PlatformConfig) -> None:
    """The new coordinator's commands of its first 8 ticks come too late for units 1 and 2,
    of its first 5 for unit 0 (they go on landing on their own meanwhile, one of them
    following earlier): once the last unit follows, the platform's descent is stopped along
    the profile a few um lower and it stays there, level; it does not go back up to where
    the coordinator came."""
    ts = cfg3.simulation.ts_s
    cfg = _floating(cfg3, 0.3, coordinator_lost_hold_s=0.01, landing_speed_mm_s=0.5)
    ratio = system_of(cfg).ratio
    k_back = 200 + 100 + 1500
    k_all = k_back + 8 * ratio              # the first command every unit applies

    def late(k: int, i: int) -> bool:
        return k >= k_back and k < k_back + (5 if i == 0 else 8) * ratio

    rows = _run(cfg, k_all + 600, 200, k_back, late)
    v = np.diff(rows[:, 1]) / ts * 1e3                          # mm/s
    assert np.mean(v[k_back:k_all - ratio]) < -0.3              # it was still landing
    after = rows[k_all + 1:] - rows[k_all]
    # z stops from 0.5 mm/s within 5 um and never rises towards the 4 um higher pose where
    # the coordinator started (m)
    assert np.min(after[:, 1]) > -5e-6 and np.max(after[:, 1]) < 0.5e-6
    assert np.ptp(after[-300:, 1]) < 0.3e-6                     # settled
    assert np.max(np.abs(after[:, 2:])) < 1e-6                  # tip and tilt stay (rad)


def test_landing_ends_on_the_o_rings_below_1_mm_s(cfg3: PlatformConfig) -> None:
    ts = cfg3.simulation.ts_s
    cfg = _floating(cfg3, 0.08, coordinator_lost_hold_s=0.005, landing_speed_mm_s=0.5)
    rows = _run(cfg, 2400, 100, 10**9)
    v = np.diff(rows[:, 1]) / ts * 1e3
    assert -np.min(v) < 1.0
    z_um = rows[-1, 1] * 1e6
    assert z_um < cfg3.contact.oring_free_mm * 1e3 and np.max(np.abs(v[-200:])) < 0.01
