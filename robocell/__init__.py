"""robocell: learn robot anomaly-recovery skills from a few demonstrations and serve recovery paths over Zenoh.

Subpackages: ``robocell.lfd`` (the math), ``robocell.schemas`` (messages), ``robocell.services`` (Zenoh
services), ``robocell.cell_sim`` (the PyBullet cell, extra ``robocell[sim]``), ``robocell.commands`` (the CLI).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("robocell")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"
