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


def _sensor_bytes(tick: int, entries: list[tuple[bytes, float, float, float, int]],
                  count: int | None = None) -> bytes:
    """A SENSOR frame built from the layout of docs/protocol.md, independently of the codec:
    20-byte header (id "platform"), uint32 count, then per unit 8-byte id, 3 float64, uint32
    flags."""
    out = struct.pack("<2sBB8sQI", b"LZ", 2, 1, b"platform", tick,
                      len(entries) if count is None else count)
    for uid, x, e, p, flags in entries:
        out += struct.pack("<8sdddI", uid.ljust(8, b"\0"), x, e, p, flags)
    return out


_THREE = [(b"unit0", 2.5e6, 2500.0, 0.45, 0), (b"unit1", 2.6e6 + 0.1, 2600.0, 0.46, 1),
          (b"unit2", 2.7e6, 2700.0, 0.47, 2)]


def test_sensor_and_actuator_frames_round_trip_exactly() -> None:
    frames = {"unit0": SensorFrame(123456789, 2.555e6 + 0.1, True, 2555.0, 0.4719),
              "u1": SensorFrame(123456789, -3.0, False, 0.0, 1e-300, True)}
    data = codec.encode_sensors(frames)
    # 24-byte header (20 + uint32 count), then 36 bytes per unit (docs/protocol.md).
    assert data == struct.pack("<2sBB8sQI8sdddI8sdddI", b"LZ", 2, 1, b"platform", 123456789,
                               2, b"unit0\0\0\0", 2.555e6 + 0.1, 2555.0, 0.4719, 1,
                               b"u1\0\0\0\0\0\0", -3.0, 0.0, 1e-300, 2)
    assert len(data) == 24 + 2 * 36
    assert codec.decode_sensor(data, "unit0") == frames["unit0"]
    assert codec.decode_sensor(data, "u1") == frames["u1"]
    assert codec.decode_sensors(data) == frames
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
        (_good()[:2] + bytes([99]) + _good()[3:], "schema version 2, got 99"),
        (_sensor_bytes(5, _THREE[:1])[:36], "kind actuator"),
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


def test_sensor_frame_of_the_largest_platform_decodes_and_one_more_unit_is_refused() -> None:
    n = codec.MAX_SENSOR_UNITS
    assert n == 24      # the largest platform a config may describe (platform_params)
    entries = [(f"unit{i}".encode(), 1e6 + i, 1000.0 + i, 0.4, 0) for i in range(n)]
    data = _sensor_bytes(77, entries)
    assert len(data) == 24 + 36 * n
    assert codec.decode_sensor(data, "unit23") == SensorFrame(77, 1e6 + 23, False, 1023.0, 0.4)
    assert list(codec.decode_sensors(data)) == [f"unit{i}" for i in range(n)]
    more = _sensor_bytes(77, [*entries, (b"unit24", 1.0, 1.0, 0.4, 0)])
    with pytest.raises(FrameError, match="expected 1 to 24 units, got 25"):
        codec.decode_sensor(more, "unit0")
    with pytest.raises(FrameError, match="expected 1 to 24 units, got 25"):
        codec.encode_sensors({f"u{i}": SensorFrame(1, 1.0, False, 1.0, 0.4)
                              for i in range(25)})
    with pytest.raises(FrameError, match="expected 1 to 24 units, got 0"):
        codec.encode_sensors({})


@pytest.mark.parametrize(
    ("data", "fragment"),
    [
        (_sensor_bytes(5, _THREE)[:-1], "expected 132 bytes, got 131"),      # truncated entry
        (_sensor_bytes(5, _THREE) + b"\0", "expected 132 bytes, got 133"),   # trailing byte
        (_sensor_bytes(5, _THREE, count=2), "expected 96 bytes, got 132"),   # count too small
        (_sensor_bytes(5, _THREE, count=4), "expected 168 bytes, got 132"),  # count too large
        (_sensor_bytes(5, [], count=0), "expected 1 to 24 units, got 0"),
        (_sensor_bytes(5, _THREE, count=2**32 - 1), "expected 1 to 24 units, got 4294967295"),
        (_sensor_bytes(5, _THREE)[:22], "expected 24 bytes, got 22"),
        (_sensor_bytes(5, _THREE)[:10], "at least 20 header bytes"),
        (b"", "at least 20 header bytes"),
        (b"XX" + _sensor_bytes(5, _THREE)[2:], "magic"),
        (_sensor_bytes(5, _THREE)[:2] + bytes([1]) + _sensor_bytes(5, _THREE)[3:],
         "schema version 2, got 1"),
        (_good(), "kind sensor"),
        (_sensor_bytes(5, _THREE)[:4] + b"unit0\0\0\0" + _sensor_bytes(5, _THREE)[12:],
         "expected unit 'platform'"),
        (_sensor_bytes(5, [_THREE[0], _THREE[1], (b"unit0", 1.0, 1.0, 0.4, 0)]),
         "expected distinct unit ids, got 'unit0' in entries 0 and 2"),
        (_sensor_bytes(5, [(b"", 1.0, 1.0, 0.4, 0)]), "entry 0: expected a unit id"),
        (_sensor_bytes(5, [_THREE[0], (b"unit/1", 1.0, 1.0, 0.4, 0)]),
         "entry 1: expected a unit id"),
        (_sensor_bytes(5, [(b"un\0it1", 1.0, 1.0, 0.4, 0)]), "entry 0: expected a unit id"),
        (_sensor_bytes(5, [(b"unit\xe91", 1.0, 1.0, 0.4, 0)]), "entry 0: expected a unit id"),
        (_sensor_bytes(5, _THREE[1:]), "expected an entry of unit 'unit0', got unit1, unit2"),
        (_sensor_bytes(5, [(b"unit0", math.nan, 1.0, 0.4, 0)]),
         "unit unit0: expected a finite x_ifm_nm, got nan"),
        (_sensor_bytes(5, [(b"unit0", 1.0, -math.inf, 0.4, 0)]),
         "unit unit0: expected a finite x_enc_um, got -inf"),
        (_sensor_bytes(5, [(b"unit0", 1.0, 1.0, math.nan, 0)]), "finite p_sensor_bar"),
        (_sensor_bytes(5, [(b"unit0", 1e308, 1e308, 0.4, 0)]), None),   # overflowing sum
        (_sensor_bytes(5, [(b"unit0", 1.0, 1.0, 0.4, 0x80)]),
         "unit unit0: expected flags within 0x3, got 0x80"),
        (_sensor_bytes(5, [(b"unit0", 1.0, 1.0, 0.4, 0x4)]), "flags within 0x3, got 0x4"),
    ],
)
def test_bad_sensor_frames_are_refused_with_a_one_line_reason(data: bytes,
                                                               fragment: str | None) -> None:
    if fragment is None:        # valid after all: the fast finiteness check's fallback
        assert codec.decode_sensor(data, "unit0").x_ifm_nm == 1e308
        return
    decoders = [lambda: codec.decode_sensor(data, "unit0")]
    if not fragment.startswith("expected an entry"):     # a frame without unit0 is valid
        decoders.append(lambda: codec.decode_sensors(data))
    for decode in decoders:
        with pytest.raises(FrameError, match="expected") as info:
            decode()
        assert fragment in str(info.value) and "\n" not in str(info.value)


def test_a_bad_reading_of_one_unit_is_refused_only_by_its_agent() -> None:
    """An agent checks its own entry's values; the frame's structure is checked by all."""
    data = _sensor_bytes(9, [_THREE[0], (b"unit1", math.nan, 1.0, 0.4, 0x80), _THREE[2]])
    assert codec.decode_sensor(data, "unit0") == SensorFrame(9, 2.5e6, False, 2500.0, 0.45)
    assert codec.decode_sensor(data, "unit2") == SensorFrame(9, 2.7e6, False, 2700.0, 0.47,
                                                             True)
    with pytest.raises(FrameError, match="unit unit1: expected a finite x_ifm_nm"):
        codec.decode_sensor(data, "unit1")
    with pytest.raises(FrameError, match="unit unit1: expected a finite x_ifm_nm"):
        codec.decode_sensors(data)


def test_sensor_decoding_follows_a_change_of_the_frame_layout() -> None:
    """The per-unit fast path (the last layout, compared as bytes) never accepts a frame
    whose ids, count or size differ from the layout it checked."""
    a = _sensor_bytes(1, _THREE)
    assert codec.decode_sensor(a, "unit1").tick == 1
    assert codec.decode_sensor(a, "unit1").x_ifm_nm == 2.6e6 + 0.1
    swapped = _sensor_bytes(2, [_THREE[1], _THREE[0], _THREE[2]])
    assert codec.decode_sensor(swapped, "unit1") == SensorFrame(2, 2.6e6 + 0.1, True, 2600.0,
                                                                0.46)
    assert codec.decode_sensor(swapped, "unit0").x_ifm_nm == 2.5e6
    dup = _sensor_bytes(3, [_THREE[1], _THREE[1], _THREE[2]])
    with pytest.raises(FrameError, match="distinct unit ids"):
        codec.decode_sensor(dup, "unit1")
    without = _sensor_bytes(4, [_THREE[0], _THREE[2], (b"unit9", 1.0, 1.0, 0.4, 0)])
    with pytest.raises(FrameError, match="expected an entry of unit 'unit1'"):
        codec.decode_sensor(without, "unit1")
    assert codec.decode_sensor(a, "unit1").tick == 1


def test_sensor_frames_of_one_message_share_the_tick() -> None:
    with pytest.raises(FrameError, match="expected every unit at tick 3, got u1 at 4"):
        codec.encode_sensors({"u0": SensorFrame(3, 1.0, False, 1.0, 0.4),
                              "u1": SensorFrame(4, 1.0, False, 1.0, 0.4)})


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
