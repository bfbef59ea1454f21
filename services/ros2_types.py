"""ROS 2 types for the bridge: definitions, CDR, DDS type names and RIHS01 type hashes.

The definitions are rosbags' (the standard messages of a ROS 2 distribution) plus robocell_msgs, read
from the .msg/.srv files the repository ships (robocell.ros2). CDR (de)serialisation is rosbags'.

A type hash (REP-2016, ``RIHS01_<sha256>``) is the SHA-256 of a JSON type description: the type's
fields (name, type id, capacities, nested type name) and every type it references, sorted by name. A
service's description has three fields, ``request_message``, ``response_message`` and
``event_message``; its ``_Event`` type holds a ``service_msgs/msg/ServiceEventInfo`` and at most one
request and one response. rosbags hashes message types; services it does not, so the description is
built here, for messages and services alike, from rosbags' field definitions.
"""

from __future__ import annotations

import functools
import hashlib
import json
from pathlib import Path

from robocell.lfd.errors import InputError
from robocell.services.bags import require_rosbags

#: The ROS 2 distribution whose message definitions (and so type hashes) the bridge uses.
DISTRO = "ros2_jazzy"
SERVICE_EVENT_INFO = "service_msgs/msg/ServiceEventInfo"
#: A struct with no field gets this one (rosidl does the same), so that it hashes like ROS's.
EMPTY_MEMBER = ("structure_needs_at_least_one_member", ("uint8", 0))


def _interfaces_dir() -> Path:
    from robocell.ros2 import ROBOCELL_MSGS_DIR

    return ROBOCELL_MSGS_DIR


def _ros_name(name: str) -> str:
    """rosbags names service parts ``pkg/srv/msg/X``; ROS names them ``pkg/srv/X``."""
    return name.replace("/srv/msg/", "/srv/")


def _store_name(name: str) -> str:
    return name.replace("/srv/", "/srv/msg/") if "/srv/" in name and "/srv/msg/" not in name else name


@functools.cache
def typestore():
    """The rosbags typestore of DISTRO with robocell_msgs' messages and service parts registered."""
    require_rosbags()
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores(DISTRO))
    types = {}
    root = _interfaces_dir()
    for path in sorted((root / "msg").glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{root.name}/msg/{path.stem}"))
    store.register(types)
    for path in sorted((root / "srv").glob("*.srv")):
        register_service(store, f"{root.name}/srv/{path.stem}", path.read_text())
    return store


def register_service(store, typename: str, definition: str) -> None:
    """Add a service's ``_Request`` and ``_Response`` types (``definition``: .srv text) to ``store``."""
    from rosbags.typesys import get_types_from_msg

    request, separator, response = definition.partition("\n---")
    if not separator:
        raise InputError(f"{typename}: a .srv definition needs a --- line", field="definition", value=typename)
    types = get_types_from_msg(request, f"{typename}_Request")
    types.update(get_types_from_msg(response.split("\n", 1)[-1] if "\n" in response else "", f"{typename}_Response"))
    store.register(types)


def _is_service(typename: str) -> bool:
    """``pkg/srv/Name`` names a service; ``pkg/srv/Name_Request`` etc. its parts."""
    return typename.split("/")[1] == "srv" and not typename.endswith(("_Request", "_Response", "_Event"))


def message_class(typename: str):
    """The rosbags dataclass of a message or service part (``pkg/srv/X_Request``)."""
    try:
        return typestore().types[_store_name(typename)]
    except KeyError:
        raise InputError(f"unknown ROS 2 type {typename}", field="type", value=typename) from None


def serialize(message, typename: str) -> bytes:
    """CDR bytes (with the encapsulation header) of a message."""
    return bytes(typestore().serialize_cdr(message, _store_name(typename)))


def deserialize(data: bytes, typename: str):
    """The message of type ``typename`` in CDR ``data``; InputError (field ``payload``) when it is not one."""
    name = _store_name(typename)
    try:
        return typestore().deserialize_cdr(data, name)
    except Exception as exc:  # the decoder's own errors on short or garbled bytes
        raise InputError(
            f"the payload ({len(data)} bytes) is not a CDR {typename}: {type(exc).__name__}: {exc}",
            field="payload",
            value=len(data),
        ) from None


def dds_type_name(typename: str) -> str:
    """``pkg/msg/Name`` -> ``pkg::msg::dds_::Name_`` (how rmw_zenoh names a type in its keys)."""
    package, kind, name = typename.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def _field(name: str, desc, referenced: dict[str, list]) -> dict:
    """The type description of one field; nested types are added to ``referenced``."""
    from rosbags.typesys.base import Nodetype
    from rosbags.typesys.store import TIDMAP

    increment = capacity = string_capacity = 0
    if desc[0] == Nodetype.ARRAY:
        increment, capacity = 48, desc[1][1]
        kind, rest = desc[1][0]
    elif desc[0] == Nodetype.SEQUENCE:
        bound = desc[1][1]
        increment, capacity = (96, bound) if bound else (144, 0)
        kind, rest = desc[1][0]
    else:
        kind, rest = desc
    nested = ""
    if kind == Nodetype.NAME:
        nested = _ros_name(rest)
        type_id = increment + 1
        _collect(nested, referenced)
    elif rest[0] == "string" and rest[1]:
        type_id, string_capacity = increment + TIDMAP["bounded_string"], rest[1]
    else:  # a .msg ``char`` is a uint8 in the IDL the hash is generated from
        type_id = increment + TIDMAP["uint8" if rest[0] == "char" else rest[0]]
    return {
        "name": name,
        "type": {
            "type_id": type_id,
            "capacity": capacity,
            "string_capacity": string_capacity,
            "nested_type_name": nested,
        },
    }


def _fields_of(typename: str) -> list:
    """(name, rosbags field description) of a type; services and their _Event types are built here."""
    from rosbags.typesys.base import Nodetype

    if _is_service(typename):
        return [
            ("request_message", (Nodetype.NAME, f"{typename}_Request")),
            ("response_message", (Nodetype.NAME, f"{typename}_Response")),
            ("event_message", (Nodetype.NAME, f"{typename}_Event")),
        ]
    if typename.endswith("_Event") and typename.split("/")[1] == "srv":
        base = typename[: -len("_Event")]
        return [
            ("info", (Nodetype.NAME, SERVICE_EVENT_INFO)),
            ("request", (Nodetype.SEQUENCE, ((Nodetype.NAME, f"{base}_Request"), 1))),
            ("response", (Nodetype.SEQUENCE, ((Nodetype.NAME, f"{base}_Response"), 1))),
        ]
    try:
        fields = typestore().fielddefs[_store_name(typename)][1]
    except KeyError:
        raise InputError(f"unknown ROS 2 type {typename}", field="type", value=typename) from None
    return fields or [(EMPTY_MEMBER[0], (Nodetype.BASE, EMPTY_MEMBER[1]))]


def _collect(typename: str, referenced: dict[str, list]) -> None:
    if typename in referenced:
        return
    referenced[typename] = []  # placeholder first: a type may be referenced again while being built
    referenced[typename] = [_field(name, desc, referenced) for name, desc in _fields_of(typename)]


def type_description(typename: str) -> dict:
    """The REP-2016 type description of a message or service type (what its hash is taken of)."""
    referenced: dict[str, list] = {}
    _collect(typename, referenced)
    return {
        "type_description": {"type_name": typename, "fields": referenced[typename]},
        "referenced_type_descriptions": [
            {"type_name": name, "fields": fields} for name, fields in sorted(referenced.items()) if name != typename
        ],
    }


@functools.cache
def type_hash(typename: str) -> str:
    """``RIHS01_<sha256 hex>`` of a message (``pkg/msg/X``) or service (``pkg/srv/X``) type."""
    text = json.dumps(type_description(typename))
    return "RIHS01_" + hashlib.sha256(text.encode()).hexdigest()
