"""Exact ZOH of the pressure controller (sim.pneumatic) against the thesis: (3.52)/(3.53) and
(4.23) from (2.16).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lau_platform.params import BenchConfig
from lau_platform.signals import ActuatorCommand
from sim.plant import LauPlant
from sim.pneumatic import pneumatic_zoh

# Thesis values (section 3.4.4 and eq. (4.23)), printed to 5 digits.
A_TILDE = [[0.99996, 9.9418e-5], [-0.89490, 0.98836]]


B_TILDE = [4.4832e-5, 0.89490]


G_NUM = [4.4832e-5, 4.4658e-5]          # (4.23): (4.4832e-5 z + 4.4658e-5) / ...


G_DEN = [1.0, -1.9883, 0.9884]          # ... (z^2 - 1.9883 z + 0.9884)


def test_pneumatic_zoh_matches_3_52(bench: BenchConfig) -> None:
    z = pneumatic_zoh(bench.pneumatic, bench.simulation.ts_s, bench.simulation.substeps)
    got = [[z.a11, z.a12], [z.a21, z.a22]]
    for r in range(2):
        for c in range(2):
            assert got[r][c] == pytest.approx(A_TILDE[r][c], rel=1e-4, abs=1e-5)
    assert z.b1 == pytest.approx(B_TILDE[0], rel=1e-4)
    assert z.b2 == pytest.approx(B_TILDE[1], rel=1e-4)


def test_pneumatic_zoh_transfer_function_is_4_23(bench: BenchConfig) -> None:
    z = pneumatic_zoh(bench.pneumatic, bench.simulation.ts_s, 1)
    # C (zI - A)^-1 B for C = [1, 0]: numerator b1 z + (a12 b2 - a22 b1)
    num = [z.b1, z.a12 * z.b2 - z.a22 * z.b1]
    den = [1.0, -(z.a11 + z.a22), z.a11 * z.a22 - z.a12 * z.a21]
    assert num == pytest.approx(G_NUM, rel=2e-4)
    assert den == pytest.approx(G_DEN, rel=1e-4)


def test_stage_matrices_compose_to_the_full_step(bench: BenchConfig) -> None:
    """Phi(tau) at the RK4 stage times: p(Ts) from the last stage row equals the full step."""
    n = 4
    z = pneumatic_zoh(bench.pneumatic, bench.simulation.ts_s, n)
    a11, a12, g = z.stage[-1]
    assert (a11, a12, g) == pytest.approx((z.a11, z.a12, z.b1), rel=1e-12)
    # continuous-time check of an intermediate stage: step response of (2.16) at tau
    k, a1, a0 = bench.pneumatic.gain_k_1_s2, bench.pneumatic.a1_1_s, bench.pneumatic.a0_1_s2
    sig, om = -a1 / 2, math.sqrt(a0 - a1 * a1 / 4)
    for j, (_, _, gam) in enumerate(z.stage):
        tau = bench.simulation.ts_s * j / (2 * n)
        step = k / a0 * (1 - math.exp(sig * tau) * (math.cos(om * tau)
                                                     - sig / om * math.sin(om * tau)))
        assert gam == pytest.approx(step, rel=1e-9, abs=1e-15)


def test_plant_pressure_is_the_sampled_step_response_of_2_16(bench: BenchConfig) -> None:
    """Chamber pressure of the plant (no disturbance) at t = k Ts equals the analytic step
    response of (2.16) to the DAC output: the ZOH is exact, not an approximation."""
    from lau_platform.config import replace_path

    cfg = replace_path(bench, "pressure_disturbance.enabled", False)
    plant = LauPlant(cfg)
    y = []
    for _ in range(400):
        y.append(plant.measure().p_sensor_bar)
        plant.step(ActuatorCommand(plant.tick, 0.3, 0.0))
    u = plant.truth().pressure_set_bar
    assert u == pytest.approx(0.3, abs=bench.dac.pressure_bar.lsb)
    k, a1, a0 = bench.pneumatic.gain_k_1_s2, bench.pneumatic.a1_1_s, bench.pneumatic.a0_1_s2
    sig, om = -a1 / 2, math.sqrt(a0 - a1 * a1 / 4)
    t = np.arange(400) * bench.simulation.ts_s
    ref = u * k / a0 * (1 - np.exp(sig * t) * (np.cos(om * t) - sig / om * np.sin(om * t)))
    assert np.max(np.abs(np.asarray(y) - ref)) < 1e-12


def test_4_23_poles_are_those_of_2_16() -> None:
    """(4.23)'s printed denominator has the poles exp(s_i Ts) of (2.16), s = -58.32 +- 74.83i."""
    zp = np.roots(G_DEN)
    ref = np.exp(np.array([-58.32 + 74.83j, -58.32 - 74.83j]) * 1e-4)
    assert np.sort_complex(zp) == pytest.approx(np.sort_complex(ref), abs=1e-3)
