"""Record files are bit-reproducible: same signals and metadata -> same bytes (npz and mat)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from lau_platform.records import Record, load_record


def _record() -> Record:
    rec = Record("t", 7, {"meta": {"seed": 7}})
    rec.add("t_s", np.arange(50) * 1e-4, "s")
    rec.add("x_nm", np.sin(np.arange(50) * 0.1) * 1e6, "nm")
    rec.meta["transport"] = {"kind": "inprocess"}
    return rec


def test_identical_records_give_identical_files_whatever_the_clock(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # scipy writes time.asctime() into the MAT header; two different "clocks" must not matter.
    stamps = iter(["Mon Jan  1 00:00:00 2024", "Tue Feb  2 11:11:11 2025"])
    monkeypatch.setattr(time, "asctime", lambda *a: next(stamps))
    a = _record().save(tmp_path / "a" / "rec")
    b = _record().save(tmp_path / "b" / "rec")
    assert [p.suffix for p in a] == [".npz", ".mat"]
    for pa, pb in zip(a, b, strict=True):
        assert pa.read_bytes() == pb.read_bytes(), pa.name
    raw = a[1].read_bytes()
    assert raw.startswith(b"MATLAB 5.0 MAT-file")   # what MATLAB checks to open the file
    assert b"2024" not in raw[:128] and b"2025" not in raw[:128]


def test_mat_and_npz_hold_the_same_signals(tmp_path: Path) -> None:
    rec = _record()
    npz, mat = rec.save(tmp_path / "rec")
    m = scipy.io.loadmat(mat)
    back = load_record(npz)
    for name, values in rec.signals.items():
        np.testing.assert_array_equal(m[name].ravel(), values)
        np.testing.assert_array_equal(back[name], values)
    assert back.units == rec.units
