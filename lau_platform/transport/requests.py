"""Requests to a running system, and their parsing: setpoints, pose moves, telemetry.

The parsers are used by the receiving process (agent, coordinator) and by the ``move``
program, so a malformed value is refused in the same words on both sides; the senders are
what the ``move`` / ``telemetry`` programs and the simulator's schedules call. Every request
is JSON (``application/json``), so any Zenoh client can send it, and untrusted: at most
:data:`~lau_platform.transport.codec.REQUEST_MAX_BYTES` bytes, bounded nesting and number
literals, finite values (:func:`~lau_platform.transport.codec.decode_json_object`); a refused
request gets an error reply saying why.
"""

from __future__ import annotations

import logging
import math
import re
from typing import Any

import zenoh

from lau_platform.errors import FrameError, TransportError, UsageError
from lau_platform.transport import codec
from lau_platform.transport.keys import Keys
from lau_platform.transport.node import FRESH

log = logging.getLogger("lau_platform.transport")

#: Accepted forms of a setpoint value: a number (mm) or a string with a unit.
_LENGTH_RE = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(mm|um|µm|nm|m)?\s*$")
_TO_MM = {"mm": 1.0, None: 1.0, "um": 1e-3, "µm": 1e-3, "nm": 1e-6, "m": 1e3}


def parse_length_mm(value: Any) -> float:
    """Setpoint value in mm from ``2.555``, ``"2.555mm"``, ``"2555 um"``; FrameError otherwise."""
    if isinstance(value, bool):
        raise FrameError(f"setpoint: expected a length like 2.555 or '2.555mm', got {value!r}")
    out: float | None = None
    if isinstance(value, int | float):
        out = float(value)
    elif isinstance(value, str) and len(value) <= codec.JSON_MAX_NUMBER_CHARS:
        m = _LENGTH_RE.match(value)
        if m:
            out = float(m.group(1)) * _TO_MM[m.group(2)]
    if out is None:
        raise FrameError(f"setpoint: expected a length like 2.555 or '2.555mm', got "
                         f"{_shown(value)}")
    if not math.isfinite(out):
        raise FrameError(f"setpoint: expected a finite length, got {_shown(value)}")
    return out


def _shown(value: Any) -> str:
    """A request value for an error message, cut short (requests are untrusted)."""
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def parse_setpoint_request(payload: bytes | None) -> float:
    """Target in mm from a setpoint request ``{"r_mm": 2.555}`` or ``{"to": "2.555mm"}``."""
    obj = codec.decode_json_object(payload, "setpoint request",
                                   max_bytes=codec.REQUEST_MAX_BYTES)
    keys = set(obj) & {"r_mm", "to"}
    if len(keys) != 1 or len(obj) != 1:
        raise FrameError("setpoint request: expected exactly one of 'r_mm' (number, mm) or "
                         f"'to' (e.g. '2.555mm'), got keys {_shown(sorted(obj))}")
    return parse_length_mm(obj[keys.pop()])


_ANGLE_RE = re.compile(
    r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(rad|mrad|urad|µrad|nrad)?\s*$")
_TO_RAD = {"rad": 1.0, None: 1.0, "mrad": 1e-3, "urad": 1e-6, "µrad": 1e-6, "nrad": 1e-9}
#: Keys of a move request: with units (``z``: number in mm or "2.5mm"; ``rx``/``ry``: number
#: in rad or "20urad"), or exact SI numbers (``z_m``, ``rx_rad``, ``ry_rad``, for programs).
MOVE_KEYS = ("z", "rx", "ry", "z_m", "rx_rad", "ry_rad")


def parse_angle_rad(value: Any, what: str) -> float:
    """Angle in rad from ``2e-5``, ``"20urad"``, ``"0.02 mrad"``; FrameError otherwise."""
    if isinstance(value, bool):
        raise FrameError(f"{what}: expected an angle like 20e-6 or '20urad', got {value!r}")
    if isinstance(value, int | float):
        out = float(value)
    elif (isinstance(value, str) and len(value) <= codec.JSON_MAX_NUMBER_CHARS
          and (m := _ANGLE_RE.match(value))):
        out = float(m.group(1)) * _TO_RAD[m.group(2)]
    else:
        raise FrameError(f"{what}: expected an angle like 20e-6 or '20urad', got "
                         f"{_shown(value)}")
    if not math.isfinite(out):
        raise FrameError(f"{what}: expected a finite angle, got {_shown(value)}")
    return out


def parse_move_request(payload: bytes | None) -> dict[str, float]:
    """``{"z": m, "rx": rad, "ry": rad}`` (only the given DoFs) from a JSON move request
    ``{"z": "2.5mm", "rx": "20urad"}`` (numbers: z in mm, angles in rad)."""
    obj = codec.decode_json_object(payload, "move request", max_bytes=codec.REQUEST_MAX_BYTES)
    unknown = sorted(set(obj) - set(MOVE_KEYS))
    if unknown or not obj:
        raise FrameError(f"move request: expected one or more of {list(MOVE_KEYS)}, got keys "
                         f"{_shown(sorted(obj))}")
    out: dict[str, float] = {}
    for k, v in obj.items():
        dof = k.split("_")[0]
        if dof in out:
            raise FrameError(f"move request: {dof} given twice (as {dof!r} and with its unit)")
        if k in ("z_m", "rx_rad", "ry_rad"):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise FrameError(f"{k}: expected a finite number, got {_shown(v)}")
            out[dof] = float(v)
        elif k == "z":
            out["z"] = parse_length_mm(v) * 1e-3
        else:
            out[k] = parse_angle_rad(v, k)
    return out


def query_telemetry(session: Any, selector: str, timeout_s: float,
                    fresh: bool = False) -> list[dict[str, Any]]:
    """All telemetry replies to ``selector`` (JSON objects; malformed replies are skipped).
    Processes answer from a copy at most ``zenoh.telemetry_cache_ms`` old unless ``fresh``."""
    out = []
    for reply in session.get(selector, timeout=timeout_s, target=zenoh.QueryTarget.ALL,
                             consolidation=zenoh.ConsolidationMode.NONE,
                             payload=FRESH if fresh else None):
        if reply.ok is None:
            continue
        try:
            out.append(codec.decode_json_object(reply.ok.payload.to_bytes(), "telemetry"))
        except FrameError as exc:
            log.warning("telemetry: skipped a reply: %s", exc)
    return sorted(out, key=lambda t: (str(t.get("role")), str(t.get("id"))))


#: Longest refusal reason shown (characters): the reply comes from the network.
_REASON_CHARS = 300


def refusal(reply: zenoh.Reply) -> str:
    """The reason an error reply gives: the ``error`` field of its JSON object, else its text
    (at most :data:`_REASON_CHARS` characters)."""
    raw = reply.err.payload.to_bytes() if reply.err is not None else b""
    try:
        msg = str(codec.decode_json_object(raw, "error reply").get("error"))
    except FrameError:
        msg = raw.decode(errors="replace")
    return msg[:_REASON_CHARS]


def _ask(session: zenoh.Session, key: str, request: dict[str, Any] | bytes, timeout_s: float,
         what: str) -> dict[str, Any] | None:
    """The JSON reply of the first replier to a query on ``key``; UsageError with its reason
    if it refused, None if nobody answered within ``timeout_s``."""
    payload = request if isinstance(request, bytes) else codec.encode_json(request)
    for reply in session.get(key, payload=payload, encoding=codec.ENCODING_JSON,
                             timeout=timeout_s, target=zenoh.QueryTarget.ALL):
        if reply.ok is not None:
            return codec.decode_json_object(reply.ok.payload.to_bytes(), f"{what} reply")
        raise UsageError(f"{what} refused: {refusal(reply)}")
    return None


def send_move(session: zenoh.Session, keys: Keys, request: dict[str, Any] | bytes,
              timeout_s: float) -> dict[str, Any]:
    """Query the coordinator's move key; the JSON reply, UsageError with the coordinator's
    reason if refused, TransportError if no coordinator answered."""
    answer = _ask(session, keys.move, request, timeout_s, "move")
    if answer is None:
        raise TransportError(f"no coordinator answered on {keys.move} within {timeout_s:g} s")
    return answer


def send_setpoint(session: zenoh.Session, keys: Keys, unit: str, request: dict[str, Any] | bytes,
                  timeout_s: float) -> dict[str, Any]:
    """Query ``unit``'s setpoint key; returns the JSON reply, raises UsageError on refusal and
    TransportError if no agent answered."""
    answer = _ask(session, keys.setpoint(unit), request, timeout_s, f"unit {unit}: setpoint")
    if answer is None:
        raise TransportError(f"unit {unit}: no agent answered on {keys.setpoint(unit)} within "
                             f"{timeout_s:g} s")
    return answer
