"""`robocell ros2 bridge | types`: the cell as a ROS 2 node over rmw_zenoh (services.ros2_bridge)."""

from __future__ import annotations


def cmd_bridge(args) -> int:
    import logging

    from robocell.commands.options import name_option
    from robocell.commands.session import default_endpoint
    from robocell.services.ros2_bridge import Ros2Bridge
    from robocell.services.runtime import run_until_signalled
    from robocell.services.zenoh_session import config_from_args

    if args.skill is not None:
        name_option(args.skill, "--skill")  # refused now, not at the first demonstration that needs it
    logging.basicConfig(level=logging.INFO, format="%(asctime)s ros2_bridge %(levelname)s %(message)s")
    config = config_from_args(args, default_connect=default_endpoint())
    return run_until_signalled(
        lambda session: Ros2Bridge(
            session,
            args.cell,
            domain=args.domain,
            namespace=args.namespace,
            node=args.node,
            frame=args.frame,
            skill=args.skill,
        ),
        config,
    )


def cmd_types(args) -> int:
    """Print every endpoint's name, type, Zenoh key and type hash (what `ros2 topic list -t` shows)."""
    from robocell.services.ros2_bridge import TOPICS, Endpoint

    for role, (name, typename) in TOPICS.items():
        endpoint = Endpoint("", f"/{name}", typename, 0)
        print(f"{role:14s} /{name}  {typename}\n{'':14s} key {endpoint.key(args.domain)}")
    return 0


def register(sub) -> None:
    from robocell.services.zenoh_session import add_zenoh_arguments

    ros2 = sub.add_parser("ros2", help="ROS 2 over Zenoh (rmw_zenoh's protocol, no ROS install; extra ros2)")
    commands = ros2.add_subparsers(dest="ros2_command", required=True)
    bridge = commands.add_parser("bridge", help="serve the cell as a ROS 2 node until SIGINT/SIGTERM")
    bridge.add_argument("--domain", type=int, default=0, help="ROS_DOMAIN_ID (default 0)")
    bridge.add_argument("--namespace", default="", help="ROS namespace of the node and its names (default none)")
    bridge.add_argument("--node", default="robocell", help="node name (default robocell)")
    bridge.add_argument("--frame", default="base_link", help="frame_id of published paths (default base_link)")
    bridge.add_argument("--skill", default=None, help="skill of a demonstration whose start marker names none")
    add_zenoh_arguments(bridge)
    bridge.set_defaults(func=cmd_bridge)
    types = commands.add_parser("types", help="print the topics, services, types and Zenoh keys of the bridge")
    types.add_argument("--domain", type=int, default=0, help="ROS_DOMAIN_ID (default 0)")
    types.set_defaults(func=cmd_types)
