"""Units out of service and back (agents.coordinator): reasons, fault flags, re-held DoFs."""

from __future__ import annotations

import numpy as np
import pytest

from agents.coordinator import FAULT_CLEAR_TICKS, Coordinator, UnitReport
from lau_platform.errors import UsageError
from lau_platform.platform_params import PlatformConfig
from lau_platform.system import load_config
from tests.conftest import ROOT


@pytest.fixture(scope="module")
def cfg3() -> PlatformConfig:
    cfg = load_config(str(ROOT / "config" / "npps100_6d.toml"))
    assert isinstance(cfg, PlatformConfig)
    return cfg


POSE = (2.5e-3, 0.0, 0.0)


def _reports(faults: tuple[bool, ...] = (False, False, False)) -> list[UnitReport]:
    return [UnitReport(2.5, 0.0, 0.0, f) for f in faults]


def test_a_fault_flag_its_agent_does_not_repeat_is_undone(cfg3: PlatformConfig) -> None:
    """One report with the fault flag takes the unit out at once (a real coil fault must be
    answered within a tick); FAULT_CLEAR_TICKS fault-free reports bring it back."""
    c = Coordinator(cfg3)
    c.tick(POSE, _reports())
    c.tick(POSE, _reports((False, True, False)))
    assert list(c.in_service) == [True, False, True] and not c.coil_ok[1]
    assert c.telemetry()["out_of_service"] == {"1": ["fault"]}
    for k in range(FAULT_CLEAR_TICKS):
        assert not c.in_service[1], k
        c.tick(POSE, _reports())
    assert list(c.in_service) == [True, True, True] and c.coil_ok[1]
    assert c.telemetry()["out_of_service"] == {}


def test_a_fault_its_agent_keeps_reporting_keeps_the_unit_out(cfg3: PlatformConfig) -> None:
    c = Coordinator(cfg3)
    for _ in range(5 * FAULT_CLEAR_TICKS):
        c.tick(POSE, _reports((True, False, False)))
    assert list(c.in_service) == [False, True, True]
    assert c.held_dof_names() == ("z", "ry")


def test_a_unit_is_back_only_when_no_reason_is_left(cfg3: PlatformConfig) -> None:
    c = Coordinator(cfg3)
    c.tick(POSE, _reports())
    f_before = c.f_prev.copy()
    c.set_unit_out(2, True, "lost")
    assert c.f_held[2] == f_before[2]            # its last command: a known load
    c.set_unit_out(2, True, "operator")
    c.set_unit_out(2, False, "lost")
    assert not c.in_service[2]
    c.set_unit_out(2, False, "operator")
    assert c.in_service[2] and c.f_held[2] == 0.0
    with pytest.raises(UsageError, match="reason"):
        c.set_unit_out(0, True, "bored")


def test_a_dof_held_again_restarts_its_reference_at_the_pose(cfg3: PlatformConfig) -> None:
    """While a unit is out, the DoF it alone drove drifts; held again, its reference starts at
    the pose (no step back to the old target), then runs to the target at the profile rate."""
    c = Coordinator(cfg3)
    c.tick(POSE, _reports())
    c.set_unit_out(0, True, "lost")              # unit 0 on +y: rx is not held
    assert "rx" not in c.held_dof_names()
    drifted = (2.5e-3, 40e-6, 0.0)
    c.tick(drifted, _reports())
    c.set_unit_out(0, False, "lost")
    out = c.tick(drifted, _reports())
    rate = cfg3.coordinator.speed_share_rx * cfg3.coordinator.max_unit_speed_mm_s * 1e-3 / \
        float(np.max(np.abs(cfg3.units.y_m)))
    assert out.reference[1] == pytest.approx(40e-6, abs=rate * c.ts)
