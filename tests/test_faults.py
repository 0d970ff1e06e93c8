"""Frame fault injection (transport.faults): seeded, at the configured rates, per key."""

from __future__ import annotations

import queue
import time

import pytest

from lau_platform.config import build
from lau_platform.errors import ConfigError
from lau_platform.params import FrameFaultsConfig
from lau_platform.transport.faults import FrameFaults

N = 20000


def _cfg(**kw: object) -> FrameFaultsConfig:
    return build(FrameFaultsConfig, {"kinds": ["sensor"], **kw}, prefix="zenoh.faults")


def _sent(faults: FrameFaults, key: str, n: int = N) -> list[bytes]:
    out: list[bytes] = []
    put = faults.wrap("sensor", key, out.append)
    for i in range(n):
        put(i.to_bytes(4, "little"))
    return out


def _binomial_ok(count: int, n: int, p: float) -> bool:
    """Within 5 standard deviations of n p."""
    return abs(count - n * p) <= 5.0 * (n * p * (1.0 - p)) ** 0.5


def test_drops_and_duplicates_at_their_rates_seeded_per_key() -> None:
    cfg = _cfg(drop_fraction=0.1, duplicate_fraction=0.01)
    a = FrameFaults(cfg, 7, "sim/sim")
    out = _sent(a, "lau/p/sensor")
    assert _binomial_ok(a.counts["dropped"], N, 0.1)
    assert _binomial_ok(a.counts["duplicated"], N, 0.01)
    assert len(out) == N - a.counts["dropped"] + a.counts["duplicated"]
    # the same seed, process and key: the same faults; another key: other ones
    assert _sent(FrameFaults(cfg, 7, "sim/sim"), "lau/p/sensor") == out
    assert _sent(FrameFaults(cfg, 7, "sim/sim"), "lau/q/sensor") != out
    assert _sent(FrameFaults(cfg, 7, "agent/unit0"), "lau/p/sensor") != out
    assert _sent(FrameFaults(cfg, 8, "sim/sim"), "lau/p/sensor") != out


def test_a_reordered_frame_follows_the_next_one() -> None:
    f = FrameFaults(_cfg(reorder_fraction=0.05), 3, "agent/unit0")
    out = [int.from_bytes(b, "little") for b in _sent(f, "k", 2000)]
    swaps = [i for i in range(len(out) - 1) if out[i] > out[i + 1]]
    assert sorted(out) == list(range(2000)) and len(swaps) == f.counts["reordered"] > 0
    assert all(out[i] == out[i + 1] + 1 for i in swaps)
    f.close()


def test_delayed_frames_arrive_late_and_the_next_ones_on_time() -> None:
    got: queue.SimpleQueue[tuple[int, float]] = queue.SimpleQueue()
    f = FrameFaults(_cfg(delay_fraction=0.5, delay_ms=50.0), 11, "coordinator/coord")
    put = f.wrap("sensor", "k", lambda b: got.put((int.from_bytes(b, "little"),
                                                   time.perf_counter())))
    t0 = time.perf_counter()
    for i in range(20):
        put(i.to_bytes(4, "little"))
    arrived = dict(got.get(timeout=10.0) for _ in range(20))
    late = [i for i, t in arrived.items() if t - t0 >= 0.045]
    assert len(late) == f.counts["delayed"] and 0 < len(late) < 20
    f.close()


def test_only_listed_kinds_are_touched_and_the_rates_are_validated() -> None:
    f = FrameFaults(_cfg(drop_fraction=1.0), 1, "sim/sim")
    sink: list[bytes] = []
    assert f.wrap("pose", "k", sink.append) == sink.append
    with pytest.raises(ConfigError, match="one fault per frame"):
        _cfg(drop_fraction=0.6, delay_fraction=0.6)
    with pytest.raises(ConfigError, match=r"zenoh\.faults\.kinds"):
        build(FrameFaultsConfig, {"kinds": ["telemetry"]}, prefix="zenoh.faults")
