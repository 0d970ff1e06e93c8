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
from collections.abc import Sequence
from typing import Any

import numpy as np

from lau_platform import lau_model
from lau_platform.errors import UsageError
from lau_platform.platform_params import PlatformConfig
from lau_platform.plotting import (
    block_max,
    figure,
    figure_legend,
    grid,
    legend,
    liftoff_time,
    mark_events,
    on_orings,
    readable_unit,
    shade_spans,
    si_text,
)
from lau_platform.records import Record
from lau_platform.runtime import Controls, RunResult
from lau_platform.scenarios import RunContext, ScenarioResult, run_system, scenario, withhold
from lau_platform.system import system_of
from sim.platform_plant import PlatformPlant

DEFAULT_CONFIG = "config/npps100_6d.toml"
Z_OP_M = 2.5e-3          # operating height of every scenario
TILT_STEP_RAD = 50e-6    # platform-tilt steps
FAULT_AT_S = 5.0         # platform-unit-out: coil of unit 0 fails here
FAULT_AT_FRACTION = 0.6  # ... or at this fraction of a shorter run
SETTLE_S = 0.5           # floating starts: settling before the steady-state window
SETTLE_MAX_FRACTION = 0.25  # ... at most this fraction of a short run (or of the pre-fault time)
SS_WINDOW_S = 1.0        # steady state: the last second of a lift ...
SS_WINDOW_FRACTION = 0.2  # ... or this last fraction of a shorter run
TILT_RX_AT = 0.2         # platform-tilt: rx step at this fraction of the run ...
TILT_RY_AT = 0.5         # ... the ry step at this one ...
TILT_WINDOW_FRACTION = 0.3  # ... and the steady state over the last 0.3 (at most SS_WINDOW_S)
PAYLOAD_OFFSET_XY_M = (0.03, -0.02)  # platform-offset-payload: payload centre off the middle
MIN_TICKS = 20           # shortest run, so that every window holds samples
TIME_EPS_S = 1e-12       # float residue of tick * Ts when locating coordinator ticks
TUNING = "improved"      # every unit's agent runs the improved tuning (docs/platform.md)
#: Settling bands of the lift (z, nm) and of the tilt steps (rx, ry, nrad): the steady-state
#: window must start after the pose is inside them for good, else its metrics are not
#: computed. 1 um is the lift's settling metric; 1 urad is 2 % of a 50 urad step (the
#: ry step's coupling into rx, ~0.2 urad, stays inside it).
Z_SETTLING_BAND_NM = 1000.0
TILT_SETTLING_BAND_NRAD = 1000.0
#: Metrics of the steady-state window (:func:`platform_metrics`).
SS_METRICS = ("z_ss_p2p_nm", "rx_ss_p2p_nrad", "ry_ss_p2p_nrad", "z_ss_mean_nm", "z_ss_std_nm",
              "rx_ss_std_nrad", "ry_ss_std_nrad", "unit_coil_current_mean_ua",
              "unit_pressure_bar")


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
        x_m, y_m = PAYLOAD_OFFSET_XY_M
        cfg = dataclasses.replace(cfg, payload=dataclasses.replace(cfg.payload, x_m=x_m,
                                                                     y_m=y_m))
    return cfg


def _record(ctx: RunContext, name: str, cfg: PlatformConfig) -> Record:
    from lau_platform.config import to_dict

    rec = Record(scenario=name, seed=cfg.meta.seed, config=to_dict(cfg))
    rec.meta["tuning"] = cfg.control.default_tuning
    return rec


def _run(ctx: RunContext, name: str, cfg: PlatformConfig, plant_cfg: PlatformConfig,
         schedule: dict[int, Any]) -> tuple[Record, RunResult, int]:
    n = max(round(ctx.duration_s / cfg.simulation.ts_s), MIN_TICKS)
    rec = _record(ctx, name, cfg)

    def target(c: Controls) -> None:
        c.coordinator.set_target(z_m=Z_OP_M, rx_rad=0.0, ry_rad=0.0)

    result = run_system(ctx, name, system_of(cfg), PlatformPlant(plant_cfg), n, rec,
                        tuning=TUNING, setup=target, schedule=schedule)
    return rec, result, n


def platform_metrics(rec: Record, result: RunResult, i0: int, i1: int,
                     target: tuple[float, float, float] = (Z_OP_M, 0.0, 0.0)
                     ) -> dict[str, Any]:
    """The platform metrics (docs/metrics.md) over agent ticks [i0, i1)."""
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
    c0 = int(np.searchsorted(ct, i0 * ts - TIME_EPS_S))
    c1 = int(np.searchsorted(ct, i1 * ts - TIME_EPS_S))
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


def _settled_at(err: np.ndarray, band: float) -> int:
    """First index from which ``|err|`` stays within ``band`` (``len(err)``: never)."""
    outside = np.nonzero(np.abs(err) > band)[0]
    return int(outside[-1]) + 1 if outside.size else 0


def _unsettled(m: dict[str, Any], settled_i: int, i0: int, what: str) -> dict[str, str]:
    """Withhold the steady-state metrics if the pose settled (index ``settled_i``) only after
    the window starts at ``i0``."""
    if settled_i <= i0:
        return {}
    return withhold(m, SS_METRICS, f"{what} only after the start of the steady-state "
                    "window, or never: a longer --duration")


def _lift_not_computed(m: dict[str, Any], z: np.ndarray, i0: int) -> dict[str, str]:
    """A lift's metrics its run was too short for (removed from ``m``)."""
    k = _settled_at(z - Z_OP_M * 1e9, Z_SETTLING_BAND_NM)
    band = f"within {Z_SETTLING_BAND_NM * 1e-3:g} um of {Z_OP_M * 1e3:g} mm"
    out = {} if k < len(z) else withhold(m, ["settling_time_1um_s"], f"z never settled {band}")
    return out | _unsettled(m, k, i0, f"z settled {band}")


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
    i0 = _window(n, ts, ctx.duration_s - min(SS_WINDOW_S, SS_WINDOW_FRACTION * ctx.duration_s))
    m = platform_metrics(rec, result, i0, n)
    z = rec["z_true_nm"]
    m["z_final_error_nm"] = float(z[-1] - Z_OP_M * 1e9)
    m["settling_time_1um_s"] = float(_settled_at(z - Z_OP_M * 1e9, Z_SETTLING_BAND_NM) * ts)
    return ScenarioResult(rec, m, _notes(cfg, i0, n, start="at rest on the O-rings, 0 bar"),
                          _lift_not_computed(m, z, i0))


@scenario("platform-tilt", "rx then ry steps of 50 urad at z = 2.5 mm", 3.0,
          default_config=DEFAULT_CONFIG)
def run_tilt(ctx: RunContext) -> ScenarioResult:
    cfg, plant_cfg = _config(ctx, floating=True)
    ts = cfg.simulation.ts_s
    d = ctx.duration_s
    k_rx, k_ry = round(TILT_RX_AT * d / ts), round(TILT_RY_AT * d / ts)

    def rx_step(c: Controls) -> None:
        c.coordinator.set_target(rx_rad=TILT_STEP_RAD)

    def ry_step(c: Controls) -> None:
        c.coordinator.set_target(ry_rad=TILT_STEP_RAD)

    rec, result, n = _run(ctx, "platform-tilt", cfg, plant_cfg, {k_rx: rx_step, k_ry: ry_step})
    i0 = _window(n, ts, d - min(SS_WINDOW_S, TILT_WINDOW_FRACTION * d))
    m = platform_metrics(rec, result, i0, n, (Z_OP_M, TILT_STEP_RAD, TILT_STEP_RAD))
    rx = rec["rx_true_nrad"]
    m["rx_overshoot_nrad"] = float(max(0.0, np.max(rx) - TILT_STEP_RAD * 1e9))
    m["z_during_tilt_p2p_nm"] = float(np.ptp(rec["z_true_nm"][k_rx:]))
    step = TILT_STEP_RAD * 1e9
    settled = max(k_rx + _settled_at(rx[k_rx:] - step, TILT_SETTLING_BAND_NRAD),
                  k_ry + _settled_at(rec["ry_true_nrad"][k_ry:] - step, TILT_SETTLING_BAND_NRAD))
    not_computed = _unsettled(m, settled, i0, f"rx and ry settled within "
                              f"{TILT_SETTLING_BAND_NRAD * 1e-3:g} urad of their steps")
    return ScenarioResult(rec, m, _notes(cfg, i0, n, rx_step_s=k_rx * ts, ry_step_s=k_ry * ts,
                                         start="floating at 2.5 mm"), not_computed)


@scenario("platform-hold", "hold z = 2.5 mm, level (steady-state p2p, coil mean)", 60.0,
          default_config=DEFAULT_CONFIG)
def run_hold(ctx: RunContext) -> ScenarioResult:
    cfg, plant_cfg = _config(ctx, floating=True)
    rec, result, n = _run(ctx, "platform-hold", cfg, plant_cfg, {})
    i0 = _window(n, cfg.simulation.ts_s, min(SETTLE_S, SETTLE_MAX_FRACTION * ctx.duration_s))
    m = platform_metrics(rec, result, i0, n)
    return ScenarioResult(rec, m, _notes(cfg, i0, n, start="floating at 2.5 mm"))


@scenario("platform-offset-payload", "lift to 2.5 mm with the payload 30 mm / -20 mm off "
          "centre", 8.0, default_config=DEFAULT_CONFIG)
def run_offset_payload(ctx: RunContext) -> ScenarioResult:
    cfg, plant_cfg = _config(ctx, floating=False, payload_offset=True)
    rec, result, n = _run(ctx, "platform-offset-payload", cfg, plant_cfg, {})
    ts = cfg.simulation.ts_s
    i0 = _window(n, ts, ctx.duration_s - min(SS_WINDOW_S, SS_WINDOW_FRACTION * ctx.duration_s))
    m = platform_metrics(rec, result, i0, n)
    return ScenarioResult(rec, m, _notes(cfg, i0, n, payload_xy_m=list(PAYLOAD_OFFSET_XY_M),
                                         start="at rest on the O-rings, 0 bar"),
                          _lift_not_computed(m, rec["z_true_nm"], i0))


@scenario("platform-unit-out", "coil of unit 0 fails at t = 5 s: column removed, z held",
          8.0, default_config=DEFAULT_CONFIG)
def run_unit_out(ctx: RunContext) -> ScenarioResult:
    cfg, plant_cfg = _config(ctx, floating=True)
    ts = cfg.simulation.ts_s
    t_fault = min(FAULT_AT_S, FAULT_AT_FRACTION * ctx.duration_s)
    k_fault = round(t_fault / ts)

    def fail(c: Controls) -> None:
        c.plant.set_coil_fault(0)

    rec, result, n = _run(ctx, "platform-unit-out", cfg, plant_cfg, {k_fault: fail})
    i0 = _window(n, ts, min(SETTLE_S, SETTLE_MAX_FRACTION * t_fault))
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
#: The pose DoFs as recorded: name, recorded unit, factor to SI, SI unit.
POSE_DOFS = (("z", "nm", 1e-9, "m"), ("rx", "nrad", 1e-9, "rad"), ("ry", "nrad", 1e-9, "rad"))
#: A DoF whose whole motion is below this fraction of its target is drawn as q - target.
SMALL_MOTION_FRACTION = 1e-3
#: Floor of the log-scale error axes (recorded unit): below the interferometer resolution.
LOG_FLOOR = 1e-2
#: The log-scale error axes draw the largest error of each block of this length (s).
ENVELOPE_S = 0.01
POSE_FIG_SIZE_IN = (11.0, 7.0)


def _n_units(rec: Record) -> int:
    return sum(1 for k in rec.signals if k.startswith("u") and k.endswith("_x_true_nm"))


def _record_notes(rec: Record) -> dict[str, Any]:
    return dict(rec.meta.get("notes", {}))


def pose_target(rec: Record, t: np.ndarray) -> dict[str, np.ndarray]:
    """The scenario's pose target at times ``t`` (SI): z = Z_OP_M, level, plus the tilt steps
    the record's notes give (``rx_step_s``, ``ry_step_s``: TILT_STEP_RAD from then on)."""
    notes = _record_notes(rec)
    out = {"z": np.full(t.shape, Z_OP_M), "rx": np.zeros(t.shape), "ry": np.zeros(t.shape)}
    for dof in ("rx", "ry"):
        t_step = notes.get(f"{dof}_step_s")
        if t_step is not None:
            out[dof] = np.where(t >= float(t_step) - 1e-12, TILT_STEP_RAD, 0.0)
    return out


def _resting(rec: Record) -> np.ndarray:
    return on_orings(rec, [f"u{i}_x_hat_nm" for i in range(_n_units(rec))])


def _events(rec: Record, t: np.ndarray, resting: np.ndarray) -> list[tuple[float, str]]:
    """Lift-off, target steps and the coil fault, as (time, legend label)."""
    events = []
    t_lift = liftoff_time(t, resting)
    if t_lift is not None:
        events.append((t_lift, f"lift-off at {t_lift:.3g} s: every unit off its O-ring"))
    notes = _record_notes(rec)
    held = rec.meta.get("metrics", {}).get("held_dofs_after_fault")
    after = "" if held is None else f"; then {', '.join(held) or 'no DoF'} held"
    for key, what, tail in (("rx_step_s", "rx target step", ""),
                            ("ry_step_s", "ry target step", ""),
                            ("fault_s", f"coil of unit {notes.get('fault_unit', 0)} fails", after)):
        if key in notes:
            events.append((float(notes[key]), f"{what} at {float(notes[key]):.3g} s{tail}"))
    return events


def fig_pose(rec: Record, fig: Any) -> None:
    """True pose against the scenario's target and the coordinator's profile reference (left),
    and on a log scale the distance to each (right). Where a unit rests on its O-ring the
    reference waits at the measured pose, so only the distance to the target shows the
    excursion there (shaded)."""
    t, ct = rec["t_s"], rec["coord_t_s"]
    target = pose_target(rec, t)
    resting = _resting(rec)
    axes = fig.subplots(3, 2, sharex=True)
    for row, (dof, unit, to_si, si_unit) in enumerate(POSE_DOFS):
        q = rec[f"{dof}_true_{unit}"]
        ref = np.interp(t, ct, rec[f"coord_ref_{dof}_{unit}"])
        tgt = target[dof] / to_si
        _pose_axes(axes[row, 0], t, q, ref, tgt, dof, to_si, si_unit)
        _error_axes(axes[row, 1], t, q, ref, tgt, resting, dof, unit, to_si, si_unit)
    left, right = list(axes[:, 0]), list(axes[:, 1])
    shade_spans(left + right, t, resting, "resting on the O-rings: reference = measured pose")
    mark_events(left + right, _events(rec, t, resting))
    figure_legend(fig, [axes[0, 0], axes[0, 1]])
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    grid(*left, *right)
    fig.suptitle(f"{rec.scenario}: platform pose (simulator truth) against the target")


def _pose_axes(ax: Any, t: np.ndarray, q: np.ndarray, ref: np.ndarray, tgt: np.ndarray,
               dof: str, to_si: float, si_unit: str) -> None:
    level = float(tgt[-1])
    small = np.ptp(q) < SMALL_MOTION_FRACTION * abs(level)
    base = level if small else 0.0
    factor, label = readable_unit((q - base) * to_si, si_unit)
    k = factor * to_si
    ax.plot(t, (q - base) * k, "C0", lw=1.2, label="true pose")
    ax.plot(t, (ref - base) * k, "C1--", lw=0.9, label="profile reference (coordinator)")
    ax.plot(t, (tgt - base) * k, "k:", lw=1.2, label="target")
    name = f"{dof} - {si_text(base * to_si, si_unit)}" if small else dof
    ax.set_ylabel(f"{name} [{label}]")
    ax.ticklabel_format(axis="y", useOffset=False)


def _error_axes(ax: Any, t: np.ndarray, q: np.ndarray, ref: np.ndarray, tgt: np.ndarray,
                resting: np.ndarray, dof: str, unit: str, to_si: float, si_unit: str) -> None:
    e_tgt, e_ref = np.abs(q - tgt), np.abs(q - ref)
    ms = round(ENVELOPE_S * 1e3)
    ax.semilogy(*block_max(t, np.maximum(e_ref, LOG_FLOOR), ENVELOPE_S), "C1", lw=1.0,
                label=f"|pose - reference|: tracking error (max per {ms} ms)")
    ax.semilogy(*block_max(t, np.maximum(e_tgt, LOG_FLOOR), ENVELOPE_S), "k", lw=1.2,
                label=f"|pose - target| (max per {ms} ms)")
    ax.set_ylabel(f"|{dof} error| [{unit}]")
    lines = []
    if resting.any():
        j = int(np.argmax(np.where(resting, e_tgt, -1.0)))
        lines.append(f"resting: max |{dof} - target| {si_text(e_tgt[j] * to_si, si_unit)}"
                     f" at {t[j]:.3g} s")
    if (~resting).any():
        j = int(np.argmax(np.where(resting, -1.0, e_ref)))
        lines.append(f"floating: max |{dof} - reference| "
                     f"{si_text(e_ref[j] * to_si, si_unit)} at {t[j]:.3g} s")
    ax.set_title("\n".join(lines), fontsize=8, loc="left")


def fig_force_split(rec: Record, fig: Any) -> None:
    """Per unit: the force bookkeeping in N (left) and the coil current in mA (right)."""
    n = _n_units(rec)
    t = rec["t_s"]
    fig.set_size_inches(FORCE_FIG_WIDTH_IN, 1.2 + FORCE_FIG_HEIGHT_PER_UNIT_IN * n)
    axes = np.atleast_2d(fig.subplots(n, 2, sharex=True, width_ratios=(3, 2)))
    weight_n = float(rec.config["plant"]["mass_kg"]) * float(rec.config["plant"]["g_m_s2"])
    window = _record_notes(rec).get("steady_state_window_s")
    for i in range(n):
        _force_axes(axes[i, 0], rec, i, weight_n)
        _coil_axes(axes[i, 1], rec, i, window)
    resting = _resting(rec)
    every = list(axes.ravel())
    shade_spans(every, t, resting, "resting on the O-rings (lift-off force ramp)")
    mark_events(every, _events(rec, t, resting))
    legend(axes[0, 1], handles=_merged_handles(axes[0, 0], axes[0, 1]))
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    grid(*every)
    fig.suptitle(f"{rec.scenario}: per-unit force split, pneumatic side in N (left), coil "
                 "current in mA (right)")


def _force_axes(ax: Any, rec: Record, i: int, weight_n: float) -> None:
    t = rec["t_s"]
    x_hat_mm = rec[f"u{i}_x_hat_nm"] * 1e-6
    own = weight_n + np.vectorize(lau_model.guarded_f_mag_avg)(x_hat_mm)
    ct, f_cmd = rec["coord_t_s"], rec[f"coord_u{i}_f_cmd_n"]
    tau = rec[f"u{i}_tau_c_n"]
    ax.plot(t, rec[f"u{i}_f_pneu_n"], "C0", lw=2.0, label="pneumatic force $pA$ (true)")
    ax.plot(t, tau, "k", lw=0.8, label=r"$\tau_c$: the unit's total command (agent)")
    ax.plot(ct, f_cmd, "C2", lw=1.0, drawstyle="steps-post",
            label="$f_{cmd}$: platform share (coordinator, QP)")
    ax.plot(t, own, "C3-.", lw=1.0, label=rf"{OWN_LOAD}: own load (agent)")
    ax.set_ylabel(f"unit {i} force [N]")
    ax.set_title(f"at the end: $mg$ {weight_n:.2f} + $F_{{mag,avg}}$ {own[-1] - weight_n:.2f}"
                 f" + $f_{{cmd}}$ {f_cmd[-1]:.2f} = {own[-1] + f_cmd[-1]:.2f} N;"
                 rf" $\tau_c$ {tau[-1]:.2f} N", fontsize=8, loc="left")


def _coil_axes(ax: Any, rec: Record, i: int, window: Sequence[float] | None) -> None:
    t = rec["t_s"]
    i_ma = rec[f"u{i}_i_true_ma"]
    ax.plot(t, i_ma, "C4", lw=0.8, label="coil current (true)")
    ax.axhline(0.0, color="0.4", lw=0.6)
    ax.set_ylabel(f"unit {i} coil [mA]")
    title = f"true current: peak |i| {np.max(np.abs(i_ma)):.3g} mA"
    if window is not None:
        sel = (t >= window[0]) & (t < window[1])
        if sel.any():
            title += (f"; mean {si_text(float(np.mean(i_ma[sel])) * 1e-3, 'A')} over "
                      f"{window[0]:.3g}-{window[1]:.3g} s (steady state)")
    ax.set_title(title, fontsize=8, loc="left")


def _merged_handles(*axes: Any) -> list[Any]:
    handles: dict[str, Any] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lab, h)
    return list(handles.values())


def fig_allocation(rec: Record, fig: Any) -> None:
    """What the allocation could not deliver (force in N, moments in N m, each on its own
    log axes) and the unit forces it commanded."""
    ax_f, ax_m, ax_u = fig.subplots(3, 1, sharex=True)
    t = rec["coord_t_s"]
    for ax, names, ylabel in ((ax_f, (("fz_n", "Fz"),), "|Fz| [N]"),
                              (ax_m, (("mx_nm", "Mx"), ("my_nm", "My")), "|Mx|, |My| [N m]")):
        for j, (key, label) in enumerate(names):
            ax.semilogy(t, np.abs(rec[f"coord_tau_{key}"]), f"C{j}", lw=0.8, alpha=0.5,
                        ls="--", label=f"|commanded {label}|")
            ax.semilogy(t, np.maximum(np.abs(rec[f"coord_unalloc_{key}"]), ALLOC_FLOOR),
                        f"C{j}", lw=0.9, label=f"|unallocated {label}|")
        ax.set_ylabel(ylabel)
    ax_f.set_title("force: commanded and what the allocation could not deliver", fontsize=8,
                   loc="left")
    ax_m.set_title("moments: commanded and what the allocation could not deliver", fontsize=8,
                   loc="left")
    for i in range(_n_units(rec)):
        ax_u.plot(t, rec[f"coord_u{i}_f_cmd_n"], f"C{i}", lw=1.0, label=f"unit {i}")
    ax_u.set_ylabel("$f_{cmd}$ [N]")
    ax_u.set_title(f"$f_{{cmd}}$: the force each unit adds to its own {OWN_LOAD} (agent)",
                   fontsize=8, loc="left")
    n = _n_units(rec)
    saturated = np.any(np.column_stack([rec[f"coord_u{i}_saturated"] > 0.5
                                        for i in range(n)]), axis=1)
    every = [ax_f, ax_m, ax_u]
    shade_spans(every, t, saturated, "a unit at its force or rate limit")
    mark_events(every, _events(rec, rec["t_s"], _resting(rec)))
    for ax in every:
        legend(ax)
    ax_u.set_xlabel("t [s]")
    grid(*every)
    fig.suptitle(f"{rec.scenario}: allocation residual (floor {ALLOC_FLOOR:g}) and unit "
                 "force commands")


#: The load each agent compensates itself (docs/platform.md, force bookkeeping).
OWN_LOAD = r"$mg + F_{mag,avg}(\hat{x})$"
#: Floor of the residual log axes: round-off of the QP solution (N, N m).
ALLOC_FLOOR = 1e-15
FORCE_FIG_WIDTH_IN = 11.0
FORCE_FIG_HEIGHT_PER_UNIT_IN = 2.3

for _name in PLATFORM_SCENARIOS:
    figure(_name, f"{_name}_pose.png", POSE_FIG_SIZE_IN)(fig_pose)
    figure(_name, f"{_name}_force_split.png")(fig_force_split)
    figure(_name, f"{_name}_allocation_residual.png", (9.0, 7.0))(fig_allocation)
