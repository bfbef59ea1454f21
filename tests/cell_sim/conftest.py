"""The cell tests need pybullet (the sim extra), which ships wheels for CPython 3.10 and 3.11 only: elsewhere
the whole package is skipped with that reason."""

import pytest

pytest.importorskip(
    "pybullet", reason="the PyBullet cell needs robocell[sim]: pybullet 3.2.7 has wheels for Python 3.10/3.11 only"
)
