"""The coordinator's Zenoh node (lau_platform.transport.coordinator_node) over real sessions on
loopback, driven by the test as simulator and agents; its force commands are compared with the
same coordinator called directly, bit for bit.
"""

from __future__ import annotations

import queue
import threading
from pathlib import Path

import pytest
import zenoh

from agents.coordinator import Coordinator, UnitReport
from lau_platform.errors import UsageError
from lau_platform.runtime.units import coordinator_host
from lau_platform.system import system_of
from lau_platform.transport import codec
from lau_platform.transport.coordinator_node import CoordinatorNode
from lau_platform.transport.keys import Keys
from lau_platform.transport.requests import parse_move_request, query_telemetry, send_move
from lau_platform.transport.session import endpoints_for, open_session
from tests.zenoh_cases import platform_on_hub, wait_matching


def _reports(c: int, n: int) -> list[UnitReport]:
    """Deterministic unit reports of coordinator tick c (movers lifting off)."""
    return [UnitReport(0.05 + 1e-4 * c + 0.01 * i, 0.1 + 0.01 * i, 0.02 * (i - 1), False)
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
