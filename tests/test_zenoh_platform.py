"""The distributed platform over real Zenoh sessions on loopback.

The coordinator node and a platform-mode agent are each driven by the test playing the other
side of the protocol (simulator and agents, or simulator and coordinator) with real sessions;
their outputs are compared with the same controller run directly in-process, bit for bit.
The full run (simulator + N agent processes + coordinator process) is compared with the
same system in one process.
"""

from __future__ import annotations

import dataclasses
import queue
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from agents.coordinator import Coordinator, UnitReport
from lau_platform.errors import FrameError, UsageError
from lau_platform.records import Record
from lau_platform.runtime import Controls, InProcessLink, run
from lau_platform.runtime.units import coordinator_host
from lau_platform.signals import SensorFrame
from lau_platform.system import coordinator_ratio, load_config, system_of, write_config_json
from lau_platform.transport import codec
from lau_platform.transport.coordinator_node import CoordinatorNode
from lau_platform.transport.keys import Keys
from lau_platform.transport.processes import agent_argv, child_env, cli_command
from lau_platform.transport.requests import parse_move_request, query_telemetry, send_move
from lau_platform.transport.session import Endpoints, endpoints_for, open_session
from lau_platform.transport.zenoh_link import zenoh_link
from sim.platform_plant import PlatformPlant
from tests.conftest import ROOT

PLATFORM_TOML = ROOT / "config" / "npps100_6d.toml"


@pytest.fixture
def hub_dir() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="lzp", dir="/tmp") as d:
        yield Path(d)


def _pcfg(hub_dir: Path, delay: int = 0):  # type: ignore[no-untyped-def]
    cfg = load_config(str(PLATFORM_TOML))
    zc = dataclasses.replace(cfg.zenoh, listen=(f"unixsock-stream/{hub_dir}/hub.sock",),
                             startup_timeout_s=60.0, lockstep_timeout_ms=5000.0)
    sim = dataclasses.replace(cfg.simulation, actuation_delay_ticks=delay)
    return dataclasses.replace(cfg, zenoh=zc, simulation=sim)


def _wait_matching(ent: object) -> None:
    ml: queue.SimpleQueue = queue.SimpleQueue()
    lis = ent.declare_matching_listener(zenoh.handlers.Callback(ml.put))  # type: ignore[attr-defined]
    try:
        while not ent.matching_status.matching:  # type: ignore[attr-defined]
            ml.get(timeout=30)
    finally:
        lis.undeclare()


# --- frames and requests ---------------------------------------------------------------------

def test_platform_frames_round_trip_and_reject_bad_input() -> None:
    assert codec.decode_pose(codec.encode_pose(20, (2.5e-3, 1e-5, -2e-5))) == \
        (20, (2.5e-3, 1e-5, -2e-5))
    assert codec.decode_report(codec.encode_report("unit1", 10, 2.5, -0.1, 0.03, True, 4.5),
                               "unit1") == (10, (2.5, -0.1, 0.03, True, 4.5))
    assert codec.decode_force(codec.encode_force("unit2", 30, 11.25), "unit2") == (30, 11.25)
    good = codec.encode_force("unit2", 30, 11.25)
    with pytest.raises(FrameError, match="expected unit 'unit1'"):
        codec.decode_force(good, "unit1")
    with pytest.raises(FrameError, match="expected 28 bytes"):
        codec.decode_force(good + b"\0", "unit2")
    with pytest.raises(FrameError, match="expected kind force"):
        codec.decode_force(codec.encode_pose(0, (0.0, 0.0, 0.0)), "unit2")
    with pytest.raises(FrameError, match="finite"):
        codec.decode_force(codec.encode_force("unit2", 30, float("inf")), "unit2")
    with pytest.raises(FrameError, match="finite rx_rad"):
        codec.decode_pose(codec.encode_pose(0, (0.0, float("nan"), 0.0)))
    bad_flags = bytearray(codec.encode_report("unit0", 0, 1.0, 0.0, 0.0, False))
    bad_flags[-4] = 0x4
    with pytest.raises(FrameError, match="flags"):
        codec.decode_report(bytes(bad_flags), "unit0")


def test_move_requests_parse_units_and_refuse_malformed_ones() -> None:
    assert parse_move_request(b'{"z": "2.5mm", "rx": "20urad"}') == \
        {"z": pytest.approx(2.5e-3), "rx": pytest.approx(20e-6)}
    assert parse_move_request(b'{"z": 2.5, "ry": "-0.01 mrad"}') == \
        {"z": pytest.approx(2.5e-3), "ry": pytest.approx(-1e-5)}
    assert parse_move_request(b'{"z_m": 0.0025, "rx_rad": 2e-05}') == {"z": 0.0025,
                                                                        "rx": 2e-05}
    for bad, reason in ((b"{}", "one or more of"), (b'{"x": 1}', "one or more of"),
                        (b'{"rx": "20 degrees"}', "expected an angle"),
                        (b'{"z": "2.5 furlongs"}', "expected a length"),
                        (b'{"z": "2.5mm", "z_m": 0.0025}', "given twice"),
                        (b'{"z_m": "0.0025"}', "finite number"), (b"[1]", "JSON object"),
                        (b'{"rx": true}', "expected an angle")):
        with pytest.raises(FrameError, match=reason):
            parse_move_request(bad)


# --- coordinator node ------------------------------------------------------------------------

def _reports(c: int, n: int) -> list[UnitReport]:
    """Deterministic unit reports of coordinator tick c (movers lifting off)."""
    return [UnitReport(0.05 + 1e-4 * c + 0.01 * i, 0.1 + 0.01 * i, 0.02 * (i - 1), False)
            for i in range(n)]


def _pose(c: int) -> tuple[float, float, float]:
    return (5e-5 + 1e-7 * c, 1e-6, -2e-6)


def test_coordinator_node_equals_the_coordinator_and_refuses_bad_moves(hub_dir: Path) -> None:
    cfg = _pcfg(hub_dir)
    keys = Keys(cfg.meta.platform)
    system = system_of(cfg)
    units = system.unit_ids
    ratio = system.ratio
    hub = open_session(cfg.zenoh, endpoints_for(cfg.zenoh, hub=True))
    peer = open_session(cfg.zenoh, endpoints_for(cfg.zenoh, hub=False))
    stop = threading.Event()
    node = CoordinatorNode(peer, keys, coordinator_host(system), units, zc=cfg.zenoh,
                           ts_s=cfg.simulation.ts_s)
    th = threading.Thread(target=node.serve, args=(stop,))
    th.start()
    try:
        forces: queue.SimpleQueue = queue.SimpleQueue()
        subs = [hub.declare_subscriber(keys.force(u), zenoh.handlers.Callback(
            lambda s, u=u: forces.put((u, s.payload.to_bytes())))) for u in units]
        pose_pub = hub.declare_publisher(keys.pose)
        rep_pubs = {u: hub.declare_publisher(keys.report(u)) for u in units}
        mover = hub.declare_querier(keys.move)
        for ent in (pose_pub, *rep_pubs.values(), mover):
            _wait_matching(ent)
        refusals = []
        for req in ({"z": "20mm"}, {"rx": "5000urad"}, {"q": 1}, b"not json"):
            with pytest.raises(UsageError) as exc:
                send_move(hub, keys, req, 10.0)
            refusals.append(str(exc.value))
        assert "inside the travel" in refusals[0]
        assert "tilt_limit_urad" in refusals[1]
        assert "one or more of" in refusals[2] and "JSON object" in refusals[3]
        ok = send_move(hub, keys, {"z": "2.5mm", "rx": "20urad"}, 10.0)
        assert ok["ok"] and ok["z_mm"] == pytest.approx(2.5) and ok["rx_urad"] == \
            pytest.approx(20.0)
        # reference: the same coordinator, called directly with the same inputs
        ref = Coordinator(cfg)
        ref.set_target(z_m=parse_move_request(b'{"z": "2.5mm"}')["z"],
                       rx_rad=parse_move_request(b'{"rx": "20urad"}')["rx"])
        hub.put(keys.pose, codec.encode_pose(3, _pose(3)))         # not a coordinator tick
        for c in (0, ratio, 2 * ratio):
            # reports first for one unit, pose in the middle: arrival order must not matter
            rep_pubs[units[0]].put(codec.encode_report(units[0], c, *_rep(c, 0, len(units))))
            pose_pub.put(codec.encode_pose(c, _pose(c)))
            for i, u in enumerate(units[1:], start=1):
                rep_pubs[u].put(codec.encode_report(u, c, *_rep(c, i, len(units))))
            got = {}
            for _ in units:
                u, data = forces.get(timeout=30)
                tick, f = codec.decode_force(data, u)
                assert tick == c
                got[u] = f
            want = ref.tick(_pose(c), _reports(c, len(units))).f_cmd
            assert [got[u] for u in units] == [float(f) for f in want]   # bit for bit
        tel = {t["role"]: t for t in query_telemetry(hub, keys.all_telemetry, 5.0)}
        t = tel["coordinator"]
        assert t["moves"] == {"accepted": 1, "refused": 4}
        assert t["counters"]["rejected_by_kind"] == {"pose": 1, "move": 2}
        assert t["coordinator_ticks"] == 3 and t["last_coordinator_tick"] == 2 * ratio
        c_t = t["coordinator"]
        assert len(c_t["tau_c"]) == 3 and len(c_t["unallocated"]) == 3
        assert len(c_t["saturated"]) == len(units) and c_t["held_dofs"] == ["z", "rx", "ry"]
        assert t["qp_solve_us"]["p50"] is not None
        for s in subs:
            s.undeclare()
    finally:
        stop.set()
        th.join(10)
        node.close()
        peer.close()
        hub.close()
    assert not th.is_alive()


def _rep(c: int, i: int, n: int) -> tuple[float, float, float, bool]:
    r = _reports(c, n)[i]
    return r.x_mm, r.v_mm_s, r.f_dist_n, r.fault


# --- agent in platform mode ------------------------------------------------------------------

def test_platform_agent_waits_for_its_force_and_equals_the_in_process_agent(
        hub_dir: Path) -> None:
    """A real agent process (``lau-platform agent`` on the platform config) driven by the test
    as simulator and coordinator: its commands and reports equal LauAgent's in-process with
    the force bookkeeping of the platform runner (force of tick c in force from c + 1)."""
    import subprocess

    from agents.lau_agent import LauAgent

    cfg = _pcfg(hub_dir)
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
        sensor = hub.declare_publisher(keys.sensor(unit))
        force = hub.declare_publisher(keys.force(unit))
        path = write_config_json(cfg, hub_dir)
        proc = subprocess.Popen(agent_argv(str(path), unit, "improved",
                                           Endpoints(hub_ep.listen, ()), ["--open"]),
                                env=child_env(), cwd=ROOT, stderr=subprocess.PIPE, text=True)
        _wait_matching(sensor)
        _wait_matching(force)
        ref = LauAgent(cfg.unit_bench_config(1), tuning="improved", unit=unit)
        ref.set_platform_command_n(0.0)
        n = 3 * ratio + 1
        f_cmd = 0.0
        for k in range(n):
            fr = SensorFrame(k, 30.0 + 0.5 * k, False, 0.0, 0.002 * k)
            sensor.put(codec.encode_sensor(unit, fr))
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
                assert tick == k and rep[:4] == ref.report() and rep[4] == 0.0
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
            proc.terminate()
            _, err = proc.communicate(timeout=30)
            assert proc.returncode == 0, err
        hub.close()


# --- the whole distributed platform ---------------------------------------------------------

def _both(cfg, n: int, target) -> tuple[Record, Record, dict]:  # type: ignore[no-untyped-def]
    """The same system and schedule in one process and distributed (one agent process per
    unit and the coordinator)."""
    system = system_of(cfg)
    ref = Record("t", cfg.meta.seed, {})
    run(system, PlatformPlant(cfg), InProcessLink(system, "improved"), n, ref, setup=target)
    rec = Record("t", cfg.meta.seed, {})
    with zenoh_link(system, tuning="improved") as link:
        stats = run(system, PlatformPlant(cfg), link, n, rec, setup=target).stats
    return ref, rec, stats


@pytest.mark.parametrize("delay", [0, 1])
def test_distributed_platform_equals_in_process_bit_for_bit(hub_dir: Path, delay: int) -> None:
    cfg = _pcfg(hub_dir, delay)
    n = 400                                   # 40 ms: 40 coordinator ticks

    def target(c: Controls) -> None:
        c.coordinator.set_target(z_m=2.5e-3, rx_rad=20e-6)

    ref, rec, stats = _both(cfg, n, target)
    assert stats["deadline_misses"] == 0 and stats["ticks"] == n
    assert sorted(ref.signals) == sorted(rec.signals)
    differ = [k for k in ref.signals if not np.array_equal(ref[k], rec[k])]
    assert not differ, f"signals differ between in-process and Zenoh: {differ}"


def test_launch_platform_move_telemetry_and_sigterm(hub_dir: Path) -> None:
    """``launch --config npps100_6d.toml``: simulator, one agent per unit and the coordinator;
    ``move --z --rx`` is validated (bad requests refused with the reason, nothing moves), the
    coordinator's telemetry (wrench, allocation, residual, saturation) is queryable, and
    SIGTERM stops every process with exit code 0."""
    import json
    import os
    import signal
    import subprocess

    hub = f"unixsock-stream/{hub_dir}/hub.sock"

    def client(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(cli_command(*args, "--config", str(PLATFORM_TOML),
                                          "--zenoh-connect", hub, "--open"),
                              env=child_env(), cwd=ROOT, capture_output=True, text=True,
                              timeout=60)

    def telemetry() -> dict[str, dict]:
        for _ in range(60):
            proc = client("telemetry", "--json", "--timeout", "1")
            rows = json.loads(proc.stdout) if proc.stdout.strip() else []
            tel = {f"{r['role']}/{r['id']}": r for r in rows}
            if (tel.get("sim/sim", {}).get("state") == "running"
                    and tel.get("coordinator/coord", {}).get("state") == "running"
                    and sum(k.startswith("agent/") for k in tel) == 3):
                return tel
        raise AssertionError("launch: platform never reported running")

    proc = subprocess.Popen(cli_command("launch", "--config", str(PLATFORM_TOML),
                                        "--zenoh-listen", hub, "--open"),
                            env=child_env(), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()
        assert "3 agent(s) + coordinator" in first and "hub.sock" in first, first
        tel = telemetry()
        pids = [t["pid"] for t in tel.values()]
        bad = client("move", "--z", "20mm")
        assert bad.returncode != 0 and "inside the travel" in bad.stderr, bad.stderr
        bad = client("move", "--z", "2.5mm", "--rx", "5mrad")
        assert bad.returncode != 0 and "tilt_limit_urad" in bad.stderr, bad.stderr
        bad = client("move", "--rx", "twenty")
        assert bad.returncode != 0 and "expected an angle" in bad.stderr, bad.stderr
        ok = client("move", "--z", "2.5mm", "--rx", "20urad")
        assert ok.returncode == 0, ok.stderr
        reply = json.loads(ok.stdout)
        assert reply["ok"] and reply["z_mm"] == pytest.approx(2.5)
        # ry was not given: it stays where it was (the start pose, well under 1 urad)
        assert reply["rx_urad"] == pytest.approx(20.0) and abs(reply["ry_urad"]) < 1.0
        coord = telemetry()["coordinator/coord"]
        assert coord["moves"] == {"accepted": 1, "refused": 2}   # the angle never left
        c = coord["coordinator"]
        assert c["reference"] is not None and len(c["tau_c"]) == 3
        assert len(c["unallocated"]) == 3 and len(c["saturated"]) == 3
        assert coord["residual_norm"] >= 0.0 and coord["counters"]["deadline_misses"] == 0
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "stopped by signal" in out and "coordinator=0" in out and "agent/unit2=0" in out, out

    def gone(pid: int) -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split()[2] == "Z"
    assert all(gone(p) for p in pids)


def test_run_platform_scenario_over_zenoh_equals_in_process(tmp_path: Path,
                                                            hub_dir: Path) -> None:
    """``lau-platform sim --scenario platform-unit-out`` (= ``run --transport zenoh``):
    the coil of unit0 fails during the run (a simulator event; the agent reports the fault,
    the coordinator takes the unit out and redistributes). The record equals the in-process
    run's, and so do the metrics except the wall-clock QP solve times."""
    import json
    import subprocess

    from lau_platform.records import load_record

    out = {}
    for tr in ("inprocess", "zenoh"):
        common = ["--config", str(PLATFORM_TOML), "--duration", "0.05", "--out",
                  str(tmp_path / tr), "--summary-json", str(tmp_path / f"{tr}.json")]
        if tr == "zenoh":   # `sim --scenario` = `run --transport zenoh` with endpoint options
            argv = cli_command("sim", "--scenario", "platform-unit-out", *common,
                               "--zenoh-listen", f"unixsock-stream/{hub_dir}/hub.sock")
        else:
            argv = cli_command("run", "platform-unit-out", *common)
        proc = subprocess.run(argv, env=child_env(), cwd=ROOT, capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 0, proc.stderr[-2000:]
        out[tr] = (load_record(tmp_path / tr / "platform-unit-out.npz"),
                   json.loads((tmp_path / f"{tr}.json").read_text())["metrics"])
    (ra, ma), (rb, mb) = out["inprocess"], out["zenoh"]
    assert sorted(ra.signals) == sorted(rb.signals)
    assert [k for k in ra.signals if not np.array_equal(ra[k], rb[k])] == []
    assert rb.meta["transport"]["kind"] == "zenoh"
    assert mb["held_dofs_after_fault"] == ma["held_dofs_after_fault"] == ["z", "ry"]
    wall_clock = {"qp_solve_p50_us", "qp_solve_p99_us"}
    assert {k: v for k, v in ma.items() if k not in wall_clock} == \
        {k: v for k, v in mb.items() if k not in wall_clock}
    assert mb["qp_solve_p50_us"] > 0


def test_four_unit_platform_distributed_equals_in_process(hub_dir: Path) -> None:
    """N is not hard-coded: config/npps100_4unit.toml, four agent processes."""
    cfg = load_config(str(ROOT / "config" / "npps100_4unit.toml"))
    cfg = dataclasses.replace(cfg, zenoh=dataclasses.replace(
        cfg.zenoh, listen=(f"unixsock-stream/{hub_dir}/hub.sock",), startup_timeout_s=60.0,
        lockstep_timeout_ms=5000.0))
    assert cfg.n_units == 4

    def target(c: Controls) -> None:
        c.coordinator.set_target(z_m=2.5e-3, ry_rad=-10e-6)

    ref, rec, stats = _both(cfg, 200, target)
    assert stats["deadline_misses"] == 0 and stats["units"] == 4
    assert [k for k in ref.signals if not np.array_equal(ref[k], rec[k])] == []
    assert "coord_u3_f_cmd_n" in rec.signals
