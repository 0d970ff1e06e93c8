"""Zenoh sessions built from the validated ``[zenoh]`` config table and a process's security.

Open mode (``--open``, loopback only): peer mode, multicast scouting off, explicit
listen/connect endpoints, every process a peer. Secured (docs/security.md,
:mod:`lau_platform.transport.security`): the simulator is the hub, a peer that authenticates
every session by user and password and enforces the access-control table; every other process
is a Zenoh *client* of the hub, listening on nothing. A short transport lease drops a frozen
peer within about a second (``lease_ms``; killed processes are seen at once because their
TCP/unix socket closes). Every program accepts ``--zenoh-listen ENDPOINT`` /
``--zenoh-connect ENDPOINT`` overrides and ``--credentials DIR`` / ``--open`` (the programs'
arguments, :mod:`lau_platform.programs`; checked here: :func:`check_endpoint_args`).

Opening a session never blocks a program beyond what it asked: the open runs on a helper
thread while the caller waits for it, its ``stop`` event or Ctrl-C (a client session retries
its connection until the hub is up: ``connect_timeout_s`` bounds that).

Sessions must be closed explicitly (:class:`ZenohSession` is a context manager): a session left
to the garbage collector at interpreter exit can make shutdown hang.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import re
import threading
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import zenoh

from lau_platform.errors import TransportError, UsageError
from lau_platform.params import check_endpoint
from lau_platform.transport import security as sec
from lau_platform.transport.keys import Keys
from lau_platform.transport.security import OPEN, Security

T = TypeVar("T")
log = logging.getLogger("lau_platform.transport")
#: How often a caller waiting for a session (or a query) looks at its stop flag (s).
_WAIT_POLL_S = 0.05

_PRIORITY = {
    "real_time": zenoh.Priority.REAL_TIME,
    "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
    "interactive_low": zenoh.Priority.INTERACTIVE_LOW,
    "data_high": zenoh.Priority.DATA_HIGH,
    "data": zenoh.Priority.DATA,
}
_CONGESTION = {"block": zenoh.CongestionControl.BLOCK, "drop": zenoh.CongestionControl.DROP}


def priority_of(name: str) -> zenoh.Priority:
    """Zenoh priority for a ``zenoh.priority`` config value."""
    return _PRIORITY[name]


def congestion_of(name: str) -> zenoh.CongestionControl:
    """Zenoh congestion control for a ``zenoh.congestion_control`` config value."""
    return _CONGESTION[name]


class SessionStopped(TransportError):
    """A stop signal ended the wait for a session or a reply."""


@dataclasses.dataclass(frozen=True)
class Endpoints:
    """What one process listens on and connects to."""

    listen: tuple[str, ...]
    connect: tuple[str, ...]


def endpoints_for(zc: Any, hub: bool, listen: Sequence[str] | None = None,
                  connect: Sequence[str] | None = None, *,
                  security: Security = OPEN) -> Endpoints:
    """Endpoints of a process: the hub (simulator) listens on ``zc.listen``; in the open mode
    the others listen on ``zc.peer_listen`` and connect to ``zc.listen + zc.connect``, secured
    they only connect (clients of the hub). ``listen``/``connect`` (command-line overrides,
    validated) replace the respective list."""
    client = not hub and not security.is_open
    if hub:
        ep = Endpoints(tuple(zc.listen), tuple(zc.connect))
    else:
        ep = Endpoints(() if client else tuple(zc.peer_listen),
                       tuple(zc.listen) + tuple(zc.connect))
    if listen:
        ep = Endpoints(_checked("--zenoh-listen", listen), ep.connect)
        if client and ep.listen:
            raise UsageError("--zenoh-listen: expected none for a secured agent, coordinator "
                             f"or client (a Zenoh client of the hub), got {list(ep.listen)}")
    if connect:
        ep = Endpoints(ep.listen, _checked("--zenoh-connect", connect))
    if not ep.listen and not ep.connect:
        raise UsageError("--zenoh-listen none needs at least one --zenoh-connect endpoint")
    return ep


def zenoh_config(zc: Any, ep: Endpoints, mode: str | None = None,
                 security: Security = OPEN, connect_timeout_s: float | None = None,
                 hub_keys: Keys | None = None) -> zenoh.Config:
    """Build a :class:`zenoh.Config` from a validated :class:`~lau_platform.params.ZenohConfig`
    and a process's security (module doc). ``mode="client"`` is used by the one-shot tools
    (telemetry, move) and by every secured process but the hub; ``connect_timeout_s`` makes
    opening fail after that long without a connection (default: retry until stopped). The hub
    (``hub_keys``: its platform's keys) passes on at most ``zc.telemetry_client_rate_hz``
    telemetry queries per second from each session linked to it (Zenoh's downsampling, per
    link: a query storm from one client never reaches the processes)."""
    if not security.is_open and security.acl is None:
        mode = "client"
    conf = zenoh.Config()
    try:
        _insert(conf, {
            "mode": mode or zc.mode,
            "listen/endpoints": list(ep.listen),
            "connect/endpoints": list(ep.connect),
            "scouting/multicast/enabled": bool(zc.multicast_scouting),
            # Gossip only passes on locators the peers themselves listen on (configured above);
            # secured, nobody but the hub listens, and the hub never dials anyone it learnt of.
            "scouting/gossip/enabled": bool(zc.gossip) and security.is_open,
            # Two peers that learn of each other at once would both dial ("always"), and the
            # crossing links can both be dropped as duplicates: the pair then never links
            # (seen as a peer mesh that hangs at start-up about once in ten). Only the peer
            # with the greater Zenoh id dials another peer; the hub is dialled as configured.
            "scouting/gossip/autoconnect_strategy": {
                "peer": {"to_router": "always", "to_peer": "greater-zid"}},
            "transport/link/tx/lease": int(zc.lease_ms),
            "transport/link/tx/keep_alive": int(zc.keep_alive),
            # Low-latency transport: one priority lane, no batching; every peer must agree
            # (all read the same [zenoh] table). Measured effect in docs/protocol.md.
            "transport/unicast/lowlatency": bool(zc.lowlatency),
            "transport/unicast/qos/enabled": not zc.lowlatency,
            # Without a timeout a peer that is not up yet is retried instead of failing the
            # whole program (and a client's open waits for it: see open_session).
            "connect/timeout_ms": -1 if connect_timeout_s is None else
            max(1, round(connect_timeout_s * 1e3)),
            "connect/exit_on_failure": connect_timeout_s is not None,
            "listen/exit_on_failure": True,
        })
        if hub_keys is not None:
            _insert(conf, {"downsampling": [{
                "id": "telemetry-per-client", "flows": ["ingress"], "messages": ["query"],
                "rules": [{"key_expr": hub_keys.all_telemetry,
                           "freq": float(zc.telemetry_client_rate_hz)}]}]})
    except zenoh.ZError as exc:
        raise TransportError(f"invalid Zenoh configuration: {exc}") from exc
    try:
        _insert(conf, _security_settings(security, ep))
    except zenoh.ZError:
        # Zenoh's message could quote a password: say where, not what
        raise TransportError("invalid Zenoh security settings (credential files of "
                             f"{security.identity.directory if security.identity else '-'})"
                             ) from None
    return conf


def _insert(conf: zenoh.Config, items: dict[str, Any]) -> None:
    for path, value in items.items():
        conf.insert_json5(path, json.dumps(value))


def _security_settings(security: Security, ep: Endpoints) -> dict[str, Any]:
    """Zenoh settings of a secured session: user/password, and for the hub the user
    dictionary, the ACL and its TLS certificate; for a client the CA that checks the hub."""
    me = security.identity
    if me is None:
        return {}
    out: dict[str, Any] = {"transport/auth/usrpwd/user": me.user,
                           "transport/auth/usrpwd/password": me.password}
    tls_listen = any(e.startswith(("tls/", "quic/")) for e in ep.listen)
    tls_connect = any(e.startswith(("tls/", "quic/")) for e in ep.connect)
    if security.acl is not None:
        out["transport/auth/usrpwd/dictionary_file"] = str(me.file(sec.DICTIONARY_FILE))
        out["access_control"] = dict(security.acl)
        cert, key = me.file(sec.HUB_CERT_FILE), me.file(sec.HUB_KEY_FILE)
        if tls_listen and (cert is None or key is None):
            raise UsageError(f"--credentials: a tls/ listen endpoint needs {sec.HUB_CERT_FILE}"
                             f" and {sec.HUB_KEY_FILE} in {me.directory} (credentials "
                             "--tls-host HOST), found none")
        if cert is not None and key is not None:
            out["transport/link/tls/listen_certificate"] = str(cert)
            out["transport/link/tls/listen_private_key"] = str(key)
    ca = me.file(sec.CA_FILE)
    if tls_connect and ca is None:
        raise UsageError(f"--credentials: a tls/ endpoint needs {sec.CA_FILE} in "
                         f"{me.directory} (credentials --tls-host HOST), found none")
    if ca is not None:
        out["transport/link/tls/root_ca_certificate"] = str(ca)
    return out


def open_session(zc: Any, ep: Endpoints, mode: str | None = None, security: Security = OPEN,
                 *, connect_timeout_s: float | None = None, stop: threading.Event | None = None,
                 hub_keys: Keys | None = None) -> zenoh.Session:
    """Open a Zenoh session (module doc); a failure (port in use, no hub within
    ``connect_timeout_s``, refused credentials) becomes a one-line TransportError, and
    ``stop`` or Ctrl-C ends the wait."""
    sec.check_endpoints(security, (*ep.listen, *ep.connect))
    conf = zenoh_config(zc, ep, mode, security, connect_timeout_s, hub_keys)
    box: dict[str, Any] = {}
    lock = threading.Lock()

    def work() -> None:
        try:
            session = zenoh.open(conf)
        except zenoh.ZError as exc:
            box["error"] = exc
            return
        with lock:
            if box.get("cancelled"):   # the caller gave up: nobody else will close it
                session.close()
            else:
                box["session"] = session

    log.info("waiting for the Zenoh session (listen %s, connect %s)",
             ", ".join(ep.listen) or "-", ", ".join(ep.connect) or "-")
    thread = threading.Thread(target=work, name="zenoh-open", daemon=True)
    thread.start()
    try:
        while thread.is_alive():
            thread.join(_WAIT_POLL_S)
            if stop is not None and stop.is_set() and thread.is_alive():
                raise SessionStopped("stopped while opening the Zenoh session")
    except BaseException:
        with lock:
            box["cancelled"] = True
            leftover = box.pop("session", None)
        if leftover is not None:
            leftover.close()
        raise
    if "error" in box:
        eps = ", ".join(ep.listen) or "(none)"
        if ep.listen:
            raise TransportError(f"cannot open Zenoh session listening on {eps}: "
                                 f"{_first_line(box['error'])}")
        raise TransportError(f"no Zenoh session to {', '.join(ep.connect)}"
                             f"{_refusal_hint(security)}: {_first_line(box['error'])}")
    return box["session"]


#: Where in Zenoh's sources an error was raised: of no use to a user.
_SOURCE_RE = re.compile(r"\s+at \S+\.rs:\d+\.?")


def _first_line(exc: Exception) -> str:
    text = str(exc).strip()
    return _SOURCE_RE.sub("", text.splitlines()[0]) if text else type(exc).__name__


def _refusal_hint(security: Security) -> str:
    if security.is_open:
        return " (nothing listening, or the hub wants credentials: --credentials DIR)"
    return " (nothing listening, or the hub refused this credential)"


def open_client_session(zc: Any, security: Security, *, timeout_s: float,
                        connect: Sequence[str] | None = None,
                        listen: Sequence[str] | None = None) -> zenoh.Session:
    """A one-shot client's session (``telemetry``, ``move``, :mod:`lau_platform.client`).

    A Zenoh *client* session to the simulator's endpoint (``zc.listen`` + ``zc.connect``, or
    ``connect``): the hub forwards for its clients, so the first query already reaches every
    process. ``security``: the operator's,
    :func:`~lau_platform.transport.security.client_security`. Fails with a one-line
    TransportError after ``timeout_s`` if nothing accepts the session; Ctrl-C ends the wait.
    With ``listen`` (open mode only) it is a peer that also listens there."""
    ep = client_endpoints(zc, security, connect=connect, listen=listen)
    return open_session(zc, ep, mode=None if ep.listen else "client", security=security,
                        connect_timeout_s=timeout_s)


def client_endpoints(zc: Any, security: Security, *, connect: Sequence[str] | None = None,
                     listen: Sequence[str] | None = None) -> Endpoints:
    """The endpoints of a one-shot client (:func:`open_client_session`)."""
    return endpoints_for(zc, hub=False, listen=listen or ["none"], connect=connect,
                         security=security)


def interruptible(fn: Callable[[], T], stop: threading.Event | None = None) -> T:
    """``fn()`` on a helper thread while this thread waits (so Ctrl-C and ``stop`` are seen at
    once); its result, or its exception re-raised. ``fn`` must end by itself (a query with a
    timeout): on Ctrl-C it is left to finish alone."""
    box: dict[str, Any] = {}

    def work() -> None:
        try:
            box["value"] = fn()
        except BaseException as exc:   # handed to the caller below
            box["error"] = exc

    thread = threading.Thread(target=work, name="zenoh-wait", daemon=True)
    thread.start()
    while thread.is_alive():
        thread.join(_WAIT_POLL_S)
        if stop is not None and stop.is_set() and thread.is_alive():
            raise SessionStopped("stopped while waiting for a reply")
    if "error" in box:
        raise box["error"]
    return box["value"]


class ZenohSession:
    """Context manager owning one Zenoh session; closes it on exit, whatever happened."""

    def __init__(self, zc: Any, ep: Endpoints, security: Security = OPEN, *,
                 stop: threading.Event | None = None, hub_keys: Keys | None = None) -> None:
        self.zc = zc
        self.ep = ep
        self.security = security
        self.stop = stop
        self.hub_keys = hub_keys
        self.session: zenoh.Session | None = None

    def __enter__(self) -> zenoh.Session:
        self.session = open_session(self.zc, self.ep, security=self.security, stop=self.stop,
                                    hub_keys=self.hub_keys)
        return self.session

    def __exit__(self, *_exc: object) -> None:
        if self.session is not None and not self.session.is_closed():
            self.session.close()
        self.session = None


def check_endpoint_args(listen: Sequence[str] | None, connect: Sequence[str] | None) -> None:
    """Validate ``--zenoh-listen`` / ``--zenoh-connect`` first, before anything else is
    looked at (UsageError naming the flag)."""
    _checked("--zenoh-listen", listen or ())
    _checked("--zenoh-connect", connect or ())


def _checked(flag: str, endpoints: Sequence[str]) -> tuple[str, ...]:
    if list(endpoints) == ["none"]:
        return ()
    for ep in endpoints:
        reason = check_endpoint(ep)
        if reason:
            raise UsageError(f"{flag}: expected {reason}, got {ep!r}")
    return tuple(endpoints)
