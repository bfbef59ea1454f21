"""The packed encoding of a message: its float arrays as raw little-endian doubles after a JSON header.

A message class opts in by naming its packed array fields (``Message.packed_arrays``: field name -> the
largest shape of the array, whose length is the array's rank). Layout of a packed payload:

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

Decoding checks what the message's JSON form checks, with the same model: the header by the message's
own field definitions (pydantic), each array's rank, size bounds and finiteness here, and then the
message's ``check_packed`` (what its model validators check across fields, on arrays: shapes, unit
quaternions, ...). A class with packed arrays must define ``check_packed``.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np
import orjson
from pydantic import ValidationError, create_model

from robocell.lfd.errors import InputError
from robocell.schemas.base import Message, input_error_from_validation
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


def pack(cls: type[Message], fields: dict[str, Any], default=None) -> bytes:
    """The packed payload of a message of ``cls`` given as its ``fields`` (every field, arrays as numpy
    arrays or nested lists; None for an absent optional array). ``default``: orjson's fallback for other
    values of the header (a nested message)."""
    header = {name: value for name, value in fields.items() if name not in cls.packed_arrays}
    arrays = [
        (name, np.ascontiguousarray(fields[name], dtype=_DOUBLE))
        for name in cls.packed_arrays
        if fields.get(name) is not None
    ]
    header[ARRAYS_KEY] = [[name, list(array.shape)] for name, array in arrays]
    text = orjson.dumps(header, default=default, option=orjson.OPT_SERIALIZE_NUMPY)
    text += b" " * (-(_PREFIX + len(text)) % _DOUBLE.itemsize)
    return b"".join((MAGIC, len(text).to_bytes(4, "little"), text, *(array.data for _, array in arrays)))


@cache
def header_model(cls: type[Message]) -> type[Message]:
    """The pydantic model of ``cls``'s packed header: ``cls``'s fields but the packed arrays, with their
    own definitions (types, bounds, defaults, the schema version check), extra fields refused."""
    fields = {
        name: (info.annotation, info)
        for name, info in cls.model_fields.items()
        if name not in cls.packed_arrays and name != "schema_version"
    }
    return create_model(f"{cls.__name__}Header", __base__=Message, **fields)


def unpack(cls: type[Message], payload: bytes | bytearray | memoryview) -> Message:
    """The message of ``cls`` in the packed ``payload`` (the caller checked its size).

    Raises
    ------
    MalformedPayloadError for a payload that is not a packed message (field ``payload``) or whose array
    list does not match its bytes (field ``arrays``); InputError naming the field (``mean[3][1]``, ...) and
    its value for anything the message's JSON form refuses.
    """
    data = bytes(payload)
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
        header = orjson.loads(data[_PREFIX : _PREFIX + size])
    except orjson.JSONDecodeError as exc:
        raise MalformedPayloadError(f"{cls.__name__}: malformed packed header: {exc}", field="payload") from None
    if not isinstance(header, dict):
        raise MalformedPayloadError(f"{cls.__name__}: the packed header is not a JSON object", field="payload")
    layout = _checked_layout(cls, header.pop(ARRAYS_KEY, None))
    arrays = _arrays(cls, data, _PREFIX + size, layout)
    try:
        validated = header_model(cls).model_validate(header)
    except ValidationError as exc:
        raise input_error_from_validation(cls.__name__, exc) from None
    values = dict(validated.__dict__)
    for name, array in arrays.items():
        values[name] = array.tolist()
    values["schema_version"] = validated.schema_version
    try:
        cls.check_packed(arrays)
    except InputError as exc:
        raise type(exc)(f"{cls.__name__}: {exc.message}", field=exc.field, value=exc.value) from None
    return cls.model_construct(**values)


def _checked_layout(cls: type[Message], layout: Any) -> list[tuple[str, tuple[int, ...]]]:
    """The header's array list as (name, shape) pairs, each a packed array of ``cls`` once, of its rank
    and within its bounds."""
    if not isinstance(layout, list):
        raise MalformedPayloadError(
            f"{cls.__name__}: the packed header needs {ARRAYS_KEY!r}, a list of [name, shape]", field=ARRAYS_KEY
        )
    out: list[tuple[str, tuple[int, ...]]] = []
    for i, entry in enumerate(layout):
        field = f"{ARRAYS_KEY}[{i}]"
        ok = isinstance(entry, list) and len(entry) == 2 and isinstance(entry[0], str) and isinstance(entry[1], list)
        if not ok or not all(isinstance(n, int) and not isinstance(n, bool) for n in entry[1]):
            raise MalformedPayloadError(
                f"{cls.__name__}: {field} must be [name, [sizes]], got {str(entry)[:80]}", field=field
            )
        name, shape = entry[0], tuple(entry[1])
        bounds = cls.packed_arrays.get(name)
        if bounds is None or any(name == seen for seen, _ in out):
            raise InputError(
                f"{cls.__name__}: {field} names {name!r}: not one of the packed arrays "
                f"{', '.join(cls.packed_arrays)}, or named twice",
                field=field,
                value=name,
            )
        if len(shape) != len(bounds):
            raise InputError(
                f"{cls.__name__}: {name} must have {len(bounds)} dimensions, the header gives {list(shape)}",
                field=name,
                value=list(shape),
            )
        for axis, (n, largest) in enumerate(zip(shape, bounds)):
            if not 1 <= n <= largest:
                raise InputError(
                    f"{cls.__name__}: {name} has {n} entries along axis {axis}, expected 1 to {largest}",
                    field=name,
                    value=list(shape),
                )
        out.append((name, shape))
    return out


def _arrays(cls, data: bytes, start: int, layout: list[tuple[str, tuple[int, ...]]]) -> dict[str, np.ndarray]:
    """The arrays of ``layout`` read from ``data`` from ``start`` (views, no copy), each checked finite."""
    needed = sum(int(np.prod(shape)) for _, shape in layout) * _DOUBLE.itemsize
    if len(data) - start != needed:
        raise MalformedPayloadError(
            f"{cls.__name__}: the header's arrays take {needed} bytes, the payload has {len(data) - start} after it",
            field=ARRAYS_KEY,
            value=len(data) - start,
        )
    values = np.frombuffer(data, dtype=_DOUBLE, offset=start)
    out, offset = {}, 0
    for name, shape in layout:
        count = int(np.prod(shape))
        out[name] = values[offset : offset + count].reshape(shape)
        offset += count
    if not np.isfinite(values).all():  # one pass over every double; the first bad one named below
        for name, array in out.items():
            bad = np.argwhere(~np.isfinite(array))
            if bad.size:
                index = tuple(int(i) for i in bad[0])
                where = name + "".join(f"[{i}]" for i in index)
                raise InputError(
                    f"{cls.__name__}: {where} must be finite, got {float(array[index])!r}",
                    field=where,
                    value=float(array[index]),
                )
    return out
