"""The agent's Zenoh node (lau_platform.transport.agent_node) over real sessions on loopback.

Under foreign traffic and without their coordinator: a distributed platform floats at 2.5 mm
(simulator in this process, one process per agent, the coordinator process); a foreign Zenoh
client of its own sends what the receivers must refuse or survive. Each test checks the
counters that say what was refused and that the pose stays inside its hold band. The last
test kills the coordinator: the units hold, then land at most at 1 mm/s, and a restarted
coordinator takes over where the platform is.
"""

from __future__ import annotations

import dataclasses
import json
import queue
import subprocess
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from lau_platform.errors import UsageError
from lau_platform.params import BenchConfig
from lau_platform.runtime import Controls
from lau_platform.signals import SensorFrame
from lau_platform.system import coordinator_ratio, system_of, write_config_json
from lau_platform.transport import codec
from lau_platform.transport.keys import Keys
from lau_platform.transport.processes import agent_argv, child_env
from lau_platform.transport.requests import query_telemetry
from lau_platform.transport.session import Endpoints, endpoints_for, open_session
from lau_platform.transport.zenoh_link import zenoh_link
from tests.conftest import ROOT
from tests.platform_harness import (
    WAIT_S,
    RunningPlatform,
    floating_platform,
    foreign_client,
    platform_config,
    poll,
    publisher,
    rss_kb,
)
from tests.subprocesses import finish
from tests.zenoh_cases import TUNING, bench_on_hub, platform_on_hub, wait_matching


def test_platform_agent_waits_for_its_force_and_equals_the_in_process_agent(
        hub_dir: Path) -> None:
    """A real agent process (``lau-platform agent`` on the platform config) driven by the test
    as simulator and coordinator: its commands and reports equal LauAgent's in-process with
    the force bookkeeping of the lockstep runtime (force of tick c in force from c + 1)."""

    from agents.lau_agent import LauAgent

    cfg = platform_on_hub(hub_dir)
    keys = Keys(cfg.meta.platform)
    ratio = coordinator_ratio(cfg)
    unit = "unit1"
    hub_ep = endpoints_for(cfg.zenoh, hub=True)
    hub = open_session(cfg.zenoh, hub_ep)
    proc = None
    try:
        acts: queue.SimpleQueue = queue.SimpleQueue()
        reps: queue.SimpleQueue = queue.SimpleQueue()
        s1 = hub.declare_subscriber(keys.actuator(unit), zenoh.handlers.Callback(
            lambda s: acts.put(s.payload.to_bytes())))
        s2 = hub.declare_subscriber(keys.report(unit), zenoh.handlers.Callback(
            lambda s: reps.put(s.payload.to_bytes())))
        sensor = hub.declare_publisher(keys.sensor)
        force = hub.declare_publisher(keys.force(unit))
        path = write_config_json(cfg, hub_dir)
        proc = subprocess.Popen(agent_argv(str(path), unit, "improved",
                                           Endpoints(hub_ep.listen, ()), ["--open"]),
                                env=child_env(), cwd=ROOT, stderr=subprocess.PIPE, text=True)
        wait_matching(sensor)
        wait_matching(force)
        ref = LauAgent(cfg.unit_bench_config(1), tuning="improved", unit=unit)
        ref.set_platform_command_n(0.0)
        n = 3 * ratio + 1
        f_cmd = 0.0
        for k in range(n):
            fr = SensorFrame(k, 30.0 + 0.5 * k, False, 0.0, 0.002 * k)
            sensor.put(codec.encode_sensors({unit: fr}))
            if k == ratio + 1:
                # tick ratio+1 needs the force of coordinator tick `ratio`, not sent yet:
                # the agent must wait for it (nothing arrives within 0.3 s)
                with pytest.raises(queue.Empty):
                    acts.get(timeout=0.3)
            if k % ratio == 1 and k > 1:
                force.put(codec.encode_force(unit, k - 1, f_cmd))
            want = ref.tick(fr)
            _, got = codec.decode_actuator(acts.get(timeout=30), unit)
            assert (got.tick, got.pressure_bar, got.current_ma) == \
                (k, want.pressure_bar, want.current_ma)
            if k % ratio == 0:
                tick, rep = codec.decode_report(reps.get(timeout=30), unit)
                # the last field is the force the unit delivers: the command in force
                assert tick == k and rep[:4] == ref.report() and rep[4] == f_cmd
                f_cmd = 0.5 + 0.1 * k            # the "coordinator" answers for tick k
                ref.set_platform_command_n(f_cmd)
                if k == 0:
                    force.put(codec.encode_force(unit, 0, f_cmd))
        tel = {t["role"]: t for t in query_telemetry(hub, keys.all_telemetry, 5.0)}
        plat = tel["agent"]["platform"]
        assert plat["coordinator_every_ticks"] == ratio and plat["force_misses"] == 0
        assert plat["force_tick"] == 2 * ratio
        s1.undeclare()
        s2.undeclare()
    finally:
        if proc is not None:
            _, err = finish(proc)
            assert proc.returncode == 0, err
        hub.close()


def test_signal_log_requests_are_checked(bench: BenchConfig, hub_dir: Path) -> None:
    """A fetch before start or an unknown op is refused with a reason (and counted)."""
    from lau_platform.transport.sim_node import _log_request

    cfg = bench_on_hub(bench, hub_dir)
    keys = Keys(cfg.meta.platform)
    with zenoh_link(system_of(cfg), tuning=TUNING) as link:
        sim = link.sim
        with pytest.raises(UsageError, match="expected a started log"):
            _log_request(sim.session, keys, "unit0", {"op": "fetch"}, 5.0)
        with pytest.raises(UsageError, match="expected op 'start' or 'fetch'"):
            _log_request(sim.session, keys, "unit0", {"op": "erase"}, 5.0)
        tel = {t["role"]: t for t in query_telemetry(sim.session, keys.all_telemetry, 5.0)}
    assert tel["agent"]["counters"]["rejected_by_kind"] == {"log": 2}


#: The hold band of the floating platform under attack (from its 2.5 mm and level start):
#: far above its nm-level steady state, far below what the attacks did before (mm, mrad).
Z_BAND_NM = 100.0
TILT_BAND_NRAD = 1000.0
#: Resident memory a flood may add to a process (kB).
RSS_GROWTH_KB = 20000
#: Wall seconds the loop may take after a flood to run at its earlier speed again.
RECOVER_S = 60.0
#: A fuzz run's oversized payloads grow the allocator's and Zenoh's buffer pools once (about
#: 36 MB measured, then flat): its first round may add this much (kB), a second round of the
#: same size next to nothing (FUZZ_ROUND_KB): memory bounded, not growing with the messages.
FUZZ_FIRST_KB = 64000
FUZZ_ROUND_KB = 8000
FUZZ_MESSAGES = 10000
#: An oversized frame: a thousand times a SENSOR frame, still inside one 64 kB batch of the
#: low-latency transport (which drops a larger message silently, and with it the link).
OVERSIZED = 50000


@pytest.fixture(scope="module")
def platform() -> Iterator[RunningPlatform]:
    with floating_platform("lza") as p:
        yield p


def _in_band(p: RunningPlatform, since: int) -> None:
    pose = p.plant.pose_array(since)
    assert pose.shape[0] > 0
    z = pose[:, 1] - 2.5e6
    assert np.max(np.abs(z)) < Z_BAND_NM, f"z left its band: {z.min():.1f}..{z.max():.1f} nm"
    assert np.max(np.abs(pose[:, 2:])) < TILT_BAND_NRAD


def _rejected(p: RunningPlatform, proc: str, kind: str) -> int:
    return int(p.telemetry()[proc]["counters"]["rejected_by_kind"].get(kind, 0))


def test_absurd_sensor_values_never_reach_the_estimator(platform: RunningPlatform) -> None:
    """A foreign client sends SENSOR frames of tick k carrying only unit0's entry, x = 1e300
    (or an absurd pressure), before the simulator's frame k (from the loop's thread, which
    waits until unit0's agent has ticked on it: the foreign frame wins every time): the agent
    of unit0 ticks on its prediction and refuses the simulator's frame k as not newer, the
    estimate stays at the unit's height and the pose in its band; the other agents refuse the
    foreign frame (no entry of theirs) and count it."""
    p = platform
    assert p.link is not None
    session = p.link.sim.session
    since = len(p.plant.trace)
    n_spoofs = 15
    before = _rejected(p, "agent/unit0", "sensor")
    before_1 = _rejected(p, "agent/unit1", "sensor")

    def handled() -> int:        # frames unit0's agent ticked on its prediction, or refused
        t = query_telemetry(session, p.keys.telemetry("agent", "unit0"), WAIT_S,
                            fresh=True)[0]
        return int(t["frames"]["implausible"] + t["counters"]["rejected"])

    done: queue.SimpleQueue[int] = queue.SimpleQueue()
    with foreign_client(p.cfg) as client:
        pub = publisher(client, p.keys.sensor)

        def spoof(i: int, k: int) -> Any:
            def act(_c: Controls) -> None:    # (the loop's thread, before frame k is sent)
                bad = SensorFrame(k, 1e300, False, 2500.0, 0.45) if i % 2 else \
                    SensorFrame(k, 2.5e6, False, 2500.0, 40.0)
                n0 = handled()
                pub.put(codec.encode_sensors({"unit0": bad}))
                poll(lambda: handled() > n0, what="unit0's agent handling the foreign frame")
                done.put(k)
            return act

        k0 = p.tick + 50
        for i in range(n_spoofs):
            p.schedule[k0 + 5 * i] = spoof(i, k0 + 5 * i)
        for _ in range(n_spoofs):
            done.get(timeout=WAIT_S)
    p.wait_tick(p.tick + 100)
    tel = p.telemetry()["agent/unit0"]
    assert tel["frames"]["implausible"] > 0          # the foreign frames won ...
    # ... and the simulator's frames of their ticks were refused, or the foreign ones
    assert tel["counters"]["rejected_by_kind"]["sensor"] - before >= n_spoofs
    assert abs(tel["agent"]["x_hat_mm"] - 2.5) < 1e-3  # ... none reached the estimator
    assert "sensor frame" in tel["counters"]["last_rejection"]
    assert _rejected(p, "agent/unit1", "sensor") - before_1 >= n_spoofs
    _in_band(p, since)


def test_a_flood_of_future_force_commands_costs_no_memory_and_no_speed(
        platform: RunningPlatform) -> None:
    """100 000 FORCE frames of future coordinator ticks to unit1 (none of which the run
    reaches while it lasts: a command for the tick in force is a foreign writer's race,
    which access control closes): refused and counted; the agent's memory stays bounded and
    the loop as fast as before."""
    p = platform
    pid = p.child_pid("agent/unit1")
    ratio = p.system.ratio

    def rate() -> float:
        # the best of three windows: a burst of load from the machine's other jobs slows one
        # window, a flood that leaves the loop slow slows all three
        best = 0.0
        for _ in range(3):
            k0, t0 = p.tick, time.monotonic()
            p.wait_tick(k0 + 200)
            best = max(best, (p.tick - k0) / (time.monotonic() - t0))
        return best

    rate_before, rss_before = rate(), rss_kb(pid)
    since = len(p.plant.trace)
    before = _rejected(p, "agent/unit1", "force")
    with foreign_client(p.cfg) as client:
        pub = publisher(client, p.keys.force("unit1"))
        k = p.tick
        for i in range(100000):
            pub.put(codec.encode_force("unit1", (k // ratio + 10**5 + i) * ratio, 30.0))
    p.wait_tick(p.tick + 300)

    def refused(tel: dict) -> int:
        return (tel["counters"]["rejected_by_kind"].get("force", 0) - before
                + tel["frames"]["inbox_dropped"])

    # the agent reads the flood off its channel after the frames it needs (seconds on a busy
    # machine): every frame must be counted by then, refused or dropped
    def counted() -> dict | None:
        tel = p.telemetry().get("agent/unit1")     # (a reply can be lost on a busy machine)
        return tel if tel is not None and refused(tel) >= 100000 else None

    tel = poll(counted, what="every flood frame refused or dropped")
    assert rss_kb(pid) - rss_before < RSS_GROWTH_KB
    assert tel["platform"]["coordinator"] == "present"
    # the agent still works through the flood's frames for a while (seconds on a busy
    # machine): the loop must be back to speed within RECOVER_S, not stay slow
    end = time.monotonic() + RECOVER_S
    while (after := rate()) <= 0.3 * rate_before:
        assert time.monotonic() < end, \
            f"the loop stayed slow after the flood: {after:.0f} vs {rate_before:.0f} ticks/s"
    _in_band(p, since)


def _fuzz_payloads(rng: np.random.Generator, unit: str, k: int, ratio: int) -> Iterator[
        tuple[str, bytes]]:
    """(kind, payload) of FUZZ_MESSAGES frames: random bytes, truncated or corrupted frames,
    NaN, future and past ticks, extreme finite values, oversized payloads."""
    good = codec.encode_sensors({unit: SensorFrame(k, 2.5e6, False, 2500.0, 0.45)})
    extreme = (1e308, -1e308, 1e-308, 5e15)
    for i in range(FUZZ_MESSAGES):
        r = i % 8
        if r == 0:
            yield "sensor", rng.bytes(int(rng.integers(0, 80)))
        elif r == 1:
            yield "sensor", good[:int(rng.integers(0, len(good)))]
        elif r == 2:
            bad = bytearray(good)
            bad[int(rng.integers(0, len(bad)))] ^= 0xFF
            yield "sensor", bytes(bad)
        elif r == 3:
            yield "sensor", codec.encode_sensors({unit: SensorFrame(
                int(rng.integers(k + 10**6, 2**63 - 1)), float(rng.choice(extreme)), False,
                2500.0, 0.45)})
        elif r == 4:
            yield "force", codec.encode_force(unit, int(rng.integers(0, 2**59)) * ratio,
                                              float(rng.choice(extreme)))
        elif r == 5:
            yield "force", codec.encode_force(unit, (k // ratio + 1) * ratio, float("nan"))
        elif r == 6:
            yield "sensor", rng.bytes(OVERSIZED) if i % 80 == 6 else good + b"\0"
        else:
            yield "force", codec.encode_pose(k, (1e308, 0.0, 0.0))


def test_fuzzing_an_agent_ends_nothing_and_moves_nothing(platform: RunningPlatform) -> None:
    p = platform
    pid = p.child_pid("agent/unit2")
    rss_before = rss_kb(pid)
    since = len(p.plant.trace)
    tel0 = p.telemetry()["agent/unit2"]
    refused_before = tel0["counters"]["rejected"] + tel0["frames"]["inbox_dropped"]
    rng = np.random.default_rng(20261215)
    rss_round = []
    with foreign_client(p.cfg) as client:
        pubs = {"sensor": publisher(client, p.keys.sensor),
                "force": publisher(client, p.keys.force("unit2"))}
        for _ in range(2):
            for kind, data in _fuzz_payloads(rng, "unit2", p.tick, p.system.ratio):
                pubs[kind].put(data)
            p.wait_tick(p.tick + 50)
            rss_round.append(rss_kb(pid))
        # and requests: oversized, deeply nested, huge numbers, on its log key
        for payload in (b"[" * 3000 + b"]" * 3000, b'{"op": ' + b"9" * 400 + b"}",
                        json.dumps({"op": "fetch", "token": "x" * 200}).encode(),
                        b"\xff\xfe" * 5000):
            for reply in client.get(p.keys.signal_log("agent", "unit2"), payload=payload,
                                    timeout=WAIT_S):
                assert reply.ok is None
    p.wait_tick(p.tick + 300)

    def refused(tel: dict) -> int:
        return tel["counters"]["rejected"] + tel["frames"]["inbox_dropped"] - refused_before

    # every fuzz frame counted, refused or dropped, once the agent has read them all
    def counted() -> dict | None:
        tel = p.telemetry().get("agent/unit2")     # (a reply can be lost on a busy machine)
        return tel if tel is not None and refused(tel) >= 2 * FUZZ_MESSAGES else None

    tel = poll(counted, what="every fuzz frame refused or dropped")
    assert tel["state"] == "running"
    assert rss_round[0] - rss_before < FUZZ_FIRST_KB
    assert rss_round[1] - rss_round[0] < FUZZ_ROUND_KB
    _in_band(p, since)


# --- the coordinator lost ----------------------------------------------------------------

@pytest.fixture
def landing_platform() -> Iterator[RunningPlatform]:
    with tempfile.TemporaryDirectory(prefix="lzl", dir="/tmp") as d:
        cfg = platform_config(Path(d), lockstep_timeout_ms=2000.0)
        cfg = dataclasses.replace(cfg, control=dataclasses.replace(
            cfg.control, coordinator_lost_hold_s=0.02, landing_speed_mm_s=0.5))
        with RunningPlatform(cfg) as p:
            p.wait_tick(200)
            yield p


def test_coordinator_killed_units_hold_then_land_and_a_restarted_one_takes_over(
        landing_platform: RunningPlatform) -> None:
    p = landing_platform
    ts = p.cfg.simulation.ts_s
    hold_ticks = round(p.cfg.control.coordinator_lost_hold_s / ts)
    k_kill = p.tick + 20
    killed = threading.Event()

    def kill(_c: object) -> None:
        p.kill("coordinator")
        killed.set()

    p.schedule[k_kill] = kill
    p.wait_tick(k_kill + hold_ticks + 1500)
    assert killed.is_set()
    tel = p.telemetry()
    for u in p.system.unit_ids:
        plat = tel[f"agent/{u}"]["platform"]
        assert plat["coordinator"] == "lost" and plat["local_hold"]["landing"], plat
    trace = p.plant.pose_array()
    t, z = trace[:, 0], trace[:, 1]
    hold = z[(t > k_kill) & (t <= k_kill + hold_ticks)]
    assert np.max(np.abs(hold - z[t == k_kill][0])) < 20.0           # held, no bump (nm)
    v_mm_s = np.diff(z) / ts * 1e-6
    assert -np.min(v_mm_s) < 1.0                                        # landing <= 1 mm/s
    tail = (t[1:] > k_kill + hold_ticks + 1000)
    assert np.mean(v_mm_s[tail]) < -0.3                                 # it does land
    # a restarted coordinator takes over where the platform is
    p.restart("coordinator")
    poll(lambda: all(p.telemetry()[f"agent/{u}"]["platform"]["local_hold"] is None
                     for u in p.system.unit_ids), what="the agents following again")
    k_back = p.tick
    p.wait_tick(k_back + 500)
    after = p.plant.pose_array()
    after = after[after[:, 0] >= k_back]
    v_after = np.diff(after[:, 1]) / ts * 1e-6
    assert np.max(np.abs(v_after)) < 1.0                                # no kick
    assert np.ptp(after[-100:, 1]) < Z_BAND_NM                          # and it holds
    # the tilt stays where it was taken over (units that landed on their own, from slightly
    # different ticks, may have left the plate tilted: the new coordinator holds that pose)
    assert np.max(np.ptp(after[:, 2:], axis=0)) < 10 * TILT_BAND_NRAD
