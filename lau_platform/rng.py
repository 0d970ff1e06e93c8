"""Deterministic random streams derived from the one master seed in the config."""

from __future__ import annotations

import zlib

import numpy as np


def child_rng(seed: int, *names: str | int) -> np.random.Generator:
    """A generator for the random source called ``names`` (e.g. ``"unit0", "pressure"``).

    Streams are independent of each other and of the order in which they are created, and the
    same seed and names always give the same stream (names are hashed with CRC-32, which is
    stable across Python runs, unlike ``hash``).
    """
    key = [int(seed) & 0xFFFFFFFFFFFFFFFF]  # the seed as an unsigned 64-bit word
    for n in names:
        key.append(n if isinstance(n, int) else zlib.crc32(str(n).encode()))
    return np.random.default_rng(np.random.SeedSequence(key))
