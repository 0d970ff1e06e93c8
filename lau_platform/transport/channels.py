"""Frame streams that a process's main loop reads straight from Zenoh: no Python on Zenoh's
threads for the per-tick frames.

Why (measured, docs/performance.md): a frame handed to a Python callback makes Zenoh's
receiving thread take the GIL and run Python, and the main loop then needs a second wake-up
(the callback's queue, then the GIL again); in the lockstep round trip that cost about 40 µs
of CPU per message on each side on this machine. Here the samples of a key go into Zenoh's own
FIFO channel (Rust: no GIL taken on Zenoh's thread) and the main loop blocks in the channel's
``recv`` with the GIL released: one wake-up per message.

:class:`Channels`, one per process, owns the process's frame subscribers (one FIFO channel
each) and a keeper thread that adds what Zenoh's channels lack:

* a deadline for every wait. A channel's ``recv`` has no timeout, so at the deadline the keeper
  puts a DELETE sample on the channel's key that only the process's own Zenoh session
  receives (``Locality.SESSION_LOCAL``), and :meth:`Channels.wake` does the same for the main loop's
  other events (requests, liveliness, frames that still arrive by callback). A DELETE on these
  keys only ever means "look again": no frame is one, and no grant of the access-control table
  lets a peer send one;
* a bound that never stalls Zenoh for long. A full FIFO channel blocks Zenoh's receiving
  thread of that link (and, behind it, the sender's puts and every other message on that
  link); so a stream that the main loop has not read for :data:`KEEPER_S` (it waits on another
  one, answers a request, or hangs) is moved by the keeper into the stream's bounded overflow
  queue (:data:`~guards.INBOX_LIMIT` frames, beyond that dropped and counted in
  :attr:`Channels.dropped`), and a main loop waiting on another stream is woken to read it.
  Once the keeper finds a channel full (a flood), it drains every stream the main loop is not
  reading at that moment every :data:`FLOOD_S` until a round finds every channel below its
  capacity: a flood then stalls Zenoh's thread for 1 ms at a time, not 20.
  The main loop reads a stream's overflow queue first. Every frame is seen in arrival order or
  counted as dropped, as with the callback inbox (:mod:`lau_platform.transport.guards`).

Only the main loop calls :meth:`~Channels.wait`, :meth:`~Channels.take` and
:meth:`~Channels.close`; :meth:`~Channels.wake` may be called from any thread.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any

import zenoh

from lau_platform.transport.guards import INBOX_LIMIT
from lau_platform.transport.node import log, undeclare_all

#: Samples a stream's Zenoh channel holds before Zenoh's receiving thread waits for room
#: (until the main loop or the keeper reads them). The lockstep has at most two frames of a
#: stream outstanding, and a sample in a channel pins its whole receive buffer (up to 64 kB;
#: with 256 per stream a flood of reports grew the coordinator by 27 MB), so it is small.
CHANNEL_CAPACITY = 16
#: The main loop away from its channels for this long (s): the keeper empties them into the
#: overflow queues, and it looks at least this often (module doc).
KEEPER_S = 0.02
#: In a flood (module doc) the keeper looks this often (s): a full channel then stalls
#: Zenoh's receiving thread for at most this long.
FLOOD_S = 0.001

_DELETE = zenoh.SampleKind.DELETE


class Channels:
    """The frame streams of one process (module doc). ``streams`` maps a stream's name to its
    key expression; ``pending`` says whether the main loop has other work queued (checked
    before it blocks, so that a :meth:`wake` cannot be missed)."""

    def __init__(self, session: zenoh.Session, streams: Mapping[str, str], *, name: str,
                 pending: Callable[[], bool] = lambda: False,
                 capacity: int = CHANNEL_CAPACITY, overflow_limit: int = INBOX_LIMIT) -> None:
        self._pending = pending
        self._capacity = capacity
        self._overflow_limit = overflow_limit
        self.dropped = 0
        self._subs: dict[str, Any] = {}
        self._wakers: dict[str, zenoh.Publisher] = {}
        self._overflow: dict[str, deque[bytes]] = {}
        # a stream's lock: held by the main loop while it reads the stream, by the keeper
        # while it moves the stream into its overflow queue
        self._locks: dict[str, threading.Lock] = {}
        self._seen: dict[str, float] = {}     # when the main loop last read each stream
        now = time.perf_counter()
        for stream, key in streams.items():
            self._subs[stream] = session.declare_subscriber(
                key, zenoh.handlers.FifoChannel(capacity))
            self._wakers[stream] = session.declare_publisher(
                key, allowed_destination=zenoh.Locality.SESSION_LOCAL)
            self._overflow[stream] = deque()
            self._locks[stream] = threading.Lock()
            self._seen[stream] = now
        self._blocked_on: str | None = None   # the stream the main loop waits on, if any
        self._alarm = threading.Condition(threading.Lock())
        self._at = math.inf                   # the deadline of the current wait
        self._until = -math.inf               # what the keeper sleeps until (-inf: awake)
        # a channel was full at the keeper's last round: a flood, which it drains every
        # FLOOD_S until a round finds every channel below its capacity
        self._flooded = False
        self._closed = False
        # a wake-up and close() never overlap: undeclaring a publisher while another thread
        # is inside its delete() fails ("Already borrowed")
        self._wake_lock = threading.Lock()
        self._wakers_gone = False
        self._keeper = threading.Thread(target=self._keep, name=f"{name}-keeper", daemon=True)
        self._keeper.start()

    # --- main loop ------------------------------------------------------------------------------
    def take(self, stream: str) -> bytes | None:
        """The next frame of ``stream`` if one is there, else None (never waits)."""
        with self._locks[stream]:
            data = self._next(stream)
            self._seen[stream] = time.perf_counter()
        return data

    def wait(self, stream: str, deadline: float) -> bytes | None:
        """The next frame of ``stream``, waiting for it until ``deadline`` (``perf_counter``
        time); None at the deadline, after a :meth:`wake` or with other work pending."""
        with self._locks[stream]:
            data = self._next(stream)
            if data is not None:
                self._seen[stream] = time.perf_counter()
                return data
            # Set before pending() is asked: an event queued after that sees it and wakes us.
            self._blocked_on = stream
            try:
                if self._pending() or time.perf_counter() >= deadline:
                    return None
                self._arm(deadline)
                sample = self._subs[stream].recv()
            finally:
                self._blocked_on = None
                self._seen[stream] = time.perf_counter()
        return None if sample.kind == _DELETE else sample.payload.to_bytes()

    def waiting(self) -> int:
        """The frames that arrived and were not read yet, every stream: taken off Zenoh's
        channels into the overflow queues, in their order."""
        n = 0
        for stream in self._subs:
            with self._locks[stream]:
                self._move(stream)
                n += len(self._overflow[stream])
        return n

    def _next(self, stream: str) -> bytes | None:
        """(stream's lock held) what the overflow queue holds first, then the channel;
        wake-ups skipped."""
        over = self._overflow[stream]
        if over:
            return over.popleft()
        sub = self._subs[stream]
        while (sample := sub.try_recv()) is not None:
            if sample.kind != _DELETE:
                return sample.payload.to_bytes()
        return None

    # --- any thread -----------------------------------------------------------------------------
    def wake(self) -> None:
        """Make the main loop's current :meth:`wait` return None (if it is in one)."""
        with self._wake_lock:
            stream = self._blocked_on
            if stream is not None and not self._wakers_gone:
                # its channel was empty when the wait began: the put finds room
                self._wakers[stream].delete()

    # --- keeper ---------------------------------------------------------------------------------
    def _arm(self, deadline: float) -> None:
        with self._alarm:
            self._at = deadline
            if deadline < self._until:
                self._alarm.notify()

    def _keep(self) -> None:
        # Every wait of the main loop ends only through the keeper (a channel's recv has no
        # timeout): an unexpected error is logged and the keeper goes on, it never ends.
        while not self._closed:
            try:
                self._keep_once()
            except Exception:
                log.exception("%s: channel keeper", self._keeper.name)
                # the round may have taken a deadline without waking its wait: wake it now
                # (a wait woken early looks again and waits anew)
                with contextlib.suppress(Exception):
                    self.wake()
                time.sleep(KEEPER_S)

    def _keep_once(self) -> None:
        """One round of the keeper: sleep until the current wait's deadline or KEEPER_S
        (FLOOD_S in a flood), move the streams the main loop has not read (every stream it is
        not reading at this moment, in a flood), wake the main loop if a deadline passed or
        frames were moved."""
        with self._alarm:
            now = time.perf_counter()
            self._until = min(self._at, now + (FLOOD_S if self._flooded else KEEPER_S))
            if self._until > now:
                self._alarm.wait(self._until - now)
            self._until = -math.inf
            now = time.perf_counter()
            due = self._at <= now
            if due:
                self._at = math.inf
        # A full channel stalls Zenoh's receiving thread, and with it every stream of the link
        # (the one the main loop waits on too): in a flood the keeper therefore drains every
        # stream the main loop does not hold, every FLOOD_S, until the flood has passed.
        moved = full = False
        for stream, lock in self._locks.items():
            if ((self._flooded or now - self._seen[stream] > KEEPER_S)
                    and lock.acquire(blocking=False)):
                try:
                    n = self._move(stream)
                finally:
                    lock.release()
                moved = moved or n > 0
                full = full or n >= self._capacity
        # a flood fills a channel within FLOOD_S; the streams the loop reads do not (at most
        # a few frames per ms), so the keeper leaves the flood mode when the flood has passed
        self._flooded = full
        if due or moved:
            self.wake()

    def _move(self, stream: str) -> int:
        """(stream's lock held) the stream's channel into its overflow queue (module doc);
        how many frames were there."""
        sub, over = self._subs[stream], self._overflow[stream]
        moved = 0
        while (sample := sub.try_recv()) is not None:
            if sample.kind == _DELETE:
                continue
            moved += 1
            if len(over) < self._overflow_limit:
                over.append(sample.payload.to_bytes())
            else:
                self.dropped += 1
        return moved

    def close(self) -> None:
        """Stop the keeper and undeclare the streams (the main loop's thread, after its loop)."""
        if self._closed:
            return
        with self._alarm:
            self._closed = True
            self._alarm.notify()
        self._keeper.join(timeout=2.0)
        # A wake-up still under way may wait for room in a channel that nobody reads any
        # more: make room until it is done.
        while not self._wake_lock.acquire(timeout=0.01):
            for sub in self._subs.values():
                while sub.try_recv() is not None:
                    pass
        try:
            self._wakers_gone = True
        finally:
            self._wake_lock.release()
        undeclare_all((*self._subs.values(), *self._wakers.values()))
