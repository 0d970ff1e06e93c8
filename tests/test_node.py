"""Telemetry answers stay cheap under a query storm (lau_platform.transport.node, and the hub's
per-client limit of lau_platform.transport.session).

A real node behind a real Zenoh session answers queries from other sessions: within the cache
time every answer is the same copy (unless the query asks for a fresh one), and the hub passes
on only a bounded rate of telemetry queries from each client session, ending the others at
once, while another client is still answered.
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
from lau_platform.transport.node import FRESH, Node
from lau_platform.transport.session import Endpoints, open_session

KEYS = Keys("bench")


#: The hub's per-client limit in the storm test (queries/s).
CLIENT_RATE_HZ = 2.0


@pytest.fixture(params=[100000.0])
def pair(request: pytest.FixtureRequest) -> Iterator[tuple[ZenohConfig, object, object]]:
    """A hub (with a per-client telemetry limit of ``request.param`` queries/s) and a client."""
    with tempfile.TemporaryDirectory(prefix="lzt", dir="/tmp") as d:
        zc = dataclasses.replace(ZenohConfig(), listen=(f"unixsock-stream/{Path(d)}/h.sock",),
                                 telemetry_client_rate_hz=request.param)
        hub = open_session(zc, Endpoints(zc.listen, ()), hub_keys=KEYS)
        client = open_session(zc, Endpoints((), zc.listen), mode="client",
                              connect_timeout_s=20.0)
        try:
            yield zc, hub, client
        finally:
            client.close()
            hub.close()


def _ask(client: object, n: int, payload: bytes | None = None) -> list[dict]:
    """Answers to ``n`` telemetry queries of the sim's key (an empty list: none came)."""
    out = []
    for _ in range(n):
        for reply in client.get(KEYS.telemetry("sim", "sim"), payload=payload,  # type: ignore[attr-defined]
                                timeout=20.0):
            assert reply.ok is not None
            out.append(json.loads(reply.ok.payload.to_bytes()))
    return out


def test_answers_come_from_a_short_lived_copy(pair) -> None:  # type: ignore[no-untyped-def]
    zc, hub, client = pair
    node = Node(hub, KEYS, "sim", "sim", ts_s=1e-4,
                zc=dataclasses.replace(zc, telemetry_cache_ms=60000.0))
    try:
        node.tick = 7
        first = _ask(client, 1)
        node.tick = 8
        cached = _ask(client, 1)
        fresh = _ask(client, 1, FRESH)
    finally:
        node.close()
    assert first[0]["tick"] == cached[0]["tick"] == 7    # the copy, not a new answer
    assert fresh[0]["tick"] == 8 and node.telemetry_built == 2


@pytest.mark.parametrize("pair", [CLIENT_RATE_HZ], indirect=True)
def test_a_storming_client_is_limited_at_the_hub(pair) -> None:  # type: ignore[no-untyped-def]
    """40 queries at once from one session: about the per-client rate gets through (each
    other query ends at once, empty); a second session is still answered."""
    zc, hub, client = pair
    node = Node(hub, KEYS, "sim", "sim", ts_s=1e-4, zc=zc)
    other = open_session(zc, Endpoints((), zc.listen), mode="client", connect_timeout_s=20.0)
    try:
        t0 = time.monotonic()
        answers = _ask(client, 40)
        wall = time.monotonic() - t0
        theirs = _ask(other, 1)
    finally:
        other.close()
        node.close()
    assert 1 <= len(answers) <= 1 + CLIENT_RATE_HZ * wall, (len(answers), wall)
    assert wall < 20.0                  # the dropped queries did not wait for their timeout
    assert len(theirs) == 1 and node.telemetry_answered == len(answers) + 1
