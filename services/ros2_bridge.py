"""The ROS 2 bridge: robocell's cell as a ROS 2 node speaking rmw_zenoh's protocol on the same Zenoh session.

No ROS installation is involved. The bridge declares what an rmw_zenoh node declares (rmw_zenoh's
docs/design.md): data keys ``<domain>/<topic>/<DDS type name>/<type hash>``, liveliness tokens
``@ros2_lv/<domain>/<session id>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node>/...`` that
make ``ros2 topic list`` and ``ros2 service list`` show its endpoints, CDR payloads, and on every
publication, request and reply the attachment (sequence number, source timestamp, GID). Types and
hashes come from services.ros2_types.

What the node offers (names under the bridge's namespace, TOPICS):

- ``/robocell/plan_recovery`` (robocell_msgs/srv/PlanRecovery): a recovery path through via-points,
  asked of the recovery service;
- ``/robocell/recovery_path`` (nav_msgs/msg/Path): every path that service call answered, for other
  nodes (rviz) to show;
- ``/robocell/anomalies`` (robocell_msgs/msg/Anomaly): the cell's anomaly events;
- ``/robocell/demo_pose`` (geometry_msgs/msg/PoseStamped) with ``/robocell/demo_marker``
  (std_msgs/msg/String ``start [skill]`` / ``stop``): the poses between a start and a stop become one
  demonstration, sent to the skill store; ``/robocell/demo_status`` (std_msgs/msg/String) says what became
  of each (``recording <skill>``, ``stored <demo id> of <skill> (<n> poses)``, or ``refused: <why>``).
"""

from __future__ import annotations

import logging
import os
import struct
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
import zenoh

from robocell.lfd.errors import InputError, RobocellError, ViaPointError
from robocell.schemas import AnomalyEvent, Demonstration, ErrorReply, RecoveryPath, RecoveryRequest
from robocell.schemas.limits import is_name
from robocell.services import ros2_types
from robocell.services.bags import STRING, parse_marker
from robocell.services.client import QUERY_TIMEOUT_S, RobocellClient
from robocell.services.runtime import Service
from robocell.services.zenoh_session import DEFAULT_CELL

log = logging.getLogger("robocell.services.ros2_bridge")

ADMIN_SPACE = "@ros2_lv"
PATH = "nav_msgs/msg/Path"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
ANOMALY = "robocell_msgs/msg/Anomaly"
PLAN_RECOVERY = "robocell_msgs/srv/PlanRecovery"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
#: How long a skill version whose space the store would not tell is planned as Cartesian before it is asked
#: again (s): a store that was away, or an identity that may not read demonstrations (each ask costs queries).
SPACE_RETRY_S = 60.0
#: Topic and service names (relative to the namespace) and their types.
TOPICS = {
    "recovery_path": ("robocell/recovery_path", PATH),
    "recovery_joint_trajectory": ("robocell/recovery_joint_trajectory", JOINT_TRAJECTORY),
    "anomalies": ("robocell/anomalies", ANOMALY),
    "demo_pose": ("robocell/demo_pose", POSE_STAMPED),
    "demo_marker": ("robocell/demo_marker", STRING),
    "plan_recovery": ("robocell/plan_recovery", PLAN_RECOVERY),
    "demo_status": ("robocell/demo_status", STRING),
}
#: rmw_zenoh's compact QoS of a default endpoint (reliable, volatile, keep last 10).
DEFAULT_QOS = "::,10:,:,:,,"
DEFAULT_NODE = "robocell"
DEFAULT_FRAME = "base_link"
GID_BYTES = 16


def mangle(name: str) -> str:
    """A name in a liveliness token: every ``/`` becomes ``%`` (``%`` alone when empty or ``/``)."""
    return name.rstrip("/").replace("/", "%") or "%"


def mangled_namespace(namespace: str) -> str:
    """A namespace given without its slashes (``cellA``, or empty for the root) as a liveliness token chunk:
    the absolute name mangled, ``%cellA`` (``%`` for the root), as an rmw_zenoh node in /cellA declares it."""
    return mangle(f"/{namespace}")


def attachment(sequence: int, stamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's attachment: int64 sequence number, int64 source timestamp (ns), GID length, GID."""
    return struct.pack("<qqB", sequence, stamp_ns, len(gid)) + gid


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, timestamp ns, GID) of an attachment; InputError when it is malformed."""
    if len(data) < 17 or len(data) < 17 + data[16]:
        raise InputError(f"an rmw_zenoh attachment is 17+ bytes, got {len(data)}", field="attachment", value=len(data))
    sequence, stamp = struct.unpack_from("<qq", data)
    return sequence, stamp, bytes(data[17 : 17 + data[16]])


def stamp_of(types, seconds: float):
    sec = int(np.floor(seconds))
    return types["builtin_interfaces/msg/Time"](sec=sec, nanosec=min(int(round((seconds - sec) * 1e9)), 999_999_999))


@dataclass
class Endpoint:
    """One ROS 2 entity of the node: kind MP/MS/SS/SC, fully qualified name, type."""

    kind: str
    name: str
    typename: str
    entity_id: int
    gid: bytes = field(default_factory=lambda: os.urandom(GID_BYTES))
    sequence: int = 0

    def key(self, domain: int) -> str:
        return (
            f"{domain}/{self.name.lstrip('/')}/{ros2_types.dds_type_name(self.typename)}/"
            f"{ros2_types.type_hash(self.typename)}"
        )

    def token(self, domain: int, session_id: str, node_id: int, namespace: str, node: str) -> str:
        return (
            f"{ADMIN_SPACE}/{domain}/{session_id}/{node_id}/{self.entity_id}/{self.kind}/%/{mangled_namespace(namespace)}/"
            f"{node}/{mangle(self.name)}/{ros2_types.dds_type_name(self.typename)}/"
            f"{ros2_types.type_hash(self.typename)}/{DEFAULT_QOS}"
        )

    def next_attachment(self) -> bytes:
        self.sequence += 1
        return attachment(self.sequence, time.time_ns(), self.gid)


def _optional_matrix(values, field: str) -> list[list[float]] | None:
    """A robocell_msgs 3 x 3 matrix field (float64[]: empty, or 9 values row-major) as rows, or None."""
    if len(values) == 0:
        return None
    if len(values) != 9:
        raise ViaPointError(
            f"{field} needs 9 values (3 x 3, row-major) or none, got {len(values)}", field=field, value=len(values)
        )
    return np.asarray(values, dtype=float).reshape(3, 3).tolist()


def via_point_data(via, field: str) -> dict:
    """robocell's ViaPoint data of a robocell_msgs/ViaPoint ``via``, whose place in the request is ``field``
    (``via_points[i]``): its position, and its covariance, orientation and orientation covariance when given
    (the sequences that stand for optional fields: empty, or 9 values, or one quaternion)."""
    data = {"t": via.t, "position": [via.position.x, via.position.y, via.position.z]}
    covariance = _optional_matrix(via.covariance, f"{field}.covariance")
    if covariance is not None:
        data["covariance"] = covariance
    if len(via.orientation) > 1:
        raise ViaPointError(
            f"{field}.orientation holds one quaternion or none, got {len(via.orientation)}",
            field=f"{field}.orientation",
            value=len(via.orientation),
        )
    if len(via.orientation):
        q = via.orientation[0]
        data["orientation"] = [q.x, q.y, q.z, q.w]
    orientation_covariance = _optional_matrix(via.orientation_covariance, f"{field}.orientation_covariance")
    if orientation_covariance is not None:
        data["orientation_covariance"] = orientation_covariance
    return data


class Ros2Bridge(Service):
    """The cell as the ROS 2 node ``node`` in ``namespace`` on ROS domain ``domain``.

    Paths are published in ``frame``; a demonstration started without a skill in its marker goes to
    ``skill`` (None: such a demonstration is refused, with a log line).
    """

    name = "ros2_bridge"

    def __init__(
        self,
        session: zenoh.Session,
        cell: str = DEFAULT_CELL,
        *,
        domain: int = 0,
        namespace: str = "",
        node: str = DEFAULT_NODE,
        frame: str = DEFAULT_FRAME,
        skill: str | None = None,
        timeout: float = QUERY_TIMEOUT_S,
    ):
        super().__init__(session, cell)
        self.types = ros2_types.typestore().types
        self.client = RobocellClient(session, cell, timeout)
        self.domain, self.namespace, self.node, self.frame, self.skill = (
            domain,
            namespace.strip("/"),
            node,
            frame,
            skill,
        )
        kinds = {
            "recovery_path": "MP",
            "recovery_joint_trajectory": "MP",
            "anomalies": "MP",
            "demo_pose": "MS",
            "demo_marker": "MS",
            "plan_recovery": "SS",
            "demo_status": "MP",
        }
        self.endpoints = {
            role: Endpoint(kinds[role], self.qualified(name), typename, entity_id)
            for entity_id, (role, (name, typename)) in enumerate(TOPICS.items(), start=1)
        }
        self._tokens: list = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._recording: tuple[str, list] | None = None  # (skill, [(stamp s, position, quaternion, frame)])
        # (skill, model version) -> (its demonstrations' space, or None when the store would not tell; when)
        self._spaces: dict[tuple[str, int], tuple[str | None, float]] = {}
        self._lock = threading.Lock()
        self._workers: ThreadPoolExecutor | None = None
        self.stored: list[str] = []  # demo ids the store acknowledged, oldest first

    def qualified(self, name: str) -> str:
        return f"/{self.namespace}/{name}" if self.namespace else f"/{name}"

    # -- declaration ------------------------------------------------------------------------------
    def declare(self) -> None:
        self._workers = ThreadPoolExecutor(max_workers=1, thread_name_prefix=self.name)
        for role in ("recovery_path", "recovery_joint_trajectory", "anomalies", "demo_status"):
            publisher = self.session.declare_publisher(self.endpoints[role].key(self.domain))
            self._publishers[role] = publisher
            self._declared.append(publisher)
        self.subscriber(self.endpoints["demo_pose"].key(self.domain), self._on_pose)
        self.subscriber(self.endpoints["demo_marker"].key(self.domain), self._on_marker)
        self.subscriber(self.keys.anomaly("*"), self._on_anomaly)
        self._declared.append(
            self.session.declare_queryable(
                self.endpoints["plan_recovery"].key(self.domain),
                lambda query: self._workers.submit(self._answer_plan, query),
                complete=True,
            )
        )
        session_id, node_id = str(self.session.info.zid()), 0
        liveliness = self.session.liveliness()
        node_token = (
            f"{ADMIN_SPACE}/{self.domain}/{session_id}/{node_id}/{node_id}/NN/%/{mangled_namespace(self.namespace)}/"
            f"{self.node}"
        )
        self._tokens = [liveliness.declare_token(node_token)]
        for endpoint in self.endpoints.values():
            key = endpoint.token(self.domain, session_id, node_id, self.namespace, self.node)
            self._tokens.append(liveliness.declare_token(key))

    def close(self) -> None:
        """Tokens first (ROS nodes stop seeing the endpoints), then the queued calls, then the rest."""
        for token in self._tokens:
            token.undeclare()
        self._tokens.clear()
        if self._workers is not None:
            self._workers.shutdown(wait=True)
            self._workers = None
        super().close()

    def publish(self, role: str, message) -> None:
        endpoint = self.endpoints[role]
        data = ros2_types.serialize(message, endpoint.typename)
        self._publishers[role].put(data, attachment=endpoint.next_attachment())

    # -- messages ---------------------------------------------------------------------------------
    def _point(self, values) -> object:
        xyz = [float(v) for v in list(values)[:3]] + [0.0] * max(0, 3 - len(values))
        return self.types["geometry_msgs/msg/Point"](*xyz)

    def _header(self, seconds: float):
        return self.types["std_msgs/msg/Header"](stamp=stamp_of(self.types, seconds), frame_id=self.frame)

    def path_message(self, path: RecoveryPath, start_s: float):
        """nav_msgs/Path of a RecoveryPath: the mean's first three coordinates with the path's orientations
        (identity when the skill has none), stamps start_s + skill time."""
        t = self.types
        quaternions = [[0.0, 0.0, 0.0, 1.0]] * len(path.times) if path.orientations is None else path.orientations
        t0 = path.times[0]
        poses = [
            t[POSE_STAMPED](
                header=self._header(start_s + (ti - t0)),
                pose=t["geometry_msgs/msg/Pose"](
                    position=self._point(mean), orientation=t["geometry_msgs/msg/Quaternion"](*map(float, q))
                ),
            )
            for ti, mean, q in zip(path.times, path.mean, quaternions)
        ]
        return t[PATH](header=self._header(start_s), poses=poses)

    def joint_trajectory_message(self, path: RecoveryPath | None):
        """trajectory_msgs/JointTrajectory of a path's joint trajectory (no points when it has none), its header
        stamped zero: a trajectory controller starts a zero-stamped trajectory when it receives it, where a
        stamp of the request's time would start it part-way through (or refuse it once that time has passed)."""
        t = self.types
        trajectory = None if path is None else path.joint_trajectory
        if trajectory is None:
            return t[JOINT_TRAJECTORY](header=self._header(0.0), joint_names=[], points=[])
        points = []
        for ti, q, dq in zip(trajectory.times, trajectory.positions, trajectory.velocities):
            sec = int(np.floor(ti))
            points.append(
                t["trajectory_msgs/msg/JointTrajectoryPoint"](
                    positions=np.asarray(q, dtype=np.float64),
                    velocities=np.asarray(dq, dtype=np.float64),
                    accelerations=np.zeros(0),
                    effort=np.zeros(0),
                    time_from_start=t["builtin_interfaces/msg/Duration"](
                        sec=sec, nanosec=min(int(round((ti - sec) * 1e9)), 999_999_999)
                    ),
                )
            )
        return t[JOINT_TRAJECTORY](header=self._header(0.0), joint_names=list(trajectory.joint_names), points=points)

    def anomaly_message(self, event: AnomalyEvent):
        return self.types[ANOMALY](
            header=self._header(event.stamp_unix),
            robot=event.robot,
            kind=event.kind,
            skill=event.skill or "",
            t=float(event.t),
            position=self._point(event.position),
            contact_points=[self._point(p) for p in event.contact_points],
            message=event.message,
        )

    def _response(self, path: RecoveryPath | None, start_s: float, error: ErrorReply | None = None):
        empty_path = self.types[PATH](header=self._header(start_s), poses=[])
        if path is None:
            return ros2_types.message_class(f"{PLAN_RECOVERY}_Response")(
                ok=False,
                error_code=error.code,
                message=error.message,
                path=empty_path,
                times=np.zeros(0),
                covariance=np.zeros(0),
                dim=0,
                model_version=-1,
                method="",
                compute_time_ms=0.0,
                joint_trajectory=self.joint_trajectory_message(None),
            )
        return ros2_types.message_class(f"{PLAN_RECOVERY}_Response")(
            ok=True,
            error_code="",
            message="",
            path=self.path_message(path, start_s),
            times=np.asarray(path.times, dtype=np.float64),
            covariance=path.covariance_array().astype(np.float64).ravel(),
            dim=path.mean_array().shape[1],
            model_version=path.model_version,
            method=path.method,
            compute_time_ms=float(path.compute_time_ms),
            joint_trajectory=self.joint_trajectory_message(path),
        )

    def recovery_request(self, request) -> RecoveryRequest:
        """robocell's RecoveryRequest of a PlanRecovery request (validated: InputError names the field)."""
        data = {
            "skill": request.skill,
            "via_points": [via_point_data(v, f"via_points[{i}]") for i, v in enumerate(request.via_points)],
            "method": request.method or "mpgpr",
            "learned_path": bool(request.learned_path),
        }
        if request.robot:
            data["robot"] = request.robot
        if len(request.initial_joints):
            data["initial_joints"] = [float(q) for q in request.initial_joints]
        if len(request.robot_base):
            data["robot_base"] = [float(x) for x in request.robot_base]
        if request.n_points:
            data["n_points"] = int(request.n_points)
        if request.model_version >= 1:  # 0 (a default-filled request) and -1 ask for the latest
            data["model_version"] = int(request.model_version)
        return RecoveryRequest.from_data(data)

    # -- handlers ---------------------------------------------------------------------------------
    def _answer_plan(self, query: zenoh.Query) -> None:
        """Answer one PlanRecovery call: a path, or ok=false with robocell's error code and text."""
        try:
            try:
                sequence, _stamp, gid = parse_attachment(query.attachment.to_bytes() if query.attachment else b"")
            except InputError as exc:
                log.warning("plan_recovery: %s; not answered", exc.message)
                return
            start_s = time.time()
            path = error = None
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                request = ros2_types.deserialize(payload, f"{PLAN_RECOVERY}_Request")
                planned = self.client.recover(self.recovery_request(request))
                dim = planned.mean_array().shape[1]
                space = self._space(planned.skill, planned.model_version)
                if dim != 3 or space == "joint":  # a nav_msgs/Path of joint angles would be read as metres
                    what = f"{dim}-D paths (joint angles?)" if space != "joint" else "paths of joint positions"
                    raise InputError(
                        f"skill {planned.skill!r} plans {what}: this bridge answers 3-D Cartesian paths only; "
                        "ask robocell's recovery/plan key for it",
                        field="skill",
                        value=planned.skill,
                    )
                path = planned
            except RobocellError as exc:
                error = ErrorReply.from_exception(exc)
            except Exception as exc:  # a bug, not bad input: answered, logged, the bridge keeps serving
                log.exception("plan_recovery failed")
                error = ErrorReply.from_exception(exc)
            response = self._response(path, start_s, error)
            data = ros2_types.serialize(response, f"{PLAN_RECOVERY}_Response")
            query.reply(query.key_expr, data, attachment=attachment(sequence, time.time_ns(), gid))
            if path is not None:
                self.publish("recovery_path", response.path)
                if path.joint_trajectory is not None:
                    self.publish("recovery_joint_trajectory", response.joint_trajectory)
        finally:
            query.drop()

    def _on_anomaly(self, sample: zenoh.Sample) -> None:
        self.publish("anomalies", self.anomaly_message(AnomalyEvent.from_payload(sample.payload.to_bytes())))

    def _on_pose(self, sample: zenoh.Sample) -> None:
        message = ros2_types.deserialize(sample.payload.to_bytes(), POSE_STAMPED)
        stamp = message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec or time.time()
        p, q = message.pose.position, message.pose.orientation
        with self._lock:
            if self._recording is not None:
                frame = str(message.header.frame_id).lstrip("/")
                self._recording[1].append((stamp, [p.x, p.y, p.z], [q.x, q.y, q.z, q.w], frame))

    def _space(self, skill: str, version: int) -> str | None:
        """``"joint"`` when the demonstrations of model ``version`` of ``skill`` are joint positions (a bag's
        JointState, metadata ``space``), else their space ("" when they do not say), or None when the store
        would not tell; asked of the store once per version (again after SPACE_RETRY_S when it would not)."""
        key = (skill, version)
        known = self._spaces.get(key)
        if known is None or (known[0] is None and time.monotonic() - known[1] > SPACE_RETRY_S):
            try:
                model = self.client.get_model(skill, version)
                space = self.client.get_demo(skill, model.demo_ids[0]).metadata.get("space", "")  # "": not said
                known = (space, time.monotonic())
            except RobocellError as exc:  # a store away, an identity that may not read demos: asked again later
                log.warning("plan_recovery: the space of %s version %d is unknown: %s", skill, version, exc.message)
                known = (None, time.monotonic())
            self._spaces[key] = known
        return known[0]

    def _demo_status(self, text: str) -> None:
        """What became of a demonstration on the demo topics, for the ROS side (``demo_status``) and the log."""
        log.info("demo status: %s", text)
        self.publish("demo_status", self.types[STRING](data=text))

    def _on_marker(self, sample: zenoh.Sample) -> None:
        text = str(ros2_types.deserialize(sample.payload.to_bytes(), STRING).data).strip()
        word, named = parse_marker(text)
        with self._lock:
            if word == "start":
                if self._recording is not None:  # as in a bag: a second start while one is open is ignored
                    self._demo_status(f"ignored: the marker {text!r} while recording {self._recording[0]}")
                    return
                skill = named or self.skill
                if skill is None or not is_name(skill):
                    told = "needs a skill: 'start <skill>'" if skill is None else f"names no valid skill: {skill!r}"
                    self._demo_status(f"refused: the marker {text!r} {told}; nothing is recorded")
                    return
                self._recording = (skill, [])
                self._demo_status(f"recording {skill}")
                return
            if word != "stop" or self._recording is None:
                return
            (skill, samples), self._recording = self._recording, None
        self._workers.submit(self._store_demo, skill, samples)

    def _store_demo(self, skill: str, samples: list) -> None:
        samples = sorted(samples, key=lambda s: s[0])
        samples = [s for i, s in enumerate(samples) if i == 0 or s[0] > samples[i - 1][0]]
        try:
            frames = sorted({s[3] for s in samples})
            if len(frames) > 1:  # positions in two frames are no one motion (as a bag's are refused)
                raise InputError(
                    f"its poses are in frames {frames}: a demonstration's poses must share one frame_id",
                    field="header.frame_id",
                    value=frames,
                )
            times = [s[0] - samples[0][0] for s in samples] if samples else []
            demo = Demonstration.from_data(
                {
                    "skill": skill,
                    "demo_id": f"ros2-{time.time_ns()}",
                    "times": times,
                    "positions": [s[1] for s in samples],
                    "orientations": [s[2] for s in samples],
                    "source": f"ros2:{self.endpoints['demo_pose'].name}",
                    "metadata": {"frame": frames[0]} if frames and frames[0] else {},
                }
            )
            self.client.put_demo(demo)
            self.stored.append(demo.demo_id)
            self._demo_status(f"stored {demo.demo_id} of {skill} ({len(samples)} poses)")
        except RobocellError as exc:
            self._demo_status(f"refused: the demonstration of {skill} is not stored: {exc.message} (field {exc.field})")
