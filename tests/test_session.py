"""Sessions never hang a program: connect timeouts, stop signals, Ctrl-C, argument checks.

Nothing listens on the endpoints used here (a socket path in a fresh temporary directory), which
is the case that used to block ``zenoh.open`` forever.
"""

from __future__ import annotations

import signal
import subprocess
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from lau_platform.errors import TransportError
from lau_platform.params import ZenohConfig
from lau_platform.system import load_config
from lau_platform.transport import security as sec
from lau_platform.transport.processes import child_env, cli_command
from lau_platform.transport.session import (
    Endpoints,
    SessionStopped,
    interruptible,
    open_client_session,
    open_session,
)
from tests.conftest import BENCH_TOML, ROOT
from tests.subprocesses import reap

#: Slack for process start-up and a loaded machine on top of a program's own timeout (s).
SLACK_S = 60.0


@pytest.fixture
def nowhere() -> Iterator[str]:
    with tempfile.TemporaryDirectory(prefix="lzn", dir="/tmp") as d:
        yield f"unixsock-stream/{d}/nobody.sock"


def test_client_session_fails_within_its_timeout(nowhere: str) -> None:
    conf = load_config(str(BENCH_TOML))
    t0 = time.monotonic()
    with pytest.raises(TransportError, match=r"no Zenoh session to .*nobody\.sock"):
        open_client_session(conf.zenoh, sec.OPEN, timeout_s=0.5, connect=[nowhere])
    assert time.monotonic() - t0 < 0.5 + 5.0


def test_a_stop_ends_the_wait_for_the_hub(nowhere: str) -> None:
    """A secured process waits for its hub as long as it takes, until it is stopped."""
    stop = threading.Event()
    threading.Timer(0.5, stop.set).start()
    t0 = time.monotonic()
    with pytest.raises(SessionStopped):
        open_session(ZenohConfig(), Endpoints((), (nowhere,)), mode="client", stop=stop)
    assert 0.5 <= time.monotonic() - t0 < 5.0


def test_interruptible_returns_and_raises_what_the_call_does() -> None:
    assert interruptible(lambda: 42) == 42
    with pytest.raises(ZeroDivisionError):
        interruptible(lambda: 1 / 0)


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cli_command(*args), env=child_env(), cwd=ROOT, capture_output=True,
                          text=True, timeout=SLACK_S + 30)


@pytest.mark.parametrize("program", ["telemetry", "move"])
def test_clients_with_nobody_listening_end_within_their_timeout(program: str,
                                                                nowhere: str) -> None:
    extra = ["--z", "1mm"] if program == "move" else []
    t0 = time.monotonic()
    proc = _cli(program, *extra, "--config", str(BENCH_TOML), "--zenoh-connect", nowhere,
                "--open", "--timeout", "1")
    assert proc.returncode == 1 and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert "OPEN MODE" in lines[0] and len(lines) == 2, proc.stderr
    assert "no Zenoh session to" in lines[1] and ".rs:" not in lines[1]
    assert time.monotonic() - t0 < 1 + SLACK_S


@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf", "1e9"])
def test_bad_timeouts_are_a_one_line_usage_error(value: str, nowhere: str) -> None:
    proc = _cli("telemetry", "--config", str(BENCH_TOML), "--zenoh-connect", nowhere, "--open",
                f"--timeout={value}")
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "--timeout: expected seconds in (0, 86400]" in \
        proc.stderr


def _started(proc: subprocess.Popen[str], text: str) -> None:
    """Read stderr until a line contains ``text`` (the program is past that point)."""
    assert proc.stderr is not None
    for line in proc.stderr:
        if text in line:
            return
    raise AssertionError(f"never printed {text!r}")


def test_ctrl_c_ends_a_client_waiting_for_its_session(nowhere: str) -> None:
    proc = subprocess.Popen(cli_command("telemetry", "--config", str(BENCH_TOML),
                                        "--zenoh-connect", nowhere, "--open", "--timeout",
                                        "600", "--log-level", "info"),
                            env=child_env(), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        _started(proc, "waiting for the Zenoh session")
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
        assert time.monotonic() - t0 < 10.0
    finally:
        reap(proc)
    assert proc.returncode == 130


def test_sigterm_ends_a_secured_agent_waiting_for_its_hub(nowhere: str,
                                                          tmp_path: Path) -> None:
    from lau_platform.system import system_of

    sec.create_credentials(system_of(load_config(str(BENCH_TOML))), tmp_path / "c")
    proc = subprocess.Popen(cli_command("agent", "--config", str(BENCH_TOML), "--unit", "unit0",
                                        "--zenoh-connect", nowhere, "--credentials",
                                        str(tmp_path / "c"), "--log-level", "info"),
                            env=child_env(), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        _started(proc, "waiting for the Zenoh session")
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        assert time.monotonic() - t0 < 10.0
    finally:
        reap(proc)
    assert proc.returncode == 0
