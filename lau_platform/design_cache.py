"""Control designs computed once per source state and kept on disk beside the compiled kernels.

A design (the LQR of (4.69)-(4.73), the PI-lead of (4.81)-(4.87), the frequency split (3.39),
the ZOH pneumatic model (3.52)-(3.54) and the KF compensation's gain (3.43)-(3.57)) is a pure
function of its parameters that returns a few numbers, but it calls scipy (signal, linalg,
optimize), whose import costs about 0.9 s of every process's start: each agent and the
coordinator of a launched platform pays it, and so does every run of the CLI
(docs/performance.md). :func:`cached` keeps each result in a file named by a digest of the
function and its arguments, under ``$XDG_CACHE_HOME/lau_platform/designs/<key>``, where the
key is the digest of every source file's stamp that also names the kernels' cache
(:func:`lau_platform.kernel_cache_dir`): any change of the sources starts a fresh cache, so a
result never outlives the code that computed it. The design modules import scipy inside the
design functions, so a process whose designs are all cached never imports it.

A design that fails (:class:`~lau_platform.errors.DesignError`) is not kept. A file that cannot
be read or does not hold a result of the function is computed again and replaced; files are
written atomically (a temporary file renamed), so processes that start together may compute
the same design, but none reads half a file. The files are pickles in the user's own cache
directory, trusted as numba's cache files beside them are. ``LAU_PLATFORM_DESIGN_CACHE=0``
turns the cache off (every design computed).
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, ParamSpec, TypeVar

from lau_platform import cache_base, source_stamp

P = ParamSpec("P")
R = TypeVar("R")

#: Environment variable: ``0`` turns the cache off.
SWITCH = "LAU_PLATFORM_DESIGN_CACHE"


@functools.cache
def design_dir() -> Path | None:
    """Where this checkout's designs are kept (module doc); None if the cache is off or the
    directory cannot be made."""
    if os.environ.get(SWITCH, "1") == "0":
        return None
    where = cache_base() / "lau_platform" / "designs" / source_stamp(
        Path(__file__).resolve().parent.parent)
    try:
        where.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    return where


def cached(fn: Callable[P, R]) -> Callable[P, R]:
    """``fn`` (a pure design function) with its results kept on disk (module doc)."""
    name = f"{fn.__module__}.{fn.__qualname__}"

    @functools.wraps(fn)
    def design(*args: P.args, **kwargs: P.kwargs) -> R:
        where = design_dir()
        if where is None:
            return fn(*args, **kwargs)
        try:
            key = pickle.dumps((name, args, sorted(kwargs.items())), 5)
        except (pickle.PicklingError, TypeError, AttributeError):
            return fn(*args, **kwargs)      # arguments that cannot name a file: not kept
        digest = hashlib.sha256(key)
        path = where / f"{name}-{digest.hexdigest()[:32]}.pickle"
        kept = _load(path, name)
        if kept is not None:
            return kept[1]
        result = fn(*args, **kwargs)
        _store(path, name, result)
        return result

    return design


def _load(path: Path, name: str) -> tuple[str, Any] | None:
    """``(name, result)`` from ``path``, or None if it is missing, unreadable or another's."""
    try:
        kept = pickle.loads(path.read_bytes())
    except FileNotFoundError:
        return None
    except Exception:
        return None
    if not (isinstance(kept, tuple) and len(kept) == 2 and kept[0] == name):
        return None
    return kept


def _store(path: Path, name: str, result: Any) -> None:
    """Write ``(name, result)`` to ``path`` atomically; a cache that cannot be written is
    skipped (the design is computed again next time)."""
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".design-")
    except OSError:
        return
    try:
        with os.fdopen(fd, "wb") as f:
            pickle.dump((name, result), f, protocol=5)
        os.replace(tmp, path)
    except OSError:
        Path(tmp).unlink(missing_ok=True)
