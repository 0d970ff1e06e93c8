"""One exception hierarchy for the whole project.

Every message says what was expected and what arrived, so that a user reading one line can
fix the input without a traceback.
"""

from __future__ import annotations


class LauError(Exception):
    """Base class of every error raised on purpose by lau_platform."""


class ConfigError(LauError):
    """A configuration file or value is invalid (unknown/missing key, wrong type, out of range).

    ``key`` is the dotted path of the offending key (e.g. ``plant.mass_kg``).
    """

    def __init__(self, key: str, expected: str, got: object, source: str | None = None) -> None:
        self.key = key
        self.expected = expected
        self.got = got
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{key}: expected {expected}, got {got!r}")


class UsageError(LauError):
    """A command-line argument or API call was given a value it cannot use."""


class ModelError(LauError):
    """A model was evaluated outside the domain where it is defined or safe."""


class DesignError(LauError):
    """A controller or filter could not be derived from its design parameters."""


class FrameError(LauError):
    """A binary frame or JSON message was malformed, truncated or of the wrong version."""


class AllocationError(LauError):
    """A control-allocation problem could not be set up or solved."""


class TransportError(LauError):
    """A Zenoh session, subscription or query failed."""


class RecordError(LauError):
    """A record file could not be written or read."""


class MoveRefused(UsageError):
    """The running system refused a move (travel, tilt limit, unit heights): nothing moved."""


class NotConnected(TransportError):
    """The running system could not be reached, or none of its processes answers any more."""


class StageTimeout(LauError, TimeoutError):
    """A wait on the running system ran out (on target, a fresh measurement, a sample)."""


class StageFault(LauError):
    """The running system reports a fault; ``reasons`` names each one (one line each)."""

    def __init__(self, message: str, reasons: tuple[str, ...] = ()) -> None:
        self.reasons = reasons
        super().__init__(message + (": " + "; ".join(reasons) if reasons else ""))
