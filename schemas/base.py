"""The base of every robocell message: strict pydantic v2, JSON on the wire, errors in lfd's hierarchy."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, get_args

import numpy as np
import orjson
from pydantic import BaseModel, ConfigDict, Field, StringConstraints, ValidationError, field_validator
from pydantic_core import core_schema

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


class AsArray:
    """Annotated metadata: the nested list of floats it follows is the field's type on the wire (its JSON
    Schema, its bounds, pydantic's checks of every element), and the message holds the value as one
    read-only float64 numpy array of that rank.

    JSON and Python lists are checked by the list type, then become an array in one call (a ragged list
    is refused naming its first short or long row); a numpy array given in Python is checked on the array
    in one vectorised pass: its rank, each axis's length within the list type's bounds, every value finite
    (and within the items' bounds, if any). Dumped (``model_dump``, ``model_dump_json``) as nested lists.
    The first field annotated so fixes ``bounds``: one instance per array type.
    """

    def __init__(self) -> None:
        #: (shortest, longest) length of each axis, from the list type.
        self.bounds: tuple[tuple[int, int], ...] = ()
        #: The items' (lowest, highest) value, None when unbounded.
        self.item_range: tuple[float | None, float | None] = (None, None)

    def __repr__(self) -> str:
        return f"AsArray(bounds={self.bounds})"

    def __get_pydantic_core_schema__(self, source: Any, handler) -> core_schema.CoreSchema:
        lists = handler(source)
        bounds, items = [], lists
        while items.get("type") == "list":
            bounds.append((int(items.get("min_length", 0)), int(items.get("max_length", limits.MAX_PAYLOAD_BYTES))))
            items = items["items_schema"]
        if items.get("type") != "float" or not bounds:
            raise TypeError(f"AsArray annotates nested lists of floats, not {source}")
        self.bounds, self.item_range = tuple(bounds), (items.get("ge"), items.get("le"))

        def validate(value: Any, validate_lists, info: core_schema.ValidationInfo) -> np.ndarray:
            field = info.field_name or "value"
            if isinstance(value, np.ndarray):
                return self.checked(value, field)
            fast = self.numbers(value) if isinstance(value, list) else None
            if fast is not None:
                return frozen_array(fast)
            # Anything else (strings, None, ragged, out of bounds, non-finite): the list type's own checks
            # and errors, then one array.
            return frozen_array(rectangular(validate_lists(value), len(self.bounds), field))

        return core_schema.with_info_wrap_validator_function(
            validate,
            lists,
            serialization=core_schema.plain_serializer_function_ser_schema(as_lists, return_schema=lists),
        )

    def numbers(self, rows: list) -> np.ndarray | None:
        """Nested lists (JSON's, or Python's) as one array in one numpy call when they hold numbers only
        (pydantic's lax floats take booleans and integers alike), rectangular, of the list type's rank,
        lengths and range, every value finite: what the list type would accept, without making a
        validated copy of each element first. None for anything else."""
        try:
            array = np.array(rows)
        except (ValueError, TypeError):  # ragged
            return None
        if array.dtype.kind not in "fib" or array.ndim != len(self.bounds):
            return None
        if not all(shortest <= n <= longest for n, (shortest, longest) in zip(array.shape, self.bounds)):
            return None
        array = array.astype(float, copy=False)
        low, high = self.item_range
        lowest, highest = array.min(), array.max()  # NaN propagates
        good = math.isfinite(lowest) and math.isfinite(highest)
        good = good and (low is None or lowest >= low) and (high is None or highest <= high)
        return array if good else None

    def checked(self, array: np.ndarray, field: str) -> np.ndarray:
        """``array`` as a read-only float64 array, checked against the list type: rank, lengths, finite
        values within the items' range. InputError names ``field`` and the first bad index."""
        if array.dtype.kind not in "fiu":
            raise InputError(
                f"{field} must hold real numbers, got dtype {array.dtype}", field=field, value=str(array.dtype)
            )
        if array.ndim != len(self.bounds):
            raise InputError(
                f"{field} must have {len(self.bounds)} dimensions, got shape {list(array.shape)}",
                field=field,
                value=list(array.shape),
            )
        for axis, (n, (shortest, longest)) in enumerate(zip(array.shape, self.bounds)):
            if not shortest <= n <= longest:
                raise InputError(
                    f"{field} has {n} entries along axis {axis}, expected {shortest} to {longest}",
                    field=field,
                    value=list(array.shape),
                )
        values = np.asarray(array, dtype=float)
        check_finite_array(values, field, *self.item_range)
        return frozen_array(values, copy=True)


def frozen_array(values: Any, copy: bool = False) -> np.ndarray:
    """``values`` as a read-only C-contiguous float64 array: a view (a copy with ``copy``, or when the
    layout needs one), so that freezing it leaves the caller's array writable."""
    array = np.array(values, dtype=float, order="C", copy=True) if copy else np.ascontiguousarray(values, dtype=float)
    view = array.view()
    view.flags.writeable = False
    return view


def rectangular(rows: list, ndim: int, field: str) -> np.ndarray:
    """The nested lists ``rows`` (validated floats, ``ndim`` levels) as one array; InputError naming the
    first row whose length differs from the first row's at its level."""
    try:
        return np.array(rows, dtype=float)
    except ValueError:
        pass
    expected = [len(rows)]
    first = rows
    for _ in range(ndim - 1):
        first = first[0]
        expected.append(len(first))

    def walk(value: list, depth: int, where: str) -> None:
        if len(value) != expected[depth]:
            unit = "values" if depth == ndim - 1 else "rows"
            raise InputError(
                f"{where} has {len(value)} {unit}, expected {expected[depth]}", field=where, value=len(value)
            )
        if depth + 1 < ndim:
            for i, item in enumerate(value):
                walk(item, depth + 1, f"{where}[{i}]")

    walk(rows, 0, field)
    raise InputError(f"{field} is not rectangular", field=field)  # unreachable for lists of floats


def check_finite_array(values: np.ndarray, field: str, low: float | None = None, high: float | None = None) -> None:
    """Raise InputError naming ``field[i][j]...`` and the value of the first non-finite entry of ``values``
    (or the first outside [low, high]); one vectorised pass when every entry is good."""
    good = np.isfinite(values)
    if low is not None:
        good &= values >= low
    if high is not None:
        good &= values <= high
    if good.all():
        return
    index = tuple(int(i) for i in np.argwhere(~good)[0])
    where = field + "".join(f"[{i}]" for i in index)
    value = float(values[index])
    wanted = "finite" if not math.isfinite(value) else f"within [{low}, {high}]"
    raise InputError(f"{where} must be {wanted}, got {value!r}", field=where, value=value)


def as_lists(value: Any) -> Any:
    """An array field's value as nested lists (the wire form); lists stay as they are."""
    return value.tolist() if isinstance(value, np.ndarray) else value


def array_types(annotation: Any) -> list[AsArray]:
    """The AsArray markers in a field's annotation (inside Optional, Annotated, ...)."""
    found = []
    for arg in getattr(annotation, "__metadata__", ()):
        if isinstance(arg, AsArray):
            found.append(arg)
    for arg in get_args(annotation):
        if not isinstance(arg, AsArray):
            found.extend(array_types(arg))
    return found


def _same(a: Any, b: Any) -> bool:
    """Whether two field values are equal, arrays (or an array and nested lists) by shape and values."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if a is None or b is None:
            return a is b
        return bool(np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float)))
    return a == b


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
    #: The fields held as numpy arrays (AsArray), each with its (shortest, longest) length per axis; set
    #: from the field definitions. They are also the arrays the message may travel with as raw doubles
    #: (schemas.packed).
    array_fields: ClassVar[dict[str, tuple[tuple[int, int], ...]]] = {}

    @classmethod
    def __pydantic_init_subclass__(cls, **kwargs: Any) -> None:
        super().__pydantic_init_subclass__(**kwargs)
        found = {
            name: [m for m in info.metadata if isinstance(m, AsArray)] + array_types(info.annotation)
            for name, info in cls.model_fields.items()
        }
        cls.array_fields = {name: marks[0].bounds for name, marks in found.items() if marks}

    @classmethod
    def check_arrays(cls, arrays: dict[str, np.ndarray]) -> None:
        """What the message checks across its array fields (shapes that must agree, unit quaternions, ...),
        on arrays each already of its rank, within its bounds and finite: the model validator of the
        message and its packed decoding (schemas.packed) both call it. A message with array fields
        defines it."""
        raise NotImplementedError(f"{cls.__name__} has no array fields")

    #: A JSON integer, not a string or a boolean that pydantic would read as one: a peer that writes "2" or
    #: true has another format in mind.
    schema_version: Annotated[int, Field(strict=True)] = limits.SCHEMA_VERSION

    def __init__(self, /, **data: Any) -> None:
        # Numpy input becomes lists here, in the Python constructor only: a "before" model validator (or a
        # constructor pydantic calls while validating) would make every JSON payload be decoded into Python
        # objects first and validated twice, a third of a RecoveryPath's parse. The marker is how pydantic's
        # own BaseModel and RootModel say that validation need not call this constructor. Array fields take
        # numpy arrays as they are (AsArray checks them on the array).
        super().__init__(**self._plain_fields(data))

    __init__.__pydantic_base_init__ = True  # type: ignore[attr-defined]

    @classmethod
    def _plain_fields(cls, data: dict) -> dict:
        arrays = cls.array_fields
        return {key: value if key in arrays else _plain(value) for key, value in data.items()}

    def __eq__(self, other: object) -> bool:
        # pydantic compares the fields' values with ==, which an array answers element by element.
        if not self.array_fields or not isinstance(other, BaseModel):
            return super().__eq__(other)
        if type(other) is not type(self) or self.__dict__.keys() != other.__dict__.keys():
            return False
        return all(_same(value, other.__dict__[key]) for key, value in self.__dict__.items())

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
            if not cls.array_fields:
                return cls.model_validate_json(payload)
            # Array fields: their floats become Python objects on the way to an array whichever parser
            # reads them, and orjson makes them in half the time pydantic's does (the same checks follow).
            try:
                data = orjson.loads(payload)
            except orjson.JSONDecodeError as exc:
                raise MalformedPayloadError(f"{cls.__name__}: malformed JSON: {exc}", field="payload") from None
            return cls.model_validate(data)
        except ValidationError as exc:
            raise input_error_from_validation(cls.__name__, exc) from None

    @classmethod
    def from_data(cls, data: dict):
        """Validate an already-decoded mapping, with errors in lfd's hierarchy."""
        try:
            return cls.model_validate(cls._plain_fields(data))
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
        leaf = first["loc"][-1] if first["loc"] and isinstance(first["loc"][-1], str) else None
        if not original.field or field.endswith(original.field):
            prefixed = field
        elif leaf is not None and original.field.startswith((f"{leaf}[", f"{leaf}.")):  # a field's own check
            prefixed = field[: len(field) - len(leaf)] + original.field
        else:
            prefixed = original.field if field == "payload" else f"{field}.{original.field}"
        return type(original)(f"{model_name}: {original.message}", field=prefixed, value=original.value)
    if field == "schema_version":
        message = first["msg"].removeprefix("Value error, ")
        return SchemaVersionError(f"{model_name}: {message}", field=field, value=first.get("input"))
    value = first.get("input")
    shown = "" if isinstance(value, (dict, list)) else f" (got {describe(value)})"
    # Fields, not errors: a union reports one error per member it tried, all for the one field.
    fields = {error_field(error["loc"]) for error in exc.errors(include_url=False)}
    extra = f"; problems in {len(fields)} fields in all" if len(fields) > 1 else ""
    return InputError(
        f"{model_name}: {field}: {first['msg']}{shown}{extra}",
        field=field,
        value=None if isinstance(value, (dict, list)) else value,
    )
