"""MCAP reading and writing: demonstration files of the skill store and bag logs of Zenoh traffic.

Every channel carrying a robocell message has a ``jsonschema`` schema (the message's JSON Schema) and
``json`` messages, so Foxglove and any MCAP reader open the files and plot the samples.
"""

from __future__ import annotations

import functools
import io
import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader, get_chunk_data_stream
from mcap.writer import Writer

from robocell.lfd.errors import InputError
from robocell.schemas import (
    ALL_MESSAGES,
    AnomalyEvent,
    Demonstration,
    Message,
    RecoveryRequest,
    SkillModel,
    TrainRequest,
)
from robocell.schemas.limits import SCHEMA_VERSION

DEMO_TOPIC = "/robocell/demonstration"
SAMPLE_TOPIC = DEMO_TOPIC + "/samples"
#: Where a cell run log keeps its corrective demonstration (apart from the ordinary ones on DEMO_TOPIC).
CORRECTIVE_DEMO_TOPIC = "/cell/recovery/corrective_demonstration"
PROFILE = "robocell"

#: One sample of a demonstration, as its own message so that Foxglove plots positions over time.
SAMPLE_SCHEMA = {
    "title": "DemoSample",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "time since the demonstration's start, s"},
        "position": {"type": "array", "items": {"type": "number"}, "description": "m"},
        "orientation": {"type": "array", "items": {"type": "number"}, "description": "quaternion x, y, z, w"},
    },
    "required": ["t", "position"],
}


def schema_name_of(cls: type[Message]) -> str:
    """The MCAP schema name of a message class's channels, e.g. ``robocell.Demonstration``."""
    return f"robocell.{cls.__name__}"


@functools.cache
def _schema_bytes(cls: type[Message]) -> bytes:
    # pydantic builds the JSON Schema anew on every call (0.5-1 ms): once per class is enough.
    return json.dumps(cls.model_json_schema()).encode()


class McapLog:
    """An MCAP writer that registers one channel per topic on first use.

    ``log(topic, message)`` accepts a robocell Message (typed JSON-schema channel) or raw bytes
    (schemaless channel, message encoding given by ``encoding``); ``log_json`` a record with a JSON
    schema; ``log_foxglove`` a foxglove-sdk message (protobuf channel of Foxglove's well-known schema).
    ``metadata`` goes on every channel (e.g. which clock the log times are). A ``mirror`` (e.g.
    services.foxglove_view.LiveView) is called with every message and its channel's description.
    """

    def __init__(self, stream: IO[bytes], *, metadata: dict[str, str] | None = None, mirror: Callable | None = None):
        self._writer = Writer(stream)
        self._writer.start(profile=PROFILE, library="robocell")
        self._schemas: dict[str, tuple[int, bytes]] = {}
        self._channels: dict[str, int] = {}
        self._described: dict[int, tuple] = {}  # channel id -> (topic, schema name, encoding, data, msg enc)
        self._metadata = dict(metadata or {})
        self._mirror = mirror
        self._sequence = 0
        self.count = 0

    def _channel_id(
        self,
        topic: str,
        encoding: str,
        schema_name: str | None = None,
        schema_data: Callable[[], bytes] | None = None,
        schema_encoding: str = "jsonschema",
    ) -> int:
        """The topic's channel, registered (with its schema) on first use; ``schema_data`` is called
        only then, so that a message or sample on a known topic costs no schema serialisation."""
        channel = self._channels.get(topic)
        if channel is None:
            schema_id, data = 0, b""
            if schema_name is not None:
                if schema_name not in self._schemas:
                    data = schema_data()
                    schema_id = self._writer.register_schema(name=schema_name, encoding=schema_encoding, data=data)
                    self._schemas[schema_name] = (schema_id, data)
                schema_id, data = self._schemas[schema_name]
            channel = self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding=encoding, schema_id=schema_id, metadata=self._metadata
            )
            self._described[channel] = (topic, schema_name, schema_encoding, data, encoding)
        return channel

    def log(
        self, topic: str, message: Message | bytes, log_time_ns: int | None = None, *, encoding: str = "json"
    ) -> None:
        if isinstance(message, Message):
            cls = type(message)
            channel = self._channel_id(topic, "json", schema_name_of(cls), lambda: _schema_bytes(cls))
            data = message.to_payload()
        else:
            channel = self._channel_id(topic, encoding)
            data = bytes(message)
        self.log_raw(channel, data, log_time_ns)

    def log_json(self, topic: str, schema_name: str, schema: dict, record: dict, log_time_ns: int) -> None:
        channel = self._channel_id(topic, "json", schema_name, lambda: json.dumps(schema).encode())
        self.log_raw(channel, json.dumps(record).encode(), log_time_ns)

    def log_foxglove(self, topic: str, message, log_time_ns: int) -> None:
        """A foxglove-sdk message (``foxglove.messages.*``) on a protobuf channel of its schema."""
        schema = type(message).get_schema()
        channel = self._channel_id(topic, schema.encoding, schema.name, lambda: bytes(schema.data), schema.encoding)
        self.log_raw(channel, bytes(message.encode()), log_time_ns)

    def log_raw(self, channel: int, data: bytes, log_time_ns: int | None) -> None:
        stamp = time.time_ns() if log_time_ns is None else log_time_ns
        self._writer.add_message(
            channel_id=channel, log_time=stamp, data=data, publish_time=stamp, sequence=self._sequence
        )
        self._sequence += 1
        self.count += 1
        if self._mirror is not None:
            topic, schema_name, schema_encoding, schema_data, encoding = self._described[channel]
            self._mirror(topic, schema_name, schema_encoding, schema_data, encoding, data, stamp, self._metadata)

    def demonstration(self, demo: Demonstration, start_ns: int, topic: str = DEMO_TOPIC) -> int:
        """Log a whole demonstration at ``start_ns`` and one sample message per time step after it
        (``<topic>/samples``); returns the log time of the last sample."""
        self.log(topic, demo, start_ns)
        stamp = start_ns
        for i, t in enumerate(demo.times):
            sample = {"t": t, "position": demo.positions[i]}
            if demo.orientations is not None:
                sample["orientation"] = demo.orientations[i]
            stamp = start_ns + int(round((t - demo.times[0]) * 1e9))
            self.log_json(f"{topic}/samples", "robocell.DemoSample", SAMPLE_SCHEMA, sample, stamp)
        return stamp

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name=name, data=data)

    def finish(self) -> None:
        self._writer.finish()


def write_demo_mcap(stream: IO[bytes], demo: Demonstration, stored_ns: int | None = None) -> None:
    """Write one demonstration: the whole message, then one message per sample (for plotting)."""
    start = time.time_ns() if stored_ns is None else stored_ns
    log = McapLog(stream)
    log.metadata(
        "robocell",
        {"skill": demo.skill, "demo_id": demo.demo_id, "schema_version": str(SCHEMA_VERSION), "kind": "demonstration"},
    )
    log.demonstration(demo, start)
    log.finish()


def verify_mcap(data: bytes) -> None:
    """Check every CRC of an MCAP file's bytes: each chunk's (over its decompressed records, whichever
    channels it holds) and the data section's when the writer recorded one.

    Raises the mcap reader's errors (CRCValidationError, truncation, bad magic, decompression).
    """
    for record in StreamReader(io.BytesIO(data), emit_chunks=True, validate_crcs=True).records:
        if isinstance(record, Chunk):
            get_chunk_data_stream(record, validate_crc=True)


def read_demo_mcap(path: str | Path) -> Demonstration:
    """Read back a demonstration written by write_demo_mcap, every CRC of the file checked first.

    Raises
    ------
    InputError
        When the file is not a complete robocell demonstration MCAP (truncated, corrupt, other content).
    """
    return Demonstration.from_payload(read_demo_payload(path))


def read_demo_payload(path: str | Path) -> bytes:
    """The Demonstration payload (JSON) a file of write_demo_mcap holds, every CRC of the file checked
    first, not parsed. Raises InputError as :func:`read_demo_mcap`."""
    path = Path(path)
    try:
        data = path.read_bytes()
        verify_mcap(data)
        with io.BytesIO(data) as stream:
            reader = make_reader(stream, validate_crcs=True)
            if reader.get_summary() is None:  # no summary: the writer never finished
                raise InputError(f"{path.name} is incomplete (no MCAP summary)", field="file", value=str(path))
            for _schema, _channel, message in reader.iter_messages(topics=[DEMO_TOPIC]):
                return message.data
    except InputError:
        raise
    except Exception as exc:  # the mcap reader's own errors: truncation, bad magic, CRC mismatch; OSError
        raise unreadable_mcap(path, exc, path.name) from None  # a store file: no server path in replies
    raise InputError(f"{path.name} has no {DEMO_TOPIC} message", field="file", value=str(path))


def unreadable_mcap(path: Path, exc: Exception, shown: str | Path) -> InputError:
    """The InputError for an MCAP file the reader failed on: the message names it as ``shown`` and gives
    the reader's error; the value is the whole path."""
    return InputError(
        f"{shown} is not a readable MCAP file: {type(exc).__name__}: {exc}", field="file", value=str(path)
    )


#: Message class of each kind of key (the first chunk after robocell/<cell>/), for typed bag channels.
MESSAGE_OF_KEY_KIND: dict[str, type[Message]] = {
    "demos": Demonstration,
    "skills": SkillModel,
    "anomalies": AnomalyEvent,
}
#: Message class of a query's payload, by the first two chunks of the key it asks (tap copies of queries).
MESSAGE_OF_QUERY_KEY: dict[tuple[str, str], type[Message]] = {
    ("ingest", "demos"): Demonstration,
    ("ingest", "models"): SkillModel,
    ("learner", "train"): TrainRequest,
    ("recovery", "plan"): RecoveryRequest,
}


def message_class_of(chunks: list[str], encoding: str = "") -> type[Message] | None:
    """The robocell message class of a sample: named by its encoding's schema
    (``application/json;robocell.<Class>``), else by its key's chunks after ``robocell/<cell>/``:
    a tap copy of a query (``tap/<service>/query/<key>``) by the key asked, anything else by its kind."""
    _, _, schema = encoding.partition(";")
    if schema.startswith("robocell.") and schema[len("robocell.") :] in ALL_MESSAGES:
        return ALL_MESSAGES[schema[len("robocell.") :]]
    if len(chunks) >= 5 and chunks[0] == "tap" and chunks[2] == "query":
        return MESSAGE_OF_QUERY_KEY.get((chunks[3], chunks[4]))
    return MESSAGE_OF_KEY_KIND.get(chunks[0]) if chunks else None


def iter_bag(path: str | Path) -> Iterator[tuple[str, str | None, bytes, int]]:
    """(topic, schema name or None, data, log_time_ns) of every message of an MCAP file, in log order.

    Raises
    ------
    InputError
        When the file is not a readable MCAP file (bad magic, truncated, corrupt records); the messages
        before the damage may have been yielded already.
    """
    path = Path(path)
    try:
        with path.open("rb") as stream:
            for schema, channel, message in make_reader(stream).iter_messages():
                yield channel.topic, (schema.name if schema else None), message.data, message.log_time
    except Exception as exc:  # the mcap reader's own errors (a consumer's errors are not raised in here)
        raise unreadable_mcap(path, exc, path) from None
