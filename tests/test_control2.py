"""Issue 3 follow-up: coil desaturation of the split, the agent's equilibrium start, nm targets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from agents.lau_agent import LauAgent
from lau_platform.design import derive_design
from lau_platform.errors import DesignError
from lau_platform.frequency_split import FrequencySplit, design_split
from lau_platform.scenarios import RunContext
from lau_platform.scenarios import closed_loop as cl

TS = 1e-4


def test_desaturated_complement_is_1_minus_l_times_discrete_washout() -> None:
    # Independent form of the split with desaturation g (frequency_split module doc): the coil
    # share is (1 - L(z)) (z - 1) / (z - 1 + g Ts); the pneumatic share is the rest of tau.
    g = 5.0
    d = design_split(3, 3.0, TS, g)
    rng = np.random.default_rng(7)
    tau = 14.0 + 0.01 * np.cumsum(rng.standard_normal(20000)) + 0.05 * rng.standard_normal(20000)
    fs = FrequencySplit(d, 0.0)
    out = np.array([fs.step(float(v)) for v in tau])
    sos = signal.butter(3, 3.0, fs=1 / TS, output="sos")
    high = tau - signal.sosfilt(sos, tau)                                    # (3.38)
    ref = signal.lfilter([1.0, -1.0], [1.0, -(1.0 - g * TS)], high)
    assert np.allclose(out[:, 1], ref, rtol=0, atol=1e-9)
    assert np.allclose(out[:, 0] + out[:, 1], tau, rtol=0, atol=1e-12)


def test_desaturation_removes_the_coil_force_time_integral_of_a_step() -> None:
    # Thesis split: int (1 - L) step dt = lim_{s->0} (1 - L(s))/s = 2/w_c for the 3rd-order
    # Butterworth (L = 1/(1 + 2s/w + 2s^2/w^2 + s^3/w^3)): 0.1061 s at 3 Hz. With g > 0 the
    # complement has a double zero at DC: the integral vanishes.
    n = 200000                                   # 20 s
    step = np.ones(n)
    for g, expect in ((0.0, 2.0 / (2 * math.pi * 3.0)), (5.0, 0.0)):
        fs = FrequencySplit(design_split(3, 3.0, TS, g), 0.0)
        integral = sum(fs.step(1.0)[1] for _ in step) * TS
        assert integral == pytest.approx(expect, abs=2e-4)


def test_desaturation_rate_must_stay_below_the_split_cutoff() -> None:
    with pytest.raises(DesignError, match="below the split cut-off"):
        design_split(3, 3.0, TS, 30.0)


def test_thesis_tuning_keeps_the_printed_split(bench) -> None:
    assert derive_design(bench, "thesis").split.desat_gain == 0.0
    assert derive_design(bench, "improved").split.desat_gain > 0.0


@pytest.mark.parametrize("tuning", ["thesis", "improved"])
def test_agent_starts_in_equilibrium_at_the_operating_point(bench, tuning) -> None:
    from sim.plant import LauPlant

    cfg = cl._plant_config(bench, 2.555)
    plant = LauPlant(cfg, x0_mm=2.555)
    agent = LauAgent(bench, tuning=tuning)
    agent.set_setpoint_mm(2.555)
    cmd = agent.tick(plant.measure())
    s = agent.signals()
    # (4.68) on the first tick returns the force of the measured holding pressure, A p0 (up to
    # the PI's response to the sub-nm read noise); the hysteresis offset is ~0.5 N.
    p0 = plant.measure().p_sensor_bar
    assert s["tau_c_n"] == pytest.approx(p0 * bench.plant.area_m2 * 1e5, abs=1e-5)
    lsb = bench.dac.pressure_bar.lsb
    assert abs(cmd.pressure_bar - plant.initial_pressure_bar) <= 1.5 * lsb
    assert abs(cmd.current_ma) < 0.05
    plant.step(cmd)
    dev = 0.0
    for _ in range(3000):                        # 0.3 s: no start-up transient
        plant.step(agent.tick(plant.measure()))
        dev = max(dev, abs(plant.position_speed()[0] * 1e9 - 2.555e6))
    assert dev < 100.0                           # nm; the pre-roll start moved mm


@pytest.mark.parametrize("tuning", ["thesis", "improved"])
def test_agent_signals_are_the_blocks_of_fig_4_1_in_schema_order(bench, tuning) -> None:
    from lau_platform.signals import AGENT_SIGNALS
    from sim.plant import LauPlant

    plant = LauPlant(cl._plant_config(bench, 2.555), x0_mm=2.555)
    agent = LauAgent(bench, tuning=tuning)
    agent.set_setpoint_mm(2.555 + 200e-6)
    for _ in range(400):                          # the coil works during the step
        cmd = agent.tick(plant.measure())
        plant.step(cmd)
    s = agent.signals()
    assert tuple(s) == AGENT_SIGNALS.names
    assert agent.signal_values() == tuple(s.values())
    assert (s["cmd_pressure_bar"], s["cmd_current_ma"]) == (cmd.pressure_bar, cmd.current_ma)
    assert abs(s["f_high_n"]) > 1e-4
    # (3.37)-(3.38): the split keeps the total; (3.40), (3.41) with (2.15) at x_hat as printed;
    # (3.59): 1/K_current = 1.0955 (printed to 5 digits)
    k_motor = np.polyval([-0.0002, 0.0052, -0.0617, 0.3445, -0.9160, 1.1171, 2.7123],
                         s["x_hat_nm"] * 1e-6)
    assert s["f_low_n"] + s["f_high_n"] == pytest.approx(s["tau_c_n"], abs=1e-12)
    assert s["u_c_pressure_bar"] == pytest.approx(s["f_low_n"] / 3.1466e-4 / 1e5, rel=1e-12)
    assert s["u_c_current_ma"] == pytest.approx(1e3 * s["f_high_n"] / k_motor, rel=1e-12)
    assert s["u_current_ma"] == pytest.approx(1.0955 * s["u_c_current_ma"], rel=5e-5)
    assert s["r_nm"] == pytest.approx(2.555e6 + 200.0, abs=1e-6)


def test_nm_steps_improved_resolves_10_nm(bench) -> None:
    m = cl.run_nm_steps(RunContext(bench, "config/thesis_bench.toml", bench.meta.seed, 3.0,
                                   options={"tuning": "improved"})).metrics
    assert m["step100_measured_nm"] == pytest.approx(100.0, abs=3.0)
    assert m["step10_measured_nm"] == pytest.approx(10.0, abs=2.0)
    assert m["ss_error_p2p_nm"] <= 5.0
    assert m["coil_current_peak_ma"] < 10.0      # no reference-acceleration pulse


def test_plot_draws_every_closed_loop_figure(bench, tmp_path) -> None:
    pytest.importorskip("matplotlib")
    from lau_platform.plotting import plot_record

    short = {cl.run_dca_open_loop: 0.2, cl.run_mm_step: 0.3, cl.run_nm_steps: 0.3,
             cl.run_hold: 0.2}
    names = set()
    for fn, dur in short.items():
        res = fn(RunContext(bench, "config/thesis_bench.toml", bench.meta.seed, dur,
                            options={"tuning": "improved"}))
        res.record.meta["metrics"] = res.metrics
        paths = res.record.save(tmp_path / res.record.scenario, mat=False)
        for p in plot_record(paths[0], tmp_path):
            assert p.stat().st_size > 10_000          # a drawn PNG, not an empty canvas
            names.add(p.name.split("_")[0] + "_" + p.name.split("_")[1])
    expected = {"fig3_5", "fig3_6"} | {f"fig5_{i}" for i in range(1, 9)}
    assert expected <= names
