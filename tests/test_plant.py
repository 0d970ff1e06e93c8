"""LauPlant as a whole (sim.plant): interface, determinism, step halving, equilibria, faults,
independence from the agents.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lau_platform.config import replace_path
from lau_platform.errors import ModelError, UsageError
from lau_platform.params import BenchConfig
from lau_platform.platform_params import PlatformConfig
from lau_platform.signals import BENCH_TRUTH, SENSOR_SIGNALS, ActuatorCommand, SensorFrame
from lau_platform.transport.codec import decode_sensor, encode_sensors
from sim.lau_dynamics import rk4_substep_reference
from sim.magnetic import build_curves
from sim.plant import _X, BenchPlant, LauPlant, PlantTruth, coil_open

W_N = 1.3174 * 9.81


A_M2 = 3.1466e-4


def _commands(n: int, seed: int = 0, p0: float = 0.46) -> list[tuple[float, float]]:
    rng = np.random.default_rng(seed)
    p = p0 + 0.01 * np.repeat(rng.standard_normal(n // 500 + 1), 500)[:n]
    i = 50.0 * np.repeat(rng.standard_normal(n // 300 + 1), 300)[:n]
    return list(zip(p.tolist(), i.tolist(), strict=True))


def _run(plant: LauPlant, cmds: list[tuple[float, float]], rep: int = 1
         ) -> tuple[list[SensorFrame], np.ndarray]:
    frames, xs = [], []
    for p, i in cmds:
        frames.append(plant.measure())
        xs.append(plant.truth().x_m)
        for _ in range(rep):
            plant.step(ActuatorCommand(plant.tick, p, i))
    return frames, np.asarray(xs)


def test_public_interface(bench: BenchConfig) -> None:
    plant = LauPlant(bench, unit="unit0", seed=None, x0_mm=None)
    assert plant.ts_s == bench.simulation.ts_s and plant.tick == 0
    fr = plant.measure()
    assert isinstance(fr, SensorFrame) and fr.tick == 0
    assert plant.measure() is fr                       # same sample, same frame
    plant.step(ActuatorCommand(0, 0.2, 10.0))
    assert plant.tick == 1 and plant.measure().tick == 1
    tr = plant.truth()
    assert isinstance(tr, PlantTruth)
    assert tr.t_s == pytest.approx(bench.simulation.ts_s)
    assert tr.f_coil_n == pytest.approx(tr.k_motor_n_a * tr.i_a)
    assert tr.p_bar == plant.measure().p_sensor_bar
    with pytest.raises(AttributeError):         # immutable
        tr.x_m = 1.0  # type: ignore[misc]


def test_same_seed_same_record_bit_for_bit(bench: BenchConfig) -> None:
    cmds = _commands(3000)
    fa, xa = _run(LauPlant(bench, x0_mm=2.5), cmds)
    fb, xb = _run(LauPlant(bench, x0_mm=2.5), cmds)
    assert fa == fb
    assert np.array_equal(xa, xb)
    fc, xc = _run(LauPlant(bench, x0_mm=2.5, seed=bench.meta.seed + 1), cmds)
    assert fc != fa and not np.array_equal(xa, xc)
    fd, _ = _run(LauPlant(bench, x0_mm=2.5, unit="unit1"), cmds)   # streams per unit
    assert fd != fa


def test_halving_the_integration_step_changes_1s_by_less_than_1nm(bench: BenchConfig) -> None:
    cmds = _commands(10_000, seed=4)
    _, x2 = _run(LauPlant(bench, x0_mm=2.5), cmds)
    cfg4 = replace_path(bench, "simulation.substeps", 2 * bench.simulation.substeps)
    _, x4 = _run(LauPlant(cfg4, x0_mm=2.5), cmds)
    assert np.ptp(x2) > 50e-6                       # a real trajectory (> 50 um of motion)
    assert np.max(np.abs(x2 - x4)) < 1e-9


def test_halving_the_sample_time_changes_1s_by_less_than_1nm(bench: BenchConfig) -> None:
    """Same continuous-time input (each command held for two half samples), d_p off."""
    cfg = replace_path(bench, "pressure_disturbance.enabled", False)
    cmds = _commands(10_000, seed=5)
    _, xa = _run(LauPlant(cfg, x0_mm=2.5), cmds)
    half = replace_path(cfg, "simulation.ts_s", cfg.simulation.ts_s / 2)
    _, xb = _run(LauPlant(half, x0_mm=2.5), cmds, rep=2)
    assert np.ptp(xa) > 50e-6
    assert np.max(np.abs(xa - xb)) < 1e-9


def test_settles_to_the_static_balance_2_1(bench: BenchConfig) -> None:
    cfg = replace_path(bench, "pressure_disturbance.enabled", False)
    plant = LauPlant(cfg, x0_mm=3.0)
    cmd = ActuatorCommand(0, 0.47, 0.0)
    for _ in range(30_000):
        plant.step(cmd)
    tr = plant.truth()
    assert abs(tr.v_m_s) < 1e-7
    assert tr.p_bar * 1e5 * A_M2 - W_N - tr.f_mag_n == pytest.approx(0.0, abs=1e-6)
    cur = build_curves(cfg.magnetic)
    x_mm = tr.x_m * 1e3
    assert cur.f_down(x_mm) <= tr.f_mag_n <= cur.f_up(x_mm)


def test_initial_position_starts_in_equilibrium(bench: BenchConfig) -> None:
    cfg = replace_path(bench, "pressure_disturbance.enabled", False)
    plant = LauPlant(cfg, x0_mm=2.5)
    assert plant.truth().x_m == 2.5e-3
    cmd = ActuatorCommand(0, plant.initial_pressure_bar, 0.0)
    for _ in range(5000):
        plant.step(cmd)
    assert abs(plant.truth().x_m - 2.5e-3) < 0.5e-6
    # the holding pressure lies between the branches' equilibrium pressures (2.1)
    cur = build_curves(cfg.magnetic)
    p_up = (W_N + cur.f_up(2.5)) / A_M2 / 1e5
    p_dn = (W_N + cur.f_down(2.5)) / A_M2 / 1e5
    assert p_dn - 1e-4 <= plant.initial_pressure_bar <= p_up + 1e-4


def test_coil_force_moves_the_mover_up(bench: BenchConfig) -> None:
    cfg = replace_path(bench, "pressure_disturbance.enabled", False)
    a, b = LauPlant(cfg, x0_mm=2.5), LauPlant(cfg, x0_mm=2.5)
    for _ in range(3000):
        a.step(ActuatorCommand(a.tick, a.initial_pressure_bar, 0.0))
        b.step(ActuatorCommand(b.tick, b.initial_pressure_bar, 100.0))
    tr = b.truth()
    assert tr.i_a == pytest.approx(0.1 * 24159.045 / 26465.29, rel=1e-3)  # K_current (2.19)
    assert tr.x_m - a.truth().x_m > 10e-6


def test_plant_imports_nothing_from_agents() -> None:
    root = Path(__file__).resolve().parent.parent
    code = "import sys, sim.plant; print(any(m.split('.')[0] == 'agents' for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=root, env={"PYTHONPATH": str(root)}, timeout=60, check=True)
    assert out.stdout.strip() == "False"
    for f in (root / "sim").glob("*.py"):
        assert "import agents" not in f.read_text() and "from agents" not in f.read_text()


def test_bad_initial_position_is_a_usage_error(bench: BenchConfig) -> None:
    with pytest.raises(UsageError, match="x0_mm"):
        LauPlant(bench, x0_mm=float("nan"))
    with pytest.raises(UsageError, match="x0_mm"):
        LauPlant(bench, x0_mm=50.0)


def test_coil_fault_zeroes_the_current_and_raises_the_flag(cfg3: PlatformConfig) -> None:
    plant = LauPlant(cfg3.unit_bench_config(0), x0_mm=2.5)
    for _ in range(50):
        plant.step(ActuatorCommand(0, plant.initial_pressure_bar, 200.0))
    assert plant.coil_current_a > 0.1 and not plant.measure().coil_fault
    assert not plant.coil_fault and not coil_open(plant.sample_state)
    plant.set_coil_fault()
    plant.step(ActuatorCommand(0, plant.initial_pressure_bar, 200.0))
    assert plant.coil_current_a == 0.0 and plant.measure().coil_fault
    assert plant.coil_fault and coil_open(plant.sample_state)
    # and the flag crosses the Zenoh codec
    fr = SensorFrame(7, 1.0, False, 2.0, 0.4, True)
    assert decode_sensor(encode_sensors({"unit0": fr}), "unit0") == fr


def test_compiled_sample_follows_the_readable_rk4_and_commits(bench: BenchConfig) -> None:
    """``step`` (one compiled kernel per sample) against the same sample assembled in Python:
    the stage outputs of ``begin_sample``, ``rk4_substep_reference`` built from ``accel``, and
    a commit per sub-step; from rest on the O-ring through lift-off, moves with coil current
    and reversals (the Preisach memory) and the fall back onto the O-ring."""
    a, b = LauPlant(bench), LauPlant(bench)
    n, h = b.substeps, b.ts_s / b.substeps
    cmds = [(0.0, 0.0)] * 50 + _commands(1500, seed=3, p0=0.47) + [(0.0, 0.0)] * 500
    worst, landed = 0.0, False
    for k, (p, i) in enumerate(cmds):
        cmd = ActuatorCommand(k, p, i)
        a.step(cmd)
        ps, cs = b.begin_sample(cmd)
        x, v = b.position_speed()
        for s in range(n):
            j = 2 * s
            x, v = rk4_substep_reference(x, v, h, ps[j], ps[j + 1], ps[j + 2], cs[j],
                                         cs[j + 1], cs[j + 2], b.mag_force, b.mech)
            b.commit_position(x)
        b.end_sample(x, v)
        worst = max(worst, abs(a.position_speed()[0] - x))
        ta, tb = a.truth(), b.truth()
        assert ta.hyst_extrema == tb.hyst_extrema
        landed = landed or (k > 1000 and ta.f_contact_n > 0.0)
    # the two differ only in rounding (p (1e5 A) vs (p 1e5) A, * 1/m vs / m)
    assert worst < 1e-12
    assert landed


def test_bench_truth_row_is_the_frame_and_the_truth_in_schema_order(bench: BenchConfig) -> None:
    """BenchPlant.truth_row (one compiled call) against the schema getters applied to the
    SensorFrame and the full PlantTruth, with coil current and a unit's spread."""
    unit = LauPlant(bench, x0_mm=2.5, k_motor_scale=1.03, f_mag_offset_n=-0.02)
    plant = BenchPlant(unit)
    frame_of, truth_of = SENSOR_SIGNALS.getter(), BENCH_TRUTH.getter()
    for k, (p, i) in enumerate(_commands(600, seed=5)):
        frames = plant.measure()
        row = plant.truth_row(frames)
        assert row == frame_of(frames[0]) + truth_of(unit.truth())
        assert all(type(v) in (float, bool) for v in row)
        plant.step([ActuatorCommand(k, p, i)])


def test_diverged_sample_is_a_model_error_and_does_not_advance(bench: BenchConfig) -> None:
    plant = LauPlant(bench, x0_mm=2.5)
    plant.step(ActuatorCommand(0, 0.47, 0.0))
    plant.sample_state[_X] = math.nan   # a position the integration cannot continue from
    with pytest.raises(ModelError, match=r"unit0: integration diverged at tick 1 \(x = nan"):
        plant.step(ActuatorCommand(1, 0.47, 0.0))
    assert plant.tick == 1


def test_unit_state_moves_into_a_stacked_row(bench: BenchConfig) -> None:
    """A unit whose state row lives in a stacked array (as on the platform) runs as before."""
    a, b = LauPlant(bench, x0_mm=2.5), LauPlant(bench, x0_mm=2.5)
    rows = np.zeros((2, a.sample_state.size))
    b.move_state(rows[1])
    assert np.shares_memory(b.sample_state, rows)
    with pytest.raises(ModelError, match="plant state"):
        b.move_state(np.zeros(3))
    for k, (p, i) in enumerate(_commands(5000, seed=6)):
        assert a.measure() == b.measure()
        a.step(ActuatorCommand(k, p, i))
        b.step(ActuatorCommand(k, p, i))
    assert a.truth() == b.truth()
    assert np.array_equal(rows[1], a.sample_state)
