"""``simulation.actuation_delay_ticks = 1``: the agent's observer is driven by the command the
plant applies during [k, k+1) (the one sent at k-1), and the loop still meets its targets.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from agents.lau_agent import LauAgent
from lau_platform.config import replace_path
from lau_platform.errors import ConfigError, LauError
from lau_platform.params import BenchConfig
from lau_platform.records import Record
from lau_platform.runtime import InProcessLink, run
from lau_platform.scenarios import RunContext
from lau_platform.scenarios import closed_loop as cl
from lau_platform.signals import ActuatorCommand, SensorFrame
from lau_platform.system import load_config, system_of
from sim.plant import BenchPlant, LauPlant

X0_MM = 2.555        # the nm scenarios' operating point (closed_loop.run_nm_steps)
N_TICKS = 600
STEP_AT = 100        # tick of a +100 nm setpoint step: the coil current moves


def _run(bench: BenchConfig, delay: int) -> tuple[Record, LauAgent, list[tuple[float, float]]]:
    cfg = replace_path(bench, "simulation.actuation_delay_ticks", delay)
    cfg = replace_path(cfg, "magnetic.initial_branch", "up")
    system = system_of(cfg)
    # the Python loop: every tick goes through agent.tick, which the test wraps
    link = InProcessLink(system, "improved", compiled=False)
    agent = link.hosts[0].agent
    assert isinstance(agent, LauAgent)
    inputs: list[tuple[float, float]] = []
    tick = agent.tick

    def recording_tick(frame: SensorFrame) -> ActuatorCommand:
        cmd = tick(frame)
        inputs.append(agent.prediction_inputs())
        return cmd

    agent.tick = recording_tick  # type: ignore[method-assign]
    rec = Record("delay", cfg.meta.seed, {})
    run(system, BenchPlant(LauPlant(cfg, seed=cfg.meta.seed, x0_mm=X0_MM)), link, N_TICKS,
        rec, setup=lambda c: c.units[0].set_setpoint_mm(X0_MM),
        schedule={STEP_AT: lambda c: c.units[0].set_setpoint_mm(X0_MM + 100e-6)})
    return rec, agent, inputs


def _pneumatic_zoh(cfg: BenchConfig) -> tuple[np.ndarray, np.ndarray]:
    """ZOH of G_pneumatic (2.16) = k / (s^2 + a1 s + a0) in companion form, computed here from
    the matrix exponential of the augmented system (independent of lau_model)."""
    p, ts = cfg.pneumatic, cfg.simulation.ts_s
    m = np.zeros((3, 3))
    m[0, 1] = 1.0
    m[1, 0], m[1, 1], m[1, 2] = -p.a0_1_s2, -p.a1_1_s, p.gain_k_1_s2
    e = scipy.linalg.expm(m * ts)
    return e[:2, :2], e[:2, 2]


@pytest.mark.parametrize("delay", [0, 1])
def test_ekf_input_is_the_command_applied_during_the_interval(bench: BenchConfig,
                                                              delay: int) -> None:
    rec, _, inputs = _run(bench, delay)
    k_current = bench.current.k_current
    i_app = rec["applied_current_ma"]
    i_cmd = rec["cmd_current_ma"]
    assert len(inputs) == N_TICKS
    i_ekf = np.array([i for _, i in inputs])
    # The step makes the coil work, so a tick-shifted input would show.
    assert np.ptp(i_cmd[STEP_AT:]) > 1.0                          # mA
    # Current: static actuator model K_current (4.24) of the command applied in [k, k+1).
    np.testing.assert_array_equal(i_ekf, k_current * i_app)
    if delay == 1:
        np.testing.assert_array_equal(i_app[1:], i_cmd[:-1])      # the plant's FIFO
        assert i_app[0] == 0.0                                    # the runtime's hold command
        assert np.max(np.abs(i_ekf[1:] - k_current * i_cmd[1:])) > 0.1
    else:
        np.testing.assert_array_equal(i_app, i_cmd)
    # Pressure: the EKF takes p at k of the ZOH model (4.23), driven by the pressures applied
    # in [0, 1), ..., [k-1, k); the model starts at rest at its first output.
    p_ekf = np.array([p for p, _ in inputs])
    np.testing.assert_array_equal(p_ekf, rec["p_model_bar"])
    ad, bd = _pneumatic_zoh(bench)
    dc = bench.pneumatic.gain_k_1_s2 / bench.pneumatic.a0_1_s2
    s = np.array([p_ekf[0], 0.0])
    p_app = rec["applied_pressure_bar"]
    expect = np.empty(N_TICKS)
    for k in range(N_TICKS):
        expect[k] = s[0]
        s = ad @ s + bd * p_app[k]
    assert dc == pytest.approx(1.0, rel=1e-9)                     # (2.16): k = a0
    np.testing.assert_allclose(p_ekf, expect, rtol=0.0, atol=1e-12)
    if delay == 1:
        # Driven by the sent rather than the applied pressures, the model would be a tick ahead.
        s = np.array([p_ekf[0], 0.0])
        ahead = np.empty(N_TICKS)
        for k in range(N_TICKS):
            ahead[k] = s[0]
            s = ad @ s + bd * rec["cmd_pressure_bar"][k]
        # (a 100 nm step moves the pressure by ~1e-5 bar: the shift is ~1e-7 bar)
        assert np.max(np.abs(ahead - p_ekf)) > 1e-8                 # bar


def test_nm_steps_with_one_tick_delay(bench: BenchConfig) -> None:
    cfg = replace_path(bench, "simulation.actuation_delay_ticks", 1)
    m = cl.run_nm_steps(RunContext(cfg, "config/thesis_bench.toml", cfg.meta.seed, 3.0,
                                   options={"tuning": "improved"})).metrics
    # Fig. 5.6: the 100 nm and 10 nm steps are resolved with the one-tick delay too.
    assert m["step100_measured_nm"] == pytest.approx(100.0, abs=3.0)
    assert m["step10_measured_nm"] == pytest.approx(10.0, abs=2.0)
    assert m["ss_error_p2p_nm"] <= 6.0


def test_delay_other_than_0_or_1_is_refused(bench: BenchConfig) -> None:
    bad = dataclasses.replace(bench, simulation=dataclasses.replace(bench.simulation,
                                                                    actuation_delay_ticks=2))
    with pytest.raises(ConfigError, match="actuation_delay_ticks: expected 0 or 1"):
        LauAgent(bad)
    with pytest.raises(ConfigError, match="actuation_delay_ticks: expected 0 or 1"):
        system_of(bad)


def test_platform_refuses_delay_other_than_0_or_1() -> None:
    cfg = load_config(str(Path(__file__).resolve().parent.parent / "config"
                          / "npps100_4unit.toml"))
    bad = dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation,
                                                                  actuation_delay_ticks=3))
    with pytest.raises(LauError, match="actuation_delay_ticks: expected 0 or 1 ticks, got 3"):
        system_of(bad)
