"""Cost of one ``Coordinator.tick`` against a numpy anchor measured in the same run.

Run:  PYTHONPATH=$PWD python benchmarks/bench_coordinator.py [--ticks 5000] [--config PATH]

The anchor is a 3 x 3 matrix-vector product (numpy dispatch on a tiny array): the ratio
tick / anchor compares runs on a shared machine better than the microseconds do. Ideal
reports, no plant; the first ticks (start, kernels loading) are not counted.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from agents.coordinator import Coordinator, UnitReport
from lau_platform.errors import UsageError
from lau_platform.platform_params import PlatformConfig
from lau_platform.system import load_config

ROOT = Path(__file__).resolve().parent.parent
#: Ticks not counted at the start (profiles starting, kernels loading).
SKIP = 500


def measure(config: str, ticks: int) -> tuple[float, float, float]:
    """Median tick, QP solve and anchor time (us) over ``ticks`` alternating calls."""
    cfg = load_config(config)
    if not isinstance(cfg, PlatformConfig):
        raise UsageError(f"config: expected a platform configuration, got {config}")
    c = Coordinator(cfg)
    c.set_initial_forces()
    c.set_target(z_m=2.5e-3, rx_rad=10e-6)
    reps = [UnitReport(2.5, 0.0, 0.0) for _ in range(cfg.n_units)]
    m, v = np.random.default_rng(0).random((3, 3)), np.ones(3)
    t_tick, t_qp, t_anchor = [], [], []
    for k in range(SKIP + ticks):
        pose = (2.5e-3 + 1e-9 * np.sin(k / 20), 0.0, 0.0)
        t0 = time.perf_counter()
        out = c.tick(pose, reps)
        t1 = time.perf_counter()
        for _ in range(10):
            m @ v
        t2 = time.perf_counter()
        t_tick.append(t1 - t0)
        t_anchor.append((t2 - t1) / 10)
        t_qp.append(out.allocation.solve_time_s)
    tick, qp, anchor = (float(np.median(t[SKIP:])) * 1e6 for t in (t_tick, t_qp, t_anchor))
    return tick, qp, anchor


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=5000)
    ap.add_argument("--config", default=str(ROOT / "config" / "npps100_6d.toml"))
    args = ap.parse_args()
    tick, qp, anchor = measure(args.config, args.ticks)
    print(f"tick {tick:.1f} us  qp solve {qp:.1f} us  anchor {anchor:.3f} us  "
          f"tick/anchor {tick / anchor:.1f}")


if __name__ == "__main__":
    main()
