"""Binary frames of the Zenoh runtime (lau_platform.transport.codec): no Zenoh session needed."""

from __future__ import annotations

import math
import struct

import pytest

from lau_platform.errors import FrameError
from lau_platform.signals import AGENT_SIGNALS, ActuatorCommand, SensorFrame
from lau_platform.transport import codec


def _good() -> bytes:
    return codec.encode_actuator("unit0", ActuatorCommand(5, 0.45, 1.0))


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
