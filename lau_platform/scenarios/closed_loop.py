"""Closed-loop single-unit scenarios of issue 3 (thesis Fig. 3.5/3.6 and chapter 5).

``dca-open-loop`` runs the allocation stage alone (no plant); the others run the agent against
``sim.plant.LauPlant`` in the lockstep loop of :mod:`lau_platform.runtime` (in this process or
over Zenoh). Metrics are
documented in ``docs/metrics.md``; every steady-state figure is computed on the simulator's
true position against the setpoint over the window given in the notes, and repeated on the
interferometer reading (``*_ifm``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from lau_platform.design import derive_design
from lau_platform.disturbance_observer import PneumaticModel
from lau_platform.errors import UsageError
from lau_platform.frequency_split import FrequencySplit
from lau_platform.kf_compensation import KfCompensation
from lau_platform.lau_model import guarded_k_motor
from lau_platform.params import BAR_TO_PA, BenchConfig
from lau_platform.plotting import figure
from lau_platform.records import Record
from lau_platform.rng import child_rng
from lau_platform.runtime import Controls
from lau_platform.scenarios import (
    RunContext,
    ScenarioResult,
    require_bench,
    run_system,
    scenario,
)
from lau_platform.system import system_of
from sim.plant import BenchPlant, LauPlant


def _tuning(ctx: RunContext) -> str:
    t = ctx.options.get("tuning") or ctx.config.control.default_tuning
    if t not in ("thesis", "improved"):
        raise UsageError(f"--tuning: expected thesis or improved, got {t!r}")
    return t


def _record(ctx: RunContext, name: str, tuning: str) -> Record:
    from lau_platform.config import to_dict

    rec = Record(scenario=name, seed=ctx.seed, config=to_dict(ctx.config))
    rec.meta["tuning"] = tuning
    return rec


# ------------------------------------------------------------------------ DCA open loop
@scenario("dca-open-loop", "Fig. 3.5/3.6: square tau_c with noise into the allocation stage "
          "alone; KF compensation vs direct pressure command", 4.0)
def run_dca_open_loop(ctx: RunContext) -> ScenarioResult:
    """Square tau_c (14.0/15.0 N at 0.5 Hz) plus white noise (0.05 N std) at x = 2.5 mm.

    The actual pressure is the nominal actuator model (2.16) (ZOH) driven by the DAC-rounded
    command; ``kf``: command from the KF compensation (3.58), ``direct``: the transformation
    output (3.40) fed straight to the DAC (what Fig. 3.6 compares).
    """
    cfg: BenchConfig = require_bench(ctx, "closed-loop scenarios")
    tuning = _tuning(ctx)
    d = derive_design(cfg, tuning)
    ts = cfg.simulation.ts_s
    n = max(round(ctx.duration_s / ts), 2)
    t = np.arange(n) * ts
    rng = child_rng(ctx.seed, "dca-open-loop", "tau_noise")
    tau = 14.5 + 0.5 * np.sign(np.sin(2 * np.pi * 0.5 * t + 1e-9)) + 0.05 * rng.standard_normal(n)
    n_per_bar = cfg.plant.area_m2 * BAR_TO_PA
    x_mm = 2.5
    km = guarded_k_motor(x_mm)
    pd = cfg.dac.pressure_bar

    def dac(u: float) -> float:
        u = min(max(u, pd.min_value), pd.max_value)
        return pd.min_value + round((u - pd.min_value) / pd.lsb) * pd.lsb

    split = FrequencySplit(d.split, float(tau[0]))
    u0 = float(tau[0]) / n_per_bar
    kf = KfCompensation(d.kf, u0)
    act_kf = PneumaticModel(cfg.pneumatic, ts, u0)
    act_direct = PneumaticModel(cfg.pneumatic, ts, u0)
    cols = np.empty((n, 8))
    for k in range(n):
        fl, fh = split.step(float(tau[k]))
        u_c = fl / n_per_bar                                   # (3.40)
        u = kf.step(u_c)                                       # (3.58)
        i_ma = 1e3 * fh / km * d.inv_k_current                 # (3.41), (3.59)
        p_kf = act_kf.output_bar
        p_dir = act_direct.output_bar
        act_kf.step(dac(u))
        act_direct.step(dac(u_c))
        cols[k] = (fl, fh, u_c, u, i_ma, p_kf, p_dir, tau[k])
    rec = _record(ctx, "dca-open-loop", tuning)
    rec.add("t_s", t, "s")
    for j, (name, unit) in enumerate((("f_low_n", "N"), ("f_high_n", "N"),
                                      ("u_c_pressure_bar", "bar"), ("u_pressure_bar", "bar"),
                                      ("u_current_ma", "mA"), ("p_actual_kf_bar", "bar"),
                                      ("p_actual_direct_bar", "bar"), ("tau_c_n", "N"))):
        rec.add(name, cols[:, j], unit)
    u_c = cols[:, 2]
    metrics = {
        "kf_error_rms_bar": float(np.sqrt(np.mean((u_c - cols[:, 5]) ** 2))),
        "direct_error_rms_bar": float(np.sqrt(np.mean((u_c - cols[:, 6]) ** 2))),
        "coil_current_dc_ma": float(np.mean(cols[:, 4])),
    }
    notes = {"tuning": tuning, "position_mm": x_mm,
             "actual_pressure": "nominal G_pneumatic (2.16), ZOH, after 16-bit DAC rounding"}
    return ScenarioResult(rec, metrics, notes)


# --------------------------------------------------------------------- closed-loop helpers
def _ss_metrics(rec: Record, i0: int, i1: int, setpoint_nm: float,
                idx: np.ndarray | None = None) -> dict[str, float]:
    """Steady-state metrics on ticks [i0, i1) (or the index array ``idx``); the error is
    taken against ``setpoint_nm`` (or, with ``idx``, against the recorded setpoint r)."""
    if idx is None:
        idx = np.arange(i0, i1)
        ref: Any = setpoint_nm
    else:
        ref = rec["r_nm"][idx]
    x = rec["x_true_nm"][idx] - ref
    xi = rec["x_ifm_nm"][idx] - ref
    i_ma = rec["applied_current_ma"][idx]
    p = rec["applied_pressure_bar"][idx]
    return {
        "ss_error_std_nm": float(np.std(x)),
        "ss_error_p2p_nm": float(np.ptp(x)),
        "ss_error_mean_nm": float(np.mean(x)),
        "ss_error_std_nm_ifm": float(np.std(xi)),
        "ss_error_p2p_nm_ifm": float(np.ptp(xi)),
        "coil_current_mean_ua": float(np.mean(i_ma) * 1e3),
        "pressure_bar": float(np.mean(p)),
    }


def _coil_peaks(rec: Record, r_ohm: float) -> dict[str, float]:
    i = rec["applied_current_ma"]
    peak = float(np.max(np.abs(i)))
    return {"coil_current_peak_ma": peak, "coil_power_peak_mw": r_ohm * (peak * 1e-3) ** 2 * 1e3}


#: The nm scenarios (``hold``, ``nm-steps``) start at the operating point: ``LauPlant(x0_mm=X)``
#: puts the mover at rest at X with the chamber filled to the holding pressure, and the agent
#: starts in the matching equilibrium from the first frame (``LauAgent._start``). The magnetic
#: memory is put on the ascending branch ("came up from the O-ring", as after the mm step that
#: precedes the nm experiments in chapter 5; the same state a lift-off from rest leaves). The
#: first ``SETTLE_S`` seconds (EKF covariance and integrator settling) are not evaluated.
#: Before, these scenarios lifted off from the O-ring in a 6 s pre-roll; its transient leaked
#: into the windows (docs/validation.md, "Start at the operating point").
SETTLE_S = 1.0


def _plant_config(cfg: BenchConfig, x0_mm: float | None) -> BenchConfig:
    """The plant's config: at an operating point the magnetic memory starts ascending."""
    if x0_mm is None or cfg.magnetic.initial_branch == "up":
        return cfg
    return dataclasses.replace(cfg, magnetic=dataclasses.replace(cfg.magnetic,
                                                                 initial_branch="up"))


def _closed_loop(ctx: RunContext, name: str, x0_mm: float | None, r_mm: float,
                 schedule: dict[int, Any], n_ticks: int | None = None
                 ) -> tuple[Record, str, int]:
    cfg: BenchConfig = require_bench(ctx, "closed-loop scenarios")
    tuning = _tuning(ctx)
    unit = LauPlant(_plant_config(ctx.plant_cfg, x0_mm), unit="unit0", seed=ctx.seed,
                    x0_mm=x0_mm)
    if n_ticks is None:
        n_ticks = round(ctx.duration_s / cfg.simulation.ts_s)
    n = max(n_ticks, 10)
    rec = _record(ctx, name, tuning)
    rec.meta["plant_x0_mm"] = x0_mm
    rec.meta["plant_initial_pressure_bar"] = unit.initial_pressure_bar

    def setpoint(c: Controls) -> None:
        c.units[0].set_setpoint_mm(r_mm)

    run_system(ctx, name, system_of(cfg), BenchPlant(unit), n, rec, tuning=tuning,
               setup=setpoint, schedule=schedule)
    return rec, tuning, n


def _pneumatic_force(cfg: BenchConfig, rec: Record, i0: int, i1: int) -> float:
    return float(np.mean(rec["p_true_bar"][i0:i1]) * cfg.plant.area_m2 * BAR_TO_PA)


#: Start of the mm-step steady-state window after settling to +-100 nm (s).
SS_AFTER_SETTLING_S = 2.0


@scenario("mm-step", "Fig. 5.1-5.5: from rest on the O-ring to 2.5 mm and hold", 12.0)
def run_mm_step(ctx: RunContext) -> ScenarioResult:
    cfg: BenchConfig = require_bench(ctx, "closed-loop scenarios")
    target_nm = 2.5e6
    rec, tuning, n = _closed_loop(ctx, "mm-step", None, 2.5, {})
    ts = cfg.simulation.ts_s
    x = rec["x_true_nm"]
    err = np.abs(x - target_nm)
    outside = np.nonzero(err > 100.0)[0]
    settle_i = int(outside[-1]) + 1 if outside.size else 0
    settled = settle_i < n
    # Steady state: from SS_AFTER_SETTLING_S after settling to the end, and at least the last
    # quarter of the run. The position settles before the coil does: with the desaturation the
    # coil share of the move decays as e^(-g t) (g = 5 rad/s: ~2 mA one second after settling).
    i0 = 3 * n // 4
    if settled:
        i0 = min(i0, settle_i + round(SS_AFTER_SETTLING_S / ts))
    m: dict[str, Any] = {
        "max_speed_mm_s": float(np.max(np.abs(rec["v_true_mm_s"]))),
        "overshoot_um": float(max(0.0, (np.max(x) - target_nm) * 1e-3)),
        "settling_time_s": float(settle_i * ts) if settled else float("nan"),
    }
    m.update(_coil_peaks(rec, cfg.plant.coil_resistance_ohm))
    ss = _ss_metrics(rec, i0, n, target_nm)
    m["pressure_bar"] = ss.pop("pressure_bar")
    m["pneumatic_force_n"] = _pneumatic_force(cfg, rec, i0, n)
    m.update(ss)
    notes = {"tuning": tuning, "steady_state_window_s": [i0 * ts, n * ts],
             "settling_band_nm": 100.0,
             "steady_state_reference": "true position (simulator) against the 2.5 mm setpoint; "
                                       "*_ifm: the same from the interferometer reading"}
    return ScenarioResult(rec, m, notes)


_START_NOTE = ("at rest at 2.555 mm, chamber at the holding pressure, magnetic memory on the "
               "ascending branch; the agent starts in the matching equilibrium")


@scenario("nm-steps", "Fig. 5.6-5.8: at 2.555 mm, steps of +100 nm then +10 nm "
          "(starts at rest at the operating point)", 16.0)
def run_nm_steps(ctx: RunContext) -> ScenarioResult:
    cfg: BenchConfig = require_bench(ctx, "closed-loop scenarios")
    ts = cfg.simulation.ts_s
    base = 2.555
    n = max(round(ctx.duration_s / ts), 40)
    # The first min(SETTLE_S, duration/4) are not evaluated; the rest is split in thirds.
    k0 = round(min(SETTLE_S, ctx.duration_s / 4) / ts)
    seg = (n - k0) // 3
    k1, k2 = k0 + seg, k0 + 2 * seg
    schedule = {k1: lambda c: c.units[0].set_setpoint_mm(base + 100e-6),
                k2: lambda c: c.units[0].set_setpoint_mm(base + 110e-6)}
    rec, tuning, n = _closed_loop(ctx, "nm-steps", base, base, schedule, n)
    x = rec["x_true_nm"]
    half = seg // 2

    def mean(a: int, b: int) -> float:
        return float(np.mean(x[a:b]))

    lvl0, lvl1, lvl2 = mean(k1 - half, k1), mean(k2 - half, k2), mean(n - half, n)
    m: dict[str, Any] = {"step100_measured_nm": lvl1 - lvl0, "step10_measured_nm": lvl2 - lvl1}
    m.update(_coil_peaks(rec, cfg.plant.coil_resistance_ohm))
    # Steady state: the second half of each of the three segments, error against its setpoint.
    wins = [(k1 - half, k1), (k2 - half, k2), (n - half, n)]
    idx = np.concatenate([np.arange(a, b) for a, b in wins])
    ss = _ss_metrics(rec, 0, 0, base * 1e6, idx=idx)
    m["pressure_bar"] = ss.pop("pressure_bar")
    m["pneumatic_force_n"] = _pneumatic_force(cfg, rec, k1 - half, k1)
    m.update(ss)
    notes = {"tuning": tuning, "steps_at_s": [k1 * ts, k2 * ts], "start": _START_NOTE,
             "steady_state_window_s": [[a * ts, b * ts] for a, b in wins],
             "pneumatic_force_window_s": [(k1 - half) * ts, k1 * ts],
             "step_levels": "means of the true position over the second half of each segment"}
    return ScenarioResult(rec, m, notes)


@scenario("hold", "2.555 mm held for 60 s with every disturbance on (starts at rest at the "
          "operating point)", 60.0)
def run_hold(ctx: RunContext) -> ScenarioResult:
    cfg: BenchConfig = require_bench(ctx, "closed-loop scenarios")
    ts = cfg.simulation.ts_s
    base = 2.555
    rec, tuning, n = _closed_loop(ctx, "hold", base, base, {}, round(ctx.duration_s / ts))
    i0 = round(min(SETTLE_S, ctx.duration_s / 4) / ts)
    m: dict[str, Any] = _ss_metrics(rec, i0, n, base * 1e6)
    m["pneumatic_force_n"] = _pneumatic_force(cfg, rec, i0, n)
    m.update(_coil_peaks(rec, cfg.plant.coil_resistance_ohm))
    notes = {"tuning": tuning, "steady_state_window_s": [i0 * ts, n * ts],
             "start": _START_NOTE}
    return ScenarioResult(rec, m, notes)


# ---------------------------------------------------------------------------------- plots
def _t(rec: Record) -> np.ndarray:
    return rec["t_s"]


@figure("dca-open-loop", "fig3_5_dca_step_response.png")
def fig3_5(rec: Record, fig: Any) -> None:
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
    t = _t(rec)
    ax1.plot(t, rec["tau_c_n"], lw=0.5, label="tau_c")
    ax1.plot(t, rec["f_low_n"], label="f_c,l (pneumatic)")
    ax1.set_ylabel("force [N]")
    ax1.legend(fontsize=7)
    ax2.plot(t, rec["u_pressure_bar"], lw=0.6, label="u_pressure (KF)")
    ax2.plot(t, rec["u_c_pressure_bar"], label="u_c,pressure")
    ax2.set_ylabel("pressure [bar]")
    ax2.legend(fontsize=7)
    ax3.plot(t, rec["u_current_ma"], lw=0.5)
    ax3.set_ylabel("current [mA]")
    ax3.set_xlabel("t [s]")
    fig.suptitle("Fig. 3.5: dynamic control allocation, step response")


@figure("dca-open-loop", "fig3_6_kf_compensation.png")
def fig3_6(rec: Record, fig: Any) -> None:
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    t = _t(rec)
    ax1.plot(t, rec["u_c_pressure_bar"], label="u_c")
    ax1.plot(t, rec["p_actual_kf_bar"], label="actual, KF stage")
    ax1.plot(t, rec["p_actual_direct_bar"], label="actual, direct")
    ax1.set_ylabel("pressure [bar]")
    ax1.legend(fontsize=7)
    ax2.plot(t, 1e3 * (rec["u_c_pressure_bar"] - rec["p_actual_kf_bar"]), label="KF")
    ax2.plot(t, 1e3 * (rec["u_c_pressure_bar"] - rec["p_actual_direct_bar"]), label="direct")
    ax2.set_ylabel("u_c - u_actual [mbar]")
    ax2.set_xlabel("t [s]")
    ax2.legend(fontsize=7)
    fig.suptitle("Fig. 3.6: Kalman-filter compensation, pneumatic actuation")


def _position_fig(rec: Record, fig: Any, title: str, scale: float, unit: str) -> None:
    ax = fig.subplots(1, 1)
    t = _t(rec)
    ax.plot(t, rec["x_ifm_nm"] * scale, lw=0.4, label="interferometer")
    ax.plot(t, rec["x_true_nm"] * scale, lw=0.6, label="true")
    ax.plot(t, rec["r0_nm"] * scale, "--", lw=0.8, label="r0 (profile)")
    ax.plot(t, rec["r_nm"] * scale, ":", lw=0.8, label="r")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"position [{unit}]")
    ax.legend(fontsize=7)
    fig.suptitle(title)


@figure("mm-step", "fig5_1_mm_step_response.png")
def fig5_1(rec: Record, fig: Any) -> None:
    _position_fig(rec, fig, "Fig. 5.1: step response in the millimetre range", 1e-6, "mm")


@figure("mm-step", "fig5_2_speed_and_error.png")
def fig5_2(rec: Record, fig: Any) -> None:
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    t = _t(rec)
    ax1.plot(t, rec["v_hat_nm_s"] * 1e-6, lw=0.5, label="estimated")
    ax1.plot(t, rec["v_true_mm_s"], lw=0.5, label="true")
    ax1.axhline(1.0, color="k", ls=":", lw=0.8)
    ax1.set_ylabel("speed [mm/s]")
    ax1.legend(fontsize=7)
    ax2.plot(t, (rec["r0_nm"] - rec["x_true_nm"]) * 1e-3, lw=0.5)
    ax2.set_ylabel("r0 - x [um]")
    ax2.set_xlabel("t [s]")
    fig.suptitle("Fig. 5.2: speed and position error, millimetre range")


@figure("mm-step", "fig5_3_pressure_step.png")
def fig5_3(rec: Record, fig: Any) -> None:
    ax = fig.subplots(1, 1)
    t = _t(rec)
    ax.plot(t, rec["applied_pressure_bar"], lw=0.5, label="u_pressure (setpoint)")
    ax.plot(t, rec["p_sensor_bar"], lw=0.5, label="sensor")
    ax.plot(t, rec["p_true_bar"], lw=0.5, label="true chamber")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("pressure [bar]")
    ax.legend(fontsize=7)
    fig.suptitle("Fig. 5.3: pressure step response")


def _fd_fig(rec: Record, fig: Any, title: str) -> None:
    ax = fig.subplots(1, 1)
    ax.plot(_t(rec), rec["f_d_hat_n"] * 1e3, lw=0.5)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("F_d estimate [mN]")
    fig.suptitle(title)


@figure("mm-step", "fig5_4_disturbance_estimate.png")
def fig5_4(rec: Record, fig: Any) -> None:
    _fd_fig(rec, fig, "Fig. 5.4: estimated disturbance force, millimetre range")


def _force_fig(rec: Record, fig: Any, title: str) -> None:
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    t = _t(rec)
    ax1.plot(t, rec["tau_c_n"], lw=0.5, label="tau_c")
    ax1.plot(t, rec["f_low_n"], lw=0.8, label="pneumatic share")
    ax1.set_ylabel("force [N]")
    ax1.legend(fontsize=7)
    ax2.plot(t, rec["f_high_n"] * 1e3, lw=0.5, label="coil share f_c,h [mN]")
    ax2.plot(t, rec["applied_current_ma"], lw=0.5, label="coil current command [mA]")
    ax2.set_ylabel("coil [mN] / [mA]")
    ax2.set_xlabel("t [s]")
    ax2.legend(fontsize=7)
    fig.suptitle(title)


@figure("mm-step", "fig5_5_force_distribution.png")
def fig5_5(rec: Record, fig: Any) -> None:
    _force_fig(rec, fig, "Fig. 5.5: force distribution, millimetre step")


@figure("nm-steps", "fig5_6_nm_steps.png")
def fig5_6(rec: Record, fig: Any) -> None:
    ax = fig.subplots(1, 1)
    t = _t(rec)
    base = rec["r_nm"][0]
    ax.plot(t, rec["x_ifm_nm"] - base, lw=0.3, label="interferometer")
    ax.plot(t, rec["x_true_nm"] - base, lw=0.5, label="true")
    w = 500
    if t.size > w:
        # Centred 50 ms average over full windows only (no zero-padded edges).
        ma = np.convolve(rec["x_ifm_nm"] - base, np.ones(w) / w, mode="valid")
        ax.plot(t[w // 2: w // 2 + ma.size], ma, lw=1.0, label="moving average (50 ms)")
    ax.plot(t, rec["r_nm"] - base, "k:", lw=0.8, label="r")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("position - 2.555 mm [nm]")
    ax.legend(fontsize=7)
    fig.suptitle("Fig. 5.6: step response in the nanometre range at 2.555 mm")


@figure("nm-steps", "fig5_7_disturbance_estimate_nm.png")
def fig5_7(rec: Record, fig: Any) -> None:
    _fd_fig(rec, fig, "Fig. 5.7: estimated disturbance force, nanometre range")


@figure("nm-steps", "fig5_8_force_distribution_nm.png")
def fig5_8(rec: Record, fig: Any) -> None:
    _force_fig(rec, fig, "Fig. 5.8: force distribution, nanometre steps")


@figure("hold", "hold_position.png")
def fig_hold(rec: Record, fig: Any) -> None:
    ax = fig.subplots(1, 1)
    base = rec["r_nm"][0]
    ax.plot(_t(rec), rec["x_true_nm"] - base, lw=0.4, label="true")
    ax.plot(_t(rec), rec["x_ifm_nm"] - base, lw=0.2, alpha=0.6, label="interferometer")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("position - 2.555 mm [nm]")
    ax.legend(fontsize=7)
    fig.suptitle("hold at 2.555 mm, all disturbances on")
