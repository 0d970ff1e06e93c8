"""Loading and validating TOML configuration into frozen parameter dataclasses.

The schema *is* the dataclasses in :mod:`lau_platform.params`: each field declares its type
and, through :func:`quantity`, its unit and allowed range. Validation happens once, here, and
produces one-line errors of the form::

    config/thesis_bench.toml: plant.mass_kg: expected a number in [0.01, 100] kg, got -1.0

Unknown keys, missing keys, wrong types and out-of-range values are all reported this way
(:class:`~lau_platform.errors.ConfigError`); the CLI turns them into exit code 2.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import Field, field, fields, is_dataclass
from pathlib import Path
from typing import Any, TypeVar

from lau_platform.errors import ConfigError

T = TypeVar("T")


def quantity(
    unit: str,
    lo: float | None = None,
    hi: float | None = None,
    doc: str = "",
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    default: Any = dataclasses.MISSING,
) -> Any:
    """Declare a numeric config field with its unit and allowed range ``[lo, hi]``.

    ``lo_open``/``hi_open`` make the bound strict (e.g. a mass must be > 0).
    """
    meta = {"unit": unit, "lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "doc": doc}
    if default is dataclasses.MISSING:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


def choice(*options: str, doc: str = "", default: Any = dataclasses.MISSING) -> Any:
    """Declare a string config field that must be one of ``options``."""
    meta = {"choices": tuple(options), "doc": doc}
    if default is dataclasses.MISSING:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


@typing.dataclass_transform(frozen_default=True, field_specifiers=(field, quantity, choice))
def config_dataclass(cls: type[T]) -> type[T]:
    """``@dataclass(frozen=True)`` for config schema classes.

    Declared as a dataclass transform so that type checkers read :func:`quantity` and
    :func:`choice` as field specifiers (a field has a default only if ``default=`` is given).
    """
    return dataclasses.dataclass(frozen=True)(cls)


def describe_range(meta: Mapping[str, Any]) -> str:
    """Human-readable allowed range of a field, e.g. ``a number in (0, 100] kg``."""
    lo, hi = meta.get("lo"), meta.get("hi")
    unit = meta.get("unit", "")
    left = "(" if meta.get("lo_open") else "["
    right = ")" if meta.get("hi_open") else "]"
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    text = "a number" if lo is None and hi is None else f"a number in {left}{lo_s}, {hi_s}{right}"
    return f"{text} {unit}".rstrip()


def _type_name(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    return getattr(tp, "__name__", str(tp))


def check_range(key: str, value: float, meta: Mapping[str, Any], source: str | None) -> None:
    lo, hi = meta.get("lo"), meta.get("hi")
    bad = False
    if not math.isfinite(value):
        bad = True
    if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
        bad = True
    if hi is not None and (value > hi or (meta.get("hi_open") and value == hi)):
        bad = True
    if bad:
        raise ConfigError(key, describe_range(meta), value, source)


def _convert(key: str, tp: Any, meta: Mapping[str, Any], raw: Any, source: str | None) -> Any:
    origin = typing.get_origin(tp)
    if isinstance(tp, type) and is_dataclass(tp):
        if not isinstance(raw, Mapping):
            raise ConfigError(key, f"a table [{key}]", raw, source)
        return build(tp, raw, prefix=key, source=source)
    if origin in (tuple, list):
        args = typing.get_args(tp)
        elem = args[0] if args else float
        if not isinstance(raw, list):
            raise ConfigError(key, f"a list of {_type_name(elem).removeprefix('a ')}s", raw, source)
        n_exp = meta.get("length")
        if n_exp is not None and len(raw) != n_exp:
            raise ConfigError(key, f"a list of {n_exp} values", raw, source)
        out = [_convert(f"{key}[{i}]", elem, meta, v, source) for i, v in enumerate(raw)]
        return tuple(out)
    if origin in (typing.Union, types.UnionType):
        members = [a for a in typing.get_args(tp) if a is not type(None)]
        if raw is None:
            return None
        return _convert(key, members[0], meta, raw, source)
    if tp is bool:
        if not isinstance(raw, bool):
            raise ConfigError(key, "true or false", raw, source)
        return raw
    if tp is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ConfigError(key, "an integer" + _unit_suffix(meta), raw, source)
        check_range(key, float(raw), meta, source)
        return raw
    if tp is float:
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise ConfigError(key, describe_range(meta), raw, source)
        value = float(raw)
        check_range(key, value, meta, source)
        return value
    if tp is str:
        if not isinstance(raw, str):
            raise ConfigError(key, "a string", raw, source)
        options = meta.get("choices")
        if options and raw not in options:
            raise ConfigError(key, "one of " + ", ".join(repr(o) for o in options), raw, source)
        return raw
    raise TypeError(f"unsupported config field type {tp!r} for {key}")  # schema bug, not input


def _unit_suffix(meta: Mapping[str, Any]) -> str:
    if meta.get("lo") is None and meta.get("hi") is None:
        return ""
    return " " + describe_range(meta).removeprefix("a number ")


def build(cls: type[T], data: Mapping[str, Any], prefix: str = "", source: str | None = None) -> T:
    """Build dataclass ``cls`` from a mapping, validating every key (see module doc)."""
    hints = typing.get_type_hints(cls)
    known: dict[str, Field[Any]] = {f.name: f for f in fields(cls) if f.init}  # type: ignore[arg-type]
    for name in data:
        if name not in known:
            dotted = f"{prefix}.{name}" if prefix else name
            allowed = ", ".join(sorted(known))
            raise ConfigError(dotted, f"no such key (allowed here: {allowed})", data[name], source)
    kwargs: dict[str, Any] = {}
    for name, f in known.items():
        dotted = f"{prefix}.{name}" if prefix else name
        if name not in data:
            if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
                continue
            tp = hints[name]
            what = (
                f"a table [{dotted}]"
                if is_dataclass(tp)
                else describe_range(f.metadata)
                if f.metadata.get("unit") is not None
                else _type_name(tp)
            )
            raise ConfigError(dotted, f"{what} (key is missing)", "<missing>", source)
        kwargs[name] = _convert(dotted, hints[name], f.metadata, data[name], source)
    obj = cls(**kwargs)
    check = getattr(obj, "validate", None)
    if callable(check):
        check(prefix, source)
    return obj


def to_dict(obj: Any) -> Any:
    """Plain-data (TOML/JSON compatible) view of a config dataclass tree."""
    if is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    return obj


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a UTF-8 TOML file; every failure (missing, a directory, unreadable, not UTF-8,
    syntax) becomes a one-line :class:`ConfigError` naming the file, and the line and column
    where the text is wrong."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError as exc:
        raise ConfigError("<file>", "an existing TOML file", str(p)) from exc
    except IsADirectoryError as exc:
        raise ConfigError("<file>", "a TOML file, not a directory", str(p)) from exc
    except OSError as exc:
        raise ConfigError("<file>", "a readable TOML file", f"{p} ({exc.strerror})") from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line, col = _line_col(raw, exc.start)
        raise ConfigError(f"line {line}, column {col}", "UTF-8 text",
                          f"byte 0x{raw[exc.start]:02x}", str(p)) from exc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _toml_error(exc, text, str(p)) from exc


#: Where tomllib puts the position of a syntax error in its message (Python < 3.14 has no
#: ``lineno`` / ``colno`` attributes).
_TOML_POS_RE = re.compile(r"\s*\(at (?:line (\d+), column (\d+)|end of document)\)$")


def _toml_error(exc: tomllib.TOMLDecodeError, text: str, source: str) -> ConfigError:
    """``<file>: line L, column C: expected valid TOML (reason), got '<that line>'``."""
    msg = str(getattr(exc, "msg", exc))
    m = _TOML_POS_RE.search(msg)
    reason = msg[:m.start()] if m else msg
    lines = text.splitlines() or [""]
    lineno = getattr(exc, "lineno", None)
    colno = getattr(exc, "colno", None)
    if lineno is None and m:
        lineno, colno = (int(m.group(1)), int(m.group(2))) if m.group(1) else (
            len(lines), len(lines[-1]) + 1)
    if lineno is None:
        return ConfigError("<file>", f"valid TOML ({reason})", "<text>", source)
    got = lines[lineno - 1].strip() if 0 < lineno <= len(lines) else ""
    return ConfigError(f"line {lineno}, column {colno}", f"valid TOML ({reason})", got, source)


def _line_col(data: bytes, offset: int) -> tuple[int, int]:
    """1-based line and column of byte ``offset``."""
    start = data.rfind(b"\n", 0, offset) + 1
    return data.count(b"\n", 0, offset) + 1, offset - start + 1


def load(cls: type[T], path: str | Path) -> T:
    """Read ``path`` and build ``cls`` from it, reporting errors with the file name."""
    return build(cls, read_toml(path), source=str(path))


def replace_path(obj: T, dotted: str, value: Any) -> T:
    """Return a copy of a frozen dataclass tree with ``dotted`` (e.g. ``meta.seed``) replaced."""
    head, _, rest = dotted.partition(".")
    if not rest:
        return dataclasses.replace(obj, **{head: value})  # type: ignore[type-var]
    return dataclasses.replace(obj, **{head: replace_path(getattr(obj, head), rest, value)})  # type: ignore[type-var]
