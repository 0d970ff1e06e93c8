"""Derived design of the control stack and the ``lau-platform design`` report.

:func:`derive_design` turns the design parameters of one tuning (``[control.<tuning>]``) into
every gain and filter the agent runs with, using scipy (Butterworth, c2d, Riccati). The report
prints the thesis tuning's derived numbers next to the numbers printed in the thesis, with the
equation numbers, flagging differences above 1 %.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from lau_platform.disturbance_observer import EkfDesign, design_ekf
from lau_platform.errors import UsageError
from lau_platform.frequency_split import SplitDesign, design_split
from lau_platform.kf_compensation import KfDesign, design_kf, inverse_current_gain
from lau_platform.lau_model import pneumatic_tf_zoh
from lau_platform.lqr import LqrDesign, design_lqr
from lau_platform.params import NM_OPERATING_POINT_MM, BenchConfig, TuningConfig
from lau_platform.pi_lead import PiLeadDesign, design_pi_lead
from lau_platform.setpoint_profile import ProfileDesign, design_profile


@dataclass(frozen=True)
class ControlDesign:
    """Everything derived for one tuning."""

    tuning_name: str
    tuning: TuningConfig
    profile: ProfileDesign
    ekf: EkfDesign
    lqr: LqrDesign
    pi_lead: PiLeadDesign
    split: SplitDesign
    kf: KfDesign
    inv_k_current: float
    pneumatic_z_num: tuple[float, ...]
    pneumatic_z_den: tuple[float, ...]


def derive_design(cfg: BenchConfig, tuning: str) -> ControlDesign:
    """Derive every gain and filter of ``[control.<tuning>]`` (see module doc)."""
    if tuning not in ("thesis", "improved"):
        raise UsageError(f"tuning: expected 'thesis' or 'improved', got {tuning!r}")
    tc: TuningConfig = getattr(cfg.control, tuning)
    ts = cfg.simulation.ts_s
    num, den = pneumatic_tf_zoh(cfg.pneumatic, ts)
    return ControlDesign(
        tuning_name=tuning, tuning=tc,
        profile=design_profile(tc.profile, ts),
        ekf=design_ekf(tc.ekf, cfg.plant, ts),
        lqr=design_lqr(tc.lqr, cfg.plant.c_damp_n_s_m / cfg.plant.mass_kg, ts),  # a = C/m
        pi_lead=design_pi_lead(tc.pi_lead, cfg.plant, ts),
        split=design_split(tc.allocation.lpf_order, tc.allocation.lpf_cutoff_hz, ts,
                           tc.allocation.coil_desaturation_rad_s),
        kf=design_kf(tc.allocation, cfg.pneumatic, ts),
        inv_k_current=inverse_current_gain(cfg.current),
        pneumatic_z_num=tuple(float(v) for v in num),
        pneumatic_z_den=tuple(float(v) for v in den),
    )


# Numbers as printed in the thesis (equation -> values); (3.53) is garbled in the thesis
# text, the value below is its readable part. Used only for the side-by-side report.
THESIS_PRINTED: dict[str, tuple[str, list[float]]] = {
    "lpf_b": ("(3.39)", [8.356e-10, 2.506e-9, 2.506e-9, 8.356e-10]),
    "lpf_a": ("(3.39)", [1.0, -2.996, 2.992, -0.996]),
    "pneumatic_z_num": ("(4.23)", [4.4832e-5, 4.4658e-5]),
    "pneumatic_z_den": ("(4.23)", [1.0, -1.9883, 0.9884]),
    "kf_A": ("(3.52)", [0.9999, 9.9418e-5, -0.8949, 0.9884]),
    "kf_B": ("(3.53)", [4.4832e-5, 0.8949]),
    "inv_k_current": ("(3.59)", [1.0955]),
    "lqr_K": ("(4.73)", [3.3158e-7, 5.7100e-8, -7.0511e-7]),
    "lqr_eig_s": ("(4.74)", [-2.1904, 2.1902, -2.1904, -2.1902, -73.6985, 0.0]),
    "pi_lead_phase_margin_deg": ("(4.87) / Fig. 4.3", [56.8]),
    "pi_lead_crossover_rad_s": ("(4.87) / Fig. 4.3", [20.9]),
    "profile_pole": ("(4.4)", [0.9801]),
    "profile_gain": ("(4.4)", [0.0198]),
}


#: A derived value more than this relative difference from the printed one is flagged.
FLAG_REL_DIFF = 0.01


def design_json(d: ControlDesign) -> dict[str, Any]:
    """The design as JSON (``lau-platform design --json``), from a derived design."""
    return {
        "tuning": d.tuning_name,
        "lpf_b": list(d.split.b),
        "lpf_a": list(d.split.a),
        "pneumatic_z_num": list(d.pneumatic_z_num),
        "pneumatic_z_den": list(d.pneumatic_z_den),
        "kf_A": d.kf.a_tilde.tolist(),
        "kf_B": d.kf.b_tilde[:, 0].tolist(),
        "kf_C": d.kf.c_tilde[0].tolist(),
        "kf_gain": list(d.kf.gain),
        "inv_k_current": d.inv_k_current,
        "lqr_K": list(d.lqr.k),
        "lqr_eig_s": [[e.real, e.imag] for e in d.lqr.eig_s],
        "pi_lead_kp": d.pi_lead.kp,
        "pi_lead_ki": d.pi_lead.ki,
        "pi_lead_phase_margin_deg": d.pi_lead.phase_margin_deg,
        "pi_lead_crossover_rad_s": d.pi_lead.crossover_rad_s,
        "profile_pole": d.profile.pole,
        "profile_gain": d.profile.gain,
        "split_desaturation_rad_s": d.tuning.allocation.coil_desaturation_rad_s,
    }


def _flatten(v: Any) -> list[float]:
    return [float(x) for x in np.ravel(np.asarray(v, dtype=float))]


def comparison_rows(d: ControlDesign) -> list[dict[str, Any]]:
    """One row per quantity: derived, printed, equation, relative difference, flag (> 1 %).

    The relative difference is ``|derived - printed| / |printed|`` element-wise (the largest);
    printed zeros compare absolutely. The profile filter is *meant* to differ (the thesis
    prints (4.4) with rounded coefficients), and so are the last digits the thesis truncated.
    """
    js = design_json(d)
    rows = []
    for key, (eq, printed) in THESIS_PRINTED.items():
        derived = _flatten(js[key])
        rel = 0.0
        for a, b in zip(derived, printed, strict=True):
            diff = abs(a - b)
            rel = max(rel, diff / abs(b) if b != 0 else diff)
        rows.append({"key": key, "equation": eq, "derived": derived, "thesis": printed,
                     "rel_diff": rel, "flag": rel > FLAG_REL_DIFF})
    return rows


def _fmt(vals: list[float]) -> str:
    return "[" + ", ".join(f"{v:.5g}" for v in vals) + "]" if len(vals) > 1 else f"{vals[0]:.6g}"


def cmd_design(args: argparse.Namespace) -> int:
    """``lau-platform design`` (its parser is in :mod:`lau_platform.cli`)."""
    from lau_platform.system import load_config

    cfg = load_config(args.config)
    from lau_platform.params import BenchConfig

    if not isinstance(cfg, BenchConfig):
        raise UsageError(f"design reports one LAU: expected a single-LAU bench config (e.g. "
                         f"config/thesis_bench.toml), got a {type(cfg).__name__} from "
                         f"{args.config}")
    d = derive_design(cfg, args.tuning)
    rows = comparison_rows(d)
    if args.json:
        out = design_json(d)
        out["comparison"] = {r["key"]: {"equation": r["equation"], "thesis": r["thesis"],
                                        "rel_diff": r["rel_diff"], "flag": r["flag"]}
                             for r in rows}
        print(json.dumps(out, indent=2))
        return 0
    print(f"design of tuning {args.tuning!r} from {args.config} (flag '!!': differs > 1 % from "
          f"the thesis)")
    w = max(len(r["key"]) for r in rows)
    for r in rows:
        flag = "!!" if r["flag"] else "  "
        print(f"{flag} {r['key']:<{w}} {r['equation']:<18} derived {_fmt(r['derived'])}\n"
              f"   {'':<{w}} {'':<18} thesis  {_fmt(r['thesis'])}   "
              f"(max rel. diff {100 * r['rel_diff']:.3g} %)")
    pi = d.pi_lead
    print(f"   PI-lead: K_p = {pi.kp:.6g} 1/s^2, K_i = (C/m) K_p = {pi.ki:.6g} 1/s^3 (4.81), "
          f"T = {pi.t_s:.6g} s, a = {pi.a:g}")
    print(f"   KF steady-state gain {_fmt(list(d.kf.gain))}; profile rate limit "
          f"{d.tuning.profile.rate_max_mm_s:g} mm/s, pole e^(-w_c Ts) = {d.profile.pole:.8f}")
    g = d.tuning.allocation.coil_desaturation_rad_s
    print(f"   split coil desaturation g = {g:g} rad/s"
          + (" (thesis split (3.37)-(3.38))" if g == 0 else
             f": coil share (1 - L) s/(s + {g:g}), no DC coil drift (frequency_split.py)"))
    gain, pole = THESIS_PRINTED["profile_gain"][1][0], THESIS_PRINTED["profile_pole"][1][0]
    printed_dc = gain / (1.0 - pole)
    x_um = NM_OPERATING_POINT_MM * 1e3
    print(f"   profile DC gain: derived {d.profile.gain / (1.0 - d.profile.pole):.6f}, printed "
          f"{gain:g}/(1-{pole:g}) = {printed_dc:.5f} (offset {(1 - printed_dc) * x_um:.1f} um at "
          f"{NM_OPERATING_POINT_MM:g} mm: why the pole and gain are derived from w_c)")
    return 0
