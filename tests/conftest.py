"""Shared fixtures: free ports, an embedded Zenoh router, the service stack, RAIL demonstrations.

Everything is real: Zenoh sessions on loopback (a Python session in router mode is the router), the
skill store on a temporary directory, lfd for learning and planning.
"""
from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np
import pytest
import zenoh

from robocell.data import RAIL_P01_DIR
from schemas import Demonstration
from services.client import RobocellClient
from services.importer import demonstrations_from_path
from services.launcher import start_stack
from services.zenoh_session import free_tcp_port, loopback_endpoint, open_router, open_session, zenoh_config

RAIL_SKILL = "reaching"


@pytest.fixture
def free_port() -> int:
    return free_tcp_port()


@pytest.fixture
def router(free_port):
    """(router session, endpoint) of an embedded router on a free loopback port."""
    endpoint = loopback_endpoint(free_port)
    session = open_router(endpoint)
    try:
        yield session, endpoint
    finally:
        session.close()


@contextlib.contextmanager
def client_session(endpoint: str):
    session = open_session(zenoh_config(connect=[endpoint]))
    try:
        yield session
    finally:
        session.close()


@contextlib.contextmanager
def running_stack(data_dir: Path, **options):
    """start_stack plus an open client session: yields (stack, RobocellClient)."""
    with start_stack(data_dir, **options) as stack:
        session = zenoh.open(stack.client_config())
        try:
            yield stack, RobocellClient(session, stack.cell, timeout=10.0)
        finally:
            session.close()


@pytest.fixture
def stack(tmp_path):
    """The three services in this process on a fresh router: yields (stack, client)."""
    with running_stack(tmp_path, processes=False) as pair:
        yield pair


@pytest.fixture(scope="session")
def rail_demos() -> list[Demonstration]:
    """The first five vendored RAIL participant-1 'reaching' demonstrations as messages."""
    return demonstrations_from_path(RAIL_P01_DIR / RAIL_SKILL, RAIL_SKILL)[:5]


def synthetic_demonstration(index: int, skill: str = "pick", n: int = 40) -> Demonstration:
    """A smooth 3-D reach with an index-dependent detour and seeded noise (no data files)."""
    rng = np.random.default_rng(index)
    t = np.linspace(0.0, 2.0 + 0.1 * index, n)
    s = t / t[-1]
    positions = np.stack([0.4 * s, 0.1 * np.sin(np.pi * s) * (1 + 0.1 * index), 0.2 + 0.05 * s], axis=1)
    positions += rng.normal(0.0, 1e-3, positions.shape)
    return Demonstration(skill=skill, demo_id=f"d{index:04d}", times=t, positions=positions, source="test")
