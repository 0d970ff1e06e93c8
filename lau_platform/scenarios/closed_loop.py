"""Closed-loop single-unit scenarios (thesis Fig. 3.5/3.6 and chapter 5).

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

from lau_platform import lau_model
from lau_platform.design import derive_design
from lau_platform.disturbance_observer import PneumaticModel
from lau_platform.frequency_split import FrequencySplit
from lau_platform.kf_compensation import KfCompensation
from lau_platform.lau_model import guarded_k_motor
from lau_platform.params import BAR_TO_PA, NM_OPERATING_POINT_MM, BenchConfig
from lau_platform.plotting import (
    figure,
    grid,
    legend,
    liftoff_time,
    mark_events,
    moving_average,
    on_orings,
    shade_spans,
)
from lau_platform.records import Record
from lau_platform.rng import child_rng
from lau_platform.runtime import Controls
from lau_platform.runtime.units import check_tuning
from lau_platform.scenarios import (
    RunContext,
    ScenarioResult,
    require_bench,
    run_system,
    scenario,
    withhold,
)
from lau_platform.system import system_of
from sim.plant import BenchPlant, LauPlant


def _tuning(ctx: RunContext) -> str:
    return check_tuning(ctx.options.get("tuning") or ctx.config.control.default_tuning)


def _record(ctx: RunContext, name: str, tuning: str) -> Record:
    from lau_platform.config import to_dict

    rec = Record(scenario=name, seed=ctx.seed, config=to_dict(ctx.config))
    rec.meta["tuning"] = tuning
    return rec


# ------------------------------------------------------------------------ DCA open loop
#: The square tau_c of Fig. 3.5/3.6: mean +- amplitude (N) at DCA_SQUARE_HZ, plus white noise.
DCA_TAU_MEAN_N = 14.5
DCA_TAU_AMPLITUDE_N = 0.5
DCA_SQUARE_HZ = 0.5
DCA_NOISE_STD_N = 0.05
#: sign(sin(phase)) of the square wave is +1, not 0, at t = 0.
_DCA_PHASE_RAD = 1e-9
#: Mover position (mm) at which the motor factor of the coil share is evaluated.
DCA_POSITION_MM = 2.5
#: Recorded signals of dca-open-loop (name, unit), the columns of one tick's row.
_DCA_SIGNALS = (("f_low_n", "N"), ("f_high_n", "N"), ("u_c_pressure_bar", "bar"),
                ("u_pressure_bar", "bar"), ("u_current_ma", "mA"), ("p_actual_kf_bar", "bar"),
                ("p_actual_direct_bar", "bar"), ("tau_c_n", "N"))


@scenario("dca-open-loop", "Fig. 3.5/3.6: square tau_c with noise into the allocation stage "
          "alone; KF compensation vs direct pressure command", 4.0)
def run_dca_open_loop(ctx: RunContext) -> ScenarioResult:
    """Square tau_c (14.0/15.0 N at 0.5 Hz) plus white noise (0.05 N std) at x = 2.5 mm
    (the ``DCA_*`` constants).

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
    tau = (DCA_TAU_MEAN_N
           + DCA_TAU_AMPLITUDE_N * np.sign(np.sin(2 * np.pi * DCA_SQUARE_HZ * t + _DCA_PHASE_RAD))
           + DCA_NOISE_STD_N * rng.standard_normal(n))
    n_per_bar = cfg.plant.area_m2 * BAR_TO_PA
    x_mm = DCA_POSITION_MM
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
    cols = np.empty((n, len(_DCA_SIGNALS)))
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
    col: dict[str, np.ndarray] = {}
    for j, (name, unit) in enumerate(_DCA_SIGNALS):
        col[name] = cols[:, j]
        rec.add(name, col[name], unit)
    err_kf = col["u_c_pressure_bar"] - col["p_actual_kf_bar"]
    err_direct = col["u_c_pressure_bar"] - col["p_actual_direct_bar"]
    metrics = {
        "kf_error_rms_bar": float(np.sqrt(np.mean(err_kf ** 2))),
        "direct_error_rms_bar": float(np.sqrt(np.mean(err_direct ** 2))),
        "coil_current_dc_ma": float(np.mean(col["u_current_ma"])),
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
#: first ``SETTLE_S`` seconds (EKF covariance and integrator settling) are not evaluated. A
#: lift-off from the O-ring would leave its transient in the windows (docs/validation.md,
#: "Start of the nm scenarios: at the operating point").
SETTLE_S = 1.0

#: Shortest closed-loop run (ticks), so that every window below holds samples.
_MIN_TICKS = 10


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
    n = max(n_ticks, _MIN_TICKS)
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


#: Start of the mm-step steady-state window after settling to +-MM_SETTLING_BAND_NM (s).
SS_AFTER_SETTLING_S = 2.0
#: The mm step of Fig. 5.1-5.5: from rest on the O-ring to this height (mm).
MM_STEP_TARGET_MM = 2.5
#: Settling band of the mm step around its target (nm).
MM_SETTLING_BAND_NM = 100.0
#: Metrics of a steady-state window (:func:`_ss_metrics`, plus the mean pneumatic force).
SS_METRICS = ("ss_error_std_nm", "ss_error_p2p_nm", "ss_error_mean_nm", "ss_error_std_nm_ifm",
              "ss_error_p2p_nm_ifm", "coil_current_mean_ua", "pressure_bar",
              "pneumatic_force_n")


@scenario("mm-step", "Fig. 5.1-5.5: from rest on the O-ring to 2.5 mm and hold", 12.0)
def run_mm_step(ctx: RunContext) -> ScenarioResult:
    cfg: BenchConfig = require_bench(ctx, "closed-loop scenarios")
    target_nm = MM_STEP_TARGET_MM * 1e6
    rec, tuning, n = _closed_loop(ctx, "mm-step", None, MM_STEP_TARGET_MM, {})
    ts = cfg.simulation.ts_s
    x = rec["x_true_nm"]
    err = np.abs(x - target_nm)
    outside = np.nonzero(err > MM_SETTLING_BAND_NM)[0]
    settle_i = int(outside[-1]) + 1 if outside.size else 0
    settled = settle_i < n
    # Steady state: from SS_AFTER_SETTLING_S after settling to the end, and at least the last
    # quarter of the run. The position settles before the coil does: with the desaturation the
    # coil share of the move decays as e^(-g t) (g = 5 rad/s: ~2 mA one second after settling).
    i0 = 3 * n // 4  # the last quarter of the run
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
             "settling_band_nm": MM_SETTLING_BAND_NM,
             "steady_state_reference": "true position (simulator) against the 2.5 mm setpoint; "
                                       "*_ifm: the same from the interferometer reading"}
    return ScenarioResult(rec, m, notes, _unsettled(m, settled, settle_i <= i0))


def _unsettled(m: dict[str, Any], settled: bool, before_window: bool) -> dict[str, str]:
    """The mm-step metrics a run too short to settle cannot give (removed from ``m``)."""
    band = f"within {MM_SETTLING_BAND_NM:g} nm of {MM_STEP_TARGET_MM:g} mm"
    out: dict[str, str] = {}
    if not settled:
        out = withhold(m, ["settling_time_s"], f"the position never settled {band}")
    if not before_window:
        out |= withhold(m, SS_METRICS, f"the position settled {band} only after the start of "
                        "the steady-state window, or never: a longer --duration")
    return out


#: Time a +100 nm or +10 nm step needs to settle within +-2 nm (measured: 45 ms improved,
#: nm-steps at its default duration), with a factor 2 of margin: the level of a segment is
#: read from its second half, which must start this long after the step.
NM_STEP_SETTLE_S = 0.1
#: The two nm steps of Fig. 5.6: +100 nm, then +10 nm more (mm).
NM_STEP1_MM = 100e-6
NM_STEP2_MM = 110e-6
#: Shortest nm-steps run (ticks): three segments with samples in each half.
_NM_MIN_TICKS = 40

_START_NOTE = ("at rest at 2.555 mm, chamber at the holding pressure, magnetic memory on the "
               "ascending branch; the agent starts in the matching equilibrium")


@scenario("nm-steps", "Fig. 5.6-5.8: at 2.555 mm, steps of +100 nm then +10 nm "
          "(starts at rest at the operating point)", 16.0)
def run_nm_steps(ctx: RunContext) -> ScenarioResult:
    cfg: BenchConfig = require_bench(ctx, "closed-loop scenarios")
    ts = cfg.simulation.ts_s
    base = NM_OPERATING_POINT_MM
    n = max(round(ctx.duration_s / ts), _NM_MIN_TICKS)
    # The first min(SETTLE_S, duration/4) are not evaluated; the rest is split in thirds.
    k0 = round(min(SETTLE_S, ctx.duration_s / 4) / ts)  # a quarter of a short run at most
    seg = (n - k0) // 3  # three segments: before, after +100 nm, after +10 nm
    k1, k2 = k0 + seg, k0 + 2 * seg
    schedule = {k1: lambda c: c.units[0].set_setpoint_mm(base + NM_STEP1_MM),
                k2: lambda c: c.units[0].set_setpoint_mm(base + NM_STEP2_MM)}
    rec, tuning, n = _closed_loop(ctx, "nm-steps", base, base, schedule, n)
    x = rec["x_true_nm"]
    half = seg // 2

    def mean(a: int, b: int) -> float:
        return float(np.mean(x[a:b]))

    lvl0, lvl1, lvl2 = mean(k1 - half, k1), mean(k2 - half, k2), mean(n - half, n)
    short = seg - half < round(NM_STEP_SETTLE_S / ts)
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
    peaks = _coil_peaks(rec, cfg.plant.coil_resistance_ohm)   # over the whole run
    not_computed = withhold(m, [k for k in m if k not in peaks], "segments shorter than 2 x "
                            f"{NM_STEP_SETTLE_S:g} s: a step does not settle before its level "
                            "is read; a longer --duration") if short else {}
    return ScenarioResult(rec, m, notes, not_computed)


@scenario("hold", "2.555 mm held for 60 s with every disturbance on (starts at rest at the "
          "operating point)", 60.0)
def run_hold(ctx: RunContext) -> ScenarioResult:
    cfg: BenchConfig = require_bench(ctx, "closed-loop scenarios")
    ts = cfg.simulation.ts_s
    base = NM_OPERATING_POINT_MM
    rec, tuning, n = _closed_loop(ctx, "hold", base, base, {}, round(ctx.duration_s / ts))
    i0 = round(min(SETTLE_S, ctx.duration_s / 4) / ts)  # a quarter of a short run at most
    m: dict[str, Any] = _ss_metrics(rec, i0, n, base * 1e6)
    m["pneumatic_force_n"] = _pneumatic_force(cfg, rec, i0, n)
    m.update(_coil_peaks(rec, cfg.plant.coil_resistance_ohm))
    notes = {"tuning": tuning, "steady_state_window_s": [i0 * ts, n * ts],
             "start": _START_NOTE}
    return ScenarioResult(rec, m, notes)


# ---------------------------------------------------------------------------------- plots
#: Moving-average windows (s): Fig. 5.6 as the thesis processes it, the hold figure's trend.
NM_AVERAGE_S = 0.05
HOLD_TREND_S = 0.5
#: Half width of Fig. 5.6's zoom on the last step (s).
NM_ZOOM_HALF_S = 1.5
#: Length of the hold figure's zoom on raw samples (s).
HOLD_ZOOM_S = 0.02
#: Fig. 5.1's lower panel zooms on the arrival: the profile is "arrived" within this of r (nm).
ARRIVED_NM = 1000.0


def _t(rec: Record) -> np.ndarray:
    return rec["t_s"]


def _mark_start(rec: Record, axes: list[Any]) -> None:
    """Shade the rest on the O-ring, mark lift-off and the setpoint steps of the notes."""
    t = _t(rec)
    resting = on_orings(rec, ["x_hat_nm"])
    shade_spans(axes, t, resting, "resting on the O-ring (lift-off force ramp)")
    events = []
    t_lift = liftoff_time(t, resting)
    if t_lift is not None:
        events.append((t_lift, f"lift-off at {t_lift:.3g} s"))
    steps = rec.meta.get("notes", {}).get("steps_at_s", [])
    events += [(float(ts), f"setpoint step at {float(ts):.3g} s") for ts in steps]
    mark_events(axes, events)


@figure("dca-open-loop", "fig3_5_dca_step_response.png")
def fig3_5(rec: Record, fig: Any) -> None:
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
    t = _t(rec)
    ax1.plot(t, rec["tau_c_n"], "0.6", lw=0.5, label=r"$\tau_c$ (square + noise)")
    ax1.plot(t, rec["f_low_n"], "C0", lw=1.5, label="$f_{c,l}$: pneumatic share (3.37)")
    ax1.set_ylabel("force [N]")
    ax2.plot(t, rec["u_pressure_bar"], "C1", lw=0.6, label="$u_{pressure}$ (KF, 3.58)")
    ax2.plot(t, rec["u_c_pressure_bar"], "C0", lw=1.2, label="$u_{c,pressure}$ (3.40)")
    ax2.set_ylabel("pressure [bar]")
    ax3.plot(t, rec["u_current_ma"], "C3", lw=0.5, label="$u_{current}$: coil share (3.59)")
    ax3.set_ylabel("current [mA]")
    ax3.set_xlabel("t [s]")
    for ax in (ax1, ax2, ax3):
        legend(ax)
    grid(ax1, ax2, ax3)
    fig.suptitle("Fig. 3.5: dynamic control allocation alone, step response")


@figure("dca-open-loop", "fig3_6_kf_compensation.png")
def fig3_6(rec: Record, fig: Any) -> None:
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    t = _t(rec)
    ax1.plot(t, rec["u_c_pressure_bar"], "k", lw=1.5, label="$u_c$ (3.40)")
    ax1.plot(t, rec["p_actual_kf_bar"], "C0", lw=1.0, label="actual, KF stage (3.58)")
    ax1.plot(t, rec["p_actual_direct_bar"], "C1--", lw=1.0, label="actual, $u_c$ sent directly")
    ax1.set_ylabel("pressure [bar]")
    ax2.plot(t, 1e3 * (rec["u_c_pressure_bar"] - rec["p_actual_kf_bar"]), "C0", label="KF")
    ax2.plot(t, 1e3 * (rec["u_c_pressure_bar"] - rec["p_actual_direct_bar"]), "C1",
             label="direct")
    ax2.set_ylabel("$u_c - u_{actual}$ [mbar]")
    ax2.set_xlabel("t [s]")
    legend(ax1)
    legend(ax2)
    grid(ax1, ax2)
    fig.suptitle("Fig. 3.6: Kalman-filter compensation, pneumatic actuation")


@figure("mm-step", "fig5_1_mm_step_response.png")
def fig5_1(rec: Record, fig: Any) -> None:
    """Position against r0 and r in mm; below, the arrival at r in µm."""
    ax1, ax2 = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    t = _t(rec)
    r = rec["r_nm"]
    ax1.plot(t, rec["x_true_nm"] * 1e-6, "C0", lw=1.5, label="true position")
    ax1.plot(t, rec["r0_nm"] * 1e-6, "C1--", lw=1.0, label="$r_0$: setpoint profile (4.4)")
    ax1.plot(t, r * 1e-6, "k:", lw=1.0, label="r: setpoint")
    ax1.set_ylabel("position [mm]")
    ax2.plot(t, (rec["x_true_nm"] - r) * 1e-3, "C0", lw=2.0, alpha=0.6, label="true - r")
    ax2.plot(t, (rec["x_ifm_nm"] - r) * 1e-3, "C1", lw=0.6, label="interferometer - r")
    arrived = np.nonzero(np.abs(rec["r0_nm"] - r) < ARRIVED_NM)[0]
    if arrived.size:
        dev = np.abs(rec["x_true_nm"][arrived[0]:] - r[arrived[0]:]) * 1e-3
        lim = max(1.3 * float(np.max(dev)), 0.01)
        ax2.set_ylim(-lim, lim)
    ax2.set_ylabel("x - r [µm]")
    ax2.set_title("zoom on the arrival at r (the ramp is off scale)", fontsize=8, loc="left")
    ax2.set_xlabel("t [s]")
    _mark_start(rec, [ax1, ax2])
    legend(ax1)
    legend(ax2)
    grid(ax1, ax2)
    fig.suptitle("Fig. 5.1: step response in the millimetre range")


@figure("mm-step", "fig5_2_speed_and_error.png")
def fig5_2(rec: Record, fig: Any) -> None:
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    t = _t(rec)
    rate = rec.config["control"][rec.meta["tuning"]]["profile"]["rate_max_mm_s"]
    ax1.plot(t, rec["v_true_mm_s"], "C0", lw=1.0, label="true")
    ax1.plot(t, rec["v_hat_nm_s"] * 1e-6, "C1--", lw=0.8, label="EKF estimate")
    ax1.axhline(rate, color="k", ls=":", lw=1.0, label=f"profile rate limit {rate:g} mm/s")
    ax1.set_ylabel("speed [mm/s]")
    ax2.plot(t, (rec["r0_nm"] - rec["x_true_nm"]) * 1e-3, "C0", lw=0.8, label="$r_0$ - x (true)")
    ax2.set_ylabel("$r_0$ - x [µm]")
    ax2.set_xlabel("t [s]")
    _mark_start(rec, [ax1, ax2])
    legend(ax1)
    legend(ax2)
    grid(ax1, ax2)
    fig.suptitle("Fig. 5.2: speed and position error, millimetre range")


@figure("mm-step", "fig5_3_pressure_step.png")
def fig5_3(rec: Record, fig: Any) -> None:
    ax1, ax2 = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    t = _t(rec)
    u = rec["applied_pressure_bar"]
    ax1.plot(t, u, "k", lw=1.0, label="$u_{pressure}$: setpoint applied")
    ax1.plot(t, rec["p_true_bar"], "C0", lw=2.0, alpha=0.6, label="true chamber")
    ax1.plot(t, rec["p_sensor_bar"], "C1--", lw=0.8, label="sensor (ideal in the simulator)")
    ax1.set_ylabel("pressure [bar]")
    ax2.plot(t, (rec["p_true_bar"] - u) * 1e3, "C0", lw=2.0, alpha=0.6, label="true - setpoint")
    ax2.plot(t, (rec["p_sensor_bar"] - u) * 1e3, "C1--", lw=0.6, label="sensor - setpoint")
    ax2.set_ylabel("difference [mbar]")
    ax2.set_xlabel("t [s]")
    _mark_start(rec, [ax1, ax2])
    legend(ax1)
    legend(ax2)
    grid(ax1, ax2)
    fig.suptitle("Fig. 5.3: pressure step response")


def _fd_fig(rec: Record, fig: Any, title: str) -> None:
    ax = fig.subplots(1, 1)
    ax.plot(_t(rec), rec["f_d_hat_n"] * 1e3, "C0", lw=0.6, label=r"$\hat{F}_d$ (EKF, 4.19)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\hat{F}_d$ [mN]")
    _mark_start(rec, [ax])
    legend(ax)
    grid(ax)
    fig.suptitle(title)


@figure("mm-step", "fig5_4_disturbance_estimate.png")
def fig5_4(rec: Record, fig: Any) -> None:
    _fd_fig(rec, fig, "Fig. 5.4: estimated disturbance force, millimetre range")


def _windows(rec: Record) -> list[tuple[float, float]]:
    """The steady-state window(s) of the notes: one [t0, t1] or a list of them."""
    w = rec.meta.get("notes", {}).get("steady_state_window_s")
    if not w:
        return []
    return [tuple(x) for x in w] if isinstance(w[0], list) else [(w[0], w[1])]


def _force_fig(rec: Record, fig: Any, title: str) -> None:
    """tau_c and its pneumatic share in N (with the bookkeeping of (4.68)), the coil share in
    mN and the coil current in mA, each on its own axes."""
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True, height_ratios=(3, 2, 2))
    t = _t(rec)
    plant = rec.config["plant"]
    ax1.plot(t, rec["tau_c_n"], "0.7", lw=0.5, label=r"$\tau_c$: total command (4.68)")
    ax1.plot(t, rec["p_true_bar"] * plant["area_m2"] * BAR_TO_PA, "C0", lw=2.0, alpha=0.6,
             label="pneumatic force $pA$ (true)")
    ax1.plot(t, rec["f_low_n"], "C1", lw=0.8, label="$f_{c,l}$: pneumatic share (3.37)")
    ax1.set_ylabel("force [N]")
    ax1.set_title(_bookkeeping(rec), fontsize=8, loc="left")
    ax2.plot(t, rec["f_high_n"] * 1e3, "C3", lw=0.8, label="$f_{c,h}$: coil share (3.38)")
    ax2.plot(t, rec["f_coil_n"] * 1e3, "0.2", lw=0.3, label="coil force $K_{motor} i$ (true)")
    ax2.set_ylabel("coil force [mN]")
    i_ma = rec["i_true_ma"]
    ax3.plot(t, i_ma, "C4", lw=0.8, label="coil current (true)")
    ax3.set_ylabel("coil current [mA]")
    ax3.set_xlabel("t [s]")
    sel = np.zeros(t.shape, dtype=bool)
    for a, b in _windows(rec):
        sel |= (t >= a) & (t < b)
    note = f"true current: peak |i| {np.max(np.abs(i_ma)):.3g} mA"
    if sel.any():
        note += f"; mean {np.mean(i_ma[sel]) * 1e3:.3g} µA over the steady-state window"
    ax3.set_title(note, fontsize=8, loc="left")
    for ax in (ax2, ax3):
        ax.axhline(0.0, color="0.4", lw=0.6)
    _mark_start(rec, [ax1, ax2, ax3])
    for ax in (ax1, ax2, ax3):
        legend(ax)
    grid(ax1, ax2, ax3)
    fig.suptitle(title)


def _bookkeeping(rec: Record) -> str:
    """(4.68) at the last sample: tau_c = m g + F_mag,avg(x_hat) - F_d_hat + m v."""
    plant = rec.config["plant"]
    m = float(plant["mass_kg"])
    weight = m * float(plant["g_m_s2"])
    f_mag = lau_model.guarded_f_mag_avg(float(rec["x_hat_nm"][-1]) * 1e-6)
    f_d = float(rec["f_d_hat_n"][-1])
    mv = m * float(rec["v_m_s2"][-1])
    return (rf"at the end: $\tau_c$ = $mg$ {weight:.2f} + $F_{{mag,avg}}(\hat{{x}})$ "
            rf"{f_mag:.2f} - $\hat{{F}}_d$ ({f_d:.3f}) + $mv$ {mv:.3f} = "
            f"{weight + f_mag - f_d + mv:.2f} N (recorded {float(rec['tau_c_n'][-1]):.2f} N)")


@figure("mm-step", "fig5_5_force_distribution.png")
def fig5_5(rec: Record, fig: Any) -> None:
    _force_fig(rec, fig, "Fig. 5.5: force distribution, millimetre step")


@figure("nm-steps", "fig5_6_nm_steps.png")
def fig5_6(rec: Record, fig: Any) -> None:
    """Both steps (top) and a zoom on the last one (bottom), where the 10 nm step shows in
    the moving average of the interferometer reading."""
    ax1, ax2 = fig.subplots(2, 1, height_ratios=(3, 2))
    t = _t(rec)
    base = rec["r_nm"][0]
    steps = rec.meta.get("notes", {}).get("steps_at_s", [])
    t_last = float(steps[-1]) if steps else float(t[t.size // 2])
    half = min(NM_ZOOM_HALF_S, float(t[-1]) - t_last, t_last)
    zoom = (t >= t_last - half) & (t <= t_last + half)
    for ax, sel in ((ax1, slice(None)), (ax2, zoom)):
        ts = t[sel]
        ax.plot(ts, rec["x_ifm_nm"][sel] - base, "0.7", lw=0.3, label="interferometer, raw")
        ax.plot(ts, rec["x_true_nm"][sel] - base, "C0", lw=0.5, label="true position")
        ax.plot(*moving_average(ts, rec["x_ifm_nm"][sel] - base, NM_AVERAGE_S), "C1", lw=1.5,
                label=f"interferometer, {NM_AVERAGE_S * 1e3:g} ms moving average")
        ax.plot(ts, rec["r_nm"][sel] - base, "k--", lw=0.8, label="r: setpoint")
        ax.set_ylabel(f"position - {base * 1e-6:g} mm [nm]")
        ax.set_xlabel("t [s]")
    ax2.set_title(f"zoom on the last step ({t_last:.3g} s)", fontsize=8, loc="left")
    m = rec.meta.get("metrics", {})
    if "step100_measured_nm" in m:
        ax1.set_title(f"measured steps (means of the true position): "
                      f"{m['step100_measured_nm']:.2f} nm and {m['step10_measured_nm']:.2f} nm",
                      fontsize=8, loc="left")
    legend(ax1)
    grid(ax1, ax2)
    fig.suptitle(f"Fig. 5.6: step response in the nanometre range at {base * 1e-6:g} mm")


@figure("nm-steps", "fig5_7_disturbance_estimate_nm.png")
def fig5_7(rec: Record, fig: Any) -> None:
    _fd_fig(rec, fig, "Fig. 5.7: estimated disturbance force, nanometre range")


@figure("nm-steps", "fig5_8_force_distribution_nm.png")
def fig5_8(rec: Record, fig: Any) -> None:
    _force_fig(rec, fig, "Fig. 5.8: force distribution, nanometre steps")


@figure("hold", "hold_position.png")
def fig_hold(rec: Record, fig: Any) -> None:
    """The whole hold, raw samples: the interferometer (wider band: noise and counts) behind
    the true position, and the true position's slow trend; below, a zoom on raw samples."""
    ax1, ax2 = fig.subplots(2, 1, height_ratios=(3, 2))
    t = _t(rec)
    base = rec["r_nm"][0]
    x, xi = rec["x_true_nm"] - base, rec["x_ifm_nm"] - base
    ax1.plot(t, xi, "C1", lw=0.3, label="interferometer reading")
    ax1.plot(t, x, "C0", lw=0.3, label="true position")
    ax1.plot(*moving_average(t, x, HOLD_TREND_S), "k", lw=1.5,
             label=f"true position, {HOLD_TREND_S:g} s moving average")
    ax1.set_xlabel("t [s]")
    ax1.set_ylabel(f"position - {base * 1e-6:g} mm [nm]")
    for a, b in _windows(rec):
        ax1.axvspan(a, b, color="C2", alpha=0.08, lw=0, label="steady-state window")
    m = rec.meta.get("metrics", {})
    if "ss_error_p2p_nm" in m:
        ax1.set_title(f"steady state: true p2p {m['ss_error_p2p_nm']:.2f} nm, std "
                      f"{m['ss_error_std_nm']:.2f} nm; interferometer p2p "
                      f"{m['ss_error_p2p_nm_ifm']:.2f} nm, std {m['ss_error_std_nm_ifm']:.2f} nm",
                      fontsize=8, loc="left")
    k0 = t.size // 2
    zoom = slice(k0, min(t.size, k0 + max(2, round(HOLD_ZOOM_S / (t[1] - t[0])))))
    tz = (t[zoom] - t[k0]) * 1e3
    ax2.step(tz, xi[zoom], "C1", where="post", lw=0.8, marker=".", ms=3,
             label=f"interferometer samples (counts of "
                   f"{rec.config['interferometer']['resolution_nm']:g} nm)")
    ax2.plot(tz, x[zoom], "C0", lw=1.5, label="true position")
    ax2.set_xlabel(f"t - {t[k0]:.4g} s [ms]")
    ax2.set_ylabel(f"position - {base * 1e-6:g} mm [nm]")
    ax2.set_title(f"zoom: {HOLD_ZOOM_S * 1e3:g} ms of raw samples", fontsize=8, loc="left")
    legend(ax1)
    legend(ax2)
    grid(ax1, ax2)
    fig.suptitle(f"hold at {base * 1e-6:g} mm, all disturbances on")
