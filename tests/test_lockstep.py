"""The lockstep loop (lau_platform.runtime.lockstep) in one process: determinism."""

from __future__ import annotations

import dataclasses

import numpy as np

from lau_platform.platform_params import PlatformConfig
from tests.platform_cases import floating, run_in_process


def test_same_seed_same_record_bit_for_bit(cfg3: PlatformConfig) -> None:
    cfg = floating(cfg3)
    r1, _, _ = run_in_process(cfg, 0.12)
    r2, _, _ = run_in_process(cfg, 0.12)
    assert r1.signals.keys() == r2.signals.keys()
    for k in r1.signals:
        assert np.array_equal(r1[k], r2[k]), k
    other = dataclasses.replace(cfg, meta=dataclasses.replace(cfg.meta, seed=cfg.meta.seed + 1))
    r3, _, _ = run_in_process(other, 0.12)
    assert not np.array_equal(r1["u0_x_ifm_nm"], r3["u0_x_ifm_nm"])
