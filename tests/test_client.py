"""The lab-script motion API against really launched systems (``lau-platform launch``).

One simulated platform and one bench are launched per module (unix sockets in fresh
temporary directories); every wait has a timeout, so a broken system fails a test instead of
hanging it. Expected values come from the config files (read here with tomllib), the
thesis' frequency split (3.37)-(3.38), and the geometry of the units.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import signal
import subprocess
import tempfile
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest

from lau_platform.client import OnTarget, Stage, connect
from lau_platform.errors import MoveRefused, NotConnected, StageFault, StageTimeout, UsageError
from lau_platform.transport.processes import child_env, cli_command
from tests.conftest import BENCH_TOML, ROOT
from tests.subprocesses import finish

PLATFORM_TOML = ROOT / "config" / "npps100_6d.toml"
#: Start-up of a launched system on two loaded cores takes seconds; every call of these tests
#: is bounded by it.
STARTUP_S = 90.0
#: A move of a few tenths of a mm, lift-off from the O-rings included, in simulated seconds is
#: about one; the simulator runs at a tenth of the wall clock on a loaded machine.
MOVE_S = 180.0
DEFAULT = OnTarget()
#: The launched bench's interferometer loses counts when the mover leaves its O-ring at the
#: start of a free run; the agent then measures with the 1 um encoder, so its window is one
#: encoder count.
BENCH_ON_TARGET = OnTarget(window_m=1e-6)


@contextlib.contextmanager
def launched(config: Path) -> Iterator[tuple[str, subprocess.Popen[bytes]]]:
    """``lau-platform launch --config CONFIG`` on a unix socket; yields (endpoint, process) and
    stops it with SIGTERM."""
    with tempfile.TemporaryDirectory(prefix="lz", dir="/tmp") as d, \
            open(Path(d) / "launch.log", "wb") as log:
        ep = f"unixsock-stream/{d}/hub.sock"
        proc = subprocess.Popen(cli_command("launch", "--config", str(config), "--zenoh-listen",
                                            ep), env=child_env(), cwd=ROOT, stdout=log,
                                stderr=subprocess.STDOUT)
        try:
            _wait_up(Path(d) / "launch.log", proc)
            yield ep, proc
        finally:
            finish(proc)


def _wait_up(log: Path, proc: subprocess.Popen[bytes]) -> None:
    """Until launch says it is up: its endpoint listens and its operator credential is where
    ``connect`` finds it."""
    end = time.monotonic() + STARTUP_S
    while b"Zenoh endpoint" not in log.read_bytes():
        assert proc.poll() is None, log.read_text()[-2000:]
        assert time.monotonic() < end, f"launch not up within {STARTUP_S} s"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def platform() -> Iterator[Stage]:
    with launched(PLATFORM_TOML) as (ep, _proc), \
            connect(PLATFORM_TOML, endpoint=ep, timeout=STARTUP_S) as stage:
        yield stage


@pytest.fixture(scope="module")
def bench_system() -> Iterator[tuple[str, subprocess.Popen[bytes]]]:
    with launched(BENCH_TOML) as launch:
        yield launch


def _toml(path: Path) -> dict:
    return tomllib.loads(path.read_text())


def test_connect_to_nothing_fails_within_its_timeout(tmp_path: Path) -> None:
    t0 = time.monotonic()
    with pytest.raises(NotConnected, match=r"no Zenoh session to .*nobody\.sock"):
        connect(f"unixsock-stream/{tmp_path}/nobody.sock", timeout=1.0)
    assert time.monotonic() - t0 < 10.0
    with pytest.raises(UsageError, match="endpoint: expected"):
        connect(PLATFORM_TOML, endpoint="udp/x")


def test_on_target_rule_refuses_what_it_cannot_use() -> None:
    with pytest.raises(UsageError, match=r"OnTarget\.window_m: expected a finite number >= 0"):
        OnTarget(window_m=-1e-9)
    with pytest.raises(UsageError, match=r"OnTarget\.dwell_s"):
        OnTarget(dwell_s=math.inf)


def test_platform_axes_limits_and_state(platform: Stage) -> None:
    assert platform.axes == ("z", "rx", "ry")
    limiter_m = _toml(BENCH_TOML)["contact"]["limiter_mm"] * 1e-3
    tilt = _toml(PLATFORM_TOML)["platform"]["tilt_limit_urad"] * 1e-6
    assert platform.limits() == {"z": (0.0, limiter_m), "rx": (-tilt, tilt),
                                 "ry": (-tilt, tilt)}
    st = platform.state()
    assert (st.state, st.reasons) == ("running", ())
    roles = sorted(f"{t['role']}/{t['id']}" for t in platform.telemetry())
    assert roles == ["agent/unit0", "agent/unit1", "agent/unit2", "coordinator/coord",
                     "sim/sim"]


def test_telemetry_asks_again_for_a_reply_lost_on_the_way(
        platform: Stage, monkeypatch: pytest.MonkeyPatch) -> None:
    """The hub can drop a query on a busy machine: a live process missing from the replies is
    asked once more, and its reply joins the others."""
    real = Stage._query_telemetry
    calls: list[int] = []

    def first_loses_unit1(self: Stage, timeout: float | None) -> list[dict]:
        rows = real(self, timeout)
        calls.append(len(rows))
        return [r for r in rows if r.get("id") != "unit1"] if len(calls) == 1 else rows

    monkeypatch.setattr(Stage, "_query_telemetry", first_loses_unit1)
    roles = sorted(f"{t['role']}/{t['id']}" for t in platform.telemetry())
    assert len(calls) == 2
    assert roles == ["agent/unit0", "agent/unit1", "agent/unit2", "coordinator/coord",
                     "sim/sim"]


def test_platform_move_wait_and_position(platform: Stage) -> None:
    target = platform.move(z=0.3e-3, rx=2e-6)
    assert target[:2] == (0.3e-3, 2e-6)
    platform.wait_on_target(timeout=MOVE_S)
    assert platform.on_target()
    z, rx, ry = platform.position()
    assert abs(z - 0.3e-3) <= DEFAULT.window_m
    assert abs(rx - 2e-6) <= DEFAULT.window_rad and abs(ry - target[2]) <= DEFAULT.window_rad
    # the coordinator reports the same target in its telemetry
    coord = {t["role"]: t for t in platform.telemetry()}["coordinator"]
    assert coord["target"] == pytest.approx(list(target), abs=1e-15)


def test_platform_refuses_moves_outside_its_limits(platform: Stage) -> None:
    before = platform.move(z=0.31e-3)
    with pytest.raises(MoveRefused, match="inside the travel"):
        platform.move(z=20e-3)
    with pytest.raises(MoveRefused, match="tilt_limit_urad"):
        platform.move(rx=5e-3)
    with pytest.raises(UsageError, match="expected axes among z, rx, ry"):
        platform.move(unit0=1e-3)     # units move with the pose on a platform
    with pytest.raises(UsageError, match="finite number"):
        platform.move(z=math.nan)
    assert platform.target == before
    coord = {t["role"]: t for t in platform.telemetry()}["coordinator"]
    assert coord["target"] == pytest.approx(list(before), abs=1e-15)
    assert coord["moves"]["refused"] >= 2
    platform.wait_on_target(timeout=MOVE_S)


def test_wait_on_target_times_out(platform: Stage) -> None:
    platform.move(z=0.35e-3)
    t0 = time.monotonic()
    with pytest.raises(StageTimeout, match=r"not on target within 0\.05 s"):
        platform.wait_on_target(timeout=0.05)
    assert time.monotonic() - t0 < 3.0
    assert not platform.on_target()
    platform.wait_on_target(timeout=MOVE_S)


def test_stream_gives_pose_and_unit_forces_at_the_rate_asked(platform: Stage) -> None:
    x = _toml(PLATFORM_TOML)["units"]["x_m"]
    samples = []
    for s in platform.stream(rate_hz=100.0, timeout=60.0):
        samples.append(s)
        if len(samples) == 5:
            break
    ticks = [s.tick for s in samples]
    # 100 Hz of system time: every 100 ticks of 0.1 ms, or later if a frame was lost
    assert all(b - a >= 100 for a, b in itertools.pairwise(ticks))
    for s in samples:
        assert s.time_s == pytest.approx(s.tick * 1e-4)
        assert [u.unit for u in s.units] == ["unit0", "unit1", "unit2"]
        assert all(u.tick == s.tick for u in s.units)
        for u in s.units:   # the frequency split (3.37)-(3.38) adds up to tau_c
            assert u.pneumatic_n + u.coil_n == pytest.approx(u.force_n, abs=1e-9)
        # the units sit symmetrically (sum of x_i and y_i is 0): their mean height is z
        assert sum(x) == pytest.approx(0.0, abs=1e-9)
        mean = sum(u.position_m for u in s.units) / 3
        assert mean == pytest.approx(s.position[0], abs=0.5e-6)


def test_stop_holds_where_the_stage_is(platform: Stage) -> None:
    start = platform.position()[0]
    far = start + 0.2e-3
    platform.move(z=far)
    for s in platform.stream(rate_hz=1000.0, timeout=60.0):
        if s.position[0] > start + 20e-6:
            break
    held = platform.stop()
    assert start + 20e-6 < held[0] < far - 20e-6
    platform.wait_on_target(timeout=MOVE_S)
    assert abs(platform.position()[0] - held[0]) <= DEFAULT.window_m


def test_bench_moves_per_unit(bench_system: tuple[str, subprocess.Popen[bytes]]) -> None:
    with connect(BENCH_TOML, endpoint=bench_system[0], timeout=STARTUP_S,
                 on_target=BENCH_ON_TARGET) as st:
        _bench_moves(st)


def _bench_moves(st: Stage) -> None:
    assert st.axes == ("unit0",)
    state = st.state()
    assert state.state in ("running", "degraded")
    # the interferometer is the one reason this bench may be degraded (lost counts)
    assert all("interferometer lost counts" in r for r in state.reasons), state
    limiter_m = _toml(BENCH_TOML)["contact"]["limiter_mm"] * 1e-3
    assert st.limits() == {"unit0": (0.0, limiter_m)}
    with pytest.raises(MoveRefused, match="inside the travel"):
        st.move(unit0=20e-3)
    with pytest.raises(UsageError, match="expected axes among unit0"):
        st.move(z=1e-3)
    assert st.move(unit0=0.3e-3) == (0.3e-3,)
    st.wait_on_target(timeout=MOVE_S)
    (x,) = st.position()
    assert abs(x - 0.3e-3) <= BENCH_ON_TARGET.window_m
    s = next(iter(st.stream(rate_hz=10.0, timeout=60.0)))
    assert s.position == (s.units[0].position_m,)
    agent = {t["role"]: t for t in st.telemetry()}["agent"]
    assert agent["agent"]["setpoint_mm"] == pytest.approx(0.3)


def test_a_stopped_agent_is_a_fault_and_a_stopped_system_not_connected(
        bench_system: tuple[str, subprocess.Popen[bytes]]) -> None:
    """Connect by endpoint alone (the platform found from the simulator's telemetry); an
    agent frozen by SIGSTOP loses its liveliness token within its lease: wait_on_target
    raises StageFault naming it; once the whole system is stopped, NotConnected. It stops the
    module's bench, so it is the module's last test."""
    ep, proc = bench_system
    with connect(ep, timeout=STARTUP_S, on_target=BENCH_ON_TARGET) as st:
        assert st.system.platform == _toml(BENCH_TOML)["meta"]["platform"]
        pid = {t["role"]: t for t in st.telemetry()}["agent"]["pid"]
        st.move(unit0=0.35e-3)
        os.kill(pid, signal.SIGSTOP)
        try:
            t0 = time.monotonic()
            with pytest.raises(StageFault, match="agent/unit0") as err:
                st.wait_on_target(timeout=60.0)
            assert time.monotonic() - t0 < 30.0
            assert any("agent/unit0" in r for r in err.value.reasons)
            assert st.state(timeout=2.0).state == "fault"
        finally:
            os.kill(pid, signal.SIGCONT)
        finish(proc)
        with pytest.raises(NotConnected):
            st.position(timeout=2.0)
        with pytest.raises(NotConnected):
            st.state(timeout=2.0)
