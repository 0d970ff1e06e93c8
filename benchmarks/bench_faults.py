"""Frame faults against the distributed 3-unit platform holding z = 2.5 mm, for docs/faults.md
(one command).

    PYTHONPATH=$PWD python benchmarks/bench_faults.py [--seconds 0.3] [--settle 0.1]
        [--timeout-ms 100] [--only none,drop1,drop10,delay2] [--json FILE]

The platform of ``config/npps100_6d.toml`` (simulator in this process, one agent process per
unit, the coordinator process, secured as ``launch`` runs it; hub on a unix socket in a fresh
temporary folder) floats at 2.5 mm from tick 0 (``tests/platform_harness.RunningPlatform``).
Every case is a fresh platform with ``[zenoh.faults]`` on all frame kinds (sensor, actuator,
pose, report, force) in every process: none (the anchor, measured in the same run), 1 % and
10 % drop, and 2 ms delay spikes on 1 % of the frames. After ``--settle`` simulated seconds the
window of ``--seconds`` is measured: z / rx / ry peak-to-peak and standard deviation of the
true pose (the steady-state metrics of ``platform-hold``), the deadline misses of each
process (telemetry counters: the simulator's missing actuator frames, the agents' missing force
commands, the coordinator's missing poses/reports), what was injected and rejected, and the
real-time factor (simulated s / wall s). Each figure is also printed as a ratio to the anchor.

``--timeout-ms`` is ``zenoh.lockstep_timeout_ms`` of every case (the anchor too): a lost frame
costs one such wait, so the default 250 ms would make the 10 % drop case last ~10 min per
0.1 simulated s. It must stay well above the coordinator period in wall time (10 agent ticks,
~10-15 ms at 0.1x real time) and above the machine's scheduling stalls: with 10 ms the
anchor itself misses deadlines on most ticks (docs/faults.md).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lau_platform.params import FRAME_KINDS, FrameFaultsConfig  # noqa: E402
from tests.platform_harness import RunningPlatform, platform_config  # noqa: E402

#: The cases: name -> FrameFaultsConfig fields (kinds: all frame kinds, unless none).
CASES: dict[str, dict[str, float]] = {
    "none": {},
    "drop1": {"drop_fraction": 0.01},
    "drop10": {"drop_fraction": 0.10},
    "delay2": {"delay_fraction": 0.01, "delay_ms": 2.0},
}
LABELS = {"none": "no faults (anchor)", "drop1": "1 % drop", "drop10": "10 % drop",
          "delay2": "2 ms delay on 1 %"}
#: Longest wall time of one case (s): a stuck platform fails the case, not the machine.
CASE_WALL_S = 600.0


def _misses(tel: dict[str, dict[str, Any]]) -> dict[str, int]:
    """Deadline misses by process kind from one telemetry snapshot."""
    agents = [t for n, t in tel.items() if n.startswith("agent/")]
    return {
        "sim": int(tel["sim/sim"]["counters"]["deadline_misses"]),
        "agents": sum(int(t["counters"]["deadline_misses"]) for t in agents),
        "coordinator": int(tel["coordinator/coord"]["counters"]["deadline_misses"]),
    }


def _sum_counts(tel: dict[str, dict[str, Any]], field: str) -> dict[str, int]:
    out: dict[str, int] = {}
    for t in tel.values():
        for k, v in (t.get(field) or {}).items():
            out[k] = out.get(k, 0) + int(v)
    return out


def _rejected(tel: dict[str, dict[str, Any]]) -> int:
    return sum(int(t["counters"]["rejected"]) for t in tel.values())


def run_case(name: str, seconds: float, settle_s: float, timeout_ms: float) -> dict[str, Any]:
    fields = CASES[name]
    faults = FrameFaultsConfig(kinds=FRAME_KINDS if fields else (), **fields)
    with tempfile.TemporaryDirectory(prefix="lbf", dir="/tmp") as d:
        cfg = platform_config(Path(d), lockstep_timeout_ms=timeout_ms, faults=faults)
        ts = cfg.simulation.ts_s
        k0 = round(settle_s / ts)
        n = round(seconds / ts)
        with RunningPlatform(cfg) as p:
            p.wait_tick(k0, CASE_WALL_S)
            tel0 = p.telemetry()
            since, t0 = len(p.plant.trace), time.monotonic()
            p.wait_tick(p.tick + n, CASE_WALL_S)
            wall = time.monotonic() - t0
            tel1 = p.telemetry()
            pose = p.plant.pose_array(since)
            heights = np.array([h for *_, h in p.plant.trace[since:]])
    m0, m1 = _misses(tel0), _misses(tel1)
    z = pose[:, 1] - 2.5e6
    rx, ry = pose[:, 2], pose[:, 3]
    ticks = pose.shape[0]
    return {
        "case": name,
        "faults": fields,
        "ticks": ticks,
        "wall_s": wall,
        "rtf": ticks * ts / wall,
        "z_p2p_nm": float(np.ptp(z)), "z_std_nm": float(np.std(z)),
        "z_mean_nm": float(np.mean(z)),
        "rx_p2p_nrad": float(np.ptp(rx)), "rx_std_nrad": float(np.std(rx)),
        "ry_p2p_nrad": float(np.ptp(ry)), "ry_std_nrad": float(np.std(ry)),
        "unit_height_range_mm": [float(heights.min() * 1e3), float(heights.max() * 1e3)],
        "misses": {k: m1[k] - m0[k] for k in m1},
        "misses_total": sum(m1[k] - m0[k] for k in m1),
        "injected": {k: v - _sum_counts(tel0, "faults_injected").get(k, 0)
                     for k, v in _sum_counts(tel1, "faults_injected").items()},
        "rejected": _rejected(tel1) - _rejected(tel0),
        "in_service": tel1["coordinator/coord"]["coordinator"].get("in_service"),
        "coordinator_ticks": int(tel1["coordinator/coord"]["coordinator_ticks"])
        - int(tel0["coordinator/coord"]["coordinator_ticks"]),
    }


COLUMNS = (("z_p2p_nm", "z p2p nm"), ("z_std_nm", "z std nm"), ("rx_p2p_nrad", "rx p2p nrad"),
           ("rx_std_nrad", "rx std nrad"), ("ry_p2p_nrad", "ry p2p nrad"),
           ("ry_std_nrad", "ry std nrad"), ("misses_total", "misses"), ("rtf", "RTF"))


def table(results: list[dict[str, Any]]) -> list[str]:
    """Markdown table: each figure and, in brackets, its ratio to the anchor."""
    anchor = next((r for r in results if r["case"] == "none"), None)
    head = "| case | " + " | ".join(h for _, h in COLUMNS) + " | misses sim / agents / coord |"
    lines = [head, "|" + "---|" * (len(COLUMNS) + 2)]
    for r in results:
        cells = []
        for key, _ in COLUMNS:
            v = float(r[key])
            cell = f"{v:.3g}" if key != "misses_total" else f"{int(v)}"
            if anchor is not None and r is not anchor and float(anchor[key]) > 0:
                cell += f" ({v / float(anchor[key]):.2f}x)"
            cells.append(cell)
        m = r["misses"]
        lines.append(f"| {LABELS[r['case']]} | " + " | ".join(cells)
                     + f" | {m['sim']} / {m['agents']} / {m['coordinator']} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=0.3, help="measured simulated s per case")
    ap.add_argument("--settle", type=float, default=0.1, help="simulated s before the window")
    ap.add_argument("--timeout-ms", type=float, default=100.0,
                    help="zenoh.lockstep_timeout_ms of every case")
    ap.add_argument("--only", default=",".join(CASES), help="comma-separated cases")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = ap.parse_args(argv)
    names = [c for c in args.only.split(",") if c]
    for c in names:
        if c not in CASES:
            ap.error(f"unknown case {c!r} (expected one of {', '.join(CASES)})")
    t_start = time.monotonic()
    results = []
    for name in names:
        r = run_case(name, args.seconds, args.settle, args.timeout_ms)
        results.append(r)
        print(f"{name}: {r['ticks']} ticks in {r['wall_s']:.1f} s (RTF {r['rtf']:.3f}), "
              f"z p2p {r['z_p2p_nm']:.2f} nm, misses {r['misses']}, injected "
              f"{r['injected']}, rejected {r['rejected']}, coordinator ticks "
              f"{r['coordinator_ticks']}, in service {r['in_service']}", flush=True)
    print()
    print(f"frame faults on {', '.join(FRAME_KINDS)}; window {args.seconds:g} s after "
          f"{args.settle:g} s; lockstep timeout {args.timeout_ms:g} ms; "
          f"total wall {time.monotonic() - t_start:.0f} s")
    for line in table(results):
        print(line)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
