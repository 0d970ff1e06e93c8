"""Config validation: each kind of mistake gives one line naming the key, exit code 2."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from lau_platform.config import build, read_toml
from lau_platform.errors import ConfigError
from lau_platform.params import BenchConfig
from lau_platform.platform_params import MAX_UNITS
from lau_platform.system import load_config
from tests.conftest import BENCH_TOML, ROOT


def _mutated(tmp_path: Path, old: str, new: str) -> Path:
    text = BENCH_TOML.read_text()
    assert old in text, f"fixture line {old!r} not in the bench config"
    p = tmp_path / "bad.toml"
    p.write_text(text.replace(old, new, 1))
    return p


def test_bench_config_loads_with_table_2_1_values(bench: BenchConfig) -> None:
    assert bench.plant.mass_kg == 1.3174
    assert bench.plant.area_m2 == 3.1466e-4
    assert bench.plant.c_damp_n_s_m == 27.365
    # 16-bit DACs, section 2.1: 30.51 ubar and 40.58 uA per LSB (printed truncated).
    assert bench.dac.pressure_bar.lsb == pytest.approx(30.51e-6, rel=1e-3)
    assert bench.dac.current_a.lsb == pytest.approx(40.58e-6, rel=1e-3)
    # K_current = 0.91286, eq. (2.19); 1/K_current = 1.0955, eq. (3.59)
    assert bench.current.k_current == pytest.approx(0.91286, rel=1e-5)
    assert 1.0 / bench.current.k_current == pytest.approx(1.0955, rel=1e-4)


@pytest.mark.parametrize(
    ("old", "new", "key", "fragment"),
    [
        ("mass_kg = 1.3174", "mass_kg = 1.3174\nmass_lb = 3.0", "plant.mass_lb", "no such key"),
        ("mass_kg = 1.3174", "", "plant.mass_kg", "missing"),
        ("mass_kg = 1.3174", 'mass_kg = "heavy"', "plant.mass_kg", "a number"),
        ("mass_kg = 1.3174", "mass_kg = -1.0", "plant.mass_kg", "(0.01, 100] kg"),
        ("bits = 16", "bits = 16.5", "dac.pressure_bar.bits", "an integer"),
        ('model = "ou"', 'model = "pink"', "pressure_disturbance.model", "one of 'ou'"),
        ("enabled = true", "enabled = 1", "pressure_disturbance.enabled", "true or false"),
    ],
)
def test_each_kind_of_mistake_names_key_and_range(
    tmp_path: Path, old: str, new: str, key: str, fragment: str
) -> None:
    bad = _mutated(tmp_path, old, new)
    with pytest.raises(ConfigError) as info:
        build(BenchConfig, read_toml(bad), source=str(bad))
    msg = str(info.value)
    assert info.value.key == key
    assert key in msg and fragment in msg
    assert "\n" not in msg


@pytest.mark.parametrize(("ts", "ok"), [("1.0e-5", True), ("1.0e-3", True), ("2.0e-3", False),
                                         ("5.0e-6", False)])
def test_sample_time_range_is_what_the_controllers_are_tested_at(tmp_path: Path, ts: str,
                                                                 ok: bool) -> None:
    cfg = _mutated(tmp_path, "ts_s = 1.0e-4", f"ts_s = {ts}")
    if ok:
        assert build(BenchConfig, read_toml(cfg), source=str(cfg)).simulation.ts_s == float(ts)
    else:
        with pytest.raises(ConfigError, match=r"simulation\.ts_s: .*\[1e-05, 0\.001\] s"):
            build(BenchConfig, read_toml(cfg), source=str(cfg))


UP_X = "up_anchor_x_mm = [0.0, 0.2, 0.374, 5.4, 6.0, 6.345, 7.0, 8.0, 9.0, 10.11, 10.5]"
KM_X = "kmotor_anchor_x_mm = [0.0, 0.2, 6.0, 7.0, 8.5, 10.5]"


@pytest.mark.parametrize(("old", "new", "key", "fragment"), [
    (UP_X, UP_X.replace("10.5]", "10.6]"), "magnetic.up_anchor_x_mm",
     "last anchor at the travel end contact.limiter_mm = 10.5 mm"),
    ("limiter_mm = 10.5 ", "limiter_mm = 10.4 ", "magnetic.up_anchor_x_mm",
     "contact.limiter_mm = 10.4 mm"),
    (KM_X, KM_X.replace("[0.0, 0.2,", "[0.1, 0.2,"), "magnetic.kmotor_anchor_x_mm",
     "first anchor at the travel start 0 mm"),
    (KM_X, KM_X.replace("0.2, 6.0", "0.2, 3.0"), "magnetic.kmotor_anchor_x_mm",
     "positions outside the polynomial band (0.4, 4.5) mm"),
    ("poly_hi_mm = 4.5 ", "poly_hi_mm = 5.3 ", "magnetic.down_anchor_x_mm",
     "positions outside the polynomial band (0.4, 5.3) mm"),
])
def test_magnetic_anchor_structure_is_config_validation(tmp_path: Path, old: str, new: str,
                                                        key: str, fragment: str) -> None:
    bad = _mutated(tmp_path, old, new)
    with pytest.raises(ConfigError) as info:
        build(BenchConfig, read_toml(bad), source=str(bad))
    assert info.value.key == key and fragment in str(info.value), str(info.value)


def test_design_refuses_a_bad_travel_end_in_one_line_with_exit_2(tmp_path: Path) -> None:
    bad = _mutated(tmp_path, UP_X, UP_X.replace("10.5]", "10.6]"))
    proc = subprocess.run([sys.executable, "-m", "lau_platform.cli", "design", "--config",
                           str(bad)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert f"{bad}: magnetic.up_anchor_x_mm: expected a last anchor" in proc.stderr


def test_cross_field_check_dac_range(tmp_path: Path) -> None:
    bad = _mutated(tmp_path, "max_value = 2.0", "max_value = -1.0")
    with pytest.raises(ConfigError, match=r"dac\.pressure_bar\.max_value: expected a number > "):
        build(BenchConfig, read_toml(bad), source=str(bad))


def test_cli_reports_config_error_in_one_line_with_exit_2(tmp_path: Path) -> None:
    bad = _mutated(tmp_path, "ts_s = 1.0e-4", "ts_s = 5.0")
    proc = subprocess.run(
        [sys.executable, "-m", "lau_platform.cli", "run", "constant-pressure", "--config",
         str(bad), "--duration", "0.01", "--out", str(tmp_path / "o")],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "simulation.ts_s" in lines[0] and "[1e-05, 0.001] s" in lines[0]
    assert "Traceback" not in proc.stderr


def test_toml_syntax_error_is_one_line(tmp_path: Path) -> None:
    p = tmp_path / "broken.toml"
    p.write_text("[plant\nmass_kg = 1")
    with pytest.raises(ConfigError, match="valid TOML"):
        read_toml(p)


def test_toml_syntax_error_names_line_and_column_plainly(tmp_path: Path) -> None:
    p = tmp_path / "broken.toml"
    p.write_text("[plant]\nmass_kg 1.0\n")
    with pytest.raises(ConfigError) as info:
        read_toml(p)
    assert str(info.value) == (f"{p}: line 2, column 9: expected valid TOML (Expected '=' "
                               "after a key in a key/value pair), got 'mass_kg 1.0'")


def test_non_utf8_and_directories_are_one_line(tmp_path: Path) -> None:
    p = tmp_path / "latin1.toml"
    p.write_bytes('[meta]\ndescription = "Prüfstand"\n'.encode("latin-1"))
    with pytest.raises(ConfigError, match=r"line 2, column 18: expected UTF-8 text, got 'byte "
                       r"0xfc'"):
        read_toml(p)
    with pytest.raises(ConfigError, match="expected a TOML file, not a directory"):
        read_toml(tmp_path)


PLATFORM_TOML = BENCH_TOML.parent / "npps100_6d.toml"


def _platform(tmp_path: Path, *replacements: tuple[str, str]) -> Path:
    text = PLATFORM_TOML.read_text().replace(
        'bench_config = "thesis_bench.toml"', f'bench_config = "{BENCH_TOML}"')
    for old, new in replacements:
        assert re.search(old, text, flags=re.M), old
        text = re.sub(old, new, text, count=1, flags=re.M)
    p = tmp_path / "platform.toml"
    p.write_text(text)
    return p


def _ring(n: int) -> tuple[tuple[str, str], ...]:
    xs = [round(0.12 * math.sin(2 * math.pi * i / n), 6) for i in range(n)]
    ys = [round(0.12 * math.cos(2 * math.pi * i / n), 6) for i in range(n)]
    return ((r"^x_m = \[.*\]", f"x_m = {xs}"), (r"^y_m = \[.*\]", f"y_m = {ys}"),
            (r"^in_service = \[.*\]", "in_service = [" + ", ".join(["true"] * n) + "]"))


@pytest.mark.parametrize(
    ("replacements", "fragment"),
    [
        (((r'^bench_config = ".*"', 'bench_config = "/tmp"'),),
         "units.bench_config: expected a bench TOML file (relative to this file), got "
         "'/tmp (a directory)'"),
        (((r"^in_service = \[.*\]", "in_service = [false, false, false]"),),
         "units.in_service: expected units in service that can hold z, rx and ry"),
        (((r"^in_service = \[.*\]", "in_service = [true, false, true]"),),
         "units.in_service: expected units in service that can hold z, rx and ry"),
        (((r'^platform = ".*"', 'platform = "lab/npps"'),), "meta.platform: expected 1-32 "
         "characters"),
        (((r'^platform = ".*"', 'platform = "np*s"'),), "meta.platform: expected 1-32"),
        (_ring(MAX_UNITS + 1), f"units.x_m: expected at most {MAX_UNITS} attachment points"),
        (_ring(700), "got '700 points'"),
    ],
)
def test_platform_gaps_are_one_line_with_exit_2(tmp_path: Path, replacements: Any,
                                                fragment: str) -> None:
    cfg = _platform(tmp_path, *replacements)
    # a day of simulated time: only a refusal before the run answers within the timeout
    proc = subprocess.run(
        [sys.executable, "-m", "lau_platform.cli", "run", "platform-hold", "--config", str(cfg),
         "--duration", "86400", "--out", str(tmp_path / "o")],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0], proc.stderr


def test_the_largest_platform_allowed_still_validates(tmp_path: Path) -> None:
    cfg = load_config(str(_platform(tmp_path, *_ring(MAX_UNITS))))
    assert cfg.n_units == MAX_UNITS   # type: ignore[union-attr]


def test_a_non_utf8_platform_file_is_one_line_with_exit_2(tmp_path: Path) -> None:
    p = _platform(tmp_path)
    p.write_bytes(p.read_bytes().replace(b"three LAUs", "drei Hubmodule \u00fcber".encode(
        "latin-1"), 1))
    proc = subprocess.run(
        [sys.executable, "-m", "lau_platform.cli", "run", "platform-hold", "--config", str(p)],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "expected UTF-8 text" in proc.stderr
