"""Fixtures every test package may use. Zenoh fixtures are in tests/services/conftest.py, helpers in
tests/helpers.py."""

from __future__ import annotations

import pytest
from threadpoolctl import threadpool_limits

from robocell.schemas import Demonstration
from tests.helpers import rail_demonstrations

# BLAS on one thread in the test process, as the services run (services.runtime): the matrices are small and
# the 2 cores are shared, where OpenBLAS threads spin against each other (learn_skill on four short demos
# took 10.9 s with the default threads against 0.36 s on one, at load average 12).
_BLAS_ONE_THREAD = threadpool_limits(limits=1)


@pytest.fixture(scope="session")
def rail_demos() -> list[Demonstration]:
    """The first five vendored RAIL participant-1 'reaching' demonstrations as messages."""
    return rail_demonstrations()
