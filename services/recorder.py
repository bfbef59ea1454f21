"""Bag recorder: every sample on a key expression, written to MCAP as it arrives (`robocell record`).

Samples of robocell messages (demonstrations, models, anomalies) go to a typed JSON-schema channel
named by their key; anything else, or a payload that fails validation, to a raw channel ``<key>#raw``.

The conversation is recorded too: every service copies what it received and answered onto its tap
keys (services.runtime.Tap, ``robocell/<cell>/tap/<service>/query|reply|error/<key>``), under the
default ``robocell/<cell>/**``, so queries and replies land on typed channels like the rest.

With the foxglove extra the recording also carries a ``foxglove.SceneUpdate`` on /cell/scene built from
what went over the wire (demonstrations, via-points, recovery paths with their band, anomalies; see
services.foxglove_view.recording_entities), so Foxglove's 3D panel shows the conversation. The cell's
fixed geometry is not on the wire; a cell run log (cell_sim.runlog) has it.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import zenoh

from robocell.lfd.errors import RobocellError
from robocell.services.foxglove_view import Scene, foxglove_available, recording_entities
from robocell.services.mcap_files import McapLog, message_class_of
from robocell.services.zenoh_session import Keys

#: What every channel's metadata says about a recording's log times.
RECORDING_CLOCK = {"clock": "wall", "log_time": "unix ns when the recorder received the sample"}


class Recorder:
    """Subscribe to ``key`` and log every sample to ``out`` until ``close()``."""

    def __init__(self, session: zenoh.Session, out: str | Path, key: str, keys: Keys):
        self.out = Path(out)
        self.keys = keys
        self._stream = self.out.open("wb")
        self._log = McapLog(self._stream, metadata=RECORDING_CLOCK)
        self._log.metadata("robocell", {"kind": "recording", "key": key, "started_unix": repr(time.time())})
        self._scene = Scene(self._log) if foxglove_available() else None
        self._lock = threading.Lock()
        self._closed = False
        self._subscriber = session.declare_subscriber(key, self._on_sample)

    @property
    def count(self) -> int:
        return self._log.count

    def _message_class(self, key: str, encoding: str = ""):
        try:
            return message_class_of(self.keys.chunks(key), encoding)
        except RobocellError:
            return None

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key, data, stamp = str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()
        message_class = self._message_class(key, str(sample.encoding))
        message = None
        if message_class is not None:
            try:
                message = message_class.from_payload(data)
            except RobocellError:
                message = None
        with self._lock:
            if self._closed:
                return
            if message is not None:
                self._log.log(key, message, stamp)
                if self._scene is not None:
                    self._scene.update(recording_entities(message, stamp), stamp)
            else:
                self._log.log(f"{key}#raw", data, stamp, encoding="application/octet-stream")

    def close(self) -> int:
        """Stop recording, finish the file; returns the number of messages written."""
        self._subscriber.undeclare()
        with self._lock:
            self._closed = True
            self._log.finish()
            self._stream.close()
        return self._log.count
