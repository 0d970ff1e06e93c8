"""The O-ring contact handling of the EKF estimate (lau_platform.disturbance_observer)."""

from __future__ import annotations

import pytest

from lau_platform.design import derive_design
from lau_platform.disturbance_observer import DisturbanceObserver, OringContact

ORING_MM = 0.05


@pytest.fixture
def ekf(bench) -> DisturbanceObserver:
    return DisturbanceObserver(derive_design(bench, "thesis").ekf, 0.0)


def test_on_the_oring_the_disturbance_is_held_and_the_mover_does_not_sink(ekf) -> None:
    c = OringContact(ORING_MM)
    c.reset(0.25)
    ekf.x0, ekf.x1, ekf.x2, ekf.x3 = 10_000.0, -11e6, 3.0, 40.0     # nm, nm/s, N, N/s
    assert c.apply(ekf) is True
    assert (ekf.x0, ekf.x1, ekf.x2, ekf.x3) == (10_000.0, 0.0, 0.25, 0.0)
    ekf.x1 = 2e3                                                       # rising: kept
    c.apply(ekf)
    assert ekf.x1 == 2e3 and c.lifted_off is False


def test_in_the_air_the_estimate_is_kept_and_becomes_the_held_value(ekf) -> None:
    c = OringContact(ORING_MM)
    ekf.x0, ekf.x1, ekf.x2, ekf.x3 = 2.5e6, -5e3, 0.7, 1.0
    assert c.apply(ekf) is False
    assert (ekf.x1, ekf.x2, ekf.x3) == (-5e3, 0.7, 1.0)
    ekf.x0 = 1_000.0                                                   # back on the O-ring
    c.apply(ekf)
    assert ekf.x2 == 0.7                                               # held from the air


def test_lift_off_is_reported_for_exactly_one_correction(ekf) -> None:
    c = OringContact(ORING_MM)
    seen = []
    for x_nm in (0.0, 40_000.0, 60_000.0, 70_000.0, 30_000.0, 55_000.0):
        ekf.x0 = x_nm
        c.apply(ekf)
        seen.append(c.lifted_off)
    assert seen == [False, False, True, False, False, True]
