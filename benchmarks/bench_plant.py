"""Cost of one 10 kHz plant step and the real-time factor, with yardsticks side by side.

    PYTHONPATH=. python benchmarks/bench_plant.py [--steps N] [--startup]
    NUMBA_DISABLE_JIT=1 PYTHONPATH=. python benchmarks/bench_plant.py   # the same, interpreted

Prints, in one run: the plant step (the configured substeps and twice as many), its parts
(the compiled mechanics kernel called from Python, magnetic force evaluation, DAC), a recorded
bench tick's plant work (measure, truth row, step, as the lockstep runtime calls them), and a bare
numpy 2x2 mat-vec product as a yardstick for "what one small numpy call costs" (compare
runs by the ratio to it: the machine is shared). Real-time factor = Ts / cost per step.

``--startup`` adds what the compiled kernels cost a process before its first step, each in a
fresh process: ``import numba``, then import + build + first step with an empty cache
directory (``NUMBA_CACHE_DIR``: every kernel compiled), again with that cache filled, and
interpreted (``NUMBA_DISABLE_JIT=1``: the same imports and set-up, no kernel), so the compile
and load costs are the differences to the last.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numba
import numpy as np
from yardstick import numpy_matvec_s, per_call  # benchmarks/, beside this script

from lau_platform.config import load, replace_path
from lau_platform.params import BenchConfig
from lau_platform.signals import ActuatorCommand
from sim.dac import Dac
from sim.magnetic import PreisachMagnet, build_curves
from sim.plant import BenchPlant, LauPlant, integrate_sample

ROOT = Path(__file__).resolve().parent.parent
#: Runs in a fresh process: seconds for ``import numba`` and for import + first plant step.
_STARTUP = """
import time
t0 = time.perf_counter()
import numba
t1 = time.perf_counter()
from lau_platform.config import load
from lau_platform.params import BenchConfig
from lau_platform.signals import ActuatorCommand
from sim.plant import LauPlant
plant = LauPlant(load(BenchConfig, {cfg!r}), x0_mm=2.5)
plant.step(ActuatorCommand(0, plant.initial_pressure_bar, 0.0))
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def _startup(cache_dir: str, jit: bool = True) -> tuple[float, float]:
    """(import numba s, import + build + first step s) of a fresh process using ``cache_dir``
    (``jit=False``: interpreted, the same work without compiling or loading kernels)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NUMBA_CACHE_DIR": cache_dir,
           "NUMBA_DISABLE_JIT": "0" if jit else "1"}
    code = _STARTUP.format(cfg=str(ROOT / "config" / "thesis_bench.toml"))
    out = subprocess.run([sys.executable, "-c", code], env=env, check=True, text=True,
                         capture_output=True, cwd=ROOT).stdout.split()
    return float(out[0]), float(out[1])


def startup_rows(repeats: int = 3) -> list[tuple[str, float, float]]:
    """Cold (empty cache), cached and interpreted start-up, ``repeats`` fresh processes each."""
    rows = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as d:
            rows.append(("empty cache (compile)", *_startup(d)))
            rows.append(("cache filled (load)", *_startup(d)))
            rows.append(("interpreted (NUMBA_DISABLE_JIT=1)", *_startup(d, jit=False)))
    return rows


def _bench_tick_rows(cfg: BenchConfig, cmds: list[ActuatorCommand]
                     ) -> list[tuple[str, float]]:
    """A recorded bench tick's plant work (``BenchPlant``: measure, truth_row, step), whole
    and in parts."""
    bench = BenchPlant(LauPlant(cfg, x0_mm=2.5))
    unit = bench.unit
    one = [[c] for c in cmds]
    n = len(cmds)

    def tick() -> None:
        measure, row, step = bench.measure, bench.truth_row, bench.step
        for c in one:
            row(measure())
            step(c)

    def measure() -> None:
        for _ in range(n):
            unit.tick += 1  # a new sample each call: the frame is built, not reused
            unit.measure()

    frames = bench.measure()

    def truth_row() -> None:
        row = bench.truth_row
        for _ in range(n):
            row(frames)

    return [("bench tick: measure+truth_row+step", per_call(tick, n)),
            ("  of which measure", per_call(measure, n)),
            ("  of which truth_row", per_call(truth_row, n))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000, help="steps per timing repeat")
    ap.add_argument("--startup", action="store_true",
                    help="also time the kernels' compile and cache load in fresh processes")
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
        rows.append((f"plant.step ({sub} RK4 substeps)", per_call(run, n)))
        if sub == cfg.simulation.substeps:
            # the mechanics kernel alone (the arguments plant_sample passes it)
            x, v = plant.position_speed()
            z1, z2, i0, u_p, u_i, dp = plant.begin_sample_inputs(cmds[0])
            args_k = (x, v, plant.ts_s / sub, z1, z2, i0, u_p, u_i, dp, plant.stage_table,
                      plant.sample_constants, plant.magnet_table, plant._mag.mem)

            def kernel(a: tuple = args_k) -> None:  # type: ignore[type-arg]
                for _ in range(n):
                    integrate_sample(*a)

            rows.append(("  of which integrate_sample", per_call(kernel, n)))
            rows.extend(_bench_tick_rows(c, cmds))

    mag = PreisachMagnet(build_curves(cfg.magnetic), cfg.magnetic, 2.5)
    xs = (2.5 + 1e-4 * np.random.default_rng(1).standard_normal(n)).tolist()

    def force() -> None:
        f = mag.force
        for x in xs:
            f(x)

    rows.append(("magnet.force (one RK4 stage)", per_call(force, n)))
    dac = Dac(cfg.dac.pressure_bar, "p")

    def dacs() -> None:
        for x in xs:
            dac(x)

    rows.append(("DAC quantisation", per_call(dacs, n)))
    rows.append(("numpy 2x2 @ vector (yardstick)", numpy_matvec_s(n)))
    base = rows[-1][1]
    mode = "interpreted (NUMBA_DISABLE_JIT=1)" if numba.config.DISABLE_JIT else "compiled"
    print(f"Ts = {ts * 1e6:.0f} us; best of 5 x {n} calls; plant kernels {mode}; "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"{'operation':<34} {'us/call':>9} {'x numpy 2x2':>12} {'real-time factor':>17}")
    for name, sec in rows:
        rtf = f"{ts / sec:17.1f}" if name.startswith("plant") else f"{'':>17}"
        print(f"{name:<34} {sec * 1e6:9.2f} {sec / base:12.1f} {rtf}")
    if args.startup:
        print(f"\nstart-up, fresh processes: {'':<16} {'import numba s':>15} "
              f"{'import+build+1st step s':>24}")
        for name, t_numba, t_first in startup_rows():
            print(f"{name:<43} {t_numba:15.2f} {t_first:24.2f}")


if __name__ == "__main__":
    main()
