"""``lau-platform demo`` (lau_platform.demo)."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

from lau_platform.cli import main
from tests.conftest import ROOT


def test_demo_writes_records_plots_and_summary(tmp_path: Path, capsys) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--scale", "0.08", "--out", str(out)]) == 0
    for name in ("platform-lift", "platform-tilt"):
        assert (out / f"{name}.npz").exists() and not (out / f"{name}.mat").exists()
        for fig in ("pose", "force_split", "allocation_residual"):
            assert (out / f"{name}_{fig}.png").stat().st_size > 1000
    summary = json.loads((out / "demo_summary.json").read_text())
    assert "max_unit_speed_mm_s" in summary["platform-lift"]["metrics"]
    assert "platform-tilt" in capsys.readouterr().out
    assert main(["demo", "--scale", "-1", "--out", str(out)]) == 2


#: Modules the demo needs only after its first tick (plots, the MATLAB copy, progress bars on
#: a terminal, sweeps) or never (the transport, the other QP backends): each costs start-up
#: time (docs/performance.md).
NOT_BEFORE_THE_FIRST_TICK = ("scipy.io", "matplotlib", "tqdm", "zenoh", "qpsolvers", "osqp",
                             "concurrent.futures.process")
#: The demo in a fresh process, stopped at its first plant sample with the modules it has.
_FIRST_TICK = """
import sys
import sim.platform_plant as pp
def first(self, *a, **k):
    print(sorted(sys.modules))
    raise SystemExit(0)
pp.PlatformPlant.step = first
from lau_platform.cli import main
main(["demo", "--no-plot", "--out", sys.argv[1]])
"""


def test_the_first_tick_imports_nothing_it_does_not_need(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-c", _FIRST_TICK, str(tmp_path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    modules = set(ast.literal_eval(proc.stdout.strip().splitlines()[-1]))
    assert "agents.coordinator" in modules and "lau_platform.runtime.compiled" in modules
    assert not modules.intersection(NOT_BEFORE_THE_FIRST_TICK), \
        sorted(modules.intersection(NOT_BEFORE_THE_FIRST_TICK))
