"""The per-LAU agent in platform mode (agents.lau_agent): force bookkeeping, reports, checks."""

from __future__ import annotations

import dataclasses

import pytest

from agents.lau_agent import LauAgent
from lau_platform import lau_model
from lau_platform.errors import UsageError
from lau_platform.platform_params import PlatformConfig
from lau_platform.system import load_config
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
