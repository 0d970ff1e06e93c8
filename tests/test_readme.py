"""Every command line of the README's "Command line" section runs as written.

Each code block is one test, its lines run in order in a fresh working directory (so
``plot out/mm-step.npz`` reads what ``run mm-step`` wrote there; config paths resolve as they do
for a user). Every line must exit 0. What the test substitutes, and nothing else:

* the program: ``lau-platform`` runs as ``python -m lau_platform.cli`` (the package is not
  installed in the test environment);
* for speed: the ``--duration`` of ``run`` (replaced, or added where the line has none:
  :data:`SHORT_S`) and the ``--scale`` of ``demo`` (added: :data:`DEMO_SCALE`);
* the Zenoh endpoint of the distributed lines: a unix socket in a fresh temporary directory
  (``--zenoh-listen`` for the processes that listen, ``--zenoh-connect`` for the others),
  because the README's default, tcp/127.0.0.1:7447, is shared by every run on this machine.

Long-running lines (``launch``, ``sim`` without ``--scenario``, ``agent``, ``coordinator``)
start in the background; once every process of their system reports ``running`` in
``telemetry``, the block's other lines run against them, then each is stopped with SIGTERM and
must exit 0.

The ``text`` block is a transcript: its ``$`` line runs with ``bad.toml`` the bench config with
``plant.mass_kg = -1.0`` (the value its error line names) and must print exactly the error
line shown, with exit code 2.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from lau_platform.system import load_config, system_of
from tests.conftest import BENCH_TOML, ROOT
from tests.subprocesses import finish

README = ROOT / "README.md"
#: Simulated seconds of each ``run`` line (the characteristic curve needs its staircase).
SHORT_S = {"characteristic-curve": 20.0}
DEFAULT_SHORT_S = 0.3
DEMO_SCALE = 0.05
#: Generous: the machine is shared, and a platform starts five Python processes.
START_TIMEOUT_S = 240.0
RUN_TIMEOUT_S = 600.0
LONG_RUNNING = ("launch", "agent", "coordinator")


def command_section() -> str:
    text = README.read_text()
    start = text.index("## Command line")
    end = text.index("\n## ", start + 1)
    return text[start:end]


def code_blocks(kind: str) -> list[list[str]]:
    """The lines of each ```kind block of the section (comments and blank lines dropped)."""
    blocks = re.findall(rf"```{kind}\n(.*?)```", command_section(), flags=re.S)
    out = []
    for block in blocks:
        lines = [re.sub(r"\s+#.*$", "", ln).strip() for ln in block.splitlines()]
        out.append([ln for ln in lines if ln and not ln.startswith("#")])
    return out


def _long_running(argv: list[str]) -> bool:
    return argv[0] in LONG_RUNNING or (argv[0] == "sim" and "--scenario" not in argv)


def _listens(argv: list[str]) -> bool:
    """The process that owns the endpoint: launch, sim, a run over Zenoh (its simulator)."""
    return argv[0] in ("launch", "sim") or (argv[0] == "run" and "zenoh" in argv)


def substituted(line: str, endpoint: str) -> list[str]:
    """The argv of a README line after the module doc's substitutions."""
    argv = shlex.split(line)
    assert argv[0] == "lau-platform", line
    argv = argv[1:]
    if argv[0] == "run":
        seconds = str(SHORT_S.get(argv[1], DEFAULT_SHORT_S))
        if "--duration" in argv:
            argv[argv.index("--duration") + 1] = seconds
        else:
            argv += ["--duration", seconds]
    if argv[0] == "demo":
        argv += ["--scale", str(DEMO_SCALE)]
    if _listens(argv):
        argv += ["--zenoh-listen", endpoint]
    elif argv[0] in ("agent", "coordinator", "telemetry", "move"):
        argv += ["--zenoh-connect", endpoint]
    return argv


def _env() -> dict[str, str]:
    return {"PYTHONPATH": str(ROOT), "PATH": os.environ.get("PATH", "/usr/bin:/bin")}


def _cli(argv: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "lau_platform.cli", *argv], cwd=cwd,
                          env=_env(), capture_output=True, text=True, timeout=RUN_TIMEOUT_S)


def _expected_processes(argv: list[str]) -> set[tuple[str, str]]:
    """(role, id) of every process the long-running lines of a block bring up."""
    config = argv[argv.index("--config") + 1]
    system = system_of(load_config(config))
    out = {("sim", "sim")} | {("agent", u) for u in system.unit_ids}
    return out | ({("coordinator", "coord")} if system.coordinated else set())


def _wait_until_up(expected: set[tuple[str, str]], endpoint: str, cwd: Path,
                   procs: list[subprocess.Popen[bytes]]) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    seen: set[tuple[str, str]] = set()
    while time.monotonic() < deadline:
        ended = [k for k, p in enumerate(procs) if p.poll() is not None]
        assert not ended, ("a long-running process ended early",
                           [(cwd / f"bg{k}.log").read_text()[-2000:] for k in ended])
        proc = _cli(["telemetry", "--json", "--timeout", "1", "--zenoh-connect", endpoint], cwd)
        if proc.returncode == 0:
            seen = {(t["role"], t["id"]) for t in json.loads(proc.stdout)
                    if t.get("state") == "running"}
            if expected <= seen:
                return
    pytest.fail(f"processes running after {START_TIMEOUT_S:g} s: {sorted(seen)}, expected "
                f"{sorted(expected)}")


@pytest.fixture
def endpoint() -> Iterator[str]:
    # a unix socket path has at most 108 bytes: a short directory of its own under /tmp
    with tempfile.TemporaryDirectory(prefix="lau-readme-") as d:
        yield f"unixsock-stream/{d}/hub.sock"


BLOCKS = code_blocks("bash")


def test_the_section_has_the_documented_commands() -> None:
    lines = [ln for block in BLOCKS for ln in block]
    assert all(ln.startswith("lau-platform ") for ln in lines), lines
    joined = "\n".join(lines)
    for needed in ("lau-platform telemetry", "lau-platform move --z 2.5mm --rx 20urad",
                   "lau-platform move --ry -10urad", "lau-platform launch --config "
                   "config/npps100_6d.toml"):
        assert needed in joined
    assert "|" not in joined   # one command per line: nothing pipes into anything


@pytest.mark.parametrize("index", range(len(BLOCKS)), ids=lambda i: BLOCKS[i][0][13:40])
def test_block_runs_as_written(index: int, tmp_path: Path, endpoint: str) -> None:
    block = [substituted(line, endpoint) for line in BLOCKS[index]]
    background = [argv for argv in block if _long_running(argv)]
    procs: list[subprocess.Popen[bytes]] = []
    try:
        for k, argv in enumerate(background):
            with (tmp_path / f"bg{k}.log").open("wb") as log:
                procs.append(subprocess.Popen(
                    [sys.executable, "-m", "lau_platform.cli", *argv], cwd=tmp_path,
                    env=_env(), stdout=log, stderr=subprocess.STDOUT))
        if procs:
            _wait_until_up(_expected_processes(background[0]), endpoint, tmp_path, procs)
        for argv in block:
            if argv in background:
                continue
            proc = _cli(argv, tmp_path)
            assert proc.returncode == 0, (argv, proc.stdout[-2000:], proc.stderr[-2000:])
            assert "Traceback" not in proc.stderr
    finally:
        for p in procs:
            finish(p, 120)
        codes = [p.returncode for p in procs]
    logs = [(tmp_path / f"bg{k}.log").read_text()[-2000:] for k in range(len(procs))]
    assert codes == [0] * len(procs), (codes, logs)


def test_transcript_prints_what_the_readme_shows(tmp_path: Path) -> None:
    (transcript,) = code_blocks("text")
    command, *expected = transcript
    assert command.startswith("$ lau-platform ")
    text = BENCH_TOML.read_text()
    assert "mass_kg = 1.3174" in text
    (tmp_path / "bad.toml").write_text(text.replace("mass_kg = 1.3174", "mass_kg = -1.0", 1))
    proc = _cli(shlex.split(command)[2:], tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == expected
