"""Designs kept on disk (lau_platform.design_cache): the same result as computing it, never a
damaged or foreign file, never a failed design; a process with its designs cached does not
import scipy's signal and optimize packages."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from lau_platform import design_cache
from lau_platform.errors import DesignError
from lau_platform.frequency_split import design_split
from lau_platform.lqr import design_lqr
from lau_platform.params import LqrConfig
from tests.conftest import ROOT

WEIGHTS = LqrConfig(q_pos=0.5, q_vel=5.0, q_int=500.0, r=1e15)     # (4.71)-(4.72)


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """An empty design cache of its own."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv(design_cache.SWITCH, raising=False)
    design_cache.design_dir.cache_clear()
    where = design_cache.design_dir()
    assert where is not None and where.is_relative_to(tmp_path)
    yield where
    design_cache.design_dir.cache_clear()


def _files(where: Path) -> list[Path]:
    return sorted(where.glob("*.pickle"))


def test_a_kept_design_equals_the_computed_one(cache: Path) -> None:
    fresh = design_lqr.__wrapped__(WEIGHTS, 50.0, 1e-4)      # scipy, no cache
    first = design_lqr(WEIGHTS, 50.0, 1e-4)
    assert len(_files(cache)) == 1
    kept = design_lqr(WEIGHTS, 50.0, 1e-4)                  # read back from the file
    for d in (first, kept):
        assert d.k == fresh.k and d.eig_z == fresh.eig_z
        np.testing.assert_array_equal(d.ad, fresh.ad)
    other = design_lqr(WEIGHTS, 80.0, 1e-4)                 # other arguments: another file
    assert len(_files(cache)) == 2 and other.k != fresh.k


def test_a_damaged_or_foreign_file_is_computed_again(cache: Path) -> None:
    want = design_split.__wrapped__(3, 3.0, 1e-4)
    design_split(3, 3.0, 1e-4)
    (path,) = _files(cache)
    path.write_bytes(b"\x80\x05not a pickle")
    assert design_split(3, 3.0, 1e-4) == want
    # a file that holds another function's result is not taken for this one
    path.write_bytes(pickle.dumps(("lau_platform.lqr.design_lqr", "x")))
    assert design_split(3, 3.0, 1e-4) == want
    assert pickle.loads(path.read_bytes())[1] == want   # replaced


def test_a_failed_design_is_not_kept_and_the_switch_turns_the_cache_off(
        cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for _ in range(2):
        with pytest.raises(DesignError, match="cut-off"):
            design_split(3, 6000.0, 1e-4)
    assert _files(cache) == []
    monkeypatch.setenv(design_cache.SWITCH, "0")
    design_cache.design_dir.cache_clear()
    assert design_split(3, 3.0, 1e-4).b[0] > 0.0
    assert _files(cache) == []


#: Builds the platform's agent and coordinator hosts as their processes do, then prints the
#: scipy packages it has loaded.
_HOSTS = """
import sys
from lau_platform.runtime.units import agent_host, coordinator_host
from lau_platform.system import load_config, system_of
system = system_of(load_config(sys.argv[1], 1))
agent_host(system, 0, system.config.control.default_tuning)
coordinator_host(system)
print(sorted(m for m in sys.modules if m in ("scipy.signal", "scipy.optimize")))
"""


def test_a_process_with_its_designs_kept_does_not_import_scipy_signal(tmp_path: Path) -> None:
    # the kernels' cache stays where this process has it (NUMBA_CACHE_DIR, inherited)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "XDG_CACHE_HOME": str(tmp_path)}
    env.pop(design_cache.SWITCH, None)
    config = str(ROOT / "config" / "npps100_6d.toml")
    runs = [subprocess.run([sys.executable, "-c", _HOSTS, config], cwd=ROOT, env=env,
                           capture_output=True, text=True, timeout=600) for _ in range(2)]
    assert all(r.returncode == 0 for r in runs), [r.stderr[-2000:] for r in runs]
    assert runs[0].stdout.strip() == "['scipy.optimize', 'scipy.signal']"   # computed
    assert runs[1].stdout.strip() == "[]"                                   # kept


def test_arguments_that_cannot_name_a_file_are_computed_every_time(cache: Path) -> None:
    calls: list[int] = []

    @design_cache.cached
    def design(gain: object) -> int:
        calls.append(1)
        return 7

    lock = threading.Lock()          # not picklable
    assert design(lock) == 7 and design(lock) == 7
    assert len(calls) == 2 and _files(cache) == []
    assert design(3) == 7 and design(3) == 7          # picklable: computed once, then kept
    assert len(calls) == 3 and len(_files(cache)) == 1
