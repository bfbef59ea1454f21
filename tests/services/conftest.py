"""Zenoh fixtures: free ports, an embedded router, the service stack.

Everything is real: Zenoh sessions on loopback (a Python session in router mode is the router), the
skill store on a temporary directory, lfd for learning and planning.
"""

from __future__ import annotations

import pytest

from robocell.services.zenoh_session import free_tcp_port, loopback_endpoint, open_router
from tests.helpers import running_stack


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


@pytest.fixture
def stack(tmp_path):
    """The three services in this process on a fresh router: yields (stack, client)."""
    with running_stack(tmp_path, processes=False) as pair:
        yield pair
