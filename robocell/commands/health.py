"""`robocell health`: exit 0 when every service of the cell is alive and answers a query, 69 otherwise.

A service counts as answering when a query to it comes back with any reply, an ErrorReply included:
the store is asked for its index of skills, the learner and the recovery service get an empty request,
which they refuse with an ErrorReply without doing any work. Suited to container healthchecks.
"""

from __future__ import annotations

import time

from robocell.commands.exits import EXIT_UNAVAILABLE
from robocell.commands.output import write_json
from robocell.commands.session import add_session_arguments, command_session


def register(sub) -> None:
    from robocell.services.zenoh_session import SERVICE_NAMES

    health = sub.add_parser("health", help="exit 0 when the cell's services are alive and answer")
    health.add_argument(
        "--service",
        action="append",
        choices=SERVICE_NAMES,
        default=None,
        help="check only this service (repeatable; default all)",
    )
    health.add_argument("--timeout", type=float, default=3.0, metavar="S", help="seconds per check (default 3)")
    health.add_argument("--json", default=None, metavar="OUT", help="write the checks as JSON here ('-': stdout)")
    add_session_arguments(health)
    health.set_defaults(func=cmd_health)


def probe(session, keys, service: str, timeout: float) -> tuple[bool, float]:
    """Whether ``service`` answered one query within ``timeout`` s, and the round trip in ms."""
    from robocell.services.client import ZENOH_TIMEOUT_REPLY

    selector, payload = {
        "skill_store": (keys.skills, None),
        "learner": (keys.train, b"{}"),
        "recovery": (keys.recovery, b"{}"),
    }[service]
    started = time.perf_counter()
    replies = list(session.get(selector, payload=payload, timeout=timeout))
    elapsed_ms = 1e3 * (time.perf_counter() - started)
    # Zenoh answers a query nobody served with an error reply of its own ("Timeout"): not an answer.
    answered = any(
        r.ok is not None or r.err.payload.to_bytes().strip() != ZENOH_TIMEOUT_REPLY.encode() for r in replies
    )
    return answered, elapsed_ms


def cmd_health(args) -> int:
    from robocell.services.client import RobocellClient
    from robocell.services.zenoh_session import SERVICE_NAMES

    services = args.service or list(SERVICE_NAMES)
    with command_session(args) as session:
        client = RobocellClient(session, args.cell)
        alive = client.alive_services(timeout=args.timeout)
        checks = {}
        for service in services:
            answered, ms = probe(session, client.keys, service, args.timeout) if service in alive else (False, None)
            checks[service] = {"alive": service in alive, "answers": answered, "round_trip_ms": ms}
    healthy = all(c["alive"] and c["answers"] for c in checks.values())
    for service, c in checks.items():
        state = "ok" if c["alive"] and c["answers"] else ("not answering" if c["alive"] else "not alive")
        ms = "" if c["round_trip_ms"] is None else f" ({c['round_trip_ms']:.1f} ms)"
        print(f"{service:<12} {state}{ms}")
    print(f"cell {args.cell}: {'healthy' if healthy else 'UNHEALTHY'}")
    write_json(args.json, {"cell": args.cell, "healthy": healthy, "services": checks})
    return 0 if healthy else EXIT_UNAVAILABLE
