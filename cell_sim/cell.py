"""The PyBullet bin-picking cell: a Kinova Gen3 lite on a pedestal, a table, objects, a container, box
obstacles (none, one or more) and depth cameras.

The arm is driven by inverse kinematics (damped least squares on pybullet's Jacobian, tool pointing
down, at a given yaw or at whatever yaw is nearest, joints clamped to the URDF limits) and joint position
control with the URDF effort limits. A grasp attaches the object to the tool with a fixed constraint.
Objects lie at a yaw; the container has a slot yaw the placed object must match (modulo a quarter turn:
the objects are cubes). Units: metres, radians, seconds.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from robocell.cell_sim import require_pybullet
from robocell.cell_sim.scenario import OBJECT_HALF, TABLE_CENTRE, TABLE_SIZE, Obstacle, Scenario

pb = require_pybullet()  # a clear error naming the sim extra when it is missing

ASSET_DIR = Path(__file__).resolve().parent / "assets" / "kinova_gen3_lite"
ROBOT_URDF = ASSET_DIR / "gen3_lite_gen3_lite_2f.urdf"

PHYSICS_HZ = 240.0
PEDESTAL_HEIGHT = 0.12  # the arm stands on a pedestal so the obstacle top is within reach
#: The recovery service's name of this arm's model (services.robots) and where its base is in the world, m.
ROBOT_MODEL = "kinova_gen3_lite"
ROBOT_BASE = (0.0, 0.0, PEDESTAL_HEIGHT)
TOOL_LINK = 7  # tool_frame, between the fingertips
ARM_JOINTS = (0, 1, 2, 3, 4, 5)
FINGER_JOINTS = (9, 10, 11, 12)
FINGER_OPEN = (0.0, 0.0, 0.0, 0.0)
FINGER_CLOSED = (0.55, -0.3, 0.55, -0.3)
ARM_EFFORT = (10.0, 14.0, 10.0, 7.0, 7.0, 7.0)  # N m, from the URDF
ARM_VELOCITY = (1.6, 1.6, 1.6, 1.6, 1.6, 3.2)  # rad/s, from the URDF
# rad/s^2: the URDF gives none; a moderate figure the position controller follows without lagging.
ARM_ACCELERATION = (4.0, 4.0, 4.0, 4.0, 4.0, 8.0)
HOME_JOINTS = (-0.66, -1.0, 0.9, 1.5708, 1.25, -0.95)  # tool down above the picking area
OBJECT_MASS = 0.05
GRASP_HANG = 0.025  # object centre below the tool when held
GRASP_TOOL_Z = OBJECT_HALF + GRASP_HANG  # tool height when grasping an object on the table
CONTAINER_INNER = 0.16  # inner side of the square container
CONTAINER_WALL = (0.01, 0.08)  # thickness, height
PEDESTAL_SIZE = (0.16, 0.16, PEDESTAL_HEIGHT)
IK_POSITION_TOL = 2e-3  # a target counts as reached by IK within this distance
IK_AXIS_WEIGHT = 0.3  # weight of the tool-down axis error against the position error (per metre)
#: A placed object counts as turned to the container's slot within this (its yaw modulo a quarter turn).
SLOT_YAW_TOLERANCE = math.radians(10.0)


def tool_down(yaw: float) -> np.ndarray:
    """Quaternion (x, y, z, w), shape (4,), of the tool pointing down (its z axis along world -z) with its
    x axis turned ``yaw`` rad about +z: Rz(yaw) Rx(pi)."""
    return np.array([math.cos(yaw / 2), math.sin(yaw / 2), 0.0, 0.0])


def quarter_turn_error(yaw: float, target: float) -> float:
    """Signed yaw difference (rad) of a cube's ``yaw`` from ``target``, modulo a quarter turn: in [-pi/4, pi/4)."""
    return float((yaw - target + math.pi / 4) % (math.pi / 2) - math.pi / 4)


def aligned_yaw(yaw: float, near: float) -> float:
    """The yaw (rad) equal to a cube's ``yaw`` modulo a quarter turn that lies nearest ``near``."""
    return near + quarter_turn_error(yaw, near)


def container_parts() -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """(half extents, offset from the container's floor centre) of its floor and four walls, m."""
    thick, height = CONTAINER_WALL
    inner = CONTAINER_INNER
    outer = inner + 2 * thick
    parts = [((outer / 2, outer / 2, thick / 2), (0, 0, thick / 2))]  # floor
    for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        half = (thick / 2, outer / 2, height / 2) if sx else (outer / 2, thick / 2, height / 2)
        offset = ((inner + thick) / 2 * sx, (inner + thick) / 2 * sy, height / 2)
        parts.append((half, offset))
    return parts


class Cell:
    """One PyBullet world (its own DIRECT or GUI connection) built from a Scenario."""

    def __init__(self, scenario: Scenario, *, gui: bool = False):
        self.scenario = scenario
        self.client = pb.connect(pb.GUI if gui else pb.DIRECT)
        self._pb = _Bound(self.client)
        self._pb.setGravity(0, 0, -9.81)
        self._pb.setTimeStep(1.0 / PHYSICS_HZ)
        self._pb.setPhysicsEngineParameter(numSubSteps=1, numSolverIterations=30)
        self.dt = 1.0 / PHYSICS_HZ
        self.time = 0.0
        self.table = self._box(TABLE_SIZE, TABLE_CENTRE, mass=0.0, color=(0.6, 0.45, 0.3, 1))
        self.pedestal = self._box(PEDESTAL_SIZE, (0.0, 0.0, PEDESTAL_HEIGHT / 2), mass=0.0, color=(0.3, 0.3, 0.3, 1))
        self.robot = self._pb.loadURDF(
            str(ROBOT_URDF), [0, 0, PEDESTAL_HEIGHT], useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE
        )
        self.lower = np.array([self._pb.getJointInfo(self.robot, j)[8] for j in ARM_JOINTS])
        self.upper = np.array([self._pb.getJointInfo(self.robot, j)[9] for j in ARM_JOINTS])
        self.objects = [
            self._box(
                (2 * OBJECT_HALF,) * 3, (x, y, OBJECT_HALF), mass=OBJECT_MASS, color=(0.85, 0.2, 0.15, 1), yaw=yaw
            )
            for (x, y), yaw in zip(scenario.objects, scenario.object_yaws)
        ]
        for body in self.objects:
            for link in range(-1, self._pb.getNumJoints(self.robot)):
                # The object is a payload: the fixed grasp constraint holds it, the fingers need not touch it.
                self._pb.setCollisionFilterPair(self.robot, body, link, -1, 0)
        self.container = self._container(scenario.container)
        self.obstacles = [self._obstacle(o) for o in scenario.obstacles]
        self.held: int | None = None
        self._grasp_constraint: int | None = None
        self.set_joints(HOME_JOINTS)
        self.command_joints(HOME_JOINTS)
        self.set_fingers(FINGER_OPEN)

    # -- world building -------------------------------------------------------------------------------
    def _box(self, size, position, *, mass: float, color, yaw: float = 0.0) -> int:
        half = [s / 2 for s in size]
        shape = self._pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half)
        visual = self._pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=color)
        return self._pb.createMultiBody(mass, shape, visual, list(position), pb.getQuaternionFromEuler([0, 0, yaw]))

    def _container(self, centre) -> int:
        parts = container_parts()
        shapes = [self._pb.createCollisionShape(pb.GEOM_BOX, halfExtents=h, collisionFramePosition=o) for h, o in parts]
        visuals = [
            self._pb.createVisualShape(pb.GEOM_BOX, halfExtents=h, visualFramePosition=o, rgbaColor=(0.2, 0.4, 0.8, 1))
            for h, o in parts
        ]
        # One static body with five boxes: a base box plus four walls as fixed links.
        return self._pb.createMultiBody(
            0.0,
            shapes[0],
            visuals[0],
            [centre[0], centre[1], 0.0],
            linkMasses=[0.0] * 4,
            linkCollisionShapeIndices=shapes[1:],
            linkVisualShapeIndices=visuals[1:],
            linkPositions=[[0, 0, 0]] * 4,
            linkOrientations=[[0, 0, 0, 1]] * 4,
            linkInertialFramePositions=[[0, 0, 0]] * 4,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 4,
            linkParentIndices=[0] * 4,
            linkJointTypes=[pb.JOINT_FIXED] * 4,
            linkJointAxis=[[0, 0, 1]] * 4,
        )

    def _obstacle(self, obstacle: Obstacle) -> int:
        size = obstacle.size
        return self._box(
            size,
            (obstacle.position[0], obstacle.position[1], size[2] / 2),
            mass=0.0,
            color=(0.95, 0.75, 0.1, 1),
            yaw=obstacle.yaw,
        )

    @property
    def obstacle(self) -> int | None:
        """Body id of the first obstacle (None: none)."""
        return self.obstacles[0] if self.obstacles else None

    def render(self, camera, noise=None, rng: np.random.Generator | None = None):
        """A depth Frame of ``camera`` (cell_sim.camera.Camera) with ``noise`` (None: exact depth)."""
        from robocell.cell_sim.camera import render

        return render(self.client, camera, noise, rng if rng is not None else np.random.default_rng())

    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- kinematics -----------------------------------------------------------------------------------
    def joints(self) -> np.ndarray:
        """Measured arm joint angles, shape (6,), rad."""
        return np.array([s[0] for s in self._pb.getJointStates(self.robot, ARM_JOINTS)])

    def tool_position(self) -> np.ndarray:
        """Measured tool position, shape (3,), m."""
        return np.array(self._pb.getLinkState(self.robot, TOOL_LINK, computeForwardKinematics=True)[4])

    def tool_orientation(self) -> np.ndarray:
        """Measured tool orientation, a unit quaternion (x, y, z, w), shape (4,)."""
        return np.array(self._pb.getLinkState(self.robot, TOOL_LINK, computeForwardKinematics=True)[5])

    def tool_yaw(self) -> float:
        """Yaw of the tool's x axis about +z, rad (meaningful with the tool pointing down)."""
        rotation = np.array(pb.getMatrixFromQuaternion(self.tool_orientation())).reshape(3, 3)
        return math.atan2(rotation[1, 0], rotation[0, 0])

    @property
    def link_names(self) -> tuple[str, ...]:
        """The arm's URDF link names: the base link, then the child link of every joint."""
        base = self._pb.getBodyInfo(self.robot)[0].decode()
        return (
            base,
            *(self._pb.getJointInfo(self.robot, j)[12].decode() for j in range(self._pb.getNumJoints(self.robot))),
        )

    def link_poses(self) -> np.ndarray:
        """World pose of every link of ``link_names``: (L, 7) position m, quaternion x, y, z, w."""
        base = self._pb.getBasePositionAndOrientation(self.robot)
        states = self._pb.getLinkStates(
            self.robot, list(range(self._pb.getNumJoints(self.robot))), computeForwardKinematics=True
        )
        return np.array([[*base[0], *base[1]], *([*s[4], *s[5]] for s in states)])

    def set_joints(self, joints) -> None:
        """Teleport the arm (no dynamics); used to set up, and by IK to evaluate candidate joints."""
        for j, q in zip(ARM_JOINTS, joints):
            self._pb.resetJointState(self.robot, j, float(q))

    def tool_pose_at(self, joints) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics: tool position (3,) and rotation matrix (3, 3) for ``joints`` (6,)."""
        self.set_joints(joints)
        state = self._pb.getLinkState(self.robot, TOOL_LINK, computeForwardKinematics=True)
        return np.array(state[4]), np.array(self._pb.getMatrixFromQuaternion(state[5])).reshape(3, 3)

    def tool_positions_at(self, joints) -> np.ndarray:
        """Forward kinematics of several joint vectors (K, 6): tool positions (K, 3), m. The arm's state is
        restored."""
        saved = self._saved_joint_states()
        positions = np.array([self.tool_pose_at(q)[0] for q in np.asarray(joints, float)])
        self._restore_joint_states(saved)
        return positions

    def solve_ik(self, target, seed, *, iterations: int = 60, yaw: float | None = None) -> tuple[np.ndarray, float]:
        """Joint angles (6,) putting the tool at ``target`` (3,) pointing down, and the residual distance (m).

        Damped least squares on the constrained directions (position and tool axis; with ``yaw`` (rad) the
        whole orientation tool_down(yaw)), started from ``seed`` and clamped to the joint limits at every step,
        so the answer never leaves the limits: a target the arm cannot reach shows up as a residual above
        IK_POSITION_TOL. The arm's state is restored.
        """
        saved = self._saved_joint_states()
        target = np.asarray(target, float)
        goal = None if yaw is None else np.array(pb.getMatrixFromQuaternion(tool_down(yaw))).reshape(3, 3)
        q = np.clip(np.asarray(seed, float), self.lower, self.upper)
        residual = np.inf
        for _ in range(iterations):
            position, rotation = self.tool_pose_at(q)
            position_error = target - position
            if goal is None:
                axis_error = np.cross(rotation[:, 2], (0.0, 0.0, -1.0))
            else:  # small-angle rotation vector from the tool's axes to the goal's
                axis_error = 0.5 * np.sum(np.cross(rotation.T, goal.T), axis=0)
            residual = float(np.linalg.norm(position_error))
            if residual < 1e-4 and np.linalg.norm(axis_error) < 1e-3:
                break
            all_joints = list(q) + [0.0] * len(FINGER_JOINTS)
            linear, angular = self._pb.calculateJacobian(
                self.robot, TOOL_LINK, [0, 0, 0], all_joints, [0.0] * len(all_joints), [0.0] * len(all_joints)
            )
            jac = np.vstack([np.array(linear)[:, :6], IK_AXIS_WEIGHT * np.array(angular)[:, :6]])
            error = np.concatenate([position_error, IK_AXIS_WEIGHT * axis_error])
            step = jac.T @ np.linalg.solve(jac @ jac.T + 4e-4 * np.eye(6), error)
            q = np.clip(q + step, self.lower, self.upper)
        position, _ = self.tool_pose_at(q)
        residual = float(np.linalg.norm(target - position))
        self._restore_joint_states(saved)
        return q, residual

    def _saved_joint_states(self):
        return [s[:2] for s in self._pb.getJointStates(self.robot, ARM_JOINTS)]

    def _restore_joint_states(self, saved) -> None:
        for j, (q, v) in zip(ARM_JOINTS, saved):
            self._pb.resetJointState(self.robot, j, q, v)
        self._pb.getLinkState(self.robot, TOOL_LINK, computeForwardKinematics=True)

    # -- control --------------------------------------------------------------------------------------
    def command_joints(self, joints) -> None:
        """Joint position targets within the limits, at the URDF effort and velocity limits."""
        joints = np.clip(np.asarray(joints, float), self.lower, self.upper)
        for j, q, force, speed in zip(ARM_JOINTS, joints, ARM_EFFORT, ARM_VELOCITY):
            self._pb.setJointMotorControl2(
                self.robot,
                j,
                pb.POSITION_CONTROL,
                targetPosition=float(q),
                force=force,
                maxVelocity=speed,
                positionGain=0.3,
            )

    def hold(self) -> None:
        """Stop: hold the measured joint angles (the safe state)."""
        self.command_joints(self.joints())

    def set_fingers(self, angles) -> None:
        for j, q in zip(FINGER_JOINTS, angles):
            self._pb.setJointMotorControl2(self.robot, j, pb.POSITION_CONTROL, targetPosition=q, force=2.0)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self._pb.stepSimulation()
            self.time += self.dt

    def move_to(self, target, *, seconds: float = 1.5, yaw: float | None = None) -> float:
        """Move the tool in a straight line to ``target`` over ``seconds`` (not recorded; set-up moves), turning
        it to ``yaw`` rad on the way (None: the tool's yaw is left free).

        Returns the final distance to the target, m.
        """
        start = self.tool_position()
        start_yaw = self.tool_yaw()
        q = self.joints()
        steps = max(1, int(round(seconds / self.dt)))
        for i in range(1, steps + 1):
            s = smoothstep(i / steps)
            if i % 4 == 1 or i == steps:
                along = None if yaw is None else start_yaw + s * (yaw - start_yaw)
                q, _ = self.solve_ik(start + s * (np.asarray(target) - start), q, iterations=20, yaw=along)
                self.command_joints(q)
            self.step()
        self.step(int(0.3 / self.dt))
        return float(np.linalg.norm(self.tool_position() - target))

    def move_joints(self, joints, *, seconds: float = 0.5) -> None:
        """Move the arm to ``joints`` (6,) rad along a smooth joint-space line over ``seconds`` (set-up moves)."""
        start, goal = self.joints(), np.asarray(joints, float)
        steps = max(1, int(round(seconds / self.dt)))
        for i in range(1, steps + 1):
            if i % 4 == 1 or i == steps:
                self.command_joints(start + smoothstep(i / steps) * (goal - start))
            self.step()
        self.step(int(0.2 / self.dt))

    # -- grasping -------------------------------------------------------------------------------------
    def grasp_nearest(self, max_distance: float = 0.05) -> int | None:
        """Attach the object nearest to the tool if its centre is within ``max_distance``; its index."""
        tool = self.tool_position()
        best, best_distance = None, max_distance
        for index in range(len(self.objects)):
            distance = float(np.linalg.norm(self.object_position(index) - (tool - (0, 0, GRASP_HANG))))
            if distance <= best_distance:
                best, best_distance = index, distance
        if best is None:
            return None
        body = self.objects[best]
        tool_state = self._pb.getLinkState(self.robot, TOOL_LINK, computeForwardKinematics=True)
        object_position, object_orientation = self._pb.getBasePositionAndOrientation(body)
        inverse_position, inverse_orientation = pb.invertTransform(tool_state[4], tool_state[5])
        local_position, local_orientation = pb.multiplyTransforms(
            inverse_position, inverse_orientation, object_position, object_orientation
        )
        self._grasp_constraint = self._pb.createConstraint(
            self.robot, TOOL_LINK, body, -1, pb.JOINT_FIXED, [0, 0, 0], local_position, [0, 0, 0], local_orientation
        )
        self._pb.changeConstraint(self._grasp_constraint, maxForce=50.0)
        self.held = best
        self.set_fingers(FINGER_CLOSED)
        return best

    def release(self) -> None:
        if self._grasp_constraint is not None:
            self._pb.removeConstraint(self._grasp_constraint)
        self._grasp_constraint = None
        self.held = None
        self.set_fingers(FINGER_OPEN)

    def object_position(self, index: int) -> np.ndarray:
        return np.array(self._pb.getBasePositionAndOrientation(self.objects[index])[0])

    def object_yaw(self, index: int) -> float:
        """Yaw of object ``index`` about +z, rad."""
        orientation = self._pb.getBasePositionAndOrientation(self.objects[index])[1]
        return float(pb.getEulerFromQuaternion(orientation)[2])

    def reset_object(self, index: int, xy, yaw: float | None = None) -> None:
        """Put object ``index`` back on the table at ``xy``, at ``yaw`` rad (None: the scenario's yaw)."""
        yaw = self.scenario.object_yaws[index] if yaw is None else yaw
        self._pb.resetBasePositionAndOrientation(
            self.objects[index], [xy[0], xy[1], OBJECT_HALF], pb.getQuaternionFromEuler([0, 0, yaw])
        )
        self._pb.resetBaseVelocity(self.objects[index], [0, 0, 0], [0, 0, 0])

    def in_container(self, index: int) -> bool:
        """The object rests inside the container walls, below their rim."""
        position = self.object_position(index)
        inside = np.all(np.abs(position[:2] - np.asarray(self.scenario.container)) <= CONTAINER_INNER / 2)
        return bool(inside and position[2] < CONTAINER_WALL[1])

    def slot_yaw_error(self, index: int) -> float:
        """How far object ``index`` is turned from the container's slot yaw, rad (modulo a quarter turn)."""
        return quarter_turn_error(self.object_yaw(index), self.scenario.slot_yaw)

    # -- contact and clearance ------------------------------------------------------------------------
    def obstacle_contacts(self) -> list[tuple[str, np.ndarray]]:
        """Contacts of the arm or the held object with an obstacle: (what touched, world point (3,))."""
        touching = []
        for obstacle in self.obstacles:
            touching += [
                (f"robot link {c[3]}", np.array(c[6])) for c in self._pb.getContactPoints(self.robot, obstacle)
            ]
            if self.held is not None:
                touching += [
                    ("held object", np.array(c[6]))
                    for c in self._pb.getContactPoints(self.objects[self.held], obstacle)
                ]
        return touching

    def obstacle_clearance(self, search: float = 0.5) -> float:
        """Smallest distance between an obstacle and the arm or the held object, m (inf: none closer
        than ``search`` or no obstacle; negative: penetration)."""
        bodies = [self.robot] + ([self.objects[self.held]] if self.held is not None else [])
        distances = [
            c[8]
            for obstacle in self.obstacles
            for body in bodies
            for c in self._pb.getClosestPoints(body, obstacle, search)
        ]
        return float(min(distances)) if distances else math.inf


class _Bound:
    """pybullet functions bound to one physics client, so several cells can live in one process."""

    def __init__(self, client: int):
        self._client = client

    def __getattr__(self, name):
        function = getattr(pb, name)

        def call(*args, **kwargs):
            return function(*args, physicsClientId=self._client, **kwargs)

        return call


def smoothstep(s):
    """Minimum-jerk phase 0 -> 1 of ``s`` (a number or an array), clipped to [0, 1] outside."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)
