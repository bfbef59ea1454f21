"""The real services under the secure layout: the access control lets their traffic through and
still stops the cell from writing models.

`robocell up --secure` (services.launcher.start_stack(secure=True)): the embedded secure router and
the skill store, learner and recovery service as subprocesses, each with its own identity's config
(certificate + password); the cell is a RobocellClient on the cell identity.
"""
from __future__ import annotations

import numpy as np
import pytest
import zenoh

from schemas import Demonstration, RecoveryRequest, SkillModel, TrainRequest, ViaPoint
from services import security
from services.client import RobocellClient
from services.errors import ServiceUnavailableError
from services.launcher import SECURE_IDENTITY, start_stack
from services.zenoh_session import zenoh_config

SKILL = "pick"


def synthetic_demo(index: int, n: int = 40) -> Demonstration:
    """A smooth reach with a small, index-dependent detour (seeded, no data files)."""
    rng = np.random.default_rng(index)
    t = np.linspace(0.0, 2.0 + 0.1 * index, n)
    s = t / t[-1]
    positions = np.stack([0.4 * s, 0.1 * np.sin(np.pi * s) * (1 + 0.1 * index), 0.2 + 0.05 * s], axis=1)
    positions += rng.normal(0.0, 1e-3, positions.shape)
    return Demonstration(skill=SKILL, demo_id=f"d{index}", times=t.tolist(), positions=positions.tolist(),
                         source="test")


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    """`robocell up --secure`: the embedded secure router and the services as subprocesses."""
    with start_stack(tmp_path_factory.mktemp("cell"), secure=True) as running:
        cell_session = zenoh.open(running.client_config())
        learner_session = zenoh.open(security.load_zenoh_config(running.secure_configs["learner"]))
        try:
            yield {"stack": running, "cell": RobocellClient(cell_session, timeout=5.0),
                   "sessions": {"cell": cell_session, "learner": learner_session},
                   "learner_client": RobocellClient(learner_session, timeout=5.0)}
        finally:
            cell_session.close()
            learner_session.close()


def test_the_services_run_as_processes_with_the_secure_configs(stack):
    running = stack["stack"]
    assert running.endpoint.startswith("tls/")
    for name, identity in SECURE_IDENTITY.items():
        args = running.service_args(name)
        assert args[args.index("--zenoh-config") + 1] == str(running.secure_configs[identity])
        assert running.processes[name].poll() is None


def test_a_plain_client_cannot_reach_the_secure_stack(stack):
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config(connect=[stack["stack"].endpoint.replace("tls/", "tcp/")])).close()


def test_demos_training_and_recovery_work_through_the_access_control(stack):
    cell = stack["cell"]
    acks = [cell.put_demo(synthetic_demo(i)) for i in range(3)]
    assert [ack.demo_id for ack in acks] == ["d0", "d1", "d2"]
    assert [summary.demo_id for summary in cell.list_demos(SKILL)] == ["d0", "d1", "d2"]
    reply = cell.train(TrainRequest(skill=SKILL, n_components=2, n_points=20, fit_hyperparameters=False),
                       timeout=120.0)
    assert reply.version == 1
    path = cell.recover(RecoveryRequest(skill=SKILL, n_points=20,
                                        via_points=[ViaPoint(t=1.0, position=[0.2, 0.25, 0.22])]))
    assert path.model_version == 1 and len(path.mean) == 20


def test_the_cell_cannot_store_a_model_by_put_or_by_acknowledged_write(stack):
    cell, learner_client = stack["cell"], stack["learner_client"]
    versions_before = learner_client.model_versions(SKILL)
    genuine = learner_client.get_model(SKILL)
    forged = SkillModel.from_payload(genuine.to_payload()).model_copy(update={"version": max(versions_before) + 1})
    stack["sessions"]["cell"].put(cell.keys.model(SKILL), forged.to_payload())
    # An acknowledged demo from the cell after the put: once acknowledged, a put that was let
    # through ahead of it on the same route would have reached the store too.
    cell.put_demo(synthetic_demo(10))
    with pytest.raises(ServiceUnavailableError):
        cell.put_model(forged)  # the query is denied at the router: nobody answers
    with pytest.raises(ServiceUnavailableError):
        cell.get_model(SKILL)  # nor may the cell read models
    assert learner_client.model_versions(SKILL) == versions_before
