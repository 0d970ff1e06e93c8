"""The in-process compiled stretches of ticks (lau_platform.runtime.compiled) give the record
of the Python loop bit for bit. The bench: across a scheduled setpoint, a coil fault, the
blocks of seeded draws running out, the stretch limit, both actuation delays and both
tunings, and with frames the host rejects (which the Python loop runs). The platform: its
ticks and its coordinator's, across a tilt step and a coil fault, both delays, with poses
and reports the coordinator host rejects and with a beam's block of draws used up (which
Python handles).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest

from lau_platform.config import replace_path
from lau_platform.params import BenchConfig
from lau_platform.platform_params import PlatformConfig
from lau_platform.records import Record
from lau_platform.runtime import InProcessLink, run
from lau_platform.runtime.compiled import STRETCH_MAX_TICKS
from lau_platform.runtime.lockstep import Action, RunResult
from lau_platform.system import system_of
from sim.draws import BLOCK
from sim.plant import BenchPlant, LauPlant
from sim.platform_plant import PlatformPlant
from tests.platform_cases import floating

X0_MM = 2.555
#: Longer than a stretch (10000) and than a block of draws (4096), with events inside.
N_TICKS = 12_500
STEP_AT = 3000
FAULT_AT = 9000


def _run(cfg: BenchConfig, tuning: str, compiled: bool, schedule: dict[int, Action],
         limits: dict[str, float] | None = None) -> tuple[Record, RunResult, InProcessLink]:
    system = system_of(cfg)
    link = InProcessLink(system, tuning, compiled=compiled)
    if limits:
        host = link.hosts[0]
        assert host.rules is not None
        host.rules = dataclasses.replace(
            host.rules, limits=dataclasses.replace(host.rules.limits, **limits))
    rec = Record("compiled", cfg.meta.seed, {})
    res = run(system, BenchPlant(LauPlant(cfg, seed=cfg.meta.seed, x0_mm=X0_MM)), link,
              N_TICKS, rec, setup=lambda c: c.units[0].set_setpoint_mm(X0_MM),
              schedule=schedule)
    return rec, res, link


def _assert_same(a: Record, b: Record) -> None:
    assert list(a.signals) == list(b.signals) and len(a.signals) > 30
    for name in a.signals:
        assert np.array_equal(a[name], b[name], equal_nan=True), name


def _events() -> dict[int, Action]:
    return {STEP_AT: lambda c: c.units[0].set_setpoint_mm(X0_MM + 100e-6),
            FAULT_AT: lambda c: c.plant.set_coil_fault(0)}


@pytest.mark.parametrize(("tuning", "delay"), [("improved", 0), ("thesis", 1)])
def test_compiled_stretches_give_the_python_loops_record(bench: BenchConfig, tuning: str,
                                                         delay: int) -> None:
    cfg = replace_path(bench, "magnetic.initial_branch", "up")
    cfg = replace_path(cfg, "simulation.actuation_delay_ticks", delay)
    slow, slow_res, _ = _run(cfg, tuning, False, _events())
    fast, fast_res, _ = _run(cfg, tuning, True, _events())
    assert slow_res.stats["compiled_ticks"] == 0
    # all but the first tick and the two events' ticks, in stretches of at most 10000
    assert fast_res.stats["compiled_ticks"] == N_TICKS - 3
    assert N_TICKS > STRETCH_MAX_TICKS
    _assert_same(slow, fast)
    # the step moved the unit and the fault emptied the coil: the events took effect
    z = fast["x_true_nm"]
    assert z[FAULT_AT - 1] - z[STEP_AT - 1] == pytest.approx(100.0, abs=10.0)
    assert fast["i_true_ma"][-1] == 0.0 and np.any(fast["i_true_ma"][:FAULT_AT] != 0.0)


def test_frames_the_host_rejects_run_through_python_with_the_same_record(
        bench: BenchConfig) -> None:
    cfg = replace_path(bench, "magnetic.initial_branch", "up")
    probe, _, _ = _run(cfg, "improved", False, {})
    # a pressure limit the sensor crosses in about 1 % of the ticks
    p_hi = float(np.quantile(probe["p_sensor_bar"][100:], 0.99))
    slow, _, slow_link = _run(cfg, "improved", False, {}, {"p_hi_bar": p_hi})
    fast, fast_res, fast_link = _run(cfg, "improved", True, {}, {"p_hi_bar": p_hi})
    rejected = slow_link.hosts[0].implausible
    assert rejected > 0.002 * N_TICKS
    assert fast_link.hosts[0].implausible == rejected
    assert fast_res.stats["compiled_ticks"] < N_TICKS - rejected
    _assert_same(slow, fast)


def _run_platform(cfg: PlatformConfig, compiled: bool, n: int, schedule: dict[int, Action],
                  prepare: Callable[[InProcessLink, PlatformPlant], None] | None = None
                  ) -> tuple[Record, RunResult, InProcessLink]:
    system = system_of(cfg)
    rec = Record("compiled", cfg.meta.seed, {})
    plant = PlatformPlant(cfg)
    link = InProcessLink(system, "improved", compiled=compiled)
    if prepare is not None:
        prepare(link, plant)
    res = run(system, plant, link, n, rec,
              setup=lambda c: c.coordinator.set_target(2.5e-3, 0.0, 0.0), schedule=schedule)
    return rec, res, link


@pytest.mark.parametrize("delay", [0, 1])
def test_platform_stretches_between_coordinator_ticks_give_the_python_loops_record(
        cfg3: PlatformConfig, delay: int) -> None:
    cfg = replace_path(floating(cfg3, 2.5), "simulation.actuation_delay_ticks", delay)
    n, tilt_at, fault_at = 6000, 1003, 4007       # events off the coordinator's grid too
    schedule: dict[int, Action] = {
        tilt_at: lambda c: c.coordinator.set_target(rx_rad=20e-6),
        fault_at: lambda c: c.plant.set_coil_fault(0)}
    slow, slow_res, slow_link = _run_platform(cfg, False, n, dict(schedule))
    fast, fast_res, fast_link = _run_platform(cfg, True, n, dict(schedule))
    ratio = round(1.0 / (cfg.coordinator.rate_hz * cfg.simulation.ts_s))     # 10
    # every tick but the first and the two events'; the coordinator's between the units'
    assert fast_res.stats["compiled_ticks"] == n - 3
    assert fast_res.stats["coordinator_ticks"] == n // ratio
    # the coordinator's too, but the take-over's two (the first, and the one that finds
    # every unit following) and the one that sees unit 0's fault and takes it out of service
    assert fast_res.stats["compiled_coordinator_ticks"] == n // ratio - 3
    assert slow_res.stats["compiled_ticks"] == 0
    assert slow_res.stats["compiled_coordinator_ticks"] == 0
    _assert_same(slow, fast)
    _assert_same_state(slow_link, fast_link)
    rx = fast["rx_true_nrad"]
    assert rx[tilt_at - 1] == pytest.approx(0.0, abs=2000.0) and rx[-1] > 10e3   # nrad
    assert fast["u0_i_true_ma"][-1] == 0.0


def test_implausible_poses_and_reports_run_through_python_with_the_same_record(
        cfg3: PlatformConfig) -> None:
    # a highest plausible unit height 1 nm above the target: about a third of the poses
    # and some of the units' reports are implausible (the coordinator host replaces them)
    cfg = replace_path(floating(cfg3, 2.5), "simulation.actuation_delay_ticks", 1)
    n = 3000

    def tight(link: InProcessLink, plant: PlatformPlant) -> None:
        assert link.coordinator is not None
        link.coordinator._x_hi_mm = 2.5 + 1e-6

    slow, _, slow_link = _run_platform(cfg, False, n, {}, tight)
    fast, fast_res, fast_link = _run_platform(cfg, True, n, {}, tight)
    assert slow_link.coordinator is not None and fast_link.coordinator is not None
    assert fast_link.coordinator.implausible == slow_link.coordinator.implausible > 20
    assert 0 < fast_res.stats["compiled_coordinator_ticks"] < n // 10 - 20
    _assert_same(slow, fast)
    _assert_same_state(slow_link, fast_link)


def _assert_same_state(a: InProcessLink, b: InProcessLink) -> None:
    """What the runs leave in the Python objects: the coordinator's last output, the host's
    last plausible pose and reports (what replaces the next implausible ones), the units'
    forces in force."""
    ca, cb = a.coordinator, b.coordinator
    assert ca is not None and cb is not None
    assert ca.coord.telemetry() == cb.coord.telemetry()
    assert ca.coord.tick_count == cb.coord.tick_count
    ga, gb = ca.good_pose, cb.good_pose
    assert ga is not None and gb is not None and ga[0] == gb[0]
    np.testing.assert_array_equal(ga[1], gb[1])
    assert ca._good == cb._good
    assert [(h.force_tick, h.force_n) for h in a.hosts] == [(h.force_tick, h.force_n)
                                                           for h in b.hosts]


def test_a_used_up_block_of_beam_draws_is_refilled_between_compiled_coordinator_ticks(
        cfg3: PlatformConfig) -> None:
    cfg = floating(cfg3, 2.5)
    n = 3000

    def nearly_used_up(link: InProcessLink, plant: PlatformPlant) -> None:
        # 50 draws left in each beam's (unfilled, zero) block: the 51st coordinator tick finds
        # them used up, the first refill comes from the seeded generators
        plant.ifm.draws[:, 0] = BLOCK - 50

    slow, _, _ = _run_platform(cfg, False, n, {}, nearly_used_up)
    fast, fast_res, _ = _run_platform(cfg, True, n, {}, nearly_used_up)
    # the take-over's two ticks and the refill's run in Python
    assert fast_res.stats["compiled_coordinator_ticks"] == n // 10 - 3
    _assert_same(slow, fast)
