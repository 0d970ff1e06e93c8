"""In-process platform: real-time factor and where the time goes.

Run:  PYTHONPATH=$PWD python benchmarks/bench_platform.py [--seconds 3] [--config FILE]
      PYTHONPATH=$PWD python benchmarks/bench_platform.py --step-only [--steps N]

``--step`` / ``--step-only`` first time one plant step alone (``PlatformPlant.step``, floating
hold at 2.5 mm, best of 5 x N steps), with its compiled sample kernel called from Python where
there is one, side by side with a bare numpy 2x2 mat-vec product as the yardstick (compare
runs by the ratio to it: the machine is shared). The plant is used through its public API
only, so the same script times another checkout: ``PYTHONPATH=<checkout> python
benchmarks/bench_platform.py --step-only``.

3 units (config/npps100_6d.toml), agents at 10 kHz in platform mode, coordinator at 1 kHz,
floating hold at 2.5 mm, full recording: the runtime's lockstep loop as the scenarios use it.
Prints the real-time factor (simulated / wall seconds; target >= 1) and, from a separate
pass, the cost per 10 kHz tick of each part side by side (plant step, the N agent ticks, the
coordinator tick amortised over its ratio, sensors, the loop itself), so a slow part shows.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from yardstick import numpy_matvec_s, per_call  # benchmarks/, beside this script

from lau_platform.records import Record
from lau_platform.runtime import Controls, InProcessLink, run
from lau_platform.signals import ActuatorCommand
from lau_platform.system import load_config, system_of
from sim import platform_plant
from sim.platform_plant import PlatformPlant

ROOT = Path(__file__).resolve().parent.parent


def _cfg(path: str):
    cfg = load_config(path)
    return dataclasses.replace(cfg, units=dataclasses.replace(cfg.units, x0_mm=2.5))


def _system(path: str):  # type: ignore[no-untyped-def]
    cfg = _cfg(path)
    system = system_of(cfg)
    return cfg, system, PlatformPlant(cfg), InProcessLink(system, "improved")


def _target(c: Controls) -> None:
    c.coordinator.set_target(2.5e-3, 0.0, 0.0)


def real_time_factor(path: str, seconds: float) -> tuple[float, float, float]:
    cfg, system, plant, link = _system(path)
    n = round(seconds / cfg.simulation.ts_s)
    rec = Record("bench", cfg.meta.seed, {})
    t0, c0 = time.perf_counter(), time.process_time()
    result = run(system, plant, link, n, rec, setup=_target)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    qp = np.percentile(np.asarray(result.qp_solve_s) * 1e6, 50)
    return seconds / wall, seconds / cpu, float(qp)


def _timed(acc: dict[str, float], key: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    pc = time.perf_counter

    def wrapper(*args: Any) -> Any:
        t0 = pc()
        out = fn(*args)
        acc[key] += pc() - t0
        return out
    return wrapper


def breakdown(path: str, seconds: float) -> dict[str, float]:
    """us per 10 kHz tick of each part: the runtime's own loop (no recording), with its
    calls into the plant, the agents and the coordinator timed."""
    cfg, system, plant, link = _system(path)
    n = round(seconds / cfg.simulation.ts_s)
    acc = {"sensors (units)": 0.0, "agents (all N)": 0.0, "coordinator (amortised)": 0.0,
           "plant step": 0.0}
    plant.measure = _timed(acc, "sensors (units)", plant.measure)  # type: ignore[method-assign]
    plant.step = _timed(acc, "plant step", plant.step)  # type: ignore[method-assign]
    for h in link.hosts:
        h.tick = _timed(acc, "agents (all N)", h.tick)  # type: ignore[method-assign]
    assert link.coordinator is not None
    c = link.coordinator
    c.tick = _timed(acc, "coordinator (amortised)", c.tick)  # type: ignore[method-assign]
    t0 = time.perf_counter()
    run(system, plant, link, n, None, setup=_target)
    acc["loop overhead"] = time.perf_counter() - t0 - sum(acc.values())
    return {k: v / n * 1e6 for k, v in acc.items()}



def step_rows(path: str, n: int) -> list[tuple[str, float]]:
    """us per call: the plant step, its compiled sample kernel (if any), the yardstick."""
    cfg = _cfg(path)
    plant = PlatformPlant(cfg)
    rng = np.random.default_rng(0)
    p0 = [u.initial_pressure_bar for u in plant.units]
    dp = (1e-3 * rng.standard_normal((n, plant.n))).tolist()
    cmds = [[ActuatorCommand(k, p + d, 0.0) for p, d in zip(p0, row, strict=True)]
            for k, row in enumerate(dp)]

    def steps() -> None:
        step = plant.step
        for c in cmds:
            step(c)

    steps()
    rows = [(f"plant.step ({plant.n} units, {cfg.simulation.substeps} RK4 substeps)",
             per_call(steps, n))]
    kernel = getattr(platform_plant, "integrate_platform_sample", None)
    if kernel is not None:
        args_k = (*plant.pose, 0.0, 0.0, 0.0, plant._h, plant._act, plant.stages,
                  plant.body_params, plant.unit_params, plant.tables, plant.mems, plant._hv)

        def kern(a: tuple = args_k) -> None:  # type: ignore[type-arg]
            for _ in range(n):
                kernel(*a)

        rows.append(("  of which integrate_platform_sample", per_call(kern, n)))
    rows.append(("numpy 2x2 @ vector (yardstick)", numpy_matvec_s(n)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="simulated seconds per pass")
    ap.add_argument("--config", default=str(ROOT / "config" / "npps100_6d.toml"))
    ap.add_argument("--step", action="store_true", help="also time one plant step alone")
    ap.add_argument("--step-only", action="store_true", help="only time one plant step")
    ap.add_argument("--steps", type=int, default=20000, help="steps per timing repeat")
    args = ap.parse_args()
    if args.step or args.step_only:
        rows = step_rows(args.config, args.steps)
        base = rows[-1][1]
        print(f"platform plant step ({Path(args.config).name}), best of 5 x {args.steps}")
        print(f"  {'operation':<44} {'us/call':>8} {'x numpy 2x2':>12}")
        for name, t in rows:
            print(f"  {name:<44} {t * 1e6:8.2f} {t / base:12.1f}")
        if args.step_only:
            return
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
