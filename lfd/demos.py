"""Demonstrations: checked containers and the one CSV loader.

A demonstration is a time series of end-effector positions: ``times`` (N,) in seconds, strictly increasing,
``positions`` (N, D) in metres and optionally ``orientations`` (N, 4), unit quaternions (x, y, z, w) made
continuous in sign. This module reads the demonstration files (lfd.kinematics reads a robot's URDF, and
lfd.plots writes figures).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robocell.lfd.errors import DemonstrationError, InputError, describe
from robocell.lfd.orientation import checked_quaternions, continuous

POSITION_COLUMNS = ("x", "y", "z")
#: The orientation columns of a CSV demonstration (as in the RAIL data), read when all four are present.
ORIENTATION_COLUMNS = ("qx", "qy", "qz", "qw")


@dataclass(frozen=True)
class Demo:
    """One demonstration.

    Attributes
    ----------
    times : ndarray, shape (N,)
        Sample times in seconds, strictly increasing.
    positions : ndarray, shape (N, D)
        Positions in metres.
    name : str
        Identifier used in messages (file name, demo id).
    orientations : ndarray, shape (N, 4), or None
        Unit quaternions (x, y, z, w), consecutive ones with a dot product >= 0.
    """

    times: np.ndarray
    positions: np.ndarray
    name: str = ""
    orientations: np.ndarray | None = None

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0])


def checked_demo(times, positions, name: str = "", orientations=None) -> Demo:
    """Validate one demonstration and return it as float64 arrays (orientations unit and sign-continuous).

    Raises
    ------
    DemonstrationError
        On wrong shapes, fewer than two samples, non-finite values, non-increasing times or orientations
        that are not (N, 4) unit quaternions.
    """
    label = f"demo {name!r}" if name else "demo"
    times = np.asarray(times, dtype=float)
    positions = np.asarray(positions, dtype=float)
    if positions.ndim == 1:
        positions = positions[:, None]
    if times.ndim != 1:
        raise DemonstrationError(
            f"{label}: times must be 1-D, got shape {times.shape}", field="times", value=times.shape
        )
    if positions.ndim != 2 or positions.shape[0] != times.shape[0]:
        raise DemonstrationError(
            f"{label}: positions must have shape (N={times.shape[0]}, D), got {positions.shape}",
            field="positions",
            value=positions.shape,
        )
    if times.shape[0] < 2:
        raise DemonstrationError(
            f"{label}: needs at least 2 samples, got {times.shape[0]}", field="times", value=times.shape[0]
        )
    for field, array in (("times", times), ("positions", positions)):
        bad = np.flatnonzero(~np.isfinite(array).reshape(array.shape[0], -1).all(axis=1))
        if bad.size:
            i = int(bad[0])
            raise DemonstrationError(
                f"{label}: {field}[{i}] is not finite ({describe(array[i].tolist())})",
                field=field,
                value=array[i].tolist(),
            )
    steps = np.diff(times)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        i = int(bad[0])
        raise DemonstrationError(
            f"{label}: times must be strictly increasing, but times[{i + 1}] = {float(times[i + 1])!r} "
            f"<= times[{i}] = {float(times[i])!r}",
            field="times",
            value=float(times[i + 1]),
        )
    if orientations is not None:
        try:
            orientations = continuous(checked_quaternions("orientations", orientations, n=times.shape[0]))
        except InputError as exc:
            raise DemonstrationError(f"{label}: {exc.message}", field=exc.field, value=exc.value) from None
    return Demo(times=times, positions=positions, name=name, orientations=orientations)


def checked_demos(demos: list[Demo], minimum: int = 2) -> list[Demo]:
    """Check a set of demonstrations: at least ``minimum`` of them, all with the same dimension D."""
    demos = list(demos)
    strays = [i for i, d in enumerate(demos) if not isinstance(d, Demo)]
    if strays:  # an array, a dict: lfd.demos.checked_demo (or demos_from_arrays) makes a Demo of it
        raise DemonstrationError(
            f"demos[{strays[0]}] is a {type(demos[strays[0]]).__name__}, not a Demo: make one with "
            "lfd.demos.checked_demo(times, positions) or demos_from_arrays",
            field=f"demos[{strays[0]}]",
            value=type(demos[strays[0]]).__name__,
        )
    if len(demos) < minimum:
        raise DemonstrationError(
            f"need at least {minimum} demonstrations, got {len(demos)}", field="demos", value=len(demos)
        )
    dims = {d.positions.shape[1] for d in demos}
    if len(dims) != 1:
        shapes = {d.name or i: d.positions.shape[1] for i, d in enumerate(demos)}
        raise DemonstrationError(
            f"demonstrations have mismatched dimensions: {shapes}", field="positions", value=shapes
        )
    without = [d.name or str(i) for i, d in enumerate(demos) if d.orientations is None]
    if without and len(without) < len(demos):
        raise DemonstrationError(
            f"orientations on some demonstrations only: {without} have none", field="orientations", value=without
        )
    return demos


def demos_from_arrays(times_list, positions_list, names=None) -> list[Demo]:
    """Build checked demos from parallel lists of arrays."""
    times_list, positions_list = list(times_list), list(positions_list)
    if len(times_list) != len(positions_list):
        raise DemonstrationError(
            f"got {len(times_list)} time arrays but {len(positions_list)} position arrays",
            field="positions",
            value=len(positions_list),
        )
    names = list(names) if names is not None else [f"demo{i}" for i in range(len(times_list))]
    return checked_demos([checked_demo(t, p, n) for t, p, n in zip(times_list, positions_list, names)])


def load_demo_csv(path: str | Path, columns: tuple[str, ...] = POSITION_COLUMNS) -> Demo:
    """Load one demonstration from a CSV file with a header ``t,x,y,z[,qx,qy,qz,qw,...]``, one value per
    header column on every row.

    Parameters
    ----------
    path : path to the CSV file.
    columns : names of the position columns to read, in order (default x, y, z). The orientation columns
        qx, qy, qz, qw are read too when the header has all four; every row must then give them.
    """
    path = Path(path)
    with path.open(newline="") as handle:
        reader = csv.reader(handle)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise DemonstrationError(f"{path}: empty file", field="file", value=str(path)) from None
        missing = [c for c in ("t", *columns) if c not in header]
        if missing:
            raise DemonstrationError(
                f"{path}: missing column(s) {missing}; header is {header}", field="columns", value=missing
            )
        with_orientation = all(c in header for c in ORIENTATION_COLUMNS)
        wanted = ("t", *columns, *(ORIENTATION_COLUMNS if with_orientation else ()))
        index = [header.index(c) for c in wanted]
        rows = []
        for line_no, row in enumerate(reader, start=2):
            if not row:
                continue
            if len(row) != len(header):  # a short row is not "not numeric"; a long one would lose values silently
                raise DemonstrationError(
                    f"{path}:{line_no}: the row has {len(row)} values where the header has {len(header)} columns",
                    field="row",
                    value=line_no,
                )
            try:
                rows.append([float(row[i]) for i in index])
            except ValueError:
                blank = [wanted[k] for k, i in enumerate(index) if not row[i].strip()]
                if blank and set(blank) <= set(ORIENTATION_COLUMNS):
                    raise DemonstrationError(
                        f"{path}:{line_no}: orientations on some samples only: {blank} empty",
                        field="orientations",
                        value=line_no,
                    ) from None
                raise DemonstrationError(
                    f"{path}:{line_no}: not a numeric row: {describe(row)}", field="row", value=line_no
                ) from None
    data = np.array(rows, dtype=float).reshape(-1, len(wanted))
    n_positions = 1 + len(columns)
    orientations = data[:, n_positions:] if with_orientation else None
    return checked_demo(data[:, 0], data[:, 1:n_positions], name=path.stem, orientations=orientations)


def load_demo_dir(directory: str | Path, limit: int | None = None) -> list[Demo]:
    """Load the ``*.csv`` demonstrations of a directory in name order, the first ``limit`` of them."""
    directory = Path(directory)
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 1):
        raise DemonstrationError(f"limit must be a positive integer or None, got {limit!r}", field="limit", value=limit)
    files = sorted(directory.glob("*.csv"))
    if not files:
        raise DemonstrationError(f"no *.csv demonstrations in {directory}", field="directory", value=str(directory))
    if limit is not None:
        files = files[:limit]
    return [load_demo_csv(f) for f in files]


def task_dirs(root: str | Path) -> list[Path]:
    """Task folders of a data set: every subfolder of ``root`` that holds at least one CSV file."""
    root = Path(root)
    if not root.is_dir():
        raise DemonstrationError(f"data directory {root} does not exist", field="data", value=str(root))
    return sorted(p for p in root.iterdir() if p.is_dir() and any(p.glob("*.csv")))
