"""Zenoh sessions built from the validated ``[zenoh]`` config table.

Peer mode, multicast (and gossip) scouting off, explicit listen/connect endpoints, and a short
transport lease so that a frozen peer (SIGSTOP, hung machine) is dropped within about a second
(``lease_ms``; killed processes are seen at once because their TCP/unix socket closes).
Every program accepts ``--zenoh-listen ENDPOINT`` / ``--zenoh-connect ENDPOINT`` overrides
(:func:`add_endpoint_args`, :func:`apply_overrides`).

Sessions must be closed explicitly (:class:`ZenohSession` is a context manager): a session left
to the garbage collector at interpreter exit can make shutdown hang.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
from collections.abc import Sequence
from typing import Any

import zenoh

from lau_platform.errors import TransportError, UsageError

#: Transports accepted in endpoints. Anything else (udp multicast, serial, ...) is refused so
#: that a typo cannot silently open an unexpected socket.
_ENDPOINT_RE = re.compile(
    r"^(?:(?P<tcp>tcp|tls|quic)/(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+):(?P<port>\d{1,5})"
    r"|unixsock-stream/(?P<path>/\S+))(?:[?#].*)?$"
)

_PRIORITY = {
    "real_time": zenoh.Priority.REAL_TIME,
    "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
    "interactive_low": zenoh.Priority.INTERACTIVE_LOW,
    "data_high": zenoh.Priority.DATA_HIGH,
    "data": zenoh.Priority.DATA,
}
_CONGESTION = {"block": zenoh.CongestionControl.BLOCK, "drop": zenoh.CongestionControl.DROP}


def check_endpoint(endpoint: str) -> str:
    """Return ``""`` if ``endpoint`` is a usable Zenoh locator, else what was expected."""
    m = _ENDPOINT_RE.match(endpoint)
    if not m:
        return ("an endpoint like 'tcp/127.0.0.1:7447' or 'unixsock-stream/<absolute path>'")
    if m.group("port") is not None and not 0 <= int(m.group("port")) <= 65535:  # TCP/UDP
        return "a port in [0, 65535]"
    return ""


def priority_of(name: str) -> zenoh.Priority:
    """Zenoh priority for a ``zenoh.priority`` config value."""
    return _PRIORITY[name]


def congestion_of(name: str) -> zenoh.CongestionControl:
    """Zenoh congestion control for a ``zenoh.congestion_control`` config value."""
    return _CONGESTION[name]


@dataclasses.dataclass(frozen=True)
class Endpoints:
    """What one process listens on and connects to."""

    listen: tuple[str, ...]
    connect: tuple[str, ...]


def endpoints_for(zc: Any, hub: bool, listen: Sequence[str] | None = None,
                  connect: Sequence[str] | None = None) -> Endpoints:
    """Endpoints of a process: the hub (simulator) listens on ``zc.listen``; the others listen
    on ``zc.peer_listen`` and connect to ``zc.listen + zc.connect``. ``listen``/``connect``
    (command-line overrides, validated) replace the respective list."""
    if hub:
        ep = Endpoints(tuple(zc.listen), tuple(zc.connect))
    else:
        ep = Endpoints(tuple(zc.peer_listen), tuple(zc.listen) + tuple(zc.connect))
    if listen:
        ep = Endpoints(_checked("--zenoh-listen", listen), ep.connect)
    if connect:
        ep = Endpoints(ep.listen, _checked("--zenoh-connect", connect))
    if not ep.listen and not ep.connect:
        raise UsageError("--zenoh-listen none needs at least one --zenoh-connect endpoint")
    return ep


def zenoh_config(zc: Any, ep: Endpoints, mode: str | None = None) -> zenoh.Config:
    """Build a :class:`zenoh.Config` from a validated :class:`~lau_platform.params.ZenohConfig`.

    ``mode="client"`` is only used by the one-shot tools (telemetry, move)."""
    conf = zenoh.Config()
    try:
        conf.insert_json5("mode", json.dumps(mode or zc.mode))
        conf.insert_json5("listen/endpoints", json.dumps(list(ep.listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(ep.connect)))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(zc.multicast_scouting)))
        # Gossip only passes on locators the peers themselves listen on (configured above).
        conf.insert_json5("scouting/gossip/enabled", json.dumps(bool(zc.gossip)))
        conf.insert_json5("transport/link/tx/lease", json.dumps(int(zc.lease_ms)))
        conf.insert_json5("transport/link/tx/keep_alive", json.dumps(int(zc.keep_alive)))
        # Low-latency transport: one priority lane, no batching; every peer must agree
        # (all read the same [zenoh] table). Measured effect in docs/protocol.md.
        conf.insert_json5("transport/unicast/lowlatency", json.dumps(bool(zc.lowlatency)))
        conf.insert_json5("transport/unicast/qos/enabled", json.dumps(not zc.lowlatency))
        # A peer that is not up yet is retried instead of failing the whole program.
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/exit_on_failure", "false")
        conf.insert_json5("listen/exit_on_failure", "true")
    except zenoh.ZError as exc:
        raise TransportError(f"invalid Zenoh configuration: {exc}") from exc
    return conf


def open_session(zc: Any, ep: Endpoints, mode: str | None = None) -> zenoh.Session:
    """Open a Zenoh session; a failure (e.g. port in use) becomes one-line TransportError."""
    try:
        return zenoh.open(zenoh_config(zc, ep, mode))
    except zenoh.ZError as exc:
        eps = ", ".join(ep.listen) or "(none)"
        raise TransportError(f"cannot open Zenoh session listening on {eps}: {exc}") from exc


class ZenohSession:
    """Context manager owning one Zenoh session; closes it on exit, whatever happened."""

    def __init__(self, zc: Any, ep: Endpoints) -> None:
        self.zc = zc
        self.ep = ep
        self.session: zenoh.Session | None = None

    def __enter__(self) -> zenoh.Session:
        self.session = open_session(self.zc, self.ep)
        return self.session

    def __exit__(self, *_exc: object) -> None:
        if self.session is not None and not self.session.is_closed():
            self.session.close()
        self.session = None


def add_endpoint_args(parser: argparse.ArgumentParser) -> None:
    """Add ``--zenoh-listen`` / ``--zenoh-connect`` (repeatable) to a program's parser."""
    parser.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT",
                        help="listen on ENDPOINT instead of the config's zenoh.listen "
                             "(repeatable; 'none' for no listener)")
    parser.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                        help="connect to ENDPOINT instead of the config's zenoh.connect "
                             "(repeatable)")


def _checked(flag: str, endpoints: Sequence[str]) -> tuple[str, ...]:
    if list(endpoints) == ["none"]:
        return ()
    for ep in endpoints:
        reason = check_endpoint(ep)
        if reason:
            raise UsageError(f"{flag}: expected {reason}, got {ep!r}")
    return tuple(endpoints)
