"""Binary frames and key layout: no Zenoh session needed."""

from __future__ import annotations

import math
import struct

import pytest

from lau_platform.errors import FrameError, UsageError
from lau_platform.signals import AGENT_SIGNALS, ActuatorCommand, SensorFrame
from lau_platform.transport import codec
from lau_platform.transport.keys import Keys
from lau_platform.transport.requests import parse_length_mm, parse_setpoint_request


def test_sensor_and_actuator_frames_round_trip_exactly() -> None:
    f = SensorFrame(123456789, 2.555e6 + 0.1, True, 2555.0, 0.4719)
    data = codec.encode_sensor("unit0", f)
    # Fixed layout: 20-byte header + 3 float64 + uint32 flags (docs/protocol.md).
    assert len(data) == 20 + 3 * 8 + 4
    assert data[:2] == b"LZ" and data[2] == codec.SCHEMA_VERSION and data[3] == 1
    assert struct.unpack_from("<Q", data, 12)[0] == 123456789
    assert codec.decode_sensor(data, "unit0") == ("unit0", f)
    c = ActuatorCommand(7, 0.4619000000000001, -0.9650)
    assert codec.decode_actuator(codec.encode_actuator("unit0", c), "unit0") == ("unit0", c)


def test_estimate_frames_carry_the_agent_signals() -> None:
    vals = tuple(float(i) + 0.125 for i in range(len(AGENT_SIGNALS)))
    data = codec.encode_estimate("u1", 9, vals)
    assert len(data) == 20 + 8 * len(AGENT_SIGNALS)     # header + one float64 per signal
    est = codec.decode_estimate(data, "u1")
    assert est.tick == 9 and est.values == vals
    assert est.as_dict()["x_hat_nm"] == vals[AGENT_SIGNALS.index("x_hat_nm")]
    with pytest.raises(FrameError, match=f"expected {len(AGENT_SIGNALS)} values"):
        codec.encode_estimate("u1", 9, vals[:-1])


def test_log_frames_split_a_log_into_chunks_and_back() -> None:
    from array import array

    width = 9
    rows = array("d", (0.5 * i for i in range(width * 5000)))
    parts = list(codec.log_frames("u2", 100, rows, width))
    assert len(parts) > 1 and all(len(p) <= codec.LOG_CHUNK_BYTES + 32 for p in parts)
    got = bytearray()
    expect_first = 100
    for part in parts:
        first, data = codec.decode_log(part, "u2", 8 * width)
        assert first == expect_first
        expect_first += len(data) // (8 * width)
        got += data
    assert bytes(got) == rows.tobytes()
    empty = list(codec.log_frames("u2", 7, array("d"), width))
    assert len(empty) == 1 and codec.decode_log(empty[0], "u2", 8 * width) == (7, b"")
    with pytest.raises(FrameError, match="log frame"):
        codec.decode_log(parts[0][:-8], "u2", 8 * width)


def _good() -> bytes:
    return codec.encode_actuator("unit0", ActuatorCommand(5, 0.45, 1.0))


@pytest.mark.parametrize(
    ("data", "fragment"),
    [
        (_good()[:-1], "expected 36 bytes, got 35"),                      # truncated payload
        (_good()[:10], "at least 20 header bytes"),                        # truncated header
        (b"XX" + _good()[2:], "magic"),                                    # not ours
        (_good()[:2] + bytes([99]) + _good()[3:], "schema version 1, got 99"),
        (codec.encode_sensor("unit0", SensorFrame(5, 1.0, False, 1.0, 0.4)), "kind actuator"),
        (codec.encode_actuator("unit1", ActuatorCommand(5, 0.45, 1.0)), "unit 'unit0'"),
        (codec.encode_actuator("unit0", ActuatorCommand(5, math.nan, 1.0)), "finite pressure"),
        (codec.encode_actuator("unit0", ActuatorCommand(5, 0.4, math.inf)), "finite current"),
        (b"", "at least 20"),
    ],
)
def test_bad_actuator_frames_are_refused_with_reason(data: bytes, fragment: str) -> None:
    with pytest.raises(FrameError, match="expected") as info:
        codec.decode_actuator(data, "unit0")
    assert fragment in str(info.value)


def test_sensor_flags_outside_the_layout_are_refused() -> None:
    data = bytearray(codec.encode_sensor("unit0", SensorFrame(1, 1.0, False, 1.0, 0.4)))
    data[-4:] = struct.pack("<I", 0x80)
    with pytest.raises(FrameError, match="flags"):
        codec.decode_sensor(bytes(data), "unit0")


@pytest.mark.parametrize(
    ("payload", "expected_mm"),
    [(b'{"r_mm": 2.555}', 2.555), (b'{"to": "2.555mm"}', 2.555), (b'{"to": "2555 um"}', 2.555),
     (b'{"to": "100nm"}', 1e-4)],
)
def test_setpoint_requests_parse(payload: bytes, expected_mm: float) -> None:
    assert parse_setpoint_request(payload) == pytest.approx(expected_mm, rel=1e-12)


@pytest.mark.parametrize(
    "payload",
    [b"2.555mm", b"\xff\xfe", b"[1, 2]", b'{"to": "fast"}', b'{"r_mm": NaN}', b"",
     b'{"r_mm": 1, "to": "1mm"}', b'{"r_mm": true}'],
)
def test_malformed_setpoint_requests_are_refused(payload: bytes) -> None:
    with pytest.raises(FrameError, match="expected"):
        parse_setpoint_request(payload)


def test_length_units() -> None:
    assert parse_length_mm("1e-3 m") == pytest.approx(1.0)
    with pytest.raises(FrameError):
        parse_length_mm("2.5 inch")


def test_keys_let_an_acl_grant_each_writer_exactly_its_keys() -> None:
    import zenoh

    k = Keys("bench")
    assert k.actuator("unit0") == "lau/bench/unit/unit0/actuator"
    assert k.telemetry("agent", "unit0") == "lau/bench/proc/agent/unit0/telemetry"
    # Agent unit0's write grant: its own actuator and estimate keys and its proc subtree.
    grant = [zenoh.KeyExpr(k.actuator("unit0")), zenoh.KeyExpr(k.estimate("unit0")),
             zenoh.KeyExpr(k.proc("agent", "unit0") + "/**")]
    for other in (k.actuator("unit1"), k.sensor("unit0"), k.force("unit0"),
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
    for other in (k.actuator("unit0"), k.sensor("unit1"), k.report("unit2"), k.pose,
                  k.estimate("unit0"), k.telemetry("agent", "unit0")):
        assert not any(g.intersects(zenoh.KeyExpr(other)) for g in coord_grant), other
    # The simulator's grant (sensors, pose, its proc subtree) excludes every force key.
    sim_grant = [zenoh.KeyExpr("lau/bench/unit/*/sensor"), zenoh.KeyExpr(k.pose),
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
        k.sensor("unit/0")
    with pytest.raises(UsageError):
        Keys("be*nch")
