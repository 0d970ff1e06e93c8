"""Programs of the distributed runtime (lau_platform.programs) as subprocesses:
``launch``, ``telemetry``, ``move``, ``sim --scenario``.

``launch`` of a scenario gives the in-process record (the floating start decided from what
the units measure), ``launch`` supervises and restarts a crashed child, and every program
ends within a second of SIGTERM whatever its peers are doing.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from lau_platform.records import load_record
from lau_platform.system import load_config
from lau_platform.transport.keys import Keys
from lau_platform.transport.processes import child_env, cli_command
from lau_platform.transport.requests import query_telemetry
from lau_platform.transport.security import client_security
from lau_platform.transport.session import open_client_session
from tests.conftest import BENCH_TOML, PLATFORM_TOML, ROOT
from tests.platform_harness import WAIT_S, alive, poll
from tests.subprocesses import finish, reap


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
        # the malformed length is refused by the client: it never reaches the agent
        assert after["setpoints"] == {"accepted": 1, "refused": 1}
        assert after["agent"]["setpoint_mm"] == 0.5
    finally:
        out, err = finish(proc)
    assert proc.returncode == 0, err
    assert "stopped by signal" in out and "sim=0" in out and "agent/unit0=0" in out, out
    assert all(_gone(p) for p in pids)


def test_launch_restarts_a_killed_child_and_ends_when_the_simulator_is_lost(
        hub_dir: Path) -> None:
    """The bench under ``launch``: a killed agent is reported with its exit code and started
    again (``zenoh.supervision``); a killed simulator (the I/O side) leaves nothing to hold
    the unit with, and launch ends non-zero."""
    proc = _launch(hub_dir)
    try:
        proc.stdout.readline()
        tel = _running_telemetry(hub_dir)
        victim = tel["agent"]["pid"]
        os.kill(victim, signal.SIGKILL)
        for _ in range(120):
            tel = _running_telemetry(hub_dir)
            if tel["agent"]["pid"] != victim:
                break
        assert tel["agent"]["pid"] != victim, "the agent was not restarted"
        assert proc.poll() is None
        pids = [tel["sim"]["pid"], tel["agent"]["pid"]]
        os.kill(tel["sim"]["pid"], signal.SIGKILL)
        out, err = finish(proc, sig=None)     # it ends on its own
    finally:
        reap(proc)
    assert proc.returncode == 1
    assert "agent/unit0 exited with code -9" in err and "restarted agent/unit0" in err, err
    # The simulator saw the liveliness token go and said so.
    assert "lost peer agent/unit0" in err
    assert "simulator exited with code -9: the platform can no longer be held" in out, out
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
        assert coord["residual_norm"] >= 0.0
        # a missed deadline is a late frame on a shared machine, not a fault: at most 1 % of
        # the coordinator's ticks (one every 10 agent ticks), over at least 1000 of them; on a
        # busy machine the platform takes longer to get there, so wait for it (bounded)
        for _ in range(120):
            if coord["tick"] > 1000:
                break
            coord = telemetry()["coordinator/coord"]
        assert coord["tick"] > 1000, coord["tick"]
        assert coord["counters"]["deadline_misses"] <= coord["tick"] // 10 // 100
    finally:
        out, err = finish(proc)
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


#: Every process ends within this long after SIGTERM (s).
SIGTERM_S = 1.0


@contextlib.contextmanager
def _client(hub: str) -> Iterator[Callable[[], dict[str, dict]]]:
    """A client session on ``hub``; yields a function returning the telemetry by process."""
    cfg = load_config(str(PLATFORM_TOML))
    # the operator credential this user's launch registered for the endpoint
    security = client_security(cfg, endpoints=[hub])
    assert not security.is_open, "launch registered no operator credential"
    session = open_client_session(cfg.zenoh, security, timeout_s=WAIT_S, connect=[hub])
    keys = Keys(cfg.meta.platform)
    try:
        yield lambda: {f"{r['role']}/{r['id']}": r
                       for r in query_telemetry(session, keys.all_telemetry, 2.0)}
    finally:
        session.close()


def test_launch_of_a_floating_scenario_equals_the_in_process_run(tmp_path: Path,
                                                                  hub_dir: Path) -> None:
    """``launch --scenario platform-hold``: the scenario makes the platform start floating in
    the simulator's config while launch starts the agents and the coordinator from the TOML;
    they decide the floating start from what the units measure, so every signal equals the
    in-process run's."""
    common = ["platform-hold", "--config", str(PLATFORM_TOML), "--duration", "0.02"]
    ref = subprocess.run(cli_command("run", *common, "--out", str(tmp_path / "a"), "--quiet"),
                         env=child_env(), cwd=ROOT, capture_output=True, text=True,
                         timeout=600)
    assert ref.returncode == 0, ref.stderr[-2000:]
    got = subprocess.run(cli_command("launch", "--scenario", *common, "--out",
                                     str(tmp_path / "b"), "--zenoh-listen",
                                     f"unixsock-stream/{hub_dir}/hub.sock"),
                         env=child_env(), cwd=ROOT, capture_output=True, text=True,
                         timeout=600)
    assert got.returncode == 0, got.stdout[-2000:] + got.stderr[-2000:]
    ra = load_record(tmp_path / "a" / "platform-hold.npz")
    rb = load_record(tmp_path / "b" / "platform-hold.npz")
    assert sorted(ra.signals) == sorted(rb.signals)
    assert [k for k in ra.signals if not np.array_equal(ra[k], rb[k])] == []


def test_launch_restarts_a_crashed_agent_and_ends_on_sigterm_within_a_second(
        hub_dir: Path) -> None:
    hub = f"unixsock-stream/{hub_dir}/hub.sock"
    proc = subprocess.Popen(cli_command("launch", "--config", str(PLATFORM_TOML),
                                        "--zenoh-listen", hub),
                            env=child_env(), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert "Zenoh endpoint" in proc.stdout.readline()   # up, its credential registered
        with _client(hub) as telemetry:
            tel = poll(lambda: (t := telemetry()).get("coordinator/coord", {}).get(
                "state") == "running" and t, what="the launched platform running")
            victim = tel["agent/unit2"]["pid"]
            os.kill(victim, signal.SIGKILL)
            # reported, restarted, and its unit back in service
            poll(lambda: (t := telemetry()).get("agent/unit2", {}).get("pid") not in
                 (None, victim) and t["coordinator/coord"]["coordinator"]["in_service"] ==
                 [True, True, True], what="unit2 restarted and back in service")
            pids = [t["pid"] for t in telemetry().values()]
        assert proc.poll() is None                 # one crashed child did not stop it
    finally:
        t0 = time.monotonic()
        out, err = finish(proc, 120)
        took = time.monotonic() - t0
    assert proc.returncode == 0, out + err[-3000:]
    assert took < SIGTERM_S + 0.5, took            # launch itself, its children first
    assert "agent/unit2 exited with code -9" in err and "restarted agent/unit2" in err, err
    assert "stopped by signal" in out
    assert not any(alive(pid) for pid in pids)


def test_every_program_ends_within_a_second_of_sigterm_whatever_its_peers_do(
        hub_dir: Path) -> None:
    """A coordinator and an agent whose simulator and peers are gone (never there: their
    sessions keep trying to connect) end within a second of SIGTERM."""
    hub = f"unixsock-stream/{hub_dir}/nobody.sock"
    procs = {name: subprocess.Popen(cli_command(*argv, "--config", str(PLATFORM_TOML),
                                                "--zenoh-connect", hub, "--open",
                                                "--log-level", "info"),
                                    env=child_env(), cwd=ROOT, stderr=subprocess.PIPE,
                                    text=True)
             for name, argv in (("coordinator", ("coordinator",)),
                                ("agent", ("agent", "--unit", "unit0")))}
    try:
        for name, p in procs.items():     # up: serving (waiting for its peers)
            line = ""
            while " up" not in line:
                line = p.stderr.readline()
                assert line or p.poll() is None, f"{name} ended before it was up"
    finally:
        took = {}
        for name, p in procs.items():
            t0 = time.monotonic()
            finish(p, 120)
            took[name] = time.monotonic() - t0
    assert all(p.returncode == 0 for p in procs.values())
    assert all(t < SIGTERM_S for t in took.values()), took
