"""Self-describing run records: every signal with its unit, plus config, seed and version.

A record is one file, ``<name>.npz`` (numpy, zlib-compressed; one array per signal plus a
``__meta__`` JSON string). Its MATLAB copy ``<name>.mat`` (MATLAB v5, zlib-compressed, via
scipy) is written on request, with the run or afterwards from the ``.npz`` (:func:`write_mat`);
it holds the same signals, bit for bit, with units and metadata in its ``meta_json`` / ``units``
variables. One file, not two, because the copy would double what a run writes: compression has
little left to take (the true and estimated trajectories, most of a record, keep 75-95 % of
their float64 bytes under zlib, their low mantissa bits being noise; lzma or byte shuffling take
about 20 % more), and float32 would lose the nanometres (its step is 0.25 nm at 2.5 mm).
Measured in docs/performance.md, "Record size".

Files are written atomically (:func:`write_atomic`): a failed write (full disk, read-only or
vanished directory) leaves the previous file, or none, never a truncated one. Commands check
their output directory before a run (:func:`check_output_dir`), so a bad ``--out`` costs no
simulation.
"""

from __future__ import annotations

import io
import json
import os
import re
import secrets
import zipfile
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lau_platform import __version__
from lau_platform.errors import RecordError, UsageError
from lau_platform.signals import Schema

_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


@dataclass
class Record:
    """Signals of one run (equal-length 1-D arrays unless noted) with units and metadata."""

    scenario: str
    seed: int
    config: Mapping[str, Any]
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    #: Wall-clock figures of the run (solve times, real-time factor). Reported in the summary
    #: and printed, never written into the record, so that records stay bit-reproducible.
    timing: dict[str, Any] = field(default_factory=dict)

    def add(self, name: str, values: Any, unit: str) -> None:
        """Add signal ``name`` (a MATLAB-safe identifier) with its unit."""
        if not _NAME_RE.match(name):
            raise RecordError(f"signal name must be an identifier, got {name!r}")
        self.signals[name] = np.asarray(values)
        self.units[name] = unit

    def add_columns(self, schema: Schema, rows: np.ndarray, column: int = 0) -> int:
        """Add columns ``column ..`` of ``rows`` (raw values, one row per tick) as the signals
        of ``schema``, each scaled to its unit; returns the next free column."""
        for j, s in enumerate(schema, start=column):
            col = rows[:, j]
            self.add(s.name, col * s.scale if s.scale != 1.0 else col, s.unit)
        return column + len(schema)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[name]
        except KeyError as exc:
            raise RecordError(
                f"record {self.scenario!r} has no signal {name!r}; it has: "
                + ", ".join(sorted(self.signals))
            ) from exc

    def metadata(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            "seed": self.seed,
            "package": "lau_platform",
            "version": __version__,
            "config": self.config,
            "units": self.units,
            **self.meta,
        }

    def save(self, path_stem: str | Path, *, mat: bool = False) -> list[Path]:
        """Write ``<stem>.npz`` (and with ``mat`` its MATLAB copy ``<stem>.mat``), each
        atomically; returns the paths.

        Both files are complete before either replaces an older one; RecordError in one line
        if they cannot be written (nothing is left behind then).
        """
        stem = Path(path_stem)
        meta_json = json.dumps(self.metadata(), default=_json_default)
        npz = io.BytesIO()
        arrays: dict[str, Any] = {"__meta__": np.array(meta_json), **self.signals}
        # allow_pickle (the default) named, so that no signal name can be read as it
        np.savez_compressed(npz, allow_pickle=True, **arrays)
        files = {stem.with_suffix(".npz"): npz.getvalue()}
        if mat:
            files[stem.with_suffix(".mat")] = _mat_bytes(self.signals, meta_json, self.units)
        write_atomic(files)
        return list(files)


#: Fixed descriptive text of the 128-byte MAT v5 header (116 bytes, space-padded as MATLAB
#: writes it). scipy puts ``time.asctime()`` there, which made identical runs differ.
MAT_HEADER_TEXT = f"MATLAB 5.0 MAT-file, Platform: lau_platform {__version__}".encode("ascii")
_MAT_TEXT_BYTES = 116


def _mat_bytes(signals: Mapping[str, np.ndarray], meta_json: str,
               units: Mapping[str, str]) -> bytes:
    """MATLAB v5 file of a record (its signals, then ``meta_json`` and ``units``),
    bit-reproducible: scipy's bytes with a fixed header text.

    The rest of scipy's output is deterministic (variables in dict order, zlib compression),
    so only the description field (bytes 0-115) is replaced; the version and endian fields
    (bytes 124-127) and the subsystem offset (116-123) stay as scipy wrote them.
    """
    # here, not at the top: only the MATLAB copy needs scipy.io (0.03-0.1 s to import)
    import scipy.io

    buf = io.BytesIO()
    scipy.io.savemat(buf, {**signals, "meta_json": meta_json, "units": dict(units)},
                     do_compression=True)
    data = bytearray(buf.getvalue())
    data[:_MAT_TEXT_BYTES] = MAT_HEADER_TEXT.ljust(_MAT_TEXT_BYTES, b" ")
    return bytes(data)


def write_atomic(files: Mapping[Path, bytes]) -> None:
    """Write each ``path: contents`` through a temporary file in the same directory, then
    rename them into place (``os.replace``); RecordError in one line on failure, with every
    temporary file removed. Missing directories are created."""
    temps: dict[Path, Path] = {}
    try:
        for path, data in files.items():
            path.parent.mkdir(parents=True, exist_ok=True)
            temps[path] = _write_temp(path, data)
        for path, tmp in temps.items():
            os.replace(tmp, path)
    except OSError as exc:
        for tmp in temps.values():
            tmp.unlink(missing_ok=True)
        where = exc.filename or ", ".join(str(p) for p in files)
        raise RecordError(f"cannot write {where}: {exc.strerror or exc}") from exc


def _write_temp(path: Path, data: bytes) -> Path:
    """``data`` in a new file beside ``path``, flushed to disk; removed again on failure."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    # O_EXCL: a fresh file, created with the usual permissions (0666 less the umask)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def check_output_dir(directory: str | Path, what: str = "--out") -> Path:
    """Create ``directory`` if needed and check that files can be written in it; a one-line
    UsageError naming ``what`` otherwise (a file in the way, read-only, no permission)."""
    d = Path(directory)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as exc:
        raise UsageError(f"{what}: expected a directory, got {str(d)!r} (it or a parent is "
                         "a file)") from exc
    except OSError as exc:
        raise UsageError(f"{what}: cannot create {str(d)!r}: {exc.strerror}") from exc
    try:
        _write_temp(d / "write-check", b"").unlink()
    except OSError as exc:
        raise UsageError(f"{what}: cannot write in {str(d)!r}: {exc.strerror}") from exc
    return d


def load_record(path: str | Path) -> Record:
    """Read a record written by :meth:`Record.save` (the ``.npz`` file); RecordError in one
    line for anything else."""
    p, meta_json, signals = _read_npz(path)
    try:
        meta = json.loads(meta_json)
        rec = Record(scenario=meta.pop("scenario"), seed=meta.pop("seed"),
                     config=meta.pop("config"))
        rec.units = meta.pop("units")
    except (KeyError, ValueError, TypeError, AttributeError) as exc:
        raise RecordError(f"{p}: not a lau_platform record (damaged __meta__: "
                          f"{type(exc).__name__}: {exc})") from exc
    meta.pop("package", None)
    meta.pop("version", None)
    rec.signals = signals
    rec.meta = meta
    return rec


def write_mat(path: str | Path, out: str | Path | None = None) -> Path:
    """Write the MATLAB copy of the record ``path`` (``.npz``) as ``out`` (default: beside
    it, ``.mat``), atomically; RecordError in one line if ``path`` is not a record
    (:func:`mat_copy`) or ``out`` cannot be written."""
    data = mat_copy(path)
    target = Path(path).with_suffix(".mat") if out is None else Path(out)
    write_atomic({target: data})
    return target


def mat_copy(path: str | Path) -> bytes:
    """The MATLAB v5 copy of the record ``path`` (``.npz``): the same bytes as
    ``Record.save(..., mat=True)`` wrote with that run. RecordError in one line if ``path``
    is not a record."""
    p, meta_json, signals = _read_npz(path)
    try:
        units = json.loads(meta_json)["units"]
    except (KeyError, ValueError, TypeError) as exc:
        raise RecordError(f"{p}: not a lau_platform record (damaged __meta__: "
                          f"{type(exc).__name__}: {exc})") from exc
    return _mat_bytes(signals, meta_json, units)


def _read_npz(path: str | Path) -> tuple[Path, str, dict[str, np.ndarray]]:
    """``(path, __meta__ JSON text, signals in file order)`` of a record file; RecordError in
    one line for anything that is not one."""
    p = Path(path)
    if p.suffix != ".npz":
        p = p.with_suffix(".npz")
    if not p.is_file():
        raise RecordError(f"{p}: no such record file")
    if not zipfile.is_zipfile(p):
        raise RecordError(f"{p}: not a lau_platform record (not a complete .npz archive)")
    try:
        with np.load(p, allow_pickle=False) as data:
            if "__meta__" not in data.files:
                raise RecordError(f"{p}: not a lau_platform record (no __meta__ entry)")
            meta_json = str(data["__meta__"])
            signals = {k: data[k] for k in data.files if k != "__meta__"}
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, zlib.error, EOFError) as exc:
        # numpy refuses object arrays by suggesting allow_pickle: never an option for a record
        detail = ("an entry holds Python objects, not an array" if "allow_pickle" in str(exc)
                  else f"{type(exc).__name__}: {exc}")
        raise RecordError(f"{p}: not a lau_platform record (damaged: {detail})") from exc
    return p, meta_json, signals


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
