"""State of a compiled block: a float64 array the block's kernel updates in place.

A block of Fig. 4.1 keeps its state in a small float64 array and its constants in another;
its compiled kernel (numba) takes both, ``kernel(state, const, inputs...)``. A block used on
its own owns its arrays; inside the agent, every block's state and constants are views into
the agent's two arrays, so that one compiled call runs the whole tick through the same
kernels the blocks' own methods call (``agents.lau_agent.agent_tick``).
Attributes are the array's slots (:func:`slot`, :func:`flag`), read and written from Python.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lau_platform.errors import UsageError


def slot(i: int, doc: str, array: str = "s") -> Any:
    """Element ``i`` of the block's state array (attribute ``array``) as a float attribute."""

    def get(self: Any) -> float:
        return float(getattr(self, array)[i])

    def set_(self: Any, v: float) -> None:
        getattr(self, array)[i] = v

    return property(get, set_, doc=doc)


def flag(i: int, doc: str) -> Any:
    """Element ``i`` of the block's ``s`` array (0 or 1) as a bool attribute."""

    def get(self: Any) -> bool:
        return bool(self.s[i] != 0.0)

    def set_(self: Any, v: bool) -> None:
        self.s[i] = 1.0 if v else 0.0

    return property(get, set_, doc=doc)


def array_of(n: int, into: np.ndarray | None) -> np.ndarray:
    """``into`` (a view of length ``n`` given by the owner, filled with zeros) or a new one."""
    if into is None:
        return np.zeros(n)
    if into.shape != (n,) or into.dtype != np.float64:
        raise UsageError(f"block state: expected a float64 view of {n} values, got "
                         f"{into.dtype}{into.shape}")
    into[:] = 0.0
    return into
