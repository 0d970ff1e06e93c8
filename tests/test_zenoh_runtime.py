"""The single-unit bench distributed over real Zenoh sessions on loopback.

The simulator hub listens on a unix socket in a fresh temporary directory and the agents on
ephemeral loopback TCP ports, so parallel runs cannot collide. Every wait is on an event, a
pipe or a Zenoh query with a timeout; every child process is stopped and checked.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from lau_platform.config import replace_path
from lau_platform.params import BenchConfig
from lau_platform.records import Record
from lau_platform.runtime import Controls, InProcessLink, run
from lau_platform.scenarios import RunContext, run_system
from lau_platform.signals import ActuatorCommand, SensorFrame
from lau_platform.system import system_of
from lau_platform.transport import codec
from lau_platform.transport.keys import Keys
from lau_platform.transport.processes import child_env, cli_command
from lau_platform.transport.requests import query_telemetry, send_setpoint
from lau_platform.transport.session import endpoints_for, open_session
from lau_platform.transport.zenoh_link import zenoh_link
from sim.plant import BenchPlant, LauPlant
from tests.conftest import BENCH_TOML, ROOT

N_TICKS = 600          # 60 ms simulated: enough for every path, short for 2 shared cores
TUNING = "improved"


@pytest.fixture
def hub_dir() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="lz", dir="/tmp") as d:
        yield Path(d)


def _cfg(bench: BenchConfig, hub_dir: Path, delay: int = 0) -> BenchConfig:
    zc = dataclasses.replace(bench.zenoh, listen=(f"unixsock-stream/{hub_dir}/hub.sock",),
                             startup_timeout_s=60.0, lockstep_timeout_ms=5000.0)
    cfg = dataclasses.replace(bench, zenoh=zc)
    return replace_path(cfg, "simulation.actuation_delay_ticks", delay)


def _plant(cfg: BenchConfig) -> BenchPlant:
    return BenchPlant(LauPlant(cfg, unit="unit0", seed=cfg.meta.seed))


def _setpoint(r_mm: float):  # type: ignore[no-untyped-def]
    def act(c: Controls) -> None:
        c.units[0].set_setpoint_mm(r_mm)
    return act


def _inprocess(cfg: BenchConfig, r_mm: float) -> Record:
    rec = Record("t", cfg.meta.seed, {})
    system = system_of(cfg)
    run(system, _plant(cfg), InProcessLink(system, TUNING), N_TICKS, rec,
        setup=_setpoint(r_mm))
    return rec


def _client(cfg: BenchConfig) -> zenoh.Session:
    ep = endpoints_for(cfg.zenoh, hub=False, listen=["none"])
    return open_session(cfg.zenoh, ep, mode="client")


def _assert_same(a: Record, b: Record) -> None:
    assert sorted(a.signals) == sorted(b.signals)
    differ = [k for k in a.signals if not np.array_equal(a[k], b[k])]
    assert not differ, f"signals differ between in-process and Zenoh: {differ}"
    assert a.units == b.units


@pytest.mark.parametrize("delay", [0, 1])
def test_distributed_run_equals_in_process_bit_for_bit(bench: BenchConfig, hub_dir: Path,
                                                       delay: int) -> None:
    cfg = _cfg(bench, hub_dir, delay)
    ref = _inprocess(cfg, 2.5)
    ctx = RunContext(config=cfg, config_path=str(BENCH_TOML), seed=cfg.meta.seed,
                     duration_s=N_TICKS * cfg.simulation.ts_s,
                     options={"tuning": TUNING, "transport": "zenoh"})
    rec = Record("t", cfg.meta.seed, {})
    run_system(ctx, "t", system_of(cfg), _plant(cfg), N_TICKS, rec, tuning=TUNING,
               setup=_setpoint(2.5))
    _assert_same(ref, rec)
    assert rec.meta["transport"]["deadline_misses"] == 0
    assert rec.meta["transport"]["ticks"] == N_TICKS


def test_bad_frames_and_setpoints_are_rejected_counted_and_change_nothing(
        bench: BenchConfig, hub_dir: Path) -> None:
    """Garbage injected on the sensor, actuator and setpoint keys during a lockstep run is
    rejected and counted by its receiver; the record is still bit-identical to the clean
    in-process run, so none of it reached the plant or the controller."""
    cfg = _cfg(bench, hub_dir)
    ref = _inprocess(cfg, 2.5)
    keys = Keys(cfg.meta.platform)
    good_act = codec.encode_actuator("unit0", ActuatorCommand(3, 0.45, 0.0))
    good_sen = codec.encode_sensor("unit0", SensorFrame(0, 1.0, False, 1.0, 0.4))
    bad_actuator = [
        good_act[:-3],                                                   # truncated
        good_act[:2] + bytes([2]) + good_act[3:],                        # wrong version
        codec.encode_actuator("unit0", ActuatorCommand(10**6, 0.45, 0.0)),  # wrong tick
        codec.encode_actuator("unit0", ActuatorCommand(3, float("nan"), 0.0)),  # not finite
        good_sen,                                                        # wrong kind
    ]
    bad_sensor = [
        good_sen[:25],                                                   # truncated
        good_sen[:2] + bytes([7]) + good_sen[3:],                        # wrong version
        codec.encode_sensor("unit0", SensorFrame(1, 1.0, False, 1.0, 0.4)),  # stale tick
        codec.encode_sensor("unit9", SensorFrame(50, 1.0, False, 1.0, 0.4)),  # wrong unit
        good_act,                                                        # wrong kind
    ]
    refusals: list[str] = []

    def inject(c: Controls) -> None:
        s = c.units[0].sim.session
        for data in bad_actuator:
            s.put(keys.actuator("unit0"), data)
        for data in bad_sensor:
            s.put(keys.sensor("unit0"), data)
        for req in (b"not json", b'{"to": "2.5 furlongs"}', b'{"r_mm": 20.0}'):
            try:
                send_setpoint(s, keys, "unit0", req, 5.0)
            except Exception as exc:
                refusals.append(str(exc))

    system = system_of(cfg)
    with zenoh_link(system, tuning=TUNING) as link:
        sim = link.sim
        rec = Record("t", cfg.meta.seed, {})
        run(system, _plant(cfg), link, N_TICKS, rec, setup=_setpoint(2.5),
            schedule={3: inject})
        tel = {t["role"]: t for t in query_telemetry(sim.session, keys.all_telemetry, 5.0)}
    _assert_same(ref, rec)
    assert sim.counters.rejected == len(bad_actuator)
    assert sim.counters.deadline_misses == 0
    agent = tel["agent"]["counters"]
    # 5 bad sensor frames + 2 malformed setpoint requests; the out-of-range one is refused
    # by the controller (counted under setpoints.refused).
    assert agent["rejected"] == len(bad_sensor) + 2
    assert tel["agent"]["setpoints"] == {"accepted": 1, "refused": 3}
    assert len(refusals) == 3
    assert "expected a JSON object" in refusals[0]
    assert "expected a length" in refusals[1]
    assert "inside the travel" in refusals[2]


def test_telemetry_answered_by_every_process_while_running(bench: BenchConfig,
                                                           hub_dir: Path) -> None:
    import threading

    cfg = _cfg(bench, hub_dir)
    stop = threading.Event()
    seen: dict[str, dict] = {}
    system = system_of(cfg)
    # open mode: this test is about telemetry, its client holds no credential
    with zenoh_link(system, tuning=TUNING, stop=stop, open_mode=True) as link:
        th = threading.Thread(target=run, args=(system, _plant(cfg), link, 10**7),
                              kwargs={"stop": stop})
        th.start()
        client = _client(cfg)
        try:
            # answers are cached and rate-limited (node.py): poll gently, keep the latest
            end = time.monotonic() + 120.0
            while time.monotonic() < end and not stop.wait(0.05):
                rows = query_telemetry(client, Keys("bench").all_telemetry, 2.0)
                seen.update({r["role"]: r for r in rows})
                if all(seen.get(r, {}).get("state") == "running" and seen[r]["tick"] > 10
                       for r in ("sim", "agent")):
                    break
        finally:
            client.close()
            stop.set()
            th.join(30)
    assert not th.is_alive()
    for role in ("sim", "agent"):
        t = seen[role]
        assert t["state"] == "running" and t["tick"] > 10, t
        assert {"received", "rejected", "deadline_misses"} <= set(t["counters"])
        assert t["sim_time_s"] == pytest.approx(t["tick"] * 1e-4)
    assert seen["agent"]["id"] == "unit0" and seen["sim"]["peers"]["agent/unit0"] == "alive"


def _launch(hub_dir: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        cli_command("launch", "--config", str(BENCH_TOML), "--zenoh-listen",
                    f"unixsock-stream/{hub_dir}/hub.sock", "--open", *extra),
        env=child_env(), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _cli(hub_dir: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        cli_command(*args, "--config", str(BENCH_TOML), "--zenoh-connect",
                    f"unixsock-stream/{hub_dir}/hub.sock", "--open"),
        env=child_env(), cwd=ROOT, capture_output=True, text=True, timeout=60)


def _running_telemetry(hub_dir: Path) -> dict[str, dict]:
    for _ in range(60):
        proc = _cli(hub_dir, "telemetry", "--json", "--timeout", "1")
        rows = json.loads(proc.stdout) if proc.stdout.strip() else []
        tel = {r["role"]: r for r in rows}
        if tel.get("sim", {}).get("state") == "running" and "agent" in tel:
            return tel
    raise AssertionError("launch: simulator never reported running")


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # A zombie is gone for our purpose only once reaped; launch must have reaped it.
    with open(f"/proc/{pid}/stat") as fh:
        return fh.read().split()[2] == "Z"


def test_launch_move_and_sigterm_leave_no_orphans(hub_dir: Path) -> None:
    proc = _launch(hub_dir)
    try:
        first = proc.stdout.readline()
        assert "Zenoh endpoint" in first and "hub.sock" in first, first
        tel = _running_telemetry(hub_dir)
        pids = [tel["sim"]["pid"], tel["agent"]["pid"]]
        table = _cli(hub_dir, "telemetry")
        assert table.returncode == 0 and "sim" in table.stdout and "unit0" in table.stdout
        bad = _cli(hub_dir, "move", "--unit", "unit0", "--to", "20mm")
        assert bad.returncode != 0 and "inside the travel" in bad.stderr, bad.stderr
        bad = _cli(hub_dir, "move", "--unit", "unit0", "--to", "two mm")
        assert bad.returncode != 0 and "expected a length" in bad.stderr, bad.stderr
        ok = _cli(hub_dir, "move", "--unit", "unit0", "--to", "0.5mm")
        assert ok.returncode == 0 and json.loads(ok.stdout)["r_mm"] == 0.5, ok.stderr
        after = _running_telemetry(hub_dir)["agent"]
        assert after["setpoints"] == {"accepted": 1, "refused": 2}
        assert after["agent"]["setpoint_mm"] == 0.5
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "stopped by signal" in out and "sim=0" in out and "agent/unit0=0" in out, out
    assert all(_gone(p) for p in pids)


def test_launch_reports_a_killed_child_with_its_exit_code(hub_dir: Path) -> None:
    proc = _launch(hub_dir)
    try:
        proc.stdout.readline()
        tel = _running_telemetry(hub_dir)
        pids = [tel["sim"]["pid"], tel["agent"]["pid"]]
        os.kill(tel["agent"]["pid"], signal.SIGKILL)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1
    assert "agent/unit0 crashed with exit code -9" in err, err
    # The simulator saw the liveliness token go and said so before launch stopped it.
    assert "lost peer agent/unit0" in err
    assert all(_gone(p) for p in pids)


def test_programs_refuse_bad_endpoints_in_one_line() -> None:
    proc = subprocess.run(
        cli_command("telemetry", "--config", str(BENCH_TOML), "--zenoh-connect", "udp/x"),
        env=child_env(), cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "--zenoh-connect: expected an endpoint" in proc.stderr
    assert proc.stdout == ""          # refused before any telemetry was printed


@pytest.mark.parametrize("delay", [0, 1])
def test_realtime_paces_to_the_wall_clock_and_reports_its_misses(bench: BenchConfig,
                                                                 hub_dir: Path,
                                                                 delay: int) -> None:
    """``--realtime``: tick k starts no earlier than t0 + k Ts; a command that is not there by
    the end of its tick is a deadline miss (the last command is applied), never a wait for the
    lockstep timeout (5 s here); the counts reach the stats and the telemetry."""
    cfg = _cfg(bench, hub_dir, delay)
    n = 300                                  # 30 ms at 10 kHz
    ts = cfg.simulation.ts_s
    system = system_of(cfg)
    with zenoh_link(system, tuning=TUNING) as link:
        sim = link.sim
        rec = Record("t", cfg.meta.seed, {})
        stats = run(system, _plant(cfg), link, n, rec, setup=_setpoint(2.5),
                    realtime=True).stats
        tel = {t["role"]: t for t in query_telemetry(sim.session,
                                                     Keys("bench").all_telemetry, 5.0)}
    assert stats["realtime"] is True and stats["ticks"] == n
    assert stats["wall_s"] >= (n - 1) * ts          # paced: never faster than the clock
    # A miss costs at most the rest of its tick: far below one 5 s lockstep timeout.
    assert stats["wall_s"] < 4.0, stats
    assert 0 <= stats["deadline_misses"] <= n
    assert stats["deadline_misses"] == sim.counters.deadline_misses
    assert stats["deadline_misses"] == sim.deadline_misses_by_unit["unit0"]
    assert tel["sim"]["realtime"] is True
    assert tel["sim"]["counters"]["deadline_misses"] == stats["deadline_misses"]
    # Late commands are rejected as stale, they never reach the plant out of order.
    assert sim.counters.rejected <= stats["deadline_misses"]
    assert rec["applied_pressure_bar"].shape == (n,)
    assert np.isfinite(rec["x_hat_nm"]).all()        # the agent's log arrived complete
    print(f"realtime delay={delay}: {stats['deadline_misses']} misses, "
          f"{stats['overruns']} overruns in {n} ticks")


def test_signal_log_requests_are_checked(bench: BenchConfig, hub_dir: Path) -> None:
    """A fetch before start or an unknown op is refused with a reason (and counted)."""
    from lau_platform.errors import UsageError
    from lau_platform.transport.sim_node import _log_request

    cfg = _cfg(bench, hub_dir)
    keys = Keys(cfg.meta.platform)
    with zenoh_link(system_of(cfg), tuning=TUNING) as link:
        sim = link.sim
        with pytest.raises(UsageError, match="expected a started log"):
            _log_request(sim.session, keys, "unit0", {"op": "fetch"}, 5.0)
        with pytest.raises(UsageError, match="expected op 'start' or 'fetch'"):
            _log_request(sim.session, keys, "unit0", {"op": "erase"}, 5.0)
        tel = {t["role"]: t for t in query_telemetry(sim.session, keys.all_telemetry, 5.0)}
    assert tel["agent"]["counters"]["rejected_by_kind"] == {"log": 2}
