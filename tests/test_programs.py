"""Programs of the distributed runtime (lau_platform.programs) as subprocesses:
``launch``, ``telemetry``, ``move``, ``sim --scenario``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from lau_platform.transport.processes import child_env, cli_command
from tests.conftest import BENCH_TOML, PLATFORM_TOML, ROOT


def _launch(hub_dir: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        cli_command("launch", "--config", str(BENCH_TOML), "--zenoh-listen",
                    f"unixsock-stream/{hub_dir}/hub.sock", *extra),
        env=child_env(), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _cli(hub_dir: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        cli_command(*args, "--config", str(BENCH_TOML), "--zenoh-connect",
                    f"unixsock-stream/{hub_dir}/hub.sock"),
        env=child_env(), cwd=ROOT, capture_output=True, text=True, timeout=60)


def _running_telemetry(hub_dir: Path) -> dict[str, dict]:
    for _ in range(60):
        proc = _cli(hub_dir, "telemetry", "--json", "--timeout", "1")
        rows = json.loads(proc.stdout) if proc.stdout.strip() else []
        tel = {r["role"]: r for r in rows}
        if tel.get("sim", {}).get("state") == "running" and "agent" in tel:
            return tel
    raise AssertionError("launch: simulator never reported running")


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # A zombie is gone for our purpose only once reaped; launch must have reaped it.
    with open(f"/proc/{pid}/stat") as fh:
        return fh.read().split()[2] == "Z"


def test_launch_move_and_sigterm_leave_no_orphans(hub_dir: Path) -> None:
    proc = _launch(hub_dir)
    try:
        first = proc.stdout.readline()
        assert "Zenoh endpoint" in first and "hub.sock" in first, first
        tel = _running_telemetry(hub_dir)
        pids = [tel["sim"]["pid"], tel["agent"]["pid"]]
        table = _cli(hub_dir, "telemetry")
        assert table.returncode == 0 and "sim" in table.stdout and "unit0" in table.stdout
        bad = _cli(hub_dir, "move", "--unit", "unit0", "--to", "20mm")
        assert bad.returncode != 0 and "inside the travel" in bad.stderr, bad.stderr
        bad = _cli(hub_dir, "move", "--unit", "unit0", "--to", "two mm")
        assert bad.returncode != 0 and "expected a length" in bad.stderr, bad.stderr
        ok = _cli(hub_dir, "move", "--unit", "unit0", "--to", "0.5mm")
        assert ok.returncode == 0 and json.loads(ok.stdout)["r_mm"] == 0.5, ok.stderr
        after = _running_telemetry(hub_dir)["agent"]
        assert after["setpoints"] == {"accepted": 1, "refused": 2}
        assert after["agent"]["setpoint_mm"] == 0.5
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "stopped by signal" in out and "sim=0" in out and "agent/unit0=0" in out, out
    assert all(_gone(p) for p in pids)


def test_launch_reports_a_killed_child_with_its_exit_code(hub_dir: Path) -> None:
    proc = _launch(hub_dir)
    try:
        proc.stdout.readline()
        tel = _running_telemetry(hub_dir)
        pids = [tel["sim"]["pid"], tel["agent"]["pid"]]
        os.kill(tel["agent"]["pid"], signal.SIGKILL)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1
    assert "agent/unit0 crashed with exit code -9" in err, err
    # The simulator saw the liveliness token go and said so before launch stopped it.
    assert "lost peer agent/unit0" in err
    assert all(_gone(p) for p in pids)


def test_programs_refuse_bad_endpoints_in_one_line() -> None:
    proc = subprocess.run(
        cli_command("telemetry", "--config", str(BENCH_TOML), "--zenoh-connect", "udp/x"),
        env=child_env(), cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "--zenoh-connect: expected an endpoint" in proc.stderr
    assert proc.stdout == ""          # refused before any telemetry was printed


def test_launch_platform_move_telemetry_and_sigterm(hub_dir: Path) -> None:
    """``launch --config npps100_6d.toml``: simulator, one agent per unit and the coordinator;
    ``move --z --rx`` is validated (bad requests refused with the reason, nothing moves), the
    coordinator's telemetry (wrench, allocation, residual, saturation) is queryable, and
    SIGTERM stops every process with exit code 0."""
    import json
    import signal
    import subprocess

    hub = f"unixsock-stream/{hub_dir}/hub.sock"

    def client(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(cli_command(*args, "--config", str(PLATFORM_TOML),
                                          "--zenoh-connect", hub),
                              env=child_env(), cwd=ROOT, capture_output=True, text=True,
                              timeout=60)

    def telemetry() -> dict[str, dict]:
        for _ in range(60):
            proc = client("telemetry", "--json", "--timeout", "1")
            rows = json.loads(proc.stdout) if proc.stdout.strip() else []
            tel = {f"{r['role']}/{r['id']}": r for r in rows}
            if (tel.get("sim/sim", {}).get("state") == "running"
                    and tel.get("coordinator/coord", {}).get("state") == "running"
                    and sum(k.startswith("agent/") for k in tel) == 3):
                return tel
        raise AssertionError("launch: platform never reported running")

    proc = subprocess.Popen(cli_command("launch", "--config", str(PLATFORM_TOML),
                                        "--zenoh-listen", hub),
                            env=child_env(), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()
        assert "3 agent(s) + coordinator" in first and "hub.sock" in first, first
        tel = telemetry()
        pids = [t["pid"] for t in tel.values()]
        bad = client("move", "--z", "20mm")
        assert bad.returncode != 0 and "inside the travel" in bad.stderr, bad.stderr
        bad = client("move", "--z", "2.5mm", "--rx", "5mrad")
        assert bad.returncode != 0 and "tilt_limit_urad" in bad.stderr, bad.stderr
        bad = client("move", "--rx", "twenty")
        assert bad.returncode != 0 and "expected an angle" in bad.stderr, bad.stderr
        ok = client("move", "--z", "2.5mm", "--rx", "20urad")
        assert ok.returncode == 0, ok.stderr
        reply = json.loads(ok.stdout)
        assert reply["ok"] and reply["z_mm"] == pytest.approx(2.5)
        # ry was not given: it stays where it was (the start pose, well under 1 urad)
        assert reply["rx_urad"] == pytest.approx(20.0) and abs(reply["ry_urad"]) < 1.0
        coord = telemetry()["coordinator/coord"]
        assert coord["moves"] == {"accepted": 1, "refused": 2}   # the angle never left
        c = coord["coordinator"]
        assert c["reference"] is not None and len(c["tau_c"]) == 3
        assert len(c["unallocated"]) == 3 and len(c["saturated"]) == 3
        assert coord["residual_norm"] >= 0.0 and coord["counters"]["deadline_misses"] == 0
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "stopped by signal" in out and "coordinator=0" in out and "agent/unit2=0" in out, out

    assert all(_gone(p) for p in pids)


def test_sim_scenario_over_zenoh_equals_in_process(tmp_path: Path,
                                                            hub_dir: Path) -> None:
    """``lau-platform sim --scenario platform-unit-out`` (= ``run --transport zenoh``):
    the coil of unit0 fails during the run (a simulator event; the agent reports the fault,
    the coordinator takes the unit out and redistributes). The record equals the in-process
    run's, and so do the metrics except the wall-clock QP solve times."""
    import json
    import subprocess

    from lau_platform.records import load_record

    out = {}
    for tr in ("inprocess", "zenoh"):
        common = ["--config", str(PLATFORM_TOML), "--duration", "0.05", "--out",
                  str(tmp_path / tr), "--summary-json", str(tmp_path / f"{tr}.json")]
        if tr == "zenoh":   # `sim --scenario` = `run --transport zenoh` with endpoint options
            argv = cli_command("sim", "--scenario", "platform-unit-out", *common,
                               "--zenoh-listen", f"unixsock-stream/{hub_dir}/hub.sock")
        else:
            argv = cli_command("run", "platform-unit-out", *common)
        proc = subprocess.run(argv, env=child_env(), cwd=ROOT, capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 0, proc.stderr[-2000:]
        out[tr] = (load_record(tmp_path / tr / "platform-unit-out.npz"),
                   json.loads((tmp_path / f"{tr}.json").read_text())["metrics"])
    (ra, ma), (rb, mb) = out["inprocess"], out["zenoh"]
    assert sorted(ra.signals) == sorted(rb.signals)
    assert [k for k in ra.signals if not np.array_equal(ra[k], rb[k])] == []
    assert rb.meta["transport"]["kind"] == "zenoh"
    assert mb["held_dofs_after_fault"] == ma["held_dofs_after_fault"] == ["z", "ry"]
    wall_clock = {"qp_solve_p50_us", "qp_solve_p99_us"}
    assert {k: v for k, v in ma.items() if k not in wall_clock} == \
        {k: v for k, v in mb.items() if k not in wall_clock}
    assert mb["qp_solve_p50_us"] > 0
