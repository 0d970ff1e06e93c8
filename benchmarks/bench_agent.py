"""Agent tick cost vs filterpy's EKF on the same 4-state model, and the in-process bench speed.

Run: ``PYTHONPATH=. python benchmarks/bench_agent.py`` (needs the ``bench`` extra: filterpy).
Prints medians side by side and the real-time factor of plant + agent in the lockstep loop.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from agents.lau_agent import LauAgent
from lau_platform.config import load
from lau_platform.design import derive_design
from lau_platform.disturbance_observer import jacobian_a21, lau_rhs_nm
from lau_platform.params import BenchConfig
from lau_platform.records import Record
from lau_platform.runtime import InProcessLink, run
from lau_platform.signals import ActuatorCommand, SensorFrame
from lau_platform.system import system_of

ROOT = Path(__file__).resolve().parent.parent


def _median_ns(fn, n: int) -> float:
    ts = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        fn()
        ts.append(time.perf_counter_ns() - t0)
    return float(np.median(ts))


def main() -> None:
    cfg = load(BenchConfig, ROOT / "config" / "thesis_bench.toml")
    n = 20000
    rng = np.random.default_rng(0)
    noise = rng.standard_normal(n + 1) * 0.3
    agent = LauAgent(cfg, tuning="improved")
    agent.set_setpoint_mm(2.555)
    k = [0]

    def tick() -> None:
        i = k[0]
        agent.tick(SensorFrame(i, 2.555e6 + noise[i], False, 2555.0, 0.47))
        k[0] = i + 1

    t_agent = _median_ns(tick, n)

    from filterpy.kalman import ExtendedKalmanFilter

    d = derive_design(cfg, "improved").ekf
    ekf = ExtendedKalmanFilter(dim_x=4, dim_z=1)
    ekf.x = np.array([[2.555e6], [0.0], [0.0], [0.0]])
    ekf.P = np.diag(d.q)
    ekf.Q = np.diag(d.q)
    ekf.R = np.array([[d.r]])
    ts = d.ts_s
    j = [0]

    def hx(x: np.ndarray) -> np.ndarray:
        return x[:1]

    def hjac(x: np.ndarray) -> np.ndarray:
        return np.array([[1.0, 0.0, 0.0, 0.0]])

    def fp_step() -> None:
        x = ekf.x[:, 0]
        a = np.array([[0, 1, 0, 0], [jacobian_a21(x[0], 0.5, d), -d.c_damp / d.mass_kg,
                                     1e9 / d.mass_kg, 0], [0, 0, 0, 1], [0, 0, 0, 0]])
        ekf.F = np.eye(4) + a * ts
        acc = lau_rhs_nm(x[0], x[1], x[2], 0.47, 0.5, d)
        ekf.x = ekf.x + np.array([[x[1]], [acc], [x[3]], [0.0]]) * ts
        ekf.P = ekf.F @ ekf.P @ ekf.F.T + ekf.Q            # predict (4.15), model of (4.33)
        ekf.update(np.array([[2.555e6 + noise[j[0]]]]), hjac, hx)
        j[0] += 1

    t_fp = _median_ns(fp_step, 5000)
    print(f"{'one agent tick (EKF + controller + allocation)':<52} {t_agent / 1e3:8.2f} us")
    print(f"{'filterpy ExtendedKalmanFilter predict+update':<52} {t_fp / 1e3:8.2f} us")
    print(f"{'ratio filterpy EKF / whole agent tick':<52} {t_fp / t_agent:8.2f} x")
    print(f"{'budget (a quarter of the 100 us sample)':<52} {25.0:8.2f} us")

    thesis_agent = LauAgent(cfg, tuning="thesis")
    thesis_agent.set_setpoint_mm(2.555)
    k[0] = 0

    def tick_thesis() -> None:
        i = k[0]
        thesis_agent.tick(SensorFrame(i, 2.555e6 + noise[i], False, 2555.0, 0.47))
        k[0] = i + 1

    t_thesis = _median_ns(tick_thesis, n)
    print(f"{'one agent tick, thesis tuning':<52} {t_thesis / 1e3:8.2f} us")

    from lau_platform.scenarios.closed_loop import _plant_config
    from sim.plant import BenchPlant, LauPlant

    plant = LauPlant(cfg)
    cmd = ActuatorCommand(0, 0.47, 0.0)
    t_plant = _median_ns(lambda: plant.step(cmd), n)
    print(f"{'one plant step (LauPlant, 2 RK4 sub-steps)':<52} {t_plant / 1e3:8.2f} us")

    ticks = 20000
    sim_s = ticks * cfg.simulation.ts_s
    system = system_of(cfg)
    for label, x0, r in (("mm-step from the O-ring", None, 2.5),
                         ("hold at the operating point", 2.555, 2.555)):
        plant = BenchPlant(LauPlant(_plant_config(cfg, x0), x0_mm=x0))
        link = InProcessLink(system, "improved")
        t0 = time.perf_counter()
        run(system, plant, link, ticks, Record("bench", cfg.meta.seed, {}),
            setup=lambda c, r=r: c.units[0].set_setpoint_mm(r))
        wall = time.perf_counter() - t0
        print(f"{'in-process bench, ' + label:<52} {sim_s / wall:8.2f} x real time "
              f"({wall / ticks * 1e6:.1f} us per tick incl. recording)")


if __name__ == "__main__":
    main()
