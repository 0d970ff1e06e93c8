"""Parsing of setpoint and move requests (lau_platform.transport.requests); requests are
untrusted input: bounded JSON, refusals with a reason, never a traceback.

The limits are those of ``codec.decode_json_object``; the parsers are
``lau_platform.transport.requests``. The platform-agent refusal runs a real agent node (in
this process, behind a real Zenoh session on a unix socket) and sends the request from a
separate session, as ``lau-platform move --unit`` does.
"""

from __future__ import annotations

import dataclasses
import queue
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from lau_platform.errors import FrameError, UsageError
from lau_platform.runtime.units import agent_host
from lau_platform.system import load_config, system_of
from lau_platform.transport import codec
from lau_platform.transport.agent_node import AgentNode
from lau_platform.transport.keys import Keys
from lau_platform.transport.processes import child_env, cli_command
from lau_platform.transport.requests import (
    parse_length_mm,
    parse_move_request,
    parse_setpoint_request,
    send_setpoint,
)
from lau_platform.transport.session import Endpoints, open_session
from tests.conftest import ROOT

PLATFORM_TOML = ROOT / "config" / "npps100_6d.toml"
DIGITS_400 = "1" + "0" * 399
DEEP = 3000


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


@pytest.mark.parametrize("payload, reason", [
    (('{"z": ' + DIGITS_400 + "}").encode(), "at most 32 characters"),
    (('{"z_m": ' + DIGITS_400 + ".5}").encode(), "at most 32 characters"),
    (b'{"z_m": 1e999}', "a finite number"),
    # 3000 levels take 6 kB: the size limit of a request refuses them first
    (b'{"z": ' + b"[" * DEEP + b"]" * DEEP + b"}", "at most 4096 bytes, got 6007"),
    (b'{"z": ' + b"[" * 1000 + b"]" * 1000 + b"}", "levels of nesting"),
    (b'{"z": "' + b"9" * 5000 + b'"}', "at most 4096 bytes"),
])
def test_hostile_move_requests_are_refused_with_a_reason(payload: bytes, reason: str) -> None:
    with pytest.raises(FrameError, match=reason):
        parse_move_request(payload)


@pytest.mark.parametrize("payload, reason", [
    (('{"r_mm": ' + DIGITS_400 + "}").encode(), "at most 32 characters"),
    (b'{"to": "1e999mm"}', "a finite length"),
    (b'{"to": "' + b"1" * 100 + b'mm"}', "expected a length"),
    (b'{"r_mm": 1, "extra": 2}', "exactly one of"),
    (b'{"r_mm": ' + b"[" * 1500 + b"]" * 1500 + b"}", "levels of nesting"),
])
def test_hostile_setpoint_requests_are_refused_with_a_reason(payload: bytes,
                                                             reason: str) -> None:
    with pytest.raises(FrameError, match=reason):
        parse_setpoint_request(payload)


@pytest.mark.parametrize("opening, closing", [(b"[", b"]"), (b'{"a":', b"}")])
def test_deep_nesting_is_refused_in_any_json_message(opening: bytes, closing: bytes) -> None:
    """3000 levels (Python's json raises RecursionError there) within the 64 kB of a reply."""
    payload = b'{"a": ' + opening * DEEP + (b"1" if opening != b"[" else b"") + closing * DEEP \
        + b"}"
    assert len(payload) <= codec.JSON_MAX_BYTES
    with pytest.raises(FrameError, match="levels of nesting"):
        codec.decode_json_object(payload, "telemetry")


def test_nesting_is_counted_exactly() -> None:
    """At the limit accepted, one level more refused (depth counted independently here)."""
    limit = codec.JSON_MAX_DEPTH

    def nested(levels: int) -> bytes:   # an object holding levels - 1 nested lists
        return b'{"a":' + b"[" * (levels - 1) + b"]" * (levels - 1) + b"}"
    assert codec.decode_json_object(nested(limit), "t")["a"] is not None
    with pytest.raises(FrameError, match=f"at most {limit} levels of nesting, got {limit + 1}"):
        codec.decode_json_object(nested(limit + 1), "t")


def test_deep_nesting_in_a_small_thread_is_refused_not_a_crash() -> None:
    """A service thread with a small stack gets a FrameError too, never a RecursionError or a
    dead thread."""
    out: queue.SimpleQueue[BaseException | None] = queue.SimpleQueue()

    def work() -> None:
        try:
            parse_move_request(b'{"z": ' + b"[" * 2000 + b"]" * 2000 + b"}")
            out.put(None)
        except BaseException as exc:
            out.put(exc)
    old = threading.stack_size(256 * 1024)
    try:
        th = threading.Thread(target=work)
        th.start()
        th.join(30)
    finally:
        threading.stack_size(old)
    assert isinstance(out.get(timeout=1), FrameError)


# --- a platform agent takes no setpoints ------------------------------------------------------

@pytest.fixture
def hub_dir() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="lzq", dir="/tmp") as d:
        yield Path(d)


def test_platform_agent_refuses_setpoints_with_a_reason(hub_dir: Path) -> None:
    conf = load_config(str(PLATFORM_TOML))
    zc = dataclasses.replace(conf.zenoh, listen=(f"unixsock-stream/{hub_dir}/h.sock",))
    system = system_of(conf)
    keys = Keys(system.platform)
    hub = open_session(zc, Endpoints(zc.listen, ()))
    peer = open_session(zc, Endpoints((), zc.listen))
    stop = threading.Event()
    node = AgentNode(peer, keys, agent_host(system, 0, "improved"), zc=zc, ts_s=system.ts_s)
    # the agent announces itself once a coordinator subscribes to its reports
    reports = hub.declare_subscriber(keys.report("unit0"), zenoh.handlers.Callback(
        lambda _s: None))
    th = threading.Thread(target=node.serve, args=(stop,))
    th.start()
    try:
        _wait_for_queryable(hub, keys.setpoint("unit0"))
        with pytest.raises(UsageError, match="part of platform 'npps100': its agent takes no "
                                             "setpoints"):
            send_setpoint(hub, keys, "unit0", {"to": "2.555mm"}, 20.0)
        with pytest.raises(UsageError, match="takes no setpoints"):
            send_setpoint(hub, keys, "unit0", ('{"r_mm": ' + DIGITS_400 + "}").encode(), 20.0)
    finally:
        stop.set()
        th.join(30)
        node.close()
        reports.undeclare()
        peer.close()
        hub.close()
    assert node.setpoints_refused == 2 and node.setpoints_accepted == 0
    assert node.host.agent.telemetry()["setpoint_mm"] is None   # nothing moved


def _wait_for_queryable(session: zenoh.Session, key: str) -> None:
    """A query sent before the queryable's declaration has arrived finds nobody."""
    querier = session.declare_querier(key)
    changed = threading.Event()
    listener = querier.declare_matching_listener(zenoh.handlers.Callback(
        lambda _s: changed.set()))
    try:
        for _ in range(600):
            if querier.matching_status.matching:
                return
            changed.wait(0.05)
        raise AssertionError(f"no queryable on {key}")
    finally:
        listener.undeclare()
        querier.undeclare()


def test_move_unit_on_a_platform_is_refused_before_sending() -> None:
    import subprocess

    proc = subprocess.run(cli_command("move", "--config", str(PLATFORM_TOML), "--unit", "unit0",
                                      "--to", "2.555mm", "--open", "--timeout", "1"),
                          env=child_env(), cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    last = proc.stderr.strip().splitlines()[-1]
    assert "whose agents take no setpoints" in last and "--z / --rx / --ry" in last
