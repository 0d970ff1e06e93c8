"""``lau-platform demo`` (lau_platform.demo)."""

from __future__ import annotations

import json
from pathlib import Path

from lau_platform.cli import main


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
