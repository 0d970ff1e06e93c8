"""The command line: one error format and exit-code rule, help that helps, a parser that imports
nothing heavy, output checked before a run, records reproducible, the scenario list, telemetry
that finds its platform and shows faults."""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lau_platform.cli import build_parser, join_negative_values, main
from lau_platform.params import ZenohConfig
from lau_platform.programs import telemetry_table
from lau_platform.records import Record
from lau_platform.transport.session import ZenohSession, endpoints_for
from tests.conftest import ROOT


def _cli(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "lau_platform.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (("run", "mm-step", "--duration", "inf"), "--duration: expected a number of seconds"),
        (("run", "mm-step", "--duration", "1e-9"), "at least 100 samples"),
        (("run", "mm-step", "--seed", "99999999999999999999999"), "--seed: expected an integer"),
        (("run", "mm-step", "--seed", "-1"), "--seed: expected an integer in [0,"),
        (("run", "mm-step", "--config", "config/npps100_6d.toml"), "single-LAU bench config"),
        (("design", "--config", "config/npps100_6d.toml"), "single-LAU bench config"),
        (("run", "no-such-scenario"), "unknown scenario 'no-such-scenario'"),
        (("plot", "README.md"), "expected an existing .npz record"),
    ],
)
def test_bad_arguments_one_line_exit_2(tmp_path: Path, args: tuple[str, ...],
                                       fragment: str) -> None:
    proc = _cli(*args, "--out", str(tmp_path)) if args[0] == "run" else _cli(*args)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_default_config_found_from_another_directory(tmp_path: Path) -> None:
    proc = _cli("run", "constant-pressure", "--duration", "0.05", "--quiet", "--out",
                str(tmp_path), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "constant-pressure.npz").is_file()


def test_platform_record_file_is_identical_across_runs(tmp_path: Path) -> None:
    # The QP solve times are wall clock: they must reach the summary but not the record.
    digests = []
    for k in range(2):
        out = tmp_path / f"r{k}"
        proc = _cli("run", "platform-hold", "--duration", "0.05", "--quiet", "--out", str(out),
                    "--summary-json", str(out / "s.json"))
        assert proc.returncode == 0, proc.stderr
        digests.append(hashlib.sha256((out / "platform-hold.npz").read_bytes()).hexdigest())
        assert '"qp_solve_p50_us"' in (out / "s.json").read_text()
    assert digests[0] == digests[1]


def test_scenarios_are_listed_one_line_each() -> None:
    proc = subprocess.run([sys.executable, "-m", "lau_platform.cli", "scenarios"],
                          capture_output=True, text=True, timeout=60, cwd=ROOT,
                          env={"PYTHONPATH": str(ROOT)})
    names = [ln.split()[0] for ln in proc.stdout.strip().splitlines()]
    for n in ("characteristic-curve", "constant-pressure", "pressure-step", "current-step",
              "random-square", "input-history"):
        assert n in names


# ----------------------------------------------------------------------------- parser, help
HEAVY = {"numpy", "scipy", "matplotlib", "tqdm", "daqp", "osqp", "qpsolvers", "numba"}
#: reStructuredText markup that must not reach a terminal.
MARKUP = re.compile(r"``|:(func|class|mod|data|meth|attr):`")


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return dict(sub.choices)  # type: ignore[arg-type]


def test_building_the_parser_imports_nothing_heavy() -> None:
    # what makes --help and --version answer at once (numpy alone takes ~0.1-0.6 s here)
    code = ("import sys; from lau_platform.cli import build_parser; build_parser(); "
            "print(sorted({m.split('.')[0] for m in sys.modules}))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120, env={"PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    assert HEAVY.isdisjoint(eval(proc.stdout)), proc.stdout


def test_a_client_reads_its_system_without_the_kernels() -> None:
    # telemetry, move and launch read the config and talk Zenoh: no numba (0.2-0.3 s a start)
    code = ("import sys; from lau_platform.system import load_config, system_of; "
            "import lau_platform.transport.requests, lau_platform.transport.session; "
            "system_of(load_config('config/npps100_6d.toml')); "
            "print(sorted({m.split('.')[0] for m in sys.modules}))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120, env={"PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    modules = eval(proc.stdout)
    assert "zenoh" in modules and "numba" not in modules, proc.stdout


def test_version_answers() -> None:
    proc = _cli("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == "lau-platform 0.1.0"


@pytest.mark.parametrize("name", sorted(_commands()))
def test_every_command_help_has_an_example_defaults_and_no_markup(name: str) -> None:
    p = _commands()[name]
    text = p.format_help()
    assert not MARKUP.search(text), text
    assert re.search(rf"^examples?:\n  lau-platform {name}\b", text, flags=re.M), text
    for action in p._actions:
        has_default = action.default not in (None, False, True, argparse.SUPPRESS)
        if action.option_strings and action.help and (has_default or action.dest.endswith(
                "tuning")):
            assert "default" in action.help, (name, action.option_strings, action.help)


def test_help_names_the_scenario_list_and_how_the_platform_is_chosen() -> None:
    commands = _commands()
    scenario = next(a for a in commands["run"]._actions if a.dest == "scenario")
    assert "lau-platform scenarios" in (scenario.help or "")
    for name in ("telemetry", "move"):
        text = " ".join(commands[name].format_help().split())
        assert "--platform NAME" in text and "answer on the endpoint" in text, text


def test_negative_values_are_values() -> None:
    args = build_parser().parse_args(join_negative_values(["move", "--ry", "-10urad",
                                                           "--rx", "-.5urad"]))
    assert (args.ry, args.rx) == ("-10urad", "-.5urad")


# ------------------------------------------------------------------ one error format, exit codes
def _one_line(proc: subprocess.CompletedProcess[str]) -> str:
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lau-platform: error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (("move", "--z", "abc"), "move: argument --z: expected a length like 2.5mm"),
        (("move", "--unit", "unit0", "--to", "abc"), "argument --to: expected a length"),
        (("move", "--ry", "-10urad", "--rx", "1 parsec"), "argument --rx: expected an angle"),
        (("move", "--unit", "a/b", "--to", "1mm"), "--unit: expected 1-32 characters"),
        (("move",), "move: expected --unit ID --to LENGTH or one of --z/--rx/--ry"),
        (("telemetry", "--timeout", "-1"), "argument --timeout: expected seconds in (0, 86400]"),
        (("telemetry", "--platform", "a*"), "--platform: expected 1-32 characters"),
        (("run", "mm-step", "--duration", "-1"), "--duration: expected a number of seconds"),
        (("run", "mm-step", "--zenoh-listen", "tcp/127.0.0.1:0"), "with --transport zenoh"),
        (("run", "mm-step", "--config", "config"), "expected a TOML file, not a directory"),
        (("no-such-command",), "argument COMMAND: invalid choice"),
    ],
)
def test_bad_input_is_one_line_with_exit_2(args: tuple[str, ...], fragment: str,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    try:
        code = main(list(args))
    except SystemExit as exc:   # argparse's own refusals end the program
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lau-platform: error: "), err
    assert fragment in lines[0], err


def test_a_damaged_record_is_bad_input(tmp_path: Path) -> None:
    for name, data in (("text.npz", b"not a zip file at all"), ("cut.npz", None)):
        p = tmp_path / name
        if data is None:   # a real record cut in the middle
            rec = Record("t", 1, {})
            rec.add("x", np.arange(1000.0), "m")
            full = rec.save(tmp_path / "full")[0].read_bytes()
            data = full[: len(full) // 2]
        p.write_bytes(data)
        for command in ("plot", "mat"):
            proc = _cli(command, str(p))
            assert proc.returncode == 2, proc.stderr
            line = _one_line(proc)
            assert "not a lau_platform record" in line and "pickle" not in line
        assert not p.with_suffix(".mat").exists()


# ------------------------------------------------------------------ output checked before a run
def test_out_under_a_file_is_refused_before_the_simulation(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    # a day of simulated time: only a check before the run can answer within the timeout
    for args in (("run", "hold", "--duration", "86400", "--out", str(tmp_path / "file" / "o")),
                 ("demo", "--scale", "9000", "--out", str(tmp_path / "file")),
                 ("run", "hold", "--duration", "86400", "--summary-json",
                  str(tmp_path / "file" / "s.json"), "--out", str(tmp_path / "o"))):
        proc = _cli(*args)
        assert proc.returncode == 2, proc.stderr
        assert "expected a directory" in _one_line(proc)


def test_read_only_output_directory_is_refused(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    argv = [sys.executable, "-m", "lau_platform.cli", "run", "hold", "--duration", "86400",
            "--out", str(ro / "o")]
    if os.geteuid() == 0:
        # root writes through permission bits: a read-only mount in a namespace of its own
        if shutil.which("unshare") is None:
            pytest.skip("root without unshare: no read-only directory to test against")
        argv = ["unshare", "-rm", "sh", "-c", 'mount -t tmpfs -o ro tmpfs "$0" && exec "$@"',
                str(ro), *argv]
    else:
        ro.chmod(0o555)
    proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 2, proc.stderr
    assert "--out: cannot" in _one_line(proc)


#: Largest file the child may write: below the ~20 kB of the record below, above nothing else
#: it writes (the output check's empty probe file).
FILE_LIMIT_BYTES = 10_000


def _limit_file_size() -> None:
    # A full disk, as far as this process can tell: a write beyond the limit fails (EFBIG).
    resource.setrlimit(resource.RLIMIT_FSIZE, (FILE_LIMIT_BYTES, FILE_LIMIT_BYTES))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


def test_full_disk_leaves_no_record_behind(tmp_path: Path) -> None:
    out = tmp_path / "o"

    def run(where: Path, limit: Callable[[], None] | None) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "lau_platform.cli", "run", "constant-pressure", "--duration",
             "0.5", "--out", str(where)], cwd=ROOT, capture_output=True, text=True,
            timeout=300, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
            preexec_fn=limit)

    # first without the limit: the kernels and designs this run needs are then in their
    # caches, so the full disk meets the record (what this test is about), not numba's cache
    warm = run(tmp_path / "warm", None)
    assert warm.returncode == 0, warm.stderr
    proc = run(out, _limit_file_size)
    assert proc.returncode == 1, proc.stderr
    assert "cannot write" in _one_line(proc)
    assert list(out.iterdir()) == []     # no record, no partial file, no temporary file


# ---------------------------------------------------------------- metrics a short run cannot give
def test_a_run_too_short_for_the_steady_state_says_so(tmp_path: Path) -> None:
    proc = _cli("run", "mm-step", "--duration", "0.5", "--out", str(tmp_path),
                "--summary-json", str(tmp_path / "s.json"))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "s.json").read_text())
    assert "ss_error_mean_nm" not in summary["metrics"]   # was -2.47e6 nm: the step itself
    assert "longer --duration" in summary["not_computed"]["ss_error_mean_nm"]
    assert "max_speed_mm_s" in summary["metrics"]
    assert "not computed" in proc.stdout and "ss_error_mean_nm" in proc.stdout


# ------------------------------------------------------------------- telemetry table, discovery
def test_telemetry_table_shows_faults() -> None:
    rows = [
        {"role": "agent", "id": "unit0", "state": "running", "tick": 10, "sim_time_s": 0.001,
         "counters": {"received": 11, "rejected": 0, "deadline_misses": 0},
         "agent": {"ifm_fault": True, "coil_fault": False}, "lost_peers": []},
        {"role": "coordinator", "id": "coord", "state": "running", "tick": 10,
         "sim_time_s": 0.001, "counters": {"received": 4, "rejected": 1, "deadline_misses": 2},
         "units": ["unit0", "unit1", "unit2"],
         "coordinator": {"in_service": [True, False, True]}, "lost_peers": ["agent/unit1"]},
    ]
    head, agent, coord = telemetry_table(rows)
    cols = head.split()
    assert "faults" in cols
    assert "ifm" in agent.split()
    assert "unit1 out" in coord and "agent/unit1" in coord


@pytest.fixture
def hub() -> Iterator[tuple[Any, str]]:
    """A Zenoh peer listening on a fresh unix socket (the endpoint clients connect to)."""
    with tempfile.TemporaryDirectory(prefix="lc", dir="/tmp") as d:
        ep = f"unixsock-stream/{d}/hub.sock"
        zc = ZenohConfig()
        with ZenohSession(zc, endpoints_for(zc, hub=True, listen=[ep])) as session:
            yield session, ep


def test_telemetry_finds_the_one_platform_and_refuses_to_guess_between_two(
        hub: tuple[Any, str]) -> None:
    session, ep = hub
    key = "lau/alpha/proc/sim/sim"
    reply = json.dumps({"role": "sim", "id": "sim", "state": "running", "tick": 3}).encode()

    def answer(query: Any) -> None:
        with query:
            query.reply(f"{key}/telemetry", reply)

    queryable = session.declare_queryable(f"{key}/telemetry", answer)
    tokens = [session.liveliness().declare_token(f"{key}/alive")]
    try:
        proc = _cli("telemetry", "--zenoh-connect", ep, "--timeout", "3")
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.splitlines()[1].split()[:4] == ["sim", "sim", "running", "3"]
        tokens.append(session.liveliness().declare_token("lau/beta/proc/agent/unit0/alive"))
        proc = _cli("telemetry", "--zenoh-connect", ep, "--timeout", "3")
        assert proc.returncode == 2, proc.stderr
        assert "several platforms answer" in _one_line(proc) and "alpha, beta" in proc.stderr
        proc = _cli("telemetry", "--zenoh-connect", ep, "--timeout", "3", "--platform", "beta")
        assert proc.returncode == 1, proc.stderr   # beta's process answers no telemetry
        assert "no process answered lau/beta/**/telemetry" in _one_line(proc)
    finally:
        for t in tokens:
            t.undeclare()
        queryable.undeclare()
