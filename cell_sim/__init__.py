"""cell_sim: the PyBullet bin-picking cell (Kinova Gen3 lite), its scripted demonstrator, collision anomaly
detection and recovery. Kept light: importing the package does not load pybullet."""

#: Where recovery via-points come from: a corrective demonstration (as in the paper), the obstacles the
#: cameras estimate (perception), or the scenario's true obstacles (geometry: an oracle, for comparison).
VIA_SOURCES = ("corrective", "geometry", "perception")
#: How the cell notices the obstacle: by touching it (as in the paper), or by seeing that the path's swept
#: volume meets it, before and while the path runs (precontact).
DETECT_MODES = ("contact", "precontact")
#: What the cell asks the recovery service for and executes: the full pose (the skill's orientations and the
#: answer's joint trajectory for the cell's robot model, Pinocchio IK in the service) or positions only (the
#: cell's own IK along the position path, tool pointing down, yaw left free).
POSE_MODES = ("full", "position")

#: What to do when pybullet is missing (it ships wheels for CPython 3.10 and 3.11 only).
SIM_EXTRA_HINT = "install robocell[sim] (Python 3.10/3.11): pip install 'robocell[sim]'"


def require_pybullet():
    """The pybullet module, or a RobocellError saying how to install it (field ``extra``, value ``sim``)."""
    try:
        import pybullet
    except ImportError as exc:
        from robocell.lfd.errors import RobocellError

        raise RobocellError(
            f"the PyBullet cell needs pybullet, which is not installed ({exc}); {SIM_EXTRA_HINT}",
            field="extra",
            value="sim",
        ) from None
    return pybullet
