"""The in-process bench's compiled stretches of ticks (lau_platform.runtime.compiled) give the
record of the Python loop bit for bit: across a scheduled setpoint, a coil fault, the blocks
of seeded draws running out, the stretch limit, both actuation delays and both tunings, and
with frames the host rejects (which the Python loop runs).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lau_platform.config import replace_path
from lau_platform.params import BenchConfig
from lau_platform.records import Record
from lau_platform.runtime import InProcessLink, run
from lau_platform.runtime.compiled import STRETCH_MAX_TICKS
from lau_platform.runtime.lockstep import Action, RunResult
from lau_platform.system import system_of
from sim.plant import BenchPlant, LauPlant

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
