"""Telemetry answers of every process stay cheap under a query storm (lau_platform.transport.node).

A real node behind a real Zenoh session answers queries from another session: within the cache
time every answer is the same copy, and beyond the rate budget a query gets the "busy" error
reply at once (never a wait for the querier's timeout).
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from lau_platform.params import ZenohConfig
from lau_platform.transport.keys import Keys
from lau_platform.transport.node import Node
from lau_platform.transport.session import Endpoints, open_session

KEYS = Keys("bench")


@pytest.fixture
def pair() -> Iterator[tuple[ZenohConfig, object, object]]:
    with tempfile.TemporaryDirectory(prefix="lzt", dir="/tmp") as d:
        zc = dataclasses.replace(ZenohConfig(), listen=(f"unixsock-stream/{Path(d)}/h.sock",))
        hub = open_session(zc, Endpoints(zc.listen, ()))
        client = open_session(zc, Endpoints((), zc.listen), mode="client",
                              connect_timeout_s=20.0)
        try:
            yield zc, hub, client
        finally:
            client.close()
            hub.close()


def _ask(client: object, n: int) -> list[tuple[bool, dict]]:
    out = []
    for _ in range(n):
        for reply in client.get(KEYS.telemetry("sim", "sim"), timeout=20.0):  # type: ignore[attr-defined]
            ok = reply.ok is not None
            body = (reply.ok if ok else reply.err).payload.to_bytes()
            out.append((ok, json.loads(body)))
    return out


def test_answers_come_from_a_short_lived_copy(pair) -> None:  # type: ignore[no-untyped-def]
    zc, hub, client = pair
    node = Node(hub, KEYS, "sim", "sim", ts_s=1e-4,
                zc=dataclasses.replace(zc, telemetry_cache_ms=10000.0))
    try:
        node.tick = 7
        first = _ask(client, 1)
        node.tick = 8
        second = _ask(client, 1)
    finally:
        node.close()
    assert first[0][0] and second[0][0]
    assert first[0][1]["tick"] == second[0][1]["tick"] == 7    # the copy, not a new answer
    fresh = Node(hub, KEYS, "sim", "sim", ts_s=1e-4, zc=dataclasses.replace(
        zc, telemetry_cache_ms=0.0))
    try:
        fresh.tick = 7
        a = _ask(client, 1)
        fresh.tick = 8
        b = _ask(client, 1)
    finally:
        fresh.close()
    assert (a[0][1]["tick"], b[0][1]["tick"]) == (7, 8)        # without the cache: live


def test_queries_beyond_the_rate_get_busy_at_once(pair) -> None:  # type: ignore[no-untyped-def]
    zc, hub, client = pair
    rate = 5.0
    node = Node(hub, KEYS, "sim", "sim", ts_s=1e-4,
                zc=dataclasses.replace(zc, telemetry_rate_hz=rate))
    try:
        t0 = time.monotonic()
        replies = _ask(client, 40)
        wall = time.monotonic() - t0
    finally:
        node.close()
    answered = sum(ok for ok, _ in replies)
    busy = [body for ok, body in replies if not ok]
    assert len(replies) == 40                      # every query got a reply
    # a full bucket (rate) plus what refilled during the burst
    assert rate <= answered <= rate + rate * wall + 1, (answered, wall)
    assert len(busy) == 40 - answered and all("busy" in b["error"] for b in busy)
    assert wall < 20.0                             # nobody waited for a query timeout
    assert node.telemetry_busy == len(busy)
