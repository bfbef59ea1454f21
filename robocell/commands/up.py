"""`robocell up`: the embedded Zenoh router and the three services as processes, until Ctrl-C."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from robocell.commands.exits import EXIT_USAGE
from robocell.commands.session import DEFAULT_DATA_DIR


class _OneEndpoint(argparse.Action):
    """``up --connect`` joins one router: a second one is refused, not silently kept instead of the first."""

    def __call__(self, parser, namespace, value, option_string=None):
        if getattr(namespace, self.dest) is not None:
            parser.error(
                f"{option_string} joins one router; got a second ({value!r}): give several routers to the clients "
                "(--connect is repeatable there), or link the routers themselves"
            )
        setattr(namespace, self.dest, value)


def register(sub) -> None:
    from robocell.services.zenoh_session import DEFAULT_CELL, DEFAULT_PORT

    up = sub.add_parser(
        "up",
        help="embedded Zenoh router + the three services as processes (Ctrl-C stops all)",
        description="Start the cell: a Zenoh router on 127.0.0.1:PORT (or --listen endpoints), the skill store, the "
        "learner and the recovery service as processes, restarted when one exits, until Ctrl-C. With --connect "
        "the services join a router that is already running (rmw_zenohd for ROS 2 nodes) instead.",
    )
    up.add_argument("--data-dir", default=DEFAULT_DATA_DIR, help=f"store data and logs (default ./{DEFAULT_DATA_DIR})")
    up.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"router port on 127.0.0.1 (default {DEFAULT_PORT})")
    up.add_argument("--cell", default=DEFAULT_CELL, help=f"cell id in every key expression (default {DEFAULT_CELL})")
    up.add_argument("--secure", action="store_true", help="TLS, user/password and access control (services.security)")
    up.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="router endpoint, e.g. tls/0.0.0.0:7447 or tcp/192.168.1.5:7447 (repeatable; default "
        "127.0.0.1:PORT); the services dial the first one",
    )
    up.add_argument(
        "--connect",
        default=None,
        action=_OneEndpoint,
        metavar="ENDPOINT",
        help="join the router already running at ENDPOINT (e.g. rmw_zenohd's tcp/127.0.0.1:7447) instead of "
        "starting one; not with --secure",
    )
    up.add_argument(
        "--secrets-dir",
        "--cert-dir",
        dest="secrets_dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="with --secure: certificates, keys, passwords and client configs here, one directory per "
        "identity (made when missing), not in DATA_DIR/secrets",
    )
    up.add_argument(
        "--share-skill",
        action="append",
        default=[],
        metavar="SKILL:CELL",
        help="with --secure: cell CELL may plan with this cell's skill SKILL (its recovery service reads "
        "the skill's models); CELL's identities are made and admitted (repeatable)",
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
        help="run N recovery service processes: each request goes to one live replica, another when it "
        "fails, so requests are answered while any of them lives (default 1)",
    )
    up.add_argument(
        "--cpu-latency-us",
        type=int,
        default=None,
        metavar="US",
        help="while up, keep every CPU out of idle states slower than US microseconds to wake from (Linux PM QoS, "
        "/dev/cpu_dma_latency; 0: idle CPUs poll): about half the answer time on a machine whose idle CPUs halt, "
        "for their power (docs/deployment.md, 'Low latency')",
    )
    up.set_defaults(func=cmd_up)


def checked_up_options(args) -> None:
    """Refuse, naming the option, what launch_stack would only refuse once the router is starting."""
    from robocell.lfd.errors import InputError
    from robocell.services.cpu_latency import checked_cpu_latency
    from robocell.services.security import CA_DIR, MAX_SECURE_CELL_CHARS, ROUTER_DIR

    checked_cpu_latency(args.cpu_latency_us)
    if not 0 < args.port < 65536:
        raise InputError(f"--port must be in 1..65535, got {args.port}", field="--port", value=args.port)
    if args.recovery_replicas < 1:
        raise InputError(
            f"--recovery-replicas must be at least 1, got {args.recovery_replicas}",
            field="--recovery-replicas",
            value=args.recovery_replicas,
        )
    if args.secure and any(not endpoint.startswith("tls/") for endpoint in args.listen):
        raise InputError(
            f"--listen: the secure router listens on tls/ endpoints only, got {args.listen}",
            field="--listen",
            value=args.listen,
        )
    if args.secure and args.cell in (ROUTER_DIR, CA_DIR):
        raise InputError(
            f"--cell: the secrets layout keeps {ROUTER_DIR!r} and {CA_DIR!r} for itself, got {args.cell!r}",
            field="--cell",
            value=args.cell,
        )
    if args.secure and len(args.cell) > MAX_SECURE_CELL_CHARS:
        raise InputError(
            f"--cell: a secure cell id has at most {MAX_SECURE_CELL_CHARS} characters (its identities' certificate "
            f"names are <cell>.<role>, at most 64), got {len(args.cell)}",
            field="--cell",
            value=args.cell,
        )


def cmd_up(args) -> int:
    from robocell.services.cpu_latency import cpu_latency_held
    from robocell.services.launcher import launch_stack
    from robocell.services.runtime import stop_on_signals
    from robocell.services.security import Share
    from robocell.services.zenoh_session import SERVICE_NAMES

    shares = [Share.parse(text, args.cell) for text in args.share_skill]
    if shares and not args.secure:
        print("robocell: --share-skill needs --secure (the open bus shares everything)", file=sys.stderr)
        return EXIT_USAGE
    if args.connect is not None and (args.secure or args.listen):
        print("robocell: --connect joins a running router: not with --secure or --listen", file=sys.stderr)
        return EXIT_USAGE
    if not args.secure and any(not e.startswith("tcp/127.") for e in args.listen):
        print("robocell: warning: an open bus (no --secure) reachable from other hosts", file=sys.stderr)
    checked_up_options(args)
    service_options = {"learner": ["--retrain-interval", str(args.retrain_interval)]} if args.retrain_interval else {}
    services = ", ".join(SERVICE_NAMES) + (
        f" ({args.recovery_replicas} recovery replicas)" if args.recovery_replicas > 1 else ""
    )
    if args.connect is not None:
        starting = f"joining the router at {args.connect} with {services}"
    else:
        starting = f"starting router on {', '.join(args.listen) or f'port {args.port}'} and {services}"
    print(f"robocell: {starting}...", file=sys.stderr, flush=True)
    stack = launch_stack(
        args.data_dir,
        cell=args.cell,
        port=args.port,
        secure=args.secure,
        secrets_dir=args.secrets_dir,
        listen=args.listen,
        shares=shares,
        service_options=service_options,
        recovery_replicas=args.recovery_replicas,
        connect=args.connect,
    )
    try:
        print(
            f"robocell: cell {args.cell} up at {stack.endpoint} (data in {Path(args.data_dir).resolve()}, "
            f"logs in {stack.log_dir}); Ctrl-C stops all",
            file=sys.stderr,
            flush=True,
        )
        if stack.secure_configs is not None:
            print(
                f"robocell: as the cell, commands take --zenoh-config {stack.secure_configs['cell']} "
                f"(record: --taps --zenoh-config {stack.secure_configs['recorder']})",
                file=sys.stderr,
                flush=True,
            )
        with stop_on_signals() as stop, cpu_latency_held(args.cpu_latency_us) as held:
            if args.cpu_latency_us is not None:
                said = "held" if held else "NOT held (the warning above says why)"
                print(
                    f"robocell: CPU wake-up latency limit {args.cpu_latency_us} us {said}", file=sys.stderr, flush=True
                )
            while not stop.wait(0.5):
                for name, process in list(stack.processes.items()):
                    if process.poll() is not None:  # a crashed service is restarted, a cell runs for months
                        print(f"robocell: {name} exited with {process.returncode}; restarting", file=sys.stderr)
                        stack.start_service(name)
    finally:
        stack.stop()
        print("robocell: stopped", file=sys.stderr)
    return 0
