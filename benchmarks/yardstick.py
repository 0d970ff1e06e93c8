"""Timing helpers shared by the plant benchmarks: best-of timing and the numpy yardstick."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def per_call(fn: Callable[[], None], n: int, repeats: int = 5) -> float:
    """Seconds per call of the best of ``repeats`` runs of ``fn``, which makes ``n`` calls."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def numpy_matvec_s(n: int) -> float:
    """Seconds per bare numpy 2x2 mat-vec product: the cost of one small numpy call, the
    yardstick the benchmarks' times are compared by (the machine is shared)."""
    a = np.array([[0.99996, 9.9418e-5], [-0.89490, 0.98836]])
    v = np.array([0.1, 0.0])

    def matvec() -> None:
        w = v
        for _ in range(n):
            w = a @ w

    return per_call(matvec, n)
