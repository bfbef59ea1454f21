"""`robocell serve SERVICE`: run one service until SIGINT/SIGTERM."""

from __future__ import annotations

from pathlib import Path

from robocell.commands.session import DEFAULT_DATA_DIR, default_endpoint


def register(sub) -> None:
    from robocell.services.zenoh_session import SERVICE_NAMES, add_zenoh_arguments

    serve = sub.add_parser("serve", help="run one service until SIGINT/SIGTERM")
    serve.add_argument("service", choices=SERVICE_NAMES, help="the service to run")
    serve.add_argument("--data-dir", default=str(Path(DEFAULT_DATA_DIR) / "store"), help="skill store data directory")
    serve.add_argument(
        "--retrain-interval",
        type=float,
        default=None,
        metavar="S",
        help="learner: retrain skills with new demonstrations every S seconds",
    )
    serve.add_argument(
        "--parent-pid",
        type=int,
        default=None,
        metavar="PID",
        help="stop when process PID is no longer this one's parent (robocell up passes its own)",
    )
    serve.add_argument(
        "--cpu-latency-us",
        type=int,
        default=None,
        metavar="US",
        help="while serving, keep every CPU out of idle states slower than US microseconds to wake from (Linux PM "
        "QoS, /dev/cpu_dma_latency; 0: idle CPUs poll; docs/deployment.md, 'Low latency')",
    )
    add_zenoh_arguments(serve)
    serve.set_defaults(func=cmd_serve)


def cmd_serve(args) -> int:
    import logging

    from robocell.services.cpu_latency import checked_cpu_latency, cpu_latency_held
    from robocell.services.launcher import make_service
    from robocell.services.runtime import run_until_signalled
    from robocell.services.zenoh_session import config_from_args

    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {args.service} %(levelname)s %(message)s")
    checked_cpu_latency(args.cpu_latency_us)
    config = config_from_args(args, default_connect=default_endpoint())
    data_dir = Path(args.data_dir)
    with cpu_latency_held(args.cpu_latency_us) as held:
        if held:
            logging.getLogger("robocell").info("holding the CPU wake-up latency at %d us", args.cpu_latency_us)
        return run_until_signalled(
            lambda session: make_service(
                args.service, session, args.cell, data_dir, retrain_interval=args.retrain_interval
            ),
            config,
            parent_pid=args.parent_pid,
        )
