"""Read demonstrations to import: a directory of CSV files (lfd.demos), an MCAP file of robocell's, or a
ROS bag (services.bags)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robocell.lfd.demos import load_demo_csv, load_demo_dir
from robocell.lfd.errors import InputError
from robocell.schemas import Demonstration
from robocell.schemas.errors import NotFoundError
from robocell.services.convert import demonstration_of
from robocell.services.mcap_files import CORRECTIVE_DEMO_TOPIC, iter_bag, schema_name_of

DEMO_SCHEMA = schema_name_of(Demonstration)


def demo_role(demo: Demonstration, topic: str | None = None) -> str:
    """``metadata["role"]`` of a demonstration ("demonstration" | "corrective"); a run log written before
    roles were tagged marks its corrective demonstration by topic."""
    role = (demo.metadata or {}).get("role")
    if role:
        return str(role)
    return "corrective" if topic == CORRECTIVE_DEMO_TOPIC else "demonstration"


def demonstrations_from_path(
    path: str | Path, skill: str, topic: str | None = None, *, with_corrective: bool = False, **bag_options
) -> list[Demonstration]:
    """Every demonstration in ``path`` as a message of ``skill``.

    A directory: its ``*.csv`` files (columns t,x,y,z[,...]), demo id = file stem; one ``.csv`` file: that
    demonstration. An ``.mcap`` file of robocell's: every robocell.Demonstration message in it (a store
    file, a run log or a recording), renamed to ``skill``, once per demo id; a cell run log's corrective
    demonstration (role "corrective": it steered one recovery and is no example of the task) only
    ``with_corrective``. A ROS bag (rosbag2 directory, ``.mcap`` or ``.db3``,
    ROS 1 ``.bag``): the motion on ``topic``, split as services.bags.demonstrations_from_bag does with
    ``bag_options``. A path that does not exist raises NotFoundError; one of another kind, InputError.
    """
    path = Path(path)
    from robocell.services.bags import demonstrations_from_bag, is_ros_bag

    if not path.exists():
        raise NotFoundError(f"{path} does not exist", field="path", value=str(path))
    if is_ros_bag(path):
        if topic is None:
            raise InputError(f"{path} is a ROS bag: give the --topic to read", field="topic", value=None)
        return demonstrations_from_bag(path, skill, topic, **bag_options)
    if path.is_dir():
        bag_files = sorted(p.name for p in path.iterdir() if p.suffix in (".mcap", ".db3", ".bag") and p.is_file())
        if bag_files and not any(path.glob("*.csv")):  # a rosbag2 folder that lost its metadata.yaml
            raise InputError(
                f"{path} holds no CSV demonstrations and no metadata.yaml, but {', '.join(bag_files)}: import the "
                f"bag file itself ({path / bag_files[0]})",
                field="path",
                value=str(path),
            )
        demos = load_demo_dir(path)
        return [demonstration_of(demo, skill, source=f"csv:{Path(demo.name).name or path.name}") for demo in demos]
    if path.suffix == ".csv" and path.is_file():
        return [demonstration_of(load_demo_csv(path), skill, source=f"csv:{path.name}")]
    if path.suffix == ".mcap" and path.is_file():
        # A recording holds a demonstration as the put or query that sent it and as every reply that read
        # it back (the services' tap copies): each demo id is imported once, the first kept.
        found: dict[str, Demonstration] = {}
        for channel, schema, data, _stamp in iter_bag(path):
            if schema == DEMO_SCHEMA:
                demo = Demonstration.from_payload(data)
                if demo_role(demo, channel) == "corrective" and not with_corrective:
                    continue
                found.setdefault(demo.demo_id, Demonstration.from_data({**demo.model_dump(), "skill": skill}))
        if not found:
            raise InputError(f"{path} holds no {DEMO_SCHEMA} message", field="path", value=str(path))
        return list(found.values())
    raise InputError(
        f"{path} is neither a CSV file, a directory of CSV files, an .mcap file nor a ROS bag",
        field="path",
        value=str(path),
    )


#: A demonstration shorter than this fraction of the median duration of its import is pointed out.
SHORT_FRACTION = 1.0 / 3.0


def short_demonstrations(
    demos: list[Demonstration], fraction: float = SHORT_FRACTION
) -> tuple[float, list[tuple[str, float, int]]]:
    """The median duration of ``demos`` (s; NaN for none) and the (demo id, duration s, samples) of each
    demonstration lasting less than ``fraction`` of it (none among fewer than three demonstrations): in a bag
    split at pauses, most often the motion back between two demonstrations, which would be learned as one."""
    durations = [float(d.times[-1] - d.times[0]) for d in demos]
    median = float(np.median(durations)) if durations else float("nan")
    if len(demos) < 3:
        return median, []
    return median, [(d.demo_id, t, len(d.times)) for d, t in zip(demos, durations) if t < fraction * median]


def orientation_note(demos: list[Demonstration], path: str | Path) -> str:
    """What an import says of orientations: kept, or absent from the source (then only positions are learned)."""
    having = sum(d.orientations is not None for d in demos)
    if having == len(demos):
        return "orientations kept"
    if having == 0:
        return f"{path} has no orientations: positions only"
    return f"orientations on {having} of {len(demos)} demonstrations only (training needs all or none)"
