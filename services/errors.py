"""Errors the services add to lfd's hierarchy (lfd/errors.py is the root; these only name service cases)."""
from __future__ import annotations

from lfd.errors import InputError, RobocellError


class NotFoundError(InputError):
    """An unknown skill, demonstration or model version."""

    code = "not_found"


class ConflictError(InputError):
    """An attempt to overwrite a stored demonstration or model version with different content."""

    code = "conflict"


class LimitExceededError(InputError):
    """A store-wide bound of schemas.limits is reached (e.g. demonstrations per skill)."""

    code = "limit_exceeded"


class ServiceError(RobocellError):
    """A service answered with an ErrorReply; ``.reply`` holds it, ``.code`` is its code."""

    def __init__(self, reply):
        super().__init__(reply.message, field=reply.field, value=reply.value)
        self.reply = reply
        self.code = reply.code


class ServiceUnavailableError(RobocellError):
    """No service answered within the timeout."""

    code = "unavailable"
