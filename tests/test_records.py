"""Record files are bit-reproducible (same signals and metadata -> same bytes, npz and mat),
the MATLAB copy written later from the npz is the one written with the run, files are
written atomically, and anything else is refused in one line."""

from __future__ import annotations

import errno
import os
import stat
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from lau_platform import records
from lau_platform.errors import RecordError, UsageError
from lau_platform.records import Record, check_output_dir, load_record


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
    a = _record().save(tmp_path / "a" / "rec", mat=True)
    b = _record().save(tmp_path / "b" / "rec", mat=True)
    assert [p.suffix for p in a] == [".npz", ".mat"]
    for pa, pb in zip(a, b, strict=True):
        assert pa.read_bytes() == pb.read_bytes(), pa.name
    raw = a[1].read_bytes()
    assert raw.startswith(b"MATLAB 5.0 MAT-file")   # what MATLAB checks to open the file
    assert b"2024" not in raw[:128] and b"2025" not in raw[:128]


def test_mat_and_npz_hold_the_same_signals(tmp_path: Path) -> None:
    rec = _record()
    npz, mat = rec.save(tmp_path / "rec", mat=True)
    m = scipy.io.loadmat(mat)
    back = load_record(npz)
    for name, values in rec.signals.items():
        np.testing.assert_array_equal(m[name].ravel(), values)
        np.testing.assert_array_equal(back[name], values)
    assert back.units == rec.units


def test_a_record_is_one_file_unless_the_matlab_copy_is_asked_for(tmp_path: Path) -> None:
    paths = _record().save(tmp_path / "rec")
    assert paths == [tmp_path / "rec.npz"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec.npz"]


def test_the_matlab_copy_made_later_is_the_one_made_with_the_run(tmp_path: Path) -> None:
    rec = _record()
    rec.add("n_late", np.array([0, 3, 1], dtype=np.int64), "1")   # dtype and order kept
    npz, mat = rec.save(tmp_path / "with" / "rec", mat=True)
    (tmp_path / "later").mkdir()
    later_npz = tmp_path / "later" / "rec.npz"
    later_npz.write_bytes(npz.read_bytes())
    later = records.write_mat(later_npz)
    assert later == tmp_path / "later" / "rec.mat"
    assert later.read_bytes() == mat.read_bytes()
    m = scipy.io.loadmat(later)
    np.testing.assert_array_equal(m["x_nm"].ravel(), np.sin(np.arange(50) * 0.1) * 1e6)
    assert m["n_late"].dtype == np.int64
    assert str(m["units"]["x_nm"][0, 0][0]) == "nm"


def test_a_failed_write_leaves_the_previous_record_and_no_temporary_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    old = _record().save(tmp_path / "rec", mat=True)
    before = [p.read_bytes() for p in old]
    calls = []

    def full_disk(path: Path, data: bytes) -> Path:
        calls.append(path)
        if len(calls) == 2:       # the .mat, after the .npz was written in full
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return real(path, data)

    real = records._write_temp
    monkeypatch.setattr(records, "_write_temp", full_disk)
    new = _record()
    new.add("y_nm", np.ones(50), "nm")
    with pytest.raises(RecordError, match="No space left on device"):
        new.save(tmp_path / "rec", mat=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec.mat", "rec.npz"]
    assert [p.read_bytes() for p in old] == before
    assert "y_nm" not in load_record(old[0]).signals


def test_a_file_in_the_way_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    with pytest.raises(RecordError, match=r"^cannot write .*f"):
        _record().save(tmp_path / "f" / "rec")
    with pytest.raises(UsageError, match=r"^--out: expected a directory"):
        check_output_dir(tmp_path / "f")


def test_files_get_the_usual_permissions(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        paths = _record().save(tmp_path / "rec", mat=True)
    finally:
        os.umask(old)
    assert [stat.S_IMODE(p.stat().st_mode) for p in paths] == [0o644, 0o644]


def test_damaged_or_foreign_files_are_refused_in_words(tmp_path: Path) -> None:
    text, objs, nometa = tmp_path / "a.npz", tmp_path / "b.npz", tmp_path / "c.npz"
    text.write_text("hello")
    np.savez(objs, __meta__=np.array("{}"), x=np.array([{"a": 1}], dtype=object))
    np.savez(nometa, x=np.arange(3))
    for p, why in ((text, "not a complete .npz archive"), (objs, "holds Python objects"),
                   (nometa, "no __meta__"), (tmp_path / "missing.npz", "no such record")):
        with pytest.raises(RecordError) as info:
            load_record(p)
        msg = str(info.value)
        assert why in msg and "pickle" not in msg and "\n" not in msg
