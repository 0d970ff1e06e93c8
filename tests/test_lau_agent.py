"""The per-LAU agent (agents.lau_agent): platform-mode force bookkeeping, reports, checks; and
its start without a setpoint, which holds where the mover is with no coil transient.

The idle-start loop is the one a simulator runs: ``LauPlant.measure -> LauAgent.tick ->
LauPlant.step``. Its references are physical, not taken from the agent: resting on the O-ring
the base carries the mover, so holding it needs no coil current at all; at an operating point,
the pressure the plant was filled with already carries it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agents.lau_agent import LauAgent
from lau_platform import lau_model
from lau_platform.errors import UsageError
from lau_platform.params import BenchConfig
from lau_platform.platform_params import PlatformConfig
from lau_platform.system import load_config
from sim.plant import LauPlant
from tests.conftest import BENCH_TOML
from tests.platform_cases import floating, run_in_process


def test_agent_platform_mode_bookkeeping(cfg3: PlatformConfig) -> None:
    rec, system, _ = run_in_process(floating(cfg3), 0.3)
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
    _, system_ekf, _ = run_in_process(floating(cfg_ekf), 0.05)
    b = system_ekf.agents[0]
    assert b.report()[2] == b.ekf.x2 and b.report()[2] != system.agents[0].report()[2]


def test_agent_rejects_force_commands_only_in_words() -> None:
    cfg = load_config(str(BENCH_TOML))
    a = LauAgent(cfg)
    with pytest.raises(UsageError, match="expected a number in N"):
        a.set_platform_command_n("abc")  # type: ignore[arg-type]
    assert a.mode == "position"


# ------------------------------------------------------------------ start without a setpoint
TICKS = 5000   # 0.5 s at Ts = 0.1 ms: the mover reached 3.6 mm/s within it when kicked


def _idle_run(bench: BenchConfig, tuning: str, x0_mm: float | None,
              setpoint_at: int | None = None, ticks: int = TICKS
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """(coil current commands mA, positions mm, speeds mm/s, counts lost) of ``ticks``."""
    plant = LauPlant(bench, unit="unit0", seed=bench.meta.seed, x0_mm=x0_mm)
    agent = LauAgent(bench, tuning=tuning)
    i_ma, x_mm, v_mm_s = np.empty(ticks), np.empty(ticks), np.empty(ticks)
    lost = False
    for k in range(ticks):
        if k == setpoint_at:
            agent.set_setpoint_mm(2.5)
        frame = plant.measure()
        lost = lost or frame.ifm_fault
        cmd = agent.tick(frame)
        plant.step(cmd)
        x, v = plant.position_speed()
        i_ma[k], x_mm[k], v_mm_s[k] = cmd.current_ma, x * 1e3, v * 1e3
    return i_ma, x_mm, v_mm_s, lost


@pytest.mark.parametrize("tuning", ["improved", "thesis"])
def test_idle_start_on_the_oring_commands_no_current(bench: BenchConfig, tuning: str) -> None:
    i_ma, x_mm, v_mm_s, lost = _idle_run(bench, tuning, None)
    assert np.all(i_ma == 0.0)                    # resting: the base carries the mover
    assert np.max(np.abs(v_mm_s)) < 1e-6          # it does not move (< 1 nm/s)
    assert np.ptp(x_mm) < 1e-6                    # within 1 nm of where it started
    assert not lost                               # the interferometer keeps its counts


def test_idle_start_at_an_operating_point_holds_it(bench: BenchConfig) -> None:
    i_ma, x_mm, _, lost = _idle_run(bench, "improved", 2.555)
    lsb_ma = bench.dac.current_a.lsb * 1e3
    # the trim of the hold only: a few DAC steps, not a transient of the 1.33 A range
    assert np.max(np.abs(i_ma)) < 50 * lsb_ma
    assert np.max(np.abs(x_mm - 2.555)) < 50e-6   # within 50 nm of the start
    assert not lost


#: The speed limit of a lift (the improved profile's rate keeps a margin below it for the
#: tracking ripple, config/thesis_bench.toml).
SPEED_LIMIT_MM_S = 1.0


def test_a_setpoint_after_an_idle_start_lifts_off_within_the_speed_limit(
        bench: BenchConfig) -> None:
    # 0.5 s idle, then 2.5 mm: the lift from rest the thesis' mm step makes (Fig. 5.1)
    i_ma, x_mm, v_mm_s, lost = _idle_run(bench, "improved", None, setpoint_at=TICKS,
                                         ticks=TICKS + 50_000)
    assert np.all(i_ma[:TICKS] == 0.0)
    assert np.max(np.abs(v_mm_s)) <= SPEED_LIMIT_MM_S
    assert abs(x_mm[-1] - 2.5) < 1e-3             # within 1 um after 5 s
    assert not lost
