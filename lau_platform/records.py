"""Self-describing run records: every signal with its unit, plus config, seed and version.

A record is written as ``<name>.npz`` (numpy; one array per signal plus a ``__meta__`` JSON
string) and, alongside, ``<name>.mat`` (MATLAB v5, via scipy) so that a lab can open it without
this package. Both files hold the same signals; units and metadata are in ``__meta__`` (npz)
and in the ``meta_json`` / ``units`` variables (mat).
"""

from __future__ import annotations

import io
import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.io

from lau_platform import __version__
from lau_platform.errors import RecordError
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

    def save(self, path_stem: str | Path, *, mat: bool = True) -> list[Path]:
        """Write ``<stem>.npz`` (and ``<stem>.mat``); returns the paths written."""
        stem = Path(path_stem)
        stem.parent.mkdir(parents=True, exist_ok=True)
        meta_json = json.dumps(self.metadata(), default=_json_default)
        out = [stem.with_suffix(".npz")]
        try:
            # allow_pickle (the default) named, so that no signal name can be read as it
            np.savez_compressed(out[0], allow_pickle=True, __meta__=np.array(meta_json),
                                **self.signals)
            if mat:
                out.append(stem.with_suffix(".mat"))
                out[1].write_bytes(_mat_bytes(
                    {**self.signals, "meta_json": meta_json,
                     "units": {k: v for k, v in self.units.items()}}))
        except OSError as exc:
            raise RecordError(f"cannot write record {stem}: {exc}") from exc
        return out


#: Fixed descriptive text of the 128-byte MAT v5 header (116 bytes, space-padded as MATLAB
#: writes it). scipy puts ``time.asctime()`` there, which made identical runs differ.
MAT_HEADER_TEXT = f"MATLAB 5.0 MAT-file, Platform: lau_platform {__version__}".encode("ascii")
_MAT_TEXT_BYTES = 116


def _mat_bytes(variables: Mapping[str, Any]) -> bytes:
    """MATLAB v5 file contents, bit-reproducible: scipy's bytes with a fixed header text.

    The rest of scipy's output is deterministic (variables in dict order, zlib compression),
    so only the description field (bytes 0-115) is replaced; the version and endian fields
    (bytes 124-127) and the subsystem offset (116-123) stay as scipy wrote them.
    """
    buf = io.BytesIO()
    scipy.io.savemat(buf, dict(variables), do_compression=True)
    data = bytearray(buf.getvalue())
    data[:_MAT_TEXT_BYTES] = MAT_HEADER_TEXT.ljust(_MAT_TEXT_BYTES, b" ")
    return bytes(data)


def load_record(path: str | Path) -> Record:
    """Read a record written by :meth:`Record.save` (the ``.npz`` file)."""
    p = Path(path)
    if p.suffix != ".npz":
        p = p.with_suffix(".npz")
    try:
        with np.load(p, allow_pickle=False) as data:
            meta = json.loads(str(data["__meta__"]))
            signals = {k: data[k] for k in data.files if k != "__meta__"}
    except (OSError, KeyError, ValueError) as exc:
        raise RecordError(f"{p}: not a lau_platform record ({exc})") from exc
    rec = Record(scenario=meta.pop("scenario"), seed=meta.pop("seed"), config=meta.pop("config"))
    rec.units = meta.pop("units")
    meta.pop("package", None)
    meta.pop("version", None)
    rec.signals = signals
    rec.meta = meta
    return rec


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
