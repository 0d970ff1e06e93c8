"""Per-LAU agents and the platform coordinator (they only see sensor frames and commands)."""

import lau_platform  # noqa: F401  (first: it places the kernels' numba cache)
