"""Fixtures every test package may use. Zenoh fixtures are in tests/services/conftest.py, helpers in
tests/helpers.py."""

from __future__ import annotations

import pytest

from robocell.schemas import Demonstration
from tests.helpers import rail_demonstrations


@pytest.fixture(scope="session")
def rail_demos() -> list[Demonstration]:
    """The first five vendored RAIL participant-1 'reaching' demonstrations as messages."""
    return rail_demonstrations()
