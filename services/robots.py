"""Robot models a recovery answer can carry a joint trajectory for, by name, each loaded once per process.

A model is a URDF shipped with robocell (package data of robocell.cell_sim, installed without the ``sim``
extra), its tool frame, and the velocity and acceleration limits its joint trajectories are timed to.
Needs the ``kinematics`` extra (Pinocchio, toppra).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from importlib.resources import files

from robocell.lfd.errors import InputError, RobocellError
from robocell.lfd.kinematics import Arm, load_arm

ASSETS = files("robocell.cell_sim") / "assets"


@dataclass(frozen=True)
class RobotSpec:
    """Where a robot model comes from and how fast its joints may go (rad/s, rad/s^2)."""

    urdf: str  # path inside robocell.cell_sim's assets
    tool_frame: str
    velocity_limits: tuple[float, ...]
    acceleration_limits: tuple[float, ...]
    home: tuple[float, ...]


#: Kinova Gen3 lite, arm only; limits from Kinova's kortex_description joint_limits.yaml (assets/.../upstream),
#: home = the cell's (tool down above the picking area).
ROBOT_MODELS: dict[str, RobotSpec] = {
    "kinova_gen3_lite": RobotSpec(
        urdf="kinova_gen3_lite/gen3_lite.urdf",
        tool_frame="tool_frame",
        velocity_limits=(0.5, 0.5, 0.5, 0.5, 0.5, 0.5),
        acceleration_limits=(1.0, 0.5, 0.4, 1.0, 10.0, 10.0),
        home=(-0.66, -1.0, 0.9, 1.5708, 1.25, -0.95),
    ),
}

_loaded: dict[str, tuple[Arm, threading.Lock]] = {}
_loading = threading.Lock()


def robot_arm(name: str) -> tuple[Arm, threading.Lock]:
    """The loaded Arm of robot model ``name`` and the lock its users hold (Pinocchio's data is not shared
    safely between threads). Loaded on first use, then kept.

    Raises
    ------
    InputError (field ``robot``) for a name not in ROBOT_MODELS.
    """
    with _loading:
        if name not in _loaded:
            spec = ROBOT_MODELS.get(name)
            if spec is None:
                raise InputError(
                    f"unknown robot model {name!r}; known: {', '.join(sorted(ROBOT_MODELS))}", field="robot", value=name
                )
            arm = load_arm(
                name,
                str(ASSETS / spec.urdf),
                spec.tool_frame,
                velocity_limits=spec.velocity_limits,
                acceleration_limits=spec.acceleration_limits,
                home=spec.home,
            )
            _loaded[name] = (arm, threading.Lock())
        return _loaded[name]


def load_robot_models() -> list[str]:
    """Load every robot model of ROBOT_MODELS and the time scaling's toppra now (a service calls this in a
    thread of its own at start, so that its first joint trajectory does not pay for the imports and the URDF
    parsing, seconds on a loaded machine). Returns the names loaded: none without the kinematics extra."""
    try:
        import toppra  # noqa: F401 (imported for its import time only)
    except ImportError:
        return []
    loaded = []
    for name in ROBOT_MODELS:
        try:
            robot_arm(name)
        except RobocellError:  # the kinematics extra is missing: requests naming a robot say so
            continue
        loaded.append(name)
    return loaded
