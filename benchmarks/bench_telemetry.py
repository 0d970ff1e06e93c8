"""Telemetry storm against the lockstep loop, for docs/performance.md (one command).

    PYTHONPATH=$PWD python benchmarks/bench_telemetry.py [--seconds 1.0] [--rate 250]
        [--rounds 3] [--platform]

The distributed run (the bench, or ``--platform`` the 3-unit platform; secured, as ``launch``
runs it, and for reference in the open mode's peer mesh) with and without a foreign client
process sending ``--rate`` telemetry queries per second on ``lau/<platform>/**/telemetry``
(asynchronous gets, the operator's credential): with the protections of the config (the
hub's per-client limit, each process's telemetry cache), with the cache only, and with none.
Passes alternate in rounds (each starting with the next case) so that the machine's load
drifts alike for all. Per case: the real-time factor (simulated s / wall s) and the CPU time
the simulator process and the controller processes spend per simulated second, medians over
the rounds. ``--idle S``: the CPU the same processes spend in S s while their clock stands,
with and without the storm (the storm's own cost, nearly independent of the machine's load).
Loopback only.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lau_platform.records import Record  # noqa: E402
from lau_platform.runtime import run  # noqa: E402
from lau_platform.system import load_config, system_of  # noqa: E402
from lau_platform.transport import security as sec  # noqa: E402
from lau_platform.transport.keys import Keys  # noqa: E402
from lau_platform.transport.processes import child_env  # noqa: E402
from lau_platform.transport.session import open_client_session  # noqa: E402
from lau_platform.transport.zenoh_link import zenoh_link  # noqa: E402

#: The hub's per-client telemetry limit when it is "off" (queries/s, the top of its range).
NO_LIMIT_HZ = 100000.0
_TICKS_PER_S = os.sysconf("SC_CLK_TCK")


def storm(config: str, endpoint: str, creds: str | None, rate: float) -> None:
    """The foreign client: ``rate`` asynchronous telemetry queries per second until SIGTERM;
    prints what it sent and got as JSON."""
    import zenoh

    conf = load_config(config)
    security = sec.client_security(conf, creds, open_mode=creds is None)
    session = open_client_session(conf.zenoh, security, timeout_s=60.0, connect=[endpoint])
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    counts = {"sent": 0, "answers": 0}

    def on_reply(reply: Any) -> None:
        counts["answers"] += 1
    selector = Keys(conf.meta.platform).all_telemetry
    print("storming", flush=True)
    due = time.perf_counter()
    while not stop.is_set():
        session.get(selector, handler=zenoh.handlers.Callback(on_reply), timeout=2.0)
        counts["sent"] += 1
        due += 1.0 / rate
        wait = due - time.perf_counter()
        if wait > 0:
            stop.wait(wait)
    session.close()
    print(json.dumps(counts), flush=True)


def _children_cpu_s(storm_pid: int | None) -> float:
    """CPU seconds (user + system) of this process's living children but the storm client
    (the controllers)."""
    total = 0
    me = str(os.getpid())
    for pid in filter(str.isdigit, os.listdir("/proc")):
        if pid == str(storm_pid):
            continue
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[1] == me:   # ppid
            total += int(fields[11]) + int(fields[12])
    return total / _TICKS_PER_S


def _self_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def _setup(platform: bool) -> Any:
    if platform:
        return lambda c: c.coordinator.set_target(z_m=2.5e-3)
    return lambda c: c.units[0].set_setpoint_mm(2.5)


def one_pass(cfg: Any, config: str, creds: Path | None, seconds: float,
             rate: float | None) -> dict[str, float]:
    """One distributed run, secured with ``creds`` (None: the open mode), with a storm of
    ``rate`` queries/s (None: no storm)."""
    from sim.plant import BenchPlant, LauPlant
    from sim.platform_plant import PlatformPlant

    system = system_of(cfg)
    n = round(seconds / cfg.simulation.ts_s)
    plant = (PlatformPlant(cfg) if system.coordinated
             else BenchPlant(LauPlant(cfg, seed=cfg.meta.seed)))
    counts = {"sent": 0, "answers": 0}
    with zenoh_link(system, tuning="improved", credentials=creds,
                    open_mode=creds is None) as link:
        client = None
        if rate:
            argv = [sys.executable, __file__, "--storm", config, cfg.zenoh.listen[0],
                    str(creds or ""), str(rate)]
            client = subprocess.Popen(argv, env=child_env(), stdout=subprocess.PIPE, text=True)
            assert client.stdout is not None and client.stdout.readline().strip() == "storming"
        storm_pid = client.pid if client is not None else None
        cpu0 = (_self_cpu_s(), _children_cpu_s(storm_pid))
        t0 = time.perf_counter()
        stats = run(system, plant, link, n, Record("b", 0, {}),
                    setup=_setup(system.coordinated)).stats
        wall = time.perf_counter() - t0
        cpu1 = (_self_cpu_s(), _children_cpu_s(storm_pid))
        if client is not None:
            client.terminate()
            counts = json.loads(client.communicate(timeout=60)[0].strip().splitlines()[-1])
    sim_s = n * cfg.simulation.ts_s
    return {"rtf": sim_s / wall, "sim_cpu_ms_per_s": (cpu1[0] - cpu0[0]) / sim_s * 1e3,
            "ctl_cpu_ms_per_s": (cpu1[1] - cpu0[1]) / sim_s * 1e3,
            "misses": stats["deadline_misses"], "queries_per_s": counts["sent"] / wall,
            "answers": counts["answers"]}


def idle_pass(cfg: Any, config: str, creds: Path | None, wall_s: float,
              rate: float | None) -> dict[str, float]:
    """CPU the processes of a run spend in ``wall_s`` seconds while their clock stands (no
    ticks: what remains is the cost of the storm, and of being idle)."""
    system = system_of(cfg)
    with zenoh_link(system, tuning="improved", credentials=creds,
                    open_mode=creds is None):
        client = None
        if rate:
            argv = [sys.executable, __file__, "--storm", config, cfg.zenoh.listen[0],
                    str(creds or ""), str(rate)]
            client = subprocess.Popen(argv, env=child_env(), stdout=subprocess.PIPE, text=True)
            assert client.stdout is not None and client.stdout.readline().strip() == "storming"
        storm_pid = client.pid if client is not None else None
        cpu0 = (_self_cpu_s(), _children_cpu_s(storm_pid))
        time.sleep(wall_s)   # the quantity measured is what happens meanwhile
        cpu1 = (_self_cpu_s(), _children_cpu_s(storm_pid))
        counts = {"sent": 0, "answers": 0}
        if client is not None:
            client.terminate()
            counts = json.loads(client.communicate(timeout=60)[0].strip().splitlines()[-1])
    return {"sim_cpu_ms_per_s": (cpu1[0] - cpu0[0]) / wall_s * 1e3,
            "ctl_cpu_ms_per_s": (cpu1[1] - cpu0[1]) / wall_s * 1e3, "queries": counts["sent"],
            "answers": counts["answers"]}


def main() -> None:
    if sys.argv[1:2] == ["--storm"]:
        config, endpoint, creds, rate = sys.argv[2:6]
        storm(config, endpoint, creds or None, float(rate))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=1.0, help="simulated s per pass")
    ap.add_argument("--rate", type=float, default=250.0, help="storm queries per second")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--platform", action="store_true", help="the 3-unit platform")
    ap.add_argument("--idle", type=float, default=0.0, metavar="S",
                    help="instead: CPU cost of the storm while the clock stands, S s per pass")
    args = ap.parse_args()
    path = ROOT / "config" / ("npps100_6d.toml" if args.platform else "thesis_bench.toml")
    with tempfile.TemporaryDirectory(prefix="lzb", dir="/tmp") as tmp:
        base = load_config(str(path))
        zc = dataclasses.replace(base.zenoh, listen=(f"unixsock-stream/{tmp}/hub.sock",),
                                 startup_timeout_s=120.0)
        plain = dataclasses.replace(base, zenoh=zc)
        storm_name = f"storm {args.rate:g}/s"
        def limits(**kw: float) -> Any:
            return dataclasses.replace(base, zenoh=dataclasses.replace(zc, **kw))
        cases = {
            "no storm": (plain, None),
            "no storm, open mode (peer mesh)": (plain, None),
            f"{storm_name}, per-client limit + cache (default)": (plain, args.rate),
            f"{storm_name}, cache only": (limits(telemetry_client_rate_hz=NO_LIMIT_HZ),
                                          args.rate),
            f"{storm_name}, no protection": (limits(telemetry_client_rate_hz=NO_LIMIT_HZ,
                                                    telemetry_cache_ms=0.0), args.rate),
        }
        creds = Path(tmp) / "creds"
        sec.create_credentials(system_of(base), creds)
        results: dict[str, list[dict[str, float]]] = {k: [] for k in cases}
        items = list(cases.items())
        for r in range(args.rounds):
            # each round starts with the next case: no case always runs first
            for name, (cfg, rate) in items[r % len(items):] + items[:r % len(items)]:
                who = None if "open mode" in name else creds
                res = (idle_pass(cfg, str(path), who, args.idle, rate) if args.idle else
                       one_pass(cfg, str(path), who, args.seconds, rate))
                results[name].append(res)
                print(f"round {r}: {name}: " + "  ".join(f"{k}={v:.3g}" for k, v in res.items()),
                      flush=True)
    (_idle_table if args.idle else _table)(results)


def _idle_table(results: dict[str, list[dict[str, float]]]) -> None:
    print("\n| case (clock standing) | sim CPU ms/s | controllers CPU ms/s | queries sent | "
          "answers |")
    print("|---|---|---|---|---|")
    for name, passes in results.items():
        sim = statistics.median(p["sim_cpu_ms_per_s"] for p in passes)
        ctl = statistics.median(p["ctl_cpu_ms_per_s"] for p in passes)
        print(f"| {name} | {sim:.0f} | {ctl:.0f} | {sum(p['queries'] for p in passes):.0f} | "
              f"{sum(p['answers'] for p in passes):.0f} |")


def _table(results: dict[str, list[dict[str, float]]]) -> None:
    def med(name: str, key: str) -> float:
        return statistics.median(p[key] for p in results[name])
    ref = {k: med("no storm", k) for k in ("rtf", "sim_cpu_ms_per_s", "ctl_cpu_ms_per_s")}
    print("\n| case | RTF median (min-max) | vs no storm | sim CPU ms / sim s | "
          "controllers CPU ms / sim s | queries/s | answers | deadline misses |")
    print("|---|---|---|---|---|---|---|---|")
    for name, passes in results.items():
        rtf, sim, ctl = (med(name, k) for k in ref)
        lo, hi = min(p["rtf"] for p in passes), max(p["rtf"] for p in passes)
        print(f"| {name} | {rtf:.3f} ({lo:.3f}-{hi:.3f}) | {rtf / ref['rtf'] - 1:+.0%} | "
              f"{sim:.0f} ({sim / ref['sim_cpu_ms_per_s'] - 1:+.0%}) | {ctl:.0f} "
              f"({ctl / ref['ctl_cpu_ms_per_s'] - 1:+.0%}) | {med(name, 'queries_per_s'):.0f} | "
              f"{sum(p['answers'] for p in passes):.0f} | "
              f"{sum(p['misses'] for p in passes):.0f} |")


if __name__ == "__main__":
    main()
