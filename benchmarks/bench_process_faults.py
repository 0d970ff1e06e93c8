"""Process faults of the distributed 3-unit platform, for docs/faults.md (one command).

    PYTHONPATH=$PWD python benchmarks/bench_process_faults.py [--hold-s 0.2] [--land-s 0.3]
        [--only agent,coordinator]

The platform of ``config/npps100_6d.toml`` floating at 2.5 mm (``tests/platform_harness``:
simulator in this process, one agent process per unit, the coordinator process, secured as
``launch`` runs it; hub on a unix socket in a fresh temporary folder;
``zenoh.lockstep_timeout_ms`` 1000 ms as in the tests).

* agent: agent unit0 is killed with SIGKILL between two coordinator ticks. Printed: the
  coordinator ticks from the kill until the coordinator takes unit0 out of service (and the
  wall time), the largest |z - 2.5 mm| and |rx|, |ry| over the 500 agent ticks after that
  (target: z within +-1 um), the unit heights against the O-ring and the limiter (a stop
  contact), then, the agent restarted, the time until unit0 is back in service (simulated and
  wall) and the pose over the 300 ticks after.
* coordinator: a fresh platform with ``control.coordinator_lost_hold_s = --hold-s`` (the
  config's is 5 s: too long for this machine's 0.1x real time); the coordinator is killed
  with SIGKILL. Printed: the largest z deviation during the hold, the landing speed (the
  steepest descent of the true z over 1 ms, and the mean over the last half of ``--land-s``
  of landing; target <= 1 mm/s, ``control.landing_speed_mm_s`` 0.5 commanded), then, the
  coordinator restarted, the time until every agent follows it again and the largest |dz/dt|
  after (no kick).
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.platform_harness import RunningPlatform, platform_config, poll  # noqa: E402

WAIT_S = 600.0
Z_OP_NM = 2.5e6


def _coord(p: RunningPlatform) -> dict[str, Any]:
    return p.telemetry()["coordinator/coord"]


def _pose_stats(p: RunningPlatform, k_from: int) -> dict[str, float]:
    pose = p.plant.pose_array()
    pose = pose[pose[:, 0] >= k_from]
    return {"ticks": float(pose.shape[0]),
            "z_dev_max_nm": float(np.max(np.abs(pose[:, 1] - Z_OP_NM))),
            "rx_max_nrad": float(np.max(np.abs(pose[:, 2]))),
            "ry_max_nrad": float(np.max(np.abs(pose[:, 3])))}


def _kill(p: RunningPlatform, name: str) -> None:
    """SIGKILL (``kill -9``) of child ``name``, which is no longer the run's child."""
    assert p.link is not None
    proc = p.link.children.procs.pop(name)
    proc.send_signal(signal.SIGKILL)
    proc.wait(WAIT_S)


def agent_case() -> dict[str, Any]:
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="lpa", dir="/tmp") as d:
        cfg = platform_config(Path(d), lockstep_timeout_ms=1000.0)
        with RunningPlatform(cfg) as p:
            ratio = p.system.ratio
            ts = cfg.simulation.ts_s
            p.wait_tick(300, WAIT_S)
            killed = threading.Event()
            t_kill: list[float] = []
            k_kill = (p.tick // ratio + 5) * ratio + 3        # between two coordinator ticks

            def kill(_c: object) -> None:
                t_kill.append(time.monotonic())
                _kill(p, "agent/unit0")
                killed.set()

            p.schedule[k_kill] = kill
            tel = poll(lambda: (t := _coord(p))["units_lost"].get("unit0") and t,
                       WAIT_S, "unit0 out of service")
            t_out = time.monotonic()
            if not killed.wait(WAIT_S):
                raise RuntimeError("the kill never ran")
            lost = tel["units_lost"]["unit0"]
            out_at = int(lost["at_coordinator_tick"])
            out["why"] = lost["why"]
            out["out_after_coordinator_ticks"] = (out_at - k_kill) / ratio
            out["out_after_ms_simulated"] = (out_at - k_kill) * ts * 1e3
            out["out_after_wall_s_at_most"] = t_out - t_kill[0]
            out["held_dofs"] = tel["coordinator"]["held_dofs"]
            p.wait_tick(out_at + 500, WAIT_S)
            out["during"] = _pose_stats(p, k_kill)
            heights = np.array([h for tk, *_, h in p.plant.trace if tk >= k_kill]) * 1e3
            c = cfg.contact
            out["heights_mm"] = [float(heights.min()), float(heights.max())]
            out["stops_mm"] = [c.oring_free_mm, c.limiter_mm]
            out["stop_contact"] = bool(heights.min() <= c.oring_free_mm
                                       or heights.max() >= c.limiter_mm)
            k_restart, t_restart = p.tick, time.monotonic()
            p.restart("agent/unit0")
            poll(lambda: _coord(p)["coordinator"]["in_service"] == [True, True, True],
                 WAIT_S, "unit0 back in service")
            k_back, t_back = p.tick, time.monotonic()
            out["back_after_wall_s"] = t_back - t_restart
            out["back_after_ms_simulated"] = (k_back - k_restart) * ts * 1e3
            p.wait_tick(k_back + 300, WAIT_S)
            out["after"] = _pose_stats(p, k_back)
            out["units_lost_after"] = _coord(p)["units_lost"]
    return out


def coordinator_case(hold_s: float, land_s: float) -> dict[str, Any]:
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="lpc", dir="/tmp") as d:
        cfg = platform_config(Path(d), lockstep_timeout_ms=2000.0)
        cfg = dataclasses.replace(cfg, control=dataclasses.replace(
            cfg.control, coordinator_lost_hold_s=hold_s))
        ts = cfg.simulation.ts_s
        out["landing_speed_mm_s_commanded"] = cfg.control.landing_speed_mm_s
        with RunningPlatform(cfg) as p:
            p.wait_tick(300, WAIT_S)
            hold_ticks = round(hold_s / ts)
            land_ticks = round(land_s / ts)
            k_kill = p.tick + 20
            killed = threading.Event()

            def kill(_c: object) -> None:
                _kill(p, "coordinator")
                killed.set()

            p.schedule[k_kill] = kill
            p.wait_tick(k_kill + hold_ticks + land_ticks, WAIT_S)
            if not killed.is_set():
                raise RuntimeError("the kill never ran")
            tel = p.telemetry()
            out["agents"] = {u: tel[f"agent/{u}"]["platform"]["coordinator"]
                             for u in p.system.unit_ids}
            out["landing"] = all(bool((tel[f"agent/{u}"]["platform"]["local_hold"] or {})
                                      .get("landing")) for u in p.system.unit_ids)
            trace = p.plant.pose_array()
            t, z = trace[:, 0], trace[:, 1]
            z_kill = z[t == k_kill][0]
            hold = (t > k_kill) & (t <= k_kill + hold_ticks)
            out["hold_z_dev_max_nm"] = float(np.max(np.abs(z[hold] - z_kill)))
            # speed over 1 ms (10 ticks): the per-tick difference of the true z also holds the
            # plate's small vibration, which is no landing speed
            win = 10
            v = (z[win:] - z[:-win]) / (win * ts) * 1e-6
            tv = t[win:]
            landing = tv > k_kill + hold_ticks
            out["landing_max_descent_mm_s"] = float(-np.min(v[landing]))
            out["landing_max_descent_per_tick_mm_s"] = float(
                -np.min(np.diff(z[t > k_kill]) / ts * 1e-6))
            tail = tv > k_kill + hold_ticks + land_ticks // 2
            out["landing_mean_mm_s"] = float(-np.mean(v[tail]))
            out["landed_by_um"] = float((z_kill - z[-1]) * 1e-3)
            k_restart, t_restart = p.tick, time.monotonic()
            p.restart("coordinator")
            poll(lambda: all(p.telemetry()[f"agent/{u}"]["platform"]["local_hold"] is None
                             for u in p.system.unit_ids), WAIT_S, "the agents following again")
            k_back, t_back = p.tick, time.monotonic()
            out["back_after_wall_s"] = t_back - t_restart
            out["back_after_ms_simulated"] = (k_back - k_restart) * ts * 1e3
            p.wait_tick(k_back + 500, WAIT_S)
            after = p.plant.pose_array()
            after = after[after[:, 0] >= k_back]
            out["after_max_speed_mm_s"] = float(np.max(np.abs(
                (after[win:, 1] - after[:-win, 1]) / (win * ts) * 1e-6)))
            out["after_z_p2p_last_10ms_nm"] = float(np.ptp(after[-100:, 1]))
            out["after_tilt_max_nrad"] = float(np.max(np.abs(after[:, 2:])))
            out["after_z_nm_from_op"] = float(after[-1, 1] - Z_OP_NM)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hold-s", type=float, default=0.2,
                    help="control.coordinator_lost_hold_s of the coordinator case")
    ap.add_argument("--land-s", type=float, default=0.3, help="simulated s of landing watched")
    ap.add_argument("--only", default="agent,coordinator")
    args = ap.parse_args(argv)
    cases = args.only.split(",")
    t0 = time.monotonic()
    if "agent" in cases:
        a = agent_case()
        print("agent unit0 killed (SIGKILL):")
        print(f"  out of service after {a['out_after_coordinator_ticks']:.1f} coordinator "
              f"ticks ({a['out_after_ms_simulated']:.2f} ms simulated, <= "
              f"{a['out_after_wall_s_at_most']:.2f} s wall incl. the telemetry poll), why: "
              f"{a['why']}; held DoFs {a['held_dofs']}")
        d = a["during"]
        print(f"  next {d['ticks']:.0f} ticks: max |z - 2.5 mm| {d['z_dev_max_nm']:.1f} nm "
              f"(target 1000), max |rx| {d['rx_max_nrad']:.0f} nrad, max |ry| "
              f"{d['ry_max_nrad']:.0f} nrad")
        print(f"  unit heights {a['heights_mm'][0]:.4f} .. {a['heights_mm'][1]:.4f} mm "
              f"(O-ring {a['stops_mm'][0]} mm, limiter {a['stops_mm'][1]} mm): stop contact "
              f"{a['stop_contact']}")
        f = a["after"]
        print(f"  restarted: back in service after {a['back_after_wall_s']:.1f} s wall "
              f"({a['back_after_ms_simulated']:.1f} ms simulated); next {f['ticks']:.0f} ticks "
              f"max |z - 2.5 mm| {f['z_dev_max_nm']:.1f} nm, max |rx| {f['rx_max_nrad']:.0f}"
              f" nrad, max |ry| {f['ry_max_nrad']:.0f} nrad; units lost {a['units_lost_after']}",
              flush=True)
    if "coordinator" in cases:
        c = coordinator_case(args.hold_s, args.land_s)
        print(f"coordinator killed (SIGKILL), hold {args.hold_s:g} s, landing "
              f"{c['landing_speed_mm_s_commanded']:g} mm/s commanded:")
        print(f"  agents: {c['agents']}, landing {c['landing']}")
        print(f"  hold: max |z - z_kill| {c['hold_z_dev_max_nm']:.1f} nm")
        print(f"  landing: steepest descent {c['landing_max_descent_mm_s']:.3f} mm/s over 1 ms "
              f"({c['landing_max_descent_per_tick_mm_s']:.3f} per tick), mean "
              f"{c['landing_mean_mm_s']:.3f} mm/s (last half of {args.land_s:g} s), landed "
              f"{c['landed_by_um']:.1f} um")
        print(f"  restarted: agents follow it after {c['back_after_wall_s']:.1f} s wall "
              f"({c['back_after_ms_simulated']:.1f} ms simulated); then max |dz/dt| "
              f"{c['after_max_speed_mm_s']:.3f} mm/s, z p2p (last 10 ms) "
              f"{c['after_z_p2p_last_10ms_nm']:.1f} nm, max |tilt| "
              f"{c['after_tilt_max_nrad']:.0f} nrad, z - 2.5 mm {c['after_z_nm_from_op']:.0f} nm",
              flush=True)
    print(f"total wall {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
