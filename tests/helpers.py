"""Helpers shared by the test packages: real Zenoh sessions and stacks on loopback, demonstrations.

Fixtures built on these live in the conftest of the package that uses them (``tests/services/conftest.py``
for the Zenoh ones).
"""

from __future__ import annotations

import contextlib
import fcntl
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

from robocell.data import RAIL_P01_DIR
from robocell.schemas import Demonstration
from robocell.services.client import RobocellClient
from robocell.services.importer import demonstrations_from_path
from robocell.services.launcher import start_stack
from robocell.services.zenoh_session import open_session, zenoh_config

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser as a package (test extra)
    import tomli as tomllib

RAIL_SKILL = "reaching"
REPO = Path(__file__).resolve().parents[1]


def pyproject() -> dict:
    """The repository's pyproject.toml, parsed."""
    return tomllib.loads((REPO / "pyproject.toml").read_text())


def rail_demonstrations(skill: str = RAIL_SKILL, limit: int = 5, orientations: bool = False) -> list[Demonstration]:
    """The first ``limit`` vendored RAIL participant-1 demonstrations of a task, as messages; positions only
    unless ``orientations`` (an orientation model doubles the training time of the tests that train on them)."""
    demos = demonstrations_from_path(RAIL_P01_DIR / skill, skill)[:limit]
    return demos if orientations else [d.model_copy(update={"orientations": None}) for d in demos]


@contextlib.contextmanager
def cpu_latency_exclusive():
    """Hold the tests' lock on the kernel's CPU wake-up latency request: a test that reads the system-wide limit
    and one that holds a limit (in another test worker) must not overlap."""
    with open(Path(tempfile.gettempdir()) / "robocell-tests-cpu-latency.lock", "a") as lock:  # "a": not truncated
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


@contextlib.contextmanager
def client_session(endpoint: str):
    """A client-mode Zenoh session connected to ``endpoint``."""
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


@contextlib.contextmanager
def trained_stack(data_dir: Path, n_demos: int = 3, **options):
    """running_stack (in this process unless ``options`` say ``processes=True``) with ``n_demos``
    synthetic 'pick' demos stored and trained once (version 1, two components, default
    hyperparameters): yields (stack, RobocellClient)."""
    from robocell.schemas import TrainRequest

    with running_stack(data_dir, **{"processes": False, **options}) as (stack, client):
        for i in range(n_demos):
            client.put_demo(synthetic_demonstration(i))
        client.train(TrainRequest(skill="pick", n_components=2, fit_hyperparameters=False))
        yield stack, client


def synthetic_demonstration(index: int, skill: str = "pick", n: int = 40) -> Demonstration:
    """A smooth 3-D reach with an index-dependent detour and seeded noise (no data files)."""
    rng = np.random.default_rng(index)
    t = np.linspace(0.0, 2.0 + 0.1 * index, n)
    s = t / t[-1]
    positions = np.stack([0.4 * s, 0.1 * np.sin(np.pi * s) * (1 + 0.1 * index), 0.2 + 0.05 * s], axis=1)
    positions += rng.normal(0.0, 1e-3, positions.shape)
    return Demonstration(skill=skill, demo_id=f"d{index:04d}", times=t, positions=positions, source="test")


def reference_gmr_mean(gmm, times) -> np.ndarray:
    """GMR mean (N, D) written out per time and component, independent of lfd.gmm's vectorised code:
    h_k(t) = pi_k N(t; mu_k^t, S_k^tt) / sum_j (...), m_k(t) = mu_k^y + S_k^yt (S_k^tt)^-1 (t - mu_k^t)."""
    from scipy.stats import norm

    out = []
    for t in np.asarray(times, float).reshape(-1):
        weights = np.array(
            [
                pi * norm.pdf(t, mu[0], np.sqrt(cov[0, 0]))
                for pi, mu, cov in zip(gmm.weights, gmm.means, gmm.covariances)
            ]
        )
        means = [
            mu[1:] + np.linalg.solve(cov[:1, :1], cov[:1, 1:]).ravel() * (t - mu[0])
            for mu, cov in zip(gmm.means, gmm.covariances)
        ]
        out.append(sum(w * m for w, m in zip(weights / weights.sum(), means)))
    return np.array(out)


def wait_until(condition, timeout: float = 10.0, interval: float = 0.02) -> bool:
    """Whether ``condition()`` became true within ``timeout`` s, asking every ``interval`` s."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(interval)
    return True
