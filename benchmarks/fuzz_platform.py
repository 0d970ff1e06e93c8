"""Fuzzing the distributed 3-unit platform from a foreign Zenoh client, for docs/faults.md
(one command).

    PYTHONPATH=$PWD python benchmarks/fuzz_platform.py [--seed 20261215] [--messages 10000]
        [--query-every 10] [--rounds 2]

The platform of ``config/npps100_6d.toml`` in the OPEN mode (no authentication, no access
control: any local client may write any key; hub on a unix socket in a fresh temporary folder)
floats at 2.5 mm (``tests/platform_harness.RunningPlatform``: simulator in this process, one
agent process per unit, the coordinator process). A foreign client session of its own sends
``--messages`` messages to each process kind, one kind after the other, ``--rounds`` times:
to the simulator (ACTUATOR frames, telemetry queries), to the agents (SENSOR and FORCE frames,
setpoint, log and telemetry queries) and to the coordinator (POSE and REPORT frames, move, log
and telemetry queries); every ``--query-every``-th message is a query. Payloads
(:func:`messages`, seeded by ``--seed``): random bytes, truncated and bit-flipped frames, frames
with a byte too many, frames of another kind, future and past ticks, extreme finite values
(1e300), NaN, oversized payloads (50 kB), JSON nested 1000 and 3000 levels deep, numbers with
400 digits, oversized JSON, bytes that are not UTF-8. No payload is a valid command: every
one must be refused.

Checked and printed: no process ended; the resident memory of each process before, after
each round and at the end (the simulator's is this process's, the client included; the first
round may grow buffers by at most 64 MB, later rounds by at most 8 MB); the true pose stays
inside its hold band (z within +-100 nm, rx and ry within +-1 urad, tests/test_agent_node.py);
the platform keeps ticking; the rejection counters of every process (telemetry). Exit code 1
if a check fails.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lau_platform.signals import ActuatorCommand, SensorFrame  # noqa: E402
from lau_platform.transport import codec  # noqa: E402
from lau_platform.transport.keys import COORDINATOR_ID, Keys  # noqa: E402
from tests.platform_harness import (  # noqa: E402
    RunningPlatform,
    alive,
    foreign_client,
    platform_config,
    publisher,
    rss_kb,
)

#: Hold band of the true pose under foreign traffic (tests/test_agent_node.py).
Z_BAND_NM = 100.0
TILT_BAND_NRAD = 1000.0
OVERSIZED = 50000            # bytes: fits one 64 kB low-latency batch (docs/protocol.md)
EXTREME = (1e300, -1e300, 1e308, -1e308, 1e-300, 5e15)
QUERY_TIMEOUT_S = 10.0
WAIT_S = 300.0


def _json_junk(rng: np.random.Generator, field: str) -> bytes:
    """A request no receiver may accept."""
    r = int(rng.integers(0, 10))
    if r == 0:
        return b"[" * 3000 + b"]" * 3000
    if r == 1:
        return b"[" * 1000 + b"]" * 1000           # under the size limit, far too deep
    if r == 2:
        return json.dumps({field: {"a": [[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]]}}).encode()
    if r == 3:
        return b'{"' + field.encode() + b'": ' + b"9" * 400 + b"}"
    if r == 4:
        return b'{"' + field.encode() + b'": 0.' + b"1" * 400 + b"e5}"
    if r == 5:
        return json.dumps({field: "2.5mm" * 9000}).encode()     # ~45 kB
    if r == 6:
        return b"\xff\xfe" * int(rng.integers(1, 5000))
    if r == 7:
        return json.dumps({field: float(rng.choice(EXTREME[:4]))}).encode()
    if r == 8:
        return b'{"' + field.encode() + b'": NaN}'
    return rng.bytes(int(rng.integers(0, 200)))


def _frame_junk(rng: np.random.Generator, good: bytes, i: int) -> bytes:
    """Random bytes, truncated, bit-flipped, one byte too many, or oversized."""
    r = int(rng.integers(0, 5))
    if r == 0:
        return rng.bytes(int(rng.integers(0, 80)))
    if r == 1:
        return good[:int(rng.integers(0, len(good)))]
    if r == 2:
        bad = bytearray(good)
        bad[int(rng.integers(0, len(bad)))] ^= 1 << int(rng.integers(0, 8))
        # a flipped bit in a float can leave a valid, plausible frame: make it implausible
        return bytes(bad) if bad[:20] != good[:20] else good + b"\0"
    if r == 3 or i % 100:
        return good + b"\0"
    return rng.bytes(OVERSIZED)


Message = tuple[str, str, bytes]        # ("put" | "get", key, payload)


def messages(kind: str, n: int, query_every: int, rng: np.random.Generator, keys: Keys,
             units: list[str], k: int, ratio: int) -> Iterator[Message]:
    """``n`` messages to the processes of ``kind`` (sim, agent, coordinator); ``k`` is the
    platform's present tick."""
    far = 10**6
    for i in range(n):
        u = units[i % len(units)]
        if query_every and i % query_every == query_every - 1:
            r = int(rng.integers(0, 3))
            if kind == "sim" or r == 0:
                ident = {"sim": "sim", "agent": u, "coordinator": COORDINATOR_ID}[kind]
                yield "get", keys.telemetry(kind, ident), _json_junk(rng, "op")
            elif r == 1:
                ident = u if kind == "agent" else COORDINATOR_ID
                yield "get", keys.signal_log(kind, ident), _json_junk(rng, "op")
            elif kind == "agent":
                yield "get", keys.setpoint(u), _json_junk(rng, "r_mm")
            else:
                yield "get", keys.move, _json_junk(rng, "z")
            continue
        r = int(rng.integers(0, 6))
        future = int(rng.integers(k + far, 2**59))
        past = int(rng.integers(0, max(k - 1, 1)))
        x = float(rng.choice(EXTREME))
        if kind == "sim":
            good = codec.encode_actuator(u, ActuatorCommand(k, 0.4, 0.0))
            key = keys.actuator(u)
            if r == 0:
                yield "put", key, codec.encode_actuator(u, ActuatorCommand(future, x, x))
            elif r == 1:
                yield "put", key, codec.encode_actuator(u, ActuatorCommand(past, x, -x))
            elif r == 2:
                yield "put", key, codec.encode_sensors({u: SensorFrame(k, 2.5e6, False,
                                                                       2500.0, 0.45)})
            else:
                yield "put", key, _frame_junk(rng, good, i)
        elif kind == "agent":
            if r == 0:
                yield "put", keys.sensor, codec.encode_sensors({u: SensorFrame(
                    future, x, False, 2500.0, 0.45)})
            elif r == 1:
                yield "put", keys.sensor, codec.encode_sensors({u: SensorFrame(
                    past, 2.5e6, False, 2500.0, 0.45)})
            elif r == 2:
                yield "put", keys.force(u), codec.encode_force(
                    u, (future // ratio) * ratio, x)
            elif r == 3:
                yield "put", keys.force(u), codec.encode_force(
                    u, (k // ratio + 1) * ratio, float("nan"))
            elif r == 4:
                good = codec.encode_sensors({u: SensorFrame(k, 2.5e6, False, 2500.0, 0.45)})
                yield "put", keys.sensor, _frame_junk(rng, good, i)
            else:
                good = codec.encode_force(u, (k // ratio) * ratio, 30.0)
                yield "put", keys.force(u), _frame_junk(rng, good, i)
        else:
            if r == 0:
                yield "put", keys.pose, codec.encode_pose((future // ratio) * ratio,
                                                          (x, x, -x))
            elif r == 1:
                yield "put", keys.report(u), codec.encode_report(
                    u, (past // ratio) * ratio, x, -x, x, True)
            elif r == 2:
                yield "put", keys.report(u), codec.encode_report(
                    u, (future // ratio) * ratio, 2.5, 0.0, 0.0, False)
            elif r == 3:
                yield "put", keys.pose, codec.encode_pose(k, (1e300, 0.0, 0.0))[:-1]
            elif r == 4:
                good = codec.encode_pose((k // ratio) * ratio, (2.5e-3, 0.0, 0.0))
                yield "put", keys.pose, _frame_junk(rng, good, i)
            else:
                good = codec.encode_report(u, (k // ratio) * ratio, 2.5, 0.0, 0.0, False)
                yield "put", keys.report(u), _frame_junk(rng, good, i)


def _rss_all(p: RunningPlatform, names: list[str]) -> dict[str, int]:
    out = {"sim": rss_kb(os.getpid())}
    out.update({n: rss_kb(p.child_pid(n)) for n in names})
    return out


def _counters(tel: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    return {n: {"rejected": int(t["counters"]["rejected"]),
                "by_kind": dict(t["counters"].get("rejected_by_kind", {})),
                "inbox_dropped": int((t.get("frames") or {}).get("inbox_dropped", 0)
                                     or t.get("inbox_dropped", 0) or 0)}
            for n, t in tel.items()}


def fuzz(seed: int, n: int, query_every: int, rounds: int) -> int:
    rng = np.random.default_rng(seed)
    failures: list[str] = []
    with tempfile.TemporaryDirectory(prefix="lfz", dir="/tmp") as d:
        cfg = platform_config(Path(d), lockstep_timeout_ms=1000.0)
        with RunningPlatform(cfg) as p:   # open mode: any client may write any key
            p.wait_tick(300, WAIT_S)
            names = sorted(p.link.children.procs) if p.link is not None else []
            pids = {nm: p.child_pid(nm) for nm in names}
            rss0 = _rss_all(p, names)
            tel0 = p.telemetry()
            since, k_start, t_start = len(p.plant.trace), p.tick, time.monotonic()
            rss_rounds: list[dict[str, int]] = []
            with foreign_client(p.cfg) as client:
                pubs: dict[str, Any] = {}
                for rnd in range(rounds):
                    for kind in ("sim", "agent", "coordinator"):
                        t0 = time.monotonic()
                        counts = {"put": 0, "get": 0}
                        answers = {"ok": 0, "error": 0}
                        for op, key, payload in messages(kind, n, query_every, rng, p.keys,
                                                         list(p.system.unit_ids), p.tick,
                                                         p.system.ratio):
                            counts[op] += 1
                            if op == "put":
                                if key not in pubs:
                                    pubs[key] = publisher(client, key)
                                pubs[key].put(payload)
                                continue
                            for reply in client.get(key, payload=payload,
                                                    timeout=QUERY_TIMEOUT_S):
                                if reply.ok is None:
                                    answers["error"] += 1
                                else:
                                    answers["ok"] += 1
                                    if "telemetry" not in key:
                                        failures.append(f"{key} accepted {payload[:40]!r}")
                        print(f"round {rnd + 1}, {kind}: {counts['put']} frames + "
                              f"{counts['get']} queries in {time.monotonic() - t0:.1f} s; "
                              f"replies {answers} (telemetry beyond the hub's per-client "
                              "rate: no answer)", flush=True)
                    p.wait_tick(p.tick + 100, WAIT_S)
                    rss_rounds.append(_rss_all(p, names))
                for pub in pubs.values():
                    pub.undeclare()
            p.wait_tick(p.tick + 300, WAIT_S)
            wall = time.monotonic() - t_start
            k_end = p.tick
            tel1 = p.telemetry()
            rss1 = _rss_all(p, names)
            ended = [nm for nm, pid in pids.items() if not alive(pid)]
            pose = p.plant.pose_array(since)
            error = p.error
    z = pose[:, 1] - 2.5e6
    tilt = np.abs(pose[:, 2:])
    c0, c1 = _counters(tel0), _counters(tel1)
    print()
    print(f"seed {seed}; {rounds} x {n} messages per process kind, every {query_every}th a "
          "query; "
          f"{k_end - k_start} ticks in {wall:.0f} s during and after the fuzzing")
    print("| process | RSS before MB | RSS after each round MB | RSS at the end MB | rejected "
          "| by kind | inbox dropped |")
    print("|---|---|---|---|---|---|---|")
    for nm in ["sim", *names]:
        key = "sim/sim" if nm == "sim" else nm.replace("coordinator", "coordinator/coord")
        a, b = c0.get(key, {}), c1.get(key, {})
        kinds = {k: v - a.get("by_kind", {}).get(k, 0) for k, v in b.get("by_kind", {}).items()}
        rounds_mb = " / ".join(f"{r[nm] / 1024:.1f}" for r in rss_rounds)
        print(f"| {nm} | {rss0[nm] / 1024:.1f} | {rounds_mb} | {rss1[nm] / 1024:.1f} | "
              f"{b.get('rejected', 0) - a.get('rejected', 0)} | "
              f"{', '.join(f'{k} {v}' for k, v in sorted(kinds.items()) if v)} | "
              f"{b.get('inbox_dropped', 0) - a.get('inbox_dropped', 0)} |")
    print(f"true pose during and after: z {z.min():+.2f} .. {z.max():+.2f} nm (band "
          f"+-{Z_BAND_NM:g}), |rx|, |ry| max {tilt.max():.1f} nrad (band +-{TILT_BAND_NRAD:g})")
    ct0, ct1 = tel0["coordinator/coord"], tel1["coordinator/coord"]
    print(f"coordinator: {ct1['coordinator_ticks'] - ct0['coordinator_ticks']} ticks run, "
          f"in service {ct1['coordinator']['in_service']}, units lost {ct1['units_lost']}, "
          f"frames {ct1['frames']}, moves {ct1['moves']}")
    print("agents: " + ", ".join(
        f"{nm}: coordinator {t['platform']['coordinator']}, force misses "
        f"{t['platform']['force_misses']}" for nm, t in sorted(tel1.items())
        if nm.startswith("agent/")))
    if ended or error is not None:
        failures.append(f"ended: {ended}, loop error {error!r}")
    if np.max(np.abs(z)) >= Z_BAND_NM or tilt.max() >= TILT_BAND_NRAD:
        failures.append("the pose left its band")
    if k_end - k_start < 300:
        failures.append("the platform stopped ticking")
    for nm in names:
        # the first round may grow the buffers (Zenoh's, numpy's); later rounds must not
        if rss_rounds[0][nm] - rss0[nm] > 64000 or rss1[nm] - rss_rounds[0][nm] > 8000:
            failures.append(f"{nm}: RSS grew from {rss0[nm] / 1024:.0f} MB to "
                            f"{rss1[nm] / 1024:.0f} MB")
    print("FAILED: " + "; ".join(failures) if failures else
          "OK: no process ended, memory bounded, pose in band, every message refused")
    return 1 if failures else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=20261215, help="seed of the payloads")
    ap.add_argument("--messages", type=int, default=10000, help="messages per process kind")
    ap.add_argument("--query-every", type=int, default=10,
                    help="every n-th message is a query (0: frames only)")
    ap.add_argument("--rounds", type=int, default=2,
                    help="rounds of --messages per process kind (RSS after each)")
    args = ap.parse_args(argv)
    return fuzz(args.seed, args.messages, args.query_every, args.rounds)


if __name__ == "__main__":
    sys.exit(main())
