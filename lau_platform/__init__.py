"""lau_platform: control, allocation, simulation and runtime for LAU nanopositioning stages.

The model, parameters and controller design follow the master's thesis "Control of an
Over-Actuated Nanopositioning System by means of Control Allocation" (R. A. Seminario
Reategui, TU Ilmenau); equation numbers in docstrings refer to it.

Importing the package chooses where numba caches the compiled kernels (:func:`_kernel_cache`).
"""

import hashlib
import os
import sys
from pathlib import Path

__version__ = "0.1.0"

#: The packages whose kernels call one another (their sources stamp the cache).
_KERNEL_PACKAGES = ("lau_platform", "agents", "sim")


def source_stamp(root: Path) -> str:
    """A digest of the stamps (path, modification time, size) of every source file of
    :data:`_KERNEL_PACKAGES` under ``root``: it names the caches of compiled kernels and of
    designs (:mod:`lau_platform.design_cache`), so a change of any source starts fresh ones."""
    stamp = hashlib.sha256()
    for pkg in _KERNEL_PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            st = path.stat()
            stamp.update(f"{path}\0{st.st_mtime_ns}\0{st.st_size}\n".encode())
    return stamp.hexdigest()[:16]


def cache_base() -> Path:
    """``$XDG_CACHE_HOME``, else ``~/.cache``."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")


def kernel_cache_dir(root: Path, base: Path) -> Path:
    """``base/lau_platform/numba/<key>``, the key :func:`source_stamp` of ``root``."""
    return base / "lau_platform" / "numba" / source_stamp(root)


def _kernel_cache() -> None:
    """Put numba's cache of the compiled kernels in :func:`kernel_cache_dir` of this checkout,
    under ``$XDG_CACHE_HOME`` (``~/.cache``).

    numba checks a cached kernel against its own source file only, and keeps the module
    constants it was compiled with: a kernel that calls another module's kernel or reads its
    layout constants (the agent's tick, the compiled loop) would otherwise run stale code
    after that module changed. Left alone if ``NUMBA_CACHE_DIR`` is set, if numba is already
    imported (it has read its configuration), or if the directory cannot be made (numba's own
    default then: ``__pycache__`` beside the sources).
    """
    if "NUMBA_CACHE_DIR" in os.environ or "numba" in sys.modules:
        return
    where = kernel_cache_dir(Path(__file__).resolve().parent.parent, cache_base())
    try:
        where.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    os.environ["NUMBA_CACHE_DIR"] = str(where)


_kernel_cache()
