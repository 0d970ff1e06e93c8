"""Open-loop bench experiments of thesis chapter 2, run on the simulated LAU (``sim.LauPlant``).

Each scenario drives the plant with setpoints only (no controller) and reports the metrics of
``docs/metrics.md``. Figures are named after the thesis figures they reproduce.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from lau_platform.config import replace_path, to_dict
from lau_platform.params import BAR_TO_PA, BenchConfig
from lau_platform.plotting import figure, legend
from lau_platform.records import Record
from lau_platform.scenarios import (
    RunContext,
    ScenarioResult,
    progress_bar,
    require_bench,
    scenario,
)
from lau_platform.signals import ActuatorCommand
from sim.magnetic import build_curves
from sim.plant import LauPlant

#: Characteristic curve: staircase 0 -> 0.7 -> 0 bar in 0.001 bar steps (section 2.3.1).
CC_STEP_BAR = 0.001
CC_TOP_BAR = 0.7
#: The quasi-static staircase runs the plant at 1 ms with 2 RK4 sub-steps (see docs/plant.md).
CC_TS_S = 1.0e-3
CC_SUBSTEPS = 2
#: A level counts as settled when |v| stayed below this over one window of CC_CHUNK_S.
CC_SETTLE_SPEED_M_S = 2.0e-6
CC_CHUNK_S = 0.02
#: A level's hold lasts at least this fraction of the maximum hold (1/5) before it may end.
CC_MIN_HOLD_DIVISOR = 5
#: Staircase levels are rounded to this many decimals (n * step without its float residue).
CC_LEVEL_DECIMALS = 12
#: Characteristic-curve landmarks (docs/metrics.md): lift-off is a settled position above
#: LIFTOFF_MM; jump and drop start above JUMP_FROM_MM; the branch gap is taken at GAP_AT_MM.
LIFTOFF_MM = 0.1
JUMP_FROM_MM = 1.0
GAP_AT_MM = 3.0
#: Float residue of ``ticks * Ts`` when comparing a hold time with the maximum hold (s).
_TIME_EPS_S = 1e-12
#: Sample period (s) of the constant-pressure, random-square and input-history records.
RECORD_SAMPLE_S = 1e-3
#: Ticks between two updates of the progress bar (an update per tick would cost more than it).
_PROGRESS_EVERY_TICKS = 10000
#: Resolution of the branch curves added to the records for the plots (points over the band).
_BRANCH_POINTS = 1051


def _progress(ctx: RunContext, total: int, desc: str) -> Any:
    return progress_bar(ctx, total, desc)


def _new_record(ctx: RunContext, name: str, cfg: BenchConfig | None = None) -> Record:
    return Record(scenario=name, seed=ctx.seed, config=to_dict(cfg or ctx.config))


def _bench(ctx: RunContext) -> BenchConfig:
    """The simulated LAU's config (no controller in the loop: the plant's is the whole one)."""
    require_bench(ctx, "open-loop scenarios")
    return ctx.plant_cfg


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
            fr = plant.measure()
            x, v = plant.position_speed()
            out["t_s"].append(plant.tick * plant.ts_s)
            out["x_m"].append(x)
            out["v_m_s"].append(v)
            out["p_bar"].append(fr.p_sensor_bar)
            out["i_a"].append(plant.coil_current_a)
            out["f_mag_n"].append(plant.magnetic_force_n())
            out["x_ifm_nm"].append(fr.x_ifm_nm)
            out["x_enc_um"].append(fr.x_enc_um)
            out["ifm_fault"].append(fr.ifm_fault)
            out["p_set_bar"].append(p)
            out["i_set_ma"].append(i)
        if cmd is None or p != cmd.pressure_bar or i != cmd.current_ma:
            cmd = ActuatorCommand(plant.tick, p, i)
        step(cmd)
        chunk += 1
        if progress is not None and chunk >= _PROGRESS_EVERY_TICKS:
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
    return np.round(np.concatenate([up, up[-2::-1]]), CC_LEVEL_DECIMALS)


def characteristic_metrics(levels: np.ndarray, settled_mm: np.ndarray) -> dict[str, float]:
    """Landmarks of the characteristic curve (definitions in docs/metrics.md)."""
    n_up = int(np.argmax(levels)) + 1
    pu, xu = levels[:n_up], settled_mm[:n_up]
    pd, xd = levels[n_up - 1:], settled_mm[n_up - 1:]
    lifted = np.nonzero(xu > LIFTOFF_MM)[0]
    liftoff = float(pu[lifted[0]]) if lifted.size else math.nan
    # upward jump: largest rise between consecutive steps above 1 mm (lift-off excluded)
    du = np.diff(xu)
    du[xu[:-1] < JUMP_FROM_MM] = 0.0
    j = int(np.argmax(du))
    # downward drop: largest fall between consecutive steps, starting above 1 mm
    dd = np.diff(xd)
    dd[xd[:-1] < JUMP_FROM_MM] = 0.0
    k = int(np.argmin(dd))

    def pressure_at(x_mm: float, p: np.ndarray, x: np.ndarray) -> float:
        idx = np.nonzero((x[:-1] - x_mm) * (x[1:] - x_mm) <= 0.0)[0]
        if idx.size == 0:
            return math.nan
        i = int(idx[0])
        if x[i + 1] == x[i]:
            return float(p[i])
        return float(p[i] + (p[i + 1] - p[i]) * (x_mm - x[i]) / (x[i + 1] - x[i]))

    gap = pressure_at(GAP_AT_MM, pu, xu) - pressure_at(GAP_AT_MM, pd, xd)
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
    min_ticks = max(chunk, max_ticks // CC_MIN_HOLD_DIVISOR)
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
    metrics["unsettled_levels"] = int(np.sum(held >= max_ticks * CC_TS_S - _TIME_EPS_S))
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
    xs = np.linspace(cur.x_lo_mm, cur.x_hi_mm, _BRANCH_POINTS)
    fu = np.array([cur.f_up(x) for x in xs])
    fd = np.array([cur.f_down(x) for x in xs])
    rec.add("branch_x_mm", xs, "mm")
    rec.add("branch_up_n", fu, "N")
    rec.add("branch_down_n", fd, "N")
    rec.add("branch_up_bar", (w + fu) / a / BAR_TO_PA, "bar")
    rec.add("branch_down_bar", (w + fd) / a / BAR_TO_PA, "bar")


#: (pressure bar, position mm) of the lift-off, the jump and the drop in thesis Fig. 2.4.
CC_THESIS_LANDMARKS = ((0.375, 0.374), (0.612, 6.345), (0.568, 10.11), (0.568, 4.979))


@figure("characteristic-curve", "fig2_4_characteristic_curve.png")
def _fig_cc(rec: Record, fig: Any) -> None:
    ax = fig.add_subplot(111)
    lv, xs, d = rec["level_bar"], rec["settled_mm"], rec["direction"]
    ax.plot(lv[d > 0], xs[d > 0], ".-", ms=2, lw=0.6, label="simulated, upward")
    ax.plot(lv[d < 0], xs[d < 0], ".-", ms=2, lw=0.6, label="simulated, downward")
    ax.plot(rec["branch_up_bar"], rec["branch_x_mm"], "k:", lw=0.8, label="equilibria on F_up")
    ax.plot(rec["branch_down_bar"], rec["branch_x_mm"], "k--", lw=0.8,
            label="equilibria on F_down")
    ref = CC_THESIS_LANDMARKS
    ax.plot([p for p, _ in ref], [x for _, x in ref], "rx", ms=8, label="thesis landmarks")
    ax.set_xlim(0.3, 0.72)
    ax.set_xlabel("pressure setpoint [bar]")
    ax.set_ylabel("position [mm]")
    ax.set_title("Characteristic curve, 0.001 bar staircase (cf. thesis Fig. 2.4)")
    ax.grid(True, alpha=0.3)
    legend(ax)


# ------------------------------------------------------------------------------------------
# helpers shared by the dynamic scenarios (run at the configured Ts)
# ------------------------------------------------------------------------------------------
#: Approach to an operating pressure from rest: linear ramp, then a hold (not evaluated).
APPROACH_RAMP_S = 2.0
APPROACH_HOLD_S = 3.0


def _ticks(cfg: BenchConfig, seconds: float) -> int:
    return max(1, round(seconds / cfg.simulation.ts_s))


def approach_profile(cfg: BenchConfig, p_bar: float) -> np.ndarray:
    """Per-tick setpoints that lift the mover from rest to ``p_bar`` gently (ramp + hold)."""
    n_r = _ticks(cfg, APPROACH_RAMP_S)
    n_h = _ticks(cfg, APPROACH_HOLD_S)
    return np.concatenate([np.linspace(0.0, p_bar, n_r), np.full(n_h, p_bar)])


def holding_pressure_bar(cfg: BenchConfig, x_mm: float, branch: str = "up") -> float:
    """Setpoint whose static force balance (2.1) holds ``x_mm`` on the given branch."""
    cur = build_curves(cfg.magnetic)
    f = cur.f_up(x_mm) if branch == "up" else cur.f_down(x_mm)
    w, a = _weight_area(cfg)
    return (w + f) / a / BAR_TO_PA


# ------------------------------------------------------------------------------------------
# constant-pressure (Fig. 2.16)
# ------------------------------------------------------------------------------------------
CONSTANT_PRESSURE_BAR = 0.45


@scenario("constant-pressure",
          "Fig. 2.16: open loop at a constant 0.45 bar, position variance (nm^2)",
          default_duration_s=100.0)
def constant_pressure(ctx: RunContext) -> ScenarioResult:
    """Approach 0.45 bar from rest (ramp + hold), then hold it for ``duration`` seconds."""
    cfg = _bench(ctx)
    plant = LauPlant(cfg, seed=ctx.seed)
    pre = approach_profile(cfg, CONSTANT_PRESSURE_BAR)
    n = _ticks(cfg, ctx.duration_s)
    with _progress(ctx, len(pre) + n, "constant-pressure") as bar:
        drive(plant, pre, every=len(pre), progress=bar)
        s = drive(plant, np.full(n, CONSTANT_PRESSURE_BAR), every=1, progress=bar)
    x_nm = s["x_ifm_nm"]
    metrics = {
        "position_variance_nm2": float(np.var(x_nm)),
        "mean_position_mm": float(np.mean(s["x_m"]) * 1e3),
        "position_range_nm": float(np.ptp(x_nm)),
        "pressure_disturbance_std_bar": float(np.std(s["p_bar"] - np.mean(s["p_bar"]))),
    }
    rec = _new_record(ctx, "constant-pressure")
    every = max(1, _ticks(cfg, RECORD_SAMPLE_S))
    dec = {k: v[::every] for k, v in s.items()}
    _add_series(rec, dec)
    rec.meta["decimation_ticks"] = every
    return ScenarioResult(rec, metrics)


@figure("constant-pressure", "fig2_16_constant_pressure.png")
def _fig_cp(rec: Record, fig: Any) -> None:
    t = rec["t_s"] - rec["t_s"][0]
    x = rec["x_ifm_nm"]
    ax1 = fig.add_subplot(211)
    ax1.plot(t, x - x.mean(), lw=0.6)
    ax1.set_ylabel("interferometer - mean [nm]")
    ax1.set_title(f"Constant pressure 0.45 bar (cf. thesis Fig. 2.16): variance "
                  f"{np.var(x):.0f} nm² (std {np.std(x):.0f} nm)")
    ax1.grid(True, alpha=0.3)
    ax2 = fig.add_subplot(212, sharex=ax1)
    ax2.plot(t, (rec["p_bar"] - rec["p_set_bar"]) * 1e3, lw=0.6)
    ax2.set_ylabel("pressure sensor - setpoint [mbar]")
    ax2.set_xlabel("time [s]")
    ax2.grid(True, alpha=0.3)


def _levels_profile(cfg: BenchConfig, levels: list[float], hold_s: float) -> np.ndarray:
    n = _ticks(cfg, hold_s)
    return np.repeat(np.asarray(levels, dtype=float), n)


def _settled(x: np.ndarray, n_levels: int, offset: int = 0, tail: float = 0.2) -> np.ndarray:
    """Mean of the last ``tail`` fraction of each of ``n_levels`` equal holds in ``x``."""
    per = (len(x) - offset) // n_levels
    blocks = x[offset:offset + per * n_levels].reshape(n_levels, per)
    k = max(1, round(per * tail))
    return blocks[:, -k:].mean(axis=1)


def step_metrics(t: np.ndarray, y: np.ndarray, t_step: float) -> dict[str, float]:
    """Delay (2 %), 10-90 % rise time, overshoot of a step response ``y(t)`` after ``t_step``."""
    before = t < t_step
    y0 = float(np.mean(y[before][-max(1, before.sum() // _INITIAL_DIVISOR):]))
    n_tail = max(1, len(y) // _FINAL_DIVISOR)
    y1 = float(np.mean(y[-n_tail:]))
    dy = y1 - y0
    after = ~before
    ta, ya = t[after] - t_step, (y[after] - y0) / dy if dy != 0 else np.zeros(after.sum())

    def first(level: float) -> float:
        idx = np.nonzero(ya >= level)[0]
        return float(ta[idx[0]]) if idx.size else math.nan

    lo, hi = RISE_LEVELS
    return {"change": dy, "delay_s": first(DELAY_LEVEL), "rise_time_s": first(hi) - first(lo),
            "overshoot_pct": float(max(0.0, (ya.max() - 1.0) * 100.0))}  # percent


# ------------------------------------------------------------------------------------------
# step experiments: pressure-step (Fig. 2.17) and current-step (Fig. 2.20)
# ------------------------------------------------------------------------------------------
PRE_STEP_S = 0.2
#: Step metrics (docs/metrics.md): the initial value is the mean of the last fifth of the
#: samples before the step, the final value the mean of the last tenth of the record; delay
#: to 2 % of the change, rise time from 10 % to 90 %.
_INITIAL_DIVISOR = 5
_FINAL_DIVISOR = 10
DELAY_LEVEL = 0.02
RISE_LEVELS = (0.1, 0.9)
#: Sample period (s) of the step records and of the pressure-step metrics.
STEP_SAMPLE_S = 2e-4


def _step_experiment(
    ctx: RunContext, name: str, approach_bar: float, pressure_bar: tuple[float, float],
    current_ma: tuple[float, float], every: int,
) -> tuple[BenchConfig, dict[str, np.ndarray], np.ndarray]:
    """Approach ``approach_bar`` from rest, then hold the (pressure, current) setpoints
    ``[0]`` for ``PRE_STEP_S`` and ``[1]`` for ``duration``; the readings are sampled every
    ``every`` ticks. Returns the config, the sampled series and the time since the hold."""
    cfg = _bench(ctx)
    plant = LauPlant(cfg, seed=ctx.seed)
    pre = approach_profile(cfg, approach_bar)
    n0, n1 = _ticks(cfg, PRE_STEP_S), _ticks(cfg, ctx.duration_s)
    prof = np.concatenate([np.full(n0, pressure_bar[0]), np.full(n1, pressure_bar[1])])
    cur = np.concatenate([np.full(n0, current_ma[0]), np.full(n1, current_ma[1])])
    with _progress(ctx, len(pre) + len(prof), name) as bar:
        drive(plant, pre, every=len(pre), progress=bar)
        s = drive(plant, prof, cur, every=every, progress=bar)
    return cfg, s, s["t_s"] - s["t_s"][0]


def _step_result(ctx: RunContext, name: str, s: dict[str, np.ndarray],
                 metrics: dict[str, float], every: int) -> ScenarioResult:
    """Record of a step experiment: the series (every ``every``-th sample) + the step time."""
    rec = _new_record(ctx, name)
    _add_series(rec, {key: v[::every] for key, v in s.items()})
    rec.meta["step_time_s"] = float(s["t_s"][0] + PRE_STEP_S)
    return ScenarioResult(rec, metrics)


PSTEP_AT_MM = 2.4
PSTEP_BAR = 0.05


@scenario("pressure-step", "Fig. 2.17: 0.05 bar pressure step at 2.4 mm, open loop",
          default_duration_s=2.0)
def pressure_step(ctx: RunContext) -> ScenarioResult:
    cfg = _bench(ctx)
    p0 = holding_pressure_bar(cfg, PSTEP_AT_MM, "up")
    # sampled at 0.2 ms while driving: the metrics are taken on these samples
    cfg, s, t = _step_experiment(ctx, "pressure-step", p0, (p0, p0 + PSTEP_BAR), (0.0, 0.0),
                                 max(1, _ticks(cfg, STEP_SAMPLE_S)))
    pos = step_metrics(t, s["x_m"] * 1e3, PRE_STEP_S)
    prs = step_metrics(t, s["p_bar"], PRE_STEP_S)
    metrics = {
        "initial_position_mm": float(s["x_m"][t < PRE_STEP_S].mean() * 1e3),
        "position_change_mm": pos["change"],
        "position_delay_s": pos["delay_s"],
        "position_rise_time_s": pos["rise_time_s"],
        "position_overshoot_pct": pos["overshoot_pct"],
        "pressure_delay_s": prs["delay_s"],
        "pressure_rise_time_s": prs["rise_time_s"],
        "pressure_overshoot_pct": prs["overshoot_pct"],
    }
    return _step_result(ctx, "pressure-step", s, metrics, 1)


CSTEP_PRESSURE_BAR = 0.5
CSTEP_MA = 100.0


@scenario("current-step", "Fig. 2.20: 100 mA coil-current step at 0.5 bar, open loop",
          default_duration_s=1.0)
def current_step(ctx: RunContext) -> ScenarioResult:
    # every tick: the current time constant (1/26465 s) is read from the first sample after
    # the step; the record keeps every 0.2 ms
    cfg, s, t = _step_experiment(ctx, "current-step", CSTEP_PRESSURE_BAR,
                                 (CSTEP_PRESSURE_BAR, CSTEP_PRESSURE_BAR), (0.0, CSTEP_MA), 1)
    pos = step_metrics(t, s["x_m"] * 1e6, PRE_STEP_S)
    i_a = s["i_a"]
    after = t >= PRE_STEP_S
    i_final = float(i_a[-1])
    # first-order response sampled at Ts: i(Ts) = i_final (1 - exp(-Ts / tau))
    i_first = float(i_a[after][1]) if after.sum() > 1 else math.nan
    ts = cfg.simulation.ts_s
    frac = i_first / i_final if i_final else math.nan
    tau = -ts / math.log(1.0 - frac) if 0.0 < frac < 1.0 else math.nan
    x_mm = float(s["x_m"][~after].mean() * 1e3)
    k = build_curves(cfg.magnetic).k_motor(x_mm)
    metrics = {
        "initial_position_mm": x_mm,
        "position_change_um": pos["change"],
        "position_rise_time_s": pos["rise_time_s"],
        "position_overshoot_pct": pos["overshoot_pct"],
        "current_final_ma": i_final * 1e3,
        "current_time_constant_s": tau,
        "coil_force_change_n": k * i_final,
    }
    return _step_result(ctx, "current-step", s, metrics, max(1, _ticks(cfg, STEP_SAMPLE_S)))


#: Per step experiment: (setpoint key, reading key, reading scale, reading label, unit, title).
_STEP_FIGURES = {
    "pressure-step": ("p_set_bar", "p_bar", 1.0, "chamber pressure (G_pneumatic + d_p)",
                      "pressure [bar]", "Pressure step 0.05 bar at 2.4 mm (cf. thesis Fig. 2.17)"),
    "current-step": ("i_set_ma", "i_a", 1e3, "coil current (G_current)", "current [mA]",
                     "Current step 100 mA at 0.5 bar (cf. thesis Fig. 2.20)"),
}


def _fig_step(rec: Record, fig: Any) -> None:
    """Input (setpoint and actuator output) above, position change below, t = 0 at the step."""
    set_key, out_key, scale, out_label, ylabel, title = _STEP_FIGURES[rec.scenario]
    t = rec["t_s"] - rec.meta["step_time_s"]
    x = rec["x_m"] * 1e3
    pre = t < 0
    ax1 = fig.add_subplot(211)
    ax1.plot(t, rec[set_key], "k--", lw=0.8, label="setpoint")
    ax1.plot(t, rec[out_key] * scale, lw=0.8, label=out_label)
    ax1.set_ylabel(ylabel)
    ax1.set_title(title)
    legend(ax1)
    ax1.grid(True, alpha=0.3)
    ax2 = fig.add_subplot(212, sharex=ax1)
    ax2.plot(t, x - x[pre].mean(), lw=0.8)
    ax2.set_ylabel("position change [mm]")
    ax2.set_xlabel("time after the step [s]")
    ax2.grid(True, alpha=0.3)


figure("pressure-step", "fig2_17_pressure_step.png")(_fig_step)
figure("current-step", "fig2_20_current_step.png")(_fig_step)


# ------------------------------------------------------------------------------------------
# random-square (Fig. 2.11 / 2.12)
# ------------------------------------------------------------------------------------------
RSQ_LO_BAR = 0.36
RSQ_HI_BAR = 0.62
RSQ_HOLD_S = 3.0
RSQ_FORCE_TOL_N = 0.005  # pressure noise + residual motion when classifying points
#: Stationary points count between the O-ring and the limiter only (docs/metrics.md).
RSQ_VALID_LO_MM = 0.4
RSQ_VALID_HI_MM = 10.0
#: Share of each hold over which its settled position is averaged.
RSQ_SETTLED_TAIL = 0.1


@scenario("random-square",
          "Fig. 2.11/2.12: random square pressure 0.36-0.62 bar, stationary points in the loop",
          default_duration_s=120.0)
def random_square(ctx: RunContext) -> ScenarioResult:
    cfg = _bench(ctx)
    from lau_platform.rng import child_rng

    n_levels = max(1, round(ctx.duration_s / RSQ_HOLD_S))
    rng = child_rng(ctx.seed, "scenario", "random-square")
    levels = rng.uniform(RSQ_LO_BAR, RSQ_HI_BAR, n_levels)
    plant = LauPlant(cfg, seed=ctx.seed)
    prof = _levels_profile(cfg, levels.tolist(), RSQ_HOLD_S)
    every = max(1, _ticks(cfg, RECORD_SAMPLE_S))
    with _progress(ctx, len(prof), "random-square") as bar:
        s = drive(plant, prof, every=every, progress=bar)
    x_st = _settled(s["x_m"] * 1e3, n_levels, tail=RSQ_SETTLED_TAIL)
    w, a = _weight_area(cfg)
    f_st = levels * BAR_TO_PA * a - w  # eq. (2.1): F_mag = F_pneumatic - F_weight
    cur = build_curves(cfg.magnetic)
    valid = (x_st > RSQ_VALID_LO_MM) & (x_st < RSQ_VALID_HI_MM)
    inside = np.array([cur.f_down(x) - RSQ_FORCE_TOL_N <= f <= cur.f_up(x) + RSQ_FORCE_TOL_N
                       for x, f in zip(x_st, f_st, strict=True)])
    metrics = {
        "n_stationary_points": int(n_levels),
        "n_valid_points": int(valid.sum()),
        "fraction_inside_loop": float(inside[valid].mean()) if valid.any() else math.nan,
        "points_above_10mm": int(np.sum(x_st >= RSQ_VALID_HI_MM)),
        "position_min_mm": float(x_st.min()),
        "position_max_mm": float(x_st.max()),
    }
    rec = _new_record(ctx, "random-square")
    _add_series(rec, s)
    rec.add("level_bar", levels, "bar")
    rec.add("stationary_x_mm", x_st, "mm")
    rec.add("stationary_f_mag_n", f_st, "N")
    rec.add("stationary_inside", inside.astype(np.int8), "1")
    rec.add("stationary_valid", valid.astype(np.int8), "1")
    _add_branches(rec, cfg)
    return ScenarioResult(rec, metrics)


@figure("random-square", "fig2_11_random_square.png")
def _fig_rs(rec: Record, fig: Any) -> None:
    t = rec["t_s"]
    ax1 = fig.add_subplot(211)
    ax1.plot(t, rec["p_set_bar"], lw=0.8)
    ax1.set_ylabel("pressure setpoint [bar]")
    ax1.set_title("Random square pressure 0.36-0.62 bar (cf. thesis Fig. 2.11)")
    ax1.grid(True, alpha=0.3)
    ax2 = fig.add_subplot(212, sharex=ax1)
    ax2.plot(t, rec["x_m"] * 1e3, lw=0.8, label="position")
    n = len(rec["stationary_x_mm"])
    t_end = t[0] + (np.arange(n) + 1) * (t[-1] - t[0] + (t[1] - t[0])) / n
    ax2.plot(t_end, rec["stationary_x_mm"], "rx", label="stationary points")
    ax2.set_ylabel("position [mm]")
    ax2.set_xlabel("time [s]")
    legend(ax2)
    ax2.grid(True, alpha=0.3)


@figure("random-square", "fig2_12_stationary_points.png")
def _fig_rs2(rec: Record, fig: Any) -> None:
    from lau_platform import lau_model

    ax = fig.add_subplot(111)
    ax.plot(rec["branch_x_mm"], rec["branch_up_n"], "C0-", lw=0.8, label="F_up (simulator)")
    ax.plot(rec["branch_x_mm"], rec["branch_down_n"], "C1-", lw=0.8,
            label="F_down (simulator)")
    xb = np.linspace(lau_model.POLY_VALID_LO_MM, lau_model.POLY_VALID_HI_MM, 200)
    ax.plot(xb, [lau_model.f_mag_up(x) for x in xb], "C0:", lw=1.5, label="(2.5) up")
    ax.plot(xb, [lau_model.f_mag_down(x) for x in xb], "C1:", lw=1.5, label="(2.6) down")
    ins = rec["stationary_inside"] > 0
    val = rec["stationary_valid"] > 0
    xs, fs = rec["stationary_x_mm"], rec["stationary_f_mag_n"]
    ax.plot(xs[ins & val], fs[ins & val], "k.", label="stationary points (2.1)")
    ax.plot(xs[~ins & val], fs[~ins & val], "rx", label="outside the loop")
    ax.plot(xs[~val], fs[~val], "o", mfc="none", color="0.5",
            label="on the O-ring / limiter (not valid)")
    ax.set_xlabel("position [mm]")
    ax.set_ylabel("magnetic force [N]")
    ax.set_title("Stationary points on the magnetic loop (cf. thesis Fig. 2.12)")
    ax.grid(True, alpha=0.3)
    legend(ax)


# ------------------------------------------------------------------------------------------
# input-history (Fig. 2.8 / 2.9)
# ------------------------------------------------------------------------------------------
HIST_PA_BAR = 0.42
HIST_PB_BAR = 0.48
HIST_STAIR_STEPS = 6
HIST_PERIODIC_STEPS = 3
HIST_CYCLES = 5


def _history_programs() -> dict[str, list[float]]:
    """Level sequences (bar) of the three experiments, each starting after the approach."""
    a, b = HIST_PA_BAR, HIST_PB_BAR
    stair = [a + (b - a) * (k + 1) / HIST_STAIR_STEPS for k in range(HIST_STAIR_STEPS)]
    down = [a + (b - a) * k / HIST_STAIR_STEPS for k in range(HIST_STAIR_STEPS - 1, -1, -1)]
    pu = [a + (b - a) * (k + 1) / HIST_PERIODIC_STEPS for k in range(HIST_PERIODIC_STEPS)]
    pd = [a + (b - a) * k / HIST_PERIODIC_STEPS for k in range(HIST_PERIODIC_STEPS - 1, -1, -1)]
    n = HIST_STAIR_STEPS
    return {"one_step": [b] * n + [a] * n, "staircase": stair + down,
            "periodic": (pu + pd) * HIST_CYCLES}


@scenario("input-history",
          "Fig. 2.8/2.9: same end pressure via different input histories; persistent loop",
          default_duration_s=54.0)
def input_history(ctx: RunContext) -> ScenarioResult:
    """Three runs from the same start (0.42 bar approached from rest): one step to 0.48 bar and
    back, a 6-step staircase to 0.48 bar and back (same timing), and a periodic 3-step stair
    (5 cycles). Each level is held ``duration / 54`` seconds."""
    cfg = _bench(ctx)
    progs = _history_programs()
    n_total = sum(len(v) for v in progs.values())
    hold = ctx.duration_s / n_total
    every = max(1, _ticks(cfg, RECORD_SAMPLE_S))
    rec = _new_record(ctx, "input-history")
    settled: dict[str, np.ndarray] = {}
    start: dict[str, float] = {}
    pre = approach_profile(cfg, HIST_PA_BAR)
    with _progress(ctx, len(progs) * len(pre) + n_total * _ticks(cfg, hold),
                   "input-history") as bar:
        for name, levels in progs.items():
            plant = LauPlant(cfg, seed=ctx.seed)
            drive(plant, pre[:-1], every=len(pre), progress=bar)
            s0 = drive(plant, pre[-1:], every=1)
            start[name] = float(s0["x_m"][0] * 1e3)
            s = drive(plant, _levels_profile(cfg, levels, hold), every=every, progress=bar)
            settled[name] = _settled(s["x_m"] * 1e3, len(levels))
            rec.add(f"{name}_t_s", s["t_s"] - s["t_s"][0], "s")
            rec.add(f"{name}_x_mm", s["x_m"] * 1e3, "mm")
            rec.add(f"{name}_p_set_bar", s["p_set_bar"], "bar")
            rec.add(f"{name}_levels_bar", np.asarray(levels), "bar")
            rec.add(f"{name}_settled_mm", settled[name], "mm")
    one, stair, per = settled["one_step"], settled["staircase"], settled["periodic"]
    k = HIST_STAIR_STEPS
    cyc = per.reshape(HIST_CYCLES, 2 * HIST_PERIODIC_STEPS)
    top = cyc[:, HIST_PERIODIC_STEPS - 1]
    bottom = cyc[:, -1]
    metrics = {
        "start_position_mm": start["one_step"],
        "final_one_step_mm": float(one[k - 1]),
        "final_staircase_mm": float(stair[k - 1]),
        "history_difference_um": float((one[k - 1] - stair[k - 1]) * 1e3),
        "return_offset_one_step_um": float((one[-1] - start["one_step"]) * 1e3),
        "return_offset_staircase_um": float((stair[-1] - start["staircase"]) * 1e3),
        "loop_first_cycle_change_nm": float(max(abs(top[1] - top[0]),
                                                abs(bottom[1] - bottom[0])) * 1e6),
        "loop_last_cycle_change_nm": float(max(abs(top[-1] - top[-2]),
                                               abs(bottom[-1] - bottom[-2])) * 1e6),
        "loop_width_um": float((top[-1] - bottom[-1]) * 1e3),
    }
    _add_branches(rec, cfg)
    rec.meta["hold_s"] = hold
    return ScenarioResult(rec, metrics, {"hold_s": hold})


@figure("input-history", "fig2_8_input_history.png")
def _fig_ih(rec: Record, fig: Any) -> None:
    ax1 = fig.add_subplot(211)
    ax2 = fig.add_subplot(212, sharex=ax1)
    for name, label in (("one_step", "one step"), ("staircase", "6-step staircase")):
        ax1.plot(rec[f"{name}_t_s"], rec[f"{name}_p_set_bar"], lw=0.8, label=label)
        ax2.plot(rec[f"{name}_t_s"], rec[f"{name}_x_mm"], lw=0.8, label=label)
    ax1.set_ylabel("pressure setpoint [bar]")
    ax1.set_title("Final position depends on the input history (cf. thesis Fig. 2.8)")
    legend(ax1)
    ax1.grid(True, alpha=0.3)
    ax2.set_ylabel("position [mm]")
    ax2.set_xlabel("time [s]")
    ax2.grid(True, alpha=0.3)


@figure("input-history", "fig2_9_persistent_loop.png")
def _fig_ih2(rec: Record, fig: Any) -> None:
    ax = fig.add_subplot(111)
    p, x = rec["periodic_p_set_bar"], rec["periodic_x_mm"]
    n_c = HIST_CYCLES
    per = len(p) // n_c
    for c in range(n_c):
        sl = slice(c * per, (c + 1) * per)
        ax.plot(p[sl], x[sl], lw=0.8, label=f"cycle {c + 1}")
    lv = rec["periodic_levels_bar"]
    ax.plot(lv, rec["periodic_settled_mm"], "k.", ms=5, label="settled points")
    ax.plot(rec["branch_up_bar"], rec["branch_x_mm"], "k:", lw=0.8, label="equilibria on F_up")
    ax.plot(rec["branch_down_bar"], rec["branch_x_mm"], "k--", lw=0.8,
            label="equilibria on F_down")
    ax.set_xlim(HIST_PA_BAR - 0.02, HIST_PB_BAR + 0.02)
    ax.set_ylim(float(x.min()) - 0.4, float(x.max()) + 0.4)
    ax.set_xlabel("pressure setpoint [bar]")
    ax.set_ylabel("position [mm]")
    ax.set_title("Periodic stair input converges to a persistent loop (cf. thesis Fig. 2.9)")
    ax.grid(True, alpha=0.3)
    legend(ax)
