"""Platform scenarios: lift, tilt, hold, offset payload, unit out.

Every scenario runs the lockstep loop of :mod:`lau_platform.runtime` (N agents at 10 kHz in
platform mode, the coordinator at ``coordinator.rate_hz``; in this process or over Zenoh) on
``config/npps100_6d.toml`` unless ``--config`` names another platform TOML. Metrics
(docs/metrics.md, ``## platform-*``) are computed from the simulator's truth over a
steady-state window; QP solve times are wall-clock, so they are metrics only, never record
signals (records stay deterministic).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from lau_platform.errors import UsageError
from lau_platform.platform_params import PlatformConfig
from lau_platform.plotting import figure
from lau_platform.records import Record
from lau_platform.runtime import Controls, RunResult
from lau_platform.scenarios import RunContext, ScenarioResult, run_system, scenario
from lau_platform.system import system_of
from sim.platform_plant import PlatformPlant

DEFAULT_CONFIG = "config/npps100_6d.toml"
Z_OP_M = 2.5e-3          # operating height of every scenario (issue 5)
TILT_STEP_RAD = 50e-6    # platform-tilt steps
FAULT_AT_S = 5.0         # platform-unit-out: coil of unit 0 fails here
SETTLE_S = 0.5           # floating starts: settling before the steady-state window
TUNING = "improved"      # every unit's agent runs the improved tuning (docs/platform.md)


def _config(ctx: RunContext, *, floating: bool, payload_offset: bool = False
            ) -> tuple[PlatformConfig, PlatformConfig]:
    """The scenario's config of the controllers and of the simulated plant (ctx.plant_cfg)."""
    if not isinstance(ctx.config, PlatformConfig):
        raise UsageError("platform scenarios need a platform config (a TOML with [platform] "
                         f"and [units]), got {ctx.config_path}")
    return (_adapt(ctx.config, floating, payload_offset),
            _adapt(ctx.plant_cfg, floating, payload_offset))


def _adapt(cfg: PlatformConfig, floating: bool, payload_offset: bool) -> PlatformConfig:
    """``cfg`` with the scenario's start (floating) and payload placement."""
    if floating:
        # start floating at the operating height (pre-filled chambers): the nm scenarios do
        # not need to spend simulated time lifting off (platform-lift shows that part)
        cfg = dataclasses.replace(cfg, units=dataclasses.replace(cfg.units, x0_mm=Z_OP_M * 1e3))
    if payload_offset:
        cfg = dataclasses.replace(cfg, payload=dataclasses.replace(cfg.payload, x_m=0.03,
                                                                     y_m=-0.02))
    return cfg


def _record(ctx: RunContext, name: str, cfg: PlatformConfig) -> Record:
    from lau_platform.config import to_dict

    rec = Record(scenario=name, seed=cfg.meta.seed, config=to_dict(cfg))
    rec.meta["tuning"] = cfg.control.default_tuning
    return rec


def _run(ctx: RunContext, name: str, cfg: PlatformConfig, plant_cfg: PlatformConfig,
         schedule: dict[int, Any]) -> tuple[Record, RunResult, int]:
    n = max(round(ctx.duration_s / cfg.simulation.ts_s), 20)
    rec = _record(ctx, name, cfg)

    def target(c: Controls) -> None:
        c.coordinator.set_target(z_m=Z_OP_M, rx_rad=0.0, ry_rad=0.0)

    result = run_system(ctx, name, system_of(cfg), PlatformPlant(plant_cfg), n, rec,
                        tuning=TUNING, setup=target, schedule=schedule)
    return rec, result, n


def platform_metrics(rec: Record, result: RunResult, i0: int, i1: int,
                     target: tuple[float, float, float] = (Z_OP_M, 0.0, 0.0)
                     ) -> dict[str, Any]:
    """The issue's platform metrics (docs/metrics.md) over agent ticks [i0, i1)."""
    n_units = sum(1 for k in rec.signals if k.startswith("u") and k.endswith("_x_true_nm"))
    ts = float(rec["t_s"][1] - rec["t_s"][0])
    z = rec["z_true_nm"][i0:i1] - target[0] * 1e9
    rx = rec["rx_true_nrad"][i0:i1] - target[1] * 1e9
    ry = rec["ry_true_nrad"][i0:i1] - target[2] * 1e9
    speed = max(float(np.max(np.abs(rec[f"u{i}_v_true_mm_s"]))) for i in range(n_units))
    ct = rec["coord_t_s"]
    unalloc_f = np.abs(rec["coord_unalloc_fz_n"])
    unalloc_m = np.abs(np.column_stack([rec["coord_unalloc_mx_nm"], rec["coord_unalloc_my_nm"]]))
    in_service = np.column_stack([rec[f"coord_u{i}_in_service"] for i in range(n_units)]) > 0.5
    sat = np.column_stack([rec[f"coord_u{i}_saturated"] for i in range(n_units)]) > 0.5
    sat_any = np.any(sat & in_service, axis=1)
    c0 = int(np.searchsorted(ct, i0 * ts - 1e-12))
    c1 = int(np.searchsorted(ct, i1 * ts - 1e-12))
    unalloc_f, unalloc_m = unalloc_f[c0:c1], unalloc_m[c0:c1]
    qp = np.asarray(result.qp_solve_s) * 1e6
    # Solve times are wall clock: metrics (summary) yes, record no (records stay reproducible).
    rec.timing["qp_solve_p50_us"] = float(np.percentile(qp, 50)) if qp.size else float("nan")
    rec.timing["qp_solve_p99_us"] = float(np.percentile(qp, 99)) if qp.size else float("nan")
    return {
        "z_ss_p2p_nm": float(np.ptp(z)),
        "rx_ss_p2p_nrad": float(np.ptp(rx)),
        "ry_ss_p2p_nrad": float(np.ptp(ry)),
        "z_ss_mean_nm": float(np.mean(z)),
        "z_ss_std_nm": float(np.std(z)),
        "rx_ss_std_nrad": float(np.std(rx)),
        "ry_ss_std_nrad": float(np.std(ry)),
        "max_unit_speed_mm_s": speed,
        "unit_coil_current_mean_ua": [float(np.mean(rec[f"u{i}_i_true_ma"][i0:i1]) * 1e3)
                                      for i in range(n_units)],
        "unit_pressure_bar": [float(np.mean(rec[f"u{i}_applied_pressure_bar"][i0:i1]))
                              for i in range(n_units)],
        "alloc_residual_max_n": float(np.max(unalloc_f)) if unalloc_f.size else 0.0,
        "alloc_residual_moment_max_nm": float(np.max(unalloc_m)) if unalloc_m.size else 0.0,
        "alloc_saturated_fraction": float(np.mean(sat_any)) if sat_any.size else 0.0,
        "qp_solve_p50_us": rec.timing["qp_solve_p50_us"],
        "qp_solve_p99_us": rec.timing["qp_solve_p99_us"],
    }


def _window(n: int, ts: float, t0_s: float) -> int:
    return min(max(round(t0_s / ts), 0), n - 2)


def _notes(cfg: PlatformConfig, i0: int, n: int, **extra: Any) -> dict[str, Any]:
    ts = cfg.simulation.ts_s
    return {"steady_state_window_s": [i0 * ts, n * ts], "units": cfg.n_units,
            "coordinator_rate_hz": cfg.coordinator.rate_hz,
            "metrics_from": "simulator truth (z, rx, ry, unit speeds and coil currents); "
                            "qp_solve_*: wall clock, not in the record", **extra}


@scenario("platform-lift", "platform from rest on the O-rings to z = 2.5 mm, units <= 1 mm/s",
          8.0, default_config=DEFAULT_CONFIG)
def run_lift(ctx: RunContext) -> ScenarioResult:
    cfg, plant_cfg = _config(ctx, floating=False)
    rec, result, n = _run(ctx, "platform-lift", cfg, plant_cfg, {})
    ts = cfg.simulation.ts_s
    i0 = _window(n, ts, ctx.duration_s - min(1.0, 0.2 * ctx.duration_s))
    m = platform_metrics(rec, result, i0, n)
    z = rec["z_true_nm"]
    m["z_final_error_nm"] = float(z[-1] - Z_OP_M * 1e9)
    near = np.nonzero(np.abs(z - Z_OP_M * 1e9) > 1000.0)[0]
    m["settling_time_1um_s"] = float((near[-1] + 1) * ts) if near.size else 0.0
    return ScenarioResult(rec, m, _notes(cfg, i0, n, start="at rest on the O-rings, 0 bar"))


@scenario("platform-tilt", "rx then ry steps of 50 urad at z = 2.5 mm", 3.0,
          default_config=DEFAULT_CONFIG)
def run_tilt(ctx: RunContext) -> ScenarioResult:
    cfg, plant_cfg = _config(ctx, floating=True)
    ts = cfg.simulation.ts_s
    d = ctx.duration_s
    k_rx, k_ry = round(0.2 * d / ts), round(0.5 * d / ts)

    def rx_step(c: Controls) -> None:
        c.coordinator.set_target(rx_rad=TILT_STEP_RAD)

    def ry_step(c: Controls) -> None:
        c.coordinator.set_target(ry_rad=TILT_STEP_RAD)

    rec, result, n = _run(ctx, "platform-tilt", cfg, plant_cfg, {k_rx: rx_step, k_ry: ry_step})
    i0 = _window(n, ts, d - min(1.0, 0.3 * d))
    m = platform_metrics(rec, result, i0, n, (Z_OP_M, TILT_STEP_RAD, TILT_STEP_RAD))
    rx = rec["rx_true_nrad"]
    m["rx_overshoot_nrad"] = float(max(0.0, np.max(rx) - TILT_STEP_RAD * 1e9))
    m["z_during_tilt_p2p_nm"] = float(np.ptp(rec["z_true_nm"][k_rx:]))
    return ScenarioResult(rec, m, _notes(cfg, i0, n, rx_step_s=k_rx * ts, ry_step_s=k_ry * ts,
                                         start="floating at 2.5 mm"))


@scenario("platform-hold", "hold z = 2.5 mm, level (steady-state p2p, coil mean)", 60.0,
          default_config=DEFAULT_CONFIG)
def run_hold(ctx: RunContext) -> ScenarioResult:
    cfg, plant_cfg = _config(ctx, floating=True)
    rec, result, n = _run(ctx, "platform-hold", cfg, plant_cfg, {})
    i0 = _window(n, cfg.simulation.ts_s, min(SETTLE_S, 0.25 * ctx.duration_s))
    m = platform_metrics(rec, result, i0, n)
    return ScenarioResult(rec, m, _notes(cfg, i0, n, start="floating at 2.5 mm"))


@scenario("platform-offset-payload", "lift to 2.5 mm with the payload 30 mm / -20 mm off "
          "centre", 8.0, default_config=DEFAULT_CONFIG)
def run_offset_payload(ctx: RunContext) -> ScenarioResult:
    cfg, plant_cfg = _config(ctx, floating=False, payload_offset=True)
    rec, result, n = _run(ctx, "platform-offset-payload", cfg, plant_cfg, {})
    ts = cfg.simulation.ts_s
    i0 = _window(n, ts, ctx.duration_s - min(1.0, 0.2 * ctx.duration_s))
    m = platform_metrics(rec, result, i0, n)
    return ScenarioResult(rec, m, _notes(cfg, i0, n, payload_xy_m=[0.03, -0.02],
                                         start="at rest on the O-rings, 0 bar"))


@scenario("platform-unit-out", "coil of unit 0 fails at t = 5 s: column removed, z held",
          8.0, default_config=DEFAULT_CONFIG)
def run_unit_out(ctx: RunContext) -> ScenarioResult:
    cfg, plant_cfg = _config(ctx, floating=True)
    ts = cfg.simulation.ts_s
    t_fault = min(FAULT_AT_S, 0.6 * ctx.duration_s)
    k_fault = round(t_fault / ts)

    def fail(c: Controls) -> None:
        c.plant.set_coil_fault(0)

    rec, result, n = _run(ctx, "platform-unit-out", cfg, plant_cfg, {k_fault: fail})
    i0 = _window(n, ts, min(SETTLE_S, 0.25 * t_fault))
    m = platform_metrics(rec, result, i0, k_fault)
    z_after = rec["z_true_nm"][k_fault:] - Z_OP_M * 1e9
    m["z_after_fault_max_dev_nm"] = float(np.max(np.abs(z_after)))
    c = cfg.contact
    gaps = []
    for i in range(cfg.n_units):
        x_mm = rec[f"u{i}_x_true_nm"] * 1e-6
        gaps.append(float(min(np.min(x_mm) - c.oring_free_mm, c.limiter_mm - np.max(x_mm))))
    m["min_gap_to_stop_mm"] = min(gaps)
    m["stop_contact"] = bool(min(gaps) <= 0.0)
    ct = rec["coord_t_s"]
    out = rec["coord_u0_in_service"] < 0.5
    k_out = int(np.argmax(out)) if np.any(out) else -1
    m["column_removed_after_s"] = float(ct[k_out] - t_fault) if k_out >= 0 else float("nan")
    m["held_dofs_after_fault"] = list(result.held_dofs)
    m["rx_after_fault_max_dev_nrad"] = float(np.max(np.abs(rec["rx_true_nrad"][k_fault:])))
    return ScenarioResult(rec, m, _notes(cfg, i0, k_fault, fault_s=t_fault, fault_unit=0,
                                         start="floating at 2.5 mm",
                                         window="steady state before the fault"))


# ------------------------------------------------------------------------------- figures
PLATFORM_SCENARIOS = ("platform-lift", "platform-tilt", "platform-hold",
                      "platform-offset-payload", "platform-unit-out")


def _n_units(rec: Record) -> int:
    return sum(1 for k in rec.signals if k.startswith("u") and k.endswith("_x_true_nm"))


def fig_pose(rec: Record, fig: Any) -> None:
    ax1, ax_e, ax2, ax3 = fig.subplots(4, 1, sharex=True)
    t = rec["t_s"]
    ax1.plot(t, rec["z_true_nm"] * 1e-6, label="z (true)")
    ax1.plot(rec["coord_t_s"], rec["coord_ref_z_nm"] * 1e-6, "--", lw=0.8, label="reference")
    ax1.set_ylabel("z [mm]")
    ax1.ticklabel_format(axis="y", useOffset=False)
    ax1.legend(fontsize=7)
    # At the nanometre scale only the error is readable (the reference is held between ticks).
    ref_z = np.interp(t, rec["coord_t_s"], rec["coord_ref_z_nm"])
    ax_e.plot(t, rec["z_true_nm"] - ref_z, lw=0.7)
    ax_e.set_ylabel("z - ref [nm]")
    for name, ax in (("rx", ax2), ("ry", ax3)):
        ax.plot(t, rec[f"{name}_true_nrad"] * 1e-3, label=f"{name} (true)")
        ax.plot(rec["coord_t_s"], rec[f"coord_ref_{name}_nrad"] * 1e-3, "--", lw=0.8,
                label="reference")
        ax.set_ylabel(f"{name} [urad]")
        ax.legend(fontsize=7)
    ax3.set_xlabel("t [s]")
    fig.suptitle(f"{rec.scenario}: platform pose")


def fig_force_split(rec: Record, fig: Any) -> None:
    n = _n_units(rec)
    axes = fig.subplots(n, 1, sharex=True)
    t = rec["t_s"]
    for i, ax in enumerate(np.atleast_1d(axes)):
        ax.plot(t, rec[f"u{i}_f_pneu_n"], label="pneumatic p A (true)")
        ax.plot(t, rec[f"u{i}_f_low_n"], "--", lw=0.8, label="f_low (commanded)")
        ax.plot(t, rec[f"u{i}_f_high_n"], lw=0.6, label="f_high -> coil (commanded)")
        ax.set_ylabel(f"unit {i} [N]")
        ax.legend(fontsize=6, loc="best")
    np.atleast_1d(axes)[-1].set_xlabel("t [s]")
    fig.suptitle(f"{rec.scenario}: per-unit force split (pneumatic vs coil)")


def fig_allocation(rec: Record, fig: Any) -> None:
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    t = rec["coord_t_s"]
    for name, lab in (("unalloc_fz_n", "Fz [N]"), ("unalloc_mx_nm", "Mx [N m]"),
                      ("unalloc_my_nm", "My [N m]")):
        ax1.semilogy(t, np.abs(rec[f"coord_{name}"]) + 1e-16, lw=0.7, label=lab)
    ax1.set_ylabel("|unallocated wrench|")
    ax1.legend(fontsize=7)
    for i in range(_n_units(rec)):
        ax2.plot(t, rec[f"coord_u{i}_f_cmd_n"], label=f"f_{i}")
    ax2.set_ylabel("unit force command [N]")
    ax2.set_xlabel("t [s]")
    ax2.legend(fontsize=7)
    fig.suptitle(f"{rec.scenario}: allocation residual and unit forces")


for _name in PLATFORM_SCENARIOS:
    figure(_name, f"{_name}_pose.png")(fig_pose)
    figure(_name, f"{_name}_force_split.png")(fig_force_split)
    figure(_name, f"{_name}_allocation_residual.png")(fig_allocation)
