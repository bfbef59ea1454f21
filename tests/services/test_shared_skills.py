"""Skills shared between cells under --secure: the access control is generated per cell id, and a cell
plans with another cell's skill only when that cell shares it (services.security.Share).

One secure router admits three cells: ``owner`` runs the store, learner and recovery service; ``reader``
and ``stranger`` run only a recovery service each (its own identity). The owner shares ``pick`` with the
reader and ``place`` with the stranger, so the stranger's recovery service may reach the owner's store
for ``place`` but not for ``pick``.
"""

from __future__ import annotations

import pytest
import zenoh

from robocell.schemas import RecoveryRequest, TrainRequest, ViaPoint
from robocell.schemas.errors import NotFoundError, ServiceError, ServiceUnavailableError
from robocell.services import security
from robocell.services.client import RobocellClient
from robocell.services.launcher import make_service, start_stack
from robocell.services.security import Share
from robocell.services.zenoh_session import load_zenoh_config
from tests.helpers import synthetic_demonstration

OWNER, READER, STRANGER = "owner", "reader", "stranger"
SHARES = (Share(OWNER, "pick", READER), Share(OWNER, "place", STRANGER))
VIA = [ViaPoint(t=1.0, position=[0.2, 0.25, 0.22])]


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    secrets = tmp_path_factory.mktemp("secrets")
    with start_stack(
        tmp_path_factory.mktemp("owner"), cell=OWNER, secure=True, secrets_dir=secrets, shares=SHARES, processes=False
    ) as stack:
        owner = RobocellClient(zenoh.open(stack.client_config("cell")), OWNER, timeout=5.0)
        for i in range(3):
            owner.put_demo(synthetic_demonstration(i, "pick", n=25))
        owner.train(TrainRequest(skill="pick", n_components=2, n_points=20, fit_hyperparameters=False), timeout=60.0)
        clients = {OWNER: owner}  # the in-process recovery services' sessions close with the stack
        try:
            for cell in (READER, STRANGER):
                session = zenoh.open(load_zenoh_config(security.identity_config_path(secrets, cell, "recovery")))
                stack.in_process[f"recovery-{cell}"] = (session, make_service("recovery", session, cell).start())
                cell_session = zenoh.open(load_zenoh_config(security.identity_config_path(secrets, cell, "cell")))
                clients[cell] = RobocellClient(cell_session, cell, timeout=5.0)
            for cell in (READER, STRANGER):
                clients[cell].wait_for_services(["recovery"], timeout=10.0)
            yield clients
        finally:
            for client in clients.values():
                client.session.close()


def shared_request(skill: str) -> RecoveryRequest:
    return RecoveryRequest(skill=skill, skill_cell=OWNER, n_points=20, via_points=VIA)


def test_the_access_control_is_generated_per_cell():
    acl = security.access_control([OWNER, READER, STRANGER], SHARES)
    policies = {policy["id"]: set(policy["rules"]) for policy in acl["policies"]}
    rules = {rule["id"]: rule for rule in acl["rules"]}
    for cell in (OWNER, READER, STRANGER):
        for role in security.IDENTITIES:
            name = security.identity_name(cell, role)
            keys = {key for rule_id in policies[name] for key in rules[rule_id]["key_exprs"]}
            foreign = {key for key in keys if not key.startswith(f"robocell/{cell}/")}
            expected = {f"robocell/{OWNER}/skills/{s.skill}/model" for s in SHARES if s.reader == cell}
            assert foreign == (expected if role == "recovery" else set()), (name, foreign)


def test_a_cell_plans_with_a_skill_another_cell_shares_with_it(fleet):
    path = fleet[READER].recover(shared_request("pick"))
    own = fleet[OWNER].recover(RecoveryRequest(skill="pick", n_points=20, via_points=VIA))
    assert path.model_version == own.model_version == 1 and path.mean.tolist() == own.mean.tolist()


def test_a_cell_the_skill_is_not_shared_with_is_denied(fleet):
    with pytest.raises(ServiceError) as denied:
        fleet[STRANGER].recover(shared_request("pick"))
    error = denied.value
    assert (error.code, error.field, error.value) == (ServiceUnavailableError.code, "skill_cell", repr(OWNER)), error
    assert "does not share the skill" in error.message and "within 2" not in error.message  # it came at once
    # The stranger's recovery service does reach the owner's store for the skill shared with it
    # (not trained yet: the store answers not_found), so the denial above is the access control's.
    with pytest.raises(ServiceError) as not_found:
        fleet[STRANGER].recover(shared_request("place"))
    assert not_found.value.code == NotFoundError.code, not_found.value


def test_a_share_names_a_skill_and_another_cell():
    assert Share.parse("pick:cell2", "cell1") == Share("cell1", "pick", "cell2")
    for text in ("pick", "pick:cell1", "pi*ck:cell2", "pick:a/b"):
        with pytest.raises(security.InputError):
            Share.parse(text, "cell1")


def test_up_refuses_a_share_without_secure_or_a_malformed_one(tmp_path, capsys):
    from robocell.cli import main
    from robocell.commands.exits import EXIT_USAGE

    data = ["--data-dir", str(tmp_path)]
    assert main(["up", *data, "--share-skill", "pick:cell2"]) == EXIT_USAGE  # the open bus shares everything
    assert "--share-skill needs --secure" in capsys.readouterr().err
    assert main(["up", *data, "--secure", "--share-skill", "pick"]) != 0
    assert "SKILL:CELL" in capsys.readouterr().err
    assert not (tmp_path / "secrets").exists()  # refused before anything was made
