"""`robocell up`: the embedded Zenoh router and the three services as processes, until Ctrl-C."""

from __future__ import annotations

import sys
from pathlib import Path

from robocell.commands.session import DEFAULT_DATA_DIR


def register(sub) -> None:
    from robocell.services.zenoh_session import DEFAULT_CELL, DEFAULT_PORT

    up = sub.add_parser("up", help="embedded Zenoh router + the three services as processes (Ctrl-C stops all)")
    up.add_argument("--data-dir", default=DEFAULT_DATA_DIR, help=f"store data and logs (default ./{DEFAULT_DATA_DIR})")
    up.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"router port on 127.0.0.1 (default {DEFAULT_PORT})")
    up.add_argument("--cell", default=DEFAULT_CELL, help=f"cell id in every key expression (default {DEFAULT_CELL})")
    up.add_argument("--secure", action="store_true", help="TLS, user/password and access control (services.security)")
    up.add_argument(
        "--cert-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="with --secure: certificates, keys and passwords here (made when missing), not in DATA_DIR/certs",
    )
    up.add_argument(
        "--retrain-interval",
        type=float,
        default=None,
        metavar="S",
        help="learner retrains skills with new demonstrations every S seconds",
    )
    up.add_argument(
        "--recovery-replicas",
        type=int,
        default=1,
        metavar="N",
        help="run N recovery service processes: requests are answered while any of them lives (default 1)",
    )
    up.set_defaults(func=cmd_up)


def cmd_up(args) -> int:
    from robocell.services.launcher import launch_stack
    from robocell.services.runtime import stop_on_signals
    from robocell.services.zenoh_session import SERVICE_NAMES

    service_options = {"learner": ["--retrain-interval", str(args.retrain_interval)]} if args.retrain_interval else {}
    print(
        f"robocell: starting router on port {args.port} and {', '.join(SERVICE_NAMES)}...", file=sys.stderr, flush=True
    )
    stack = launch_stack(
        args.data_dir,
        cell=args.cell,
        port=args.port,
        secure=args.secure,
        cert_dir=args.cert_dir,
        service_options=service_options,
        recovery_replicas=args.recovery_replicas,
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
