"""`robocell up | serve | import | record | train | recover`: run the services and talk to them."""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from pathlib import Path

from robocell.commands.output import prepare_output, write_json

DEFAULT_DATA_DIR = "robocell-data"


def _default_endpoint() -> str:
    """Where `robocell up` listens by default."""
    from robocell.services.zenoh_session import DEFAULT_PORT, loopback_endpoint

    return loopback_endpoint(DEFAULT_PORT)


@contextmanager
def _session(args):
    """A Zenoh session from the command's options (default: connect to `robocell up` on loopback)."""
    from robocell.services.zenoh_session import config_from_args, open_session

    session = open_session(config_from_args(args, default_connect=_default_endpoint()), timeout=10.0)
    try:
        yield session
    finally:
        session.close()


def _progress(done: int, total: int, what: str) -> None:
    end = "\n" if done == total else ""
    print(f"\r{what}: {done}/{total}", end=end, file=sys.stderr, flush=True)


# -- up / serve -------------------------------------------------------------------------------------
def cmd_up(args) -> int:
    from robocell.services.launcher import launch_stack
    from robocell.services.runtime import stop_on_signals
    from robocell.services.zenoh_session import SERVICE_NAMES

    service_options = {"learner": ["--retrain-interval", str(args.retrain_interval)]} if args.retrain_interval else {}
    print(
        f"robocell: starting router on port {args.port} and {', '.join(SERVICE_NAMES)}...", file=sys.stderr, flush=True
    )
    stack = launch_stack(
        args.data_dir, cell=args.cell, port=args.port, secure=args.secure, service_options=service_options
    )
    try:
        print(
            f"robocell: cell {args.cell} up at {stack.endpoint} (data in {Path(args.data_dir).resolve()}, "
            f"logs in {stack.log_dir}); Ctrl-C stops all",
            file=sys.stderr,
            flush=True,
        )
        with stop_on_signals() as stop:
            while not stop.wait(0.5):
                for name, process in list(stack.processes.items()):
                    if process.poll() is not None:  # a crashed service is restarted, a cell runs for months
                        print(f"robocell: {name} exited with {process.returncode}; restarting", file=sys.stderr)
                        stack.start_service(name)
    finally:
        stack.stop()
        print("robocell: stopped", file=sys.stderr)
    return 0


def cmd_serve(args) -> int:
    import logging

    from robocell.services.launcher import make_service
    from robocell.services.runtime import run_until_signalled
    from robocell.services.zenoh_session import config_from_args

    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {args.service} %(levelname)s %(message)s")
    config = config_from_args(args, default_connect=_default_endpoint())
    data_dir = Path(args.data_dir)
    return run_until_signalled(
        lambda session: make_service(
            args.service, session, args.cell, data_dir, retrain_interval=args.retrain_interval
        ),
        config,
    )


# -- import / record --------------------------------------------------------------------------------
def cmd_import(args) -> int:
    from robocell.services.client import RobocellClient
    from robocell.services.importer import demonstrations_from_path

    demos = demonstrations_from_path(args.path, args.skill, **bag_options_of(args))
    duplicates = 0
    with _session(args) as session:
        client = RobocellClient(session, args.cell)
        for i, demo in enumerate(demos, start=1):
            ack = client.put_demo(demo, ack=not args.no_ack)
            duplicates += bool(ack and ack.duplicate)
            _progress(i, len(demos), f"importing into {args.skill}")
    note = f" ({duplicates} already stored)" if duplicates else ""
    print(f"imported {len(demos)} demonstrations of {args.skill}{note}")
    return 0


def bag_options_of(args) -> dict:
    """The ROS bag options of `robocell import` as keyword arguments of importer.demonstrations_from_path."""
    if args.topic is None:
        return {}
    return {
        "topic": args.topic,
        "frames": tuple(args.frames) if args.frames else None,
        "joints": args.joints.split(",") if args.joints else None,
        "marker_topic": args.marker_topic,
        "pause_s": None if args.no_split else args.pause,
        "still_m": args.still,
    }


def cmd_record(args) -> int:
    from robocell.services.recorder import Recorder
    from robocell.services.runtime import stop_on_signals
    from robocell.services.zenoh_session import Keys

    keys = Keys(args.cell)
    key = args.key or keys.everything
    with _session(args) as session, stop_on_signals() as stop:
        recorder = Recorder(session, args.out, key, keys)
        print(f"recording {key} to {args.out} (Ctrl-C to stop)", file=sys.stderr, flush=True)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        while not stop.wait(0.1):
            if deadline is not None and time.monotonic() >= deadline:
                break
        count = recorder.close()
    print(f"recorded {count} messages to {args.out}")
    return 0


# -- train / recover --------------------------------------------------------------------------------
def cmd_train(args) -> int:
    from robocell.schemas import TrainRequest
    from robocell.services.client import RobocellClient

    data = {
        "skill": args.skill,
        "n_components": args.components,
        "duration": args.duration,
        "n_points": args.n_points,
        "fit_hyperparameters": not args.no_fit,
        "seed": args.seed,
    }
    if args.kernel:  # else the request's default kernel
        data["kernels"] = args.kernel[0] if len(args.kernel) == 1 else args.kernel
    request = TrainRequest.from_data(data)
    with _session(args) as session:
        print(f"training {args.skill}...", file=sys.stderr, flush=True)
        reply = RobocellClient(session, args.cell).train(request, timeout=args.timeout)
    print(
        f"{reply.skill} version {reply.version}: {len(reply.demo_ids)} demos, K={reply.n_components}, "
        f"kernels {','.join(reply.kernels)}, time range {reply.time_range[0]:g}..{reply.time_range[1]:g} s, "
        f"trained in {reply.train_time_s:.2f} s"
    )
    return 0


def parse_via(text: str) -> dict:
    """``T,X,Y,Z[,...]`` -> a ViaPoint mapping (time in s, position in m)."""
    from robocell.lfd.errors import InputError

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

    request = RecoveryRequest.from_data(
        {
            "skill": args.skill,
            "via_points": [parse_via(v) for v in args.via],
            "n_points": args.n_points,
            "method": args.method,
            "model_version": args.version,
        }
    )
    with _session(args) as session:
        path = RobocellClient(session, args.cell).recover(request)
    mean = path.mean_array()
    print(
        f"{path.skill} v{path.model_version} {path.method}: {len(path.times)} points over "
        f"{path.times[0]:g}..{path.times[-1]:g} s, computed in {path.compute_time_ms:.2f} ms"
    )
    print(f"start {mean[0].round(4).tolist()}  end {mean[-1].round(4).tolist()}")
    write_json(args.json, path.model_dump_json(indent=1))
    if args.plot:
        plot_recovery(path, request, args.plot)
        print(f"wrote {args.plot}")
    return 0


def plot_recovery(path, request, out: str) -> None:
    """One panel per coordinate: mean with a one-standard-deviation band, via-points as dots."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    times, mean = path.times_array(), path.mean_array()
    std = np.sqrt(np.maximum(np.diagonal(path.covariance_array(), axis1=1, axis2=2), 0.0))
    dims = mean.shape[1]
    fig, axes = plt.subplots(dims, 1, figsize=(7, 2.2 * dims), sharex=True, squeeze=False)
    for d, ax in enumerate(axes[:, 0]):
        ax.fill_between(times, mean[:, d] - std[:, d], mean[:, d] + std[:, d], alpha=0.3, label="±1 std")
        ax.plot(times, mean[:, d], label=f"{path.method} mean")
        for via in request.via_points:
            ax.plot(via.t, via.position[d], "ko", ms=4)
        ax.set_ylabel("xyz"[d] + " (m)" if dims <= 3 else f"y{d} (m)")
    axes[-1, 0].set_xlabel("t (s)")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle(f"{path.skill} v{path.model_version}: recovery path")
    fig.tight_layout()
    fig.savefig(prepare_output(out), dpi=110)
    plt.close(fig)


# -- registration -----------------------------------------------------------------------------------
def register(sub) -> None:
    from robocell.schemas import METHOD_NAMES as methods
    from robocell.schemas import RecoveryRequest, TrainRequest
    from robocell.services.bags import DEFAULT_PAUSE_S, DEFAULT_STILL_M
    from robocell.services.client import TRAIN_TIMEOUT_S
    from robocell.services.zenoh_session import DEFAULT_CELL, DEFAULT_PORT, SERVICE_NAMES, add_zenoh_arguments

    up = sub.add_parser("up", help="embedded Zenoh router + the three services as processes (Ctrl-C stops all)")
    up.add_argument("--data-dir", default=DEFAULT_DATA_DIR, help=f"store data and logs (default ./{DEFAULT_DATA_DIR})")
    up.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"router port on 127.0.0.1 (default {DEFAULT_PORT})")
    up.add_argument("--cell", default=DEFAULT_CELL, help=f"cell id in every key expression (default {DEFAULT_CELL})")
    up.add_argument("--secure", action="store_true", help="TLS, user/password and access control (services.security)")
    up.add_argument(
        "--retrain-interval",
        type=float,
        default=None,
        metavar="S",
        help="learner retrains skills with new demonstrations every S seconds",
    )
    up.set_defaults(func=cmd_up)

    serve = sub.add_parser("serve", help="run one service until SIGINT/SIGTERM")
    serve.add_argument("service", choices=SERVICE_NAMES)
    serve.add_argument("--data-dir", default=str(Path(DEFAULT_DATA_DIR) / "store"), help="skill store data directory")
    serve.add_argument(
        "--retrain-interval",
        type=float,
        default=None,
        metavar="S",
        help="learner: retrain skills with new demonstrations every S seconds",
    )
    add_zenoh_arguments(serve)
    serve.set_defaults(func=cmd_serve)

    imp = sub.add_parser("import", help="send demonstrations (CSV directory, MCAP file or ROS bag) to the skill store")
    imp.add_argument("path", help="directory of t,x,y,z CSV files, an .mcap file, or a ROS bag (rosbag2 or ROS 1)")
    imp.add_argument("--skill", required=True)
    bag = imp.add_argument_group("ROS bags (extra ros2; rule in docs/ros2.md)")
    bag.add_argument("--topic", default=None, help="the PoseStamped, TFMessage or JointState topic to read")
    bag.add_argument("--frames", nargs=2, metavar=("PARENT", "CHILD"), help="TFMessage: the transform to follow")
    bag.add_argument("--joints", default=None, metavar="A,B,...", help="JointState: joints, in order (default all)")
    bag.add_argument("--marker-topic", default=None, help="split at start/stop messages (String or Bool) here")
    bag.add_argument(
        "--pause",
        type=float,
        default=DEFAULT_PAUSE_S,
        metavar="S",
        help=f"else split at pauses of S s ({DEFAULT_PAUSE_S:g})",
    )
    bag.add_argument(
        "--still",
        type=float,
        default=DEFAULT_STILL_M,
        metavar="M",
        help=f"moving less than M is still ({DEFAULT_STILL_M:g})",
    )
    bag.add_argument("--no-split", action="store_true", help="the whole topic is one demonstration")
    imp.add_argument("--no-ack", action="store_true", help="plain puts, no acknowledgement")
    add_zenoh_arguments(imp)
    imp.set_defaults(func=cmd_import)

    rec = sub.add_parser("record", help="record matching Zenoh traffic to MCAP until stopped")
    rec.add_argument("--out", required=True, help="output .mcap file")
    rec.add_argument("--key", default=None, help="key expression (default robocell/<cell>/**)")
    rec.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    add_zenoh_arguments(rec)
    rec.set_defaults(func=cmd_record)

    train = sub.add_parser("train", help="train a new model version of a skill from its stored demonstrations")
    train.add_argument("skill")
    defaults = {name: field.default for name, field in TrainRequest.model_fields.items()}  # one place: the schema
    train.add_argument(
        "--components",
        type=int,
        default=defaults["n_components"],
        help=f"GMM components K (default {defaults['n_components']})",
    )
    train.add_argument(
        "--kernel",
        action="append",
        default=None,
        help="kernel name (se, matern12/32/52, matern:<nu>); once, or once per component "
        f"(default {defaults['kernels']})",
    )
    train.add_argument("--duration", type=float, default=None, help="aligned duration in s (default: reference demo)")
    train.add_argument(
        "--n-points",
        type=int,
        default=defaults["n_points"],
        help=f"alignment grid length (default {defaults['n_points']})",
    )
    train.add_argument("--no-fit", action="store_true", help="skip the hyperparameter fit")
    train.add_argument("--seed", type=int, default=defaults["seed"])
    train.add_argument(
        "--timeout",
        type=float,
        default=TRAIN_TIMEOUT_S,
        help=f"seconds to wait for the learner (default {TRAIN_TIMEOUT_S:g})",
    )
    add_zenoh_arguments(train)
    train.set_defaults(func=cmd_train)

    recover = sub.add_parser("recover", help="ask the recovery service for a path through via-points")
    recover.add_argument("skill")
    recover.add_argument("--via", action="append", default=[], metavar="T,X,Y,Z", help="a via-point (repeatable)")
    defaults = {name: field.default for name, field in RecoveryRequest.model_fields.items()}
    recover.add_argument("--method", choices=methods, default=defaults["method"])
    recover.add_argument(
        "--n-points", type=int, default=defaults["n_points"], help=f"query grid length (default {defaults['n_points']})"
    )
    recover.add_argument("--version", type=int, default=None, help="model version (default latest)")
    recover.add_argument("--plot", default=None, metavar="OUT.png")
    recover.add_argument("--json", default=None, metavar="OUT.json")
    add_zenoh_arguments(recover)
    recover.set_defaults(func=cmd_recover)
