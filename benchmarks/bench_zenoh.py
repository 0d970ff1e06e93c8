"""Zenoh measurements for docs/protocol.md and docs/performance.md (one command, side by side).

    PYTHONPATH=$PWD python benchmarks/bench_zenoh.py [--n 5000] [--seconds 1.0] [--quick]
        [--only round-trip|runs|platform]

1. round trip between two Python processes (ping -> pong -> ping), per transport, QoS,
   receive path (a callback that hands the sample to the main thread through a queue, or the
   main thread blocked in ``recv`` on Zenoh's FIFO channel as the runtime does) and payload
   (heap, or shared memory): p50 / p99 / p99.9 and the CPU time of both processes;
2. pitfalls: a channel queryable that does not drop its query; a put right after the peer
   declared its subscriber; liveliness loss of a killed and of a frozen (SIGSTOP) process;
3. the distributed single-unit run at 10 kHz (mm-step) with and without the one-tick
   actuation delay, against the in-process run, and telemetry query latency while it runs.
Loopback only (unix sockets in a temp dir, 127.0.0.1).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PRIO = {"rt": zenoh.Priority.REAL_TIME, "data": zenoh.Priority.DATA}
CC = {"block": zenoh.CongestionControl.BLOCK, "drop": zenoh.CongestionControl.DROP}


def _open(listen: list[str], connect: list[str], lowlatency: bool = False,
          shm: bool = False) -> zenoh.Session:
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("connect/endpoints", json.dumps(connect))
    if lowlatency:
        c.insert_json5("transport/unicast/lowlatency", "true")
        c.insert_json5("transport/unicast/qos/enabled", "false")
    if shm:
        c.insert_json5("transport/shared_memory/enabled", "true")
    return zenoh.open(c)


class _Receiver:
    """The receive path of one side: ``direct`` / ``indirect``: a callback (on Zenoh's thread,
    or on a Python thread of zenoh-python's) puts the sample into a queue the main thread
    waits on; ``fifo``: the main thread blocks in ``recv`` on Zenoh's FIFO channel (what
    lau_platform.transport.channels does)."""

    def __init__(self, s: zenoh.Session, key: str, how: str) -> None:
        self.fifo = how == "fifo"
        self.q: queue.SimpleQueue = queue.SimpleQueue()
        handler = zenoh.handlers.FifoChannel(256) if self.fifo else zenoh.handlers.Callback(
            self.q.put, indirect=(how == "indirect"))
        self.sub = s.declare_subscriber(key, handler)

    def get(self, timeout: float) -> bytes:
        sample = self.sub.recv() if self.fifo else self.q.get(timeout=timeout)
        return sample.payload.to_bytes()


class _Sender:
    """A publisher whose payload is copied into a shared-memory buffer first (``shm``)."""

    def __init__(self, s: zenoh.Session, key: str, prio: str, express: bool, cc: str,
                 shm: bool) -> None:
        self.pub = s.declare_publisher(key, priority=PRIO[prio], express=express,
                                       congestion_control=CC[cc])
        self.provider = zenoh.shm.ShmProvider.default_backend(1 << 20) if shm else None

    def put(self, data: bytes) -> None:
        if self.provider is None:
            self.pub.put(data)
            return
        buf = self.provider.alloc(len(data), policy=zenoh.shm.BlockOn(
            zenoh.shm.GarbageCollect()))
        buf[:] = data
        self.pub.put(buf)


def pong(ep: str, how: str, prio: str, express: bool, cc: str, lowlat: bool,
         shm: bool) -> None:
    s = _open([ep], [], lowlat, shm)
    pub = _Sender(s, "bench/pong", prio, express, cc, shm)
    rx = _Receiver(s, "bench/ping", how)
    print("ready", flush=True)
    n, cpu0 = 0, 0.0
    while True:
        try:
            b = rx.get(timeout=30)
        except queue.Empty:
            break
        if b == b"stop":
            break
        if n == 0:
            cpu0 = time.process_time()      # from the first round trip on: no start-up
        n += 1
        pub.put(b)
    print(f"cpu {(time.process_time() - cpu0) / max(n - 1, 1)}", flush=True)
    s.close()


def ping(ep: str, how: str, prio: str, express: bool, cc: str, lowlat: bool, n: int,
         shm: bool = False) -> dict:
    child = subprocess.Popen([sys.executable, __file__, "--pong", ep, how, prio,
                              str(int(express)), cc, str(int(lowlat)), str(int(shm))],
                             stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None
    child.stdout.readline()
    s = _open([], [ep], lowlat, shm)
    pub = _Sender(s, "bench/ping", prio, express, cc, shm)
    rx = _Receiver(s, "bench/pong", how)
    ml: queue.SimpleQueue = queue.SimpleQueue()
    listener = pub.pub.declare_matching_listener(zenoh.handlers.Callback(ml.put))
    while not pub.pub.matching_status.matching:
        ml.get(timeout=10)
    lat = []
    payload = bytes(48)
    cpu0 = 0.0
    for i in range(n + 200):
        if i == 200:
            cpu0 = time.process_time()
        t0 = time.perf_counter_ns()
        pub.put(payload)
        rx.get(timeout=5)
        if i >= 200:
            lat.append(time.perf_counter_ns() - t0)
    cpu_ping = time.process_time() - cpu0
    pub.put(b"stop")
    line = child.stdout.readline()
    listener.undeclare()
    s.close()
    child.wait(10)
    a = np.array(lat) / 1e3
    cpu_pong = float(line.split()[1]) if line.startswith("cpu") else float("nan")
    return {"p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)),
            "p99.9_us": float(np.percentile(a, 99.9)), "max_us": float(a.max()),
            "cpu_ping_us": cpu_ping / n * 1e6, "cpu_pong_us": cpu_pong * 1e6}


def bench_round_trip(tmp: str, n: int, quick: bool) -> list[tuple[str, dict]]:
    rows = []
    cases = [
        ("unix  rt express block direct", "unix", "direct", "rt", True, "block", False),
        ("unix  data       block direct", "unix", "direct", "data", False, "block", False),
        ("unix  data       drop  direct", "unix", "direct", "data", False, "drop", False),
        ("unix  rt express block indirect", "unix", "indirect", "rt", True, "block", False),
        ("tcp   rt express block direct", "tcp", "direct", "rt", True, "block", False),
        ("tcp   data       block direct", "tcp", "direct", "data", False, "block", False),
        ("tcp   lowlatency       direct", "tcp", "direct", "data", False, "block", True),
        ("unix  lowlatency rt    direct", "unix", "direct", "rt", True, "block", True),
        ("unix  lowlatency rt    fifo", "unix", "fifo", "rt", True, "block", True),
        ("unix  lowlatency data  fifo", "unix", "fifo", "data", False, "drop", True),
        ("unix  lowlatency rt    fifo shm", "unix", "fifo", "rt", True, "block", True),
    ]
    if quick:
        cases = cases[:2]
    for i, (name, tr, how, prio, ex, cc, ll) in enumerate(cases):
        ep = (f"unixsock-stream/{tmp}/rt{i}.sock" if tr == "unix"
              else f"tcp/127.0.0.1:{27447 + i}")
        rows.append((name, ping(ep, how, prio, ex, cc, ll, n, shm=name.endswith("shm"))))
        print(f"  {name:34s} " + "  ".join(f"{k}={v:8.1f}" for k, v in rows[-1][1].items()),
              flush=True)
    return rows


def bench_queryable_drop(tmp: str) -> dict:
    a = _open([f"unixsock-stream/{tmp}/q.sock"], [])
    b = _open([], [f"unixsock-stream/{tmp}/q.sock"])
    out = {}
    for mode in ("with_query", "no_drop"):
        qa = a.declare_queryable(f"bench/{mode}")
        stop = threading.Event()

        def serve(qa=qa, mode=mode, stop=stop) -> None:  # type: ignore[no-untyped-def]
            held = []
            while not stop.is_set():
                q = qa.try_recv()
                if q is None:
                    time.sleep(0.0005)
                    continue
                if mode == "with_query":
                    with q:
                        q.reply(f"bench/{mode}", b"x")
                else:
                    q.reply(f"bench/{mode}", b"x")
                    held.append(q)          # never dropped: the querier waits its timeout
        th = threading.Thread(target=serve, daemon=True)
        th.start()
        # A get sent before the queryable is known is lost too (pitfall 2): wait for matching.
        querier = b.declare_querier(f"bench/{mode}", timeout=1.0)
        ml: queue.SimpleQueue = queue.SimpleQueue()
        lis = querier.declare_matching_listener(zenoh.handlers.Callback(ml.put))
        while not querier.matching_status.matching:
            ml.get(timeout=5)
        ts = []
        for _ in range(3):
            t0 = time.perf_counter()
            r = list(querier.get())
            ts.append(time.perf_counter() - t0)
            assert r and r[0].ok is not None
        stop.set()
        th.join()
        lis.undeclare()
        querier.undeclare()
        out[mode] = float(np.median(ts) * 1e3)
    a.close()
    b.close()
    return out


def bench_put_after_subscribe(tmp: str, trials: int) -> dict:
    """Publisher in session b, then a subscriber in peer session a, then one put.

    ``put_at_once``: put right after ``declare_subscriber`` returned; ``wait_matching``: first
    wait until the publisher's matching listener reports ``MatchingStatus.matching``. Note:
    ``Publisher.matching_status`` is a ``MatchingStatus`` object, always truthy: a wait on
    ``while not pub.matching_status`` would never wait.
    """
    res = {}
    for lowlat in (False, True):
        tr = "lowlatency" if lowlat else "qos"
        ep = f"unixsock-stream/{tmp}/m{int(lowlat)}.sock"
        a = _open([ep], [], lowlat)
        b = _open([], [ep], lowlat)
        for mode in ("put_at_once", "wait_matching"):
            lost = 0
            waits = []
            for i in range(trials):
                key = f"bench/m/{tr}/{mode}/{i}"
                pub = b.declare_publisher(key)
                ml: queue.SimpleQueue = queue.SimpleQueue()
                lis = pub.declare_matching_listener(zenoh.handlers.Callback(ml.put))
                got: queue.SimpleQueue = queue.SimpleQueue()
                sub = a.declare_subscriber(key, zenoh.handlers.Callback(got.put))
                t0 = time.perf_counter()
                if mode == "wait_matching":
                    while not pub.matching_status.matching:
                        ml.get(timeout=5)
                waits.append(time.perf_counter() - t0)
                pub.put(b"1")
                try:
                    got.get(timeout=0.2)
                except queue.Empty:
                    lost += 1
                lis.undeclare()
                sub.undeclare()
                pub.undeclare()
            res[f"{tr} {mode}"] = (f"{lost}/{trials} lost, wait p50 "
                                   f"{np.median(waits) * 1e3:.2f} ms max {max(waits) * 1e3:.2f} ms")
        a.close()
        b.close()
    return res


def bench_liveliness(tmp: str) -> dict:
    """Time from SIGKILL / SIGSTOP of a peer process to its liveliness DELETE (lease 1 s)."""
    code = ("import sys,json,zenoh,time;c=zenoh.Config();"
            "c.insert_json5('mode','\"peer\"');c.insert_json5('scouting/multicast/enabled','false');"
            "c.insert_json5('listen/endpoints','[]');"
            "c.insert_json5('connect/endpoints',json.dumps([sys.argv[1]]));"
            "c.insert_json5('transport/link/tx/lease','1000');"
            "s=zenoh.open(c);t=s.liveliness().declare_token('bench/alive/x');print('up',flush=True);"
            "time.sleep(60)")
    ep = f"unixsock-stream/{tmp}/l.sock"
    out = {}
    for how in ("SIGKILL", "SIGSTOP"):
        a = _open([ep], [])
        ev: queue.SimpleQueue = queue.SimpleQueue()
        sub = a.liveliness().declare_subscriber("bench/alive/**", zenoh.handlers.Callback(
            lambda s, ev=ev: ev.put((s.kind, time.perf_counter()))), history=True)
        p = subprocess.Popen([sys.executable, "-c", code, ep], stdout=subprocess.PIPE)
        assert p.stdout is not None
        p.stdout.readline()
        ev.get(timeout=10)   # the token appeared
        t0 = time.perf_counter()
        os.kill(p.pid, getattr(signal, how))
        _, t1 = ev.get(timeout=10)
        out[how] = f"{(t1 - t0) * 1e3:.1f} ms"
        if how == "SIGSTOP":
            os.kill(p.pid, signal.SIGKILL)
        p.wait()
        sub.undeclare()
        a.close()
    return out


def bench_runs(tmp: str, seconds: float) -> list[tuple[str, dict]]:
    from lau_platform.config import load, replace_path
    from lau_platform.params import BenchConfig
    from lau_platform.records import Record
    from lau_platform.runtime import InProcessLink, run
    from lau_platform.system import system_of
    from lau_platform.transport.keys import Keys
    from lau_platform.transport.requests import query_telemetry
    from lau_platform.transport.session import endpoints_for, open_session
    from lau_platform.transport.zenoh_link import zenoh_link
    from sim.plant import BenchPlant, LauPlant

    base = load(BenchConfig, ROOT / "config" / "thesis_bench.toml")
    zc = dataclasses.replace(base.zenoh, listen=(f"unixsock-stream/{tmp}/run.sock",))
    base = dataclasses.replace(base, zenoh=zc)
    n = round(seconds / base.simulation.ts_s)
    rows = []
    for delay in (0, 1):
        cfg = replace_path(base, "simulation.actuation_delay_ticks", delay)
        system = system_of(cfg)

        def setpoint(c) -> None:  # type: ignore[no-untyped-def]
            c.units[0].set_setpoint_mm(2.5)
        t0 = time.perf_counter()
        run(system, BenchPlant(LauPlant(cfg, seed=cfg.meta.seed)),
            InProcessLink(system, "improved"), n, Record("b", 0, {}), setup=setpoint)
        wall_in = time.perf_counter() - t0
        lat: list[float] = []
        stop = threading.Event()
        # open mode: the polling client below holds no credential (bench_telemetry.py
        # measures the secured runtime under a query storm)
        with zenoh_link(system, tuning="improved", open_mode=True) as link:
            client = open_session(cfg.zenoh, endpoints_for(cfg.zenoh, hub=False,
                                                           listen=["none"]), mode="client")

            def poll(client=client, stop=stop, lat=lat) -> None:  # type: ignore[no-untyped-def]
                while not stop.wait(0.02):   # 50 queries/s: an operator dashboard
                    t = time.perf_counter()
                    rows_ = query_telemetry(client, Keys("bench").all_telemetry, 2.0)
                    if len(rows_) == 2:
                        lat.append(time.perf_counter() - t)
            th = threading.Thread(target=poll, daemon=True)
            th.start()
            stats = run(system, BenchPlant(LauPlant(cfg, seed=cfg.meta.seed)), link, n,
                        Record("b", 0, {}), setup=setpoint).stats
            stop.set()
            th.join()
            client.close()
        a = np.array(lat) * 1e3
        row = {"rtf_inprocess": n * cfg.simulation.ts_s / wall_in,
               "rtf_zenoh": stats["real_time_factor"],
               "us_per_tick_zenoh": stats["wall_s"] / n * 1e6,
               "deadline_misses": stats["deadline_misses"],
               "telemetry_p50_ms": float(np.percentile(a, 50)) if a.size else float("nan"),
               "telemetry_p99_ms": float(np.percentile(a, 99)) if a.size else float("nan"),
               "telemetry_queries": int(a.size)}
        rows.append((f"delay={delay}", row))
        print(f"  delay={delay}: " + "  ".join(
            f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()),
            flush=True)
    return rows


def bench_platform(tmp: str, seconds: float) -> list[tuple[str, dict]]:
    """Distributed platform (3 units, 10 kHz agents, 1 kHz coordinator): simulator here, 3
    agent processes and the coordinator process, against the same system in one process."""
    from lau_platform.records import Record
    from lau_platform.runtime import InProcessLink, run
    from lau_platform.system import load_config, system_of
    from lau_platform.transport.zenoh_link import zenoh_link
    from sim.platform_plant import PlatformPlant

    base = load_config(str(ROOT / "config" / "npps100_6d.toml"))
    zc = dataclasses.replace(base.zenoh, listen=(f"unixsock-stream/{tmp}/plat.sock",))
    rows = []
    for delay in (0, 1):
        cfg = dataclasses.replace(base, zenoh=zc, simulation=dataclasses.replace(
            base.simulation, actuation_delay_ticks=delay))
        n = round(seconds / cfg.simulation.ts_s)

        def lift(c) -> None:  # type: ignore[no-untyped-def]
            c.coordinator.set_target(z_m=2.5e-3)
        system = system_of(cfg)
        t0 = time.perf_counter()
        run(system, PlatformPlant(cfg), InProcessLink(system, "improved"), n,
            Record("b", 0, {}), setup=lift)
        wall_in = time.perf_counter() - t0
        with zenoh_link(system, tuning="improved") as link:
            st = run(system, PlatformPlant(cfg), link, n, Record("b", 0, {}), setup=lift).stats
        row = {"rtf_inprocess": n * cfg.simulation.ts_s / wall_in,
               "rtf_zenoh": st["real_time_factor"], "us_per_tick_zenoh": st["wall_s"] / n * 1e6,
               "deadline_misses": st["deadline_misses"]}
        rows.append((f"platform delay={delay}", row))
        print(f"  platform delay={delay}: " + "  ".join(
            f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()),
            flush=True)
    return rows


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--pong":
        ep, how, prio, ex, cc, ll, shm = sys.argv[2:9]
        pong(ep, how, prio, ex == "1", cc, ll == "1", shm == "1")
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000, help="round trips per case")
    ap.add_argument("--seconds", type=float, default=1.0, help="simulated s per run")
    ap.add_argument("--quick", action="store_true", help="fewer cases")
    ap.add_argument("--only", choices=("round-trip", "runs", "platform"),
                    help="only this part")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="lzb", dir="/tmp") as tmp:
        if args.only == "round-trip":
            print(json.dumps({"round_trip": dict(bench_round_trip(tmp, args.n, args.quick))}))
            return
        if args.only == "runs":
            print(json.dumps({"runs": dict(bench_runs(tmp, args.seconds))}))
            return
        if args.only == "platform":
            print(json.dumps({"platform": dict(bench_platform(tmp, args.seconds))}))
            return
        print("1. round trip, two Python processes (us)")
        rt = bench_round_trip(tmp, args.n, args.quick)
        print("2. pitfalls")
        qd = bench_queryable_drop(tmp)
        print(f"  get latency, queryable with `with query:` {qd['with_query']:.2f} ms, "
              f"without dropping the query {qd['no_drop']:.1f} ms")
        pm = bench_put_after_subscribe(tmp, 50)
        for k, v in pm.items():
            print(f"  put after the peer's declare_subscriber, {k}: {v}")
        lv = bench_liveliness(tmp)
        print(f"  liveliness DELETE after SIGKILL {lv['SIGKILL']}, after SIGSTOP {lv['SIGSTOP']}"
              " (lease 1000 ms)")
        print(f"3. distributed single-unit mm-step at 10 kHz, {args.seconds:g} s simulated")
        runs = bench_runs(tmp, args.seconds)
        print(f"4. distributed platform (3 units), {args.seconds:g} s simulated")
        plat = bench_platform(tmp, args.seconds)
    print(json.dumps({"round_trip": dict(rt), "queryable_drop_ms": qd,
                      "put_after_subscribe": pm, "liveliness": lv, "runs": dict(runs),
                      "platform": dict(plat)}))


if __name__ == "__main__":
    main()
