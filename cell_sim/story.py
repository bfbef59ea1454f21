"""The whole cell story, end to end: demonstrations -> skill store -> training -> obstacle-free run ->
obstacle -> collision detected -> AnomalyEvent -> recovery request -> execution -> placed.

The story talks to the services through a *link*: ``ZenohLink`` uses the real services over Zenoh (the
skill store writes each demonstration to MCAP, the learner trains, the recovery service plans);
``InProcessLink`` runs the same training and planning code in this process (for benchmarks and quick
checks). Both are a cell_sim.recovery.Link and exchange the same schema messages, which the run log records.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from itertools import count
from pathlib import Path

import numpy as np

from robocell.cell_sim.cell import ROBOT_BASE, ROBOT_MODEL, Cell
from robocell.cell_sim.demonstrator import RecordedDemo, scripted_demonstrations
from robocell.cell_sim.executor import Execution
from robocell.cell_sim.recovery import Link, PlannedPath, Planner, Recovery, obstacle_window
from robocell.cell_sim.run import Nominal, Sensing, nominal_run, recover_run
from robocell.cell_sim.runlog import TOPIC_CORRECTIVE, RunLog
from robocell.cell_sim.scenario import Scenario
from robocell.lfd.errors import RobocellError
from robocell.lfd.skill import Skill
from robocell.schemas import (
    AnomalyEvent,
    Demonstration,
    RecoveryPath,
    RecoveryRequest,
    SkillModel,
    TrainReply,
    TrainRequest,
    ViaPoint,
)
from robocell.schemas.errors import NotFoundError, ServiceUnavailableError

SKILL = "bin_picking"
ROBOT = "gen3_lite"
SKILL_DURATION = 10.0  # s: demos are aligned by DTW within 10 s, as in the paper
RECOVERY_TIMEOUT_S = 5.0


def demo_id(demo: RecordedDemo) -> str:
    """``<name>-<digest>``: the id names the content, so a re-run against a store that keeps its data is
    acknowledged as duplicates, and a run with other demonstrations never collides with stored ones."""
    digest = hashlib.sha256()
    for array in (demo.times, demo.positions) + (() if demo.orientations is None else (demo.orientations,)):
        digest.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
    return f"{demo.name}-{digest.hexdigest()[:12]}"


#: metadata["role"] of a demonstration: an ordinary one (learned from), or the corrective one given after
#: an anomaly (its via-points steer one recovery; importing a run log leaves it out unless asked).
DEMO_ROLES = ("demonstration", "corrective")


def demonstration_message(
    demo: RecordedDemo, skill: str = SKILL, source: str = "scripted_kinesthetic", role: str = "demonstration"
) -> Demonstration:
    return Demonstration(
        skill=skill,
        demo_id=demo_id(demo),
        times=demo.times,
        positions=demo.positions,
        orientations=demo.orientations,
        source=source,
        metadata={"name": demo.name, "object_index": demo.object_index, "placed": demo.placed, "role": role},
    )


def recovery_request(
    skill: str,
    method: str,
    query_times,
    via_times,
    via_positions,
    request_id: str,
    model_version: int | None = None,
    *,
    joints=None,
    orientation=None,
) -> RecoveryRequest:
    """The RecoveryRequest of a planner call. With ``joints`` (6,) rad it asks for the joint trajectory of the
    cell's robot model (ROBOT_MODEL at ROBOT_BASE) from there; ``orientation`` (4,) (x, y, z, w) becomes the
    via-orientation at the first query time (on the via-point there, or one of its own)."""
    vias = [ViaPoint(t=float(t), position=[float(v) for v in p]) for t, p in zip(via_times, via_positions)]
    if orientation is not None:
        start = float(query_times[0])
        quaternion = [float(v) for v in orientation]
        at_start = [i for i, v in enumerate(vias) if abs(v.t - start) < 1e-9]
        if at_start:
            vias[at_start[0]] = vias[at_start[0]].model_copy(update={"orientation": quaternion})
        else:
            vias.insert(0, ViaPoint(t=start, orientation=quaternion))
    return RecoveryRequest(
        skill=skill,
        method=method,
        via_points=vias,
        query_times=[float(t) for t in query_times],
        model_version=model_version,
        request_id=request_id,
        learned_path=not vias,
        robot=None if joints is None else ROBOT_MODEL,
        robot_base=None if joints is None else list(ROBOT_BASE),
        initial_joints=None if joints is None else [float(q) for q in joints],
    )


def anomaly_event(execution: Execution, skill: str = SKILL, robot: str = ROBOT) -> AnomalyEvent:
    points = [c["point"] for c in execution.contacts]
    kind = "collision" if points else ("other" if execution.detected_by == "precontact" else "tracking_error")
    return AnomalyEvent(
        robot=robot,
        kind=kind,
        skill=skill,
        t=float(execution.stop_time),
        stamp_unix=time.time(),
        position=[float(v) for v in execution.stop_position],
        contact_points=points,
        message=execution.reason,
        metadata={
            "max_tracking_error_m": round(execution.max_tracking_error, 5),
            "detected_by": execution.detected_by,
        },
    )


class InProcessLink:
    """The services' own code in this process, without Zenoh: training through services.training.train_model
    (as the learner), planning through services.recovery.plan_recovery on the model's Skill rebuilt from its
    parameters (as the recovery service). The same messages as over Zenoh."""

    name = "in-process"

    def __init__(self):
        self.demos: list[Demonstration] = []
        self.anomalies: list[AnomalyEvent] = []
        self.models: list[SkillModel] = []  # version v at index v - 1
        self._skills: dict[int, Skill] = {}

    @property
    def model(self) -> SkillModel | None:
        """The latest model version (None before the first training)."""
        return self.models[-1] if self.models else None

    @property
    def skill(self) -> Skill | None:
        """The lfd Skill of the latest model."""
        return None if self.model is None else self._skills[self.model.version]

    def put_demo(self, demo: Demonstration) -> None:
        self.demos.append(demo)

    def train(self, request: TrainRequest) -> TrainReply:
        from robocell.services.convert import skill_of
        from robocell.services.training import train_model

        demos = [d for d in self.demos if d.skill == request.skill]
        if request.demo_ids is not None:
            by_id = {d.demo_id: d for d in demos}
            missing = [demo_id for demo_id in request.demo_ids if demo_id not in by_id]
            if missing:
                raise NotFoundError(
                    f"skill {request.skill!r} has no demonstration {missing[0]!r}", field="demo_ids", value=missing[0]
                )
            demos = [by_id[demo_id] for demo_id in request.demo_ids]
        model, reply = train_model(request, demos, version=len(self.models) + 1)
        self.models.append(model)
        self._skills[model.version] = skill_of(model)
        return reply

    def recover(self, request: RecoveryRequest, timeout: float) -> RecoveryPath:
        from robocell.services.recovery import plan_recovery

        version = request.model_version or len(self.models)
        if not 1 <= version <= len(self.models):
            raise NotFoundError(
                f"skill {request.skill!r} has no model version {version}", field="model_version", value=version
            )
        return plan_recovery(request, self.models[version - 1], self._skills[version])

    def publish_anomaly(self, event: AnomalyEvent) -> None:
        self.anomalies.append(event)


class ZenohLink:
    """The services over Zenoh through services.client.RobocellClient (the caller owns the session)."""

    name = "zenoh"

    def __init__(self, client):
        self.client = client

    def put_demo(self, demo: Demonstration) -> None:
        self.client.put_demo(demo, ack=True)

    def train(self, request: TrainRequest) -> TrainReply:
        return self.client.train(request)

    def recover(self, request: RecoveryRequest, timeout: float) -> RecoveryPath:
        try:
            return self.client.recover(request, timeout=timeout)
        except ServiceUnavailableError as exc:
            raise ServiceUnavailableError(
                f"the recovery service did not answer within {timeout} s ({exc})", field="timeout", value=timeout
            ) from None

    def publish_anomaly(self, event: AnomalyEvent) -> None:
        self.client.publish_anomaly(event)


def link_planner(
    link: Link,
    skill: str = SKILL,
    *,
    timeout: float = RECOVERY_TIMEOUT_S,
    model_version: int | None = None,
    on_exchange: Callable[[RecoveryRequest, RecoveryPath | None], None] | None = None,
) -> Planner:
    """A Planner that sends a RecoveryRequest through ``link`` and returns its RecoveryPath as arrays.

    ``model_version`` pins the model (the one just trained: "latest" is eventually consistent, and a
    shared recovery service may still hold an older version); None asks for the latest.
    """
    counter = count(1)

    def planner(method, query_times, via_times, via_positions, *, joints=None, orientation=None):
        request = recovery_request(
            skill,
            method,
            query_times,
            via_times,
            via_positions,
            f"req{next(counter)}",
            model_version,
            joints=joints,
            orientation=orientation,
        )
        started = time.perf_counter()
        try:
            answer = link.recover(request, timeout)
        except RobocellError:
            if on_exchange is not None:
                on_exchange(request, None)
            raise
        if on_exchange is not None:
            on_exchange(request, answer)
        trajectory = answer.joint_trajectory
        return PlannedPath(
            answer.times_array(),
            answer.mean_array(),
            answer.covariance_array(),
            method,
            time.perf_counter() - started,
            {"model_version": answer.model_version, "compute_time_ms": answer.compute_time_ms},
            orientations=answer.orientations_array(),
            joint_times=None if trajectory is None else np.asarray(trajectory.times, float),
            joint_positions=None if trajectory is None else np.asarray(trajectory.positions, float),
        )

    return planner


@dataclass
class Story:
    """Everything the story produced, for the printout, the JSON, the log and the figure."""

    scenario: Scenario
    method: str
    via_source: str
    link: str
    detect: str = "contact"
    demos: list[RecordedDemo] = field(default_factory=list)
    train: TrainReply | None = None
    obstacle_free: Nominal | None = None
    nominal: Nominal | None = None
    anomaly: AnomalyEvent | None = None
    recovery: Recovery | None = None
    steps: dict[str, float] = field(default_factory=dict)
    sensing: Sensing | None = None

    def summary(self) -> dict:
        """The JSON report: {"method", "nominal": {"collided", ...}, "recovered": {"collided", "placed",
        "min_clearance_m", ...}, ...}."""
        nominal = self.nominal.execution if self.nominal is not None else None
        recovery = self.recovery
        executed = recovery.execution if recovery is not None else None
        return {
            "method": self.method,
            "via_source": self.via_source,
            "via_source_note": VIA_NOTES[self.via_source],
            "detect": self.detect,
            "link": self.link,
            "scenario": self.scenario.to_dict(),
            "demonstrations": [
                {
                    "name": d.name,
                    "demo_id": demo_id(d),
                    "duration_s": round(float(d.times[-1]), 3),
                    "samples": len(d.times),
                    "object_index": d.object_index,
                    "placed": d.placed,
                }
                for d in self.demos
            ],
            "training": None if self.train is None else self.train.model_dump(mode="json"),
            "obstacle_free": None
            if self.obstacle_free is None
            else {
                "collided": self.obstacle_free.collided,
                "placed": self.obstacle_free.placed,
                "max_tracking_error_m": _round(self.obstacle_free.execution.max_tracking_error)
                if self.obstacle_free.execution
                else None,
                "fault": None if self.obstacle_free.fault is None else self.obstacle_free.fault.to_dict(),
            },
            "nominal": {
                "collided": bool(nominal is not None and nominal.collided),
                "status": None if nominal is None else nominal.status,
                "stop_time_s": None if nominal is None else _round(nominal.stop_time),
                "contact_points": [] if nominal is None else nominal.contacts,
                "detection": None if nominal is None else nominal.reason,
                "detected_by": None if nominal is None else nominal.detected_by,
                "placed": bool(self.nominal is not None and self.nominal.placed),
                "yaw_error_deg": None if self.nominal is None else _degrees(self.nominal.yaw_error_rad),
                "stretched_duration_s": None if self.nominal is None else _round(self.nominal.stretched_duration_s),
                "anomaly_published": self.anomaly is not None,
                "fault": None if self.nominal is None or self.nominal.fault is None else self.nominal.fault.to_dict(),
            },
            "recovered": {
                "status": None if recovery is None else recovery.status,
                "reason": None if recovery is None else recovery.reason,
                "collided": bool(executed is not None and executed.collided),
                "contact_steps": 0 if executed is None else executed.contact_steps,
                "placed": bool(recovery is not None and recovery.placed),
                "oriented": bool(recovery is not None and recovery.oriented),
                "yaw_error_deg": None if recovery is None else _degrees(recovery.yaw_error_rad),
                "joint_trajectory": bool(
                    recovery is not None and recovery.path and recovery.path.joint_positions is not None
                ),
                "min_clearance_m": None if executed is None else _round(executed.min_clearance),
                "max_tracking_error_m": None if executed is None else _round(executed.max_tracking_error),
                "retreat_time_s": None if recovery is None else _round(recovery.retreat_time),
                "route": None if recovery is None else recovery.route,
                "planned_duration_s": None if recovery is None else _round(recovery.planned_duration_s),
                "stretched_duration_s": None if recovery is None else _round(recovery.stretched_duration_s),
                "via_points": None
                if recovery is None or recovery.via is None
                else {
                    "times": [_round(t) for t in recovery.via.times],
                    "positions": np.round(recovery.via.positions, 4).tolist(),
                },
                "fault": None if recovery is None or recovery.fault is None else recovery.fault.to_dict(),
            },
            "perception": self.perception_summary(),
            "steps_s": {k: round(v, 3) for k, v in self.steps.items()},
        }

    def perception_summary(self) -> dict | None:
        """What the cameras estimated after the grasp, its error against the scenario (scoring only), and
        the time per frame of every look."""
        if self.sensing is None:
            return None
        from robocell.cell_sim.perception import estimate_errors

        seen = self.nominal.perception if self.nominal is not None else None
        return {
            "cameras": [c.name for c in self.scenario.cameras],
            "estimates": [] if seen is None else [obstacle_dict(o) for o in seen.estimates],
            "estimate_errors": None if seen is None else estimate_errors(seen.estimates, list(self.scenario.obstacles)),
            "looks": len(self.sensing.looks),
            "frame_ms": [round(ms, 1) for ms in self.sensing.frame_ms],
        }


#: How the report names each via-point source.
VIA_NOTES = {
    "corrective": "a corrective demonstration over the obstacle, as in the paper",
    "perception": "the obstacles the cameras estimated",
    "geometry": "oracle: the scenario's true obstacles (for comparison; a real cell does not know them)",
}


def obstacle_dict(obstacle) -> dict:
    return {
        "position": [round(v, 4) for v in obstacle.position],
        "size": [round(v, 4) for v in obstacle.size],
        "yaw": round(obstacle.yaw, 4),
    }


def run_story(
    scenario: Scenario,
    link: Link,
    *,
    log: RunLog,
    method: str = "mpgpr",
    via_source: str = "corrective",
    detect: str = "contact",
    seed: int = 0,
    gui: bool = False,
    progress: Callable[[str], None] = lambda text: None,
    recovery_timeout: float = RECOVERY_TIMEOUT_S,
) -> Story:
    """Run the story through ``link``; ``log`` records the messages and executed paths. The cameras are
    used for via-points from perception and for pre-contact detection."""
    story = Story(scenario, method, via_source, link.name, detect)
    log.scenario(scenario.to_dict())

    def step(name):
        return _Step(story, name, progress)

    with step("demonstrations"):
        story.demos = scripted_demonstrations(scenario, seed=seed)
    messages = [demonstration_message(demo) for demo in story.demos]
    with step("store"):
        for message in messages:
            link.put_demo(message)
            log.demonstration(message)
    with step("train"):
        # Exactly this run's demonstrations: a store that keeps its data may hold other runs' too.
        request = TrainRequest(skill=SKILL, duration=SKILL_DURATION, seed=seed, demo_ids=[m.demo_id for m in messages])
        story.train = link.train(request)
        log.train(request, story.train)
    version = story.train.version
    nominal_planner = link_planner(
        link, timeout=recovery_timeout, model_version=version, on_exchange=partial(log.plan_exchange, "nominal")
    )
    with step("obstacle_free_run"):
        with Cell(scenario.without_obstacle(), gui=gui) as cell:
            story.obstacle_free = nominal_run(cell, nominal_planner, method, SKILL_DURATION)
        log.executed("obstacle_free", story.obstacle_free.execution)
    if not scenario.obstacles:
        return story
    if via_source == "perception" or detect == "precontact":
        with step("background"):
            story.sensing = Sensing(scenario, np.random.default_rng(seed + 2))
    with Cell(scenario, gui=gui) as cell:
        with step("nominal_run"):
            story.nominal = nominal_run(
                cell, nominal_planner, method, SKILL_DURATION, detect=detect, sensing=story.sensing
            )
        execution = story.nominal.execution
        if story.sensing is not None:
            log.perception("nominal", story.perception_summary())
        log.executed("nominal", execution)
        if execution is None or execution.status != "anomaly":
            return story
        with step("anomaly_published"):
            story.anomaly = anomaly_event(execution)
            link.publish_anomaly(story.anomaly)
            log.anomaly(story.anomaly)
        with step("recovery"):
            planner = link_planner(
                link,
                timeout=recovery_timeout,
                model_version=version,
                on_exchange=partial(log.plan_exchange, "recovery"),
            )
            story.recovery = recover_run(
                cell, planner, method, story.nominal, via_source, np.random.default_rng(seed + 1), SKILL_DURATION
            )
        via = story.recovery.via
        if via is not None and via.corrective is not None:
            log.demonstration(
                demonstration_message(via.corrective, source="scripted_corrective", role="corrective"),
                TOPIC_CORRECTIVE,
            )
        log.executed("recovery", story.recovery.execution)
        for name, seconds in story.recovery.timings.items():
            story.steps[f"recovery.{name}"] = seconds
    return story


class _Step:
    """Times one step of the story and reports it."""

    def __init__(self, story: Story, name: str, progress):
        self.story, self.name, self.progress = story, name, progress

    def __enter__(self):
        self.progress(f"{self.name} ...")
        self.started = time.perf_counter()

    def __exit__(self, *exc):
        self.story.steps[self.name] = time.perf_counter() - self.started


def story_figure(story: Story, path: str | Path) -> Path:
    """The Figure-7-like PNG of a story."""
    from robocell.cell_sim.figure import plot_recovery

    nominal = story.nominal
    recovery = story.recovery
    obstacles = story.scenario.obstacles  # every one: the time panels show where the path passes over any
    window = obstacle_window(nominal.path.times, nominal.path.mean, obstacles) if nominal and obstacles else None
    executed = []
    if nominal is not None and nominal.execution is not None:
        executed.append(
            (
                "executed (nominal, collided)" if nominal.collided else "executed (nominal)",
                nominal.execution.times,
                nominal.execution.actual,
            )
        )
    if recovery is not None and recovery.execution is not None:
        executed.append(("executed (recovery)", recovery.execution.times, recovery.execution.actual))
    demos = [(d.times * SKILL_DURATION / d.times[-1], d.positions) for d in story.demos]
    path_recovered = recovery.path if recovery is not None else None
    return plot_recovery(
        path,
        demos=demos,
        nominal_times=nominal.path.times,
        nominal_mean=nominal.path.mean,
        obstacle_window=window,
        obstacle_height=max(o.height for o in obstacles) if obstacles else None,
        via_times=recovery.via.times if recovery and recovery.via else None,
        via_positions=recovery.via.positions if recovery and recovery.via else None,
        recovered_times=path_recovered.times if path_recovered else None,
        recovered_mean=path_recovered.mean if path_recovered else None,
        recovered_covariance=path_recovered.covariance if path_recovered else None,
        executed=executed,
        stop_time=nominal.execution.stop_time if nominal.execution is not None else None,
        title=f"{story.method}: recovery ({story.via_source} via-points, {story.detect} detection)",
        footprints=_footprints(story),
    )


def _footprints(story: Story) -> list | None:
    """The true obstacles and the cameras' estimates for the figure's top view (None: no cameras)."""
    if story.sensing is None:
        return None
    true = [(f"true box {i + 1}", o.footprint(), o.height) for i, o in enumerate(story.scenario.obstacles)]
    seen = story.nominal.perception if story.nominal is not None else None
    estimated = (
        []
        if seen is None
        else [(f"estimated box {i + 1}", o.footprint(), o.height) for i, o in enumerate(seen.estimates)]
    )
    return true + estimated


def _degrees(radians: float | None):
    return None if radians is None else round(float(np.degrees(radians)), 3)


def _round(value, digits: int = 5):
    if value is None:
        return None
    value = float(value)
    return round(value, digits) if np.isfinite(value) else None
