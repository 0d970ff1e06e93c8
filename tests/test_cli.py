"""The command line: bad arguments give one line and exit 2; records are reproducible; the
scenario list.
"""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import pytest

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
