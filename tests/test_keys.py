"""Key layout of the Zenoh runtime (lau_platform.transport.keys)."""

from __future__ import annotations

import pytest

from lau_platform.errors import UsageError
from lau_platform.transport.keys import Keys


def test_keys_let_an_acl_grant_each_writer_exactly_its_keys() -> None:
    import zenoh

    k = Keys("bench")
    assert k.actuator("unit0") == "lau/bench/unit/unit0/actuator"
    assert k.telemetry("agent", "unit0") == "lau/bench/proc/agent/unit0/telemetry"
    # Agent unit0's write grant: its own actuator and estimate keys and its proc subtree.
    grant = [zenoh.KeyExpr(k.actuator("unit0")), zenoh.KeyExpr(k.estimate("unit0")),
             zenoh.KeyExpr(k.proc("agent", "unit0") + "/**")]
    assert k.sensor == "lau/bench/sensor"
    for other in (k.actuator("unit1"), k.sensor, k.force("unit0"),
                  k.telemetry("sim", "sim")):
        assert not any(g.intersects(zenoh.KeyExpr(other)) for g in grant), other
    # The coordinator's grant "lau/bench/unit/*/force" covers every unit's force key only.
    coord = zenoh.KeyExpr("lau/bench/unit/*/force")
    assert coord.includes(zenoh.KeyExpr(k.force("unit2")))
    assert not coord.intersects(zenoh.KeyExpr(k.actuator("unit2")))
    # Platform keys: agent unit0 also writes its REPORT, nothing of another unit, no force.
    grant.append(zenoh.KeyExpr(k.report("unit0")))
    for other in (k.report("unit1"), k.force("unit0"), k.force("unit1"), k.pose, k.move,
                  k.actuator("unit1"), k.estimate("unit1")):
        assert not any(g.intersects(zenoh.KeyExpr(other)) for g in grant), other
    # The coordinator's write grant: every unit's force key, its proc subtree and its move
    # queryable; it cannot write any actuator, sensor, report or the pose.
    coord_grant = [coord, zenoh.KeyExpr(k.proc("coordinator", "coord") + "/**"),
                   zenoh.KeyExpr(k.move)]
    for other in (k.actuator("unit0"), k.sensor, k.report("unit2"), k.pose,
                  k.estimate("unit0"), k.telemetry("agent", "unit0")):
        assert not any(g.intersects(zenoh.KeyExpr(other)) for g in coord_grant), other
    # The simulator's grant (sensors, pose, its proc subtree) excludes every force key.
    sim_grant = [zenoh.KeyExpr(k.sensor), zenoh.KeyExpr(k.pose),
                 zenoh.KeyExpr(k.proc("sim", "sim") + "/**")]
    for other in (k.force("unit0"), k.actuator("unit0"), k.report("unit0"), k.move):
        assert not any(g.intersects(zenoh.KeyExpr(other)) for g in sim_grant), other
    # No two writers' grants overlap.
    for a_ in grant:
        assert not any(a_.intersects(b) for b in (*coord_grant, *sim_grant))
    for c_ in coord_grant:
        assert not any(c_.intersects(b) for b in sim_grant)
    # Every process's telemetry key is answered by the platform-wide selector.
    assert zenoh.KeyExpr(k.all_telemetry).includes(zenoh.KeyExpr(k.telemetry("agent", "u1")))
    with pytest.raises(UsageError, match="1-32 characters"):
        k.actuator("unit/0")
    with pytest.raises(UsageError):
        Keys("be*nch")
