"""The agent on a plant that does not match its model (plant-only perturbations).

References come from the thesis model, not from the agent: the pneumatic force A p (2.8), the
DC gain k / a0 of G_pneumatic (2.16), K_motor (2.15) and K_current = b / a (2.19).
"""

from __future__ import annotations

import numpy as np
import pytest

from lau_platform.config import replace_path
from lau_platform.lau_model import guarded_k_motor
from lau_platform.params import BAR_TO_PA, BenchConfig
from lau_platform.records import Record
from lau_platform.scenarios import RunContext, get
from tests.conftest import BENCH_TOML

#: Pneumatic gain of the perturbed plant relative to the model: DC gain k / a0 = 0.9.
GAIN = 0.9
#: Interferometer speed limit of the bench config (counts are lost above it), mm/s.
IFM_MAX_MM_S = 1.977


def _run(bench: BenchConfig, name: str, tuning: str, duration_s: float,
         plant_gain: float = 1.0) -> Record:
    plant = replace_path(bench, "pneumatic.gain_k_1_s2", bench.pneumatic.gain_k_1_s2 * plant_gain)
    ctx = RunContext(config=bench, config_path=str(BENCH_TOML), seed=bench.meta.seed,
                     duration_s=duration_s, options={"tuning": tuning}, plant_config=plant)
    return get(name).run(ctx).record


def test_hold_on_a_weaker_pneumatic_gain_carries_no_steady_coil_current(
        bench: BenchConfig) -> None:
    # The plant's pressure reaches 0.9 of each setpoint. At the operating-point start the agent
    # takes the measured pressure for its setpoint (unit DC gain of the model), so the plant
    # loses 10 % of its pressure force at t = 0 (a hand-over transient: the coil catches it, the
    # split hands it to the pressure, the desaturation integrator's payback decays as
    # e^(-5 t)). Afterwards the pressure side must carry the whole shortfall: F_d_hat takes it
    # and the pressure command settles at p / 0.9. A coil carrying it instead would need
    # A p (1/0.9 - 1) / (K_motor K_current) ~ 0.6 A.
    dur, t0 = 3.0, 2.0
    recs = {g: _run(bench, "hold", "improved", dur, g) for g in (1.0, GAIN)}
    ts = bench.simulation.ts_s
    win = slice(round(t0 / ts), round(dur / ts))

    def mean(rec: Record, name: str) -> float:
        return float(np.mean(rec[name][win]))

    nominal, weak = recs[1.0], recs[GAIN]
    area_n_per_bar = bench.plant.area_m2 * BAR_TO_PA
    p_true = mean(weak, "p_true_bar")
    # the command settles at p / DC gain (2.16), the shortfall goes to F_d_hat (4.68)
    assert mean(weak, "applied_pressure_bar") == pytest.approx(p_true / GAIN, rel=1e-3)
    shortfall_n = area_n_per_bar * p_true * (1.0 / GAIN - 1.0)
    df_d = mean(weak, "f_d_hat_n") - mean(nominal, "f_d_hat_n")
    assert df_d == pytest.approx(-shortfall_n, rel=0.02)
    coil_a = shortfall_n / (guarded_k_motor(2.555) * bench.current.k_current)
    assert coil_a > 0.5
    # Steady coil current within 5 uA of the nominal plant's (the aim in docs/validation.md):
    # the hand-over transient's tail is 2 mA at 1 s and e^(-5) of that at 2 s (its mean on
    # [2, 3] s ~3 uA).
    i_nom = mean(nominal, "applied_current_ma") * 1e3
    i_weak = mean(weak, "applied_current_ma") * 1e3
    assert abs(i_weak - i_nom) < 5.0


@pytest.mark.parametrize("tuning", ["thesis", "improved"])
def test_mover_lifts_off_a_plant_weaker_than_its_model(bench: BenchConfig, tuning: str) -> None:
    # On the O-ring the integrators are frozen and F_d_hat is held; with 10 % less pneumatic
    # gain the lifting force is 1.2 N above the model's (0.375 bar x A x (1/0.9 - 1)). The lift
    # must still happen, without a jump beyond the interferometer's speed limit.
    # (the lift takes ~1.2 s more than nominally: 1.2 N at the 1 N/s excess rate)
    rec = _run(bench, "mm-step", tuning, 2.5, GAIN)
    x_mm = rec["x_true_nm"] * 1e-6
    assert x_mm[-1] > 0.3, f"still at {x_mm[-1]:.4f} mm after 2.5 s"
    assert float(np.max(np.abs(rec["v_true_mm_s"]))) < IFM_MAX_MM_S
    assert not np.any(rec["ifm_fault"] > 0.5)


@pytest.mark.parametrize("tuning", ["thesis", "improved"])
@pytest.mark.parametrize("plant_gain", [1.02, 1.1])
def test_mover_lifts_off_a_plant_stronger_than_its_model_within_the_speed_limit(
        bench: BenchConfig, tuning: str, plant_gain: float) -> None:
    # A stronger plant leaves the O-ring under the 20 N/s lift-off ramp, before the commanded
    # force reaches the model's, and 13.5 um below the contact band's edge (0.05 vs 0.0365 mm):
    # accelerating with the ramp across that gap it reached 2.7 mm/s (x1.02) and 3.2 mm/s
    # (x1.1). Detected by its measured rise, it must stay below the interferometer's limit,
    # keep every count and reach the step.
    rec = _run(bench, "mm-step", tuning, 2.5, plant_gain)
    x_mm = rec["x_true_nm"] * 1e-6
    assert x_mm[-1] > 0.5, f"still at {x_mm[-1]:.4f} mm after 2.5 s"
    assert float(np.max(np.abs(rec["v_true_mm_s"]))) < 0.65 * IFM_MAX_MM_S
    assert not np.any(rec["ifm_fault"] > 0.5)
