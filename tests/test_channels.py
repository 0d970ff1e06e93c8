"""Frame streams read straight from Zenoh's channels (lau_platform.transport.channels), over
real sessions: a hub on a unix socket in a fresh temporary directory and a peer linked to it.

Every wait has a deadline far above what it should take on a loaded machine; the assertions
compare with what the peer sent, never with what the channel itself reports."""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from lau_platform.params import ZenohConfig
from lau_platform.transport.channels import KEEPER_S, Channels
from lau_platform.transport.session import endpoints_for, open_session
from tests.platform_harness import WAIT_S, publisher
from tests.zenoh_cases import hub_zenoh

KEY = "lau-test/channels/a"
OTHER = "lau-test/channels/b"


@pytest.fixture
def sessions(hub_dir: Path) -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    zc = dataclasses.replace(hub_zenoh(ZenohConfig(), hub_dir), gossip=False)
    hub = open_session(zc, endpoints_for(zc, hub=True))
    peer = open_session(zc, endpoints_for(zc, hub=False, listen=["none"]))
    try:
        yield hub, peer
    finally:
        peer.close()
        hub.close()


def _frame(i: int) -> bytes:
    return b"frame-%06d" % i


def test_frames_come_in_order_and_a_wait_ends_at_its_deadline(
        sessions: tuple[zenoh.Session, zenoh.Session]) -> None:
    hub, peer = sessions
    ch = Channels(hub, {"a": KEY}, name="t")
    try:
        pub = publisher(peer, KEY)
        sent = [_frame(i) for i in range(200)]
        for data in sent:
            pub.put(data)
        got = [ch.wait("a", time.perf_counter() + WAIT_S) for _ in sent]
        assert got == sent
        t0 = time.perf_counter()
        assert ch.wait("a", t0 + 0.2) is None          # nothing more came: the deadline
        waited = time.perf_counter() - t0
        assert 0.2 <= waited < WAIT_S
        assert ch.take("a") is None and ch.dropped == 0
    finally:
        ch.close()


def test_a_wake_or_pending_work_ends_a_wait_at_once(
        sessions: tuple[zenoh.Session, zenoh.Session]) -> None:
    hub, _peer = sessions
    work = threading.Event()
    ch = Channels(hub, {"a": KEY}, name="t", pending=work.is_set)
    try:
        # work queued by another thread while the main loop waits: the wait ends at once
        # (whether the wake-up finds it blocked or the check before blocking sees the work)
        def queue_work() -> None:
            work.set()
            ch.wake()

        timer = threading.Timer(0.1, queue_work)
        t0 = time.perf_counter()
        timer.start()
        assert ch.wait("a", t0 + WAIT_S) is None
        assert time.perf_counter() - t0 < WAIT_S / 2
        timer.join()
        t0 = time.perf_counter()
        assert ch.wait("a", t0 + WAIT_S) is None         # still pending: does not block
        assert time.perf_counter() - t0 < WAIT_S / 2
    finally:
        ch.close()


def test_a_delete_from_a_peer_is_no_frame(
        sessions: tuple[zenoh.Session, zenoh.Session]) -> None:
    hub, peer = sessions
    ch = Channels(hub, {"a": KEY}, name="t")
    try:
        pub = publisher(peer, KEY)
        pub.delete()
        pub.put(_frame(1))
        got = []
        end = time.perf_counter() + WAIT_S
        while not got and time.perf_counter() < end:
            data = ch.wait("a", end)        # the delete at most ends a wait early
            if data is not None:
                got.append(data)
        assert got == [_frame(1)]
        assert ch.take("a") is None
    finally:
        ch.close()


def test_a_stream_nobody_reads_is_kept_in_order_up_to_its_limit_and_the_rest_counted(
        sessions: tuple[zenoh.Session, zenoh.Session]) -> None:
    """The peer sends far more than the Zenoh channel holds while the main loop reads another
    stream: the keeper empties the channel (Zenoh's thread is never blocked for long, or the
    puts below would stall), keeps the first frames and counts the others."""
    hub, peer = sessions
    limit, n = 50, 400
    ch = Channels(hub, {"a": KEY, "b": OTHER}, name="t", capacity=4, overflow_limit=limit)
    try:
        pub = publisher(peer, KEY)
        t0 = time.perf_counter()
        for i in range(n):
            pub.put(_frame(i))
        # the main loop meanwhile waits on the other stream only
        while ch.dropped + ch.waiting() < n and time.perf_counter() - t0 < WAIT_S:
            ch.wait("b", time.perf_counter() + 5 * KEEPER_S)
        assert ch.dropped == n - limit
        kept = []
        while (data := ch.take("a")) is not None:
            kept.append(data)
        assert kept == [_frame(i) for i in range(limit)]
    finally:
        ch.close()


def test_a_keeper_error_is_logged_and_the_wait_still_ends(
        sessions: tuple[zenoh.Session, zenoh.Session], monkeypatch: pytest.MonkeyPatch,
        caplog: pytest.LogCaptureFixture) -> None:
    """Every wait ends only through the keeper: an error in one of its rounds must not end it
    (nor leave the wait it took the deadline of)."""
    hub, _peer = sessions
    real = Channels._keep_once
    failed = threading.Event()

    def fails_once(self: Channels) -> None:
        if not failed.is_set():
            failed.set()
            raise RuntimeError("keeper round failed")
        real(self)

    monkeypatch.setattr(Channels, "_keep_once", fails_once)
    ch = Channels(hub, {"a": KEY}, name="t")
    try:
        assert failed.wait(WAIT_S)
        for _ in range(2):                  # after the failed round, deadlines still end waits
            t0 = time.perf_counter()
            end = t0 + 0.2
            while time.perf_counter() < end:   # (the keeper's wake after its error may end
                assert ch.wait("a", end) is None   # a wait early: the loop waits again)
            assert time.perf_counter() - t0 < WAIT_S
    finally:
        ch.close()
    assert "keeper round failed" in caplog.text


def _flood_time(peer: zenoh.Session, key: str, n: int, received: Callable[[], int]) -> float:
    """Seconds from the first of ``n`` puts on ``key`` until ``received()`` counts them all."""
    pub = publisher(peer, key)
    t0 = time.perf_counter()
    for i in range(n):
        pub.put(_frame(i))
    end = t0 + WAIT_S
    while received() < n:
        assert time.perf_counter() < end, f"{received()} of {n} frames after {WAIT_S} s"
        time.sleep(0.002)
    return time.perf_counter() - t0


def test_a_flood_on_a_stream_the_loop_does_not_wait_on_goes_at_the_pace_it_comes(
        sessions: tuple[zenoh.Session, zenoh.Session]) -> None:
    """A full channel stalls Zenoh's thread; while the main loop waits on another stream only
    the keeper empties it. Against a callback subscriber on the same link (the anchor, in the
    same run), the flood must not take twenty times as long (2.8-6.3 times with four CPU
    burners running); with one keeper round per KEEPER_S it took 60 times (16 frames per
    20 ms)."""
    hub, peer = sessions
    n = 10000
    got = [0]
    anchor_sub = hub.declare_subscriber(
        "lau-test/channels/anchor", lambda _s: got.__setitem__(0, got[0] + 1))
    anchor = _flood_time(peer, "lau-test/channels/anchor", n, lambda: got[0])
    anchor_sub.undeclare()

    ch = Channels(hub, {"a": KEY, "b": OTHER}, name="t")
    taken = [0]
    stop = threading.Event()

    def main_loop() -> None:       # waits on "a" (nothing comes), reads "b" in between
        while not stop.is_set():
            ch.wait("a", time.perf_counter() + 0.05)
            while ch.take("b") is not None:
                taken[0] += 1

    loop = threading.Thread(target=main_loop)
    loop.start()
    try:
        flood = _flood_time(peer, OTHER, n, lambda: taken[0] + ch.dropped)
    finally:
        stop.set()
        loop.join(WAIT_S)
        ch.close()
    assert taken[0] == n and ch.dropped == 0
    assert flood < 20 * max(anchor, 0.05), (flood, anchor)
