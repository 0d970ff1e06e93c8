"""Output stage: DAC range clipping, error-feedback rounding, coil compensation of the rounding.

References: the DS1104 DACs of section 2.1 (16 bit, 0-2 bar and +-1.33 A, 30.52 ubar and
40.59 uA per step, the top code one step below the range's end), Table 2.1 (A) and (2.19)
(K_current = 0.91286): the coil current that cancels the force ``A dp`` of a pressure error dp is
``1e3 A 1e5 dp / K_motor`` (3.41) through ``1/K_current`` (3.59).
"""

from __future__ import annotations

import numpy as np
import pytest

from lau_platform.output_stage import OutputStage
from lau_platform.params import OutputConfig

P_LSB = 2.0 / 2**16              # bar
I_LSB = 2.66e3 / 2**16           # mA
P_TOP = 2.0 - P_LSB
I_BOTTOM, I_TOP = -1330.0, 1330.0 - I_LSB
AREA_M2, K_CURRENT = 3.1466e-4, 0.91286
N_PER_BAR = AREA_M2 * 1e5


class _Models:
    """Pneumatic models whose rounding error is given."""

    def __init__(self, dp_bar: float) -> None:
        self.dp_bar = dp_bar

    def rounding_error_bar(self) -> float:
        return self.dp_bar


def _stage(bench, shaping: str, coil: bool) -> OutputStage:
    out = OutputConfig(dac_shaping=shaping, coil_quantisation_compensation=coil,
                       reference_feedforward=False)
    return OutputStage(bench.dac, out, N_PER_BAR, 1.0 / K_CURRENT)


def test_raw_commands_pass_inside_the_range_and_clip_outside(bench) -> None:
    s = _stage(bench, "none", False)
    assert s.command(0.4719, 0.7458, 3.2, _Models(0.0)) == (0.4719, 0.7458)
    assert s.saturated is False
    for u_p, u_i, expect in ((2.5, 0.0, (P_TOP, 0.0)), (-0.1, 0.0, (0.0, 0.0)),
                             (0.5, 2000.0, (0.5, I_TOP)), (0.5, -2000.0, (0.5, I_BOTTOM))):
        p, i = s.command(u_p, u_i, 3.2, _Models(0.0))
        assert (p, i) == pytest.approx(expect, abs=1e-12)
        assert s.saturated is True
    assert s.clip_pressure(3.0) == pytest.approx(P_TOP, abs=1e-12)
    assert s.clip_pressure(-1.0) == 0.0


def test_error_feedback_sends_grid_values_whose_sum_follows_the_commands(bench) -> None:
    s = _stage(bench, "error_feedback", False)
    rng = np.random.default_rng(5)
    u_p = 0.4719 + 1e-6 * np.cumsum(rng.standard_normal(4000))
    u_i = 0.3 * rng.standard_normal(4000)
    sent = np.array([s.command(float(p), float(i), 3.2, _Models(0.0)) for p, i in
                     zip(u_p, u_i, strict=True)])
    codes_p = sent[:, 0] / P_LSB
    codes_i = (sent[:, 1] - I_BOTTOM) / I_LSB
    assert np.allclose(codes_p, np.round(codes_p), atol=1e-6)          # on the DAC grid
    assert np.allclose(codes_i, np.round(codes_i), atol=1e-6)
    # first-order error feedback: the running sums differ by the last error, <= half a step
    assert np.max(np.abs(np.cumsum(u_p - sent[:, 0]))) <= 0.5 * P_LSB * (1 + 1e-9)
    assert np.max(np.abs(np.cumsum(u_i - sent[:, 1]))) <= 0.5 * I_LSB * (1 + 1e-9)
    # a constant command 0.3 step off the grid: plain rounding would keep the same error
    # every tick (a DC offset of 0.3 step); error feedback alternates codes around it
    u = 0.5 + 0.3 * P_LSB
    sent_p = np.array([s.command(u, 0.0, 3.2, _Models(0.0))[0] for _ in range(1000)])
    assert np.mean(sent_p) == pytest.approx(u, abs=P_LSB / 1000)
    assert np.ptp(sent_p) == pytest.approx(P_LSB, rel=1e-6)


def test_a_clipped_channel_forgets_its_rounding_error(bench) -> None:
    s = _stage(bench, "error_feedback", False)
    s.command(0.5 + 0.4 * P_LSB, 0.0, 3.2, _Models(0.0))          # leaves 0.4 step of error
    p, _ = s.command(5.0, 0.0, 3.2, _Models(0.0))
    assert p == pytest.approx(P_TOP, abs=1e-12) and s.saturated is True
    p, _ = s.command(0.5 + 0.4 * P_LSB, 0.0, 3.2, _Models(0.0))   # rounds on its own again
    assert p == pytest.approx(0.5, abs=1e-12) and s.saturated is False


@pytest.mark.parametrize("k_motor", [2.0, 3.214])
def test_coil_compensation_cancels_the_force_of_the_pressure_error(bench, k_motor) -> None:
    s = _stage(bench, "none", True)
    dp = 0.7 * P_LSB                                       # p_sent - p_ideal, bar
    _, i = s.command(0.47, 0.5, k_motor, _Models(dp))
    force_n = AREA_M2 * dp * 1e5                           # (2.8): A dp
    assert i == pytest.approx(0.5 - 1e3 * force_n / k_motor / K_CURRENT, rel=1e-4)
    assert (i - 0.5) * K_CURRENT * k_motor * 1e-3 == pytest.approx(-force_n, rel=1e-4)
    off = _stage(bench, "none", False)
    assert off.command(0.47, 0.5, k_motor, _Models(dp))[1] == 0.5
