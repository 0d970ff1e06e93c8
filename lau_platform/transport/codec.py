"""Compact, versioned binary frames for the 10 kHz streams, and JSON for everything else.

Every binary frame is one little-endian ``struct`` with a fixed layout (docs/protocol.md)::

    offset size field
    0      2    magic  b"LZ"
    2      1    schema version (SCHEMA_VERSION)
    3      1    kind   (1 SENSOR, 2 ACTUATOR, 3 ESTIMATE)
    4      8    unit id, ASCII, NUL-padded (``platform`` for SENSOR and POSE)
    12     8    tick   (uint64; time = tick * Ts)
    20     ...  payload, fixed per kind (float64 values, then uint32 flags for REPORT)

SENSOR is the one frame of variable size: after the header a uint32 unit count n (1 to
:data:`MAX_SENSOR_UNITS`), then n entries of 36 bytes (unit id, ``x_ifm_nm``, ``x_enc_um``,
``p_sensor_bar``, uint32 flags): every unit's readings of one tick in one message.

Decoding checks length, magic, version, kind, unit and that every float is finite, and raises
:class:`~lau_platform.errors.FrameError` saying what was expected and what arrived: a bad frame
can be counted and dropped, never reach an actuator. Telemetry replies and setpoint requests
are JSON (``application/json``) so any Zenoh client can read them.
"""

from __future__ import annotations

import json
import math
import re
import struct
import sys
from array import array
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import zenoh

from lau_platform.errors import FrameError
from lau_platform.platform_params import MAX_UNITS
from lau_platform.signals import AGENT_SIGNALS, ActuatorCommand, SensorFrame

MAGIC = b"LZ"
SCHEMA_VERSION = 2
KIND_SENSOR = 1
KIND_ACTUATOR = 2
KIND_ESTIMATE = 3
KIND_LOG = 4
KIND_POSE = 5
KIND_REPORT = 6
KIND_FORCE = 7
KIND_NAMES = {KIND_SENSOR: "sensor", KIND_ACTUATOR: "actuator", KIND_ESTIMATE: "estimate",
              KIND_LOG: "log", KIND_POSE: "pose", KIND_REPORT: "report", KIND_FORCE: "force"}
UNIT_ID_BYTES = 8

_HEADER = struct.Struct("<2sBB8sQ")
HEADER_SIZE = _HEADER.size  # 20
_ACTUATOR = struct.Struct("<2sBB8sQdd")        # pressure_bar, current_ma
FLAG_IFM_FAULT = 0x1
FLAG_COIL_FAULT = 0x2
_FLAGS = FLAG_IFM_FAULT | FLAG_COIL_FAULT

#: ESTIMATE payload: every internal signal of the agent's last tick as float64, in the order
#: of :data:`~lau_platform.signals.AGENT_SIGNALS` (a change of that schema needs a new
#: SCHEMA_VERSION).
_ESTIMATE = struct.Struct("<2sBB8sQ" + "d" * len(AGENT_SIGNALS))

#: Zenoh encodings. The binary frames carry their schema in the encoding too, so a generic
#: Zenoh tool shows what they are; decoding never trusts it and checks the header instead.
ENCODING_FRAME = zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema(f"lau-frame-v{SCHEMA_VERSION}")
ENCODING_JSON = zenoh.Encoding.APPLICATION_JSON


def _unit_bytes(unit: str) -> bytes:
    raw = unit.encode("ascii", errors="strict")
    if len(raw) > UNIT_ID_BYTES:
        raise FrameError(f"unit id: expected at most {UNIT_ID_BYTES} ASCII bytes, got {unit!r}")
    return raw.ljust(UNIT_ID_BYTES, b"\0")


# --- SENSOR: every unit's readings of one tick --------------------------------------------------
#: Id of the SENSOR frame's header (the per-unit ids are in its entries).
SENSOR_ID = "platform"
#: Most entries of a SENSOR frame: the largest platform a config may describe.
MAX_SENSOR_UNITS = MAX_UNITS
#: SENSOR header: the common header, then uint32 unit count.
_SENSOR_HEAD = struct.Struct("<2sBB8sQI")
SENSOR_HEAD_SIZE = _SENSOR_HEAD.size  # 24
#: One SENSOR entry: unit id, x_ifm_nm, x_enc_um, p_sensor_bar, flags.
_SENSOR_ENTRY = struct.Struct("<8sdddI")
SENSOR_ENTRY_SIZE = _SENSOR_ENTRY.size  # 36
#: Unit id of an entry: 1-8 of A-Z a-z 0-9 _ - (a key chunk that fits the field), NUL-padded.
_ENTRY_ID_RE = re.compile(rb"[A-Za-z0-9_\-]{1,8}\0*")
_ID_STRUCTS: dict[int, struct.Struct] = {}


def sensor_size(n: int) -> int:
    """Bytes of a SENSOR frame of ``n`` units."""
    return SENSOR_HEAD_SIZE + n * SENSOR_ENTRY_SIZE


#: Largest SENSOR frame (bytes).
SENSOR_MAX_BYTES = sensor_size(MAX_SENSOR_UNITS)


def encode_sensors(frames: Mapping[str, SensorFrame]) -> bytes:
    """SENSOR frame of one tick: every unit's readings, in the mapping's order (all frames of
    the same tick; 1 to :data:`MAX_SENSOR_UNITS` units)."""
    n = len(frames)
    if not 1 <= n <= MAX_SENSOR_UNITS:
        raise FrameError(f"sensor: expected 1 to {MAX_SENSOR_UNITS} units, got {n}")
    tick = next(iter(frames.values())).tick
    parts = [_SENSOR_HEAD.pack(MAGIC, SCHEMA_VERSION, KIND_SENSOR, _unit_bytes(SENSOR_ID),
                               tick, n)]
    for unit, f in frames.items():
        if f.tick != tick:
            raise FrameError(f"sensor: expected every unit at tick {tick}, got {unit} at "
                             f"{f.tick}")
        flags = ((FLAG_IFM_FAULT if f.ifm_fault else 0)
                 | (FLAG_COIL_FAULT if f.coil_fault else 0))
        parts.append(_SENSOR_ENTRY.pack(_unit_bytes(unit), f.x_ifm_nm, f.x_enc_um,
                                        f.p_sensor_bar, flags))
    return b"".join(parts)


def encode_actuator(unit: str, c: ActuatorCommand) -> bytes:
    """ACTUATOR frame of one unit."""
    return _ACTUATOR.pack(MAGIC, SCHEMA_VERSION, KIND_ACTUATOR, _unit_bytes(unit), c.tick,
                          c.pressure_bar, c.current_ma)


@dataclass(frozen=True, slots=True)
class Estimate:
    """Decoded ESTIMATE frame: tick and the values of :data:`AGENT_SIGNALS`."""

    unit: str
    tick: int
    values: tuple[float, ...]

    def as_dict(self) -> dict[str, float]:
        return dict(zip(AGENT_SIGNALS.names, self.values, strict=True))


def encode_estimate(unit: str, tick: int, values: tuple[float, ...] | list[float]) -> bytes:
    """ESTIMATE frame; ``values`` in the order of :data:`AGENT_SIGNALS`."""
    if len(values) != len(AGENT_SIGNALS):
        raise FrameError(f"estimate: expected {len(AGENT_SIGNALS)} values, got {len(values)}")
    return _ESTIMATE.pack(MAGIC, SCHEMA_VERSION, KIND_ESTIMATE, _unit_bytes(unit), tick, *values)


# --- platform frames ----------------------------------------------------------------------------
#: POSE (simulator -> coordinator, id "platform"): z m, rx rad, ry rad (triple beam).
_POSE = struct.Struct("<2sBB8sQddd")
#: REPORT (agent -> coordinator): x_hat mm, v_hat mm/s, F_d_hat N, f_start N (the force the
#: unit delivered at tick 0, for a bumpless floating start; 0 otherwise), flags (bit 0
#: actuator fault).
_REPORT = struct.Struct("<2sBB8sQddddI")
#: FORCE (coordinator -> agent): the unit's force command f_i, N.
_FORCE = struct.Struct("<2sBB8sQd")
FLAG_ACTUATOR_FAULT = 0x1
POSE_ID = "platform"


def encode_pose(tick: int, pose: tuple[float, float, float]) -> bytes:
    """POSE frame of tick ``tick``: ``(z m, rx rad, ry rad)``."""
    return _POSE.pack(MAGIC, SCHEMA_VERSION, KIND_POSE, _unit_bytes(POSE_ID), tick, *pose)


def decode_pose(data: bytes) -> tuple[int, tuple[float, float, float]]:
    """``(tick, (z, rx, ry))`` of a POSE frame; FrameError if it is not a valid one."""
    _check_header(data, KIND_POSE, _POSE.size, POSE_ID)
    *_, tick, z, rx, ry = _POSE.unpack(data)
    if not math.isfinite(z + rx + ry):
        _check_finite("pose", ("z_m", "rx_rad", "ry_rad"), (z, rx, ry))
    return tick, (z, rx, ry)


def encode_report(unit: str, tick: int, x_mm: float, v_mm_s: float, f_d_n: float,
                  fault: bool, f_start_n: float = 0.0) -> bytes:
    """REPORT frame: what the coordinator needs from a unit (agents.coordinator.UnitReport)."""
    return _REPORT.pack(MAGIC, SCHEMA_VERSION, KIND_REPORT, _unit_bytes(unit), tick, x_mm,
                        v_mm_s, f_d_n, f_start_n, FLAG_ACTUATOR_FAULT if fault else 0)


def decode_report(data: bytes, unit: str) -> tuple[int, tuple[float, float, float, bool, float]]:
    """``(tick, (x_mm, v_mm_s, f_d_n, fault, f_start_n))``; FrameError if not a valid one."""
    _check_header(data, KIND_REPORT, _REPORT.size, unit)
    *_, tick, x, v, f, f0, flags = _REPORT.unpack(data)
    if not math.isfinite(x + v + f + f0):
        _check_finite("report", ("x_mm", "v_mm_s", "f_d_n", "f_start_n"), (x, v, f, f0))
    if flags & ~FLAG_ACTUATOR_FAULT:
        raise FrameError(f"report frame: expected flags within 0x{FLAG_ACTUATOR_FAULT:x}, "
                         f"got 0x{flags:x}")
    return tick, (x, v, f, bool(flags & FLAG_ACTUATOR_FAULT), f0)


def encode_force(unit: str, tick: int, f_n: float) -> bytes:
    """FORCE frame: the coordinator's force command of ``tick`` for ``unit`` (N)."""
    return _FORCE.pack(MAGIC, SCHEMA_VERSION, KIND_FORCE, _unit_bytes(unit), tick, f_n)


def decode_force(data: bytes, unit: str) -> tuple[int, float]:
    """``(tick, f_n)`` of a FORCE frame; FrameError if it is not a valid one."""
    _check_header(data, KIND_FORCE, _FORCE.size, unit)
    *_, tick, f = _FORCE.unpack(data)
    if not math.isfinite(f):
        raise FrameError(f"force frame: expected a finite f_n, got {f!r}")
    return tick, f


#: LOG frame: header (tick = first row), uint32 row count, then the rows (float64 each, of
#: the logging process's schema: an agent's recorded signals, the coordinator's row).
_LOG_HEAD = struct.Struct("<2sBB8sQI")
#: Largest LOG payload (bytes): Zenoh's low-latency transport does not fragment, so a message
#: must fit one batch (64 kB); a long run's log travels as many replies.
LOG_CHUNK_BYTES = 40000
#: Bytes of one logged value (float64).
VALUE_BYTES = 8


def encode_log(unit: str, first_row: int, rows: bytes, row_bytes: int) -> bytes:
    """LOG frame: ``rows`` = little-endian float64 rows of ``row_bytes`` bytes each."""
    if row_bytes <= 0 or len(rows) % row_bytes:
        raise FrameError(f"log: expected a multiple of {row_bytes} bytes, got {len(rows)}")
    return _LOG_HEAD.pack(MAGIC, SCHEMA_VERSION, KIND_LOG, _unit_bytes(unit), first_row,
                          len(rows) // row_bytes) + rows


def log_frames(unit: str, first_row: int, rows: array[float], width: int) -> Iterator[bytes]:
    """A log of ``width`` floats per row as LOG frames of at most :data:`LOG_CHUNK_BYTES`
    (at least one frame, empty for an empty log)."""
    if sys.byteorder != "little":
        rows = array("d", rows)
        rows.byteswap()
    n = len(rows) // width
    step = max(1, LOG_CHUNK_BYTES // (VALUE_BYTES * width))
    for a in range(0, max(n, 1), step):
        b = min(n, a + step)
        yield encode_log(unit, first_row + a, rows[a * width:b * width].tobytes(),
                         VALUE_BYTES * width)


def decode_log(data: bytes, unit: str | None, row_bytes: int) -> tuple[int, bytes]:
    """``(first_row, rows)`` of a LOG frame; FrameError if it is not a valid one."""
    if len(data) < _LOG_HEAD.size:
        raise FrameError(f"log frame: expected at least {_LOG_HEAD.size} bytes, got {len(data)}")
    *_, tick, count = _LOG_HEAD.unpack_from(data)
    _check_header(data, KIND_LOG, _LOG_HEAD.size + count * row_bytes, unit)
    return tick, bytes(data[_LOG_HEAD.size:])


_PREFIX_CACHE: dict[tuple[int, str], bytes] = {}


def _check_header(data: bytes, kind: int, size: int, unit: str | None) -> str:
    if unit is not None:
        # Fast path (10 kHz): the first 12 bytes of a valid frame for a known unit are fixed.
        prefix = _PREFIX_CACHE.get((kind, unit))
        if prefix is None:
            prefix = MAGIC + bytes((SCHEMA_VERSION, kind)) + _unit_bytes(unit)
            _PREFIX_CACHE[(kind, unit)] = prefix
        if len(data) == size and data[:12] == prefix:
            return unit
    if len(data) < HEADER_SIZE:
        raise FrameError(f"frame: expected at least {HEADER_SIZE} header bytes, got {len(data)}")
    magic, version, got_kind, unit_raw, _tick = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise FrameError(f"frame: expected magic {MAGIC!r}, got {magic!r}")
    if version != SCHEMA_VERSION:
        raise FrameError(f"frame: expected schema version {SCHEMA_VERSION}, got {version}")
    if got_kind != kind:
        raise FrameError(f"frame: expected kind {KIND_NAMES[kind]} ({kind}), got "
                         f"{KIND_NAMES.get(got_kind, 'unknown')} ({got_kind})")
    if len(data) != size:
        raise FrameError(f"{KIND_NAMES[kind]} frame: expected {size} bytes, got {len(data)}")
    try:
        got_unit = unit_raw.rstrip(b"\0").decode("ascii")
    except UnicodeDecodeError as exc:
        raise FrameError(f"frame: unit id is not ASCII: {unit_raw!r}") from exc
    if unit is not None and got_unit != unit:
        raise FrameError(f"{KIND_NAMES[kind]} frame: expected unit {unit!r}, got {got_unit!r}")
    return got_unit


def _check_finite(kind: str, names: tuple[str, ...], values: tuple[float, ...]) -> None:
    for n, v in zip(names, values, strict=True):
        if not math.isfinite(v):
            raise FrameError(f"{kind} frame: expected a finite {n}, got {v!r}")


def _sensor_ids(data: bytes) -> tuple[int, dict[str, int]]:
    """``(tick, {unit: entry index})`` of a SENSOR frame whose structure is valid: header,
    count within 1..MAX_SENSOR_UNITS, exact size, valid and distinct unit ids; FrameError
    otherwise. Entry values are not looked at."""
    if len(data) < SENSOR_HEAD_SIZE:
        _check_header(data, KIND_SENSOR, SENSOR_HEAD_SIZE, SENSOR_ID)   # raises, saying why
        raise FrameError(f"sensor frame: expected at least {SENSOR_HEAD_SIZE} bytes, got "
                         f"{len(data)}")
    *_, tick, n = _SENSOR_HEAD.unpack_from(data)
    if not 1 <= n <= MAX_SENSOR_UNITS:
        _check_header(data, KIND_SENSOR, len(data), SENSOR_ID)
        raise FrameError(f"sensor frame: expected 1 to {MAX_SENSOR_UNITS} units, got {n}")
    _check_header(data, KIND_SENSOR, sensor_size(n), SENSOR_ID)
    ids_struct = _ID_STRUCTS.get(n)
    if ids_struct is None:
        ids_struct = _ID_STRUCTS[n] = struct.Struct("<" + f"8s{SENSOR_ENTRY_SIZE - 8}x" * n)
    index: dict[str, int] = {}
    for i, raw in enumerate(ids_struct.unpack_from(data, SENSOR_HEAD_SIZE)):
        if not _ENTRY_ID_RE.fullmatch(raw):
            raise FrameError(f"sensor frame: entry {i}: expected a unit id of 1-"
                             f"{UNIT_ID_BYTES} of A-Z a-z 0-9 _ -, NUL-padded, got {raw!r}")
        unit = raw.rstrip(b"\0").decode("ascii")
        if unit in index:
            raise FrameError(f"sensor frame: expected distinct unit ids, got {unit!r} in "
                             f"entries {index[unit]} and {i}")
        index[unit] = i
    return tick, index


def _sensor_entry(data: bytes, tick: int, i: int, unit: str) -> SensorFrame:
    _, x_ifm, x_enc, p, flags = _SENSOR_ENTRY.unpack_from(
        data, SENSOR_HEAD_SIZE + i * SENSOR_ENTRY_SIZE)
    # Fast path (10 kHz): a sum of finite values is finite unless it overflows; NaN or inf
    # anywhere makes it non-finite. Only then look at each value (exact check and message).
    if not math.isfinite(x_ifm + x_enc + p):
        for name, v in (("x_ifm_nm", x_ifm), ("x_enc_um", x_enc), ("p_sensor_bar", p)):
            if not math.isfinite(v):
                raise FrameError(f"sensor frame: unit {unit}: expected a finite {name}, got "
                                 f"{v!r}")
    if flags & ~_FLAGS:
        raise FrameError(f"sensor frame: unit {unit}: expected flags within 0x{_FLAGS:x}, "
                         f"got 0x{flags:x}")
    return SensorFrame(tick, x_ifm, bool(flags & FLAG_IFM_FAULT), x_enc, p,
                       bool(flags & FLAG_COIL_FAULT))


#: Per unit, the layout of the last SENSOR frame it decoded: (size, count bytes, struct of the
#: ids, ids, index of the unit's entry). A stream keeps one layout, so the next frame's
#: structure is checked by comparing bytes (the fast path at 10 kHz).
_LAYOUT: dict[str, tuple[int, bytes, struct.Struct, tuple[bytes, ...], int]] = {}
_SENSOR_PREFIX = MAGIC + bytes((SCHEMA_VERSION, KIND_SENSOR)) + _unit_bytes(SENSOR_ID)


def decode_sensor(data: bytes, unit: str) -> SensorFrame:
    """The readings of ``unit`` in a SENSOR frame (what an agent takes); FrameError if the
    frame is not a valid one, has no entry of ``unit`` or that entry's values are not valid.
    The other units' values are not looked at: each is checked by the agent that uses it, so
    a bad value of one unit never costs another unit its tick."""
    layout = _LAYOUT.get(unit)
    if layout is not None:
        size, count, ids_struct, ids, i = layout
        if (len(data) == size and data[:12] == _SENSOR_PREFIX and data[20:24] == count
                and ids_struct.unpack_from(data, SENSOR_HEAD_SIZE) == ids):
            return _sensor_entry(data, int.from_bytes(data[12:20], "little"), i, unit)
    tick, index = _sensor_ids(data)
    at = index.get(unit)
    if at is None:
        shown = ", ".join(index) if len(index) <= 4 else f"{len(index)} other units"
        raise FrameError(f"sensor frame: expected an entry of unit {unit!r}, got {shown}")
    n = len(index)
    ids_struct = _ID_STRUCTS[n]
    _LAYOUT[unit] = (sensor_size(n), data[20:24], ids_struct,
                     ids_struct.unpack_from(data, SENSOR_HEAD_SIZE), at)
    return _sensor_entry(data, tick, at, unit)


def decode_sensors(data: bytes) -> dict[str, SensorFrame]:
    """Every unit's readings of a SENSOR frame, in frame order; FrameError if the frame or any
    of its entries is not valid."""
    tick, index = _sensor_ids(data)
    return {u: _sensor_entry(data, tick, i, u) for u, i in index.items()}


def decode_actuator(data: bytes, unit: str | None = None) -> tuple[str, ActuatorCommand]:
    """``(unit, ActuatorCommand)`` from an ACTUATOR frame; FrameError if not a valid one."""
    got_unit = _check_header(data, KIND_ACTUATOR, _ACTUATOR.size, unit)
    _, _, _, _, tick, p, i = _ACTUATOR.unpack(data)
    if not math.isfinite(p + i):   # fast path, as in _sensor_entry
        _check_finite("actuator", ("pressure_bar", "current_ma"), (p, i))
    return got_unit, ActuatorCommand(tick, p, i)


def decode_estimate(data: bytes, unit: str | None = None) -> Estimate:
    """Decoded ESTIMATE frame; FrameError if it is not a valid one."""
    got_unit = _check_header(data, KIND_ESTIMATE, _ESTIMATE.size, unit)
    fields = _ESTIMATE.unpack(data)
    values = tuple(fields[5:])
    return Estimate(got_unit, fields[4], values)


# --- JSON messages ----------------------------------------------------------------------------
#: Limits of a JSON message (every JSON payload is untrusted input): bytes (the largest message
#: the low-latency transport carries, one 64 kB batch), nesting depth (telemetry replies nest
#: 3 deep), characters of one number literal (float64 needs 24; a 400-digit integer would
#: overflow float() later). Requests use the tighter REQUEST_MAX_BYTES.
JSON_MAX_BYTES = 65536
REQUEST_MAX_BYTES = 4096
JSON_MAX_DEPTH = 16
JSON_MAX_NUMBER_CHARS = 32


def encode_json(obj: Any) -> bytes:
    """Compact UTF-8 JSON (NaN/inf are not JSON: refused)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def decode_json_object(data: bytes | None, what: str, *,
                       max_bytes: int = JSON_MAX_BYTES) -> dict[str, Any]:
    """Parse a JSON object of at most ``max_bytes`` bytes, :data:`JSON_MAX_DEPTH` levels and
    finite numbers of at most :data:`JSON_MAX_NUMBER_CHARS` characters; FrameError naming
    ``what`` and the reason otherwise (never another exception, whatever the input)."""
    if not data:
        raise FrameError(f"{what}: expected a JSON object, got an empty payload")
    if len(data) > max_bytes:
        raise FrameError(f"{what}: expected at most {max_bytes} bytes, got {len(data)}")
    try:
        obj = json.loads(bytes(data).decode("utf-8"), parse_constant=_no_constant,
                         parse_int=_bounded_int, parse_float=_bounded_float)
    except RecursionError as exc:
        raise FrameError(f"{what}: expected at most {JSON_MAX_DEPTH} levels of nesting, got "
                         "far more") from exc
    except (UnicodeDecodeError, ValueError) as exc:   # JSONDecodeError is a ValueError
        shown = bytes(data[:40])
        raise FrameError(f"{what}: expected a JSON object, got {shown!r} ({exc})") from exc
    if not isinstance(obj, dict):
        raise FrameError(f"{what}: expected a JSON object, got {type(obj).__name__}")
    depth = _depth(obj)
    if depth > JSON_MAX_DEPTH:
        raise FrameError(f"{what}: expected at most {JSON_MAX_DEPTH} levels of nesting, got "
                         f"{depth}")
    return obj


def _depth(obj: Any) -> int:
    """Nesting depth of parsed JSON (iterative: no recursion on untrusted input)."""
    best = 0
    stack = [(obj, 1)]
    while stack:
        item, level = stack.pop()
        best = max(best, level)
        children = item.values() if isinstance(item, dict) else item
        stack.extend((c, level + 1) for c in children if isinstance(c, dict | list))
    return best


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number")


def _bounded_int(text: str) -> int:
    if len(text) > JSON_MAX_NUMBER_CHARS:
        raise ValueError(f"a number of at most {JSON_MAX_NUMBER_CHARS} characters expected, "
                         f"got one of {len(text)}")
    return int(text)


def _bounded_float(text: str) -> float:
    if len(text) > JSON_MAX_NUMBER_CHARS:
        raise ValueError(f"a number of at most {JSON_MAX_NUMBER_CHARS} characters expected, "
                         f"got one of {len(text)}")
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"a finite number expected, got {text}")
    return value
