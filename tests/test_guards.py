"""Bounded inboxes, guarded handlers and the signal-log token rule (transport.guards)."""

from __future__ import annotations

import queue

import pytest

from lau_platform.errors import FrameError
from lau_platform.transport.guards import Inbox, LogAccess, guarded

TOKEN = "run-token-0123456789"


def test_the_inbox_drops_beyond_its_limit_and_counts() -> None:
    box = Inbox(limit=100)
    for i in range(250):
        box.put(("sensor", i))
    assert box.qsize() == 100 and box.dropped == 150
    assert [box.get(0.1)[1] for _ in range(100)] == list(range(100))   # the first ones kept
    with pytest.raises(queue.Empty):
        box.get(0.01)


def test_a_handler_that_breaks_is_counted_not_fatal() -> None:
    rejected: list[tuple[str, str]] = []

    def broken(item: object) -> None:
        raise RecursionError("too deep")

    guarded(lambda kind, why: rejected.append((kind, why)), "setpoint", broken, b"{}")
    assert rejected == [("setpoint", "internal error handling a setpoint message: "
                                     "RecursionError")]


def test_only_the_run_that_started_a_recording_log_may_fetch_or_restart_it() -> None:
    acc = LogAccess()
    with pytest.raises(FrameError, match="run token"):
        acc.admit({"op": "start"}, recording=False)
    with pytest.raises(FrameError, match="run token"):
        acc.admit({"op": "start", "token": "short"}, recording=False)
    acc.admit({"op": "start", "token": TOKEN}, recording=False)
    for req in ({"op": "fetch", "token": "someone-else-0123456"}, {"op": "fetch"}):
        with pytest.raises(FrameError, match="token"):
            acc.admit(req, recording=True)
    with pytest.raises(FrameError, match="a run is recording"):
        acc.admit({"op": "start", "token": "someone-else-0123456"}, recording=True)
    acc.admit({"op": "fetch", "token": TOKEN}, recording=True)
    acc.admit({"op": "start", "token": TOKEN}, recording=True)       # the run restarts it
    acc.admit({"op": "start", "token": "next-run-0123456789"}, recording=False)
    assert acc.token == "next-run-0123456789"
