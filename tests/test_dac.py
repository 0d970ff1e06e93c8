"""The 16-bit setpoint DACs (sim.dac), alone and at the plant's input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lau_platform.errors import UsageError
from lau_platform.params import BenchConfig
from lau_platform.signals import ActuatorCommand
from sim.dac import Dac, dac_output, dac_quantise
from sim.plant import LauPlant


def test_dac_quantisation_and_clipping(bench: BenchConfig) -> None:
    pch, ich = bench.dac.pressure_bar, bench.dac.current_a
    assert pch.lsb == pytest.approx(30.51e-6, rel=1e-3)   # section 2.1 (printed truncated)
    assert ich.lsb == pytest.approx(40.58e-6, rel=1e-3)
    assert dac_output(0.0, ich) == 0.0                     # zero current is a code
    for v in (0.123456, 0.45, 1.0):
        q = dac_output(v, pch)
        assert abs(q - v) <= pch.lsb / 2 + 1e-15
        assert (q / pch.lsb) == pytest.approx(round(q / pch.lsb), abs=1e-9)
    assert dac_output(3.0, pch) == pytest.approx(2.0 - pch.lsb)   # clipped, top code
    assert dac_output(-1.0, pch) == 0.0
    assert dac_output(5.0, ich) == pytest.approx(1.33 - ich.lsb)
    assert dac_output(-5.0, ich) == pytest.approx(-1.33)
    d = Dac(pch, "p")
    for v in np.random.default_rng(0).uniform(-0.5, 2.5, 200):
        assert d(float(v)) == dac_output(float(v), pch)


def test_plant_applies_the_dac_and_rejects_non_finite_commands(bench: BenchConfig) -> None:
    plant = LauPlant(bench)
    plant.step(ActuatorCommand(0, 0.1000001, 0.0123))     # 12.3 uA: rounds to 0 A
    tr = plant.truth()
    assert tr.pressure_set_bar == dac_output(0.1000001, bench.dac.pressure_bar)
    assert tr.current_set_a == dac_output(12.3e-6, bench.dac.current_a) == 0.0
    tick = plant.tick
    with pytest.raises(UsageError, match="pressure_bar: expected a finite number"):
        plant.step(ActuatorCommand(tick, float("nan"), 0.0))
    with pytest.raises(UsageError, match="current_ma"):
        plant.step(ActuatorCommand(tick, 0.1, float("inf")))
    assert plant.tick == tick                             # nothing happened
    plant.step(ActuatorCommand(tick, 0.1, 0.0))
    assert plant.tick == tick + 1


def test_compiled_dac_rounds_half_to_even_clips_and_flags_non_finite(bench: BenchConfig) -> None:
    """dac_quantise on the pressure channel (LSB 2^-15 bar: half codes are exact ties) against
    the codes counted by hand: ties go to the even code, as Python's round does."""
    d = Dac(bench.dac.pressure_bar, "p")
    assert d.consts == (0.0, 2.0**-15, 2.0**15, 65535.0)
    for code, even in ((0.5, 0), (1.5, 2), (2.5, 2), (100.5, 100), (32767.5, 32768),
                       (65533.5, 65534), (0.49, 0), (7.51, 8)):
        assert dac_quantise(code * 2.0**-15, *d.consts) == even * 2.0**-15
    assert dac_quantise(1e300, *d.consts) == 65535 * 2.0**-15     # clipped to the top code
    assert dac_quantise(-1e300, *d.consts) == 0.0
    for bad in (float("nan"), float("inf"), -float("inf")):
        assert math.isnan(dac_quantise(bad, *d.consts))
        with pytest.raises(UsageError, match="p: expected a finite number"):
            d(bad)
    assert d(0) == 0.0                                    # an int command is a number too
