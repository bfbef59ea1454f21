"""`robocell recover` with full poses and a robot: --orientation, --robot, --robot-base, --initial-joints, against
the recovery service's own answer to the same RecoveryRequest (a stack in this process, real Zenoh on loopback)."""

from __future__ import annotations

import numpy as np
import pytest

from robocell.cli import main
from robocell.commands.exits import EXIT_BAD_INPUT
from robocell.schemas import Demonstration, RecoveryPath, RecoveryRequest, TrainRequest
from tests.helpers import running_stack

pytest.importorskip("pinocchio")
pytest.importorskip("toppra")

ROBOT = "kinova_gen3_lite"


def reachable_demonstration(index: int) -> Demonstration:
    """Tool poses of a joint-space curve from the robot's home (every pose reachable), varied per index."""
    from robocell.lfd.kinematics import tool_pose
    from robocell.services.robots import robot_arm

    arm = robot_arm(ROBOT)[0]
    times = np.linspace(0.0, 2.0, 30)
    sweep = np.array([0.3, -0.2, 0.25, 0.2, -0.3, 0.4]) * (1.0 + 0.05 * index)
    poses = [tool_pose(arm, arm.home + s * sweep) for s in times / times[-1]]
    positions, orientations = np.array([p for p, _ in poses]), np.array([q for _, q in poses])
    return Demonstration(
        skill="sweep",
        demo_id=f"d{index}",
        times=times,
        positions=positions,
        orientations=orientations,
        source="test",
    )


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    """(connect arguments, RobocellClient, one demonstration) with 'sweep' learned with its orientations."""
    with running_stack(tmp_path_factory.mktemp("store"), processes=False) as (stack, client):
        demos = [reachable_demonstration(i) for i in range(4)]
        for demo in demos:
            client.put_demo(demo)
        client.train(TrainRequest(skill="sweep", n_components=2, fit_hyperparameters=False, n_points=40))
        yield ["--connect", stack.endpoint, "--cell", stack.cell], client, demos[1]


def test_recover_takes_via_orientations_and_a_robot_as_a_recovery_request_does(cell, tmp_path, capsys):
    # The command gave positions only and no robot: a full-pose recovery and a joint trajectory needed code.
    connect, client, demo = cell
    position = (np.asarray(demo.positions[15]) + [0.0, 0.01, 0.0]).round(6).tolist()
    quaternion = np.asarray(demo.orientations[15]).round(9).tolist()
    late = np.asarray(demo.orientations[24]).round(9).tolist()
    t, t_late = demo.times[15], demo.times[24]
    out = tmp_path / "path.json"
    argv = [
        "recover",
        "sweep",
        "--via",
        ",".join(map(repr, [t, *position])),
        "--orientation",
        ",".join(map(repr, [t, *quaternion])),
        "--orientation",
        ",".join(map(repr, [t_late, *late])),
        "--robot",
        ROBOT,
        "--robot-base",
        "0.0,0.0,0.0",
        "--n-points",
        "30",
        "--json",
        str(out),
        *connect,
    ]
    assert main(argv) == 0, capsys.readouterr().err
    printed = capsys.readouterr().out
    assert f"joint trajectory for {ROBOT}: 30 points over" in printed
    path = RecoveryPath.model_validate_json(out.read_text())
    expected = client.recover(
        RecoveryRequest(
            skill="sweep",
            via_points=[
                {"t": t, "position": position, "orientation": quaternion},
                {"t": t_late, "orientation": late},
            ],
            n_points=30,
            robot=ROBOT,
            robot_base=[0.0, 0.0, 0.0],
        )
    )
    np.testing.assert_allclose(path.mean_array(), expected.mean_array(), atol=1e-12)
    np.testing.assert_allclose(path.orientations, expected.orientations, atol=1e-12)
    np.testing.assert_allclose(path.joint_trajectory.positions, expected.joint_trajectory.positions, atol=1e-9)
    without = client.recover(RecoveryRequest(skill="sweep", via_points=[{"t": t, "position": position}], n_points=30))
    assert not np.allclose(path.orientations, without.orientations, atol=1e-6)  # the orientations were used

    # where IK starts is passed on too
    start = ",".join(repr(float(q) + 0.01) for q in path.joint_trajectory.positions[0])
    assert main([*argv[: -len(connect) - 2], f"--initial-joints={start}", *connect]) == 0, capsys.readouterr().err


@pytest.mark.parametrize(
    ("extra", "fragment"),
    [
        (
            ["--orientation", "1.0,0,0,1"],
            "--orientation '1.0,0,0,1' needs a time and a quaternion (5 numbers), got 4",
        ),
        (["--orientation", "1.0,0,0,x,1"], "--orientation '1.0,0,0,x,1' must be T,QX,QY,QZ,QW numbers"),
        (["--robot-base", "a,b,c"], "--robot-base 'a,b,c' must be X,Y,Z numbers"),
        (["--orientation", "0.7,0,0,0,2"], "--orientation '0.7,0,0,0,2': "),
        (["--robot-base", "0.1,0.2"], "robot_base"),
        (["--robot", "r2d2"], "unknown robot model 'r2d2'"),
        # an orientation joined to the --via at its time: a refusal of it names the --orientation
        (["--orientation", "1.0,0,0,0,2"], "--orientation '1.0,0,0,0,2': "),
        # refused by the service, which counts via-orientations apart: named by the request's via-point
        (["--orientation", "99,0,0,0,1"], "--orientation '99,0,0,0,1': via_points[1]: "),
        (["--robot-base", "0,0,0"], "robot_base is for the joint trajectory of a robot, but no robot is named"),
    ],
)
def test_bad_poses_and_robots_are_refused_by_option(cell, capsys, extra, fragment):
    connect, _client, _demo = cell
    assert main(["recover", "sweep", "--via", "1.0,0.3,0.1,0.3", *extra, *connect]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert fragment in err and "Traceback" not in err, err


def test_an_orientation_alone_is_a_request(cell, capsys):
    connect, _client, demo = cell
    q = ",".join(repr(v) for v in [demo.times[10], *np.asarray(demo.orientations[10]).round(9).tolist()])
    assert main(["recover", "sweep", "--orientation", q, *connect]) == 0, capsys.readouterr().err
