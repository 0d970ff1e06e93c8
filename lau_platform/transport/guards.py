"""What every runtime process does to survive its input: bounded inboxes, guarded handlers and
the signal-log access rule (docs/protocol.md, untrusted frames).

* :class:`Inbox`: the queue between the Zenoh callbacks and a process's main loop holds at
  most :data:`INBOX_LIMIT` items; beyond that an arriving frame is dropped and counted (a
  flood costs frames, never memory) and an arriving query is refused at once. Before that, a
  callback may drop a frame whose tick its receiver cannot use (:func:`frame_tick`, a peek
  at the header), so a flood of wrong ticks never reaches the main loop; the main loop
  checks every frame it gets in full.
* :func:`guarded`: a handler that raises anything not foreseen is logged and counted as a
  rejected message; no input ends a process.
* :class:`LogAccess`: a signal log that records a run is started and fetched only by the run's
  simulator, which names a per-run token in its start request and repeats it in every later
  request; other requests are refused while the run records.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import re
from collections.abc import Callable
from typing import Any

import zenoh

from lau_platform.errors import FrameError
from lau_platform.transport import codec

log = logging.getLogger("lau_platform.transport")

#: Items a main loop's inbox holds: about a second of a unit's 10 kHz frames, a few MB.
INBOX_LIMIT = 10000
#: Largest signal-log request accepted (bytes): a request is a few short keys.
MAX_LOG_REQUEST_BYTES = 1024
#: A run token: 16 to 128 characters of A-Z a-z 0-9 _ -.
TOKEN_RE = re.compile(r"^[A-Za-z0-9_\-]{16,128}$")


def frame_tick(data: bytes) -> int:
    """The tick field of a binary frame's header (codec layout); -1 if there is none or the
    payload is longer than any per-tick frame (:data:`MAX_FRAME_BYTES`)."""
    if not codec.HEADER_SIZE <= len(data) <= MAX_FRAME_BYTES:
        return -1
    return int.from_bytes(data[TICK_OFFSET:TICK_OFFSET + 8], "little")


#: Offset of the tick in a frame header (docs/protocol.md: magic, version, kind, unit id).
TICK_OFFSET = 12
#: Longest per-tick frame (bytes): SENSOR of the largest platform (888 B); ESTIMATE (188 B),
#: POSE, REPORT and FORCE are shorter.
MAX_FRAME_BYTES = max(256, codec.SENSOR_MAX_BYTES)


class Inbox:
    """A main loop's bounded queue (module doc)."""

    __slots__ = ("_q", "dropped", "limit")

    def __init__(self, limit: int = INBOX_LIMIT) -> None:
        self._q: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self.limit = limit
        self.dropped = 0

    def put(self, item: Any) -> None:
        if self._q.qsize() < self.limit:
            self._q.put(item)
            return
        self.dropped += 1
        for part in item if isinstance(item, tuple) else (item,):
            if isinstance(part, zenoh.Query):
                refuse(part, "busy: the process's inbox is full")

    def get(self, timeout: float) -> Any:
        """The next item; :class:`queue.Empty` after ``timeout`` seconds."""
        return self._q.get(timeout=timeout)

    def get_nowait(self) -> Any:
        """The next item; :class:`queue.Empty` if there is none."""
        return self._q.get(block=False)

    def qsize(self) -> int:
        return self._q.qsize()


def refuse(query: zenoh.Query, reason: str, **extra: Any) -> None:
    """Finish ``query`` with a JSON error reply ``{"ok": false, "error": reason}``."""
    with contextlib.suppress(zenoh.ZError, RuntimeError), query:
        query.reply_err(codec.encode_json({"ok": False, "error": reason, **extra}),
                        encoding=codec.ENCODING_JSON)


def guarded(reject: Callable[[str, str], None], kind: str, fn: Callable[[Any], None],
            item: Any) -> None:
    """``fn(item)``; anything it raises is logged, counted as a rejected ``kind`` message and,
    for a query not answered yet, answered with an error (module doc)."""
    try:
        fn(item)
    except Exception as exc:   # the process must survive any input: count it, go on
        # one line, no traceback: a message must not be able to flood the log either
        log.error("%s message broke its handler: %s: %s", kind, type(exc).__name__,
                  str(exc)[:200])
        reject(kind, f"internal error handling a {kind} message: {type(exc).__name__}")
        if isinstance(item, zenoh.Query):
            refuse(item, f"internal error: {type(exc).__name__}")


def log_request(query: zenoh.Query) -> dict[str, Any]:
    """The JSON object of a signal-log request; FrameError if it is too large or malformed."""
    payload = query.payload.to_bytes() if query.payload else None
    if payload is not None and len(payload) > MAX_LOG_REQUEST_BYTES:
        raise FrameError(f"signal-log request: expected at most {MAX_LOG_REQUEST_BYTES} bytes, "
                         f"got {len(payload)}")
    try:
        return codec.decode_json_object(payload, "signal-log request")
    except RecursionError as exc:
        raise FrameError("signal-log request: expected a flat JSON object, got one nested "
                         "too deep") from exc


class LogAccess:
    """Who may start and fetch a signal log (module doc)."""

    __slots__ = ("token",)

    def __init__(self) -> None:
        self.token: str | None = None      # the token of the run that started the log

    def admit(self, req: dict[str, Any], recording: bool) -> None:
        """Check a request's token (FrameError naming the rule if refused); a start that is
        admitted makes its token the log's."""
        token = req.get("token")
        if not isinstance(token, str) or not TOKEN_RE.match(token):
            raise FrameError("signal-log request: expected a run token (16-128 characters of "
                             f"A-Z a-z 0-9 _ -), got {str(token)[:40]!r}")
        if req.get("op") == "start":
            if recording and token != self.token:
                raise FrameError("signal-log start: a run is recording; only its simulator "
                                 "(with the run's token) may restart the log")
            self.token = token
        elif token != self.token:
            raise FrameError("signal-log request: expected the token of the run that started "
                             "the log, got another one")
