"""Errors of the wire and the store: what only services and their clients mean.

The math raises the errors of robocell.lfd.errors; these extend the same hierarchy (every one is a
RobocellError carrying ``.code``, ``.field`` and ``.value``), so a service turns any of them into an
ErrorReply the same way.
"""

from __future__ import annotations

from robocell.lfd.errors import InputError, RobocellError


class NotFoundError(InputError):
    """An unknown skill, demonstration or model version."""

    code = "not_found"


class ConflictError(InputError):
    """A write that conflicts with what is stored: other content under a stored demo id or model version, or
    a demonstration of another dimension than its skill's."""

    code = "conflict"


class LimitExceededError(InputError):
    """A store-wide bound of schemas.limits is reached (e.g. demonstrations per skill)."""

    code = "limit_exceeded"


class PayloadTooLargeError(InputError):
    """A payload is larger than the bound for its kind (schemas.limits)."""

    code = "too_large"


class MalformedPayloadError(InputError):
    """A payload is not UTF-8 JSON at all."""

    code = "malformed_json"


class SchemaVersionError(InputError):
    """A message carries a schema version this build does not speak."""

    code = "schema_version"


class BusyError(RobocellError):
    """A service's queue for this kind of request is full, or holds the requester's share: retry later."""

    code = "busy"


class DeadlineExceededError(RobocellError):
    """The requester's deadline passed while its request was being worked on: the work was given up."""

    code = "deadline_exceeded"


class CorruptRecordError(RobocellError):
    """A stored file failed its integrity check when read (CRC, truncation); the store quarantined it."""

    code = "corrupt_record"


class ServiceError(RobocellError):
    """A service answered with an ErrorReply; ``.reply`` holds it, ``.code`` is its code."""

    def __init__(self, reply):
        super().__init__(reply.message, field=reply.field, value=reply.value)
        self.reply = reply
        self.code = reply.code


class UntrustedReplyError(RobocellError):
    """A reply came from another responder than the service asked (services.client.responder_of)."""

    code = "untrusted_reply"


class ServiceUnavailableError(RobocellError):
    """No service answered within the timeout."""

    code = "unavailable"
