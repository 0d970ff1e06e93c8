"""In-process platform: real-time factor and where the time goes (issue 5).

Run:  PYTHONPATH=$PWD python benchmarks/bench_platform.py [--seconds 3] [--config FILE]

3 units (config/npps100_6d.toml), agents at 10 kHz in platform mode, coordinator at 1 kHz,
floating hold at 2.5 mm, full recording: the runner of lau_platform/platform_runner.py as the
scenarios use it. Prints the real-time factor (simulated / wall seconds; target >= 1) and, from
a separate pass, the cost per 10 kHz tick of each part side by side (plant step, the N agent
ticks, the coordinator tick amortised over its ratio, sensors), so a slow part shows.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from agents.coordinator import UnitReport
from lau_platform.cli import load_bench_config
from lau_platform.platform_runner import build_system, run_platform
from lau_platform.records import Record

ROOT = Path(__file__).resolve().parent.parent


def _cfg(path: str):
    cfg = load_bench_config(path)
    return dataclasses.replace(cfg, units=dataclasses.replace(cfg.units, x0_mm=2.5))


def real_time_factor(path: str, seconds: float) -> tuple[float, float, float]:
    cfg = _cfg(path)
    system = build_system(cfg)
    system.coordinator.set_target(2.5e-3, 0.0, 0.0)
    n = round(seconds / cfg.simulation.ts_s)
    rec = Record("bench", cfg.meta.seed, {})
    t0, c0 = time.perf_counter(), time.process_time()
    stats = run_platform(system, n, rec)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    qp = np.percentile(np.asarray(stats.qp_solve_s) * 1e6, 50)
    return seconds / wall, seconds / cpu, float(qp)


def breakdown(path: str, seconds: float) -> dict[str, float]:
    """us per 10 kHz tick of each part (the same loop as the runner, timed piecewise)."""
    cfg = _cfg(path)
    s = build_system(cfg)
    s.coordinator.set_target(2.5e-3, 0.0, 0.0)
    n = round(seconds / cfg.simulation.ts_s)
    pc = time.perf_counter
    acc = {"sensors (units)": 0.0, "agents (all N)": 0.0, "coordinator (amortised)": 0.0,
           "plant step": 0.0}
    plant, agents, coord = s.plant, s.agents, s.coordinator
    for k in range(n):
        t0 = pc()
        frames = plant.measure()
        t1 = pc()
        cmds = [a.tick(fr) for a, fr in zip(agents, frames, strict=True)]
        t2 = pc()
        if k % s.ratio == 0:
            out = coord.tick(plant.measure_pose(), [UnitReport(*a.report()) for a in agents])
            for a, f in zip(agents, out.f_cmd, strict=True):
                a.set_platform_command_n(float(f))
        t3 = pc()
        plant.step(cmds)
        t4 = pc()
        acc["sensors (units)"] += t1 - t0
        acc["agents (all N)"] += t2 - t1
        acc["coordinator (amortised)"] += t3 - t2
        acc["plant step"] += t4 - t3
    return {k: v / n * 1e6 for k, v in acc.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="simulated seconds per pass")
    ap.add_argument("--config", default=str(ROOT / "config" / "npps100_6d.toml"))
    args = ap.parse_args()
    rtf_wall, rtf_cpu, qp50 = real_time_factor(args.config, args.seconds)
    parts = breakdown(args.config, args.seconds)
    total = sum(parts.values())
    print(f"in-process platform, {args.seconds:g} s simulated (3 units, 10 kHz agents, "
          f"1 kHz coordinator, recording on)")
    print(f"  real-time factor: {rtf_wall:.2f}x wall, {rtf_cpu:.2f}x process CPU "
          f"(target >= 1);  QP solve p50 {qp50:.1f} us")
    print(f"  {'part':<26} {'us/tick':>8} {'share':>6}")
    for k, v in parts.items():
        print(f"  {k:<26} {v:8.1f} {v / total:6.1%}")
    print(f"  {'sum (no recording)':<26} {total:8.1f}   -> {100.0 / total:.2f}x real time")


if __name__ == "__main__":
    main()
