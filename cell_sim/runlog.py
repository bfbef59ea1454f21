"""The MCAP log of a cell run: demonstrations, the anomaly, the recovery request and path, the executed
path. Every channel has a JSON schema, so Foxglove opens the file and plots the samples."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from schemas import AnomalyEvent, Demonstration, RecoveryPath, RecoveryRequest
from services.mcap_files import SAMPLE_SCHEMA, McapLog

TOPIC_DEMO = "/robocell/demonstration"
TOPIC_SCENARIO = "/cell/scenario"
TOPIC_ANOMALY = "/cell/anomaly"
TOPIC_CORRECTIVE = "/cell/recovery/corrective_demonstration"
TOPIC_REQUEST = "/cell/recovery/request"
TOPIC_PATH = "/cell/recovery/path"
TOPIC_EXECUTED = "/cell/executed"

EXECUTED_SCHEMA = {
    "title": "ExecutedSample",
    "type": "object",
    "properties": {
        "phase": {"type": "string", "description": "nominal | recovery | obstacle_free"},
        "t": {"type": "number", "description": "skill time, s"},
        "commanded": {"type": "array", "items": {"type": "number"}, "description": "tool target, m"},
        "actual": {"type": "array", "items": {"type": "number"}, "description": "measured tool position, m"},
    },
    "required": ["phase", "t", "commanded", "actual"],
}
SCENARIO_SCHEMA = {"title": "Scenario", "type": "object",
                   "description": "cell_sim.scenario.Scenario.to_dict(): objects, container, obstacle (m, rad)"}


class RunLog:
    """Open an MCAP file and log the story's messages in the order they happen."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = self.path.open("wb")
        self._log = McapLog(self._stream)
        self._clock = time.time_ns()

    def _now(self) -> int:
        # Strictly increasing log times, even for messages logged within one clock tick.
        self._clock = max(time.time_ns(), self._clock + 1)
        return self._clock

    def scenario(self, scenario_dict: dict) -> None:
        self._log.log_json(TOPIC_SCENARIO, "robocell.Scenario", SCENARIO_SCHEMA, scenario_dict, self._now())

    def demonstration(self, demo: Demonstration, topic: str = TOPIC_DEMO) -> None:
        start = self._now()
        self._log.log(topic, demo, start)
        for t, p in zip(demo.times, demo.positions):
            self._log.log_json(f"{topic}/samples", "robocell.DemoSample", SAMPLE_SCHEMA, {"t": t, "position": p},
                               start + int(round(t * 1e9)))
        self._clock = start + int(round(demo.times[-1] * 1e9))

    def anomaly(self, event: AnomalyEvent) -> None:
        self._log.log(TOPIC_ANOMALY, event, self._now())

    def recovery_request(self, request: RecoveryRequest) -> None:
        self._log.log(TOPIC_REQUEST, request, self._now())

    def recovery_path(self, path: RecoveryPath) -> None:
        self._log.log(TOPIC_PATH, path, self._now())

    def executed(self, phase: str, times: np.ndarray, commanded: np.ndarray, actual: np.ndarray) -> None:
        if len(times) == 0:
            return
        start = self._now()
        for t, c, a in zip(times, commanded, actual):
            record = {"phase": phase, "t": float(t), "commanded": [float(v) for v in c],
                      "actual": [float(v) for v in a]}
            self._log.log_json(TOPIC_EXECUTED, "robocell.ExecutedSample", EXECUTED_SCHEMA, record,
                               start + int(round((t - times[0]) * 1e9)))
        self._clock = start + int(round((times[-1] - times[0]) * 1e9))

    def metadata(self, name: str, data: dict) -> None:
        self._log.metadata(name, {k: str(v) for k, v in data.items()})

    @property
    def count(self) -> int:
        return self._log.count

    def close(self) -> None:
        if not self._stream.closed:
            self._log.finish()
            self._stream.close()
