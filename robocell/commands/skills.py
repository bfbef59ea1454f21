"""`robocell skills`: every skill of the cell's store, with its demonstration count and model versions."""

from __future__ import annotations

from robocell.commands.output import write_json
from robocell.commands.session import add_session_arguments, command_session


def register(sub) -> None:
    skills = sub.add_parser("skills", help="list the store's skills with their demonstrations and model versions")
    skills.add_argument("--json", default=None, metavar="OUT", help="write the index as JSON here ('-': stdout)")
    add_session_arguments(skills)
    skills.set_defaults(func=cmd_skills)


def cmd_skills(args) -> int:
    from robocell.services.client import RobocellClient

    with command_session(args) as session:
        index = RobocellClient(session, args.cell).skills()
    print(f"{'skill':<24} {'demos':>6}  {'latest':>6}  versions")
    for entry in index.skills:
        latest = "-" if entry.latest_version is None else str(entry.latest_version)
        versions = ", ".join(map(str, entry.versions)) or "-"
        print(f"{entry.skill:<24} {entry.demos:>6}  {latest:>6}  {versions}")
    if not index.skills:
        print(f"(cell {args.cell}: the store holds no skill yet)")
    write_json(args.json, index.model_dump(mode="json"))
    return 0
