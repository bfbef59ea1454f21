"""`robocell recover SKILL --via T,X,Y,Z ... [--orientation T,QX,QY,QZ,QW ...] [--robot NAME]`: ask the recovery
service for a path through via-points (and via-orientations), with its joint trajectory for a robot."""

from __future__ import annotations

import re

from robocell.commands.output import prepare_output, write_json
from robocell.commands.session import add_session_arguments, command_session
from robocell.lfd.errors import InputError, RobocellError


def register(sub) -> None:
    from robocell.schemas import METHOD_NAMES as methods
    from robocell.schemas import RecoveryRequest

    recover = sub.add_parser("recover", help="ask the recovery service for a path through via-points")
    recover.add_argument("skill", help="skill whose model plans the path")
    recover.add_argument(
        "--via",
        action="append",
        default=[],
        metavar="T,X,Y,Z",
        help="a via-point: its time (s) first, then its coordinates (m), e.g. 2.0,0.6,0.05,0.25 (repeatable; a "
        "negative first number needs '=': --via=-0.1,...)",
    )
    recover.add_argument(
        "--orientation",
        action="append",
        default=[],
        metavar="T,QX,QY,QZ,QW",
        help="a tool orientation the path must pass at time T (s), a unit quaternion; at the time of a --via it "
        "joins that via-point, else it is a via-point of its own (repeatable; skills learned with orientations)",
    )
    recover.add_argument(
        "--learned-path", action="store_true", help="ask for the learned path itself, without via-points"
    )
    defaults = {name: field.default for name, field in RecoveryRequest.model_fields.items()}
    recover.add_argument(
        "--method", choices=methods, default=defaults["method"], help=f"planner (default {defaults['method']})"
    )
    recover.add_argument(
        "--n-points", type=int, default=defaults["n_points"], help=f"query grid length (default {defaults['n_points']})"
    )
    recover.add_argument("--version", type=int, default=None, help="model version (default latest)")
    recover.add_argument(
        "--skill-cell",
        default=None,
        metavar="CELL",
        help="plan with the skill another cell shares with this one (default this cell's own)",
    )
    recover.add_argument(
        "--robot",
        default=None,
        metavar="NAME",
        help="a robot model (kinova_gen3_lite): the answer then carries the path's joint trajectory for it",
    )
    recover.add_argument(
        "--robot-base",
        default=None,
        metavar="X,Y,Z",
        help="where the robot's base is in the path's frame, m (frames parallel; default the origin)",
    )
    recover.add_argument(
        "--initial-joints",
        default=None,
        metavar="Q1,Q2,...",
        help="the robot's joint positions now, rad: inverse kinematics starts there (default the model's home)",
    )
    recover.add_argument("--plot", default=None, metavar="OUT.png", help="plot the path and its band here")
    recover.add_argument(
        "--json", default=None, metavar="OUT.json", help="write the RecoveryPath as JSON here ('-': stdout)"
    )
    add_session_arguments(recover)
    recover.set_defaults(func=cmd_recover)


def told_with_via_option(error, sources: list[dict[str, str]]):
    """``error`` (local, or a service's ServiceError) with the option it is about put first when its field names
    one via-point (``via_points[i]...``): of ``sources[i]`` (:func:`via_points_of`), the ``--orientation`` when the
    field is about the orientation and one gave it, else the ``--via``; else ``error`` itself."""
    from robocell.schemas.errors import ServiceError

    found = re.match(r"via_points\[(\d+)\](\.orientation)?", error.field or "")
    if found is None or int(found.group(1)) >= len(sources):
        return error
    given = sources[int(found.group(1))]
    option = given.get("orientation") if found.group(2) else None
    message = f"{option or given.get('position') or given['orientation']}: {error.message}"
    if isinstance(error, ServiceError):
        return ServiceError(error.reply.model_copy(update={"message": message}))
    return type(error)(message, field=error.field, value=error.value)


def numbers_of(text: str, option: str, shape: str) -> list[float]:
    """The comma-separated numbers of ``option``'s value ``text``; InputError naming the option otherwise (its
    field the request's, ``--robot-base`` -> ``robot_base``: bad input, as the request's own checks say)."""
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        field = option.lstrip("-").replace("-", "_")
        raise InputError(f"{option} {text!r} must be {shape} numbers", field=field, value=text) from None


def parse_via(text: str) -> dict:
    """``T,X,Y,Z[,...]`` -> a ViaPoint mapping (time in s, position in m)."""
    values = numbers_of(text, "--via", "T,X,Y,Z")
    if len(values) < 2:
        raise InputError(f"--via {text!r} needs a time and at least one coordinate", field="via", value=text)
    return {"t": values[0], "position": values[1:]}


def via_points_of(via_texts: list[str], orientation_texts: list[str]) -> tuple[list[dict], list[dict[str, str]]]:
    """The request's via-points of ``--via T,X,Y,Z`` and ``--orientation T,QX,QY,QZ,QW`` options, and the options
    each came from (``{"position": "--via '...'", "orientation": "--orientation '...'"}``, for errors): an
    orientation at the time of a --via joins it, the others follow as orientation-only via-points, in the order
    given."""
    points = [parse_via(text) for text in via_texts]
    sources = [{"position": f"--via {text!r}"} for text in via_texts]
    at = {point["t"]: i for i, point in enumerate(points)}
    for text in orientation_texts:
        values = numbers_of(text, "--orientation", "T,QX,QY,QZ,QW")
        if len(values) != 5:
            raise InputError(
                f"--orientation {text!r} needs a time and a quaternion (5 numbers), got {len(values)}",
                field="orientation",
                value=text,
            )
        t, quaternion = values[0], values[1:]
        if t in at and "orientation" not in points[at[t]]:
            points[at[t]]["orientation"] = quaternion
            sources[at[t]]["orientation"] = f"--orientation {text!r}"
        else:  # a time of its own (or twice the same time: the request's duplicate check names it)
            at.setdefault(t, len(points))
            points.append({"t": t, "orientation": quaternion})
            sources.append({"orientation": f"--orientation {text!r}"})
    return points, sources


def cmd_recover(args) -> int:
    from robocell.schemas import RecoveryRequest
    from robocell.services.client import RobocellClient

    if not args.via and not args.orientation and not args.learned_path:
        raise InputError(
            "give the via-points as --via T,X,Y,Z or --orientation T,QX,QY,QZ,QW (repeatable), or --learned-path "
            "for the learned path itself",
            field="--via",
            value=[],
        )
    via_points, sources = via_points_of(args.via, args.orientation)
    data = {
        "skill": args.skill,
        "via_points": via_points,
        "n_points": args.n_points,
        "method": args.method,
        "model_version": args.version,
        "learned_path": args.learned_path,
        "skill_cell": args.skill_cell,
        "robot": args.robot,
    }
    if args.robot_base is not None:
        data["robot_base"] = numbers_of(args.robot_base, "--robot-base", "X,Y,Z")
    if args.initial_joints is not None:
        data["initial_joints"] = numbers_of(args.initial_joints, "--initial-joints", "Q1,Q2,...")
    try:
        request = RecoveryRequest.from_data(data)
    except RobocellError as exc:
        raise told_with_via_option(exc, sources) from None
    learned = None
    with command_session(args) as session:
        client = RobocellClient(session, args.cell)
        try:
            path = client.recover(request)
        except RobocellError as exc:
            raise told_with_via_option(exc, sources) from None
        if args.plot and request.via_points:  # the same model's learned path beside it: how far via-points pulled
            pinned = {"via_points": [], "learned_path": True, "model_version": path.model_version}
            learned = client.recover(request.model_copy(update=pinned))
    mean = path.mean_array()
    print(
        f"{path.skill} v{path.model_version} {path.method}: {len(path.times)} points over "
        f"{path.times[0]:g}..{path.times[-1]:g} s, computed in {path.compute_time_ms:.2f} ms"
    )
    print(f"start {mean[0].round(4).tolist()}  end {mean[-1].round(4).tolist()}")
    trajectory = path.joint_trajectory
    if trajectory is not None:
        joints = ", ".join(trajectory.joint_names)
        print(
            f"joint trajectory for {trajectory.robot}: {len(trajectory.times)} points over "
            f"{trajectory.times[-1]:.2f} s (time-scaled to its joint limits), joints {joints}"
        )
    write_json(args.json, path.model_dump_json(indent=1))
    if args.plot:
        plot_recovery(path, request, args.plot, learned)
        print(f"wrote {args.plot}")
    return 0


def plot_recovery(path, request, out: str, learned=None) -> None:
    """One panel per coordinate: mean with its 2-standard-deviation band (as the cell's figures and ``bench
    adapt``'s; ``bench table1``'s draw 1 sd, as the paper's), via-points as dots, and the ``learned`` path (a
    RecoveryPath without via-points) dashed."""
    import numpy as np
    from matplotlib.figure import Figure  # no pyplot: no global backend state to set or race with

    times, mean = path.times_array(), path.mean_array()
    std = np.sqrt(np.maximum(np.diagonal(path.covariance_array(), axis1=1, axis2=2), 0.0))
    dims = mean.shape[1]
    fig = Figure(figsize=(7, 2.2 * dims))
    axes = fig.subplots(dims, 1, sharex=True, squeeze=False)
    for d, ax in enumerate(axes[:, 0]):
        ax.fill_between(times, mean[:, d] - 2 * std[:, d], mean[:, d] + 2 * std[:, d], alpha=0.3, label="±2 sd")
        ax.plot(times, mean[:, d], label=f"{path.method} mean")
        if learned is not None:
            ax.plot(learned.times_array(), learned.mean_array()[:, d], "k--", lw=1, label="learned path")
        for via in request.via_points:
            if via.position is not None:  # an orientation-only via-point has no place on these axes
                ax.plot(via.t, via.position[d], "ko", ms=4)
        ax.set_ylabel("xyz"[d] + " (m)" if dims <= 3 else f"y{d} (m)")
    axes[-1, 0].set_xlabel("t (s)")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle(f"{path.skill} v{path.model_version}: recovery path")
    fig.tight_layout()
    fig.savefig(prepare_output(out), dpi=110)
