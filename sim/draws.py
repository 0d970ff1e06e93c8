"""A block of seeded normal draws kept inside a simulator block's state array.

The compiled kernels of ``sim.disturbance`` and ``sim.sensors`` take their random numbers from
a block of ``BLOCK`` draws in the state array they advance, and report when they used the last
one; Python refills the block from the block's own seeded ``numpy`` Generator. One
``standard_normal(BLOCK)`` call gives the same numbers as ``BLOCK`` single draws, in order, so
the streams do not depend on where the blocks begin.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

#: Draws per block: one ``standard_normal(BLOCK)`` call per 4096 samples.
BLOCK = 4096


class SeededDraws:
    """The refilling of a block of draws ``state[DRAWS:]`` (times ``_scale``) with its next
    index ``state[INDEX]``, and the state's move into an owner's array."""

    __slots__ = ("_rng", "_scale", "state")
    #: Slots of the next draw's index and of the block's start in the state array.
    INDEX: ClassVar[int]
    DRAWS: ClassVar[int]

    def __init__(self, rng: np.random.Generator, scale: float, size: int) -> None:
        self._rng = rng
        self._scale = scale
        self.state = np.zeros(size)

    def refill(self) -> None:
        """A fresh block of draws, used from its start."""
        self.state[self.DRAWS:] = self._rng.standard_normal(BLOCK) * self._scale
        self.state[self.INDEX] = 0.0

    def refill_if_used(self) -> None:
        """:meth:`refill` if the block of draws is used up."""
        if self.state[self.INDEX] >= BLOCK:
            self.refill()

    def bind(self, into: np.ndarray) -> None:
        """Keep the state in ``into`` (a float64 view of the state's length, e.g. part of the
        plant's state row) from now on: the state is copied there."""
        into[...] = self.state
        self.state = into
