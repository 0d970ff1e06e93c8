"""Tail latency of one agent tick: p50, p99, p99.9 and max over 10^6 ticks, beside two anchors.

Run: ``PYTHONPATH=. python benchmarks/bench_tail.py [--ticks 1000000] [--tuning improved]
[--no-gc]`` (needs the ``bench`` extra: filterpy).

The agent runs closed loop against the simulated bench at the operating point (the ``hold``
scenario's start: 2.555 mm, chamber at the holding pressure), so its state moves as in a real
hold; only ``agent.tick(frame)`` is timed (``perf_counter_ns`` around the call), never the
plant step. On a shared machine one absolute time means little, so two anchors are timed in the
same run, interleaved with the agent in blocks (``BLOCK`` agent ticks, then ``BLOCK //
ANCHOR_EVERY`` calls of each anchor), so that all three see the same machine load:

* filterpy's ``ExtendedKalmanFilter`` predict + update on the same 4-state model (4.25),
  (4.32)-(4.35): the anchor of the agent-tick tables in docs/performance.md;
* one fixed numpy operation, the covariance prediction ``F @ P @ F.T + Q`` on 4x4 arrays.

Printed: the percentiles of each, the agent's ratio to each anchor at every percentile, the
load average before and after, and whether the garbage collector ran (``--no-gc`` switches it
off during the timed loop, to show its share of the tail).
"""

from __future__ import annotations

import argparse
import datetime
import gc
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from agents.lau_agent import LauAgent
from lau_platform.config import load
from lau_platform.design import derive_design
from lau_platform.disturbance_observer import jacobian_a21, lau_rhs_nm
from lau_platform.params import BenchConfig
from sim.plant import LauPlant

ROOT = Path(__file__).resolve().parent.parent
#: Agent ticks per block; after each block every anchor runs BLOCK // ANCHOR_EVERY times.
BLOCK = 1000
ANCHOR_EVERY = 10
#: The hold scenario's operating point (mm).
X_OP_MM = 2.555
PERCENTILES = (50.0, 99.0, 99.9)


def _filterpy_step(cfg: BenchConfig, tuning: str) -> Callable[[], None]:
    """One filterpy EKF predict + update of the agent's model (as benchmarks/bench_agent.py)."""
    from filterpy.kalman import ExtendedKalmanFilter

    d = derive_design(cfg, tuning).ekf
    ekf = ExtendedKalmanFilter(dim_x=4, dim_z=1)
    ekf.x = np.array([[X_OP_MM * 1e6], [0.0], [0.0], [0.0]])
    ekf.P = np.diag(d.q)
    ekf.Q = np.diag(d.q)
    ekf.R = np.array([[d.r]])
    ts = d.ts_s
    noise = np.random.default_rng(0).standard_normal(4096) * 0.3
    j = [0]

    def hx(x: np.ndarray) -> np.ndarray:
        return x[:1]

    def hjac(x: np.ndarray) -> np.ndarray:
        return np.array([[1.0, 0.0, 0.0, 0.0]])

    def step() -> None:
        x = ekf.x[:, 0]
        a = np.array([[0, 1, 0, 0], [jacobian_a21(x[0], 0.0, d), -d.c_damp / d.mass_kg,
                                     1e9 / d.mass_kg, 0], [0, 0, 0, 1], [0, 0, 0, 0]])
        ekf.F = np.eye(4) + a * ts
        acc = lau_rhs_nm(x[0], x[1], x[2], 0.47, 0.0, d)
        ekf.x = ekf.x + np.array([[x[1]], [acc], [x[3]], [0.0]]) * ts
        ekf.P = ekf.F @ ekf.P @ ekf.F.T + ekf.Q
        ekf.update(np.array([[X_OP_MM * 1e6 + noise[j[0] & 4095]]]), hjac, hx)
        j[0] += 1

    return step


def _numpy_step() -> Callable[[], None]:
    """The fixed numpy operation: P- = F P F^T + Q on 4x4 arrays."""
    f = np.eye(4) + 1e-4 * np.triu(np.ones((4, 4)), 1)
    p = np.diag([1e9, 1e11, 1e3, 1e2])
    q = p.copy()

    def step() -> None:
        f @ p @ f.T + q       # the result is discarded: only the call is timed

    return step


def measure(ticks: int, tuning: str) -> dict[str, np.ndarray]:
    """Per-call times in ns: the agent's ticks and both anchors', interleaved (module doc)."""
    cfg = load(BenchConfig, ROOT / "config" / "thesis_bench.toml")
    plant = LauPlant(cfg, x0_mm=X_OP_MM)
    agent = LauAgent(cfg, tuning=tuning)
    agent.set_setpoint_mm(X_OP_MM)
    anchors = {"filterpy EKF step": _filterpy_step(cfg, tuning), "numpy F P F^T + Q": _numpy_step()}
    per_block = BLOCK // ANCHOR_EVERY
    n_anchor = (ticks // BLOCK) * per_block
    t_agent = np.empty(ticks, dtype=np.int64)
    t_anchor = {k: np.empty(n_anchor, dtype=np.int64) for k in anchors}
    clock = time.perf_counter_ns
    a = 0
    for k in range(ticks):
        frame = plant.measure()
        t0 = clock()
        cmd = agent.tick(frame)
        t_agent[k] = clock() - t0
        plant.step(cmd)
        if (k + 1) % BLOCK == 0 and a < n_anchor:
            for name, fn in anchors.items():
                out = t_anchor[name]
                for i in range(a, a + per_block):
                    t0 = clock()
                    fn()
                    out[i] = clock() - t0
            a += per_block
    return {"agent tick": t_agent, **t_anchor}


def report(times: dict[str, np.ndarray]) -> None:
    """Print percentiles (µs) and the agent's ratio to each anchor at every percentile."""
    stats = {name: [*np.percentile(t, PERCENTILES), float(np.max(t))]
             for name, t in times.items()}
    cols = [f"p{p:g}" for p in PERCENTILES] + ["max"]
    print(f"{'':<24} {'n':>9} " + " ".join(f"{c:>10}" for c in cols) + "   (us)")
    for name, vals in stats.items():
        print(f"{name:<24} {times[name].size:>9} " + " ".join(f"{v / 1e3:>10.2f}" for v in vals))
    agent = stats["agent tick"]
    for name, vals in stats.items():
        if name != "agent tick":
            print(f"{'agent / ' + name:<34} " + " ".join(
                f"{x / y:>10.3f}" for x, y in zip(agent, vals, strict=True)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=1_000_000)
    ap.add_argument("--tuning", choices=("thesis", "improved"), default="improved")
    ap.add_argument("--no-gc", action="store_true", help="garbage collector off while timing")
    args = ap.parse_args()
    load0 = os.getloadavg()
    if args.no_gc:
        gc.disable()
    t0 = time.perf_counter()
    times = measure(args.ticks, args.tuning)
    wall = time.perf_counter() - t0
    gc.enable()
    load1 = os.getloadavg()
    print(f"{datetime.datetime.now():%Y-%m-%d %H:%M}, {args.tuning} tuning, {args.ticks} ticks "
          f"closed loop (hold at {X_OP_MM} mm), gc {'off' if args.no_gc else 'on'}, "
          f"{wall:.0f} s wall, load average {load0[0]:.1f} -> {load1[0]:.1f}, "
          f"{os.cpu_count()} cpus")
    report(times)


if __name__ == "__main__":
    main()
