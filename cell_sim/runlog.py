"""The MCAP log of a cell run: everything the cell sends and receives (demonstrations, the training
request and reply, the plan requests and paths, the anomaly) and the executed paths. Every robocell
channel has a JSON schema, so Foxglove opens the file and plots the samples.

With the foxglove extra the log also holds Foxglove's well-known schemas for the 3D panel: the cell as a
``foxglove.SceneUpdate`` on /cell/scene (table, pedestal, objects, container, obstacles, the learned and
recovered paths with their band, via-points, contacts; once the cameras have looked, the estimated
obstacles beside the true ones) and ``foxglove.FrameTransforms`` of the arm's
URDF links on /tf while it moves. A ``live`` view (services.foxglove_view.LiveView) serves every channel
over Foxglove's WebSocket protocol as it is written.

Log times are the cell's clock in Unix nanoseconds (channel metadata ``clock: cell``): they start at the wall
clock when the log opens and never go back; an event is stamped when it is logged, the samples of a
demonstration or an execution at the time their phase was logged plus their skill time, and what comes after
them after them, so that playback runs at the cell's pace. The log therefore runs ahead of the wall clock by
the phases' durations (a 16-21 s demo spans 85-88 s): it is for playing a run back, not for lining it up with
another recording by time."""

from __future__ import annotations

import time
from pathlib import Path

from robocell.schemas import AnomalyEvent, Demonstration, RecoveryPath, RecoveryRequest, TrainReply, TrainRequest
from robocell.services.foxglove_view import SCENE_COLORS, SCENE_TOPIC, Scene, foxglove_available
from robocell.services.mcap_files import CORRECTIVE_DEMO_TOPIC, DEMO_TOPIC, McapLog

TOPIC_DEMO = DEMO_TOPIC
TOPIC_SCENARIO = "/cell/scenario"
TOPIC_ANOMALY = "/cell/anomaly"
TOPIC_CORRECTIVE = CORRECTIVE_DEMO_TOPIC
TOPIC_REQUEST = "/cell/recovery/request"
TOPIC_PATH = "/cell/recovery/path"
TOPIC_NOMINAL_REQUEST = "/cell/nominal/request"
TOPIC_NOMINAL_PATH = "/cell/nominal/path"
TOPIC_TRAIN_REQUEST = "/cell/train/request"
TOPIC_TRAIN_REPLY = "/cell/train/reply"
#: Topics of the plan requests and paths per story phase (the learned mean path, the recovery path).
PLAN_TOPICS = {"nominal": (TOPIC_NOMINAL_REQUEST, TOPIC_NOMINAL_PATH), "recovery": (TOPIC_REQUEST, TOPIC_PATH)}
TOPIC_EXECUTED = "/cell/executed"
TOPIC_SCENE = SCENE_TOPIC
TOPIC_TF = "/tf"
#: What every channel's metadata says about its log times.
CLOCK_METADATA = {
    "clock": "cell",
    "log_time": "unix ns from the wall clock when the log opened, never going back: demonstration and execution "
    "samples at their phase's log time + skill time, what follows them after them (ahead of the wall clock)",
}
TOPIC_PERCEPTION = "/cell/perception/obstacles"
PERCEPTION_SCHEMA = {
    "title": "PerceivedObstacles",
    "type": "object",
    "description": "the obstacles the cameras estimated (oriented boxes: position m, size m, yaw rad), their "
    "error against the scenario (scoring only), the time per frame (ms)",
}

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
_XY = {
    "type": "array",
    "items": {"type": "number"},
    "minItems": 2,
    "maxItems": 2,
    "description": "x, y on the table, m",
}
SCENARIO_SCHEMA = {
    "title": "Scenario",
    "type": "object",
    "description": "robocell.cell_sim.scenario.Scenario.to_dict()",
    "properties": {
        "name": {"type": "string"},
        "objects": {"type": "array", "items": _XY, "description": "object centres on the table"},
        "object_yaws": {"type": "array", "items": {"type": "number"}, "description": "object yaws about +z, rad"},
        "container": {**_XY, "description": "container centre, m"},
        "slot_yaw": {"type": "number", "description": "yaw the placed object must lie at (modulo a quarter turn), rad"},
        "obstacles": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "position": {**_XY, "description": "centre on the table, m"},
                    "size": {"type": "array", "items": {"type": "number"}, "description": "length, width, height, m"},
                    "yaw": {"type": "number", "description": "rad"},
                },
            },
        },
        "pick_index": {"type": "integer", "description": "the object the story picks"},
        "cameras": {"type": "array", "items": {"type": "object"}, "description": "depth cameras"},
        "sensor": {"type": "object", "description": "depth sensor model"},
    },
    "required": ["objects", "container", "obstacles"],
}


class RunLog:
    """Open an MCAP file and log the story's messages in the order they happen."""

    def __init__(self, path: str | Path, *, live=None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = self.path.open("wb")
        self._log = McapLog(self._stream, metadata=CLOCK_METADATA, mirror=live)
        self._clock = time.time_ns()
        self._scene = foxglove_available()
        self._scene_state = Scene(self._log)

    def _update_scene(self, entities: dict[str, object], stamp_ns: int) -> None:
        self._scene_state.update(entities, stamp_ns)

    def _now(self) -> int:
        # Strictly increasing log times, even for messages logged within one clock tick.
        self._clock = max(time.time_ns(), self._clock + 1)
        return self._clock

    def scenario(self, scenario_dict: dict) -> None:
        stamp = self._now()
        self._log.log_json(TOPIC_SCENARIO, "robocell.Scenario", SCENARIO_SCHEMA, scenario_dict, stamp)
        if self._scene:
            self._update_scene(cell_entities(scenario_dict, stamp), stamp)

    def demonstration(self, demo: Demonstration, topic: str = TOPIC_DEMO) -> None:
        """The whole message, then one sample message per time step (the skill store's file layout)."""
        self._clock = self._log.demonstration(demo, self._now(), topic)

    def anomaly(self, event: AnomalyEvent) -> None:
        stamp = self._now()
        self._log.log(TOPIC_ANOMALY, event, stamp)
        if self._scene and event.contact_points:
            from robocell.services.foxglove_view import points_entity

            contacts = points_entity("contacts", event.contact_points, stamp, SCENE_COLORS["contacts"])
            self._update_scene({"contacts": contacts}, stamp)

    def train(self, request: TrainRequest, reply: TrainReply) -> None:
        self._log.log(TOPIC_TRAIN_REQUEST, request, self._now())
        self._log.log(TOPIC_TRAIN_REPLY, reply, self._now())

    def plan_exchange(self, phase: str, request: RecoveryRequest, path: RecoveryPath | None) -> None:
        """A plan request of ``phase`` (a key of PLAN_TOPICS) and its answer (None: it got none)."""
        request_topic, path_topic = PLAN_TOPICS[phase]
        self._log.log(request_topic, request, self._now())
        if path is None:
            return
        stamp = self._now()
        self._log.log(path_topic, path, stamp)
        if self._scene:
            from robocell.services.foxglove_view import path_entity, points_entity

            path_id, via_id = f"{phase}_path", f"{phase}_via_points"
            entities = {
                path_id: path_entity(path_id, path.mean_array(), path.covariance_array(), stamp, SCENE_COLORS[phase]),
                via_id: points_entity(
                    via_id,
                    [v.position for v in request.via_points if v.position is not None],
                    stamp,
                    SCENE_COLORS["via_points"],
                ),
            }
            self._update_scene(entities, stamp)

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
        if self._scene:
            self._arm_transforms(execution, start)
            from robocell.services.foxglove_view import path_entity

            name = f"executed_{phase}"
            executed = path_entity(name, execution.actual, None, self._clock, SCENE_COLORS["executed"])
            self._update_scene({name: executed}, self._clock)

    def _arm_transforms(self, execution, start_ns: int) -> None:
        """FrameTransforms world -> each URDF link at every recorded sample of an execution."""
        from robocell.services.foxglove_view import WORLD, frame_transforms

        if len(execution.link_poses) == 0:
            return
        for t, poses in zip(execution.times, execution.link_poses):
            edges = [(WORLD, name, pose[:3], pose[3:]) for name, pose in zip(execution.link_names, poses)]
            stamp = start_ns + int(round((t - execution.times[0]) * 1e9))
            self._log.log_foxglove(TOPIC_TF, frame_transforms(edges, stamp), stamp)

    def perception(self, phase: str, summary: dict) -> None:
        """What the cameras estimated in ``phase`` (Story.perception_summary()); the scene gets the estimated
        boxes as the entity ``estimated_obstacles``, beside the true ``obstacles``."""
        stamp = self._now()
        self._log.log_json(
            TOPIC_PERCEPTION, "robocell.PerceivedObstacles", PERCEPTION_SCHEMA, {"phase": phase, **summary}, stamp
        )
        if self._scene:
            from robocell.services.foxglove_view import box_entity

            entity = box_entity(
                "estimated_obstacles",
                estimated_boxes(summary["estimates"]),
                stamp,
                metadata={"source": f"the cameras' estimate ({phase})", "boxes": str(len(summary["estimates"]))},
            )
            self._update_scene({"estimated_obstacles": entity}, stamp)

    def metadata(self, name: str, data: dict) -> None:
        self._log.metadata(name, {k: str(v) for k, v in data.items()})

    @property
    def count(self) -> int:
        return self._log.count

    def close(self) -> None:
        if not self._stream.closed:
            self._log.finish()
            self._stream.close()


def cell_boxes(scenario_dict: dict) -> dict[str, list[tuple]]:
    """The cell's fixed parts as boxes ``(size (3,) m, centre (3,) m, yaw rad, rgba)`` by part name:
    table, pedestal, objects, container (floor and walls), obstacles. One source for the Foxglove scene
    and the scene figure (cell_sim.scene_figure)."""
    from robocell.cell_sim.cell import (
        OBJECT_HALF,
        PEDESTAL_HEIGHT,
        PEDESTAL_SIZE,
        TABLE_CENTRE,
        TABLE_SIZE,
        container_parts,
    )

    c = SCENE_COLORS
    cx, cy = scenario_dict["container"]
    container = [
        (tuple(2 * h for h in half), (cx + off[0], cy + off[1], off[2]), 0.0, c["container"])
        for half, off in container_parts()
    ]
    cube = (2 * OBJECT_HALF,) * 3
    return {
        "table": [(TABLE_SIZE, TABLE_CENTRE, 0.0, c["table"])],
        "pedestal": [(PEDESTAL_SIZE, (0.0, 0.0, PEDESTAL_HEIGHT / 2), 0.0, c["pedestal"])],
        "objects": [(cube, (x, y, OBJECT_HALF), 0.0, c["objects"]) for x, y in scenario_dict["objects"]],
        "container": container,
        "obstacles": [
            (o["size"], (o["position"][0], o["position"][1], o["size"][2] / 2), o["yaw"], c["obstacles"])
            for o in scenario_dict["obstacles"]
        ],
    }


def estimated_boxes(estimates: list[dict]) -> list[tuple]:
    """Boxes ``(size, centre, yaw, rgba)`` of the cameras' estimates (story.obstacle_dict records)."""
    rgba = SCENE_COLORS["estimated_obstacles"]
    return [(e["size"], (e["position"][0], e["position"][1], e["size"][2] / 2), e["yaw"], rgba) for e in estimates]


def cell_entities(scenario_dict: dict, stamp_ns: int) -> dict[str, object]:
    """Scene entities (foxglove.SceneEntity) of the cell's fixed parts, by id; the obstacles are marked as
    the scenario's ground truth."""
    from robocell.services.foxglove_view import box_entity

    truth = {"obstacles": {"source": "the scenario (ground truth)"}}
    return {
        name: box_entity(name, parts, stamp_ns, metadata=truth.get(name))
        for name, parts in cell_boxes(scenario_dict).items()
    }
