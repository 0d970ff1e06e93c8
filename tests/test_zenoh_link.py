"""The lockstep loop over Zenoh (lau_platform.transport.zenoh_link) on real sessions on loopback.

The simulator hub listens on a unix socket in a fresh temporary directory and the agents on
ephemeral loopback TCP ports, so parallel runs cannot collide. Every wait is on an event, a
pipe or a Zenoh query with a timeout; every child process is stopped and checked. Each run is
compared with the same system in one process, bit for bit.
"""

from __future__ import annotations

import dataclasses
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from lau_platform.params import BenchConfig
from lau_platform.records import Record
from lau_platform.runtime import Controls, InProcessLink, run
from lau_platform.scenarios import RunContext, run_system
from lau_platform.signals import ActuatorCommand, SensorFrame
from lau_platform.system import system_of
from lau_platform.transport import codec
from lau_platform.transport.keys import Keys
from lau_platform.transport.requests import query_telemetry, send_setpoint
from lau_platform.transport.session import endpoints_for, open_session
from lau_platform.transport.zenoh_link import zenoh_link
from sim.plant import BenchPlant, LauPlant
from sim.platform_plant import PlatformPlant
from tests.conftest import BENCH_TOML, PLATFORM4_TOML
from tests.platform_harness import WAIT_S
from tests.zenoh_cases import TUNING, bench_on_hub, platform_on_hub

N_TICKS = 600          # 60 ms simulated: enough for every path, short for 2 shared cores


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
    return open_session(cfg.zenoh, ep, mode="client", connect_timeout_s=WAIT_S)


def _assert_same(a: Record, b: Record) -> None:
    assert sorted(a.signals) == sorted(b.signals)
    differ = [k for k in a.signals if not np.array_equal(a[k], b[k])]
    assert not differ, f"signals differ between in-process and Zenoh: {differ}"
    assert a.units == b.units


def _child_policies(link) -> set[int]:  # type: ignore[no-untyped-def]
    """The scheduling policies of every thread of the link's running children (a thread or a
    child that ends while they are read is skipped: the run may be ending)."""
    out = set()
    for proc in link.children.procs.values():
        try:
            tids = os.listdir(f"/proc/{proc.pid}/task")
        except FileNotFoundError:
            continue
        for tid in tids:
            try:
                out.add(os.sched_getscheduler(int(tid)))
            except ProcessLookupError:
                continue
    return out


def _both(cfg, n: int, target) -> tuple[Record, Record, dict]:  # type: ignore[no-untyped-def]
    """The same system and schedule in one process and distributed (one agent process per
    unit and the coordinator)."""
    system = system_of(cfg)
    ref = Record("t", cfg.meta.seed, {})
    run(system, PlatformPlant(cfg), InProcessLink(system, "improved"), n, ref, setup=target)
    rec = Record("t", cfg.meta.seed, {})
    with zenoh_link(system, tuning="improved") as link:
        assert os.SCHED_BATCH not in _child_policies(link)
        stats = run(system, PlatformPlant(cfg), link, n, rec, setup=target).stats
        # a lockstep run puts the controllers it spawned on SCHED_BATCH, every thread
        assert _child_policies(link) == {os.SCHED_BATCH}
    return ref, rec, stats


@pytest.mark.parametrize("delay", [0, 1])
def test_distributed_run_equals_in_process_bit_for_bit(bench: BenchConfig, hub_dir: Path,
                                                       delay: int) -> None:
    cfg = bench_on_hub(bench, hub_dir, delay)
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
    cfg = bench_on_hub(bench, hub_dir)
    ref = _inprocess(cfg, 2.5)
    keys = Keys(cfg.meta.platform)
    good_act = codec.encode_actuator("unit0", ActuatorCommand(3, 0.45, 0.0))
    good_sen = codec.encode_sensors({"unit0": SensorFrame(0, 1.0, False, 1.0, 0.4)})
    bad_actuator = [
        good_act[:-3],                                                   # truncated
        good_act[:2] + bytes([9]) + good_act[3:],                        # wrong version
        codec.encode_actuator("unit0", ActuatorCommand(10**6, 0.45, 0.0)),  # wrong tick
        codec.encode_actuator("unit0", ActuatorCommand(3, float("nan"), 0.0)),  # not finite
        good_sen,                                                        # wrong kind
    ]
    bad_sensor = [
        good_sen[:25],                                                   # truncated
        good_sen[:2] + bytes([7]) + good_sen[3:],                        # wrong version
        codec.encode_sensors({"unit0": SensorFrame(1, 1.0, False, 1.0, 0.4)}),  # stale tick
        codec.encode_sensors({"unit9": SensorFrame(50, 1.0, False, 1.0, 0.4)}),  # no unit0
        # no unit0 / unit0 twice, at a tick the agent's window would take: refused without
        # making the simulator's frames 3..5 look stale (they would be skipped)
        codec.encode_sensors({"unit9": SensorFrame(8, 1.0, False, 1.0, 0.4)}),
        codec.encode_sensors({u: SensorFrame(8, 1.0, False, 1.0, 0.4)
                              for u in ("unit0", "unit1")}).replace(b"unit1", b"unit0"),
        good_act,                                                        # wrong kind
    ]
    refusals: list[str] = []

    def inject(c: Controls) -> None:
        s = c.units[0].sim.session
        for data in bad_actuator:
            s.put(keys.actuator("unit0"), data)
        for data in bad_sensor:
            s.put(keys.sensor, data)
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
    # 7 bad sensor frames + 2 malformed setpoint requests; the out-of-range one is refused
    # by the controller (counted under setpoints.refused).
    assert agent["rejected"] == len(bad_sensor) + 2
    assert tel["agent"]["setpoints"] == {"accepted": 1, "refused": 3}
    assert len(refusals) == 3
    assert "expected a JSON object" in refusals[0]
    assert "expected a length" in refusals[1]
    assert "inside the travel" in refusals[2]


def test_telemetry_answered_by_every_process_while_running(bench: BenchConfig,
                                                           hub_dir: Path) -> None:

    cfg = bench_on_hub(bench, hub_dir)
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


@pytest.mark.parametrize("delay", [0, 1])
def test_realtime_paces_to_the_wall_clock_and_reports_its_misses(bench: BenchConfig,
                                                                 hub_dir: Path,
                                                                 delay: int) -> None:
    """``--realtime``: tick k starts no earlier than t0 + k Ts; a command that is not there by
    the end of its tick is a deadline miss (the last command is applied), never a wait for the
    lockstep timeout (5 s here); the counts reach the stats and the telemetry."""
    cfg = bench_on_hub(bench, hub_dir, delay)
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
        assert os.SCHED_BATCH not in _child_policies(link)   # paced: default scheduling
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
    # the agent's log arrived complete: every row from the first tick it ran (ticks it
    # skipped at the start, stale on arrival, were deadline misses; no row is shifted)
    x_hat = rec["x_hat_nm"]
    first = int(np.argmax(np.isfinite(x_hat)))
    assert np.isfinite(x_hat[first:]).all() and first <= stats["deadline_misses"]
    print(f"realtime delay={delay}: {stats['deadline_misses']} misses, "
          f"{stats['overruns']} overruns in {n} ticks")


@pytest.mark.parametrize("delay", [0, 1])
def test_distributed_platform_equals_in_process_bit_for_bit(hub_dir: Path, delay: int) -> None:
    cfg = platform_on_hub(hub_dir, delay)
    n = 400                                   # 40 ms: 40 coordinator ticks

    def target(c: Controls) -> None:
        c.coordinator.set_target(z_m=2.5e-3, rx_rad=20e-6)

    ref, rec, stats = _both(cfg, n, target)
    assert stats["deadline_misses"] == 0 and stats["ticks"] == n
    assert sorted(ref.signals) == sorted(rec.signals)
    differ = [k for k in ref.signals if not np.array_equal(ref[k], rec[k])]
    assert not differ, f"signals differ between in-process and Zenoh: {differ}"


def test_a_recorded_run_survives_lost_poses(hub_dir: Path) -> None:
    """Poses dropped by the simulator's injected faults: the coordinator never runs those
    ticks, the units hold its last commands, and the record is complete, with the rows of the
    ticks not run repeating the row before (every other row at its own tick)."""
    cfg = platform_on_hub(hub_dir)
    faults = dataclasses.replace(cfg.zenoh.faults, kinds=("pose",), drop_fraction=0.2)
    cfg = dataclasses.replace(cfg, zenoh=dataclasses.replace(
        cfg.zenoh, faults=faults, lockstep_timeout_ms=300.0))
    system = system_of(cfg)
    n = 400                                   # 40 coordinator ticks
    rec = Record("t", cfg.meta.seed, {})
    with zenoh_link(system, tuning=TUNING) as link:
        run(system, PlatformPlant(cfg), link, n, rec,
            setup=lambda c: c.coordinator.set_target(z_m=2.5e-3))
        dropped = link.sim.telemetry()["faults_injected"]["dropped"]
        coord = {t["role"]: t for t in query_telemetry(
            link.sim.session, Keys(system.platform).all_telemetry, 10.0)}["coordinator"]
    assert dropped >= 2                       # the seeded stream drops some (20 %)
    # ticks not run: the poses lost, and those the coordinator dropped or skipped itself
    # (no report in time on a loaded machine, a newer pose already there)
    frames = coord["frames"]
    not_run = dropped + frames["poses_dropped"] + frames["poses_skipped"]
    t = rec["coord_t_s"]
    rows = n // system.ratio
    assert t.shape == (rows,)
    # a tick not run repeats the row before (NaN for a first tick not run)
    held = np.r_[False, t[1:] == t[:-1]] | np.isnan(t)
    assert int(np.count_nonzero(held)) == not_run
    row_time = np.arange(rows) * system.ratio * cfg.simulation.ts_s
    assert np.array_equal(t[~held], row_time[~held])       # every other row at its own tick
    assert np.isfinite(rec["z_true_nm"]).all()
    assert np.ptp(rec["z_true_nm"][-100:]) < 1e3           # held within 1 um


def test_four_unit_platform_distributed_equals_in_process(hub_dir: Path) -> None:
    """N is not hard-coded: config/npps100_4unit.toml, four agent processes."""
    cfg = platform_on_hub(hub_dir, toml=PLATFORM4_TOML)
    assert cfg.n_units == 4

    def target(c: Controls) -> None:
        c.coordinator.set_target(z_m=2.5e-3, ry_rad=-10e-6)

    ref, rec, stats = _both(cfg, 200, target)
    assert stats["deadline_misses"] == 0 and stats["units"] == 4
    assert [k for k in ref.signals if not np.array_equal(ref[k], rec[k])] == []
    assert "coord_u3_f_cmd_n" in rec.signals
