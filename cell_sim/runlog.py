"""The MCAP log of a cell run: everything the cell sends and receives (demonstrations, the training
request and reply, the plan requests and paths, the anomaly) and the executed paths. Every channel has a
JSON schema, so Foxglove opens the file and plots the samples."""

from __future__ import annotations

import time
from pathlib import Path

from robocell.schemas import AnomalyEvent, Demonstration, RecoveryPath, RecoveryRequest, TrainReply, TrainRequest
from robocell.services.mcap_files import DEMO_TOPIC, McapLog

TOPIC_DEMO = DEMO_TOPIC
TOPIC_SCENARIO = "/cell/scenario"
TOPIC_ANOMALY = "/cell/anomaly"
TOPIC_CORRECTIVE = "/cell/recovery/corrective_demonstration"
TOPIC_REQUEST = "/cell/recovery/request"
TOPIC_PATH = "/cell/recovery/path"
TOPIC_NOMINAL_REQUEST = "/cell/nominal/request"
TOPIC_NOMINAL_PATH = "/cell/nominal/path"
TOPIC_TRAIN_REQUEST = "/cell/train/request"
TOPIC_TRAIN_REPLY = "/cell/train/reply"
#: Topics of the plan requests and paths per story phase (the learned mean path, the recovery path).
PLAN_TOPICS = {"nominal": (TOPIC_NOMINAL_REQUEST, TOPIC_NOMINAL_PATH), "recovery": (TOPIC_REQUEST, TOPIC_PATH)}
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
SCENARIO_SCHEMA = {
    "title": "Scenario",
    "type": "object",
    "description": "robocell.cell_sim.scenario.Scenario.to_dict(): objects, container, obstacle (m, rad)",
}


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
        """The whole message, then one sample message per time step (the skill store's file layout)."""
        self._clock = self._log.demonstration(demo, self._now(), topic)

    def anomaly(self, event: AnomalyEvent) -> None:
        self._log.log(TOPIC_ANOMALY, event, self._now())

    def train(self, request: TrainRequest, reply: TrainReply) -> None:
        self._log.log(TOPIC_TRAIN_REQUEST, request, self._now())
        self._log.log(TOPIC_TRAIN_REPLY, reply, self._now())

    def plan_exchange(self, phase: str, request: RecoveryRequest, path: RecoveryPath | None) -> None:
        """A plan request of ``phase`` (a key of PLAN_TOPICS) and its answer (None: it got none)."""
        request_topic, path_topic = PLAN_TOPICS[phase]
        self._log.log(request_topic, request, self._now())
        if path is not None:
            self._log.log(path_topic, path, self._now())

    def executed(self, phase: str, execution) -> None:
        """The commanded and measured tool positions of a cell_sim Execution (None: nothing ran)."""
        if execution is None or len(execution.times) == 0:
            return
        times = execution.times
        start = self._now()
        for t, c, a in zip(times, execution.commanded, execution.actual):
            record = {
                "phase": phase,
                "t": float(t),
                "commanded": [float(v) for v in c],
                "actual": [float(v) for v in a],
            }
            self._log.log_json(
                TOPIC_EXECUTED,
                "robocell.ExecutedSample",
                EXECUTED_SCHEMA,
                record,
                start + int(round((t - times[0]) * 1e9)),
            )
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
