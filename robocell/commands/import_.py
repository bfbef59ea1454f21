"""`robocell import PATH --skill S`: send demonstrations (CSV directory, MCAP file or ROS bag) to the skill store."""

from __future__ import annotations

import sys

from robocell.commands.exits import EXIT_UNAVAILABLE
from robocell.commands.options import name_option
from robocell.commands.output import write_json
from robocell.commands.session import add_session_arguments, command_session, progress
from robocell.lfd.errors import InputError

#: Plain puts (--no-ack) sent before the store's listing must show them: half the store's put queue.
NO_ACK_BATCH = 128


def register(sub) -> None:
    from robocell.services.bags import DEFAULT_PAUSE_S, DEFAULT_STILL_M

    imp = sub.add_parser("import", help="send demonstrations (CSV directory, MCAP file or ROS bag) to the skill store")
    imp.add_argument("path", help="directory of t,x,y,z CSV files, an .mcap file, or a ROS bag (rosbag2 or ROS 1)")
    imp.add_argument("--skill", required=True, help="skill the demonstrations belong to")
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
    imp.add_argument(
        "--with-corrective",
        action="store_true",
        help="a cell run log: also import its corrective demonstration (role corrective; left out by default)",
    )
    imp.add_argument(
        "--id-prefix",
        default="",
        metavar="P",
        help="put P before every demo id (bags of one name recorded on two days: --id-prefix day2-)",
    )
    imp.add_argument(
        "--no-ack",
        action="store_true",
        help="plain puts instead of one acknowledged write each; the store's listing confirms them at the end",
    )
    imp.add_argument(
        "--confirm-timeout",
        type=float,
        default=30.0,
        metavar="S",
        help=f"--no-ack: seconds to wait for the store to list each batch of {NO_ACK_BATCH} sent demonstrations "
        "(default 30)",
    )
    imp.add_argument("--json", default=None, metavar="OUT", help="write the outcome as JSON here ('-': stdout)")
    add_session_arguments(imp)
    imp.set_defaults(func=cmd_import)


def cmd_import(args) -> int:
    from robocell.services.client import RobocellClient
    from robocell.services.importer import demonstrations_from_path, orientation_note, short_demonstrations

    name_option(args.skill, "--skill")  # else the first Demonstration built fails pydantic's check on it
    demos = demonstrations_from_path(
        args.path, args.skill, with_corrective=args.with_corrective, **bag_options_of(args)
    )
    if args.id_prefix:
        for demo in demos:  # every new id checked as a name before anything is sent
            name_option(args.id_prefix + demo.demo_id, "--id-prefix")
        demos = [demo.model_copy(update={"demo_id": args.id_prefix + demo.demo_id}) for demo in demos]
    median, short = short_demonstrations(demos)
    if short:
        listed = ", ".join(f"{demo_id} ({duration:.2g} s, {n} samples)" for demo_id, duration, n in short[:10])
        print(
            f"robocell: note: {len(short)} of {len(demos)} demonstrations last under a third of the median "
            f"{median:.3g} s: {listed}. In a bag split at pauses these are most often the motion between two "
            "demonstrations: split at markers (--marker-topic), or remove them from the store before training",
            file=sys.stderr,
        )
    duplicates = 0
    with command_session(args) as session:
        client = RobocellClient(session, args.cell)
        stored, batch = set(), []
        for i, demo in enumerate(demos, start=1):
            ack = client.put_demo(demo, ack=not args.no_ack)
            duplicates += bool(ack and ack.duplicate)
            batch.append(demo.demo_id)
            # Acknowledged writes are confirmed one by one; plain puts by the store's listing, a batch at a
            # time, so that they never outrun the store's bounded put queue (SAMPLE_LANE_PENDING).
            if ack is not None:
                stored.add(demo.demo_id)
            elif len(batch) == NO_ACK_BATCH or i == len(demos):
                stored |= client.confirm_demos(args.skill, batch, args.confirm_timeout)
            if len(batch) == NO_ACK_BATCH or i == len(demos):
                batch = []
            progress(i, len(demos), f"importing into {args.skill}")
        sent = [demo.demo_id for demo in demos]
    missing = sorted(set(sent) - stored)
    note = f" ({duplicates} already stored)" if duplicates else ""
    if missing:
        print(
            f"sent {len(sent)} demonstrations of {args.skill}; the store lists {len(stored)} of them, each batch "
            f"of {NO_ACK_BATCH} given {args.confirm_timeout:g} s; missing: {', '.join(missing[:10])}"
            f"{' ...' if len(missing) > 10 else ''}"
        )
    else:
        print(
            f"imported {len(sent)} demonstration{'' if len(sent) == 1 else 's'} of {args.skill}{note}"
            + (" (plain puts, all listed by the store)" if args.no_ack else "")
            + f"; {orientation_note(demos, args.path)}"
        )
    write_json(
        args.json,
        {
            "skill": args.skill,
            "sent": len(sent),
            "stored": len(stored),
            "missing": missing,
            "duplicates": duplicates,
            "acknowledged": not args.no_ack,
            "short": [{"demo_id": demo_id, "duration_s": duration, "samples": n} for demo_id, duration, n in short],
        },
    )
    return EXIT_UNAVAILABLE if missing else 0


def bag_options_of(args) -> dict:
    """The ROS bag options of `robocell import` as keyword arguments of importer.demonstrations_from_path."""
    if args.topic is None:
        return {}
    for option, value in (("--pause", args.pause), ("--still", args.still)):
        if not 0 < value < float("inf"):  # also NaN
            raise InputError(f"{option} must be a positive number, got {value}", field=option, value=value)
    return {
        "topic": args.topic,
        "frames": tuple(args.frames) if args.frames else None,
        "joints": args.joints.split(",") if args.joints else None,
        "marker_topic": args.marker_topic,
        "pause_s": None if args.no_split else args.pause,
        "still_m": args.still,
    }
