"""What every Zenoh process of the runtime has: telemetry, liveliness, peer watch, counters.

A :class:`Node` declares, on an open session,

* a liveliness token ``lau/<platform>/proc/<role>/<id>/alive`` held for as long as it runs;
* a telemetry queryable ``lau/<platform>/proc/<role>/<id>/telemetry`` answering JSON with role,
  id, tick, simulated time, state, counters (received, rejected, deadline misses) and peers;
* a liveliness subscriber on every process of the platform, so that a lost peer (killed: seen
  within milliseconds; frozen: when its lease expires) is logged and shown in telemetry.

Telemetry answers are cheap whatever the load: the encoded reply is reused for
``zenoh.telemetry_cache_ms`` (a query whose payload is :data:`FRESH` gets a new one: the
simulator's own questions at the end of a run), and the simulator passes on a bounded rate
of telemetry queries from each client (:func:`~lau_platform.transport.session.zenoh_config`).
Measured effect of a query storm: docs/performance.md.

Zenoh callbacks here only enqueue (:class:`queue.SimpleQueue.put`); a service thread answers
queries and books liveliness changes, and the owner's main loop does the real work. Calling
back into the session or blocking inside a callback can stall Zenoh's own threads.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Protocol

import zenoh

from lau_platform.errors import FrameError
from lau_platform.params import ZenohConfig
from lau_platform.transport import codec
from lau_platform.transport.keys import Keys

log = logging.getLogger("lau_platform.transport")

#: How often a waiting loop (service thread, main loops, peer waits) looks at its stop flag
#: when nothing arrives (s).
POLL_S = 0.1
#: How often a wait for matching peers looks again between matching-listener events (s).
MATCH_POLL_S = 0.05
#: A repeated warning is logged its first LOG_FIRST times, then every LOG_EVERY-th time (a
#: lost peer must not flood the log at the tick rate).
LOG_FIRST = 10
LOG_EVERY = 1000


def worth_logging(n: int) -> bool:
    """Whether the ``n``-th (1-based) occurrence of a repeated warning is logged."""
    return n <= LOG_FIRST or n % LOG_EVERY == 0


@dataclass
class Counters:
    """Message counters reported in telemetry."""

    received: int = 0
    rejected: int = 0
    deadline_misses: int = 0
    published: int = 0
    rejected_by_reason: dict[str, int] = field(default_factory=dict)
    last_rejection: str = ""

    def reject(self, kind: str, reason: str) -> None:
        self.rejected += 1
        self.rejected_by_reason[kind] = self.rejected_by_reason.get(kind, 0) + 1
        self.last_rejection = reason

    def as_dict(self) -> dict[str, Any]:
        return {
            "received": self.received, "rejected": self.rejected,
            "deadline_misses": self.deadline_misses, "published": self.published,
            "rejected_by_kind": dict(self.rejected_by_reason),
            "last_rejection": self.last_rejection,
        }


#: Payload of a telemetry query that wants a new answer, not the cached one.
FRESH = b"fresh"
class Declared(Protocol):
    """A Zenoh entity (publisher, subscriber, queryable, querier, token, listener)."""

    def undeclare(self) -> Any: ...


def undeclare_all(entities: Iterable[Declared | None]) -> None:
    """Undeclare each entity (None: skipped); a closed session has nothing left to undeclare."""
    for ent in entities:
        if ent is None:
            continue
        with contextlib.suppress(zenoh.ZError):
            ent.undeclare()


def matched(entity: zenoh.Publisher | zenoh.Querier) -> bool:
    """Whether a publisher or querier has a matching peer.

    ``matching_status`` is a ``MatchingStatus`` object, always truthy (the zenoh stubs call
    it a bool): its ``matching`` field is the answer.
    """
    status: Any = entity.matching_status
    return bool(status.matching)


def direct_callback(fn: Callable[[Any], Any]) -> zenoh.handlers.Callback:
    """A Zenoh callback run on Zenoh's receiving thread (no extra thread hop).

    Only ever pass something that enqueues: measured in docs/protocol.md, it saves ~80 us of the
    ~280 us round trip against the default (indirect) callback thread.
    """
    return zenoh.handlers.Callback(fn, indirect=False)


class Node:
    """Telemetry, liveliness and peer monitoring of one runtime process (see module doc)."""

    def __init__(self, session: zenoh.Session, keys: Keys, role: str, ident: str, *,
                 ts_s: float, zc: Any = None) -> None:
        self.session = session
        self.keys = keys
        self.role = role
        self.ident = ident
        self.ts_s = ts_s
        self.tick = 0
        self.state = "starting"
        self.counters = Counters()
        self.started_wall = time.time()
        self.peers: dict[str, str] = {}          # "role/id" -> "alive" | "lost"
        self._peer_cond = threading.Condition()
        self._svc: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._closed = False
        self.telemetry_answered = 0
        self.telemetry_built = 0
        self._telemetry_cache_s = (zc if zc is not None else ZenohConfig()).telemetry_cache_ms \
            * 1e-3
        self._telemetry_reply: tuple[float, bytes] | None = None   # (monotonic time, JSON)
        self._token: zenoh.LivelinessToken | None = None
        self._queryable = session.declare_queryable(
            keys.telemetry(role, ident), direct_callback(self._enqueue_query))
        self._alive_sub = session.liveliness().declare_subscriber(
            keys.all_alive, zenoh.handlers.Callback(self._enqueue_alive), history=True)
        self._thread = threading.Thread(target=self._service, name=f"{role}-{ident}-svc",
                                        daemon=True)
        self._thread.start()

    def announce_when_matched(self, entities: list[Any], stop: threading.Event) -> bool:
        """Declare the liveliness token once every publisher/querier in ``entities`` has a
        matching peer (:func:`matched`). Peers link up through gossip, so a process that talks
        to other non-hub peers (coordinator <-> agents) must not look ready before those links
        exist.
        Returns False if ``stop`` was set first."""
        changed = threading.Event()
        listeners = [e.declare_matching_listener(zenoh.handlers.Callback(
            lambda _s: changed.set())) for e in entities]
        try:
            while not stop.is_set():
                if all(matched(e) for e in entities):
                    self.announce()
                    return True
                changed.wait(MATCH_POLL_S)
                changed.clear()
            return False
        finally:
            undeclare_all(listeners)

    def announce(self) -> None:
        """Declare the liveliness token: call it last, once everything the process offers is
        declared, so that a peer that sees the token can use all of it."""
        self._token = self.session.liveliness().declare_token(
            self.keys.alive(self.role, self.ident))

    # --- callbacks: enqueue only ------------------------------------------------------------
    def _enqueue_query(self, query: zenoh.Query) -> None:
        self._svc.put(("query", query))

    def _enqueue_alive(self, sample: zenoh.Sample) -> None:
        self._svc.put(("alive", (str(sample.key_expr), sample.kind)))

    # --- service thread ---------------------------------------------------------------------
    def _service(self) -> None:
        while not self._stop.is_set():
            try:
                kind, item = self._svc.get(timeout=POLL_S)
            except queue.Empty:
                continue
            try:
                if kind == "query":
                    self._answer(item)
                else:
                    self._book_alive(*item)
            except Exception:  # a service hiccup must never take the process down
                log.exception("%s/%s: service thread error", self.role, self.ident)

    def _answer(self, query: zenoh.Query) -> None:
        # `with query:` finalises the query as soon as it is answered; without it the querier
        # waits for its full timeout (docs/protocol.md, pitfall 1).
        now = time.monotonic()
        with query:
            cached = self._telemetry_reply
            if (cached is None or now - cached[0] > self._telemetry_cache_s
                    or (query.payload is not None and query.payload.to_bytes() == FRESH)):
                cached = (now, codec.encode_json(self.telemetry()))
                self._telemetry_reply = cached
                self.telemetry_built += 1
            query.reply(self.keys.telemetry(self.role, self.ident), cached[1],
                        encoding=codec.ENCODING_JSON)
        self.telemetry_answered += 1

    def _book_alive(self, key: str, kind: zenoh.SampleKind) -> None:
        parsed = self.keys.parse_alive(key)
        if parsed is None or parsed == (self.role, self.ident):
            return
        name = "/".join(parsed)
        with self._peer_cond:
            if kind == zenoh.SampleKind.PUT:
                if self.peers.get(name) == "lost":
                    log.warning("%s/%s: peer %s is back", self.role, self.ident, name)
                self.peers[name] = "alive"
            else:
                self.peers[name] = "lost"
                log.warning("%s/%s: lost peer %s (liveliness token gone)", self.role,
                            self.ident, name)
            self._peer_cond.notify_all()

    # --- API for the owner ------------------------------------------------------------------
    def peer_alive(self, role: str, ident: str) -> bool:
        with self._peer_cond:
            return self.peers.get(f"{role}/{ident}") == "alive"

    def wait_peers(self, names: list[str], timeout_s: float,
                   stop: threading.Event | None = None) -> list[str]:
        """Wait until every ``role/id`` in ``names`` is alive; returns those still missing."""
        deadline = time.monotonic() + timeout_s
        with self._peer_cond:
            while True:
                missing = [n for n in names if self.peers.get(n) != "alive"]
                left = deadline - time.monotonic()
                if not missing or left <= 0 or (stop is not None and stop.is_set()):
                    return missing
                self._peer_cond.wait(min(left, POLL_S))

    def extra_telemetry(self) -> dict[str, Any]:
        """Role-specific telemetry fields (override)."""
        return {}

    def telemetry(self) -> dict[str, Any]:
        with self._peer_cond:
            peers = dict(self.peers)
            lost = [n for n, s in peers.items() if s == "lost"]
        return {
            "role": self.role,
            "id": self.ident,
            "platform": self.keys.platform,
            "pid": os.getpid(),
            "tick": self.tick,
            "sim_time_s": self.tick * self.ts_s,
            "state": self.state,
            "counters": self.counters.as_dict(),
            "peers": peers,
            "lost_peers": lost,
            "uptime_s": round(time.time() - self.started_wall, 3),  # ms resolution
            "telemetry_queries": {"answered": self.telemetry_answered,
                                  "built": self.telemetry_built},
            **self.extra_telemetry(),
        }

    def reject(self, kind: str, exc: FrameError | str) -> None:
        """Count and log (rate-limited) a rejected message."""
        reason = str(exc)
        self.counters.reject(kind, reason)
        n = self.counters.rejected
        if worth_logging(n):
            log.warning("%s/%s: rejected %s message #%d: %s", self.role, self.ident, kind, n,
                        reason)

    def close(self) -> None:
        """Undeclare everything this node declared (the session stays open)."""
        if self._closed:
            return
        self._closed = True
        self.state = "stopped"
        self._stop.set()
        self._thread.join(timeout=2.0)
        undeclare_all((self._token, self._alive_sub, self._queryable))
