"""Where numba caches the kernels: a directory per state of the sources, so that a kernel
calling another module's kernel never runs stale code after that module changed."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from lau_platform import kernel_cache_dir

ROOT = Path(__file__).resolve().parent.parent


def _tree(root: Path) -> Path:
    for pkg in ("lau_platform", "agents", "sim"):
        (root / pkg).mkdir(parents=True)
        (root / pkg / "mod.py").write_text("x = 1\n")
    return root / "sim" / "mod.py"


def test_the_cache_directory_follows_every_source_file(tmp_path: Path) -> None:
    src = _tree(tmp_path / "src")
    base = tmp_path / "cache"
    first = kernel_cache_dir(tmp_path / "src", base)
    assert first.parent == base / "lau_platform" / "numba"
    assert kernel_cache_dir(tmp_path / "src", base) == first          # same sources
    st = src.stat()
    os.utime(src, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))    # one file touched
    assert kernel_cache_dir(tmp_path / "src", base) != first
    other = _tree(tmp_path / "other")                                  # another checkout
    os.utime(other, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert kernel_cache_dir(tmp_path / "other", base) != kernel_cache_dir(tmp_path / "src", base)


def test_importing_the_package_sets_numbas_cache_unless_it_is_set(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(XDG_CACHE_HOME=str(tmp_path), PYTHONPATH=str(ROOT))
    code = "import os, lau_platform; print(os.environ['NUMBA_CACHE_DIR'])"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True, timeout=120).stdout.strip()
    assert Path(out).parent == tmp_path / "lau_platform" / "numba" and Path(out).is_dir()
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "mine")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True, timeout=120).stdout.strip()
    assert out == str(tmp_path / "mine")
