"""The CLI tests use the Zenoh fixtures of the services tests."""

from tests.services.conftest import free_port, router  # noqa: F401  (fixtures)
