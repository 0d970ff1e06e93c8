"""The runtime programs as a user starts them (lau_platform.programs): ``launch`` of a
scenario gives the in-process record (the floating start decided from what the units measure),
``launch`` supervises and restarts a crashed child, and every program ends within a second
of SIGTERM whatever its peers are doing."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from lau_platform.records import load_record
from lau_platform.system import load_config
from lau_platform.transport.keys import Keys
from lau_platform.transport.processes import child_env, cli_command
from lau_platform.transport.requests import query_telemetry
from lau_platform.transport.session import endpoints_for, open_session
from tests.conftest import ROOT
from tests.platform_harness import alive, poll

PLATFORM_TOML = ROOT / "config" / "npps100_6d.toml"
#: Every process ends within this long after SIGTERM (s).
SIGTERM_S = 1.0


@pytest.fixture
def hub_dir() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="lzg", dir="/tmp") as d:
        yield Path(d)


@contextmanager
def _client(hub: str) -> Iterator[Callable[[], dict[str, dict]]]:
    """A client session on ``hub``; yields a function returning the telemetry by process."""
    cfg = load_config(str(PLATFORM_TOML))
    zc = dataclasses.replace(cfg.zenoh, listen=(hub,))
    session = open_session(zc, endpoints_for(zc, hub=False, listen=["none"]), mode="client")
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
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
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
                                                "--zenoh-connect", hub, "--log-level",
                                                "info"),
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
            p.send_signal(signal.SIGTERM)
            p.wait(timeout=120)
            took[name] = time.monotonic() - t0
    assert all(p.returncode == 0 for p in procs.values())
    assert all(t < SIGTERM_S for t in took.values()), took
