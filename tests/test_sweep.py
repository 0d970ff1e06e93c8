"""``lau-platform sweep``: overrides validated by the schema, plant-only overrides reach the
plant only, one reproducible row per run in parallel processes, summary and histogram."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lau_platform import cli, sweep
from lau_platform.errors import ConfigError, UsageError
from lau_platform.params import BAR_TO_PA, BenchConfig
from lau_platform.scenarios import RunContext, get
from lau_platform.system import load_config
from tests.conftest import BENCH_TOML, ROOT

#: A payload 10 % heavier than the 0.9164 kg test load (Table 2.1): mass 1.3174 + 0.09164 kg.
HEAVY_KG = 1.40904


def _bench() -> BenchConfig:
    cfg = load_config(str(BENCH_TOML))
    assert isinstance(cfg, BenchConfig)
    return cfg


def test_parse_override_forms() -> None:
    ov = sweep.parse_override("control.improved.allocation.lpf_cutoff_hz=3", False)
    assert (ov.key, ov.text, ov.relative, ov.column) == (
        "control.improved.allocation.lpf_cutoff_hz", "3", False,
        "control.improved.allocation.lpf_cutoff_hz")
    rel = sweep.parse_override("pneumatic.gain_k_1_s2*=0.9", True)
    assert (rel.key, rel.relative, rel.column) == (
        "pneumatic.gain_k_1_s2", True, "plant:pneumatic.gain_k_1_s2")
    for bad in ("plant.mass_kg", "=3", "plant.mass_kg="):
        with pytest.raises(UsageError, match="KEY=VALUE"):
            sweep.parse_override(bad, False)


def test_overrides_are_validated_by_the_schema() -> None:
    cfg = _bench()
    scaled = sweep.apply_overrides(cfg, [sweep.parse_override("pneumatic.gain_k_1_s2*=0.9",
                                                              True)], "--set-plant")
    assert scaled.pneumatic.gain_k_1_s2 == pytest.approx(9001.4 * 0.9, rel=1e-15)
    word = sweep.apply_overrides(cfg, [sweep.parse_override("control.default_tuning=thesis",
                                                            False)], "--set")
    assert word.control.default_tuning == "thesis"
    cases = [("control.improved.allocation.lpf_cutoff_hz=-3",
              "control.improved.allocation.lpf_cutoff_hz: expected a number in (0.01"),
             ("plant.mass_kgg=1", "plant.mass_kgg: expected no such key"),
             ("plant.mass_kg.x=1", "plant.mass_kg: expected a table"),
             ("meta.platform*=2", "meta.platform: expected a numeric key")]
    for arg, fragment in cases:
        with pytest.raises(ConfigError, match="^--set: " + fragment.replace("(", r"\(")):
            sweep.apply_overrides(cfg, [sweep.parse_override(arg, False)], "--set")


def test_bad_override_is_one_line_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    code = cli.main(["sweep", "hold", "--seeds", "2", "--set-plant",
                     "pneumatic.gain_k_1_s2=-1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "--set-plant: pneumatic.gain_k_1_s2: expected" in err[0]


def test_set_plant_changes_the_plant_only() -> None:
    base = _bench()
    ovs = [sweep.parse_override(f"plant.mass_kg={HEAVY_KG}", True),
           sweep.parse_override("control.improved.pi_lead.omega_s_rad_s=90", False)]
    jobs = sweep.plan("hold", base, str(BENCH_TOML), [5, 6], 0.05, ovs, {})
    assert [j.seed for j in jobs] == [5, 6]
    for job in jobs:
        assert job.config.plant.mass_kg == base.plant.mass_kg
        assert job.plant_config.plant.mass_kg == HEAVY_KG
        # --set reaches both
        assert job.config.control.improved.pi_lead.omega_s_rad_s == 90.0
        assert job.plant_config.control.improved.pi_lead.omega_s_rad_s == 90.0
        assert job.config.meta.seed == job.plant_config.meta.seed == job.seed
    # The scenario builds its plant from the plant config and its agent from the config: the
    # plant starts at the holding pressure of the heavier mover, (m g + F_mag) / A, i.e. the
    # nominal one + dm g / A; the record (the controller's view) keeps the configured mass.
    runs = {}
    for name, plant in (("nominal", None), ("heavy", jobs[0].plant_config)):
        ctx = RunContext(config=jobs[0].config, config_path="-", seed=5, duration_s=0.02,
                         plant_config=plant)
        runs[name] = get("hold").run(ctx).record
    dp = runs["heavy"].meta["plant_initial_pressure_bar"] - \
        runs["nominal"].meta["plant_initial_pressure_bar"]
    expected = (HEAVY_KG - base.plant.mass_kg) * base.plant.g_m_s2 / (
        base.plant.area_m2 * BAR_TO_PA)
    # the plant's initial setpoint is a DAC code: within one LSB
    assert abs(dp - expected) <= base.dac.pressure_bar.lsb
    assert runs["heavy"].config["plant"]["mass_kg"] == base.plant.mass_kg


def test_platform_plant_built_from_the_plant_config(monkeypatch: pytest.MonkeyPatch) -> None:
    import lau_platform.scenarios.platform as plat

    built: list[Any] = []
    real = plat.PlatformPlant

    def spy(cfg: Any, **kw: Any) -> Any:
        built.append(cfg)
        return real(cfg, **kw)

    monkeypatch.setattr(plat, "PlatformPlant", spy)
    cfg = load_config(str(ROOT / "config" / "npps100_6d.toml"))
    plant = sweep.apply_overrides(cfg, [sweep.parse_override("payload.mass_kg*=1.1", True)],
                                  "--set-plant")
    ctx = RunContext(config=cfg, config_path="-", seed=1, duration_s=0.002,
                     plant_config=plant)
    get("platform-hold").run(ctx)
    assert built[0].payload.mass_kg == plant.payload.mass_kg != cfg.payload.mass_kg
    assert built[0].units.x0_mm > 0     # the scenario's floating start reaches the plant too


def test_worst_and_statistics() -> None:
    assert sweep.worst_index("ss_error_mean_nm", [1.0, -3.0, 2.0]) == 1
    assert sweep.worst_index("ss_error_p2p_nm", [3.0, 5.0, 4.0]) == 1
    assert sweep.worst_index("step100_measured_nm", [99.0, 103.0, 98.5]) == 1
    assert sweep.worst_index("min_gap_to_stop_mm", [0.3, 0.1, 0.2]) == 1
    assert sweep.worst_index("settling_time_s", [3.0, math.nan, 4.0]) == 1
    vals = [3.0, 5.0, 4.5, math.nan]
    rows = [{"seed": 10 + i, "k": "a", "m": v} for i, v in enumerate(vals)]
    (s,) = sweep.summarise(["seed", "k", "m"], rows, 1)
    finite = np.array(vals[:3])
    assert s["mean"] == pytest.approx(float(np.mean(finite)), rel=1e-15)
    assert s["std"] == pytest.approx(float(np.std(finite)), rel=1e-15)
    assert math.isnan(s["worst"]) and s["worst_seed"] == 13 and s["n"] == 4


def _read(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_sweep_in_parallel_processes_is_reproducible(tmp_path: Path) -> None:
    args = ["sweep", "hold", "--seeds", "2", "--seed0", "7", "--jobs", "2", "--duration",
            "0.05", "--set-plant", "pneumatic.gain_k_1_s2*=0.9", "--set-plant",
            "pneumatic.gain_k_1_s2*=1.1", "--hist", "ss_error_p2p_nm", "--hist",
            "coil_current_mean_ua", "--out", str(tmp_path)]
    proc = subprocess.run([sys.executable, "-m", "lau_platform.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=600,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr
    rows = _read(tmp_path / "hold.csv")
    gains = [9001.4 * 0.9, 9001.4 * 1.1]
    assert [(int(r["seed"]), float(r["plant:pneumatic.gain_k_1_s2"])) for r in rows] == [
        (7, pytest.approx(gains[0])), (8, pytest.approx(gains[0])),
        (7, pytest.approx(gains[1])), (8, pytest.approx(gains[1]))]
    # Same config and seed, run here in this process: the same row, to the last bit.
    ovs = [sweep.parse_override(a, True) for a in ("pneumatic.gain_k_1_s2*=0.9",
                                                   "pneumatic.gain_k_1_s2*=1.1")]
    jobs = sweep.plan("hold", _bench(), str(BENCH_TOML), [7, 8], 0.05, ovs, {})
    for row, (metrics, _) in zip(rows, sweep.run_jobs(jobs, 1), strict=True):
        assert {k: float(row[k]) for k in metrics} == metrics
    assert "ss_error_p2p_nm" in rows[0] and "coil_current_mean_ua" in rows[0]
    summary = _read(tmp_path / "hold_summary.csv")
    p2p = [s for s in summary if s["metric"] == "ss_error_p2p_nm"]
    assert len(p2p) == 2 and all(s["n"] == "2" for s in p2p)
    first = [float(r["ss_error_p2p_nm"]) for r in rows[:2]]
    assert float(p2p[0]["worst"]) == max(first)
    assert float(p2p[0]["mean"]) == pytest.approx(sum(first) / 2, rel=1e-12)
    assert (tmp_path / "hold_hist.png").stat().st_size > 1000
    assert "ss_error_p2p_nm" in proc.stdout and "worst" in proc.stdout
