"""The system a config describes (lau_platform.system)."""

from __future__ import annotations

import dataclasses

import pytest

from lau_platform.errors import ConfigError
from lau_platform.platform_params import PlatformConfig
from lau_platform.system import system_of


def test_coordinator_rate_must_divide_the_sample_time(cfg3: PlatformConfig) -> None:
    assert system_of(cfg3).ratio == 10
    bad = dataclasses.replace(cfg3, coordinator=dataclasses.replace(cfg3.coordinator,
                                                                    rate_hz=3000.0))
    with pytest.raises(ConfigError, match=r"coordinator\.rate_hz: expected a rate whose period"):
        system_of(bad)
