"""The base of every robocell message: strict pydantic v2, JSON on the wire, errors in lfd's hierarchy."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StringConstraints, ValidationError, field_validator

from robocell.lfd.errors import InputError, describe
from robocell.schemas import limits
from robocell.schemas.errors import MalformedPayloadError, PayloadTooLargeError, SchemaVersionError


def _plain(value: Any) -> Any:
    """Numpy arrays and scalars as plain Python lists and numbers: top-level values, items of a list
    whose first item is an array, a number or a mapping (nested messages given as dicts), mapping values."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, list) and value and isinstance(value[0], (np.ndarray, np.generic, dict)):
        return [_plain(item) for item in value]
    return value


Name = Annotated[str, StringConstraints(pattern=limits.NAME_PATTERN)]
Text = Annotated[str, StringConstraints(max_length=limits.MAX_TEXT_CHARS)]
# Array fields are plain nested lists; Message converts numpy input once per field, not per row.
Vector = Annotated[list[float], Field(min_length=1, max_length=limits.MAX_DIM)]
Matrix = Annotated[list[Vector], Field(min_length=1, max_length=limits.MAX_DIM)]
Times = list[float]
# Input coordinates and times are bounded (schemas.limits) so that no arithmetic on them overflows.
Coordinate = Annotated[float, Field(ge=-limits.MAX_ABS_POSITION, le=limits.MAX_ABS_POSITION)]
Position = Annotated[list[Coordinate], Field(min_length=1, max_length=limits.MAX_DIM)]
CovarianceEntry = Annotated[float, Field(ge=-(limits.MAX_ABS_POSITION**2), le=limits.MAX_ABS_POSITION**2)]
Covariance = Annotated[
    list[Annotated[list[CovarianceEntry], Field(min_length=1, max_length=limits.MAX_DIM)]],
    Field(min_length=1, max_length=limits.MAX_DIM),
]
Time = Annotated[float, Field(ge=-limits.MAX_ABS_TIME_S, le=limits.MAX_ABS_TIME_S)]
InputTimes = list[Time]
MetadataValue = str | bool | int | float | None
Metadata = Annotated[
    dict[Annotated[str, StringConstraints(max_length=128)], MetadataValue],
    Field(max_length=limits.MAX_METADATA_ENTRIES),
]


def error_field(loc: tuple) -> str:
    """Dotted field path of a pydantic error location: ('via_points', 3, 't') -> 'via_points[3].t'."""
    text = ""
    for part in loc:
        if isinstance(part, str) and not part.isidentifier():
            continue  # a union branch tag such as 'list[constrained-str]', not a field
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text


def check_increasing(times: list[float], field: str) -> None:
    """Raise InputError unless ``times`` is strictly increasing (seconds)."""
    for i in range(1, len(times)):
        if not times[i] > times[i - 1]:
            raise InputError(
                f"{field} must be strictly increasing: {field}[{i}] = {times[i]!r} <= {times[i - 1]!r}",
                field=f"{field}[{i}]",
                value=times[i],
            )


def checked_row_width(rows: list[list[float]], n_rows: int, field: str, width: int | None = None) -> int:
    """Check a (n_rows, D) nested list has n_rows rows of one width; return that width D."""
    if len(rows) != n_rows:
        raise InputError(
            f"{field} has {len(rows)} rows, expected {n_rows} (one per time)", field=field, value=len(rows)
        )
    width = len(rows[0]) if width is None and rows else width
    if set(map(len, rows)) <= {width}:  # the common, valid case without a Python loop
        return width or 0
    for i, row in enumerate(rows):
        if len(row) != width:
            raise InputError(
                f"{field}[{i}] has {len(row)} values, expected {width}", field=f"{field}[{i}]", value=len(row)
            )
    return width or 0


def check_finite_tree(value: Any, field: str, depth: int = 0) -> None:
    """Reject NaN/inf anywhere in a JSON-like tree and bound its nesting depth."""
    if depth > limits.MAX_NESTING_DEPTH:
        raise InputError(f"{field} is nested deeper than {limits.MAX_NESTING_DEPTH} levels", field=field)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise InputError(f"{field} must be finite, got {value!r}", field=field, value=value)
    elif isinstance(value, dict):
        for key, item in value.items():
            check_finite_tree(item, f"{field}.{key}", depth + 1)
    elif isinstance(value, list):
        # Rows of numbers are the common case: check them without recursing per element.
        for i, item in enumerate(value):
            if isinstance(item, (dict, list)) or (isinstance(item, float) and not math.isfinite(item)):
                check_finite_tree(item, f"{field}[{i}]", depth + 1)


class Message(BaseModel):
    """Base of every message and stored record: strict, frozen, finite floats, versioned."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True, validate_default=False)

    #: Largest payload in bytes this message may arrive in.
    max_payload_bytes: ClassVar[int] = limits.MAX_REQUEST_BYTES
    #: The float array fields this message may also travel with as raw doubles (schemas.packed), each with
    #: its largest shape; none by default.
    packed_arrays: ClassVar[dict[str, tuple[int, ...]]] = {}

    @classmethod
    def check_packed(cls, arrays: dict[str, np.ndarray]) -> None:
        """Check the arrays of a packed payload (schemas.packed) as the model's validators check the lists:
        a message with packed arrays defines it."""
        raise NotImplementedError(f"{cls.__name__} has no packed arrays")

    schema_version: int = limits.SCHEMA_VERSION

    def __init__(self, /, **data: Any) -> None:
        # Numpy input becomes lists here, in the Python constructor only: a "before" model validator (or a
        # constructor pydantic calls while validating) would make every JSON payload be decoded into Python
        # objects first and validated twice, a third of a RecoveryPath's parse. The marker is how pydantic's
        # own BaseModel and RootModel say that validation need not call this constructor.
        super().__init__(**_plain(data))

    __init__.__pydantic_base_init__ = True  # type: ignore[attr-defined]

    @field_validator("schema_version")
    @classmethod
    def _known_version(cls, value: int) -> int:
        if value not in limits.READABLE_SCHEMA_VERSIONS:
            readable = ", ".join(map(str, limits.READABLE_SCHEMA_VERSIONS))
            raise ValueError(f"schema_version {value} is not supported (this build reads {readable})")
        return value

    @classmethod
    def from_other_encoding(cls, payload: bytes | bytearray | memoryview | str) -> Message | None:
        """The message decoded from a non-JSON encoding it also travels in (a size-checked payload), or
        None when the payload is JSON. Only JSON by default; a message with packed arrays overrides it."""
        return None

    @classmethod
    def from_payload(cls, payload: bytes | bytearray | memoryview | str | None):
        """Parse and validate a wire payload.

        JSON, or the packed encoding (schemas.packed) for a message that has packed arrays.

        Raises
        ------
        PayloadTooLargeError, MalformedPayloadError, SchemaVersionError, InputError
            With ``.field`` naming the offending field (dotted path) and ``.value`` its value.
        """
        if payload is None:
            raise MalformedPayloadError(f"{cls.__name__} payload is missing", field="payload")
        size = len(payload)
        if size > cls.max_payload_bytes:
            raise PayloadTooLargeError(
                f"{cls.__name__} payload of {size} bytes exceeds the limit of {cls.max_payload_bytes} bytes",
                field="payload",
                value=size,
            )
        other = cls.from_other_encoding(payload)
        if other is not None:
            return other
        try:
            return cls.model_validate_json(payload)
        except ValidationError as exc:
            raise input_error_from_validation(cls.__name__, exc) from None

    @classmethod
    def from_data(cls, data: dict):
        """Validate an already-decoded mapping, with errors in lfd's hierarchy."""
        try:
            return cls.model_validate(_plain(data))
        except ValidationError as exc:
            raise input_error_from_validation(cls.__name__, exc) from None

    def to_payload(self) -> bytes:
        """The message as UTF-8 JSON bytes."""
        return self.model_dump_json(exclude_none=False).encode()


@dataclass(frozen=True)
class Encoded:
    """A message already serialised: its schema (a Message class), its payload and the payload's media
    type (JSON, or ``application/octet-stream`` for the packed encoding). For replies written straight
    from arrays (services.convert.recovery_path_payload); sent like a message."""

    schema: type[Message]
    payload: bytes
    media_type: str = "application/json"

    def to_payload(self) -> bytes:
        return self.payload


def input_error_from_validation(model_name: str, exc: ValidationError) -> InputError:
    """Turn the first pydantic error into an InputError naming the field and the value."""
    first = exc.errors(include_url=False)[0]
    kind = first["type"]
    field = error_field(first["loc"]) or "payload"
    if kind == "json_invalid" or kind == "json_type":
        return MalformedPayloadError(f"{model_name}: malformed JSON: {first['msg']}", field="payload")
    original = (first.get("ctx") or {}).get("error")
    if isinstance(original, InputError):  # raised by one of our own checks: keep its class and field
        if not original.field or field.endswith(original.field):
            prefixed = field
        else:
            prefixed = original.field if field == "payload" else f"{field}.{original.field}"
        return type(original)(f"{model_name}: {original.message}", field=prefixed, value=original.value)
    if field == "schema_version":
        message = first["msg"].removeprefix("Value error, ")
        return SchemaVersionError(f"{model_name}: {message}", field=field, value=first.get("input"))
    value = first.get("input")
    shown = "" if isinstance(value, (dict, list)) else f" (got {describe(value)})"
    extra = f"; {len(exc.errors())} problems in all" if exc.error_count() > 1 else ""
    return InputError(
        f"{model_name}: {field}: {first['msg']}{shown}{extra}",
        field=field,
        value=None if isinstance(value, (dict, list)) else value,
    )
