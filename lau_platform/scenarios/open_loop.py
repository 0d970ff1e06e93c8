"""Open-loop bench experiments of thesis chapter 2, run on the simulated LAU (``sim.LauPlant``).

Each scenario drives the plant with setpoints only (no controller) and reports the metrics of
``docs/metrics.md``. Figures are named after the thesis figures they reproduce.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from lau_platform.config import replace_path, to_dict
from lau_platform.errors import UsageError
from lau_platform.params import BAR_TO_PA, BenchConfig
from lau_platform.plotting import figure
from lau_platform.records import Record
from lau_platform.scenarios import RunContext, ScenarioResult, scenario
from lau_platform.signals import ActuatorCommand
from sim.magnetic import build_curves
from sim.plant import LauPlant

#: Characteristic curve: staircase 0 -> 0.7 -> 0 bar in 0.001 bar steps (section 2.3.1).
CC_STEP_BAR = 0.001
CC_TOP_BAR = 0.7
#: The quasi-static staircase runs the plant at 1 ms with 4 RK4 sub-steps (see docs/plant.md).
CC_TS_S = 1.0e-3
CC_SUBSTEPS = 4
#: A level counts as settled when |v| stayed below this over one window of CC_CHUNK_S.
CC_SETTLE_SPEED_M_S = 2.0e-6
CC_CHUNK_S = 0.02


def _progress(ctx: RunContext, total: int, desc: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="tick", disable=not ctx.progress, leave=False,
                mininterval=0.5)


def _new_record(ctx: RunContext, name: str, cfg: BenchConfig | None = None) -> Record:
    return Record(scenario=name, seed=ctx.seed, config=to_dict(cfg or ctx.config))


def _bench(ctx: RunContext) -> BenchConfig:
    cfg = ctx.config
    if not isinstance(cfg, BenchConfig):
        raise UsageError("open-loop scenarios need a single-LAU bench config "
                         f"(config/thesis_bench.toml), got {type(cfg).__name__}")
    return cfg


def drive(
    plant: LauPlant, pressure_bar: np.ndarray, current_ma: np.ndarray | float = 0.0, *,
    every: int = 1, progress: Any = None,
) -> dict[str, np.ndarray]:
    """Apply per-tick setpoints to ``plant``; sample the readings/truth every ``every`` ticks.

    Returned arrays (one entry per sampled tick, taken *before* the command of that tick):
    ``t_s, x_m, v_m_s, p_bar, i_a, f_mag_n, x_ifm_nm, x_enc_um, ifm_fault, p_set_bar, i_set_ma``.
    """
    n = len(pressure_bar)
    pl = pressure_bar.tolist()
    il = (np.broadcast_to(np.asarray(current_ma, dtype=float), (n,))).tolist()
    keys = ("t_s", "x_m", "v_m_s", "p_bar", "i_a", "f_mag_n", "x_ifm_nm", "x_enc_um",
            "ifm_fault", "p_set_bar", "i_set_ma")
    out: dict[str, list[Any]] = {k: [] for k in keys}
    cmd: ActuatorCommand | None = None
    step = plant.step
    chunk = 0
    for k in range(n):
        p, i = pl[k], il[k]
        if k % every == 0:
            tr = plant.truth()
            fr = plant.measure()
            out["t_s"].append(tr.t_s)
            out["x_m"].append(tr.x_m)
            out["v_m_s"].append(tr.v_m_s)
            out["p_bar"].append(tr.p_bar)
            out["i_a"].append(tr.i_a)
            out["f_mag_n"].append(tr.f_mag_n)
            out["x_ifm_nm"].append(fr.x_ifm_nm)
            out["x_enc_um"].append(fr.x_enc_um)
            out["ifm_fault"].append(fr.ifm_fault)
            out["p_set_bar"].append(p)
            out["i_set_ma"].append(i)
        if cmd is None or p != cmd.pressure_bar or i != cmd.current_ma:
            cmd = ActuatorCommand(plant.tick, p, i)
        step(cmd)
        chunk += 1
        if progress is not None and chunk >= 10000:
            progress.update(chunk)
            chunk = 0
    if progress is not None:
        progress.update(chunk)
    return {k: np.asarray(v) for k, v in out.items()}


def _add_series(rec: Record, s: dict[str, np.ndarray], prefix: str = "") -> None:
    units = {"t_s": "s", "x_m": "m", "v_m_s": "m/s", "p_bar": "bar", "i_a": "A",
             "f_mag_n": "N", "x_ifm_nm": "nm", "x_enc_um": "um", "ifm_fault": "1",
             "p_set_bar": "bar", "i_set_ma": "mA"}
    for k, u in units.items():
        rec.add(prefix + k, s[k], u)


def _weight_area(cfg: BenchConfig) -> tuple[float, float]:
    return cfg.plant.weight_n, cfg.plant.area_m2


# ------------------------------------------------------------------------------------------
# characteristic-curve (Fig. 2.4)
# ------------------------------------------------------------------------------------------
def staircase_levels(step_bar: float = CC_STEP_BAR, top_bar: float = CC_TOP_BAR) -> np.ndarray:
    """Setpoints 0, step, ..., top, ..., step, 0 (bar)."""
    n = round(top_bar / step_bar)
    up = np.arange(n + 1) * step_bar
    return np.concatenate([up, up[-2::-1]])


def characteristic_metrics(levels: np.ndarray, settled_mm: np.ndarray) -> dict[str, float]:
    """Landmarks of the characteristic curve (definitions in docs/metrics.md)."""
    n_up = int(np.argmax(levels)) + 1
    pu, xu = levels[:n_up], settled_mm[:n_up]
    pd, xd = levels[n_up - 1:], settled_mm[n_up - 1:]
    lifted = np.nonzero(xu > 0.1)[0]
    liftoff = float(pu[lifted[0]]) if lifted.size else math.nan
    # upward jump: largest rise between consecutive steps above 1 mm (lift-off excluded)
    du = np.diff(xu)
    du[xu[:-1] < 1.0] = 0.0
    j = int(np.argmax(du))
    # downward drop: largest fall between consecutive steps, starting above 1 mm
    dd = np.diff(xd)
    dd[xd[:-1] < 1.0] = 0.0
    k = int(np.argmin(dd))

    def pressure_at(x_mm: float, p: np.ndarray, x: np.ndarray) -> float:
        idx = np.nonzero((x[:-1] - x_mm) * (x[1:] - x_mm) <= 0.0)[0]
        if idx.size == 0:
            return math.nan
        i = int(idx[0])
        if x[i + 1] == x[i]:
            return float(p[i])
        return float(p[i] + (p[i + 1] - p[i]) * (x_mm - x[i]) / (x[i + 1] - x[i]))

    gap = pressure_at(3.0, pu, xu) - pressure_at(3.0, pd, xd)
    return {
        "liftoff_pressure_bar": liftoff,
        "up_jump_position_mm": float(xu[j]),
        "up_jump_pressure_bar": float(pu[j]),
        "up_jump_to_mm": float(xu[j + 1]),
        "down_drop_pressure_bar": float(pd[k + 1]),
        "down_drop_from_mm": float(xd[k]),
        "down_drop_to_mm": float(xd[k + 1]),
        "pressure_gap_bar_at_3mm": float(gap),
    }


@scenario("characteristic-curve",
          "Fig. 2.4: pressure staircase 0 -> 0.7 -> 0 bar (0.001 bar steps), settled positions",
          default_duration_s=2802.0)
def characteristic_curve(ctx: RunContext) -> ScenarioResult:
    """Each level is held until the mover has settled (speed below ``CC_SETTLE_SPEED_M_S``
    over a whole ``CC_CHUNK_S`` window, at least a fifth of the maximum hold), at most
    ``duration / levels`` seconds; the settled position is the mean over that last window."""
    base = _bench(ctx)
    cfg = replace_path(replace_path(base, "simulation.ts_s", CC_TS_S),
                       "simulation.substeps", CC_SUBSTEPS)
    levels = staircase_levels()
    max_ticks = max(2, round(ctx.duration_s / len(levels) / CC_TS_S))
    chunk = max(1, min(round(CC_CHUNK_S / CC_TS_S), max_ticks))
    min_ticks = max(chunk, max_ticks // 5)
    plant = LauPlant(cfg, seed=ctx.seed)
    settled = np.empty(len(levels))
    held = np.empty(len(levels))
    t_all: list[float] = []
    x_all: list[float] = []
    p_all: list[float] = []
    with _progress(ctx, len(levels), "characteristic-curve") as bar:
        for n, level in enumerate(levels.tolist()):
            cmd = ActuatorCommand(plant.tick, level, 0.0)
            ticks = 0
            while True:
                xs: list[float] = []
                vmax = 0.0
                for _ in range(chunk):
                    plant.step(cmd)
                    x, v = plant.position_speed()
                    xs.append(x)
                    if abs(v) > vmax:
                        vmax = abs(v)
                ticks += chunk
                t_all.append(plant.tick * CC_TS_S)
                x_all.append(x)
                p_all.append(level)
                if ticks >= max_ticks or (ticks >= min_ticks and vmax < CC_SETTLE_SPEED_M_S):
                    break
            settled[n] = sum(xs) / len(xs) * 1e3
            held[n] = ticks * CC_TS_S
            bar.update(1)
    metrics = characteristic_metrics(levels, settled)
    metrics["simulated_s"] = float(held.sum())
    metrics["unsettled_levels"] = int(np.sum(held >= max_ticks * CC_TS_S - 1e-12))
    rec = _new_record(ctx, "characteristic-curve", cfg)
    rec.add("level_bar", levels, "bar")
    rec.add("settled_mm", settled, "mm")
    rec.add("hold_s", held, "s")
    rec.add("direction", np.where(np.arange(len(levels)) <= int(np.argmax(levels)), 1, -1), "1")
    rec.add("t_s", np.asarray(t_all), "s")
    rec.add("x_m", np.asarray(x_all), "m")
    rec.add("p_set_bar", np.asarray(p_all), "bar")
    _add_branches(rec, cfg)
    return ScenarioResult(rec, metrics, {"ts_s": CC_TS_S, "substeps": CC_SUBSTEPS,
                                         "max_hold_s": max_ticks * CC_TS_S})


def _add_branches(rec: Record, cfg: BenchConfig) -> None:
    """The simulator's branch curves as equilibrium pressures (for the plots)."""
    cur = build_curves(cfg.magnetic)
    w, a = _weight_area(cfg)
    xs = np.linspace(cur.x_lo_mm, cur.x_hi_mm, 1051)
    fu = np.array([cur.f_up(x) for x in xs])
    fd = np.array([cur.f_down(x) for x in xs])
    rec.add("branch_x_mm", xs, "mm")
    rec.add("branch_up_n", fu, "N")
    rec.add("branch_down_n", fd, "N")
    rec.add("branch_up_bar", (w + fu) / a / BAR_TO_PA, "bar")
    rec.add("branch_down_bar", (w + fd) / a / BAR_TO_PA, "bar")


@figure("characteristic-curve", "fig2_4_characteristic_curve.png")
def _fig_cc(rec: Record, fig: Any) -> None:
    ax = fig.add_subplot(111)
    lv, xs, d = rec["level_bar"], rec["settled_mm"], rec["direction"]
    ax.plot(lv[d > 0], xs[d > 0], ".-", ms=2, lw=0.6, label="simulated, upward")
    ax.plot(lv[d < 0], xs[d < 0], ".-", ms=2, lw=0.6, label="simulated, downward")
    ax.plot(rec["branch_up_bar"], rec["branch_x_mm"], "k:", lw=0.8, label="equilibria on F_up")
    ax.plot(rec["branch_down_bar"], rec["branch_x_mm"], "k--", lw=0.8,
            label="equilibria on F_down")
    ref = [(0.375, 0.374), (0.612, 6.345), (0.568, 10.11), (0.568, 4.979)]
    ax.plot([p for p, _ in ref], [x for _, x in ref], "rx", ms=8, label="thesis landmarks")
    ax.set_xlim(0.3, 0.72)
    ax.set_xlabel("pressure setpoint [bar]")
    ax.set_ylabel("position [mm]")
    ax.set_title("Characteristic curve, 0.001 bar staircase (cf. thesis Fig. 2.4)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)


