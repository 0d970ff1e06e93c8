"""Platform config (lau_platform.platform_params): files, per-unit spread, validation."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from lau_platform.config import read_toml
from lau_platform.errors import ConfigError
from lau_platform.platform_params import PlatformConfig, unit_spread
from lau_platform.system import load_config
from tests.conftest import PLATFORM4_TOML, PLATFORM_TOML, ROOT


def test_configs_load_and_n_is_not_hard_coded(cfg3: PlatformConfig) -> None:
    cfg4 = load_config(str(PLATFORM4_TOML))
    assert isinstance(cfg3, PlatformConfig) and isinstance(cfg4, PlatformConfig)
    assert cfg3.n_units == 3 and cfg4.n_units == 4
    # 120 deg spacing on 0.12 m
    ang = np.degrees(np.arctan2(cfg3.units.y_m, cfg3.units.x_m)) % 360
    np.testing.assert_allclose(np.sort(ang), [90, 210, 330], atol=1e-5)
    np.testing.assert_allclose(np.hypot(cfg3.units.x_m, cfg3.units.y_m), 0.12, rtol=1e-7)
    unit = cfg3.unit_bench_config(0)
    assert unit.plant.mass_kg == 0.401 and unit.pneumatic == cfg3.pneumatic


def test_unit_spread_is_seeded_and_differs_between_units(cfg3: PlatformConfig) -> None:
    s0, s1 = unit_spread(cfg3, 0), unit_spread(cfg3, 1)
    assert s0 == unit_spread(cfg3, 0)
    assert s0 != s1
    other = dataclasses.replace(cfg3, meta=dataclasses.replace(cfg3.meta, seed=1))
    assert unit_spread(other, 0) != s0
    assert all(abs(s0[k] - 1) <= 3 * 0.05 for k in ("mass", "area", "c_damp", "k_motor"))


def test_config_rejects_collinear_units_and_mismatched_lists(tmp_path: Path) -> None:
    text = PLATFORM_TOML.read_text()
    (tmp_path / "thesis_bench.toml").write_text((ROOT / "config" / "thesis_bench.toml").read_text())
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("y_m = [0.12, -0.06, -0.06]", "y_m = [0.0, 0.0, 0.0]"))
    with pytest.raises(ConfigError, match=r"units\.x_m: expected attachment points not all"):
        load_config(str(bad))
    # beams on the line y = 0.03 m: no tilt about it can be measured
    bad.write_text(text.replace("beam_y_m = [0.03, 0.03, -0.06]", "beam_y_m = [0.03, 0.03, 0.03]"))
    with pytest.raises(ConfigError, match=r"beam_x_m: expected beams not on one line"):
        load_config(str(bad))
    bad.write_text(text.replace("in_service = [true, true, true]", "in_service = [true, true]"))
    with pytest.raises(ConfigError, match=r"units\.in_service: expected a list of 3"):
        load_config(str(bad))
    bad.write_text(text.replace("speed_share_z = 0.5", "speed_share_z = 0.9"))
    with pytest.raises(ConfigError, match="speed shares"):
        load_config(str(bad))
    assert "platform" in read_toml(PLATFORM_TOML)


def test_platform_refers_to_the_bench_and_validates_overrides(tmp_path: Path) -> None:
    bench = ROOT / "config" / "thesis_bench.toml"
    cfg3 = load_config(str(PLATFORM_TOML))
    bench_cfg = load_config(str(bench))
    # every per-unit table except the overridden mass is the bench's own
    assert cfg3.magnetic == bench_cfg.magnetic and cfg3.control == bench_cfg.control
    assert cfg3.pressure_disturbance == bench_cfg.pressure_disturbance
    assert cfg3.plant.mass_kg == 0.401 and bench_cfg.plant.mass_kg == 1.3174
    assert cfg3.plant.area_m2 == bench_cfg.plant.area_m2
    (tmp_path / "thesis_bench.toml").write_text(bench.read_text())
    text = PLATFORM_TOML.read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("mass_kg = 0.401 ", "mass_kg = -1.0 "))
    with pytest.raises(ConfigError, match=r"units\.overrides\.plant\.mass_kg: expected a number"):
        load_config(str(bad))
    bad.write_text(text.replace("mass_kg = 0.401 ", "mas_kg = 0.401 "))
    with pytest.raises(ConfigError, match=r"units\.overrides\.plant\.mas_kg: expected no such"):
        load_config(str(bad))
    bad.write_text(text + "\n[contact]\nlimiter_mm = 9.0\n")
    with pytest.raises(ConfigError, match=r"contact: expected no such table in a platform"):
        load_config(str(bad))
    bad.write_text(text.replace('bench_config = "thesis_bench.toml"', 'bench_config = "nope.toml"'))
    with pytest.raises(ConfigError, match="an existing TOML file"):
        load_config(str(bad))
