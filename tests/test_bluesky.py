"""ophyd-async devices of a launched stage in a real bluesky RunEngine.

Skipped only when the ``bluesky`` extra (ophyd-async, bluesky) is not installed; ``.ci/run``
installs it. The scan points come from numpy's linspace, the window from OnTarget.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

pytest.importorskip("ophyd_async")
pytest.importorskip("bluesky")

import bluesky.plan_stubs as bps
from bluesky import RunEngine
from bluesky.plans import scan
from bluesky.utils import FailedStatus
from ophyd_async.plan_stubs import ensure_connected

from lau_platform.bluesky import StageDevice
from lau_platform.client import OnTarget, Stage, connect
from lau_platform.errors import MoveRefused
from tests.conftest import BENCH_TOML
from tests.test_client import (
    BENCH_ON_TARGET,
    MOVE_S,
    PLATFORM_TOML,
    STARTUP_S,
    launched,
)

WINDOW = OnTarget()


@pytest.fixture(scope="module")
def platform() -> Iterator[Stage]:
    with launched(PLATFORM_TOML) as (ep, _proc), \
            connect(PLATFORM_TOML, endpoint=ep, timeout=STARTUP_S) as stage:
        stage.move(z=0.3e-3)              # lift off the O-rings before the scan
        stage.wait_on_target(timeout=MOVE_S)
        yield stage


def _engine() -> tuple[RunEngine, list[tuple[str, dict[str, Any]]]]:
    docs: list[tuple[str, dict[str, Any]]] = []
    engine = RunEngine({}, call_returns_result=True)
    engine.subscribe(lambda name, doc: docs.append((name, doc)))
    return engine, docs


def test_scan_over_z_reads_back_the_positions_reached(platform: Stage) -> None:
    dev = StageDevice(platform, name="npps100")
    engine, docs = _engine()
    engine(ensure_connected(dev))
    points = np.linspace(0.30e-3, 0.32e-3, 3)
    engine(scan([dev], dev.z, float(points[0]), float(points[-1]), len(points)))
    events = [d for n, d in docs if n == "event"]
    assert len(events) == len(points)
    z = np.array([e["data"]["npps100-z"] for e in events])
    rx = np.array([e["data"]["npps100-rx"] for e in events])
    # every point was reached (set waits on target) and is what the stage measured
    assert np.all(np.abs(z - points) <= WINDOW.window_m), z - points
    assert np.all(np.abs(rx - platform.target[1]) <= WINDOW.window_rad)
    descriptor = next(d for n, d in docs if n == "descriptor")
    assert descriptor["data_keys"]["npps100-z"]["units"] == "m"
    assert descriptor["data_keys"]["npps100-ry"]["units"] == "rad"
    assert next(d for n, d in docs if n == "stop")["exit_status"] == "success"
    # the last point is where the stage stays
    assert abs(platform.position()[0] - points[-1]) <= WINDOW.window_m


def test_refused_set_fails_the_plan(platform: Stage) -> None:
    dev = StageDevice(platform, name="npps100")
    engine, _ = _engine()
    engine(ensure_connected(dev))
    before = platform.target
    with pytest.raises(FailedStatus) as err:
        engine(bps.mv(dev.rx, 5e-3))
    # the status failed with the client's error and the system's reason
    assert isinstance(err.value.__cause__, MoveRefused)
    assert "tilt_limit_urad" in str(err.value.__cause__)
    # nothing moved; the RunEngine stopped the device after the failure, and stop holds
    # the stage where it is (its measured pose): the target moved by no more than the window
    after = platform.target
    assert abs(after[0] - before[0]) <= WINDOW.window_m
    assert all(abs(a - b) <= WINDOW.window_rad for a, b in zip(after[1:], before[1:],
                                                                strict=True))


def test_bench_unit_is_a_movable_device() -> None:
    with launched(BENCH_TOML) as (ep, _proc), \
            connect(BENCH_TOML, endpoint=ep, timeout=STARTUP_S,
                    on_target=BENCH_ON_TARGET) as stage:
        dev = StageDevice(stage, name="bench")
        engine, _ = _engine()
        engine(ensure_connected(dev))
        engine(bps.mv(dev.unit0, 0.3e-3))
        reading = engine(bps.rd(dev.unit0)).plan_result
        assert abs(reading - 0.3e-3) <= BENCH_ON_TARGET.window_m
