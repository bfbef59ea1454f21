"""Every message robocell sends over Zenoh and every record it stores.

Arrays travel as nested JSON lists of floats (seconds, metres); shapes are checked here, so a service
never sees a ragged or non-finite array. Each class accepts numpy arrays for its array fields.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, ClassVar, Literal, get_args

import numpy as np
from pydantic import Field, StringConstraints, field_validator, model_validator

from robocell.lfd.checks import cholesky_factorable
from robocell.lfd.errors import InputError, RobocellError, ViaPointError, describe
from robocell.lfd.orientation import UNIT_TOLERANCE, checked_quaternions
from robocell.schemas import limits
from robocell.schemas.base import (
    AsArray,
    Coordinate,
    Covariance,
    InputTimes,
    Matrix,
    Message,
    Metadata,
    Name,
    Position,
    Text,
    Time,
    Times,
    Vector,
    check_finite_tree,
    check_increasing,
    checked_row_width,
)
from robocell.schemas.packed import is_packed, unpack

Method = Literal["mpgpr", "mpgpr_pc", "promp", "kmp", "gmr"]
#: The planning methods, as lfd.skill.METHODS lists them (a test keeps the two equal).
METHOD_NAMES: tuple[str, ...] = get_args(Method)
KernelName = Annotated[str, StringConstraints(pattern=r"^(se|matern12|matern32|matern52|matern:[0-9.eE+\-]+)$")]
ErrorCode = Annotated[str, StringConstraints(pattern=r"^[a-z][a-z0-9_]{0,63}$")]
Version = Annotated[int, Field(ge=1, le=limits.MAX_VERSION)]
#: A unit quaternion (x, y, z, w); the norm is checked where it is used (lfd.orientation.checked_quaternions).
Quaternion = Annotated[list[float], Field(min_length=4, max_length=4)]


def check_quaternions(rows: list[list[float]], field: str) -> None:
    """Raise InputError naming ``field[i]`` unless every row is a finite unit quaternion."""
    # The common case, rows of 4 finite floats (pydantic refused non-finite ones), without building an
    # array: a path's 100 rows in half the time; anything else gets lfd's check and its error.
    if all(len(row) == 4 and abs(math.hypot(*row) - 1.0) <= UNIT_TOLERANCE for row in rows):
        return
    checked_quaternions(field, rows)


def check_covariance(value: list[list[float]], field: str, dim: int | None = None) -> None:
    """Raise ViaPointError unless ``value`` is a square (dim x dim when given) symmetric PSD matrix."""
    size = len(value)
    checked_row_width(value, size, field, width=size)
    if dim is not None and size != dim:
        raise ViaPointError(f"{field} is {size}x{size}, expected {dim}x{dim}", field=field, value=size)
    matrix = np.asarray(value, dtype=float)
    # np.allclose(matrix, matrix.T, rtol=1e-9, atol=1e-12) on finite values (pydantic refused others), without
    # its Python layer: every via-point's covariance is checked so on each request.
    transposed = matrix.T
    if not np.logical_and.reduce(np.abs(matrix - transposed) <= 1e-12 + 1e-9 * np.abs(transposed), axis=None):
        raise ViaPointError(f"{field} must be symmetric", field=field, value=value)
    if cholesky_factorable(matrix):  # positive semi-definite, the eigenvalues need not be computed
        return
    if np.linalg.eigvalsh(matrix).min() < -1e-12 * max(1.0, float(np.abs(matrix).max())):
        raise ViaPointError(f"{field} must be positive semi-definite", field=field, value=value)


class Demonstration(Message):
    """One demonstration of a skill: end-effector positions over time.

    times : (N,) s, strictly increasing. positions : (N, D) m. orientations : (N, 4) unit quaternions
    (x, y, z, w), optional (since schema version 1; checked unit since version 2).
    """

    max_payload_bytes: ClassVar[int] = limits.MAX_PAYLOAD_BYTES

    skill: Name
    demo_id: Name
    times: Annotated[InputTimes, Field(min_length=2, max_length=limits.MAX_SAMPLES_PER_DEMO)]
    positions: Annotated[list[Position], Field(min_length=2, max_length=limits.MAX_SAMPLES_PER_DEMO)]
    orientations: (
        Annotated[
            list[Annotated[list[float], Field(min_length=4, max_length=4)]],
            Field(max_length=limits.MAX_SAMPLES_PER_DEMO),
        ]
        | None
    ) = None
    source: Text = "unknown"
    metadata: Metadata = Field(default_factory=dict)

    @model_validator(mode="after")
    def _shapes(self) -> Demonstration:
        check_increasing(self.times, "times")
        span = self.times[-1] - self.times[0]
        if span > limits.MAX_DEMO_DURATION_S:
            raise InputError(
                f"times span {span!r} s, longer than the limit of {limits.MAX_DEMO_DURATION_S} s",
                field="times",
                value=span,
            )
        checked_row_width(self.positions, len(self.times), "positions")
        if self.orientations is not None:
            checked_row_width(self.orientations, len(self.times), "orientations", width=4)
            check_quaternions(self.orientations, "orientations")
        return self

    @property
    def dim(self) -> int:
        """Output dimension D."""
        return len(self.positions[0])

    def times_array(self) -> np.ndarray:
        """(N,) float64 seconds."""
        return np.asarray(self.times, dtype=float)

    def positions_array(self) -> np.ndarray:
        """(N, D) float64 metres."""
        return np.asarray(self.positions, dtype=float)

    def orientations_array(self) -> np.ndarray | None:
        """(N, 4) float64 quaternions (x, y, z, w), or None."""
        return None if self.orientations is None else np.asarray(self.orientations, dtype=float)


class DemoSummary(Message):
    """What the store lists about one stored demonstration."""

    skill: Name
    demo_id: Name
    n_samples: int
    dim: int
    duration: float
    source: Text = "unknown"
    stored_unix: float = 0.0
    has_orientations: bool = False


class StoreAck(Message):
    """The skill store's acknowledgement: the item is durable on disk (or already was: duplicate)."""

    kind: Literal["demo", "model"]
    skill: Name
    demo_id: Name | None = None
    version: Version | None = None
    duplicate: bool = False


class TrainRequest(Message):
    """Ask the learner to train (a new version of) a skill from the store's demonstrations."""

    skill: Name
    n_components: Annotated[int, Field(ge=1, le=limits.MAX_COMPONENTS)] = 4
    kernels: KernelName | Annotated[list[KernelName], Field(min_length=1, max_length=limits.MAX_COMPONENTS)] = (
        "matern52"
    )
    duration: Annotated[float, Field(gt=0.0, le=3600.0)] | None = None
    n_points: Annotated[int, Field(ge=10, le=limits.MAX_QUERY_POINTS)] = 100
    fit_hyperparameters: bool = True
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    demo_ids: Annotated[list[Name], Field(min_length=2, max_length=limits.MAX_TRAIN_DEMOS)] | None = None
    #: Learn an orientation model too when every demonstration has orientations.
    orientation: bool = True
    #: Names the request (RobocellClient.train gives every call its own): the store keeps one version per
    #: id, so learners that all receive the request, or a retry, never train it into two versions.
    request_id: Annotated[str, StringConstraints(max_length=128)] | None = None

    @model_validator(mode="after")
    def _kernels_per_component(self) -> TrainRequest:
        if isinstance(self.kernels, list) and len(self.kernels) != self.n_components:
            raise InputError(
                f"kernels lists {len(self.kernels)} names for {self.n_components} components",
                field="kernels",
                value=len(self.kernels),
            )
        if self.demo_ids is not None and len(set(self.demo_ids)) != len(self.demo_ids):
            twice = next(d for i, d in enumerate(self.demo_ids) if d in self.demo_ids[:i])
            raise InputError(
                f"demo_ids names {twice!r} more than once: each demonstration is one example of the skill",
                field="demo_ids",
                value=twice,
            )
        return self


class TrainReply(Message):
    """Summary of the model version a TrainRequest resulted in."""

    skill: Name
    version: Version
    demo_ids: list[Name]
    n_components: int
    kernels: list[KernelName]
    time_range: tuple[float, float]
    fit_statistics: dict[str, float] = Field(default_factory=dict)
    train_time_s: float
    #: True when the skill's latest version was trained on the same demonstrations with the same
    #: settings: nothing was trained (``train_time_s`` 0) and no version was added.
    already_trained: bool = False


class SkillModel(Message):
    """One stored version of a learned skill.

    ``parameters`` is exactly ``lfd.skill.Skill.to_dict()``; the other fields summarise it for readers
    that do not run lfd (GMM sizes, kernels, hyperparameters, time range, the reference orientation of an
    orientation model) and record its provenance.
    """

    max_payload_bytes: ClassVar[int] = limits.MAX_PAYLOAD_BYTES

    skill: Name
    version: Version
    created_unix: float
    demo_ids: Annotated[list[Name], Field(min_length=1, max_length=limits.MAX_TRAIN_DEMOS)]
    n_components: Annotated[int, Field(ge=1, le=limits.MAX_COMPONENTS)]
    dim: Annotated[int, Field(ge=1, le=limits.MAX_DIM)]
    kernels: Annotated[list[KernelName], Field(min_length=1, max_length=limits.MAX_COMPONENTS)]
    lengthscales: Annotated[list[float], Field(min_length=1, max_length=limits.MAX_COMPONENTS)]
    noise: Vector
    time_range: tuple[float, float]
    n_points: Annotated[int, Field(ge=2, le=limits.MAX_QUERY_POINTS)]
    fit_statistics: dict[Annotated[str, StringConstraints(max_length=128)], float] = Field(default_factory=dict)
    train_request: TrainRequest | None = None
    parameters: dict[str, Any]
    #: The orientation model's reference orientation (x, y, z, w); None when the skill has positions only.
    orientation_reference: Quaternion | None = None

    @model_validator(mode="after")
    def _consistent(self) -> SkillModel:
        start, end = self.time_range
        if not end > start:
            raise InputError(
                f"time_range must have end > start, got {self.time_range!r}", field="time_range", value=self.time_range
            )
        check_finite_tree(self.parameters, "parameters")
        # The summary restates lfd's parameters for other readers: it must not disagree with them.
        for name in ("kernels", "lengthscales", "noise"):
            if name in self.parameters and self.parameters[name] != getattr(self, name):
                raise InputError(
                    f"{name} {getattr(self, name)!r} disagrees with parameters.{name} {self.parameters[name]!r}",
                    field=name,
                    value=getattr(self, name),
                )
        if "duration" in self.parameters and self.parameters["duration"] != end:
            raise InputError(
                f"time_range {self.time_range!r} disagrees with parameters.duration {self.parameters['duration']!r}",
                field="time_range",
                value=self.time_range,
            )
        for name, values in (("kernels", self.kernels), ("lengthscales", self.lengthscales)):
            if len(values) != self.n_components:
                raise InputError(
                    f"{name} has {len(values)} entries for {self.n_components} components",
                    field=name,
                    value=len(values),
                )
        orientation = self.parameters.get("orientation")
        stated = orientation.get("reference") if isinstance(orientation, dict) else None
        if stated != self.orientation_reference:
            raise InputError(
                f"orientation_reference {self.orientation_reference!r} disagrees with parameters.orientation "
                f"reference {stated!r}",
                field="orientation_reference",
                value=self.orientation_reference,
            )
        return self


class ViaPoint(Message):
    """A via-pose the recovered path must pass at time t (s): a position, an orientation or both.

    position : (D,) m, with an optional (D, D) ``covariance`` (m^2). orientation : unit quaternion (x, y, z, w)
    (since schema version 2), with an optional (3, 3) ``orientation_covariance`` (rad^2) of the rotation
    vector d of the orientation ``orientation`` Exp(d) the path must pass.
    """

    t: Time
    position: Position | None = None
    covariance: Covariance | None = None
    orientation: Quaternion | None = None
    orientation_covariance: Covariance | None = None

    @field_validator("covariance")
    @classmethod
    def _symmetric(cls, value: list[list[float]] | None) -> list[list[float]] | None:
        if value is not None:
            check_covariance(value, "covariance")
        return value

    @field_validator("orientation_covariance")
    @classmethod
    def _orientation_symmetric(cls, value: list[list[float]] | None) -> list[list[float]] | None:
        if value is not None:
            check_covariance(value, "orientation_covariance", dim=3)
        return value

    @model_validator(mode="after")
    def _covariance_matches(self) -> ViaPoint:
        if self.position is None and self.orientation is None:
            raise ViaPointError("a via-point needs a position, an orientation or both", field="position", value=None)
        if self.position is None and self.covariance is not None:
            raise ViaPointError("covariance given without a position", field="covariance", value=None)
        if self.orientation is None and self.orientation_covariance is not None:
            raise ViaPointError(
                "orientation_covariance given without an orientation", field="orientation_covariance", value=None
            )
        if self.orientation is not None:
            check_quaternions([self.orientation], "orientation")
        if self.covariance is not None and len(self.covariance) != len(self.position):
            raise ViaPointError(
                f"covariance is {len(self.covariance)}x{len(self.covariance)} for a "
                f"{len(self.position)}-dimensional position",
                field="covariance",
                value=len(self.covariance),
            )
        return self


class RecoveryRequest(Message):
    """Ask for a recovery path through via-points.

    query_times : (N,) s, strictly increasing; when omitted, ``n_points`` evenly spaced times over the
    model's time range. ``model_version`` None means the latest model of the skill. A request without
    via-points is refused unless it says ``learned_path: true`` (the learned path is a request of its own,
    never what an empty list silently turns into).
    """

    skill: Name
    via_points: Annotated[list[ViaPoint], Field(max_length=limits.MAX_VIA_POINTS)] = Field(default_factory=list)
    query_times: Annotated[InputTimes, Field(min_length=1, max_length=limits.MAX_QUERY_POINTS)] | None = None
    n_points: Annotated[int, Field(ge=2, le=limits.MAX_QUERY_POINTS)] = 100
    method: Method = "mpgpr"
    model_version: Version | None = None
    request_id: Annotated[str, StringConstraints(max_length=128)] | None = None
    #: A robot model name (services.robots): the answer then carries the path's joint trajectory for it.
    robot: Name | None = None
    #: Where the robot's base is in the path's frame (m; the frames are parallel). Default the origin.
    robot_base: Annotated[list[Coordinate], Field(min_length=3, max_length=3)] | None = None
    #: The robot's joint positions now (rad): inverse kinematics starts there. Default the model's home.
    initial_joints: Annotated[list[Coordinate], Field(min_length=1, max_length=limits.MAX_DIM)] | None = None
    learned_path: bool = False
    #: The cell whose skill to plan with (default the cell asked). Under --secure another cell's skill
    #: is readable only when that cell shares it with this one (services.security.Share).
    skill_cell: Name | None = None
    #: How the RecoveryPath comes back: JSON (default), or ``packed``, its arrays as raw little-endian
    #: doubles after a JSON header (schemas.packed; a third of the bytes, decoded without a float parser).
    reply_encoding: Literal["json", "packed"] = "json"

    @model_validator(mode="after")
    def _consistent(self) -> RecoveryRequest:
        # Version 1 had no learned_path: its empty via-point list asked for the learned path.
        if not self.via_points and not self.learned_path and self.schema_version >= 2:
            raise ViaPointError(
                "a recovery request needs at least one via-point; to ask for the learned path without "
                "via-points, send learned_path: true",
                field="via_points",
                value=[],
            )
        if self.via_points and self.learned_path:
            raise ViaPointError(
                f"learned_path: true asks for the path without via-points, but {len(self.via_points)} are given",
                field="learned_path",
                value=True,
            )
        if self.query_times is not None:
            check_increasing(self.query_times, "query_times")
        for name in ("robot_base", "initial_joints"):  # used only for the joint trajectory of a robot
            if self.robot is None and getattr(self, name) is not None:
                raise InputError(
                    f"{name} is for the joint trajectory of a robot, but no robot is named: give robot too",
                    field=name,
                    value=getattr(self, name),
                )
        seen: dict[float, int] = {}
        first = next((v for v in self.via_points if v.position is not None), None)
        for i, via in enumerate(self.via_points):
            if via.position is not None and len(via.position) != len(first.position):
                raise ViaPointError(
                    f"via_points[{i}] has {len(via.position)} coordinates, the first via-point with a position "
                    f"has {len(first.position)}",
                    field=f"via_points[{i}].position",
                    value=len(via.position),
                )
            if via.t in seen:
                raise ViaPointError(
                    f"via_points[{i}] and via_points[{seen[via.t]}] are both at t = {via.t!r}",
                    field=f"via_points[{i}].t",
                    value=via.t,
                )
            seen[via.t] = i
        return self

    def to_payload(self) -> bytes:
        """The request as UTF-8 JSON without its null fields (every field that may be null defaults to
        null, so it reads back the same): a third less to parse for the service, most of it the
        via-points' absent covariances and orientations."""
        return self.model_dump_json(exclude_none=True).encode()

    def via_arrays(self, dim: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Of the via-points with a position: (n,) times, (n, D) positions and (n, D, D) covariances, or None
        when none has one.

        Mixing via-points with and without covariance is refused. ``dim`` is D of an empty list.
        """
        return self._arrays("position", "covariance", dim)

    def orientation_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Of the via-points with an orientation: (k,) times, (k, 4) quaternions and (k, 3, 3) orientation
        covariances (rad^2), or None when none has one. Mixing with and without covariance is refused."""
        return self._arrays("orientation", "orientation_covariance", 4)

    def _arrays(self, value_name: str, covariance_name: str, width: int):
        chosen = [(i, v) for i, v in enumerate(self.via_points) if getattr(v, value_name) is not None]
        times = np.array([v.t for _, v in chosen], dtype=float)
        if not chosen:
            return times, np.empty((0, width)), None
        values = np.array([getattr(v, value_name) for _, v in chosen], dtype=float)
        given = [getattr(v, covariance_name) is not None for _, v in chosen]
        if not any(given):
            return times, values, None
        if not all(given):
            first = chosen[given.index(False)][0]
            raise ViaPointError(
                f"either every via-point with a {value_name} has a {covariance_name} or none has",
                field=f"via_points[{first}].{covariance_name}",
                value=None,
            )
        return times, values, np.array([getattr(v, covariance_name) for _, v in chosen], dtype=float)


class JointTrajectory(Message):
    """A robot's joint trajectory along a recovery path (since schema version 2).

    times : (N,) s from the start, non-decreasing (time-scaled to the joints' velocity and acceleration
    limits, from rest to rest). positions : (N, J) rad, one row per path point. velocities : (N, J) rad/s.
    """

    robot: Name
    joint_names: Annotated[list[Name], Field(min_length=1, max_length=limits.MAX_DIM)]
    times: Annotated[Times, Field(min_length=1, max_length=limits.MAX_QUERY_POINTS)]
    positions: Annotated[list[Vector], Field(min_length=1, max_length=limits.MAX_QUERY_POINTS)]
    velocities: Annotated[list[Vector], Field(min_length=1, max_length=limits.MAX_QUERY_POINTS)]

    @model_validator(mode="after")
    def _shapes(self) -> JointTrajectory:
        for i in range(1, len(self.times)):
            if self.times[i] < self.times[i - 1]:
                raise InputError(
                    f"times must not decrease: times[{i}] = {self.times[i]!r} < {self.times[i - 1]!r}",
                    field=f"times[{i}]",
                    value=self.times[i],
                )
        for name in ("positions", "velocities"):
            checked_row_width(getattr(self, name), len(self.times), name, width=len(self.joint_names))
        return self


#: RecoveryPath's array types: the nested lists of the wire, held as numpy arrays (AsArray).
PathTimes = Annotated[Times, Field(min_length=1, max_length=limits.MAX_QUERY_POINTS), AsArray()]
PathRows = Annotated[list[Vector], Field(min_length=1, max_length=limits.MAX_QUERY_POINTS), AsArray()]
PathMatrices = Annotated[list[Matrix], Field(min_length=1, max_length=limits.MAX_QUERY_POINTS), AsArray()]
PathQuaternions = Annotated[list[Quaternion], Field(min_length=1, max_length=limits.MAX_QUERY_POINTS), AsArray()]
PathOrientationMatrices = Annotated[list[Matrix], Field(min_length=1, max_length=limits.MAX_QUERY_POINTS), AsArray()]


class RecoveryPath(Message):
    """The answer to a RecoveryRequest.

    times : (N,) s. mean : (N, D) m. covariance : (N, D, D) m^2. When the skill has an orientation model
    (since schema version 2): orientations (N, 4) unit quaternions (x, y, z, w) and orientation_covariance
    (N, 3, 3) rad^2 of the rotation vector d of the orientation error at each (the orientation is q Exp(d)).
    joint_trajectory : when the request named a robot, the path's joint trajectory for it.
    """

    # The arrays travel as nested JSON lists (or as raw doubles, schemas.packed) and are held as read-only
    # float64 numpy arrays of those shapes (``path.mean[:, 2]``); ``model_dump`` gives them as lists.
    max_payload_bytes: ClassVar[int] = limits.MAX_PAYLOAD_BYTES

    skill: Name
    method: Method
    model_version: Version
    times: PathTimes
    mean: PathRows
    covariance: PathMatrices
    compute_time_ms: float
    request_id: Annotated[str, StringConstraints(max_length=128)] | None = None
    orientations: PathQuaternions | None = None
    orientation_covariance: PathOrientationMatrices | None = None
    joint_trajectory: JointTrajectory | None = None
    #: How far outside the model's time range [0, duration] a via-point's time may lie and still be
    #: accepted (seconds, a fixed fraction of the duration; farther is invalid_via_point).
    via_time_tolerance_s: float | None = None

    @model_validator(mode="after")
    def _shapes(self) -> RecoveryPath:
        self.check_arrays({name: getattr(self, name) for name in self.array_fields})
        return self

    @classmethod
    def from_other_encoding(cls, payload: bytes | bytearray | memoryview | str) -> RecoveryPath | None:
        """The packed encoding (schemas.packed), recognised by its leading bytes; None for JSON."""
        return unpack(cls, payload) if is_packed(payload) else None

    @classmethod
    def check_arrays(cls, arrays: dict[str, np.ndarray | None]) -> None:
        """The times strictly increasing, the shapes (N,), (N, D), (N, D, D), (N, 4), (N, 3, 3) agreeing,
        the orientations unit quaternions (each array already of its rank, within its bounds, finite)."""
        times = arrays.get("times")
        if times is None:
            raise InputError("RecoveryPath: times: Field required", field="times")
        if times.size > 1 and not _all_true(_greater(times[1:], times[:-1])):
            first = int(np.flatnonzero(times[1:] <= times[:-1])[0])
            check_increasing(times[: first + 2].tolist(), "times")
        for name in ("mean", "covariance"):
            if arrays.get(name) is None:
                raise InputError(f"RecoveryPath: {name}: Field required", field=name)
        n, dim = times.size, arrays["mean"].shape[1]
        _check_rows(arrays["mean"], n, "mean")
        _check_matrices(arrays["covariance"], n, dim, "covariance")
        orientations, orientation_covariance = arrays.get("orientations"), arrays.get("orientation_covariance")
        if (orientations is None) != (orientation_covariance is None):
            raise InputError(
                "orientations and orientation_covariance come together or not at all",
                field="orientation_covariance" if orientations is not None else "orientations",
                value=None,
            )
        if orientations is not None:
            _check_rows(orientations, n, "orientations", width=4)
            squared = _sum_rows(orientations * orientations, 1)  # |q|^2 within (1 -+ tolerance)^2
            if not (_UNIT_SQUARED[0] <= _least(squared) and _largest(squared) <= _UNIT_SQUARED[1]):
                checked_quaternions("orientations", orientations, n=n)  # names the first bad row
            _check_matrices(orientation_covariance, n, 3, "orientation_covariance")

    def orientations_array(self) -> np.ndarray | None:
        """(N, 4) quaternions (x, y, z, w), or None (the field itself, a read-only array)."""
        return self.orientations

    def mean_array(self) -> np.ndarray:
        """(N, D) metres (the field itself, a read-only array)."""
        return self.mean

    def covariance_array(self) -> np.ndarray:
        """(N, D, D) square metres (the field itself, a read-only array)."""
        return self.covariance

    def times_array(self) -> np.ndarray:
        """(N,) seconds (the field itself, a read-only array)."""
        return self.times


_UNIT_SQUARED = ((1.0 - UNIT_TOLERANCE) ** 2, (1.0 + UNIT_TOLERANCE) ** 2)
# check_arrays runs on every reply a client reads: the ufuncs' own reductions, without numpy's Python
# wrappers of all(), min(), max() and einsum (they cost more than the passes over a few hundred values).
_all_true, _greater = np.logical_and.reduce, np.greater
_sum_rows, _least, _largest = np.add.reduce, np.minimum.reduce, np.maximum.reduce


def _check_rows(rows: np.ndarray, n: int, field: str, width: int | None = None) -> None:
    """Raise InputError unless the rectangular ``rows`` has n rows (of ``width`` values when given)."""
    if len(rows) != n:
        raise InputError(f"{field} has {len(rows)} rows, expected {n} (one per time)", field=field, value=len(rows))
    if width is not None and rows.shape[1] != width:
        raise InputError(
            f"{field}[0] has {rows.shape[1]} values, expected {width}", field=f"{field}[0]", value=rows.shape[1]
        )


def _check_matrices(matrices: np.ndarray, n: int, dim: int, field: str) -> None:
    """Raise InputError unless ``matrices`` has shape (n, dim, dim)."""
    if len(matrices) != n:
        raise InputError(f"{field} has {len(matrices)} matrices for {n} times", field=field, value=len(matrices))
    if matrices.shape[1] != dim:
        raise InputError(
            f"{field}[0] has {matrices.shape[1]} rows, expected {dim}", field=f"{field}[0]", value=matrices.shape[1]
        )
    if matrices.shape[2] != dim:  # the rows of the first matrix (the array is rectangular)
        raise InputError(
            f"{field}[0][0] has {matrices.shape[2]} values, expected {dim}",
            field=f"{field}[0][0]",
            value=matrices.shape[2],
        )


class AnomalyEvent(Message):
    """A robot met an anomaly (a collision) while executing a skill."""

    robot: Name
    kind: Literal["collision", "tracking_error", "other"] = "collision"
    skill: Name | None = None
    t: float = Field(ge=0.0, description="time into the skill's execution, s")
    stamp_unix: float
    position: Position = Field(description="end-effector position at detection, m")
    contact_points: Annotated[list[Position], Field(max_length=limits.MAX_CONTACT_POINTS)] = Field(default_factory=list)
    message: Text = ""
    metadata: Metadata = Field(default_factory=dict)


class ErrorReply(Message):
    """What every queryable answers with ``reply_err``: the failed check, the field and its value."""

    code: ErrorCode
    message: Annotated[str, StringConstraints(max_length=4 * limits.MAX_TEXT_CHARS)]
    field: Annotated[str, StringConstraints(max_length=256)] | None = None
    value: Annotated[str, StringConstraints(max_length=256)] | None = None

    @classmethod
    def from_exception(cls, exc: BaseException) -> ErrorReply:
        """ErrorReply of any exception; RobocellErrors keep their code, field and value (another service's
        ErrorReply passed on is passed on as it came: its value is already described)."""
        forwarded = getattr(exc, "reply", None)
        if isinstance(forwarded, ErrorReply):
            return forwarded
        if isinstance(exc, RobocellError):
            value = None if exc.value is None else describe(exc.value, limit=200)
            return cls(
                code=exc.code,
                message=exc.message[: 4 * limits.MAX_TEXT_CHARS],
                field=None if exc.field is None else str(exc.field)[:256],
                value=value,
            )
        return cls(code="internal_error", message=f"{type(exc).__name__}: {exc}"[: limits.MAX_TEXT_CHARS])


class ModelIndex(Message):
    """The versions of a skill's model the store holds."""

    skill: Name
    versions: list[Version]


class SkillSummary(Message):
    """One skill the store holds: how many demonstrations, which model versions."""

    skill: Name
    demos: Annotated[int, Field(ge=0, le=limits.MAX_DEMOS_PER_SKILL)]
    versions: list[Version]
    latest_version: Version | None = None


class SkillIndex(Message):
    """Every skill of a cell's store (the answer to ``robocell/<cell>/skills``), sorted by name."""

    max_payload_bytes: ClassVar[int] = limits.MAX_PAYLOAD_BYTES

    skills: list[SkillSummary]


#: Every schema exported to schemas/json/, by file stem.
ALL_MESSAGES: dict[str, type[Message]] = {
    cls.__name__: cls
    for cls in (
        Demonstration,
        DemoSummary,
        StoreAck,
        TrainRequest,
        TrainReply,
        SkillModel,
        ViaPoint,
        RecoveryRequest,
        RecoveryPath,
        JointTrajectory,
        AnomalyEvent,
        ErrorReply,
        ModelIndex,
        SkillSummary,
        SkillIndex,
    )
}
