"""One pick-and-place run in a scenario: nominal execution of the learned skill, and recovery when the
obstacle stops it. Transport-agnostic: the planner decides whether lfd runs in-process or over Zenoh."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robocell.cell_sim import VIA_SOURCES
from robocell.cell_sim.cell import GRASP_HANG, Cell
from robocell.cell_sim.executor import Execution, Fault, path_fault, track_path
from robocell.cell_sim.recovery import (
    QUERY_POINTS,
    PlannedPath,
    Planner,
    Recovery,
    ask_planner,
    corrective_via_points,
    geometric_via_points,
    recover,
)
from robocell.cell_sim.scenario import Scenario
from robocell.lfd.errors import InputError


@dataclass
class Nominal:
    """The learned path executed as taught: the planned path and its execution (the execution's status:
    completed | anomaly), or the fault that kept the arm at the grasp (no path, or a path refused)."""

    path: PlannedPath | None
    execution: Execution | None
    placed: bool = False
    fault: Fault | None = None

    @property
    def collided(self) -> bool:
        return self.execution is not None and self.execution.collided


@dataclass
class RunResult:
    scenario: Scenario
    method: str
    via_source: str
    nominal: Nominal
    recovery: Recovery | None


def pick(cell: Cell, index: int) -> np.ndarray:
    """Move above object ``index``, down to it and grasp it; the grasp position (3,) of the tool."""
    grasp = cell.object_position(index) + (0.0, 0.0, GRASP_HANG)
    cell.move_to(grasp + (0.0, 0.0, 0.06), seconds=0.6)
    cell.move_to(grasp, seconds=0.5)
    if cell.grasp_nearest() is None:
        raise InputError(
            f"could not grasp object {index} at {np.round(grasp, 3).tolist()}", field="pick_index", value=index
        )
    return cell.tool_position()


def nominal_run(cell: Cell, planner: Planner, method: str, duration: float) -> Nominal:
    """Pick the scenario's object, carry it to the start of the learned mean path (the method's prior, no
    via-points) and execute that path."""
    start = pick(cell, cell.scenario.pick_index)
    query = np.linspace(0.0, duration, QUERY_POINTS)
    path = ask_planner(planner, method, query, np.zeros(0), np.zeros((0, 3)))
    if isinstance(path, Fault):
        cell.hold()
        return Nominal(None, None, fault=path)
    fault = path_fault(cell, path.times, path.mean)
    if fault is not None:
        cell.hold()
        return Nominal(path, None, fault=fault)
    if np.linalg.norm(path.mean[0] - start) > 0.002:  # the object lies a little off the taught start
        cell.move_to(path.mean[0], seconds=0.5)
    execution = track_path(cell, path.times, path.mean)
    placed = False
    if execution.status == "completed":
        held = cell.held
        cell.release()
        cell.step(int(0.8 / cell.dt))
        placed = held is not None and cell.in_container(held)
    return Nominal(path, execution, placed)


def via_factory(source: str, cell: Cell, nominal: Nominal, rng: np.random.Generator):
    """The via-point source for ``recover``: 'corrective' (a) or 'geometry' (b)."""
    obstacle = cell.scenario.obstacle
    times, mean = nominal.path.times, nominal.path.mean
    if source == "geometry":
        return lambda window, contact_z: geometric_via_points(times, mean, obstacle, window, contact_z=contact_z)
    if source == "corrective":
        return lambda window, contact_z: corrective_via_points(
            cell.scenario, cell.scenario.pick_index, times, mean, obstacle, window, contact_z=contact_z, rng=rng
        )
    raise InputError(
        f"via-point source must be one of {', '.join(VIA_SOURCES)}; got {source!r}", field="via_source", value=source
    )


def run_scenario(
    scenario: Scenario,
    planner: Planner,
    method: str,
    duration: float,
    *,
    via_source: str = "geometry",
    seed: int = 0,
    gui: bool = False,
) -> RunResult:
    """The learned skill in ``scenario``: nominal run; if it stops on the obstacle, recovery."""
    with Cell(scenario, gui=gui) as cell:
        nominal = nominal_run(cell, planner, method, duration)
        recovery = None
        if nominal.execution is not None and nominal.execution.status == "anomaly":
            recovery = recover(
                cell,
                planner,
                method,
                nominal.path.times,
                nominal.path.mean,
                nominal.execution,
                via_factory(via_source, cell, nominal, np.random.default_rng(seed)),
                duration,
            )
    return RunResult(scenario, method, via_source, nominal, recovery)
