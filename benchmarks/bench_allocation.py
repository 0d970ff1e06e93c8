"""Allocation timing: persistent DAQP / OSQP vs qpsolvers.solve_qp cold vs pseudo-inverse.

Run:  PYTHONPATH=$PWD python benchmarks/bench_allocation.py [--calls 3000]

Part 1, one 3-unit problem (config/npps100_6d.toml geometry and weights), a slowly varying
wrench around the static load with every 10th call saturating (as a coordinator sees it):
time per ``allocate`` call (whole call) and of the solver alone, p50 / p99 in us, and the
largest force error against scipy's BVLS on the same problem. Part 2: cost of one
``Coordinator.tick`` for N = 3, 6, 12, 24 units on a ring (ideal reports, no plant).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
from scipy.optimize import lsq_linear

from agents.coordinator import Coordinator, UnitReport
from lau_platform.allocation import AllocationWeights
from lau_platform.allocation.effectiveness import EffectivenessModel, rate_window
from lau_platform.allocation.pseudo_inverse import PseudoInverseAllocator
from lau_platform.allocation.qp import QpAllocator
from lau_platform.allocation.qp_backend import QpProblem
from lau_platform.system import load_config

ROOT = Path(__file__).resolve().parent.parent


def bvls(b, tau, f_ref, lo, hi, w: AllocationWeights) -> np.ndarray:
    wv = np.asarray(w.w)
    a = np.vstack([wv[:, None] * b, w.r * np.eye(b.shape[1])])
    y = np.concatenate([wv * tau, w.r * f_ref])
    return lsq_linear(a, y, bounds=(lo, hi), method="bvls", tol=1e-14, max_iter=10_000).x


class ColdQpsolvers:
    """qpsolvers.solve_qp called every tick with the solver's default settings, no checks."""

    def __init__(self, model, weights, df, solver: str) -> None:
        self.df, self.solver = df, solver
        self.problem = QpProblem.build(model.b, np.asarray(weights.w), weights.r)

    def allocate(self, tau, f_prev, f_min, f_max, f_ref):
        import qpsolvers

        lo, hi = rate_window(f_prev, self.df, f_min, f_max)
        g = self.problem.gradient(tau, f_ref)
        t0 = time.perf_counter()
        x = qpsolvers.solve_qp(self.problem.h, g, lb=lo, ub=hi, solver=self.solver)
        dt = time.perf_counter() - t0
        return x, dt


def part1(calls: int) -> list[str]:
    import warnings

    warnings.filterwarnings("ignore")
    cfg = load_config(str(ROOT / "config" / "npps100_6d.toml"))
    a = cfg.coordinator.allocation
    w = AllocationWeights((a.w_fz_1_n, a.w_mx_1_nm, a.w_my_1_nm), a.r_1_n)
    model = EffectivenessModel(cfg.units.x_m, cfg.units.y_m, (True,) * 3)
    df = np.full(3, a.rate_n_per_tick)
    static = np.array([3.703 * 9.81, 0.0, 0.0])
    f_ref = model.static_load_share(static)
    f_min, f_max = np.full(3, -3.0), np.full(3, 58.0)
    rng = np.random.default_rng(1)
    taus = []
    for k in range(calls):
        tau = static + np.array([0.5 * np.sin(k / 50), 0.02 * np.cos(k / 70),
                                 0.01 * np.sin(k / 30)])
        if k % 10 == 0:
            tau = tau + np.array([rng.uniform(5, 20), rng.normal(0, 1), rng.normal(0, 1)])
        taus.append(tau)
    methods = {
        "QP persistent DAQP (default)": QpAllocator(model, w, df, "daqp"),
        "QP persistent OSQP (lifted)": QpAllocator(model, w, df, "osqp"),
        "qpsolvers.solve_qp daqp cold": ColdQpsolvers(model, w, df, "daqp"),
        "qpsolvers.solve_qp osqp cold": ColdQpsolvers(model, w, df, "osqp"),
        "pseudo-inverse (3.10-3.12)": PseudoInverseAllocator(model, w, df),
    }
    rows = [f"{'method':<32} {'call p50':>9} {'call p99':>9} {'solver p50':>10} "
            f"{'solver p99':>10} {'max |f-f_bvls|':>14} {'x DAQP':>7}"]
    base = None
    for name, alloc in methods.items():
        f_prev = f_ref.copy()
        t_call, t_solve, err = [], [], 0.0
        for tau in taus:
            lo, hi = rate_window(f_prev, df, f_min, f_max)
            t0 = time.perf_counter()
            out = alloc.allocate(tau, f_prev, f_min, f_max, f_ref)
            t_call.append(time.perf_counter() - t0)
            if isinstance(out, tuple):
                f, dt = out
            else:
                f, dt = out.f, out.solve_time_s
            t_solve.append(dt)
            err = max(err, float(np.max(np.abs(f - bvls(model.b, tau, f_ref, lo, hi, w)))))
            f_prev = np.asarray(f)
        c50, c99 = np.percentile(t_call, [50, 99]) * 1e6
        s50, s99 = np.percentile(t_solve, [50, 99]) * 1e6
        base = base or c50
        rows.append(f"{name:<32} {c50:9.1f} {c99:9.1f} {s50:10.1f} {s99:10.1f} {err:14.2e} "
                    f"{c50 / base:7.1f}")
    return rows


def ring_cfg(cfg, n: int):
    ang = np.deg2rad(90 + 360 * np.arange(n) / n)
    units = dataclasses.replace(cfg.units, x_m=tuple(0.12 * np.cos(ang)),
                                y_m=tuple(0.12 * np.sin(ang)), in_service=(True,) * n)
    return dataclasses.replace(cfg, units=units)


def part2(ticks: int) -> list[str]:
    cfg = load_config(str(ROOT / "config" / "npps100_6d.toml"))
    rows = [f"{'units':>5} {'tick p50 us':>12} {'tick p99 us':>12} {'QP p50 us':>10} "
            f"{'x N=3':>6}"]
    base = None
    for n in (3, 6, 12, 24):
        c = Coordinator(ring_cfg(cfg, n))
        c.set_initial_forces()
        c.set_target(z_m=2.5e-3, rx_rad=10e-6)
        reps = [UnitReport(2.5, 0.0, 0.0) for _ in range(n)]
        pose = np.array([2.5e-3, 0.0, 0.0])
        tt, tq = [], []
        for k in range(ticks):
            pose[0] = 2.5e-3 + 1e-9 * np.sin(k / 20)
            t0 = time.perf_counter()
            out = c.tick(pose, reps)
            tt.append(time.perf_counter() - t0)
            tq.append(out.allocation.solve_time_s)
        p50, p99 = np.percentile(tt, [50, 99]) * 1e6
        base = base or p50
        rows.append(f"{n:5d} {p50:12.1f} {p99:12.1f} {np.median(tq) * 1e6:10.1f} "
                    f"{p50 / base:6.2f}")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=3000)
    ap.add_argument("--ticks", type=int, default=2000)
    args = ap.parse_args()
    print("## 3-unit allocation (times in us)")
    for r in part1(args.calls):
        print(r)
    print("\n## Coordinator tick (profile + LQR + linearisation + limits + QP), ring of N")
    for r in part2(args.ticks):
        print(r)


if __name__ == "__main__":
    main()
