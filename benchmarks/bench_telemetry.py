"""Telemetry storm against the lockstep loop, for docs/performance.md (one command).

    PYTHONPATH=$PWD python benchmarks/bench_telemetry.py [--seconds 1.0] [--rate 250]
        [--rounds 3] [--platform]

The distributed run (the bench, or ``--platform`` the 3-unit platform; secured, as ``launch``
runs it, and for reference in the open mode's peer mesh) with and without a foreign client
sending ``--rate`` telemetry queries per second on ``lau/<platform>/**/telemetry``
(asynchronous gets, the operator's credential), with the telemetry cache and rate limit of the
config and with both switched off (cache 0 ms, no limit). Passes alternate in rounds so that
the machine's load drifts alike for all; the real-time factors (simulated s / wall s) are
reported as medians. Loopback only.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lau_platform.records import Record  # noqa: E402
from lau_platform.runtime import run  # noqa: E402
from lau_platform.system import load_config, system_of  # noqa: E402
from lau_platform.transport import security as sec  # noqa: E402
from lau_platform.transport.keys import Keys  # noqa: E402
from lau_platform.transport.session import open_client_session  # noqa: E402
from lau_platform.transport.zenoh_link import zenoh_link  # noqa: E402

#: Largest telemetry rate a process answers when the limit is "off" (queries/s).
NO_LIMIT_HZ = 100000.0


def _storm(session: zenoh.Session, selector: str, rate: float, stop: threading.Event,
           counts: dict[str, int]) -> None:
    def on_reply(reply: Any) -> None:
        counts["ok" if reply.ok is not None else "busy"] += 1

    period = 1.0 / rate
    due = time.perf_counter()
    while not stop.is_set():
        session.get(selector, handler=zenoh.handlers.Callback(on_reply), timeout=2.0)
        counts["sent"] += 1
        due += period
        wait = due - time.perf_counter()
        if wait > 0:
            stop.wait(wait)


def _setup(platform: bool) -> Any:
    if platform:
        return lambda c: c.coordinator.set_target(z_m=2.5e-3)
    return lambda c: c.units[0].set_setpoint_mm(2.5)


def one_pass(cfg: Any, creds: Path | None, seconds: float,
             rate: float | None) -> dict[str, float]:
    """RTF of one distributed run, secured with ``creds`` (None: the open mode), with a storm
    of ``rate`` queries/s (None: no storm)."""
    from sim.plant import BenchPlant, LauPlant
    from sim.platform_plant import PlatformPlant

    system = system_of(cfg)
    n = round(seconds / cfg.simulation.ts_s)
    plant = (PlatformPlant(cfg) if system.coordinated
             else BenchPlant(LauPlant(cfg, seed=cfg.meta.seed)))
    counts = {"sent": 0, "ok": 0, "busy": 0}
    with zenoh_link(system, tuning="improved", credentials=creds,
                    open_mode=creds is None) as link:
        stop = threading.Event()
        client, th = None, None
        if rate:
            client = open_client_session(cfg, sec.client_security(cfg, creds,
                                                                  open_mode=creds is None),
                                         timeout_s=30.0)
            th = threading.Thread(target=_storm, args=(client, Keys(system.platform)
                                                       .all_telemetry, rate, stop, counts))
            th.start()
        try:
            t0 = time.perf_counter()
            stats = run(system, plant, link, n, Record("b", 0, {}),
                        setup=_setup(system.coordinated)).stats
            wall = time.perf_counter() - t0
        finally:
            stop.set()
            if th is not None:
                th.join()
            if client is not None:
                client.close()
    return {"rtf": n * cfg.simulation.ts_s / wall, "misses": stats["deadline_misses"],
            "queries_per_s": counts["sent"] / wall, "ok": counts["ok"], "busy": counts["busy"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=1.0, help="simulated s per pass")
    ap.add_argument("--rate", type=float, default=250.0, help="storm queries per second")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--platform", action="store_true", help="the 3-unit platform")
    args = ap.parse_args()
    path = ROOT / "config" / ("npps100_6d.toml" if args.platform else "thesis_bench.toml")
    with tempfile.TemporaryDirectory(prefix="lzb", dir="/tmp") as tmp:
        base = load_config(str(path))
        zc = dataclasses.replace(base.zenoh, listen=(f"unixsock-stream/{tmp}/hub.sock",),
                                 startup_timeout_s=120.0)
        plain = dataclasses.replace(base, zenoh=zc)
        cases = {
            "no storm": (plain, None),
            "no storm, open mode (peer mesh)": (plain, None),
            f"storm {args.rate:g}/s, cache + limit (default)": (plain, args.rate),
            f"storm {args.rate:g}/s, no cache, no limit": (dataclasses.replace(
                base, zenoh=dataclasses.replace(zc, telemetry_cache_ms=0.0,
                                                telemetry_rate_hz=NO_LIMIT_HZ)), args.rate),
        }
        creds = Path(tmp) / "creds"
        sec.create_credentials(system_of(base), creds)
        results: dict[str, list[dict[str, float]]] = {k: [] for k in cases}
        for r in range(args.rounds):
            for name, (cfg, rate) in cases.items():
                res = one_pass(cfg, None if "open mode" in name else creds, args.seconds,
                               rate)
                results[name].append(res)
                print(f"round {r}: {name}: " + "  ".join(f"{k}={v:.3g}" for k, v in res.items()),
                      flush=True)
    ref = statistics.median(p["rtf"] for p in results["no storm"])
    print("\n| case | RTF (median) | vs no storm | queries/s sent | answered / busy (last) |")
    print("|---|---|---|---|---|")
    for name, passes in results.items():
        rtf = statistics.median(p["rtf"] for p in passes)
        q = statistics.median(p["queries_per_s"] for p in passes)
        print(f"| {name} | {rtf:.3f} | {rtf / ref - 1:+.0%} | {q:.0f} | "
              f"{passes[-1]['ok']:.0f} / {passes[-1]['busy']:.0f} |")


if __name__ == "__main__":
    main()
