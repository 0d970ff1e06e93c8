"""In-process lockstep loop: the compiled stretches against the Python loop, side by side.

Run:  PYTHONPATH=$PWD python benchmarks/bench_loop.py [--seconds 3] [--reps 3] [--units 24]

Cases: the single-unit bench holding 2.555 mm (improved tuning); the 3-unit platform
(config/npps100_6d.toml) floating at 2.5 mm; a ring of ``--units`` units (the same platform,
its units on a 0.12 m ring, as benchmarks/bench_allocation.py builds it). Each case runs the
same ticks with full recording through ``InProcessLink(compiled=True)`` (the stretches of
``lau_platform.runtime.compiled``) and ``compiled=False`` (the Python loop), alternating, the
kernels loaded before; printed: the real-time factor of each (simulated / wall seconds of
``run``, median and range over ``--reps``), the ratio compiled / Python (the anchor, measured
in the same run: the machine is shared), and whether the two records are equal bit for bit.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from lau_platform.records import Record
from lau_platform.runtime import InProcessLink, run
from lau_platform.system import load_config, system_of
from sim.plant import BenchPlant, LauPlant
from sim.platform_plant import PlatformPlant

ROOT = Path(__file__).resolve().parent.parent
X0_MM = 2.555


def _bench(seconds: float) -> Callable[[bool], tuple[float, Record]]:
    cfg = load_config(str(ROOT / "config" / "thesis_bench.toml"))
    cfg = dataclasses.replace(cfg, magnetic=dataclasses.replace(cfg.magnetic,
                                                                initial_branch="up"))

    def once(compiled: bool) -> tuple[float, Record]:
        system = system_of(cfg)
        link = InProcessLink(system, "improved", compiled=compiled)
        plant = BenchPlant(LauPlant(cfg, seed=cfg.meta.seed, x0_mm=X0_MM))
        return _timed(system, plant, link, seconds,
                      lambda c: c.units[0].set_setpoint_mm(X0_MM))
    return once


def _platform(seconds: float, n_units: int | None) -> Callable[[bool], tuple[float, Record]]:
    cfg = load_config(str(ROOT / "config" / "npps100_6d.toml"))
    cfg = dataclasses.replace(cfg, units=dataclasses.replace(cfg.units, x0_mm=2.5))
    if n_units is not None:
        ang = np.deg2rad(90 + 360 * np.arange(n_units) / n_units)
        cfg = dataclasses.replace(cfg, units=dataclasses.replace(
            cfg.units, x_m=tuple(0.12 * np.cos(ang)), y_m=tuple(0.12 * np.sin(ang)),
            in_service=(True,) * n_units))

    def once(compiled: bool) -> tuple[float, Record]:
        system = system_of(cfg)
        link = InProcessLink(system, "improved", compiled=compiled)
        return _timed(system, PlatformPlant(cfg), link, seconds,
                      lambda c: c.coordinator.set_target(2.5e-3, 0.0, 0.0))
    return once


def _timed(system: Any, plant: Any, link: InProcessLink, seconds: float,
           setup: Callable[[Any], None]) -> tuple[float, Record]:
    rec = Record("bench_loop", 0, {})
    n = round(seconds / system.ts_s)
    t0 = time.perf_counter()
    res = run(system, plant, link, n, rec, setup=setup)
    wall = time.perf_counter() - t0
    assert res.stats["ticks"] == n
    return seconds / wall, rec


def _same(a: Record, b: Record) -> bool:
    return list(a.signals) == list(b.signals) and all(
        np.array_equal(a[k], b[k], equal_nan=True) for k in a.signals)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="simulated s per run")
    ap.add_argument("--reps", type=int, default=3, help="runs of each side per case")
    ap.add_argument("--units", type=int, default=24, help="units of the ring case")
    args = ap.parse_args()
    cases = [("bench, 1 unit (hold 2.555 mm)", _bench(args.seconds)),
             ("platform, 3 units + coordinator", _platform(args.seconds, None)),
             (f"ring, {args.units} units + coordinator", _platform(args.seconds, args.units))]
    load0 = os.getloadavg()[0]
    print(f"{time.strftime('%Y-%m-%d %H:%M')}, {args.seconds:g} s simulated per run, "
          f"{args.reps} runs each, alternating, {os.cpu_count()} cpus")
    print(f"{'case':<36} {'compiled RTF':>16} {'Python loop RTF':>16} {'ratio':>6} "
          f"{'same record':>12}")
    for name, once in cases:
        once(True)   # load (or compile) the kernels, outside the timed runs
        fast: list[float] = []
        slow: list[float] = []
        same = True
        for _ in range(args.reps):
            rf, rec_f = once(True)
            rs, rec_s = once(False)
            fast.append(rf)
            slow.append(rs)
            same = same and _same(rec_f, rec_s)
        mf, ms = statistics.median(fast), statistics.median(slow)
        print(f"{name:<36} {mf:6.2f} ({min(fast):.2f}-{max(fast):.2f}) "
              f"{ms:6.2f} ({min(slow):.2f}-{max(slow):.2f}) {mf / ms:6.2f} {same!s:>12}")
    print(f"load average {load0:.1f} -> {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
