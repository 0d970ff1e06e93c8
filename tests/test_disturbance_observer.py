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


#: A lift-off speed threshold, nm/s (0.25 mm/s), and the tick, s, of the rise tests.
LIFT_NM_S, TS_S = 0.25e6, 1e-4


def _rise(c: OringContact, ekf: DisturbanceObserver, speed_nm_s: float, ticks: int,
          ramping: bool = True, valid: bool = True) -> list[bool]:
    """Contact after each of ``ticks`` corrections of a mover rising at ``speed_nm_s`` from
    30 um, measured (``valid``) or not."""
    seen = []
    for k in range(ticks):
        ekf.x0, ekf.x1 = 30_000.0 + speed_nm_s * k * TS_S, 0.0
        seen.append(c.apply(ekf, ekf.x0 if valid else float("nan"), ramping))
    return seen


def test_rising_faster_than_the_oring_relaxes_under_the_ramp_is_a_lift_off(ekf) -> None:
    c = OringContact(ORING_MM, LIFT_NM_S * 1e-6, TS_S)
    seen = _rise(c, ekf, 0.3e6, 20)              # 0.3 mm/s, still inside the band
    assert seen[:10] == [True] * 10              # the 1 ms window is filling
    assert seen[10:] == [False] * 10 and c.free
    assert ekf.x0 < ORING_MM * 1e6
    ekf.x0 = 60_000.0                            # above the band: the band decides again
    c.apply(ekf, ekf.x0)
    assert not c.free
    ekf.x0 = 20_000.0
    assert c.apply(ekf, ekf.x0) is True          # landed: resting again


@pytest.mark.parametrize(("speed_nm_s", "ramping", "valid"), [
    (0.062e6, True, True),     # the O-ring relaxing under the 20 N/s ramp (20 / 3.23e5 N/m)
    (0.3e6, False, True),      # past the ramp: the band alone decides
    (0.3e6, True, False),      # on the encoder (counts lost): no rise is measured
])
def test_no_lift_off_inside_the_band_otherwise(ekf, speed_nm_s: float, ramping: bool,
                                               valid: bool) -> None:
    c = OringContact(ORING_MM, LIFT_NM_S * 1e-6, TS_S)
    assert all(_rise(c, ekf, speed_nm_s, 40, ramping, valid))
    assert not c.free
