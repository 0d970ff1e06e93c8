"""How soon ``lau-platform demo`` starts simulating: process start to its first plant sample.

    PYTHONPATH=. python benchmarks/bench_startup.py [--runs N]

Each run is a fresh process running the demo's own entry point (``lau_platform.cli.main``,
``demo --no-plot``) with the kernels' numba cache as it is (run the demo once first, or the
first run includes compiling them); the process reports its first platform plant sample on
stdout and is ended there. Timed from ``Popen`` to that line, so interpreter start, imports,
config, the control design and the first tick's set-up are all in it. Yardstick in the same
run, also a fresh process each: ``python -c "import numpy, scipy.signal"`` (what any
scipy-based program pays before its first line). Prints median and spread of both and their
ratio.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: The demo, reporting its first plant sample; the parent ends it there.
_DEMO = """
import sys
import sim.platform_plant as pp
step = pp.PlatformPlant.step
def first(self, *a, **k):
    print("first-sample", flush=True)
    pp.PlatformPlant.step = step
    return step(self, *a, **k)
pp.PlatformPlant.step = first
from lau_platform.cli import main
main(["demo", "--no-plot", "--out", sys.argv[1]])
"""
_YARDSTICK = "import numpy, scipy.signal; print('first-sample', flush=True)"
#: No run may take longer than this, s (a hung child fails the benchmark, never blocks it).
TIMEOUT_S = 120.0


def _time_to_line(code: str, *args: str) -> float:
    """Seconds from starting ``python -c code args`` to its ``first-sample`` line."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", code, *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert proc.stdout is not None
        deadline = t0 + TIMEOUT_S
        for line in proc.stdout:
            if line.strip() == "first-sample":
                return time.perf_counter() - t0
            if time.perf_counter() > deadline:
                break
        raise SystemExit(f"bench_startup: no first sample within {TIMEOUT_S:g} s "
                         f"(exit code {proc.poll()})")
    finally:
        proc.kill()
        proc.wait(timeout=TIMEOUT_S)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="runs of each (default 5)")
    args = ap.parse_args()
    demo: list[float] = []
    anchor: list[float] = []
    with tempfile.TemporaryDirectory() as out:
        for _ in range(args.runs):           # interleaved: both see the same machine load
            anchor.append(_time_to_line(_YARDSTICK))
            demo.append(_time_to_line(_DEMO, out))
    for name, xs in (("demo: process start to first plant sample", demo),
                     ("yardstick: python -c 'import numpy, scipy.signal'", anchor)):
        print(f"{name:<52} median {statistics.median(xs):6.3f} s  "
              f"(min {min(xs):.3f}, max {max(xs):.3f}; {len(xs)} runs)")
    ratio = statistics.median(demo) / statistics.median(anchor)
    print(f"ratio demo / yardstick (medians): {ratio:.2f}")


if __name__ == "__main__":
    main()
