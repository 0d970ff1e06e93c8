"""The coordinator's Zenoh node (lau_platform.transport.coordinator_node) over real sessions on
loopback, driven by the test as simulator and agents; its force commands are compared with the
same coordinator called directly, bit for bit.

Under foreign traffic and with a lost agent: a distributed platform floats at 2.5 mm; a
foreign Zenoh client of its own sends POSE and REPORT frames and requests; the counters say
what was refused and the pose stays in its hold band. Then an agent is killed: its unit is out
of service within two coordinator ticks, z is held within +-1 um, nothing touches a stop;
restarted, the agent brings its unit back into service.
"""

from __future__ import annotations

import contextlib
import json
import queue
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from agents.coordinator import FAULT_CLEAR_TICKS, Coordinator, UnitReport
from lau_platform.errors import UsageError
from lau_platform.runtime.units import coordinator_host
from lau_platform.system import system_of
from lau_platform.transport import codec
from lau_platform.transport.coordinator_node import CoordinatorNode
from lau_platform.transport.keys import COORDINATOR_ID, Keys
from lau_platform.transport.requests import parse_move_request, query_telemetry, send_move
from lau_platform.transport.session import endpoints_for, open_session
from tests.platform_harness import (
    WAIT_S,
    RunningPlatform,
    floating_platform,
    foreign_client,
    poll,
    publisher,
    rss_kb,
)
from tests.test_agent_node import (
    FUZZ_FIRST_KB,
    FUZZ_MESSAGES,
    FUZZ_ROUND_KB,
    OVERSIZED,
    RSS_GROWTH_KB,
    TILT_BAND_NRAD,
    Z_BAND_NM,
)
from tests.zenoh_cases import platform_on_hub, wait_matching


def _reports(c: int, n: int) -> list[UnitReport]:
    """Deterministic unit reports of coordinator tick c (movers lifting off: unit 0 starts
    below the O-ring contact, so the coordinator does not take over a floating platform)."""
    return [UnitReport(0.04 + 1e-4 * c + 0.01 * i, 0.1 + 0.01 * i, 0.02 * (i - 1), False)
            for i in range(n)]


def _pose(c: int) -> tuple[float, float, float]:
    return (5e-5 + 1e-7 * c, 1e-6, -2e-6)


def _rep(c: int, i: int, n: int) -> tuple[float, float, float, bool]:
    r = _reports(c, n)[i]
    return r.x_mm, r.v_mm_s, r.f_dist_n, r.fault


def test_coordinator_node_equals_the_coordinator_and_refuses_bad_moves(hub_dir: Path) -> None:
    cfg = platform_on_hub(hub_dir)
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
            wait_matching(ent)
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


@contextlib.contextmanager
def _hub_coordinator(hub_dir: Path) -> Iterator[CoordinatorNode]:
    """A CoordinatorNode of the default platform on its own hub session, its frames handed
    to it directly by the test."""
    cfg = platform_on_hub(hub_dir)
    system = system_of(cfg)
    session = open_session(cfg.zenoh, endpoints_for(cfg.zenoh, hub=True))
    node = CoordinatorNode(session, Keys(cfg.meta.platform), coordinator_host(system),
                           system.unit_ids, zc=cfg.zenoh, ts_s=cfg.simulation.ts_s)
    try:
        yield node
    finally:
        node.close()
        session.close()


def test_reports_that_come_after_their_pose_was_dropped_do_not_stall_the_coordinator(
        hub_dir: Path) -> None:
    """Lost frames: poses that no report joined in time are dropped, and their reports come
    later. Those late reports are of no use; kept, they filled the bounded buffer of pending
    reports, every new report was then the farthest tick and dropped, and the coordinator
    never ran a tick again (seen under 1 % frame loss, docs/faults.md)."""
    with _hub_coordinator(hub_dir) as node:
        units, ratio = node.units, node.ratio
        n = len(units)
        def report(u: str, c: int) -> None:
            node.handle_report(u, codec.encode_report(u, c, *_rep(c, units.index(u), n)))

        node.handle_pose(codec.encode_pose(0, _pose(0)))
        for u in units:
            report(u, 0)
        assert node.host.ticks == 1
        late = list(range(ratio, 8 * ratio, ratio))
        for c in late:
            # pose c arrives: the one before, which no report joined, runs late: dropped
            node.handle_pose(codec.encode_pose(c, _pose(c)))
            if c > ratio:
                for u in units:            # ... and then its reports come
                    report(u, c - ratio)
        assert node.host.ticks == 1 and node.poses_dropped == len(late) - 1
        c = late[-1] + ratio
        node.handle_pose(codec.encode_pose(c, _pose(c)))     # drops late[-1]
        for u in units:
            report(u, c)
        assert node.host.ticks == 2 and node.last_coord_tick == c
        assert all(len(node._reports[u]) == 0 for u in units)


def test_a_far_future_pose_let_in_while_the_stream_stalled_does_not_hide_the_real_ones(
        hub_dir: Path) -> None:
    """While the pose stream stalls (longer than the timeout without a pose), any pose gets
    in (is admitted), so that a restarted simulator can be followed. A foreign pose of a
    far-future tick, refused by the window, used to count as the newest pose arrived
    nevertheless: every real pose after it was skipped as stale and the coordinator never ran
    a tick again (seen under fuzzing, docs/faults.md)."""
    with _hub_coordinator(hub_dir) as node:
        units, ratio = node.units, node.ratio
        n = len(units)
        def tick(c: int) -> None:
            data = codec.encode_pose(c, _pose(c))
            assert node._admit_pose(data)
            node.handle_pose(data)
            for i, u in enumerate(units):
                node.handle_report(u, codec.encode_report(u, c, *_rep(c, i, n)))

        tick(0)
        assert node.host.ticks == 1
        node._last_pose_t -= 2 * node.timeout_s          # the stream stalled
        far = codec.encode_pose(10**15, (2.5e-3, 0.0, 0.0))
        assert node._admit_pose(far)                       # let in: the stream stalled
        node.handle_pose(far)
        assert node.counters.rejected_by_reason["pose"] == 1
        for c in (ratio, 2 * ratio):
            tick(c)
        assert node.host.ticks == 3 and node.poses_skipped == 0


#: A tilt the platform does not hold (a unit out) may drift: a tenth of the tilt limit.
UNHELD_TILT_NRAD = 100e3


@pytest.fixture(scope="module")
def platform() -> Iterator[RunningPlatform]:
    with floating_platform("lzc") as p:
        yield p


def _in_band(p: RunningPlatform, since: int, z_band_nm: float = Z_BAND_NM,
             tilt_band_nrad: float = TILT_BAND_NRAD) -> np.ndarray:
    pose = p.plant.pose_array(since)
    z = pose[:, 1] - 2.5e6
    assert np.max(np.abs(z)) < z_band_nm, f"z left its band: {z.min():.1f}..{z.max():.1f} nm"
    assert np.max(np.abs(pose[:, 2:])) < tilt_band_nrad
    return pose


#: Ticks the pose must stay inside half its bands to count as settled (5 ms).
SETTLED_TICKS = 50


def _settled(p: RunningPlatform) -> int:
    """Trace index from which the pose is back inside its bands: a test before on the shared
    platform may have left it recovering (a unit taken out tilts it). Waits at most WAIT_S."""
    def back() -> bool:
        recent = p.plant.pose_array(max(0, len(p.plant.trace) - SETTLED_TICKS))
        return (recent.shape[0] >= SETTLED_TICKS
                and bool(np.max(np.abs(recent[:, 1] - 2.5e6)) < Z_BAND_NM / 2)
                and bool(np.max(np.abs(recent[:, 2:])) < TILT_BAND_NRAD / 2))
    poll(back, what="the platform back inside its bands")
    return len(p.plant.trace)


def _coord(p: RunningPlatform) -> dict:
    return p.telemetry()["coordinator/coord"]


def _refused(tel: dict, kind: str) -> int:
    return int(tel["counters"]["rejected_by_kind"].get(kind, 0))


def test_floods_of_far_poses_and_reports_are_refused_at_no_cost(
        platform: RunningPlatform) -> None:
    """A POSE of tick 10^15 (it once made the coordinator reject every real pose) and 100 000
    REPORT frames of far ticks: refused and counted; memory bounded; the coordinator keeps
    ticking on the real frames."""
    p = platform
    pid = p.child_pid("coordinator")
    rss_before, since = rss_kb(pid), _settled(p)
    before = _coord(p)
    with foreign_client(p.cfg) as client:
        pose = publisher(client, p.keys.pose)
        reps = {u: publisher(client, p.keys.report(u)) for u in p.system.unit_ids}
        pose.put(codec.encode_pose(10**15, (2.5e-3, 0.0, 0.0)))
        k = p.tick
        for i in range(100000):
            u = p.system.unit_ids[i % 3]
            t = (k // p.system.ratio + 10**5 + i) * p.system.ratio
            reps[u].put(codec.encode_report(u, t, 2.5, 0.0, 0.0, i % 2 == 0))
    k_after = p.tick
    p.wait_tick(k_after + 300)
    # the coordinator reads the flood off its channels between the frames it needs: wait
    # (bounded) until it has counted as many as were sent, then they must be exactly those
    def counted() -> dict | None:
        tel = p.telemetry().get("coordinator/coord")   # (a reply can be lost on a busy machine)
        return tel if tel is not None and (
            _refused(tel, "report") - _refused(before, "report") >= 100000) else None

    tel = poll(counted, what="the flood's 100 000 reports refused")
    assert _refused(tel, "pose") - _refused(before, "pose") == 1
    assert _refused(tel, "report") - _refused(before, "report") == 100000
    assert tel["last_coordinator_tick"] > k_after
    assert tel["coordinator"]["in_service"] == [True, True, True]
    assert rss_kb(pid) - rss_before < RSS_GROWTH_KB
    _in_band(p, since)


def test_a_fault_flag_from_a_foreign_client_does_not_take_a_unit_out_for_good(
        platform: RunningPlatform) -> None:
    """Right after each POSE frame the client sends unit1's REPORT of that tick with the
    fault flag, racing unit1's agent: a report that wins takes the unit out (a real coil fault
    must be answered at once), but its agent's own fault-free reports bring it back; while it
    is out a tilt is not held, so the band is ten times wider than under the other attacks."""
    p = platform
    since = len(p.plant.trace)
    poses: queue.SimpleQueue[int] = queue.SimpleQueue()
    with foreign_client(p.cfg) as client:
        rep = publisher(client, p.keys.report("unit1"))
        sub = client.declare_subscriber(p.keys.pose, lambda s: poses.put(
            codec.decode_pose(s.payload.to_bytes())[0]))
        for _ in range(30):
            c = poses.get(timeout=WAIT_S)
            rep.put(codec.encode_report("unit1", c, 2.5, 0.0, 0.0, True))
        sub.undeclare()
    p.wait_tick(p.tick + (FAULT_CLEAR_TICKS + 5) * p.system.ratio)
    tel = _coord(p)
    assert tel["coordinator"]["in_service"] == [True, True, True]
    assert tel["coordinator"]["out_of_service"] == {}
    _in_band(p, since, 10 * Z_BAND_NM, 10 * TILT_BAND_NRAD)


def test_fuzzing_the_coordinator_ends_nothing_and_moves_nothing(
        platform: RunningPlatform) -> None:
    p = platform
    pid = p.child_pid("coordinator")
    rss_before, since = rss_kb(pid), len(p.plant.trace)
    before = _coord(p)
    rng = np.random.default_rng(5)
    ratio = p.system.ratio
    rss_round = []
    with foreign_client(p.cfg) as client:
        pose = publisher(client, p.keys.pose)
        rep = publisher(client, p.keys.report("unit2"))
        k = p.tick
        good = codec.encode_report("unit2", k, 2.5, 0.0, 0.0, False)
        for i in range(2 * FUZZ_MESSAGES):
            if i == FUZZ_MESSAGES:
                p.wait_tick(p.tick + 50)
                rss_round.append(rss_kb(pid))
            r = i % 6
            if r == 0:
                pose.put(rng.bytes(int(rng.integers(0, 60))))
            elif r == 1:
                pose.put(codec.encode_pose(int(rng.integers(k + 10**6, 2**59)) * ratio,
                                           (float(rng.choice((1e308, -1e308))), 0.0, 0.0)))
            elif r == 2:
                rep.put(good[:int(rng.integers(0, len(good)))])
            elif r == 3:
                rep.put(codec.encode_report("unit2", int(rng.integers(0, k // ratio)) * ratio,
                                            1e308, -1e308, 1e308, True))
            elif r == 4:
                rep.put(rng.bytes(OVERSIZED) if i % 60 == 4 else good + b"\x01")
            else:
                rep.put(codec.encode_pose(k, (0.0, 0.0, 0.0)))
        p.wait_tick(p.tick + 50)
        rss_round.append(rss_kb(pid))
        # requests: nested, huge numbers, oversized (inside one 64 kB batch), not UTF-8
        for key in (p.keys.move, p.keys.signal_log("coordinator", COORDINATOR_ID)):
            for payload in (b"[" * 3000 + b"]" * 3000, b'{"z": ' + b"9" * 400 + b"}",
                            json.dumps({"z": "2.5mm" * 9000}).encode(), b"\xff" * 1000):
                for reply in client.get(key, payload=payload, timeout=WAIT_S):
                    assert reply.ok is None, (key, payload[:40])
    p.wait_tick(p.tick + 300)

    def n_counted(tel: dict) -> int:
        refused = sum(_refused(tel, kind) - _refused(before, kind) for kind in ("pose", "report"))
        return refused + tel["frames"]["inbox_dropped"] - before["frames"]["inbox_dropped"]

    def counted() -> dict | None:
        tel = p.telemetry().get("coordinator/coord")   # (a reply can be lost on a busy machine)
        return tel if tel is not None and n_counted(tel) >= 2 * FUZZ_MESSAGES else None

    # every fuzz frame is refused, or dropped by the bounded overflow of a coordinator that
    # cannot keep up with the flood on a loaded machine: counted either way, once it has read
    # them all
    tel = poll(counted, what="every fuzz frame refused or dropped")
    assert tel["state"] == "running"
    assert tel["moves"]["accepted"] == before["moves"]["accepted"]   # nothing moved it
    assert rss_round[0] - rss_before < FUZZ_FIRST_KB
    assert rss_round[1] - rss_round[0] < FUZZ_ROUND_KB
    _in_band(p, since)


def test_a_killed_agent_takes_its_unit_out_within_two_ticks_and_back_when_restarted(
        platform: RunningPlatform) -> None:
    p = platform
    ratio = p.system.ratio
    c = p.cfg.contact
    killed = threading.Event()
    k_kill = (p.tick // ratio + 5) * ratio + 3        # between two coordinator ticks

    def kill(_c: object) -> None:
        p.kill("agent/unit0")
        killed.set()

    since = len(p.plant.trace)
    p.schedule[k_kill] = kill
    tel = poll(lambda: (t := _coord(p))["units_lost"].get("unit0") and t, what="unit0 out")
    assert killed.wait(WAIT_S)
    out_at = tel["units_lost"]["unit0"]["at_coordinator_tick"]
    assert out_at - k_kill <= 2 * ratio, (k_kill, out_at)
    assert tel["units_lost"]["unit0"]["why"] == "liveliness token gone"
    assert tel["coordinator"]["held_dofs"] == ["z", "ry"]   # unit0 alone on +y drives rx
    p.wait_tick(out_at + 500)
    # z within +-1 um; rx is not held without unit0: it may drift, far inside the tilt limit
    pose = _in_band(p, since, 1000.0, UNHELD_TILT_NRAD)
    heights = np.array([h for *_, h in p.plant.trace[since:]])
    assert np.min(heights) * 1e3 > c.oring_free_mm and np.max(heights) * 1e3 < c.limiter_mm
    assert pose.shape[0] >= 500
    # restarted, the agent rejoins from the unit's state and the unit is back in service
    p.restart("agent/unit0")
    poll(lambda: _coord(p)["coordinator"]["in_service"] == [True, True, True],
         what="unit0 back in service")
    back = p.tick
    p.wait_tick(back + 300)
    _in_band(p, back - 10, 1000.0, UNHELD_TILT_NRAD)
    assert _coord(p)["units_lost"] == {}
