"""Cost of one 10 kHz plant step and the real-time factor, with yardsticks side by side.

    PYTHONPATH=. python benchmarks/bench_plant.py [--steps N]

Prints, in one run: the plant step (the configured substeps and twice as many), its parts
(magnetic force evaluation, DAC), and a bare numpy 2x2 mat-vec product as a yardstick for
"what one small numpy call costs". Real-time factor = Ts / cost per step.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from lau_platform.config import load, replace_path
from lau_platform.params import BenchConfig
from lau_platform.signals import ActuatorCommand
from sim.dac import Dac
from sim.magnetic import PreisachMagnet, build_curves
from sim.plant import LauPlant

ROOT = Path(__file__).resolve().parent.parent


def _per_call(fn: Callable[[], None], n: int, repeats: int = 5) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000, help="steps per timing repeat")
    args = ap.parse_args()
    n = args.steps
    cfg = load(BenchConfig, ROOT / "config" / "thesis_bench.toml")
    ts = cfg.simulation.ts_s
    rows: list[tuple[str, float]] = []

    for sub in (cfg.simulation.substeps, 2 * cfg.simulation.substeps):
        c = replace_path(cfg, "simulation.substeps", sub)
        plant = LauPlant(c, x0_mm=2.5)
        rng = np.random.default_rng(0)
        p = (plant.initial_pressure_bar + 1e-3 * rng.standard_normal(n)).tolist()
        cmds = [ActuatorCommand(k, p[k], 0.0) for k in range(n)]

        def run(plant: LauPlant = plant, cmds: list[ActuatorCommand] = cmds) -> None:
            step = plant.step
            for cmd in cmds:
                step(cmd)

        run()
        rows.append((f"plant.step ({sub} RK4 substeps)", _per_call(run, n)))

    mag = PreisachMagnet(build_curves(cfg.magnetic), cfg.magnetic, 2.5)
    xs = (2.5 + 1e-4 * np.random.default_rng(1).standard_normal(n)).tolist()

    def force() -> None:
        f = mag.force
        for x in xs:
            f(x)

    rows.append(("magnet.force (one RK4 stage)", _per_call(force, n)))
    dac = Dac(cfg.dac.pressure_bar, "p")

    def dacs() -> None:
        for x in xs:
            dac(x)

    rows.append(("DAC quantisation", _per_call(dacs, n)))
    a = np.array([[0.99996, 9.9418e-5], [-0.89490, 0.98836]])
    v = np.array([0.1, 0.0])

    def matvec() -> None:
        w = v
        for _ in range(n):
            w = a @ w

    rows.append(("numpy 2x2 @ vector (yardstick)", _per_call(matvec, n)))
    base = rows[-1][1]
    print(f"Ts = {ts * 1e6:.0f} us; best of 5 x {n} calls")
    print(f"{'operation':<34} {'us/call':>9} {'x numpy 2x2':>12} {'real-time factor':>17}")
    for name, sec in rows:
        rtf = f"{ts / sec:17.1f}" if name.startswith("plant") else f"{'':>17}"
        print(f"{name:<34} {sec * 1e6:9.2f} {sec / base:12.1f} {rtf}")


if __name__ == "__main__":
    main()
