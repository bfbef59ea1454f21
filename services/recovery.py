"""Recovery service: RecoveryRequest -> lfd.skill.plan on the skill's latest model -> RecoveryPath.

Models come from the skill store on first use and are cached. A put on
``robocell/<cell>/skills/<skill>/model`` (the learner announces each new version there) only says
"ask the store": a thread of its own asks the store for the skill's newest version and, when it is
newer than the cached one, fetches and builds it and then swaps it in, while requests go on being
answered with the cached version; every MODEL_CHECK_EVERY_S it asks so about every cached skill unannounced
(an announcement is a plain put, which can be lost). So requests follow new versions without a restart, use only
models the store acknowledged, and never wait for a version to be fetched and built (tens of
milliseconds) unless it is the first they ask for.

"Latest" is eventually consistent: the announcement of a new version (a large message) may arrive a
few milliseconds after the learner's TrainReply, and building it takes a few more. A client that needs
the version it just trained asks for it by ``model_version``; a requested version newer than the cached
one is fetched at once and becomes the latest.
"""

from __future__ import annotations

import functools
import logging
import re
import threading
import time
from collections import OrderedDict

import numpy as np
import zenoh

from robocell.lfd.errors import InputError, ViaPointError
from robocell.lfd.skill import Plan, Skill, plan
from robocell.lfd.viapoints import TIME_RANGE_TOLERANCE
from robocell.schemas import JointTrajectory, RecoveryPath, RecoveryRequest, SkillModel
from robocell.schemas.errors import NotFoundError, ServiceError, ServiceUnavailableError
from robocell.services.client import RobocellClient
from robocell.services.convert import recovery_path_of, recovery_path_payload, skill_of
from robocell.services.runtime import Replies, Service, log_safe, query_payload
from robocell.services.zenoh_session import DEFAULT_CELL

log = logging.getLogger("robocell.recovery")

#: Explicitly requested older versions kept in memory.
PINNED_CACHE_SIZE = 16
#: How long the recovery service waits for another cell's store (a query the router denies is never answered).
SHARED_MODEL_TIMEOUT_S = 2.0
#: How long the refresher waits before asking the store again after a failed refresh (s).
REFRESH_RETRY_S = 1.0
#: How often the refresher asks the store about every cached skill unannounced (s): an announcement is a
#: plain put, lost when the learner dies between the store's acknowledgement and its put.
MODEL_CHECK_EVERY_S = 10.0


def query_times_of(request: RecoveryRequest, skill: Skill) -> np.ndarray:
    """(N,) seconds: the request's query times, or ``n_points`` evenly spaced over the model's time range,
    widened to reach a via-point the time check accepted just outside it (within TIME_RANGE_TOLERANCE of the
    duration), so that the path passes every via-point it was given (read-only: the same few grids serve
    every request)."""
    if request.query_times is not None:
        return np.asarray(request.query_times, dtype=float)
    start, end = skill.time_range
    times = [via.t for via in request.via_points]
    if times:
        start, end = min(start, min(times)), max(end, max(times))
    return _even_grid(start, end, request.n_points)


@functools.lru_cache(maxsize=32)
def _even_grid(start: float, end: float, n_points: int) -> np.ndarray:
    grid = np.linspace(start, end, n_points)
    grid.flags.writeable = False
    return grid


def plan_recovery(request: RecoveryRequest, model: SkillModel, skill: Skill) -> RecoveryPath:
    """The RecoveryPath answering ``request`` with ``skill`` (the lfd Skill of ``model``)."""
    result, fields = planned(request, model, skill)
    return recovery_path_of(result, **fields)


def planned(request: RecoveryRequest, model: SkillModel, skill: Skill) -> tuple[Plan, dict]:
    """The lfd Plan answering ``request`` and the RecoveryPath's other fields (recovery_path_of's keywords)."""
    started = time.perf_counter()
    via_times, via_positions, via_covariances = request.via_arrays(dim=model.dim)
    if via_positions.size and via_positions.shape[1] != model.dim:
        raise ViaPointError(
            f"via-points have {via_positions.shape[1]} coordinates, skill {model.skill!r} has {model.dim}",
            field="via_points[0].position",
            value=via_positions.shape[1],
        )
    orientation_times, orientations, orientation_covariances = request.orientation_arrays()
    try:
        result = plan(
            skill,
            request.method,
            query_times_of(request, skill),
            via_times,
            via_positions,
            via_covariances,
            orientation_times=orientation_times,
            via_orientations=orientations,
            orientation_covariances=orientation_covariances,
        )
    except ViaPointError as exc:
        raise in_request_terms(exc, request) from None
    trajectory = None if request.robot is None else joint_trajectory_of(request, result)
    return result, dict(
        skill=model.skill,
        model_version=model.version,
        compute_time_ms=(time.perf_counter() - started) * 1e3,
        request_id=request.request_id,
        via_time_tolerance_s=TIME_RANGE_TOLERANCE * skill.duration,
        joint_trajectory=trajectory,
    )


#: A field of lfd's that names a via-point by its place among those with a position (``via_points[j]``) or
#: with an orientation (``via_orientations[j]``), and what follows (``.t``, ``.covariance``).
_LFD_VIA_FIELD = re.compile(r"(via_points|via_orientations)(?:\[(\d+)\])?(.*)")
#: What an orientation's field names in the request's via-point.
_ORIENTATION_PART = {"": ".orientation", ".t": ".t", ".covariance": ".orientation_covariance"}


def in_request_terms(error: ViaPointError, request: RecoveryRequest) -> ViaPointError:
    """lfd's via-point ``error`` about ``request``, its field naming the request's own via-point
    (``via_points[i].t``, ``via_points[i].orientation``, ...): lfd counts only the via-points with a position, or
    only those with an orientation, so its j-th is not the request's j-th when some carry one and not the other.
    Unchanged when it names no single via-point of the request."""
    field = re.sub(r"^via_orientations\.orientation\[(\d+)\]$", r"via_orientations[\1]", error.field or "")
    found = _LFD_VIA_FIELD.fullmatch(field)
    if found is None:
        return error
    kind, index, rest = found.groups()
    attribute = "position" if kind == "via_points" else "orientation"
    carrying = [i for i, via in enumerate(request.via_points) if getattr(via, attribute) is not None]
    j = int(index) if index is not None else 0 if kind == "via_orientations" else None
    if j is None or j >= len(carrying):
        return error
    i = carrying[j]
    part = rest if kind == "via_points" else _ORIENTATION_PART.get(rest, ".orientation" + rest)
    message = error.message if (kind, i) == ("via_points", j) else f"via_points[{i}]: {error.message}"
    return type(error)(message, field=f"via_points[{i}]{part}", value=error.value)


def joint_trajectory_of(request: RecoveryRequest, result: Plan) -> JointTrajectory:
    """The joint trajectory of the planned path for ``request.robot`` (services.robots): inverse kinematics
    along the mean poses (positions only when the plan has no orientations), then time scaling.

    Raises
    ------
    InputError for an unknown robot or a path that is not 3-D; UnreachableError naming the first pose out
    of reach; ModelError when the kinematics extra is missing.
    """
    from robocell.lfd.kinematics import joint_trajectory
    from robocell.services.robots import robot_arm

    arm, lock = robot_arm(request.robot)
    if result.mean.shape[1] != 3:
        raise InputError(
            f"a joint trajectory needs a 3-D path, the skill's is {result.mean.shape[1]}-D",
            field="robot",
            value=request.robot,
        )
    if request.initial_joints is not None and len(request.initial_joints) != arm.n_joints:
        raise InputError(
            f"initial_joints has {len(request.initial_joints)} values, {arm.name} has {arm.n_joints} joints",
            field="initial_joints",
            value=len(request.initial_joints),
        )
    base = np.zeros(3) if request.robot_base is None else np.asarray(request.robot_base, dtype=float)
    with lock:
        timed = joint_trajectory(arm, result.mean - base, result.orientations, request.initial_joints)
    return JointTrajectory.model_construct(
        robot=arm.name,
        joint_names=list(arm.joint_names),
        times=timed.times.tolist(),
        positions=timed.positions.tolist(),
        velocities=timed.velocities.tolist(),
    )


class RecoveryService(Service):
    name = "recovery"

    def __init__(self, session: zenoh.Session, cell: str = DEFAULT_CELL):
        super().__init__(session, cell)
        self.client = RobocellClient(session, cell, unserved_wait=0.0)  # tell the requester, do not wait
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[SkillModel, Skill]] = {}
        self._pinned: OrderedDict[tuple[str, int], tuple[SkillModel, Skill]] = OrderedDict()
        self._stale: set[str] = set()  # announced skills the refresher is to ask the store about
        self._refresh_wanted = threading.Condition(self._lock)
        self._closing = False
        self._refresher: threading.Thread | None = None

    def declare(self) -> None:
        from robocell.services.robots import load_robot_models

        threading.Thread(target=load_robot_models, name="robocell-robot-models", daemon=True).start()
        # One replica among any number: the shared key (asked by everyone at once) and a key of its
        # own with a token naming it, so that a client sends each request to one live replica.
        replica = str(self.session.info.zid())
        self.queryable(self.keys.recovery, self._on_plan, also=(self.keys.recovery_replica(replica),))
        self.token(self.keys.replica_alive(self.name, replica))
        self._refresher = threading.Thread(target=self._refresh_announced, name="recovery-refresh", daemon=True)
        self._refresher.start()
        self.subscriber(self.keys.model("*"), self._on_model_put)

    def close(self) -> None:
        with self._lock:
            self._closing = True
            self._refresh_wanted.notify_all()
        if self._refresher is not None:
            self._refresher.join(timeout=10)
        super().close()

    def _on_model_put(self, sample: zenoh.Sample) -> None:
        """An announcement marks a cached skill for the refresher; its payload is not even read: the
        store holds only the versions it acknowledged, and an announcement may come from anyone
        allowed to put there, with any version (and decoding a model would hold up the requests)."""
        if sample.kind == zenoh.SampleKind.PUT:
            skill = self.keys.parse_model(str(sample.key_expr))
            with self._lock:
                if skill in self._latest:
                    self._stale.add(skill)
                    self._refresh_wanted.notify()

    def _refresh_announced(self) -> None:
        """The refresher: for each announced skill, the store's newest version replaces the cached one
        once fetched and built, off the request path; a failed refresh is tried again."""
        next_check = time.monotonic() + MODEL_CHECK_EVERY_S
        while True:
            with self._lock:
                if not self._stale and not self._closing:
                    self._refresh_wanted.wait(max(next_check - time.monotonic(), 0.0))
                if time.monotonic() >= next_check:  # announced or not, every cached skill is asked about
                    self._stale.update(self._latest)
                    next_check = time.monotonic() + MODEL_CHECK_EVERY_S
                if self._closing:
                    return
                if not self._stale:
                    continue
                skill = self._stale.pop()
                cached = self._latest[skill][0].version
            try:
                newest = max(self.client.model_versions(skill))
                if newest > cached:
                    self._remember(self.client.get_model(skill, newest))
            except InputError as exc:  # a stored model no service can build: asked again at the next check only
                log.warning("cannot use the newest model of %s (%s); keeping version %d", skill, log_safe(exc), cached)
            except Exception as exc:  # the store away or slow: keep serving the cached version, ask again
                log.warning("could not refresh %s from the store (%s); retrying", skill, log_safe(exc))
                with self._lock:
                    self._stale.add(skill)
                    self._refresh_wanted.wait(REFRESH_RETRY_S)

    def _remember(self, model: SkillModel) -> tuple[SkillModel, Skill]:
        entry = (model, skill_of(model))
        with self._lock:
            current = self._latest.get(model.skill)
            if current is None or model.version > current[0].version:
                self._latest[model.skill] = entry
                log.info("recovery now uses %s version %d", model.skill, model.version)
        return entry

    def model_for(self, skill: str, version: int | None = None) -> tuple[SkillModel, Skill]:
        """The (record, lfd Skill) to plan with: cached, else fetched from the store (NotFound passes through)."""
        with self._lock:
            latest = self._latest.get(skill)
            if latest is not None and (version is None or latest[0].version == version):
                return latest
            if (skill, version) in self._pinned:
                self._pinned.move_to_end((skill, version))
                return self._pinned[(skill, version)]
        try:
            model = self.client.get_model(skill, version)
        except ServiceError as exc:
            if exc.code == NotFoundError.code and exc.field == "version":  # the store's word for the request's field
                raise NotFoundError(exc.message, field="model_version", value=version) from None
            raise
        if version is None or latest is None or version > latest[0].version:
            return self._remember(model)
        entry = (model, skill_of(model))
        with self._lock:
            self._pinned[(skill, version)] = entry
            while len(self._pinned) > PINNED_CACHE_SIZE:
                self._pinned.popitem(last=False)
        return entry

    def shared_model(self, cell: str, skill: str, version: int | None = None) -> tuple[SkillModel, Skill]:
        """Another cell's model of ``skill``, from that cell's store, asked at every request (no model
        announcement of another cell reaches this service to say a cached one went stale).

        Under --secure the router lets the query through only when ``cell`` shares the skill with
        this cell; a denied query is never answered, so no answer within SHARED_MODEL_TIMEOUT_S is
        reported as such.
        """
        try:
            model = RobocellClient(self.session, cell, SHARED_MODEL_TIMEOUT_S, unserved_wait=0.0).get_model(
                skill, version
            )
        except ServiceUnavailableError as exc:
            raise ServiceUnavailableError(
                f"the store of cell {cell!r} gave no model of skill {skill!r} ({exc.message}): that cell does not "
                f"share the skill with cell {self.keys.cell!r}, or its store is down",
                field="skill_cell",
                value=cell,
            ) from exc
        return model, skill_of(model)

    def _on_plan(self, query: zenoh.Query) -> Replies:
        request = RecoveryRequest.from_payload(query_payload(query))
        if request.skill_cell not in (None, self.keys.cell):
            model, skill = self.shared_model(request.skill_cell, request.skill, request.model_version)
        else:
            model, skill = self.model_for(request.skill, request.model_version)
        result, fields = planned(request, model, skill)
        return [(str(query.key_expr), recovery_path_payload(result, request.reply_encoding, **fields))]
