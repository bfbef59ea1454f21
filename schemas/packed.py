"""The packed encoding of a message: its float arrays as raw little-endian doubles after a JSON header.

A message's array fields (``Message.array_fields``, the fields annotated ``AsArray``: field name -> each
axis's bounds) are what it may travel with packed. Layout of a packed payload:

========  ========  ==================================================================================
offset    bytes     content
========  ========  ==================================================================================
0         4         :data:`MAGIC` (``RPK1``; no JSON text starts so)
4         4         H, the header's length, unsigned little-endian
8         H         the header: a UTF-8 JSON object with every other field of the message as in its JSON
                    form, plus ``"arrays": [[name, [shape]], ...]`` listing the arrays present, in payload
                    order; padded with spaces so that the arrays start at a multiple of 8 bytes
8 + H     ...       each array in turn, C order (last index fastest), IEEE 754 float64 little-endian;
                    nothing after the last one
========  ========  ==================================================================================

Decoding checks what the message's JSON form checks, with the same model: the header (the array list
included) in one ``model_validate_json`` by the message's own field definitions (pydantic), each array's
rank and length bounds (the same field definitions) and finiteness here in one pass over the doubles,
then the message's ``check_arrays`` (what its model validator checks across fields). The message holds the
arrays as read-only views of the payload: no element becomes a Python object.
"""

from __future__ import annotations

import math
from functools import cache, lru_cache
from typing import Annotated, Any, Literal

import numpy as np
import orjson
from pydantic import Field, ValidationError, create_model

from robocell.lfd.checks import all_finite
from robocell.lfd.errors import InputError
from robocell.schemas.base import Message, check_finite_array, input_error_from_validation
from robocell.schemas.errors import MalformedPayloadError

MAGIC = b"RPK1"
#: The Zenoh encoding's media type of a packed payload (its schema suffix names the message).
PACKED_MEDIA_TYPE = "application/octet-stream"
#: The header's key listing the arrays.
ARRAYS_KEY = "arrays"
_PREFIX = len(MAGIC) + 4
_DOUBLE = np.dtype("<f8")


def is_packed(payload: bytes | bytearray | memoryview | str | None) -> bool:
    """Whether ``payload`` is in the packed encoding (starts with :data:`MAGIC`)."""
    return isinstance(payload, (bytes, bytearray, memoryview)) and bytes(payload[: len(MAGIC)]) == MAGIC


def complete_fields(cls: type[Message], fields: dict[str, Any]) -> dict[str, Any]:
    """``fields`` of a message of ``cls`` completed with the defaults of those absent, in the model's field
    order (the order of its JSON form), to be written. KeyError names a required field that is absent."""
    complete = _defaults(cls).copy()
    complete.update(fields)
    for name, info in _without_default(cls):
        if name not in fields:
            if info.default_factory is None:
                raise KeyError(f"{cls.__name__} needs {name}")
            complete[name] = info.get_default(call_default_factory=True)
    return complete


_REQUIRED = object()


@cache
def _defaults(cls: type[Message]) -> dict[str, Any]:
    """Each field's default (:data:`_REQUIRED` for a required field or a default factory), in field order."""
    return {
        name: _REQUIRED if info.is_required() or info.default_factory is not None else info.get_default()
        for name, info in cls.model_fields.items()
    }


@cache
def _without_default(cls: type[Message]) -> tuple[tuple[str, Any], ...]:
    """(name, field info) of the fields :func:`_defaults` gives no value: the required ones and those with a
    default factory."""
    return tuple((name, cls.model_fields[name]) for name, value in _defaults(cls).items() if value is _REQUIRED)


def pack(cls: type[Message], fields: dict[str, Any], default=None) -> bytes:
    """The packed payload of a message of ``cls`` given as its ``fields`` (absent ones take their defaults;
    arrays as numpy arrays or nested lists, None for an absent optional array). ``default``: orjson's
    fallback for other values of the header (a nested message)."""
    fields = complete_fields(cls, fields)
    header = {name: value for name, value in fields.items() if name not in cls.array_fields}
    arrays = [
        (name, np.ascontiguousarray(fields[name], dtype=_DOUBLE))
        for name in cls.array_fields
        if fields.get(name) is not None
    ]
    header[ARRAYS_KEY] = [[name, list(array.shape)] for name, array in arrays]
    text = orjson.dumps(header, default=default, option=orjson.OPT_SERIALIZE_NUMPY)
    text += b" " * (-(_PREFIX + len(text)) % _DOUBLE.itemsize)
    return b"".join((MAGIC, len(text).to_bytes(4, "little"), text, *(array.data for _, array in arrays)))


def packed_doubles(payload: bytes) -> np.ndarray:
    """Every double of a packed ``payload`` (written by :func:`pack`): its arrays one after the other, flat, as
    a read-only view."""
    start = _PREFIX + int.from_bytes(payload[len(MAGIC) : _PREFIX], "little")
    return np.frombuffer(payload, dtype=_DOUBLE, offset=start)


@cache
def header_model(cls: type[Message]) -> type[Message]:
    """The pydantic model of ``cls``'s packed header: ``cls``'s fields but the arrays, with their own
    definitions (types, bounds, defaults, the schema version check), plus the array list (each entry
    an array field's name and its shape), extra fields refused."""
    fields: dict[str, Any] = {
        name: (info.annotation, info)
        for name, info in cls.model_fields.items()
        if name not in cls.array_fields and name != "schema_version"
    }
    names = Literal[tuple(cls.array_fields)]  # type: ignore[valid-type]
    shape = Annotated[list[int], Field(max_length=max(map(len, cls.array_fields.values())))]
    fields[ARRAYS_KEY] = (Annotated[list[tuple[names, shape]], Field(max_length=len(cls.array_fields))], ...)
    return create_model(f"{cls.__name__}Header", __base__=Message, **fields)


def unpack(cls: type[Message], payload: bytes | bytearray | memoryview) -> Message:
    """The message of ``cls`` in the packed ``payload`` (the caller checked its size).

    Raises
    ------
    MalformedPayloadError for a payload that is not a packed message (field ``payload``) or whose array
    list does not match its bytes (field ``arrays``); InputError naming the field (``mean[3][1]``, ...) and
    its value for anything the message's JSON form refuses.
    """
    if not cls.array_fields:
        raise MalformedPayloadError(f"{cls.__name__} has no packed encoding", field="payload")
    data = payload if isinstance(payload, bytes) else bytes(payload)
    if data[: len(MAGIC)] != MAGIC:
        raise MalformedPayloadError(f"{cls.__name__}: not a packed payload (no {MAGIC!r} prefix)", field="payload")
    if len(data) < _PREFIX:
        raise MalformedPayloadError(
            f"{cls.__name__}: a packed payload of {len(data)} bytes has no header length", field="payload"
        )
    size = int.from_bytes(data[len(MAGIC) : _PREFIX], "little")
    if _PREFIX + size > len(data):
        raise MalformedPayloadError(
            f"{cls.__name__}: packed header of {size} bytes, but only {len(data) - _PREFIX} follow",
            field="payload",
            value=size,
        )
    try:
        header = header_model(cls).model_validate_json(data[_PREFIX : _PREFIX + size])
    except ValidationError as exc:
        raise input_error_from_validation(cls.__name__, exc) from None
    values = header.__dict__.copy()
    values.update(_arrays(cls, data, _PREFIX + size, values.pop(ARRAYS_KEY)))
    try:
        cls.check_arrays(values)
    except InputError as exc:
        raise type(exc)(f"{cls.__name__}: {exc.message}", field=exc.field, value=exc.value) from None
    return cls.model_construct(**values)


def _arrays(cls, data: bytes, start: int, layout: list[tuple[str, list[int]]]) -> dict[str, np.ndarray]:
    """The arrays the header's (validated) ``layout`` lists, read from ``data`` from ``start`` as read-only
    views (no copy): each named once, of its rank and within its bounds, the bytes exactly theirs, every
    double finite (one pass over all of them; the first bad one named when one is not)."""
    placed, needed = _placement(cls, tuple((name, tuple(shape)) for name, shape in layout))
    if len(data) - start != needed:
        raise MalformedPayloadError(
            f"{cls.__name__}: the header's arrays take {needed} bytes, the payload has {len(data) - start} after it",
            field=ARRAYS_KEY,
            value=len(data) - start,
        )
    # Each array a view of the payload with its shape, made by one call (a replier sends the same few layouts).
    out = {name: np.ndarray(shape, _DOUBLE, data, start + offset) for name, shape, offset in placed}
    if needed and not all_finite(np.frombuffer(data, dtype=_DOUBLE, offset=start)):  # the first bad one named
        for name, array in out.items():
            check_finite_array(array, name)
    return out


@lru_cache(maxsize=64)
def _placement(cls, layout: tuple[tuple[str, tuple[int, ...]], ...]) -> tuple[tuple[tuple[str, tuple, int], ...], int]:
    """Where the arrays of a checked ``layout`` lie after the header: (name, shape, byte offset) of each, in
    payload order, and the bytes they take. InputError names an array listed twice, of another rank, or with
    an axis out of its bounds (such a layout is not kept)."""
    placed, offset = [], 0
    for i, (name, shape) in enumerate(layout):
        bounds = cls.array_fields[name]
        if any(name == seen for seen, _, _ in placed):
            raise InputError(
                f"{cls.__name__}: {ARRAYS_KEY}[{i}] names {name!r} a second time",
                field=f"{ARRAYS_KEY}[{i}]",
                value=name,
            )
        if len(shape) != len(bounds):
            raise InputError(
                f"{cls.__name__}: {name} must have {len(bounds)} dimensions, the header gives {list(shape)}",
                field=name,
                value=list(shape),
            )
        for axis, (n, (shortest, longest)) in enumerate(zip(shape, bounds)):
            if not shortest <= n <= longest:
                raise InputError(
                    f"{cls.__name__}: {name} has {n} entries along axis {axis}, expected {shortest} to {longest}",
                    field=name,
                    value=list(shape),
                )
        placed.append((name, shape, offset))
        offset += math.prod(shape) * _DOUBLE.itemsize
    return tuple(placed), offset
