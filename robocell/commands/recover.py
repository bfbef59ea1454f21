"""`robocell recover SKILL --via T,X,Y,Z ...`: ask the recovery service for a path through via-points."""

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
    recover.add_argument("--plot", default=None, metavar="OUT.png", help="plot the path and its band here")
    recover.add_argument(
        "--json", default=None, metavar="OUT.json", help="write the RecoveryPath as JSON here ('-': stdout)"
    )
    add_session_arguments(recover)
    recover.set_defaults(func=cmd_recover)


def told_with_via_option(error, via_texts: list[str]):
    """``error`` (local, or a service's ServiceError) with the ``--via`` text it is about put first when its
    field names one via-point (``via_points[i]...``: the i-th --via), else ``error`` itself."""
    from robocell.schemas.errors import ServiceError

    found = re.match(r"via_points\[(\d+)\]", error.field or "")
    if found is None or int(found.group(1)) >= len(via_texts):
        return error
    message = f"--via {via_texts[int(found.group(1))]!r}: {error.message}"
    if isinstance(error, ServiceError):
        return ServiceError(error.reply.model_copy(update={"message": message}))
    return type(error)(message, field=error.field, value=error.value)


def parse_via(text: str) -> dict:
    """``T,X,Y,Z[,...]`` -> a ViaPoint mapping (time in s, position in m)."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"--via {text!r} must be T,X,Y,Z numbers", field="via", value=text) from None
    if len(values) < 2:
        raise InputError(f"--via {text!r} needs a time and at least one coordinate", field="via", value=text)
    return {"t": values[0], "position": values[1:]}


def cmd_recover(args) -> int:
    from robocell.schemas import RecoveryRequest
    from robocell.services.client import RobocellClient

    if not args.via and not args.learned_path:
        raise InputError(
            "give the via-points as --via T,X,Y,Z (repeatable), or --learned-path for the learned path itself",
            field="--via",
            value=[],
        )
    try:
        request = RecoveryRequest.from_data(
            {
                "skill": args.skill,
                "via_points": [parse_via(v) for v in args.via],
                "n_points": args.n_points,
                "method": args.method,
                "model_version": args.version,
                "learned_path": args.learned_path,
                "skill_cell": args.skill_cell,
            }
        )
    except RobocellError as exc:
        raise told_with_via_option(exc, args.via) from None
    learned = None
    with command_session(args) as session:
        client = RobocellClient(session, args.cell)
        try:
            path = client.recover(request)
        except RobocellError as exc:
            raise told_with_via_option(exc, args.via) from None
        if args.plot and request.via_points:  # the same model's learned path beside it: how far via-points pulled
            pinned = {"via_points": [], "learned_path": True, "model_version": path.model_version}
            learned = client.recover(request.model_copy(update=pinned))
    mean = path.mean_array()
    print(
        f"{path.skill} v{path.model_version} {path.method}: {len(path.times)} points over "
        f"{path.times[0]:g}..{path.times[-1]:g} s, computed in {path.compute_time_ms:.2f} ms"
    )
    print(f"start {mean[0].round(4).tolist()}  end {mean[-1].round(4).tolist()}")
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
            ax.plot(via.t, via.position[d], "ko", ms=4)
        ax.set_ylabel("xyz"[d] + " (m)" if dims <= 3 else f"y{d} (m)")
    axes[-1, 0].set_xlabel("t (s)")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle(f"{path.skill} v{path.model_version}: recovery path")
    fig.tight_layout()
    fig.savefig(prepare_output(out), dpi=110)
