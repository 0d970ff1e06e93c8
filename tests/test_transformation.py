"""Transformation (3.40)/(3.41) against the operating points and coil peaks of thesis chapter 5."""

from __future__ import annotations

import numpy as np
import pytest

from lau_platform.transformation import current_ma, pressure_bar

AREA_M2 = 3.1466e-4                                                   # Table 2.1
# (2.15) as printed, x in mm (PARAMETERS.md)
K_MOTOR_PRINTED = [-0.0002, 0.0052, -0.0617, 0.3445, -0.9160, 1.1171, 2.7123]


@pytest.mark.parametrize(("force_n", "p_bar"), [(14.85, 0.4719), (14.53, 0.4619)])
def test_pressure_of_the_reported_operating_points(force_n: float, p_bar: float) -> None:
    # Chapter 5: 2.555 mm held with 0.4719 bar = 14.85 N, 2.5 mm with 0.4619 bar = 14.53 N.
    # Both numbers are printed to 4 digits: half a unit of each, through (3.40).
    tol = 0.005 / (AREA_M2 * 1e5) + 0.00005
    assert pressure_bar(force_n, AREA_M2) == pytest.approx(p_bar, abs=tol)


@pytest.mark.parametrize(("force_mn", "i_ma"), [(2.4, 0.7458), (-3.1, -0.9650)])
def test_current_of_the_reported_coil_peaks(force_mn: float, i_ma: float) -> None:
    # Chapter 5, nm range at 2.555 mm: coil peaks +2.4 mN (0.7458 mA) and -3.1 mN (-0.9650 mA);
    # the forces are printed to 2 digits (2 %), K_motor is (2.15) at 2.555 mm.
    k = float(np.polyval(K_MOTOR_PRINTED, 2.555))
    assert current_ma(force_mn * 1e-3, k) == pytest.approx(i_ma, rel=0.05 / 2.4)


def test_current_uses_the_motor_factor_it_is_given() -> None:
    # (3.41) divides by the K_motor passed in (evaluated once by the caller), nothing else.
    assert current_ma(1.0, 2.0) == 500.0
    assert current_ma(-0.25, 0.5) == -500.0
