"""One error hierarchy for the whole project.

Every error names the failed check, the offending field and its value, so that a service can turn it
into an ErrorReply without guessing.
"""

from __future__ import annotations

from typing import Any


class RobocellError(Exception):
    """Root of every error robocell raises on purpose."""

    code = "robocell_error"

    def __init__(self, message: str, *, field: str | None = None, value: Any = None):
        super().__init__(message)
        self.message = message
        self.field = field
        self.value = value


class InputError(RobocellError, ValueError):
    """An input failed a check (shape, finiteness, ordering, range)."""

    code = "invalid_input"


class DemonstrationError(InputError):
    """Demonstrations are unusable: too few, non-finite, non-increasing times, mismatched dims."""

    code = "invalid_demonstration"


class ViaPointError(InputError):
    """Via-points are unusable: empty, duplicated in time, outside the model's time range."""

    code = "invalid_via_point"


class UnreachableError(InputError):
    """A pose of a path is out of the robot's reach within its joint limits."""

    code = "unreachable"


class ModelError(RobocellError):
    """A model could not be built or used (degenerate GMM, failed factorisation)."""

    code = "model_error"


class DegenerateGMMError(ModelError):
    """EM produced an empty or singular component."""

    code = "degenerate_gmm"


def describe(value: Any, limit: int = 80) -> str:
    """Short printable form of an offending value for error messages."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
