"""Frame faults injected where frames are published: seeded drop, delay, duplication and
reordering per key (``[zenoh.faults]``, docs/faults.md).

These machines have no kernel network emulation, so loss and delay are made above it: a
process wraps the ``put`` of each publisher whose frame kind is listed in
``zenoh.faults.kinds`` (:meth:`FrameFaults.wrap`). Each key has its own random stream,
``child_rng(meta.seed, "faults", <process>, <key>)``, so the faults a key's frames get depend
only on the seed and on how many frames went out on that key before. One uniform draw per
frame picks at most one fault:

* drop (``drop_fraction``): the frame is never sent;
* duplicate (``duplicate_fraction``): it is sent twice in a row;
* reorder (``reorder_fraction``): it is held back and sent right after the next frame on the
  same key (or after :data:`REORDER_FLUSH_S` if none follows);
* delay (``delay_fraction``): it is sent ``delay_ms`` later, by a scheduler thread, while the
  frames after it go out on time.

What got injected is counted (:attr:`FrameFaults.counts`, shown in telemetry).
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from collections.abc import Callable
from typing import Any

from lau_platform.params import FrameFaultsConfig
from lau_platform.rng import child_rng

#: A frame held back for reordering is sent after this long (s) if no next frame follows.
REORDER_FLUSH_S = 0.01

Put = Callable[[bytes], Any]


class FrameFaults:
    """The faults of one process (module doc)."""

    def __init__(self, cfg: FrameFaultsConfig, seed: int, process: str) -> None:
        self.cfg = cfg
        self.seed = seed
        self.process = process
        self.counts = {"frames": 0, "dropped": 0, "duplicated": 0, "reordered": 0,
                       "delayed": 0}
        d = cfg.drop_fraction
        self._edges = (d, d + cfg.duplicate_fraction,
                       d + cfg.duplicate_fraction + cfg.reorder_fraction,
                       d + cfg.duplicate_fraction + cfg.reorder_fraction + cfg.delay_fraction)
        self._due: list[tuple[float, int, Put, bytes]] = []
        self._seq = itertools.count()
        self._cond = threading.Condition()
        self._closed = False
        self._thread: threading.Thread | None = None

    @classmethod
    def of(cls, zc: Any, seed: int, process: str) -> FrameFaults | None:
        """The injector of ``zc.faults`` (a ZenohConfig), None if no frame kind is listed."""
        return cls(zc.faults, seed, process) if zc.faults.kinds else None

    def wrap(self, kind: str, key: str, put: Put) -> Put:
        """``put`` with this process's faults for frames of ``kind`` on ``key`` (``put``
        itself if the kind is not listed)."""
        if kind not in self.cfg.kinds:
            return put
        rng = child_rng(self.seed, "faults", self.process, key)
        held: list[bytes] = []
        edges = self._edges
        counts = self.counts

        def faulty(data: bytes) -> None:
            counts["frames"] += 1
            u = float(rng.random())
            if u < edges[0]:
                counts["dropped"] += 1
            elif u < edges[1]:
                counts["duplicated"] += 1
                put(data)
                put(data)
            elif u < edges[2]:
                counts["reordered"] += 1
                self._flush_after(REORDER_FLUSH_S, held, put)
                held.append(data)
                return
            elif u < edges[3]:
                counts["delayed"] += 1
                self._later(self.cfg.delay_ms * 1e-3, put, data)
            else:
                put(data)
            _release(held, put)
        return faulty

    def _flush_after(self, delay_s: float, held: list[bytes], put: Put) -> None:
        self._later(delay_s, lambda _: _release(held, put), b"")

    def _later(self, delay_s: float, put: Put, data: bytes) -> None:
        with self._cond:
            if self._closed:
                return
            heapq.heappush(self._due, (time.perf_counter() + delay_s, next(self._seq), put,
                                       data))
            if self._thread is None:
                self._thread = threading.Thread(target=self._deliver, name="frame-faults",
                                                daemon=True)
                self._thread.start()
            self._cond.notify()

    def _deliver(self) -> None:
        """Scheduler thread: send the delayed frames when they are due."""
        while True:
            with self._cond:
                while not self._closed and (
                        not self._due or self._due[0][0] > time.perf_counter()):
                    wait = self._due[0][0] - time.perf_counter() if self._due else None
                    self._cond.wait(wait)
                if self._closed:
                    return
                _, _, put, data = heapq.heappop(self._due)
            try:
                put(data)
            except Exception:   # a closed publisher: the frame is gone, as on a real link
                continue

    def close(self) -> None:
        """Stop the scheduler; frames still delayed are not sent."""
        with self._cond:
            self._closed = True
            self._due.clear()
            self._cond.notify()
        if self._thread is not None:
            self._thread.join(timeout=1.0)


def _release(held: list[bytes], put: Put) -> None:
    """Send the frames held back for reordering (the main loop or the scheduler thread)."""
    while True:
        try:
            data = held.pop()
        except IndexError:
            return
        put(data)
